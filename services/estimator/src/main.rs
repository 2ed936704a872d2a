//! `uvs-estimator`: jacobian estimator and delay compensation of a uvs pipeline; a thin main over [`uvs_estimator::host::run`].

use clap::Parser;
use std::process::ExitCode;
use uvs_service::ServiceArgs;

#[derive(Parser)]
#[command(
    name = "uvs-estimator",
    about = "Jacobian estimator and delay compensation of a uvs pipeline"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::exit("uvs-estimator", uvs_estimator::host::run(&cli.service))
}
