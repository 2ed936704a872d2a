//! Heap allocations per sample of a service host on the bus, counted by dhat. The stages
//! allocate nothing per tick (tests/allocations.rs); what is left is inside iceoryx2 0.10: one
//! allocation per send, and one per WaitSet wake-up (its list of triggered descriptors). These
//! tests pin those numbers so that any allocation our own host code added would fail them.

use uvs_config::Scenario;

#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

/// The controller's host, run in a thread of this process, answers estimates 100–199 while dhat
/// counts every allocation of the process: this test's send, the host's wake-up, receive, step
/// and send, and this test's receive.
#[test]
fn a_hosted_stage_allocates_only_inside_iceoryx2() {
    use std::time::{Duration, Instant};
    use uvs_core::delay::{Estimate, Phase};
    use uvs_core::{Mat2, Vec2};
    use uvs_msg::{CommandMsg, EstimateMsg, Header, topic};
    let _profiler = dhat::Profiler::builder().testing().build();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/paper-ring.toml");
    let prefix = format!("alloc{}", std::process::id());
    let scenario = Scenario::from_toml(PAPER, &[]).expect("valid");
    let bus = uvs_bus::Bus::open(&prefix, "test").expect("node");
    let dq = uvs_service::data_qos(&scenario);
    let protocol = uvs_testkit::RunControl::open(&bus);
    let commands = bus
        .subscriber::<CommandMsg>(topic::COMMAND, &dq)
        .expect("commands");
    let estimates = bus
        .publisher::<EstimateMsg>(topic::ESTIMATE, &dq)
        .expect("estimates");
    let args = uvs_service::ServiceArgs {
        config: config.into(),
        prefix: prefix.clone(),
        wait: None,
        set: Vec::new(),
        link: None,
        resume: None,
    };
    let host =
        std::thread::spawn(move || uvs_controller::host::run(&args).map_err(|e| e.to_string()));
    protocol.wait_ready(u64::MAX);
    protocol.begin(0, uvs_core::delay::Method::Paper, 1);
    let mut before = None;
    for k in 0..200u64 {
        if k == 100 {
            before = Some(dhat::HeapStats::get().total_blocks);
        }
        let est = Estimate {
            tick: k,
            frame_seq: Some(k),
            phase: Phase::Servo,
            jacobian: Mat2::new(0.4, 0.08, 0.07, -0.37),
            base_jacobian: Mat2::identity(),
            robot: Vec2::new(300.0, 200.0 + k as f64),
            target: Vec2::new(310.0, 190.0),
            target_motion: Vec2::new(1.0, -1.0),
        };
        estimates
            .send(EstimateMsg::pack(Header::new(k), 0, &est))
            .expect("send");
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(cmd) = commands.receive().expect("receive") {
                assert_eq!(cmd.header.tick, k);
                break;
            }
            assert!(Instant::now() < deadline, "no command for {k}");
            std::hint::spin_loop();
        }
    }
    let allocated = dhat::HeapStats::get().total_blocks - before.expect("measured");
    protocol.exit();
    host.join().expect("host thread").expect("host ran");
    drop((protocol, commands, estimates, bus));
    let _ = uvs_bus::remove_run_files(&prefix);
    eprintln!("{allocated} allocations for samples 100-199");
    // Two sends (1 each) and the host's wake-ups (1 each, usually 1-2 per sample).
    assert!(
        allocated <= 450,
        "{allocated} allocations for samples 100-199"
    );
}
