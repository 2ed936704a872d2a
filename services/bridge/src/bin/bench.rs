//! `uvs-bridge-bench` (what `uvs bench bridge` runs): see [`uvs_bridge::bench`].

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "uvs-bridge-bench",
    about = "One-way latency over Zenoh and TCP, on loopback and across network namespaces, beside uvs-bus; JPEG per frame"
)]
struct Cli {
    #[command(subcommand)]
    peer: Option<Peer>,
    /// Samples per measurement (after warm-up).
    #[arg(long, default_value_t = 200)]
    samples: usize,
    /// Also write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Measure loopback only (no network namespaces).
    #[arg(long)]
    no_namespaces: bool,
    /// The scenario whose scene the frames show.
    #[arg(long, default_value = "configs/two-hosts.toml")]
    config: PathBuf,
}

#[derive(Subcommand)]
enum Peer {
    /// One side of a measurement (started by the bench).
    #[command(hide = true)]
    Peer {
        /// recv or send.
        role: String,
        #[arg(long)]
        transport: String,
        #[arg(long, default_value = "")]
        endpoint: String,
        #[arg(long, default_value = "")]
        prefix: String,
        #[arg(long)]
        count: usize,
        #[arg(long)]
        payload: PathBuf,
        #[arg(long, default_value_t = 5000)]
        pace_us: u64,
    },
}

fn run(cli: Cli) -> Result<()> {
    use uvs_bridge::bench;
    if let Some(Peer::Peer {
        role,
        transport,
        endpoint,
        prefix,
        count,
        payload,
        pace_us,
    }) = cli.peer
    {
        let bytes = bench::read_payload(&payload)?;
        return match role.as_str() {
            "recv" => bench::recv(&transport, &endpoint, &prefix, bytes.len(), count),
            "send" => bench::send(
                &transport,
                &endpoint,
                &prefix,
                &bytes,
                count,
                std::time::Duration::from_micros(pace_us),
            ),
            other => anyhow::bail!("peer role {other:?}: recv or send"),
        };
    }
    if cli.samples < 10 {
        return Err(
            uvs_service::UsageError(format!("--samples {}: at least 10", cli.samples)).into(),
        );
    }
    let exe = std::env::current_exe()?;
    let report = bench::run(&exe, &cli.config, cli.samples, !cli.no_namespaces)?;
    print!("{}", bench::table(&report));
    if let Some(path) = &cli.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")?;
    }
    Ok(())
}

fn main() -> ExitCode {
    uvs_service::init_logging();
    uvs_service::exit("uvs-bridge-bench", run(Cli::parse()))
}
