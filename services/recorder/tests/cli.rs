//! The `uvs-recorder` binary itself (which `uvs record`, `uvs mcap` and `uvs run --record` run
//! from beside `uvs`): its refusals, one line each, with the status a script can act on.

use std::path::Path;
use std::process::Command;

fn recorder(args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_uvs-recorder"))
        .args(args)
        .output()
        .expect("uvs-recorder runs");
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn a_recording_of_a_newer_layout_is_refused_naming_both_versions() {
    let newer = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/bad-input/recordings/newer-layout.mcap");
    let (code, err) = recorder(&["mcap", "info", newer.to_str().expect("utf-8")]);
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("layout version 2, written by a newer uvs; this build reads version 1"),
        "{err}"
    );
}

#[test]
fn recording_a_prefix_with_no_live_run_says_so_and_writes_nothing() {
    let prefix = format!("norec{}", std::process::id());
    let out = std::env::temp_dir().join(format!("{prefix}.mcap"));
    let (code, err) = recorder(&[
        "record",
        "--prefix",
        &prefix,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("no live run on prefix") && err.contains("--record"),
        "{err}"
    );
    assert!(!out.exists(), "{} was written", out.display());
    assert!(uvs_bus::run_files(&prefix).is_empty());
}

#[test]
fn an_unknown_topic_is_refused_before_anything_attaches() {
    let (code, err) = recorder(&[
        "record",
        "--prefix",
        "anything",
        "--out",
        "/nonexistent/x.mcap",
        "--topics",
        "uvs/odometry,uvs/odometer",
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("\"uvs/odometer\" is not a topic"), "{err}");
}
