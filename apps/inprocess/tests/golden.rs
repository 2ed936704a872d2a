//! Golden results: every shipped config (`configs/*.toml`) of a simulated robot, run by the
//! in-process runner exactly as `uvs sim` runs it, gives the steps.csv it gave when its golden
//! file was written (by SHA-256 digest) and, per method, the same steady RMS error, Jacobian
//! error, reach, settle and divergences. Any change to the science shows here, method by
//! method; `uvs run` in lock-step is held equal to `uvs sim` by `apps/cli/tests/pipeline.rs`
//! and by CI's `cmp`.
//!
//! When a change to the results is intended, rewrite the golden files and commit them with it:
//!
//! ```sh
//! UVS_BLESS=1 cargo test -p uvs-inprocess --test golden
//! ```

use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use uvs_config::Scenario;
use uvs_inprocess::run_batch;
use uvs_report::{method_summaries, write_steps_csv};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// What a config's run gives: the digest of its steps.csv and each method's figures.
fn results(config: &Path) -> serde_json::Value {
    let scenario = Scenario::load(config, &[]).expect("a shipped config is valid");
    let methods = scenario.run.methods.clone();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let records = run_batch(&scenario, &methods, true, threads, &|| {}).expect("runs");
    let mut csv = Vec::new();
    write_steps_csv(&mut csv, records.iter().flat_map(|r| r.rows.iter())).expect("csv");
    let digest: String = Sha256::digest(&csv)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let methods: serde_json::Map<String, serde_json::Value> = method_summaries(&methods, &records)
        .into_iter()
        .map(|(m, s)| (m, serde_json::to_value(s).expect("summary")))
        .collect();
    serde_json::json!({
        "steps_csv_sha256": digest,
        "steps_csv_bytes": csv.len(),
        "methods": methods,
    })
}

/// The figures agree: the same keys, numbers within 1e-12 relative (serde_json's float parser
/// may miss the stored value by an ulp; the digest holds every bit), the rest equal.
fn same_figures(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    match (a.as_object(), b.as_object()) {
        (Some(a), Some(b)) => {
            a.len() == b.len()
                && a.iter().all(|(k, x)| {
                    b.get(k).is_some_and(|y| match (x.as_f64(), y.as_f64()) {
                        (Some(x), Some(y)) => (x - y).abs() <= 1e-12 * x.abs().max(y.abs()),
                        _ => x == y,
                    })
                })
        }
        _ => false,
    }
}

#[test]
fn every_shipped_config_gives_its_golden_results() {
    let bless = std::env::var_os("UVS_BLESS").is_some();
    let mut configs: Vec<PathBuf> = std::fs::read_dir(repo().join("configs"))
        .expect("configs/")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    configs.sort();
    assert!(configs.len() >= 4, "the shipped configs: {configs:?}");
    let mut failures = Vec::new();
    for config in &configs {
        let name = config.file_stem().expect("name").to_string_lossy();
        let scenario = Scenario::load(config, &[]).expect("a shipped config is valid");
        if !scenario.robot.plant.is_simulated() {
            // A real robot's config (ros2-robot.toml) cannot run in process; its results are
            // asserted by apps/cli/tests/ros2_robot.rs against a fake robot.
            eprintln!("{name}: a real robot, not run here");
            continue;
        }
        let golden =
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("tests/golden/{name}.json"));
        let got = results(config);
        if bless {
            std::fs::write(
                &golden,
                serde_json::to_string_pretty(&got).expect("json") + "\n",
            )
            .expect("write golden");
            continue;
        }
        let Ok(text) = std::fs::read_to_string(&golden) else {
            failures.push(format!(
                "{name}: no golden file {}; write it with UVS_BLESS=1",
                golden.display()
            ));
            continue;
        };
        let want: serde_json::Value = serde_json::from_str(&text).expect("golden json");
        for (method, figures) in want["methods"].as_object().expect("methods") {
            if !same_figures(&got["methods"][method], figures) {
                failures.push(format!(
                    "{name} {method}: golden {figures}\n    now {}",
                    got["methods"][method]
                ));
            }
        }
        if got["methods"].as_object().map(|m| m.len())
            != want["methods"].as_object().map(|m| m.len())
        {
            failures.push(format!("{name}: other methods than the golden file's"));
        }
        if got["steps_csv_sha256"] != want["steps_csv_sha256"] {
            failures.push(format!(
                "{name}: steps.csv digest {} ({} bytes), golden {} ({} bytes)",
                got["steps_csv_sha256"],
                got["steps_csv_bytes"],
                want["steps_csv_sha256"],
                want["steps_csv_bytes"]
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "results differ from the golden files (if intended: UVS_BLESS=1 cargo test -p uvs-inprocess --test golden):\n{}",
        failures.join("\n")
    );
}
