//! `uvs-replay`: what uvs does with a recording, a binary of its own so that `uvs` never builds
//! MCAP and zstd (`uvs reestimate` runs this binary).

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Re-estimate a recorded uvs run offline with any method.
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
}

fn main() -> ExitCode {
    let cli = match uvs_service::parse_args::<Cli>() {
        Ok(cli) => cli,
        Err(status) => return status,
    };
    match cli.command {
        Command::Reestimate(args) => match uvs_replay::reestimate::run(&args) {
            Ok(report) => {
                print!("{}", report.table());
                println!(
                    "wrote {}/{{reestimate.json,reestimate.csv,prediction.svg}}",
                    args.out.display()
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {}", uvs_service::error_line(&e));
                ExitCode::from(uvs_replay::exit_status(&e))
            }
        },
    }
}
