//! `uvs`: uncalibrated visual servoing with a delayed network camera. The command line only:
//! it parses the arguments, dispatches to the crates that do the work, and prints their tables.
//!
//! * `uvs sim CONFIG`: a scenario's methods over its seeds in one process (lock-step, through
//!   `uvs-inprocess`); writes steps.csv, summary.json, trajectory.svg and error.svg;
//! * `uvs sweep CONFIG --delays 0..=6`: the same over a grid of delays; writes sweep.json,
//!   sweep.csv and sweep.svg;
//! * `uvs run CONFIG`: the scenario as a multi-process pipeline (`uvs-supervisor`); writes the
//!   same files as `uvs sim`, byte-identical in lock-step;
//! * `uvs probe --prefix P`: the latency probe on a running pipeline (`uvs-probe`);
//! * `uvs record --prefix P --out FILE.mcap`: the recorder on a running pipeline, and `uvs mcap
//!   info | export`: what a recording holds; both run the `uvs-recorder` binary beside `uvs`
//!   (its own, so that `uvs` never builds MCAP and zstd);
//! * `uvs bench ipc | wakeup | stage | pipeline | idle`: the benchmarks (`uvs-bench`);
//! * `uvs service NAME`: one service of a pipeline in this process (what `uvs run` starts).

mod args;
mod bench;
mod run;
mod sim;

use args::UsageError;
use bench::BenchCommand;
use clap::{Parser, Subcommand};
use run::RunArgs;
use sim::{SimArgs, SweepArgs};
use std::process::ExitCode;
use uvs_config::ConfigError;

#[derive(Parser)]
#[command(
    name = "uvs",
    version,
    about = "Uncalibrated visual servoing with a delayed network camera"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario in one process (lock-step) and write steps.csv, summary.json and figures.
    Sim(SimArgs),
    /// Run a scenario over a grid of delays and write sweep.json, sweep.csv and sweep.svg.
    Sweep(SweepArgs),
    /// Run a scenario as a multi-process pipeline over iceoryx2 shared memory.
    Run(RunArgs),
    /// Attach to a running pipeline and measure every hop (the latency probe).
    Probe(uvs_probe::host::ProbeArgs),
    /// Attach to a running pipeline and record every topic into an MCAP file (runs
    /// `uvs-recorder record`: cargo build --release -p uvs-recorder).
    #[command(disable_help_flag = true)]
    Record {
        /// `uvs-recorder record`'s arguments (--help lists them).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// What an MCAP recording holds: `info FILE`, `export FILE --topic T` (runs `uvs-recorder
    /// mcap`).
    #[command(disable_help_flag = true)]
    Mcap {
        /// `uvs-recorder mcap`'s arguments (--help lists them).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Run methods open loop over a recording's frames and odometry and score them: prediction
    /// against later frames, Ĵ against image changes and the true J (runs `uvs-replay
    /// reestimate`: cargo build --release -p uvs-replay).
    #[command(disable_help_flag = true)]
    Reestimate {
        /// `uvs-replay reestimate`'s arguments (--help lists them).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Replay a recording into a live pipeline: its odometry and camera published in place of
    /// those services, the other stages as usual (runs `uvs-replay replay`: cargo build
    /// --release -p uvs-replay).
    #[command(disable_help_flag = true)]
    Replay {
        /// `uvs-replay replay`'s arguments (--help lists them).
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Measure the pipeline (`uvs bench idle`).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Serve a scenario's rendered scene as an MJPEG stream (a stand-in IP camera for
    /// `camera.source = { kind = "mjpeg" }`); the scene follows the robot of the pipeline
    /// running under --prefix.
    CameraServer(CameraServerArgs),
    /// Run one pipeline service in this process (what `uvs run` starts).
    Service {
        /// odometry, camera, latency, features, estimator or controller.
        name: String,
        #[command(flatten)]
        args: uvs_service::ServiceArgs,
    },
}

fn main() -> ExitCode {
    uvs_service::init_logging();
    let cli = Cli::parse();
    if let Command::Service { name, args } = &cli.command {
        let label = format!("uvs-{name}");
        let result = match name.as_str() {
            "odometry" => uvs_odometry::host::run(args),
            "camera" => uvs_camera::host::run(args),
            "latency" => uvs_latency::host::run(args),
            "features" => uvs_features::host::run(args),
            "estimator" => uvs_estimator::host::run(args),
            "controller" => uvs_controller::host::run(args),
            other => Err(uvs_service::UsageError(format!(
                "unknown service {other:?}: allowed odometry, camera, latency, features, estimator, controller"
            ))
            .into()),
        };
        return uvs_service::exit(&label, result);
    }
    let result = match cli.command {
        Command::Sim(a) => sim::sim(a),
        Command::Sweep(a) => sim::sweep(a),
        Command::Run(a) => run::run(a),
        Command::Bench(b) => bench::bench(b),
        Command::CameraServer(a) => camera_server(a),
        Command::Probe(a) => match uvs_probe::host::run(&a) {
            Ok(report) => {
                print!("{}", report.table());
                Ok(())
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                return ExitCode::from(uvs_probe::host::exit_status(&e));
            }
        },
        Command::Record { args } => return beside("uvs-recorder", "record", &args),
        Command::Mcap { args } => return beside("uvs-recorder", "mcap", &args),
        Command::Reestimate { args } => return beside("uvs-replay", "reestimate", &args),
        Command::Replay { args } => return beside("uvs-replay", "replay", &args),
        Command::Service { .. } => Ok(()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(early) = e.downcast_ref::<run::EndedEarly>() {
                eprintln!("error: {early}");
                ExitCode::from(match early.status {
                    uvs_report::BatchStatus::Interrupted => 130,
                    _ => 1,
                })
            } else if let Some(part) = e.downcast_ref::<run::PartEnded>() {
                eprintln!("error: {part}");
                ExitCode::from(match part.status {
                    uvs_report::BatchStatus::Interrupted => 130,
                    _ => 1,
                })
            } else if let Some(u) = e.downcast_ref::<UsageError>() {
                eprintln!("error: {u}");
                ExitCode::from(2)
            } else if let Some(c) = e.downcast_ref::<ConfigError>() {
                eprintln!("error: {c}");
                ExitCode::from(2)
            } else {
                eprintln!("error: {e:#}");
                ExitCode::from(1)
            }
        }
    }
}

/// Runs `BINARY SUBCOMMAND ARGS` from beside this executable in its place (a command whose
/// dependencies `uvs` itself does not build); one line and status 2 if it is not there.
fn beside(binary: &str, subcommand: &str, args: &[std::ffi::OsString]) -> ExitCode {
    use std::os::unix::process::CommandExt;
    let exe = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join(binary)));
    let Some(exe) = exe.filter(|e| e.exists()) else {
        eprintln!(
            "error: uvs {subcommand} runs {binary}, which is not beside uvs: cargo build --release -p {binary}"
        );
        return ExitCode::from(2);
    };
    let e = std::process::Command::new(&exe)
        .arg(subcommand)
        .args(args)
        .exec();
    eprintln!("error: cannot run {}: {e}", exe.display());
    ExitCode::from(1)
}

#[derive(clap::Args)]
struct CameraServerArgs {
    /// The scenario TOML file (its camera, scene and pipeline.camera_period_ms).
    config: std::path::PathBuf,
    /// Where to listen, e.g. 127.0.0.1:8081 (port 0: any free port; the address is printed).
    #[arg(long)]
    listen: String,
    /// The iceoryx2 prefix of the pipeline whose robot the scene follows (uvs run --prefix).
    #[arg(long, default_value = "uvs")]
    prefix: String,
    /// JPEG quality, 1-100.
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    quality: u8,
    /// Override a config key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

fn camera_server(a: CameraServerArgs) -> anyhow::Result<()> {
    let scenario = uvs_config::Scenario::load(&a.config, &a.set)
        .map_err(|e| args::UsageError(e.to_string()))?;
    uvs_camera::server::serve(&scenario, &a.prefix, &a.listen, a.quality, |addr| {
        use std::io::Write;
        println!("serving http://{addr}/stream");
        let _ = std::io::stdout().flush();
    })
}
