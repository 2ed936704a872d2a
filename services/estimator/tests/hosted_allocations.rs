//! Heap allocations per tick of the estimator's host in real time, where it also publishes
//! its journal (`uvs::EstimatorInput`, what a restart replays): counted by dhat, as for the
//! controller (services/controller/tests/hosted_allocations.rs). What is left is inside
//! iceoryx2 0.10 (one allocation per send, one per WaitSet wake-up); the restart machinery
//! adds none per sample.

#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

#[test]
fn a_real_time_estimator_with_its_journal_allocates_only_inside_iceoryx2() {
    use std::time::{Duration, Instant};
    use uvs_core::Vec2;
    use uvs_core::delay::FrameFeatures;
    use uvs_msg::{EstimateMsg, EstimatorInput, Features, Header, Odometry, topic};
    let _profiler = dhat::Profiler::builder().testing().build();
    let config = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/paper-ring-realtime.toml"
    );
    let prefix = format!("ealloc{}", std::process::id());
    let scenario = uvs_config::Scenario::load(std::path::Path::new(config), &[]).expect("valid");
    let bus = uvs_bus::Bus::open(&prefix, "test").expect("node");
    let dq = uvs_service::data_qos(&scenario);
    let protocol = uvs_testkit::RunControl::open(&bus);
    let features = bus
        .publisher::<Features>(topic::FEATURES, &dq)
        .expect("features");
    let odometry = bus
        .publisher::<Odometry>(topic::ODOMETRY, &dq)
        .expect("odometry");
    let estimates = bus
        .subscriber::<EstimateMsg>(topic::ESTIMATE, &dq)
        .expect("estimates");
    let journal = bus
        .subscriber::<EstimatorInput>(topic::ESTIMATOR_INPUT, &dq)
        .expect("journal");
    let args = uvs_service::ServiceArgs {
        config: config.into(),
        prefix: prefix.clone(),
        wait: None,
        set: Vec::new(),
        link: None,
        resume: None,
    };
    let host =
        std::thread::spawn(move || uvs_estimator::host::run(&args).map_err(|e| e.to_string()));
    protocol.wait_ready(u64::MAX);
    protocol.begin(0, uvs_core::delay::Method::Paper, 1);
    let mut before = None;
    let mut journaled = 0u64;
    for k in 0..200u64 {
        if k == 100 {
            before = Some(dhat::HeapStats::get().total_blocks);
        }
        // The frame of tick k − 2, then the odometry of tick k (which makes the estimate).
        if let Some(seq) = k.checked_sub(2) {
            let mut h = Header::new(seq);
            h.frame_seq = seq;
            let frame = FrameFeatures {
                seq,
                robot: Some(Vec2::new(300.0 + seq as f64, 200.0)),
                target: Some(Vec2::new(310.0, 190.0 + seq as f64)),
                arrival: None,
            };
            features
                .send(Features::from_frame(h, 0, Some(&frame)))
                .expect("send");
        }
        odometry
            .send(Odometry {
                header: Header::new(k),
                run: 0,
                position: [2.0 * k as f64, 0.5 * k as f64],
            })
            .expect("send");
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(e) = estimates.receive().expect("receive") {
                assert_eq!(e.header.tick, k);
                break;
            }
            assert!(Instant::now() < deadline, "no estimate for {k}");
            std::hint::spin_loop();
        }
        let j = loop {
            if let Some(j) = journal.receive().expect("receive") {
                break j;
            }
            assert!(Instant::now() < deadline, "no journal for {k}");
            std::hint::spin_loop();
        };
        assert_eq!(j.header.tick, k);
        journaled += u64::from(j.frame_count);
    }
    // Every frame sent is in the journal once (a busy machine may have it taken a tick late).
    assert!(
        (197..=198).contains(&journaled),
        "{journaled} frames journaled of 198"
    );
    let allocated = dhat::HeapStats::get().total_blocks - before.expect("measured");
    protocol.exit();
    let _ = host.join().expect("host thread");
    drop((protocol, features, odometry, estimates, journal, bus));
    let _ = uvs_bus::remove_run_files(&prefix);
    eprintln!("{allocated} allocations for ticks 100-199");
    // Four sends (the test's two, the host's estimate and journal: 1 each) and the host's
    // wake-ups (1 each, about 2 per tick): 625 here, every time. One allocation per tick of
    // the host's own code would make it 725.
    assert!(
        allocated <= 680,
        "{allocated} allocations for ticks 100-199"
    );
}
