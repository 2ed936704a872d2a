//! The `uvs-replay` binary on bad input: one line naming what is wrong, status 2, nothing
//! written. (Re-estimating real recordings: apps/cli/tests/record.rs.) These tests also make
//! `cargo test --workspace` build the binary, which `uvs reestimate` runs from beside `uvs`.

use std::path::PathBuf;
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-replay-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Runs `uvs-replay reestimate ARGS --out DIR`; returns its one error line.
fn refused(args: &[&str], out: &std::path::Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_uvs-replay"))
        .arg("reestimate")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("uvs-replay runs");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.exists(), "{args:?}: {} was written", out.display());
    err
}

#[test]
fn bad_files_and_methods_are_refused_in_one_line() {
    let dir = tmp("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let not_mcap = dir.join("notes.mcap");
    std::fs::write(&not_mcap, "not a recording").unwrap();
    let out = dir.join("out");
    let f = not_mcap.to_str().unwrap();
    let e = refused(&[f, "--method", "paper"], &out);
    assert!(e.contains("not an MCAP file"), "{e}");
    let missing = dir.join("missing.mcap");
    let e = refused(&[missing.to_str().unwrap(), "--method", "paper"], &out);
    assert!(e.contains("missing.mcap"), "{e}");
    let e = refused(&[f, "--method", "papr"], &out);
    assert!(e.contains("papr"), "{e}");
    let e = refused(&[f], &out);
    assert!(e.contains("--method"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recording of nothing but commands: no truth, odometry, features or estimator input.
fn commands_only(path: &std::path::Path) {
    use uvs_msg::{CommandMsg, Header};
    use uvs_record::{RecordWriter, WriteOptions};
    let mut w = RecordWriter::create(path, &WriteOptions::default()).unwrap();
    for k in 0..5 {
        let c = CommandMsg {
            header: Header::new(k),
            run: 0,
            dp: [1.0, 0.0],
        };
        w.write("uvs/command", k, &c).unwrap();
    }
    w.note(
        uvs_record::CONFIG_NOTE,
        include_str!("../../../configs/paper-ring.toml"),
    );
    w.finish().unwrap();
}

#[test]
fn a_recording_without_the_topics_needed_is_refused_naming_them() {
    let dir = tmp("topics");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("commands.mcap");
    commands_only(&file);
    let out = dir.join("out");
    let f = file.to_str().unwrap();
    let e = refused(&[f, "--method", "paper"], &out);
    assert!(
        e.contains("uvs/estimator_input") && e.contains("uvs/odometry"),
        "{e}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_uvs-replay"))
        .args(["replay", f, "--out"])
        .arg(&out)
        .output()
        .expect("uvs-replay runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("uvs/truth"), "{err}");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}
