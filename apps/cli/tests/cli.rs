//! The `uvs` command end to end: deterministic output, figures, and bad input.

mod common;

use common::{CONFIG, tmp, uvs};

use std::path::Path;
use std::process::Output;

fn sim(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "sim",
        CONFIG,
        "--seeds",
        "3",
        "--out",
        out.to_str().expect("utf-8"),
    ];
    args.extend_from_slice(extra);
    uvs(&args)
}

#[test]
fn same_seed_gives_byte_identical_steps_csv() {
    let (a, b, c) = (tmp("a"), tmp("b"), tmp("c"));
    assert!(sim(&a, &[]).status.success());
    assert!(sim(&b, &["--threads", "1"]).status.success());
    assert!(sim(&c, &["--set", "run.seed=7"]).status.success());
    let read = |d: &Path| std::fs::read(d.join("steps.csv")).expect("steps.csv written");
    let (ra, rb, rc) = (read(&a), read(&b), read(&c));
    assert!(ra.len() > 10_000);
    assert_eq!(ra, rb, "same seed, different thread count: identical bytes");
    assert_ne!(ra, rc, "another seed gives other numbers");
    for d in [&a, &b, &c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn sim_writes_summary_and_figures_and_prints_the_table() {
    let out = tmp("files");
    let o = sim(
        &out,
        &[
            "--method",
            "traditional",
            "--method",
            "paper",
            "--delay",
            "3",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("traditional") && stdout.contains("paper"),
        "{stdout}"
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["delay_ticks"], 3);
    // In physical terms: h ticks of the 20 ms period, exactly.
    let delay = &summary["delay"];
    assert_eq!(delay["period_ms"], 20.0, "{delay}");
    assert_eq!(delay["camera_ms"], 60.0, "{delay}");
    assert_eq!(delay["ticks"], 3.0, "{delay}");
    assert!(
        delay["why"]
            .as_str()
            .is_some_and(|w| w.starts_with("lock-step"))
    );
    assert!(
        stdout.contains("delay h = 3 ticks (60 ms at 20 ms a tick)"),
        "{stdout}"
    );
    assert_eq!(summary["seeds"], 3);
    let paper = &summary["methods"]["paper"];
    assert!(paper["steady_rms_mm"].as_f64().expect("number") > 0.0);
    assert_eq!(paper["diverged_runs"], 0);
    assert!(summary["methods"].get("smith").is_none());
    for svg in ["trajectory.svg", "error.svg"] {
        let text = std::fs::read_to_string(out.join(svg)).expect("figure");
        assert!(text.starts_with("<svg") && text.contains("paper"), "{svg}");
    }
    let csv = std::fs::read_to_string(out.join("steps.csv")).expect("csv");
    // 2 methods × 3 seeds × 100 steps, plus the header.
    assert_eq!(csv.lines().count(), 601);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn sweep_writes_its_files() {
    let out = tmp("sweep");
    let o = uvs(&[
        "sweep",
        CONFIG,
        "--delays",
        "0..=2",
        "--methods",
        "traditional,paper",
        "--seeds",
        "2",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let sweep: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("sweep.json")).expect("sweep.json"))
            .expect("json");
    let rows = sweep["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 6);
    assert_eq!(rows[5]["delay"], 2);
    assert_eq!(rows[5]["method"], "paper");
    assert!(rows[5]["jacobian_rel_err_median"].as_f64().is_some());
    let csv = std::fs::read_to_string(out.join("sweep.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 7);
    assert!(
        std::fs::read_to_string(out.join("sweep.svg"))
            .expect("svg")
            .starts_with("<svg")
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// Bad input: one line naming the key and what is allowed, status 2, no panic.
#[test]
fn bad_config_gives_one_line_and_status_2() {
    let out = tmp("bad");
    let o = out.to_str().expect("utf-8");
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["sim", CONFIG, "--set", "controller.gian=0.3", "--out", o],
            &["controller.gian", "gain"],
        ),
        (
            &[
                "sim",
                CONFIG,
                "--set",
                "compensation.fit.degree=6",
                "--out",
                o,
            ],
            &["compensation.fit.degree = 6", "< compensation.fit.window"],
        ),
        (
            &[
                "sim",
                CONFIG,
                "--set",
                "estimator.rls.lambda=1.2",
                "--out",
                o,
            ],
            &["estimator.rls.lambda", "0 < lambda ≤ 1"],
        ),
        (
            &["sim", CONFIG, "--set", "estimator.rls.lambda=0", "--out", o],
            &["estimator.rls.lambda"],
        ),
        (
            &["sim", CONFIG, "--delay", "-1", "--out", o],
            &["run.delay_ticks = -1", "0 ≤ delay_ticks"],
        ),
        (
            &["sim", "/nonexistent/uvs.toml", "--out", o],
            &["/nonexistent/uvs.toml"],
        ),
        (
            &["sim", CONFIG, "--estimator", "magic", "--out", o],
            &["estimator.kind", "broyden, rls, kalman"],
        ),
        (
            &["sweep", CONFIG, "--delays", "3..x", "--out", o],
            &["--delays"],
        ),
        (
            &["sweep", CONFIG, "--delays", "0..=40", "--out", o],
            &["run.delay_ticks = 17"],
        ),
    ];
    for (args, needles) in cases {
        let r = uvs(args);
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {stderr}");
        assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        for n in *needles {
            assert!(stderr.contains(n), "{args:?}: {stderr:?} lacks {n:?}");
        }
    }
    assert!(!out.exists(), "nothing written on bad input");
}

/// A broken `extends` chain, a missing base or a cycle, is one line and status 2 for `uvs sim`
/// and for `uvs run` (before any process starts), and nothing is written.
#[test]
fn a_broken_extends_chain_gives_one_line_and_status_2() {
    let dir = tmp("extends");
    std::fs::create_dir_all(&dir).expect("dir");
    let missing = dir.join("missing.toml");
    std::fs::write(&missing, "extends = \"no-such-base.toml\"\n").expect("write");
    let (a, b) = (dir.join("a.toml"), dir.join("b.toml"));
    std::fs::write(&a, "extends = \"b.toml\"\n").expect("write");
    std::fs::write(&b, "extends = \"a.toml\"\n").expect("write");
    let out = dir.join("out");
    let o = out.to_str().expect("utf-8");
    for (config, needles) in [
        (&missing, &["missing.toml", "no-such-base.toml"][..]),
        (&a, &["a cycle (a.toml → b.toml → a.toml)"][..]),
    ] {
        let c = config.to_str().expect("utf-8");
        for args in [
            vec!["sim", c, "--out", o],
            vec!["run", c, "--out", o, "--prefix", "extendsbad"],
        ] {
            let r = uvs(&args);
            let stderr = String::from_utf8_lossy(&r.stderr);
            assert_eq!(r.status.code(), Some(2), "{args:?}: {stderr}");
            assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr}");
            assert!(r.stdout.is_empty(), "{args:?}: no process started");
            for n in needles {
                assert!(stderr.contains(n), "{args:?}: {stderr:?} lacks {n:?}");
            }
        }
    }
    assert!(!out.exists(), "nothing written on a broken chain");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A bad `--out` (a folder that cannot be made, an existing file, a path under a file) is one
/// line and status 2 before any work: no run is computed, no service started.
#[test]
fn a_bad_out_is_refused_before_any_work() {
    let dir = tmp("bad-out");
    std::fs::create_dir_all(&dir).expect("dir");
    let file = dir.join("a-file");
    std::fs::write(&file, "x").expect("write");
    let under = file.join("out");
    for out in [
        "/proc/forbidden",
        file.to_str().expect("utf-8"),
        under.to_str().expect("utf-8"),
    ] {
        for args in [
            vec!["sim", CONFIG, "--out", out],
            vec!["sweep", CONFIG, "--delays", "0..2", "--out", out],
            vec!["run", CONFIG, "--out", out, "--prefix", "badout"],
        ] {
            let r = uvs(&args);
            let stderr = String::from_utf8_lossy(&r.stderr);
            assert_eq!(r.status.code(), Some(2), "{args:?}: {stderr}");
            assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr}");
            assert!(stderr.contains("--out"), "{args:?}: {stderr}");
            assert!(r.stdout.is_empty(), "{args:?}: nothing ran");
        }
    }
    assert_eq!(
        std::fs::read_to_string(&file).expect("file"),
        "x",
        "the file is untouched"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A start that cannot complete ends the batch `failed` with its reason, exit status 1, the
/// robot never moved: a camera that never shows the robot (markers out of the image), and
/// exploratory moves whose frames come after the bound (`max_ticks` 3 at h = 2). A start
/// that completes is servoing from tick 2h + 2 = 6 at the earliest (summary.json's runs[].start).
#[test]
fn a_start_that_cannot_complete_fails_the_run_with_its_reason() {
    let out = tmp("start-fails");
    for (set, why) in [
        ("camera.look_at=[20000.0, 470.0, 0.0]", "did not complete"),
        (
            "estimator.init={kind=\"explore\",step_mm=30.0,max_ticks=3}",
            "by tick 3",
        ),
    ] {
        let o = sim(&out, &["--method", "paper", "--set", set]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{set}: {stderr}");
        assert!(
            stderr.contains("start") && stderr.contains(why),
            "{set}: {stderr}"
        );
        let summary: serde_json::Value = serde_json::from_slice(
            &std::fs::read(out.join("summary.json")).expect("summary.json written"),
        )
        .expect("json");
        assert_eq!(summary["status"], "failed", "{set}");
        assert!(summary["reason"].as_str().is_some_and(|r| r.contains(why)));
        let steps = std::fs::read_to_string(out.join("steps.csv")).expect("steps.csv");
        let header: Vec<&str> = steps.lines().next().expect("a header").split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).expect("column");
        let (x, y) = (col("exec_x"), col("exec_y"));
        for line in steps.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            let moved = |i: usize| f[i].parse::<f64>().is_ok_and(|v| v != 0.0);
            assert!(
                !moved(x) && !moved(y) || set.contains("max_ticks"),
                "{set}: {line}"
            );
        }
    }
    let o = sim(&out, &["--method", "paper"]);
    assert!(o.status.success());
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary"))
            .expect("json");
    for run in summary["runs"].as_array().expect("runs") {
        let from = run["start"]["servo_from"].as_u64().expect("servoed");
        assert!((6..=15).contains(&from), "{run}");
        assert!(run["start"]["failed_at"].is_null());
    }
    let _ = std::fs::remove_dir_all(&out);
}
