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
