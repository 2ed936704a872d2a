//! `uvs-controller`: image-based controller of a uvs pipeline; a thin main over [`uvs_controller::host::run`].

use clap::Parser;
use std::process::ExitCode;
use uvs_service::ServiceArgs;

#[derive(Parser)]
#[command(
    name = "uvs-controller",
    about = "Image-based controller of a uvs pipeline"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::exit("uvs-controller", uvs_controller::host::run(&cli.service))
}
