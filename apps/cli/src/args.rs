//! What the commands share: the scenario arguments, how they become config overrides, the
//! default output folder, and the user error that exits with status 2.

use anyhow::Result;
use clap::Args;
use std::path::{Path, PathBuf};
use uvs_config::Scenario;
use uvs_core::delay::Method;

#[derive(Args)]
pub(crate) struct Common {
    /// The scenario TOML file.
    pub(crate) config: PathBuf,
    /// Base estimator: broyden, rls or kalman (sets estimator.kind).
    #[arg(long)]
    pub(crate) estimator: Option<String>,
    /// Number of seeds (sets run.seeds).
    #[arg(long)]
    pub(crate) seeds: Option<u64>,
    /// Override a config key, e.g. --set controller.gain=0.5 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) set: Vec<String>,
    /// Worker threads (default: available cores).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
}

/// A user error that exits with status 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct UsageError(pub(crate) String);

pub(crate) fn overrides(common: &Common, methods: &[Method], delay: Option<i64>) -> Vec<String> {
    let mut o = Vec::new();
    if let Some(e) = &common.estimator {
        o.push(format!("estimator.kind={e:?}"));
    }
    if let Some(n) = common.seeds {
        o.push(format!("run.seeds={n}"));
    }
    if let Some(h) = delay {
        o.push(format!("run.delay_ticks={h}"));
    }
    if !methods.is_empty() {
        let list: Vec<String> = methods.iter().map(|m| format!("{:?}", m.name())).collect();
        o.push(format!("run.methods=[{}]", list.join(",")));
    }
    o.extend(common.set.iter().cloned());
    o
}

pub(crate) fn load(common: &Common, methods: &[Method], delay: Option<i64>) -> Result<Scenario> {
    Scenario::load(&common.config, &overrides(common, methods, delay))
        .map_err(|e| UsageError(e.to_string()).into())
}

pub(crate) fn threads(common: &Common) -> usize {
    common
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Creates the output folder and checks that a file can be written in it, before any work
/// starts: a bad `--out` is one line and status 2, never a finished run that cannot be saved.
pub(crate) fn prepare_out(out: &Path) -> Result<()> {
    let bad = |e: std::io::Error| UsageError(format!("--out {}: {e}", out.display()));
    std::fs::create_dir_all(out).map_err(bad)?;
    let check = out.join(".uvs-write-check");
    std::fs::write(&check, b"").map_err(bad)?;
    std::fs::remove_file(&check).map_err(bad)?;
    Ok(())
}

pub(crate) fn default_out(config: &Path, suffix: &str) -> PathBuf {
    let stem = config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    PathBuf::from("runs").join(format!("{stem}{suffix}"))
}
