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
