//! `uvs`: uncalibrated visual servoing with a delayed network camera.
//!
//! * `uvs sim CONFIG`: runs a scenario's methods over its seeds in one process (lock-step) and
//!   writes steps.csv, summary.json, trajectory.svg and error.svg;
//! * `uvs sweep CONFIG --delays 0..=6`: the same over a grid of delays, writes sweep.json,
//!   sweep.csv and sweep.svg.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use uvs_config::{ConfigError, Scenario};
use uvs_core::delay::Method;
use uvs_supervisor::lockstep::{SimError, run_batch};
use uvs_supervisor::output::{
    SweepRow, delay_table, measured_delays, method_summaries, write_sim, write_sweep,
};
use uvs_supervisor::pipeline::{Launch, ServiceExe, current_exe, run_pipeline};

#[derive(Parser)]
#[command(
    name = "uvs",
    version,
    about = "Uncalibrated visual servoing with a delayed network camera"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario in one process (lock-step) and write steps.csv, summary.json and figures.
    Sim(SimArgs),
    /// Run a scenario over a grid of delays and write sweep.json, sweep.csv and sweep.svg.
    Sweep(SweepArgs),
    /// Run a scenario as a multi-process pipeline over iceoryx2 shared memory.
    Run(RunArgs),
    /// Attach to a running pipeline and measure every hop (the latency probe).
    Probe(uvs_probe::host::ProbeArgs),
    /// Measure the pipeline (`uvs bench idle`).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Run one pipeline service in this process (what `uvs run` starts).
    Service {
        /// odometry, camera, latency, features, estimator or controller.
        name: String,
        #[command(flatten)]
        args: uvs_service::ServiceArgs,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// One-way latency of 64 B, 640×480 and 1920×1080×3 payloads over uvs-bus, raw iceoryx2, a
    /// Unix socket and a crossbeam channel, blocking and spinning.
    Ipc {
        /// Also write the rows as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Only this transport (uvs-bus, iceoryx2, unix-socket, crossbeam).
        #[arg(long)]
        only: Option<String>,
        /// Rounds: every combination is measured once per round, interleaved; the report gives
        /// medians over the rounds.
        #[arg(long, default_value_t = 3)]
        rounds: usize,
        /// Samples per combination and round, the first 50 dropped as warm-up.
        #[arg(long, default_value_t = uvs_supervisor::ipc::SAMPLES)]
        samples: usize,
        /// Leave both ends where the scheduler puts them (default: sender on core 0, receiver
        /// on core 1, so placement does not vary between measurements; unpinned, a blocked
        /// receiver is often woken on the sender's core, which is faster on this VM).
        #[arg(long)]
        no_pin: bool,
    },
    /// The receiving side of `uvs bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer {
        transport: String,
        wait: String,
        bytes: usize,
        count: usize,
        name: String,
        /// `pinned` or `free`.
        placement: String,
    },
    /// One service's real process alone, driven from a recorded run: compute, transport,
    /// throughput.
    Stage {
        /// odometry, camera, latency, features, estimator or controller.
        name: String,
        /// The scenario the recording and the service use.
        #[arg(long, default_value = "configs/paper-ring.toml")]
        config: PathBuf,
        /// Inputs per second.
        #[arg(long, conflicts_with = "max", default_value_t = 100.0)]
        rate: f64,
        /// As fast as the stage goes (two inputs in flight).
        #[arg(long)]
        max: bool,
        /// How long to drive it, s.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        #[command(flatten)]
        out: BenchArgs,
    },
    /// A real-time pipeline with no injected delay, without and with the probe: end to end,
    /// hop by hop, against raw iceoryx2 and the stages' compute.
    Pipeline {
        /// The pipeline config.
        #[arg(default_value = "configs/paper-ring-realtime.toml")]
        config: PathBuf,
        /// Robot and camera rate, Hz.
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        /// Length of each run, s.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// Runs without and with the probe, alternating: this many of each.
        #[arg(long, default_value_t = 1)]
        pairs: usize,
        #[command(flatten)]
        out: BenchArgs,
    },
    /// How late this machine wakes a sleeping thread, per core (cyclictest's measure): the
    /// floor under every hop of a blocking pipeline.
    Wakeup {
        /// Between wake-ups, µs.
        #[arg(long, default_value_t = 1000.0)]
        interval_us: f64,
        /// Per core and timer slack, s.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// Also write the rows as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// CPU use of a real-time pipeline while it runs and while its camera is paused (SIGSTOP).
    Idle {
        /// The pipeline config (run in real time).
        config: PathBuf,
        /// Length of each measuring window, s.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        #[command(flatten)]
        out: BenchArgs,
    },
}

/// What the config-driven benches share.
#[derive(Args)]
struct BenchArgs {
    /// Override a config key (repeatable; applied after the bench's own), e.g.
    /// --set 'run.features="image"'.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args)]
struct RunArgs {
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
}

#[derive(Args)]
struct Common {
    /// The scenario TOML file.
    config: PathBuf,
    /// Base estimator: broyden, rls or kalman (sets estimator.kind).
    #[arg(long)]
    estimator: Option<String>,
    /// Number of seeds (sets run.seeds).
    #[arg(long)]
    seeds: Option<u64>,
    /// Override a config key, e.g. --set controller.gain=0.5 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Worker threads (default: available cores).
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args)]
struct SimArgs {
    #[command(flatten)]
    common: Common,
    /// Methods to run (repeatable; default: the config's run.methods).
    #[arg(long = "method", value_name = "M")]
    methods: Vec<Method>,
    /// Camera delay h in ticks (sets run.delay_ticks).
    #[arg(long, allow_negative_numbers = true)]
    delay: Option<i64>,
    /// Output directory (default: runs/<config name>).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct SweepArgs {
    #[command(flatten)]
    common: Common,
    /// Delays to sweep, as A..=B, A..B or a comma list.
    #[arg(long, default_value = "0..=6")]
    delays: String,
    /// Methods (repeatable or comma-separated; default: the config's run.methods).
    #[arg(long = "methods", value_name = "M", value_delimiter = ',')]
    methods: Vec<Method>,
    /// Output directory (default: runs/<config name>-sweep).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// A user error that exits with status 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct UsageError(String);

fn overrides(common: &Common, methods: &[Method], delay: Option<i64>) -> Vec<String> {
    let mut o = Vec::new();
    if let Some(e) = &common.estimator {
        o.push(format!("estimator.kind={e:?}"));
    }
    if let Some(n) = common.seeds {
        o.push(format!("run.seeds={n}"));
    }
    if let Some(h) = delay {
        o.push(format!("run.delay_ticks={h}"));
    }
    if !methods.is_empty() {
        let list: Vec<String> = methods.iter().map(|m| format!("{:?}", m.name())).collect();
        o.push(format!("run.methods=[{}]", list.join(",")));
    }
    o.extend(common.set.iter().cloned());
    o
}

fn load(common: &Common, methods: &[Method], delay: Option<i64>) -> Result<Scenario> {
    Scenario::load(&common.config, &overrides(common, methods, delay))
        .map_err(|e| UsageError(e.to_string()).into())
}

fn threads(common: &Common) -> usize {
    common
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

fn default_out(config: &Path, suffix: &str) -> PathBuf {
    let stem = config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    PathBuf::from("runs").join(format!("{stem}{suffix}"))
}

fn sim_error(e: SimError) -> anyhow::Error {
    match e {
        SimError::Config(c) => UsageError(c.to_string()).into(),
        SimError::Compensator(c) => UsageError(c.to_string()).into(),
    }
}

fn sim(args: SimArgs) -> Result<()> {
    let scenario = load(&args.common, &args.methods, args.delay)?;
    let methods = scenario.run.methods.clone();
    let records =
        run_batch(&scenario, &methods, true, threads(&args.common), &|| {}).map_err(sim_error)?;
    let out = args
        .out
        .unwrap_or_else(|| default_out(&args.common.config, ""));
    let table = write_sim(&out, &scenario, &methods, &records)?;
    print!("{table}");
    println!(
        "wrote {}/{{steps.csv,summary.json,trajectory.svg,error.svg}}",
        out.display()
    );
    Ok(())
}

fn parse_delays(spec: &str) -> Result<Vec<i64>> {
    let bad = || {
        UsageError(format!(
            "--delays {spec}: expected A..=B, A..B or a comma list of ticks ≥ 0"
        ))
    };
    let spec = spec.trim();
    let list: Vec<i64> = if let Some((a, b)) = spec.split_once("..=") {
        let (a, b): (i64, i64) = (
            a.trim().parse().map_err(|_| bad())?,
            b.trim().parse().map_err(|_| bad())?,
        );
        (a..=b).collect()
    } else if let Some((a, b)) = spec.split_once("..") {
        let (a, b): (i64, i64) = (
            a.trim().parse().map_err(|_| bad())?,
            b.trim().parse().map_err(|_| bad())?,
        );
        (a..b).collect()
    } else {
        spec.split(',')
            .map(|s| s.trim().parse().map_err(|_| bad()))
            .collect::<Result<_, _>>()?
    };
    if list.is_empty() || list.iter().any(|&d| d < 0) {
        return Err(bad().into());
    }
    Ok(list)
}

fn sweep(args: SweepArgs) -> Result<()> {
    let delays = parse_delays(&args.delays)?;
    let base = load(&args.common, &args.methods, None)?;
    let methods = base.run.methods.clone();
    // Every delay must be valid for this scenario before any work starts.
    let scenarios: Vec<Scenario> = delays
        .iter()
        .map(|&h| load(&args.common, &args.methods, Some(h)))
        .collect::<Result<_>>()?;
    let total = (scenarios.len() * methods.len()) as u64 * base.run.seeds;
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed} elapsed, eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = std::time::Instant::now();
    let mut rows = Vec::new();
    for scenario in &scenarios {
        let records = run_batch(scenario, &methods, false, threads(&args.common), &|| {
            bar.inc(1)
        })
        .map_err(sim_error)?;
        for (method, summary) in method_summaries(&methods, &records) {
            rows.push(SweepRow {
                delay: scenario.delay(),
                method,
                summary,
            });
        }
    }
    bar.finish_and_clear();
    let out = args
        .out
        .unwrap_or_else(|| default_out(&args.common.config, "-sweep"));
    write_sweep(&out, &base, &rows)?;
    println!(
        "{:>5} {:<12} {:>10} {:>10} {:>9}",
        "delay", "method", "steady_mm", "J_relerr", "diverged"
    );
    for r in &rows {
        println!(
            "{:>5} {:<12} {:>10} {:>10} {:>6}/{}",
            r.delay,
            r.method,
            uvs_report::cell(r.summary.steady_rms_mm, 2),
            uvs_report::cell(r.summary.jacobian_rel_err_median, 4),
            r.summary.diverged_runs,
            r.summary.runs
        );
    }
    println!(
        "{} runs in {:.2} s; wrote {}/{{sweep.json,sweep.csv,sweep.svg}}",
        total,
        started.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

/// The probe's end-to-end row in one line.
fn probe_line(report: &serde_json::Value) -> String {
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

fn run(args: RunArgs) -> Result<()> {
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
    if args.probe {
        std::fs::create_dir_all(&out)
            .map_err(|e| UsageError(format!("cannot create {}: {e}", out.display())))?;
    }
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
        ready_timeout: std::time::Duration::from_secs(10),
        probe: args.probe.then(|| out.join("probe.json")),
    };
    let started = std::time::Instant::now();
    let records = run_pipeline(&scenario, &methods, &launch).map_err(|e| {
        match e.downcast_ref::<uvs_supervisor::pipeline::PipelineError>() {
            Some(p) => UsageError(p.to_string()).into(),
            None => e,
        }
    })?;
    let table = write_sim(&out, &scenario, &methods, &records)?;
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
    println!(
        "{} runs through the pipeline in {:.2} s; wrote {}/{{steps.csv,summary.json,trajectory.svg,error.svg}}",
        records.len(),
        started.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

/// Prints a bench's table and, if asked, writes its report as JSON.
fn print_report(table: &str, report: &impl serde::Serialize, json: Option<&Path>) -> Result<()> {
    print!("{table}");
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(report)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

fn check_duration(duration: f64) -> Result<()> {
    if duration > 0.0 && duration <= 3600.0 {
        Ok(())
    } else {
        Err(UsageError(format!("--duration {duration}: allowed 0 < s ≤ 3600")).into())
    }
}

fn bench(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Ipc {
            json,
            only,
            rounds,
            samples,
            no_pin,
        } => {
            use uvs_supervisor::ipc::{TRANSPORTS, WARMUP};
            if !(1..=100).contains(&rounds) {
                return Err(UsageError(format!("--rounds {rounds}: allowed 1 ..= 100")).into());
            }
            let fewest = WARMUP + 10;
            if !(fewest..=100_000).contains(&samples) {
                return Err(UsageError(format!(
                    "--samples {samples}: allowed {fewest} ..= 100000"
                ))
                .into());
            }
            if let Some(o) = only.as_deref()
                && !TRANSPORTS.contains(&o)
            {
                return Err(
                    UsageError(format!("--only {o}: allowed {}", TRANSPORTS.join(", "))).into(),
                );
            }
            let (exe, _) = current_exe()?;
            let report = uvs_supervisor::ipc::run(&exe, only.as_deref(), rounds, samples, !no_pin)?;
            print_report(
                &uvs_supervisor::ipc::table(&report),
                &report,
                json.as_deref(),
            )
        }
        BenchCommand::IpcPeer {
            transport,
            wait,
            bytes,
            count,
            name,
            placement,
        } => uvs_supervisor::ipc::peer(
            &transport,
            &wait,
            bytes,
            count,
            &name,
            placement == "pinned",
        ),
        BenchCommand::Stage {
            name,
            config,
            rate,
            max,
            duration,
            out: BenchArgs { set, json },
        } => {
            check_duration(duration)?;
            if !uvs_supervisor::stage::stages().contains(&name.as_str()) {
                return Err(UsageError(format!(
                    "unknown stage {name:?}: allowed {}",
                    uvs_supervisor::stage::stages().join(", ")
                ))
                .into());
            }
            let rate_allowed = rate > 0.0 && rate <= 100_000.0;
            if !max && !rate_allowed {
                return Err(UsageError(format!("--rate {rate}: allowed 0 < Hz ≤ 100000")).into());
            }
            Scenario::load(&config, &set).map_err(|e| UsageError(e.to_string()))?;
            let (exe, _) = current_exe()?;
            let report = uvs_supervisor::stage::run(&uvs_supervisor::stage::StageBench {
                stage: name,
                config,
                overrides: set,
                pace: if max {
                    uvs_supervisor::stage::Pace::Max
                } else {
                    uvs_supervisor::stage::Pace::Rate(rate)
                },
                duration: std::time::Duration::from_secs_f64(duration),
                exe,
            })?;
            print_report(&report.table(), &report, json.as_deref())
        }
        BenchCommand::Pipeline {
            config,
            rate,
            duration,
            pairs,
            out: BenchArgs { set, json },
        } => {
            check_duration(duration)?;
            if !(rate > 0.0 && rate <= 10_000.0) {
                return Err(UsageError(format!("--rate {rate}: allowed 0 < Hz ≤ 10000")).into());
            }
            if !(1..=20).contains(&pairs) {
                return Err(UsageError(format!("--pairs {pairs}: allowed 1 ..= 20")).into());
            }
            Scenario::load(&config, &set).map_err(|e| UsageError(e.to_string()))?;
            let (exe, _) = current_exe()?;
            let report = uvs_supervisor::bench::pipeline(&uvs_supervisor::bench::PipelineBench {
                config,
                overrides: set,
                rate_hz: rate,
                duration: std::time::Duration::from_secs_f64(duration),
                pairs,
                exe,
            })?;
            print_report(&report.table(), &report, json.as_deref())
        }
        BenchCommand::Wakeup {
            interval_us,
            duration,
            json,
        } => {
            check_duration(duration)?;
            if !(10.0..=1e6).contains(&interval_us) {
                return Err(UsageError(format!(
                    "--interval-us {interval_us}: allowed 10 ..= 1000000"
                ))
                .into());
            }
            let report = uvs_supervisor::wakeup::run(
                std::time::Duration::from_secs_f64(interval_us / 1e6),
                std::time::Duration::from_secs_f64(duration),
            )?;
            print_report(&report.table(), &report, json.as_deref())
        }
        BenchCommand::Idle {
            config,
            duration,
            out: BenchArgs { set, json },
        } => {
            check_duration(duration)?;
            Scenario::load(&config, &set).map_err(|e| UsageError(e.to_string()))?;
            let (exe, _) = current_exe()?;
            let report = uvs_supervisor::bench::idle(
                &exe,
                &config,
                &set,
                std::time::Duration::from_secs_f64(duration),
            )?;
            print_report(&report.table(), &report, json.as_deref())
        }
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    if let Command::Service { name, args } = &cli.command {
        let label = format!("uvs-{name}");
        let result = match name.as_str() {
            "odometry" => uvs_odometry::host::run(args),
            "camera" => uvs_camera::host::run(args),
            "latency" => uvs_latency::host::run(args),
            "features" => uvs_features::host::run(args),
            "estimator" => uvs_estimator::host::run(args),
            "controller" => uvs_controller::host::run(args),
            other => Err(uvs_service::UsageError(format!(
                "unknown service {other:?}: allowed odometry, camera, latency, features, estimator, controller"
            ))
            .into()),
        };
        return uvs_service::exit(&label, result);
    }
    let result = match cli.command {
        Command::Sim(a) => sim(a),
        Command::Sweep(a) => sweep(a),
        Command::Run(a) => run(a),
        Command::Bench(b) => bench(b),
        Command::Probe(a) => match uvs_probe::host::run(&a) {
            Ok(report) => {
                print!("{}", report.table());
                Ok(())
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                return ExitCode::from(uvs_probe::host::exit_status(&e));
            }
        },
        Command::Service { .. } => Ok(()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(u) = e.downcast_ref::<UsageError>() {
                eprintln!("error: {u}");
                ExitCode::from(2)
            } else if let Some(c) = e.downcast_ref::<ConfigError>() {
                eprintln!("error: {c}");
                ExitCode::from(2)
            } else {
                eprintln!("error: {e:#}");
                ExitCode::from(1)
            }
        }
    }
}
