//! `uvs bench stage`: one real service process, alone, answers every replayed input, and the
//! report accounts for each of them (compute and transport per sample); bad arguments get one
//! line and status 2. Behaviour only: the figures themselves are the bench's to report.

mod common;

use common::{CONFIG, assert_usage_error, bench_json};

fn bench(stage: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "bench",
        "stage",
        stage,
        "--config",
        CONFIG,
        "--duration",
        "0.3",
    ];
    args.extend_from_slice(extra);
    bench_json(&format!("stage-{stage}"), &args).1
}

fn count(r: &serde_json::Value, row: &str) -> u64 {
    r[row]["count"]
        .as_u64()
        .unwrap_or_else(|| panic!("{row} in {r}"))
}

#[test]
fn every_replayed_tick_is_answered_and_measured() {
    // The paper config: 100 ticks per run.
    for (stage, extra) in [
        ("controller", vec!["--rate", "1000"]),
        ("latency", vec!["--max"]),
        ("estimator", vec!["--max"]),
        ("odometry", vec!["--rate", "1000"]),
    ] {
        let r = bench(stage, &extra);
        let runs = r["runs"].as_u64().expect("runs");
        let samples = r["samples"].as_u64().expect("samples");
        assert!(runs >= 1, "{r}");
        assert_eq!(samples, 100 * runs, "{stage}: one output per tick: {r}");
        assert_eq!(count(&r, "compute"), samples, "{stage}: {r}");
        assert_eq!(count(&r, "transport_out"), samples, "{stage}: {r}");
        // The odometry's tick 0 answers GO, not an input of the bench.
        let inputs = if stage == "odometry" {
            samples - runs
        } else {
            samples
        };
        assert_eq!(count(&r, "transport_in"), inputs, "{stage}: {r}");
        let q = |row: &str, key: &str| r[row][key].as_f64().expect("figure");
        assert!(q("transport_in", "p50_us") > 0.0, "{stage}: {r}");
        assert!(q("compute", "p50_us") <= q("compute", "max_us"), "{r}");
        assert!(r["throughput_hz"].as_f64().expect("hz") > 0.0, "{r}");
    }
}

#[test]
fn bad_arguments_get_one_line_and_status_2() {
    for args in [
        vec!["bench", "stage", "recorder", "--config", CONFIG],
        vec![
            "bench",
            "stage",
            "controller",
            "--config",
            CONFIG,
            "--rate",
            "0",
        ],
        vec![
            "bench",
            "stage",
            "controller",
            "--config",
            CONFIG,
            "--duration",
            "0",
        ],
    ] {
        assert_usage_error(&args);
    }
}
