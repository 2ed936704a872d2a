//! `uvs-recorder`: the recorder and the reader of recordings, a binary of its own so that `uvs`
//! never builds MCAP and zstd (`uvs record` and `uvs mcap` run this binary).

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Record a running uvs pipeline into an MCAP file, and read recordings.
#[derive(Parser)]
#[command(name = "uvs-recorder", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Attach to a running pipeline and record every topic into an MCAP file.
    Record(uvs_recorder::RecordArgs),
    /// What an MCAP recording holds: `info FILE`, `export FILE --topic T`.
    #[command(subcommand)]
    Mcap(uvs_recorder::mcap::McapCommand),
}

fn main() -> ExitCode {
    let cli = match uvs_service::parse_args::<Cli>() {
        Ok(cli) => cli,
        Err(status) => return status,
    };
    uvs_service::init_logging();
    match cli.command {
        Command::Record(args) => match uvs_recorder::run(&args) {
            Ok(report) => {
                if !args.quiet {
                    print!("{}", report.table());
                }
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {}", uvs_service::error_line(&e));
                ExitCode::from(uvs_recorder::exit_status(&e))
            }
        },
        Command::Mcap(c) => match uvs_recorder::mcap::run(c) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(if e.is_bad_input() { 2 } else { 1 })
            }
        },
    }
}
