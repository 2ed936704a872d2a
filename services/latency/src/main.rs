//! `uvs-latency`: latency stage (network camera model) of a uvs pipeline; a thin main over [`uvs_latency::host::run`].

use clap::Parser;
use std::process::ExitCode;
use uvs_service::ServiceArgs;

#[derive(Parser)]
#[command(
    name = "uvs-latency",
    about = "Latency stage (network camera model) of a uvs pipeline"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::exit("uvs-latency", uvs_latency::host::run(&cli.service))
}
