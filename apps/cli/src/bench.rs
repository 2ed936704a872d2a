//! `uvs bench ipc | wakeup | stage | pipeline | idle`: the arguments, their checks, and the
//! dispatch to the benches of `uvs-bench`.

use crate::args::UsageError;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};
use uvs_config::Scenario;
use uvs_supervisor::current_exe;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// One-way latency of 64 B, 640×480 and 1920×1080×3 payloads over uvs-bus, raw iceoryx2, a
    /// Unix socket and a crossbeam channel, blocking and spinning.
    Ipc {
        /// Also write the rows as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Only this transport (uvs-bus, iceoryx2, unix-socket, crossbeam).
        #[arg(long)]
        only: Option<String>,
        /// Rounds: every combination is measured once per round, interleaved; the report gives
        /// medians over the rounds.
        #[arg(long, default_value_t = 3)]
        rounds: usize,
        /// Samples per combination and round, the first 50 dropped as warm-up.
        #[arg(long, default_value_t = uvs_bench::ipc::SAMPLES)]
        samples: usize,
        /// Leave both ends where the scheduler puts them (default: sender on core 0, receiver
        /// on core 1, so placement does not vary between measurements; unpinned, a blocked
        /// receiver is often woken on the sender's core, which is faster on this VM).
        #[arg(long)]
        no_pin: bool,
    },
    /// What crossing hosts costs: one-way latency over Zenoh and TCP, on loopback and across
    /// two network namespaces, beside uvs-bus; JPEG per frame. Runs `uvs-bridge-bench`, built
    /// beside `uvs` (cargo build --release -p uvs-bridge), so that `uvs` does not link Zenoh.
    Bridge {
        /// Its arguments (--samples N, --json FILE, --no-namespaces, --config FILE).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// The DDS round trip between the ROS 2 robot bridge (ros2-client on RustDDS) and Cyclone
    /// DDS (Python) in a network namespace: Twist out, Odometry back. Runs
    /// `uvs-robot-ros2-bench`, built beside `uvs` (cargo build --release -p uvs-robot-ros2),
    /// so that `uvs` does not link a DDS stack.
    Ros2 {
        /// Its arguments (--samples N, --pace-ms MS, --python PY, --json FILE).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// The receiving side of `uvs bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer {
        transport: String,
        wait: String,
        bytes: usize,
        count: usize,
        name: String,
        /// `pinned` or `free`.
        placement: String,
    },
    /// One service's real process alone, driven from a recorded run: compute, transport,
    /// throughput.
    Stage {
        /// odometry, camera, latency, features, estimator or controller.
        name: String,
        /// The scenario the recording and the service use.
        #[arg(long, default_value = "configs/paper-ring.toml")]
        config: PathBuf,
        /// Inputs per second.
        #[arg(long, conflicts_with = "max", default_value_t = 100.0)]
        rate: f64,
        /// As fast as the stage goes (two inputs in flight).
        #[arg(long)]
        max: bool,
        /// How long to drive it, s.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        #[command(flatten)]
        out: BenchArgs,
    },
    /// A real-time pipeline with no injected delay, without and with the probe: end to end,
    /// hop by hop, against raw iceoryx2 and the stages' compute.
    Pipeline {
        /// The pipeline config.
        #[arg(default_value = "configs/paper-ring-realtime.toml")]
        config: PathBuf,
        /// Robot and camera rate, Hz.
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        /// Length of each run, s.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// Runs without and with the probe, alternating: this many of each.
        #[arg(long, default_value_t = 1)]
        pairs: usize,
        #[command(flatten)]
        out: BenchArgs,
    },
    /// How late this machine wakes a sleeping thread, per core (cyclictest's measure): the
    /// floor under every hop of a blocking pipeline.
    Wakeup {
        /// Between wake-ups, µs.
        #[arg(long, default_value_t = 1000.0)]
        interval_us: f64,
        /// Per core and timer slack, s.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// Also write the rows as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// CPU use of a real-time pipeline while it runs and while its camera is paused (SIGSTOP).
    Idle {
        /// The pipeline config (run in real time).
        config: PathBuf,
        /// Length of each measuring window, s.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        #[command(flatten)]
        out: BenchArgs,
    },
}

/// What the config-driven benches share.
#[derive(Args)]
pub struct BenchArgs {
    /// Override a config key (repeatable; applied after the bench's own), e.g.
    /// --set 'run.features="image"'.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Prints a bench's table and, if asked, writes its report as JSON.
pub fn print_report(
    table: &str,
    report: &impl serde::Serialize,
    json: Option<&Path>,
) -> Result<()> {
    print!("{table}");
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(report)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

pub fn check_duration(duration: f64) -> Result<()> {
    if duration > 0.0 && duration <= 3600.0 {
        Ok(())
    } else {
        Err(UsageError(format!("--duration {duration}: allowed 0 < s ≤ 3600")).into())
    }
}

pub fn bench(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Ipc {
            json,
            only,
            rounds,
            samples,
            no_pin,
        } => {
            use uvs_bench::ipc::{TRANSPORTS, WARMUP};
            if !(1..=100).contains(&rounds) {
                return Err(UsageError(format!("--rounds {rounds}: allowed 1 ..= 100")).into());
            }
            let fewest = WARMUP + 10;
            if !(fewest..=100_000).contains(&samples) {
                return Err(UsageError(format!(
                    "--samples {samples}: allowed {fewest} ..= 100000"
                ))
                .into());
            }
            if let Some(o) = only.as_deref()
                && !TRANSPORTS.contains(&o)
            {
                return Err(
                    UsageError(format!("--only {o}: allowed {}", TRANSPORTS.join(", "))).into(),
                );
            }
            let (exe, _) = current_exe()?;
            let report = uvs_bench::ipc::run(&exe, only.as_deref(), rounds, samples, !no_pin)?;
            print_report(&uvs_bench::ipc::table(&report), &report, json.as_deref())
        }
        BenchCommand::IpcPeer {
            transport,
            wait,
            bytes,
            count,
            name,
            placement,
        } => uvs_bench::ipc::peer(
            &transport,
            &wait,
            bytes,
            count,
            &name,
            placement == "pinned",
        ),
        BenchCommand::Stage {
            name,
            config,
            rate,
            max,
            duration,
            out: BenchArgs { set, json },
        } => {
            check_duration(duration)?;
            if !uvs_bench::stage::stages().contains(&name.as_str()) {
                return Err(UsageError(format!(
                    "unknown stage {name:?}: allowed {}",
                    uvs_bench::stage::stages().join(", ")
                ))
                .into());
            }
            let rate_allowed = rate > 0.0 && rate <= 100_000.0;
            if !max && !rate_allowed {
                return Err(UsageError(format!("--rate {rate}: allowed 0 < Hz ≤ 100000")).into());
            }
            Scenario::load(&config, &set).map_err(|e| UsageError(e.to_string()))?;
            let (exe, _) = current_exe()?;
            let report = uvs_bench::stage::run(&uvs_bench::stage::StageBench {
                stage: name,
                config,
                overrides: set,
                pace: if max {
                    uvs_bench::stage::Pace::Max
                } else {
                    uvs_bench::stage::Pace::Rate(rate)
                },
                duration: std::time::Duration::from_secs_f64(duration),
                exe,
            })?;
            print_report(&report.table(), &report, json.as_deref())
        }
        BenchCommand::Pipeline {
            config,
            rate,
            duration,
            pairs,
            out: BenchArgs { set, json },
        } => {
            check_duration(duration)?;
            if !(rate > 0.0 && rate <= 10_000.0) {
                return Err(UsageError(format!("--rate {rate}: allowed 0 < Hz ≤ 10000")).into());
            }
            if !(1..=20).contains(&pairs) {
                return Err(UsageError(format!("--pairs {pairs}: allowed 1 ..= 20")).into());
            }
            Scenario::load(&config, &set).map_err(|e| UsageError(e.to_string()))?;
            let (exe, _) = current_exe()?;
            let report = uvs_bench::pipeline::run(&uvs_bench::pipeline::PipelineBench {
                config,
                overrides: set,
                rate_hz: rate,
                duration: std::time::Duration::from_secs_f64(duration),
                pairs,
                exe,
            })?;
            print_report(&report.table(), &report, json.as_deref())
        }
        BenchCommand::Bridge { args } => run_beside("uvs-bridge-bench", "uvs-bridge", &args),
        BenchCommand::Ros2 { args } => run_beside("uvs-robot-ros2-bench", "uvs-robot-ros2", &args),
        BenchCommand::Wakeup {
            interval_us,
            duration,
            json,
        } => {
            check_duration(duration)?;
            if !(10.0..=1e6).contains(&interval_us) {
                return Err(UsageError(format!(
                    "--interval-us {interval_us}: allowed 10 ..= 1000000"
                ))
                .into());
            }
            let report = uvs_bench::wakeup::run(
                std::time::Duration::from_secs_f64(interval_us / 1e6),
                std::time::Duration::from_secs_f64(duration),
            )?;
            print_report(&report.table(), &report, json.as_deref())
        }
        BenchCommand::Idle {
            config,
            duration,
            out: BenchArgs { set, json },
        } => {
            check_duration(duration)?;
            Scenario::load(&config, &set).map_err(|e| UsageError(e.to_string()))?;
            let (exe, _) = current_exe()?;
            let report = uvs_bench::idle::run(
                &exe,
                &config,
                &set,
                std::time::Duration::from_secs_f64(duration),
            )?;
            print_report(&report.table(), &report, json.as_deref())
        }
    }
}

/// Runs the bench binary `name` beside `uvs` (built by `cargo build --release -p package`) with
/// `args`; its status is this command's.
fn run_beside(name: &str, package: &str, args: &[String]) -> Result<()> {
    let (_, dir) = current_exe()?;
    let exe = dir.join(name);
    if !exe.exists() {
        return Err(UsageError(format!(
            "{} not found: build it first (cargo build --release -p {package})",
            exe.display()
        ))
        .into());
    }
    let status = std::process::Command::new(&exe)
        .args(args)
        .status()
        .with_context(|| format!("cannot run {}", exe.display()))?;
    match status.code() {
        Some(0) => Ok(()),
        // It said why itself: its status is this command's.
        Some(code) => std::process::exit(code),
        None => anyhow::bail!("{name} ended: {status}"),
    }
}
