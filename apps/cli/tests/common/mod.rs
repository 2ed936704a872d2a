//! What the `uvs` command's tests share (each test binary uses part of it).
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// The repository's paper config.
pub const CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/paper-ring.toml");

/// The repository's real-time paper config.
pub const REALTIME: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/paper-ring-realtime.toml"
);

/// Runs `uvs` with `args` and collects its output.
pub fn uvs(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args(args)
        .output()
        .expect("uvs runs")
}

/// A fresh temporary directory path, unique to this test process and `name`.
pub fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Runs a bench (`uvs` with `args`, plus `--json FILE` in a fresh directory named `name`),
/// asserts it succeeded and returns its output and the JSON report.
pub fn bench_json(name: &str, args: &[&str]) -> (Output, serde_json::Value) {
    let dir = tmp(name);
    std::fs::create_dir_all(&dir).expect("dir");
    let json = dir.join("report.json");
    let mut all = args.to_vec();
    all.extend_from_slice(&["--json", json.to_str().expect("utf-8")]);
    let o = uvs(&all);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let report =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("valid json");
    let _ = std::fs::remove_dir_all(&dir);
    (o, report)
}

/// Asserts that `uvs` with `args` is refused as a usage error: status 2, one line on stderr.
pub fn assert_usage_error(args: &[&str]) {
    let o = uvs(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
}

/// Why a run did not keep its timing, from its own record: a tick its robot skipped, or more
/// than 2 % of the periods in which the robot had no fresh command.
pub fn late(s: &serde_json::Value) -> Option<String> {
    let runs = s["runs"].as_array()?;
    runs.iter().find_map(|r| {
        let g = &r["gaps"];
        let ticks = r["ticks"].as_u64().unwrap_or(0);
        let (truth, still) = (g["truth"].as_u64()?, g["stood_still"].as_u64()?);
        (truth > 0 || still * 50 > ticks).then(|| {
            format!(
                "{} seed {}: {truth} ticks skipped, {still} of {ticks} periods without a fresh command",
                r["method"], r["seed"]
            )
        })
    })
}

/// A paper run that did not servo: its steady error 20 mm or more, where it servos at 6–11 mm
/// here. Across hosts in debug builds, now and then a whole run's paper error was near 57 mm
/// (3 times in about 12 runs, idle), and under load up to 128 mm; an MJPEG run beside busy
/// loops 24.6 and 75.9 mm (8.4–11.9 mm in others). The cause found: frames of the exploratory
/// moves lost (a camera behind the robot's clock, a dropped frame) made the exploration begin
/// again from nothing, up to four times in a 100-tick run. `uvs_core::delay` now keeps what a
/// round saw and fits Ĵ₀ over the rounds; in the suite beside two busy loops since, no run was
/// off band (MJPEG 9.48 mm, two hosts 8.93 mm, the lossy link 10.15 mm).
/// The tests still run such a run again, naming why, and assert the last try: a busy machine
/// can lose more frames than any exploration can ride out.
pub fn off_band(s: &serde_json::Value) -> Option<String> {
    let paper = s["methods"]["paper"]["steady_rms_mm"].as_f64()?;
    (paper >= 20.0).then(|| format!("paper's steady error {paper:.1} mm"))
}
