//! `uvs-odometry`: robot plant and odometry of a uvs pipeline; a thin main over [`uvs_odometry::host::run`].

use clap::Parser;
use std::process::ExitCode;
use uvs_service::ServiceArgs;

#[derive(Parser)]
#[command(
    name = "uvs-odometry",
    about = "Robot plant and odometry of a uvs pipeline"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::exit("uvs-odometry", uvs_odometry::host::run(&cli.service))
}
