//! `uvs reestimate` over a 10-minute recording: 30,000 ticks of `paper-ring.toml` at 20 ms,
//! run by the in-process runner and written as a recording in memory (truth, odometry, the
//! camera's projections, the delivered features, the estimates), then read back and
//! re-estimated with each method and scored, as `uvs reestimate` does (the goal: under
//! 5 s a method).

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::io::Cursor;
use std::path::Path;
use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_msg::{EstimateMsg, Features, Header, Odometry, Truth, topic};
use uvs_record::{CONFIG_NOTE, RecordWriter, Recording, WriteOptions};
use uvs_replay::open_loop::{recorded_runs, run_open_loop};
use uvs_replay::scores::{score_method, score_run};

const PAPER: &str = include_str!("../../../configs/paper-ring.toml");
const TICKS: u64 = 30_000;

/// The recording of one `paper` run of `TICKS` ticks, as the pipeline's recorder writes it.
fn recording(scenario: &Scenario) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    let mut w = RecordWriter::new(&mut out, Path::new("<memory>"), &WriteOptions::default())
        .expect("a writer");
    w.note(CONFIG_NOTE, PAPER);
    let mut failed = None;
    uvs_inprocess::run_lockstep_traced(scenario, Method::Paper, 1, false, &mut |t| {
        let k = t.tick;
        let log = k * 20_000_000;
        let header = |frame: Option<u64>| {
            let mut h = Header::new(k);
            h.seq = k;
            h.frame_seq = frame.unwrap_or(uvs_msg::NO_FRAME);
            h
        };
        let truth = Truth::new(
            header(None),
            0,
            [t.robot.position.x, t.robot.position.y],
            t.robot.heading,
            [t.target.x, t.target.y],
        );
        let odometry = Odometry {
            header: header(None),
            run: 0,
            position: [t.reading.position.x, t.reading.position.y],
        };
        let seen = Features::from_frame(header(Some(t.seen.seq)), 0, Some(t.seen));
        let delivered = Features::from_frame(header(t.delivered.map(|f| f.seq)), 0, t.delivered);
        let estimate = EstimateMsg::pack(header(t.estimate.frame_seq), 0, t.estimate);
        let written = w
            .write(topic::TRUTH, log, &truth)
            .and_then(|()| w.write(topic::ODOMETRY, log, &odometry))
            .and_then(|()| w.write(topic::OBSERVED, log, &seen))
            .and_then(|()| w.write(topic::FEATURES, log, &delivered))
            .and_then(|()| w.write(topic::ESTIMATE, log, &estimate));
        if let Err(e) = written {
            failed.get_or_insert(e);
        }
    })
    .expect("the run");
    assert!(failed.is_none(), "written: {failed:?}");
    w.finish().expect("finished");
    out.into_inner()
}

fn bench(c: &mut Criterion) {
    let scenario =
        Scenario::from_toml(PAPER, &[format!("run.steps={TICKS}")]).expect("valid config");
    let bytes = recording(&scenario);
    let camera = scenario.camera_model().expect("a camera");
    let mut group = c.benchmark_group("reestimate, 10 min (30000 ticks)");
    group.sample_size(10);
    for method in [Method::Paper, Method::Smith, Method::Tracking] {
        group.bench_function(method.name(), |b| {
            b.iter(|| {
                let r = Recording::from_bytes(Path::new("<memory>"), bytes.clone()).expect("reads");
                let runs = recorded_runs(&r).expect("inputs");
                let scores: Vec<_> = runs
                    .iter()
                    .map(|run| {
                        let e = run_open_loop(&scenario, method, run).expect("runs");
                        score_run(run, &e, Some(&camera))
                    })
                    .collect();
                black_box(score_method(method.name(), &scores, &scenario.metrics))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
