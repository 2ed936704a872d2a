//! Heap allocations of the bus alone, counted by dhat: receiving and draining events allocate
//! nothing; a send allocates at most once (inside iceoryx2 0.10).

use uvs_config::Scenario;

#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

/// What the bus itself costs per sample: a send and a receive in one process, no host.
#[test]
fn bus_send_and_receive_allocations() {
    use uvs_msg::{CommandMsg, Header, topic};
    let _profiler = dhat::Profiler::builder().testing().build();
    let prefix = format!("allocb{}", std::process::id());
    let scenario = Scenario::from_toml(PAPER, &[]).expect("valid");
    let bus = uvs_bus::Bus::open(&prefix, "test").expect("node");
    let dq = uvs_service::data_qos(&scenario);
    let sub = bus
        .subscriber::<CommandMsg>(topic::COMMAND, &dq)
        .expect("sub");
    let publ = bus
        .publisher::<CommandMsg>(topic::COMMAND, &dq)
        .expect("pub");
    let msg = CommandMsg {
        header: Header::new(0),
        run: 0,
        dp: [0.0; 2],
    };
    for _ in 0..10 {
        publ.send(msg).expect("send");
        sub.receive().expect("receive");
    }
    let (mut send, mut recv, mut wait) = (0, 0, 0);
    for _ in 0..100 {
        let a = dhat::HeapStats::get().total_blocks;
        publ.send(msg).expect("send");
        let b = dhat::HeapStats::get().total_blocks;
        sub.receive().expect("receive");
        let c = dhat::HeapStats::get().total_blocks;
        let _ = sub.listener().try_wait(|_| {});
        let d = dhat::HeapStats::get().total_blocks;
        (send, recv, wait) = (send + b - a, recv + c - b, wait + d - c);
    }
    let (b, a, c, d) = (send, 0, send + recv, send + recv + wait);
    eprintln!(
        "per send {}, per receive {}, per try_wait {}",
        (b - a) as f64 / 100.0,
        (c - b) as f64 / 100.0,
        (d - c) as f64 / 100.0
    );
    drop((sub, publ, bus));
    let _ = uvs_bus::remove_run_files(&prefix);
    assert_eq!(
        (recv, wait),
        (0, 0),
        "receive and event draining allocate nothing"
    );
    assert!(
        send <= 100,
        "at most one allocation per send, got {send} for 100"
    );
}
