//! Heap allocations of the odometry's host in real time, where it is the robot's clock and
//! holds the safety logic (command timeout, late and stale commands, clock skips, the record of
//! what was executed): its host runs in this test's process for 1000 ticks of 5 ms, one command
//! a tick, under dhat's heap profiler ([`uvs_testkit::heap`]). Every allocation outside
//! iceoryx2 happened a few times in the run, never once per tick (a `Box` per truth published,
//! tried in the host, makes 999 at one place and fails this).

#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

#[test]
fn a_real_time_odometry_allocates_nothing_per_tick_outside_iceoryx2() {
    use std::time::{Duration, Instant};
    use uvs_msg::{CommandMsg, Header, Truth, topic};
    const STEPS: u64 = 1000;
    let config = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/paper-ring-realtime.toml"
    );
    let prefix = format!("oalloc{}", std::process::id());
    let set = vec![
        "pipeline.period_ms=5.0".to_string(),
        format!("run.steps={STEPS}"),
        format!("metrics.steady_to={}", STEPS - 1),
    ];
    let mut received = 0u64;
    let mut last = 0u64;
    let profile = uvs_testkit::heap::profile(|| {
        let scenario =
            uvs_config::Scenario::load(std::path::Path::new(config), &set).expect("valid");
        let bus = uvs_bus::Bus::open(&prefix, "test").expect("node");
        let qos = uvs_service::data_qos(&scenario);
        let protocol = uvs_testkit::RunControl::open(&bus);
        let truth = bus.subscriber::<Truth>(topic::TRUTH, &qos).expect("truth");
        let commands = bus
            .publisher::<CommandMsg>(topic::COMMAND, &qos)
            .expect("commands");
        let args = uvs_service::ServiceArgs {
            config: config.into(),
            prefix: prefix.clone(),
            wait: None,
            set: set.clone(),
            link: None,
            resume: None,
        };
        let host =
            std::thread::spawn(move || uvs_odometry::host::run(&args).map_err(|e| e.to_string()));
        protocol.wait_ready(u64::MAX);
        protocol.begin(0, uvs_core::delay::Method::Paper, 1);
        // Each tick's truth, answered by a small command for that tick (a busy machine may
        // skip ticks: the run still ends at its last).
        let deadline = Instant::now() + Duration::from_secs(60);
        while last + 1 < STEPS {
            match truth.receive().expect("receive") {
                Some(t) => {
                    received += 1;
                    last = t.header.tick;
                    let mut header = Header::new(t.header.tick);
                    header.tick_ns = t.header.tick_ns;
                    commands
                        .send(CommandMsg {
                            header,
                            run: 0,
                            dp: [0.5, -0.25],
                        })
                        .expect("send");
                }
                None => std::thread::sleep(Duration::from_micros(500)),
            }
            assert!(
                Instant::now() < deadline,
                "the odometry stopped at tick {last}"
            );
        }
        protocol.exit();
        host.join().expect("host thread").expect("the host ran");
        drop((protocol, truth, commands, bus));
    });
    let _ = uvs_bus::remove_run_files(&prefix);
    eprintln!(
        "{received} ticks received, the last {last}\n{}",
        profile.summary()
    );
    assert!(received > STEPS / 2, "{received} of {STEPS} ticks received");
    // A site that allocated once per tick would hold about `received` blocks.
    assert!(
        profile.most_outside() < received / 4,
        "a place outside iceoryx2 allocated {} blocks over {received} ticks",
        profile.most_outside()
    );
}
