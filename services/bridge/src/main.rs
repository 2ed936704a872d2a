//! `uvs-bridge`: the bridge of one host of a pipeline that spans hosts; a thin main over
//! [`uvs_bridge::host::run`].

use clap::Parser;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "uvs-bridge",
    about = "Bridge between the hosts of a uvs pipeline: iceoryx2 here, Zenoh between hosts"
)]
struct Cli {
    #[command(flatten)]
    bridge: uvs_bridge::host::BridgeArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    uvs_service::exit("uvs-bridge", uvs_bridge::host::run(&cli.bridge))
}
