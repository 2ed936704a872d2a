//! `uvs sim` and `uvs sweep`: a scenario in one process, through the in-process runner.

use crate::args::{Common, UsageError, default_out, load, prepare_out, threads};
use anyhow::Result;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_inprocess::{SimError, run_batch};
use uvs_report::{BatchOutcome, SweepRow, method_summaries, write_sim, write_sweep};

#[derive(Args)]
pub struct SimArgs {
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
    /// Also write every rendered frame as a PNG, DIR/METHOD-seedS/TICK.png (for
    /// `camera.source = { kind = "images", dir = ... }`; rendered features only).
    #[arg(long, value_name = "DIR")]
    frames: Option<PathBuf>,
}

#[derive(Args)]
pub struct SweepArgs {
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

pub fn sim_error(e: SimError) -> anyhow::Error {
    match e {
        SimError::Config(c) => UsageError(c.to_string()).into(),
        SimError::Compensator(c) => UsageError(c.to_string()).into(),
        SimError::Source(c) => UsageError(format!("camera.source: {c}")).into(),
        e @ SimError::RealRobot => UsageError(e.to_string()).into(),
    }
}

/// Runs each (method, seed) again and writes its rendered frames as PNGs under `dir`.
fn write_frames(dir: &std::path::Path, scenario: &Scenario, methods: &[Method]) -> Result<u64> {
    let geometry = scenario.frame_geometry();
    let mut written = 0;
    for &method in methods {
        for i in 0..scenario.run.seeds {
            let seed = scenario.run.seed + i;
            let folder = dir.join(format!("{}-seed{seed}", method.name()));
            std::fs::create_dir_all(&folder)
                .map_err(|e| UsageError(format!("--frames {}: {e}", folder.display())))?;
            let mut failed = None;
            uvs_inprocess::run_lockstep_traced(scenario, method, seed, false, &mut |t| {
                if let (Some(frame), None) = (t.frame, &failed) {
                    let path = folder.join(format!("{:06}.png", t.tick));
                    match uvs_image_dir::write_png(&path, &geometry, frame) {
                        Ok(()) => written += 1,
                        Err(e) => failed = Some(e),
                    }
                }
            })
            .map_err(sim_error)?;
            if let Some(e) = failed {
                return Err(UsageError(format!("--frames: {e}")).into());
            }
        }
    }
    Ok(written)
}

pub fn sim(args: SimArgs) -> Result<()> {
    let scenario = load(&args.common, &args.methods, args.delay)?;
    let methods = scenario.run.methods.clone();
    let out = args
        .out
        .unwrap_or_else(|| default_out(&args.common.config, ""));
    if args.frames.is_some() && scenario.run.features != uvs_config::FeatureSource::Image {
        return Err(UsageError(
            "--frames: run.features = \"direct\" renders no frames (set run.features = \"image\")"
                .into(),
        )
        .into());
    }
    prepare_out(&out)?;
    let records =
        run_batch(&scenario, &methods, true, threads(&args.common), &|| {}).map_err(sim_error)?;
    let mut outcome = BatchOutcome::complete();
    outcome.fail_incomplete_starts(&records);
    let table = write_sim(&out, &scenario, &methods, &records, &outcome)?;
    print!("{table}");
    for w in &outcome.warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "wrote {}/{{steps.csv,summary.json,trajectory.svg,error.svg}}",
        out.display()
    );
    if let Some(dir) = &args.frames {
        let n = write_frames(dir, &scenario, &methods)?;
        println!("wrote {n} frames under {}", dir.display());
    }
    crate::run::EndedEarly::unless_complete(outcome, records.len(), out)
}

pub fn parse_delays(spec: &str) -> Result<Vec<i64>> {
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

pub fn sweep(args: SweepArgs) -> Result<()> {
    let delays = parse_delays(&args.delays)?;
    let base = load(&args.common, &args.methods, None)?;
    let methods = base.run.methods.clone();
    // Every delay must be valid for this scenario before any work starts.
    let scenarios: Vec<Scenario> = delays
        .iter()
        .map(|&h| load(&args.common, &args.methods, Some(h)))
        .collect::<Result<_>>()?;
    let out = args
        .out
        .unwrap_or_else(|| default_out(&args.common.config, "-sweep"));
    prepare_out(&out)?;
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
