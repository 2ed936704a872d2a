//! Bad input to a service binary: a bad or missing config, a bad prefix, CPUs it cannot be
//! pinned to, or a prefix on which another run is live each give one line on stderr and exit
//! status 2, and nothing stays behind.

use std::process::Command;
use uvs_testkit::{Harness, PAPER_CONFIG, unique_prefix};

fn camera(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_uvs-camera"))
        .args(args)
        .output()
        .expect("uvs-camera runs")
}

/// The camera on the paper config under `prefix`, with one `--set`.
fn with_set(prefix: &str, set: &str) -> std::process::Output {
    camera(&["--config", PAPER_CONFIG, "--prefix", prefix, "--set", set])
}

fn assert_usage_error(o: &std::process::Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(stderr.contains(needle), "{stderr:?} lacks {needle:?}");
    assert!(!stderr.contains("panicked"));
}

#[test]
fn bad_configs_and_prefixes_exit_with_one_line_and_status_2() {
    let p = unique_prefix("badc");
    assert_usage_error(
        &camera(&["--config", "/nonexistent.toml", "--prefix", &p]),
        "/nonexistent.toml",
    );
    assert_usage_error(&with_set(&p, "camera.fx=-1"), "camera.fx");
    assert_usage_error(
        &with_set(&p, "render.robot.channel=7"),
        "render.robot.channel",
    );
    assert_usage_error(
        &camera(&["--config", PAPER_CONFIG, "--prefix", "no/slashes"]),
        "prefix",
    );
    // A CPU this machine does not have (valid in the config, refused when pinning).
    assert_usage_error(
        &with_set(&p, "pipeline.cpus=[1000]"),
        "pipeline.cpus [1000]",
    );
    assert!(
        uvs_bus::run_files(&p).is_empty(),
        "a refused start leaves nothing"
    );
}

#[test]
fn a_prefix_with_a_live_camera_is_refused() {
    let h = Harness::start(env!("CARGO_BIN_EXE_uvs-camera"), "live", &[]);
    let o = camera(&["--config", PAPER_CONFIG, "--prefix", &h.prefix]);
    assert_usage_error(&o, "is in use");
    uvs_testkit::finish(h);
}
