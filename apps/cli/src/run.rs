//! `uvs run`: a scenario as a multi-process pipeline, through the supervisor.

use crate::args::{Common, UsageError, default_out, load, overrides, prepare_out};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use uvs_core::delay::Method;
use uvs_report::{BatchStatus, delay_table, measured_delays, write_sim};
use uvs_supervisor::{
    FaultSpec, Launch, PipelineOutcome, ServiceExe, check_launch, current_exe, run_pipeline,
};

#[derive(Args)]
pub struct RunArgs {
    #[command(flatten)]
    common: Common,
    /// Methods to run (repeatable; default: the config's run.methods).
    #[arg(long = "method", value_name = "M")]
    methods: Vec<Method>,
    /// Camera delay h in ticks (sets run.delay_ticks).
    #[arg(long, allow_negative_numbers = true)]
    delay: Option<i64>,
    /// The run's iceoryx2 prefix (default: one of its own).
    #[arg(long)]
    prefix: Option<String>,
    /// Output directory (default: runs/<config name>-run).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Start the standalone service binaries (uvs-camera, …) next to uvs instead of
    /// `uvs service NAME`.
    #[arg(long)]
    service_binaries: bool,
    /// Attach the latency probe for the whole run; it writes DIR/probe.json.
    #[arg(long)]
    probe: bool,
    /// Record the whole run into this MCAP file (`uvs record` attached beside the pipeline).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Replay this recording: `uvs-replay`'s stand-ins publish its odometry and camera in place
    /// of those services (what `uvs replay FILE.mcap` runs; it sets the config, the runs and
    /// the steps from the file).
    #[arg(long, value_name = "FILE.mcap")]
    replay: Option<PathBuf>,
    /// A real-time replay publishes the recorded ticks this many times as fast as recorded.
    #[arg(long, default_value_t = 1.0, requires = "replay")]
    replay_rate: f64,
    /// Inject a fault in the first run: SERVICE@TICK[:kill|:stop=MS|:term] sends SIGKILL (the
    /// default), SIGSTOP then SIGCONT after MS, or SIGTERM to the service when the robot's
    /// clock reaches TICK (repeatable). summary.json lists every fault and restart.
    #[arg(long = "fault", value_name = "SERVICE@TICK[:KIND]")]
    faults: Vec<String>,
    /// A pipeline across hosts ([hosts], pipeline.hosts): the host this is (default: the
    /// supervisor's). On another host, `uvs run` starts that host's bridge and services and
    /// follows the supervisor's host until it says EXIT; it writes nothing.
    #[arg(long)]
    host: Option<String>,
}

/// The probe's end-to-end row in one line.
pub fn probe_line(report: &serde_json::Value) -> String {
    let rows = report["latencies"].as_array().cloned().unwrap_or_default();
    match rows.iter().find(|r| r["kind"] == "end_to_end") {
        Some(r) => format!(
            "capture → command p50 {:.1} µs, p99 {:.1} µs over {} commands",
            r["p50_us"].as_f64().unwrap_or(f64::NAN),
            r["p99_us"].as_f64().unwrap_or(f64::NAN),
            r["count"]
        ),
        None => "no end-to-end samples".to_owned(),
    }
}

/// This host's name for a pipeline across hosts (`--host`, else the supervisor's host), or
/// `None` on one host.
fn this_host(scenario: &uvs_config::Scenario, arg: Option<&str>) -> Result<Option<String>> {
    if scenario.pipeline.hosts.is_empty() {
        return match arg {
            Some(h) => Err(UsageError(format!(
                "--host {h}: this config runs on one host (it has no pipeline.hosts)"
            ))
            .into()),
            None => Ok(None),
        };
    }
    let host = arg
        .or(scenario.host_of(uvs_config::SUPERVISOR))
        .unwrap_or_default();
    if !scenario.hosts.contains_key(host) {
        let known: Vec<&str> = scenario.hosts.keys().map(String::as_str).collect();
        return Err(UsageError(format!(
            "--host {host}: allowed {} (the config's [hosts])",
            known.join(", ")
        ))
        .into());
    }
    Ok(Some(host.to_owned()))
}

/// Another host's part of a pipeline: its services until the supervisor's host says `EXIT`.
fn follow(scenario: &uvs_config::Scenario, launch: &Launch) -> Result<()> {
    match uvs_supervisor::run_follower(scenario, launch).map_err(|e| {
        match e.downcast_ref::<uvs_supervisor::PipelineError>() {
            Some(p) => UsageError(p.to_string()).into(),
            None => e,
        }
    })? {
        uvs_supervisor::FollowerEnd::Exit => {
            println!("the supervisor's host said EXIT; this host's part is done");
            Ok(())
        }
        uvs_supervisor::FollowerEnd::Interrupted => Err(PartEnded {
            host: launch.host.clone().unwrap_or_default(),
            status: BatchStatus::Interrupted,
            reason: "interrupted (SIGINT or SIGTERM)".into(),
        }
        .into()),
        uvs_supervisor::FollowerEnd::Failed(why) => Err(PartEnded {
            host: launch.host.clone().unwrap_or_default(),
            status: BatchStatus::Failed,
            reason: why,
        }
        .into()),
    }
}

pub fn run(args: RunArgs) -> Result<()> {
    let overrides = overrides(&args.common, &args.methods, args.delay);
    let scenario = load(&args.common, &args.methods, args.delay)?;
    let methods = scenario.run.methods.clone();
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| format!("run{}", std::process::id()));
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_out(&args.common.config, "-run"));
    let host = this_host(&scenario, args.host.as_deref())?;
    let launch = Launch {
        config: args.common.config.clone(),
        overrides,
        prefix,
        services: {
            let (exe, dir) = current_exe()?;
            if args.service_binaries {
                ServiceExe::Binaries(dir)
            } else {
                ServiceExe::SelfExe(exe)
            }
        },
        // Across hosts, the other hosts' bridges may come up later (started by hand).
        ready_timeout: std::time::Duration::from_secs(if host.is_some() { 60 } else { 10 }),
        probe: args.probe.then(|| out.join("probe.json")),
        record: args.record.clone(),
        faults: args
            .faults
            .iter()
            .map(|f| f.parse::<FaultSpec>().map_err(UsageError))
            .collect::<Result<_, _>>()?,
        host: host.clone(),
        replay: args.replay.clone().map(|file| uvs_supervisor::Replay {
            file,
            rate: args.replay_rate,
        }),
    };
    if !(args.replay_rate > 0.0 && args.replay_rate.is_finite()) {
        return Err(UsageError(format!(
            "--replay-rate {}: a rate above 0",
            args.replay_rate
        ))
        .into());
    }
    let main = scenario.host_of(uvs_config::SUPERVISOR);
    if host.is_some() && host.as_deref() != main {
        return follow(&scenario, &launch);
    }
    // Everything a launch can be refused for, then the output folder: before anything starts.
    check_launch(&scenario, &launch).map_err(|e| UsageError(e.to_string()))?;
    if let Some(mcap) = &launch.record {
        writable(mcap).map_err(|e| UsageError(format!("--record {}: {e}", mcap.display())))?;
    }
    prepare_out(&out)?;
    let started = std::time::Instant::now();
    let PipelineOutcome { records, outcome } =
        run_pipeline(&scenario, &methods, &launch).map_err(|e| match e
            .downcast_ref::<uvs_supervisor::PipelineError>()
        {
            Some(p) => UsageError(p.to_string()).into(),
            None => e,
        })?;
    // Whatever ended the batch, what was recorded is written.
    let table = write_sim(&out, &scenario, &methods, &records, &outcome)?;
    for w in &outcome.warnings {
        eprintln!("warning: {w}");
    }
    for f in &outcome.faults {
        let tick = |t: Option<u64>| t.map_or("-".into(), |t| t.to_string());
        println!(
            "fault: {} {} at tick {} ({}): restarted at tick {}, rejoined {}{}, continued {}, recovered {}",
            f.kind,
            f.service,
            f.tick,
            f.exit.as_deref().unwrap_or("no exit"),
            tick(f.restarted_at_tick),
            tick(f.rejoined_at_tick),
            f.replayed_ticks
                .map_or(String::new(), |n| format!(" (replayed {n} ticks, equal)")),
            tick(f.continued_at_tick),
            tick(f.recovered_tick),
        );
    }
    for c in &outcome.clocks {
        println!(
            "clock of host {}: {:+.3} ms ± {:.3} ms relative to this host's ({} exchanges); its stamps were read on this host's clock",
            c.host, c.offset_ms, c.bound_ms, c.exchanges
        );
    }
    if scenario.realtime() {
        let p = &scenario.pipeline;
        println!(
            "real time: robot period {} ms, camera period {} ms, camera delay {} ms ± {} ms, drop {}",
            p.period_ms,
            p.camera_period_ms,
            p.latency.delay_ms,
            p.latency.jitter_ms,
            p.latency.drop
        );
    }
    print!("{table}");
    print!("{}", delay_table(&measured_delays(&methods, &records)));
    if let Some(json) = &launch.probe
        && let Ok(text) = std::fs::read_to_string(json)
        && let Ok(report) = serde_json::from_str::<serde_json::Value>(&text)
    {
        println!("probe: {} (see {})", probe_line(&report), json.display());
    }
    if let Some(mcap) = &launch.record {
        let mb = std::fs::metadata(mcap).map_or(0.0, |m| m.len() as f64 / 1e6);
        println!(
            "recorded: {} ({mb:.1} MB; `uvs mcap info {}` lists it)",
            mcap.display(),
            mcap.display()
        );
    }
    let frames = if records.iter().any(|r| !r.frames.is_empty()) {
        "frames.csv,"
    } else {
        ""
    };
    println!(
        "{} runs through the pipeline in {:.2} s; wrote {}/{{steps.csv,{frames}summary.json,trajectory.svg,error.svg}}",
        records.len(),
        started.elapsed().as_secs_f64(),
        out.display()
    );
    EndedEarly::unless_complete(outcome, records.iter().filter(|r| r.complete).count(), out)
}

/// Can `path` be written? Checked before anything starts (the recorder writes it later): a
/// file that was not there is made and removed again, one that was is left as it is.
fn writable(path: &std::path::Path) -> std::io::Result<()> {
    let existed = path.exists();
    std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)?;
    if !existed {
        std::fs::remove_file(path)?;
    }
    Ok(())
}

/// A batch that ended early; its outputs are written all the same.
#[derive(Debug, thiserror::Error)]
#[error(
    "the batch ended {status:?}: {reason}; {finished} runs ran to their end, all recorded are in {}",
    out.display()
)]
pub struct EndedEarly {
    /// How it ended.
    pub status: BatchStatus,
    /// Why.
    pub reason: String,
    /// Runs that finished.
    pub finished: usize,
    /// Where the outputs are.
    pub out: PathBuf,
}

impl EndedEarly {
    /// `Ok` for a batch that ended complete, else how it ended, with the `finished` runs'
    /// outputs in `out`.
    pub fn unless_complete(
        outcome: uvs_report::BatchOutcome,
        finished: usize,
        out: PathBuf,
    ) -> Result<()> {
        match outcome.status {
            BatchStatus::Complete => Ok(()),
            status => Err(EndedEarly {
                status,
                reason: outcome.reason.unwrap_or_default(),
                finished,
                out,
            }
            .into()),
        }
    }
}

/// Another host's part of a pipeline ended before the supervisor's host said `EXIT` (exit
/// status 130 if interrupted, else 1).
#[derive(Debug, thiserror::Error)]
#[error("host {host}'s part of the run ended early ({status:?}): {reason}")]
pub struct PartEnded {
    /// This host.
    pub host: String,
    /// How it ended.
    pub status: BatchStatus,
    /// Why.
    pub reason: String,
}
