//! `uvs-replay`: what uvs does with a recording, a binary of its own so that `uvs` never builds
//! MCAP and zstd (`uvs reestimate` and `uvs replay` run this binary, and a replay's supervisor
//! its stand-ins, `uvs-replay serve odometry|camera`).

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Re-estimate a recorded uvs run offline with any method, or replay it into a pipeline.
#[derive(Parser)]
#[command(name = "uvs-replay", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run methods open loop over a recording's frames and odometry, and score them.
    Reestimate(uvs_replay::reestimate::ReestimateArgs),
    /// Replay a recording into a live pipeline (runs `uvs run --replay`).
    Replay(uvs_replay::replay::ReplayArgs),
    /// A replay's stand-in for the odometry or the camera (started by the supervisor).
    Serve(uvs_replay::serve::ServeArgs),
}

fn main() -> ExitCode {
    let cli = match uvs_service::parse_args::<Cli>() {
        Ok(cli) => cli,
        Err(status) => return status,
    };
    let failed = |e: anyhow::Error| {
        eprintln!("error: {}", uvs_service::error_line(&e));
        ExitCode::from(uvs_replay::exit_status(&e))
    };
    match cli.command {
        Command::Replay(args) => match uvs_replay::replay::command(&args) {
            Ok(mut cmd) => {
                use std::os::unix::process::CommandExt;
                let e = cmd.exec();
                failed(anyhow::anyhow!("cannot run uvs run: {e}"))
            }
            Err(e) => failed(e),
        },
        Command::Serve(args) => {
            let name = match args.stand {
                uvs_replay::serve::Stand::Odometry => "odometry",
                uvs_replay::serve::Stand::Camera => "camera",
            };
            uvs_service::exit(name, uvs_replay::serve::run(&args))
        }
        Command::Reestimate(args) => match uvs_replay::reestimate::run(&args) {
            Ok(report) => {
                print!("{}", report.table());
                println!(
                    "wrote {}/{{reestimate.json,reestimate.csv,prediction.svg}}",
                    args.out.display()
                );
                ExitCode::SUCCESS
            }
            Err(e) => failed(e),
        },
    }
}
