//! `uvs-robot-ros2-bench` (what `uvs bench ros2` runs): see [`uvs_robot_ros2::bench`].

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "uvs-robot-ros2-bench",
    about = "The DDS round trip between the ROS 2 robot bridge (ros2-client on RustDDS) and Cyclone DDS (Python), in a network namespace"
)]
struct Cli {
    #[command(subcommand)]
    end: Option<End>,
    /// Twists measured (after 20 of warm-up).
    #[arg(long, default_value_t = 500)]
    samples: usize,
    /// A Twist every this many ms (the bridge sends one a period).
    #[arg(long, default_value_t = 20)]
    pace_ms: u64,
    /// Python 3 with cyclonedds (default: $UVS_PYTHON, else python3).
    #[arg(long)]
    python: Option<String>,
    /// The peer's script.
    #[arg(long, default_value = "scripts/fake_robot.py")]
    script: PathBuf,
    /// Also write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Subcommand)]
enum End {
    /// The bridge's end, inside the namespace (started by the bench).
    #[command(hide = true)]
    BridgeEnd {
        #[arg(long)]
        samples: usize,
        #[arg(long)]
        pace_ms: u64,
    },
}

fn run(cli: Cli) -> Result<()> {
    use uvs_robot_ros2::bench;
    if let Some(End::BridgeEnd { samples, pace_ms }) = cli.end {
        return bench::bridge_end(samples, Duration::from_millis(pace_ms));
    }
    if !(10..=100_000).contains(&cli.samples) {
        return Err(uvs_service::UsageError(format!(
            "--samples {}: allowed 10 ..= 100000",
            cli.samples
        ))
        .into());
    }
    if !(1..=10_000).contains(&cli.pace_ms) {
        return Err(uvs_service::UsageError(format!(
            "--pace-ms {}: allowed 1 ..= 10000",
            cli.pace_ms
        ))
        .into());
    }
    let python = cli
        .python
        .or_else(|| std::env::var("UVS_PYTHON").ok())
        .unwrap_or_else(|| "python3".into());
    let exe = std::env::current_exe()?;
    let report = bench::run(
        &exe,
        &python,
        &cli.script,
        cli.samples,
        Duration::from_millis(cli.pace_ms),
    )?;
    print!("{}", bench::table(&report));
    if let Some(path) = &cli.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")?;
    }
    Ok(())
}

fn main() -> ExitCode {
    uvs_service::init_logging();
    uvs_service::exit("uvs-robot-ros2-bench", run(Cli::parse()))
}
