//! `uvs-features`: feature extraction of a uvs pipeline; a thin main over [`uvs_features::host::run`].

use clap::Parser;
use std::process::ExitCode;
use uvs_service::ServiceArgs;

#[derive(Parser)]
#[command(name = "uvs-features", about = "Feature extraction of a uvs pipeline")]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::exit("uvs-features", uvs_features::host::run(&cli.service))
}
