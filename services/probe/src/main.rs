//! `uvs-probe`: the latency probe as a binary of its own (also `uvs probe`).

use clap::Parser;
use std::process::ExitCode;

/// Attach to a running uvs pipeline and measure every hop.
#[derive(Parser)]
#[command(name = "uvs-probe", version)]
struct Cli {
    #[command(flatten)]
    args: uvs_probe::host::ProbeArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::init_logging();
    match uvs_probe::host::run(&cli.args) {
        Ok(report) => {
            print!("{}", report.table());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("uvs-probe: error: {e:#}");
            ExitCode::from(uvs_probe::host::exit_status(&e))
        }
    }
}
