//! The latency probe against real pipelines: attached by `uvs run --probe` to a lock-step run it
//! sees every sample of every topic, every hop, and an end to end that the hops add up to; killed
//! with SIGKILL in the middle of a real-time run it changes nothing, and a new probe re-attaches.
//! Behaviour only: no wall-time limits.

mod common;

use common::{CONFIG, REALTIME, tmp, uvs};
use std::process::{Command, Stdio};
use std::time::Duration;

fn rows<'a>(report: &'a serde_json::Value, kind: &str) -> Vec<&'a serde_json::Value> {
    report["latencies"]
        .as_array()
        .expect("latencies")
        .iter()
        .filter(|r| r["kind"] == kind)
        .collect()
}

fn row<'a>(report: &'a serde_json::Value, kind: &str, what: &str) -> &'a serde_json::Value {
    rows(report, kind)
        .into_iter()
        .find(|r| r["what"] == what)
        .unwrap_or_else(|| panic!("no {kind} row {what}: {report}"))
}

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} in {v}"))
}

#[test]
fn the_probe_sees_every_hop_of_a_lock_step_run_and_they_add_up() {
    let out = tmp("probe-ls");
    let prefix = format!("prl{}", std::process::id());
    let o = uvs(&[
        "run",
        CONFIG,
        "--seeds",
        "2",
        "--method",
        "paper",
        "--probe",
        "--prefix",
        &prefix,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("started probe"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("probe.json")).expect("probe.json"))
            .expect("JSON");
    // 2 runs × 100 ticks on every topic, none skipped.
    for t in report["topics"].as_array().expect("topics") {
        assert_eq!(t["samples"], 200, "{t}");
        assert_eq!(t["gaps"], 0, "{t}");
    }
    let topics: Vec<&str> = report["topics"]
        .as_array()
        .expect("topics")
        .iter()
        .filter_map(|t| t["topic"].as_str())
        .collect();
    for t in [
        "uvs/truth",
        "uvs/odometry",
        "uvs/observed",
        "uvs/observed_delayed",
    ] {
        assert!(topics.contains(&t), "{t} missing from {topics:?}");
    }
    for t in ["uvs/features", "uvs/estimate", "uvs/command"] {
        assert!(topics.contains(&t), "{t} missing from {topics:?}");
    }
    // The frame's path: camera → latency → features → estimator → controller.
    let path = ["camera", "latency", "features", "estimator", "controller"];
    let mut sum = 0.0;
    for s in path {
        sum += f(row(&report, "compute", s), "mean_us");
    }
    for w in path.windows(2) {
        sum += f(
            row(&report, "transport", &format!("{} → {}", w[0], w[1])),
            "mean_us",
        );
    }
    row(&report, "compute", "odometry");
    let e2e = row(&report, "end_to_end", "capture → command");
    // Two "no frame yet" commands per run have no end to end.
    assert_eq!(e2e["count"], 196, "{e2e}");
    // Each command's end to end is exactly the sum of its hops; the hop rows also hold the
    // samples without a frame, so the means agree to a few per cent (and the histograms'
    // 0.1 %).
    let mean = f(e2e, "mean_us");
    assert!(
        mean >= 0.9 * sum && mean <= 1.1 * sum,
        "end to end {mean} µs, hops {sum} µs"
    );
    assert!(f(e2e, "p99_us") >= f(e2e, "p50_us"));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn killing_the_probe_mid_run_changes_nothing_and_a_new_one_reattaches() {
    let out = tmp("probe-kill");
    let prefix = format!("prk{}", std::process::id());
    let run = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args([
            "run",
            REALTIME,
            "--seeds",
            "1",
            "--method",
            "paper",
            "--set",
            "run.steps=250",
            "--prefix",
            &prefix,
            "--out",
        ])
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("uvs run");
    std::thread::sleep(Duration::from_millis(1500));
    let mut first = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(["probe", "--prefix", &prefix, "--quiet"])
        .stdout(Stdio::null())
        .spawn()
        .expect("probe");
    std::thread::sleep(Duration::from_millis(700));
    first.kill().expect("SIGKILL");
    let _ = first.wait();
    let json = out.with_extension("probe.json");
    let second = uvs(&[
        "probe",
        "--prefix",
        &prefix,
        "--quiet",
        "--duration",
        "1",
        "--json",
        json.to_str().expect("utf-8"),
    ]);
    assert!(
        second.status.success(),
        "re-attach: {}",
        String::from_utf8_lossy(&second.stderr)
    );
    let o = run.wait_with_output().expect("uvs run ends");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // The run lost nothing: every tick recorded, and the re-attached probe saw no gap.
    let steps = std::fs::read_to_string(out.join("steps.csv")).expect("steps.csv");
    assert_eq!(steps.lines().count(), 1 + 250);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("probe json")).expect("JSON");
    for t in report["topics"].as_array().expect("topics") {
        if ["uvs/odometry", "uvs/estimate", "uvs/command"]
            .contains(&t["topic"].as_str().unwrap_or(""))
        {
            // No gap in what it saw, and it saw the stream (50 ticks a second; at least a
            // fifth of its 1 s even if a busy machine started it late).
            assert_eq!(t["gaps"], 0, "{t}");
            assert!(t["samples"].as_u64().unwrap_or(0) >= 10, "{t}");
        }
    }
    assert!(
        uvs_bus::run_files(&prefix).is_empty(),
        "{:?}",
        uvs_bus::run_files(&prefix)
    );
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_file(&json);
}

/// Only the project's own lines: a real-time run with the probe prints no iceoryx2 line, and
/// neither does a probe that cleans up after a dead node whose details are gone (where iceoryx2
/// falls back on its global config: unset, it searches for a config file and warns that there
/// is none, once per dead port).
#[test]
fn iceoryx2_prints_nothing_with_the_probe_nor_when_it_cleans_up_a_dead_node() {
    let iceoryx2_lines = |stderr: &[u8]| -> Vec<String> {
        String::from_utf8_lossy(stderr)
            .lines()
            // Not the project's own warnings (targets uvs_*): a loaded machine may make the
            // camera warn that it skipped an exposure behind its clock (seen in CI).
            .filter(|l| l.contains("iceoryx2") || (l.contains("WARN") && !l.contains("uvs_")))
            .map(|l| l.chars().take(200).collect())
            .collect()
    };
    let out = tmp("probe-quiet");
    let prefix = format!("prq{}", std::process::id());
    let o = uvs(&[
        "run",
        REALTIME,
        "--probe",
        "--seeds",
        "1",
        "--set",
        "run.steps=40",
        "--prefix",
        &prefix,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(iceoryx2_lines(&o.stderr), Vec::<String>::new());
    let _ = std::fs::remove_dir_all(&out);

    // A service killed mid-run leaves a dead node; without its details iceoryx2 cannot read the
    // node's own config when the probe's node cleans up after it.
    let dead = format!("prd{}", std::process::id());
    let mut service = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(["service", "odometry", "--config", CONFIG, "--prefix", &dead])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("service");
    let started = std::time::Instant::now();
    while uvs_bus::live_nodes(&dead).expect("nodes").is_empty() {
        assert!(started.elapsed() < Duration::from_secs(20), "no node");
        std::thread::sleep(Duration::from_millis(20));
    }
    service.kill().expect("SIGKILL");
    let _ = service.wait();
    let details: Vec<_> = uvs_bus::run_files(&dead)
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with("node.details"))
        .collect();
    assert!(!details.is_empty(), "the dead node's details");
    for d in &details {
        std::fs::remove_file(d).expect("remove details");
    }
    let probe = uvs(&["probe", "--prefix", &dead, "--quiet", "--duration", "0.3"]);
    let lines = iceoryx2_lines(&probe.stderr);
    let left = uvs_bus::run_files(&dead);
    let _ = uvs_bus::remove_run_files(&dead);
    assert_eq!(lines, Vec::<String>::new());
    // Nothing was live there: the probe says so in one line, fails, and leaves nothing.
    let err = String::from_utf8_lossy(&probe.stderr);
    assert_eq!(probe.status.code(), Some(1), "{err}");
    assert!(
        err.contains("no live run on prefix") && err.trim_end().lines().count() == 1,
        "{err}"
    );
    assert!(left.is_empty(), "left behind: {left:?}");
}
