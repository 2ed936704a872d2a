//! `uvs replay FILE.mcap`: a recording replayed into a live pipeline. It reads the run's config,
//! runs and steps from the file, writes the config into the output folder (`replay.toml`) and
//! runs `uvs run replay.toml --replay FILE`, whose supervisor starts [`crate::serve`]'s stand-ins
//! in place of the odometry and the camera; latency, features, estimator and controller run as
//! usual, and the output is `uvs run`'s (steps.csv, summary.json, ...).
//!
//! By default the runs are replayed as recorded (their methods and seeds, in the recorded
//! mode); `--method M` replays every recorded run with M. A lock-step recording replays
//! deterministically; `--max` replays a real-time one in lock-step too (as fast as the pipeline
//! goes), `--rate X` in real time X times as fast as recorded.

use crate::reestimate::{UsageError, recorded_config};
use anyhow::Result;
use std::collections::BTreeMap;
use std::path::PathBuf;
use uvs_core::delay::Method;
use uvs_msg::{Truth, topic};
use uvs_record::Recording;

/// `uvs replay`'s command line.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The recording (`uvs record`, `uvs run --record`).
    pub file: PathBuf,
    /// Replay every recorded run with this method (default: each with its own).
    #[arg(long)]
    pub method: Option<Method>,
    /// Real time: publish the recorded ticks this many times as fast as recorded.
    #[arg(long, default_value_t = 1.0, conflicts_with = "max")]
    pub rate: f64,
    /// As fast as the pipeline goes: in lock-step, whatever the recorded mode.
    #[arg(long)]
    pub max: bool,
    /// The config to use where the recording holds none (a recorder given no --config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// An override of the recorded config, `key=value` (repeatable).
    #[arg(long = "set")]
    pub overrides: Vec<String>,
    /// Output directory (default: runs/<file name>-replay).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The pipeline's iceoryx2 prefix (default: one of its own).
    #[arg(long)]
    pub prefix: Option<String>,
}

/// The `uvs run` command that replays `args.file`, its config written into the output folder.
pub fn command(args: &ReplayArgs) -> Result<std::process::Command> {
    if !(args.rate > 0.0 && args.rate.is_finite()) {
        return Err(UsageError(format!("--rate {}: a rate above 0", args.rate)).into());
    }
    let r = Recording::open(&args.file)?;
    let text = recorded_config(&r, &args.file, args.config.as_deref())?;
    let scenario = uvs_config::Scenario::from_toml(&text, &args.overrides)
        .map_err(|e| UsageError(format!("config: {e}")))?;
    // The recorded ticks of each run.
    if r.channel(topic::TRUTH).is_err() || r.channel(topic::ODOMETRY).is_err() {
        return Err(UsageError(format!(
            "{}: a replay needs uvs/truth and uvs/odometry, which it does not hold",
            args.file.display()
        ))
        .into());
    }
    let mut ticks: BTreeMap<u64, Vec<u64>> = BTreeMap::new();
    for s in r.samples::<Truth>(topic::TRUTH)? {
        ticks
            .entry(s.sample.run)
            .or_default()
            .push(s.sample.header.tick);
    }
    let steps = ticks
        .values()
        .filter_map(|t| t.iter().max())
        .max()
        .map_or(0, |&last| last + 1);
    if steps == 0 {
        return Err(UsageError(format!("{}: no tick recorded", args.file.display())).into());
    }
    let lock_step = args.max || !scenario.realtime();
    if lock_step
        && let Some((run, t)) = ticks.iter().find(|(_, t)| {
            t.len() as u64 != steps || t.iter().enumerate().any(|(i, &k)| k != i as u64)
        })
    {
        return Err(UsageError(format!(
            "{}: run {run} holds {} of ticks 0..{steps}: lock-step replays whole runs only (replay it in real time, without --max)",
            args.file.display(),
            t.len()
        ))
        .into());
    }
    let stem = args
        .file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".into());
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{stem}-replay")));
    std::fs::create_dir_all(&out)
        .map_err(|e| UsageError(format!("--out {}: {e}", out.display())))?;
    let config = out.join("replay.toml");
    std::fs::write(&config, &text)
        .map_err(|e| UsageError(format!("--out {}: {e}", out.display())))?;
    let uvs = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("uvs")))
        .filter(|e| e.exists())
        .ok_or_else(|| {
            UsageError("uvs replay runs uvs run, and uvs is not beside uvs-replay".into())
        })?;
    let mut cmd = std::process::Command::new(uvs);
    cmd.arg("run")
        .arg(&config)
        .arg("--replay")
        .arg(&args.file)
        .arg("--replay-rate")
        .arg(args.rate.to_string())
        .arg("--out")
        .arg(&out)
        .args(["--set", &format!("run.steps={steps}")]);
    if let Some(m) = args.method {
        cmd.args(["--method", m.name()])
            .args(["--set", &format!("run.seeds={}", ticks.len())]);
    }
    if args.max {
        cmd.args(["--set", "pipeline.mode=\"lockstep\""]);
    }
    for o in &args.overrides {
        cmd.args(["--set", o]);
    }
    if let Some(p) = &args.prefix {
        cmd.args(["--prefix", p]);
    }
    Ok(cmd)
}
