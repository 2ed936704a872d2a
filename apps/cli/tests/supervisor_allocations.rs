//! Heap allocations of the supervisor, the process that records every sample and holds the
//! restart machinery (fault injection, exits, resume files, and in real time the odometry and
//! the estimator's journal it keeps): a lock-step run of 1000 ticks and a real-time run of 1000
//! through [`uvs_supervisor::run_pipeline`] (the services are child processes, not counted),
//! under dhat's heap profiler. Every allocation the profile attributes to a place outside
//! iceoryx2 (the supervisor's own code, the recorder, the report) happened at most a few
//! hundred times a run, never once per tick: none allocates per sample (a `Box` per truth
//! received, tried in the recorder's drain, makes 998 at one place and fails this). iceoryx2 0.10 allocates inside each WaitSet
//! wait and each send (2–3 and 1 blocks; [`uvs_bus::counters`] counts those calls).

#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

use std::path::Path;
use uvs_core::delay::Method;
use uvs_supervisor::{Launch, ServiceExe};

const CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/paper-ring.toml");
const REALTIME: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/paper-ring-realtime.toml"
);

/// Runs one complete run of `steps` ticks of `config` through the pipeline.
fn run(config: &str, tag: &str, steps: u64, extra: &[&str]) {
    let mut overrides = vec![
        "run.seeds=1".to_string(),
        format!("run.steps={steps}"),
        format!("metrics.steady_to={}", steps - 1),
    ];
    overrides.extend(extra.iter().map(|s| s.to_string()));
    let scenario = uvs_config::Scenario::load(Path::new(config), &overrides).expect("valid");
    let launch = Launch {
        config: config.into(),
        overrides,
        prefix: format!("salloc{tag}{}", std::process::id()),
        services: ServiceExe::SelfExe(env!("CARGO_BIN_EXE_uvs").into()),
        ready_timeout: std::time::Duration::from_secs(10),
        probe: None,
        record: None,
        faults: Vec::new(),
        replay: None,
        host: None,
    };
    let bus = uvs_bus::counters();
    let records = uvs_supervisor::run_pipeline(&scenario, &[Method::Paper], &launch)
        .expect("the run starts")
        .into_complete()
        .expect("the run completes");
    let bus = uvs_bus::counters() - bus;
    assert_eq!(records.len(), 1);
    assert_eq!(records[0].rows.len() as u64, steps);
    eprintln!(
        "{tag}: {steps} ticks, {} waits, {} sends",
        bus.waits, bus.sends
    );
}

#[test]
fn the_supervisor_allocates_nothing_per_tick_outside_iceoryx2() {
    const LOCKSTEP: u64 = 1000;
    const REALTIME_TICKS: u64 = 1000;
    let profile = uvs_testkit::heap::profile(|| {
        run(CONFIG, "l", LOCKSTEP, &[]);
        // 5 ms periods: 1000 ticks in 5 s.
        let fast = ["pipeline.period_ms=5.0", "pipeline.camera_period_ms=5.0"];
        run(REALTIME, "r", REALTIME_TICKS, &fast);
    });
    eprintln!("{}", profile.summary());
    // A place that allocated once per tick of either run would hold about 1000 blocks (a
    // place's backtrace differs between the two runs), once per sample more. The most any
    // place holds is what a run costs once, whatever its length: parsing the config (about 60
    // blocks), removing the prefix's files (a path per file of the run, none per other file on
    // the machine: a crowded /dev/shm once made 502 here), the processes started, the record's
    // rows and doubling vectors, the report.
    let most = profile.most_outside();
    assert!(
        most < LOCKSTEP.min(REALTIME_TICKS) / 2,
        "a place outside iceoryx2 allocated {most} blocks in a run of {} ticks",
        LOCKSTEP.min(REALTIME_TICKS)
    );
}
