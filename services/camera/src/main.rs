//! `uvs-camera`: simulated camera of a uvs pipeline; a thin main over [`uvs_camera::host::run`].

use clap::Parser;
use std::process::ExitCode;
use uvs_service::ServiceArgs;

#[derive(Parser)]
#[command(name = "uvs-camera", about = "Simulated camera of a uvs pipeline")]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::exit("uvs-camera", uvs_camera::host::run(&cli.service))
}
