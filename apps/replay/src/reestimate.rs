//! `uvs reestimate FILE.mcap --method M ... --out DIR`: every method asked for, run open loop
//! over each recorded run ([`crate::open_loop`]) and scored ([`crate::scores`]); writes
//! `reestimate.json` (the scores, best first), `reestimate.csv` (each step of each method) and
//! `prediction.svg` (prediction error per step per method), and prints the table.

use crate::open_loop::{OpenLoopError, RecordedRun, recorded_runs, run_open_loop};
use crate::scores::{MethodScore, StepScore, rank, score_method, score_run};
use anyhow::{Context, Result};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use uvs_config::Scenario;
use uvs_core::delay::{Estimate, Method};
use uvs_record::{CONFIG_NOTE, Recording};

/// `uvs reestimate`'s command line.
#[derive(Debug, Clone, clap::Args)]
pub struct ReestimateArgs {
    /// The recording (`uvs record`, `uvs run --record`).
    pub file: PathBuf,
    /// The methods to run, comma-separated or repeated (smith, paper, tracking, ...).
    #[arg(long = "method", value_delimiter = ',', required = true)]
    pub methods: Vec<Method>,
    /// The base estimator (rls, broyden, kalman): `--set estimator.kind=E`.
    #[arg(long)]
    pub estimator: Option<String>,
    /// An override of the recorded config, `key=value` (repeatable).
    #[arg(long = "set")]
    pub overrides: Vec<String>,
    /// The config to use where the recording holds none (a recorder given no --config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The folder to write into.
    #[arg(long)]
    pub out: PathBuf,
}

/// One method's open-loop run over a recording: per run, its step scores and its estimates.
struct MethodRun {
    method: Method,
    scores: Vec<Vec<StepScore>>,
    estimates: Vec<Vec<Estimate<2, 2>>>,
}

/// A bad command line or input (exit status 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// What `uvs reestimate` found.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The recording.
    pub file: PathBuf,
    /// Runs in it.
    pub runs: usize,
    /// Ticks re-estimated per method.
    pub ticks: usize,
    /// The recorded run's own method, if the file says.
    pub recorded_method: Option<String>,
    /// Per method, best first.
    pub methods: Vec<MethodScore>,
}

impl Report {
    /// The scores as a table, best first.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} runs, {} ticks, open loop: the robot moves as recorded\n{:<12} {:>4} {:>14} {:>10} {:>10} {:>14} {:>10}\n",
            self.runs,
            self.ticks,
            "method",
            "rank",
            "prediction px",
            "robot px",
            "target px",
            "Ĵ·Δp−Δf (rel)",
            "Ĵ vs J",
        );
        let num = |v: f64| {
            if v.is_finite() {
                format!("{v:.3}")
            } else {
                "-".into()
            }
        };
        for m in &self.methods {
            let _ = writeln!(
                s,
                "{:<12} {:>4} {:>14} {:>10} {:>10} {:>14} {:>10}",
                m.method,
                m.rank,
                num(m.prediction_rms_px),
                num(m.robot_rms_px),
                num(m.target_rms_px),
                num(m.change_rel_err),
                m.jacobian_rel_err_median
                    .map_or("-".into(), |v| format!("{v:.4}")),
            );
        }
        s
    }
}

/// The TOML of the config a recording was made with: `config` (`--config`, made
/// self-contained), else the one the recording kept; refused if it has neither.
pub(crate) fn recorded_config(r: &Recording, file: &Path, config: Option<&Path>) -> Result<String> {
    let kept = r.written_summary().and_then(|s| s.notes.get(CONFIG_NOTE));
    match (config, kept) {
        (Some(path), _) => Ok(Scenario::load_with_text(path, &[])
            .map_err(|e| UsageError(format!("--config: {e}")))?
            .1),
        (None, Some(text)) => Ok(text.clone()),
        (None, None) => Err(UsageError(format!(
            "{}: holds no config (recorded without --config): give --config FILE",
            file.display()
        ))
        .into()),
    }
}

/// The scenario a recording was made with ([`recorded_config`]), with the command line's
/// overrides.
fn scenario_of(r: &Recording, args: &ReestimateArgs) -> Result<Scenario> {
    let mut overrides = args.overrides.clone();
    if let Some(e) = &args.estimator {
        overrides.push(format!("estimator.kind={e:?}"));
    }
    let text = recorded_config(r, &args.file, args.config.as_deref())?;
    Scenario::from_toml(&text, &overrides).map_err(|e| UsageError(format!("config: {e}")).into())
}

/// Re-estimates `args.file` with every method asked for; writes the files into `args.out`.
pub fn run(args: &ReestimateArgs) -> Result<Report> {
    if let Some(&m) = args.methods.iter().find(|m| m.sees_undelayed_frames()) {
        return Err(usage(OpenLoopError::Undelayed(m)));
    }
    let r = Recording::open(&args.file)?;
    let scenario = scenario_of(&r, args)?;
    let runs = recorded_runs(&r).map_err(usage)?;
    let camera = scenario.camera_model().ok();
    let has_truth = runs
        .iter()
        .any(|run| run.ticks.iter().any(|t| t.truth.is_some()));
    let camera = camera.filter(|_| has_truth);
    let mut scores = Vec::new();
    let mut steps = Vec::new();
    for &method in &args.methods {
        let mut per_run = Vec::new();
        let mut estimates = Vec::new();
        for run in &runs {
            let e = run_open_loop(&scenario, method, run).map_err(usage)?;
            per_run.push(score_run(run, &e, camera.as_ref()));
            estimates.push(e);
        }
        scores.push(score_method(method.name(), &per_run, &scenario.metrics));
        steps.push(MethodRun {
            method,
            scores: per_run,
            estimates,
        });
    }
    let report = Report {
        file: args.file.clone(),
        runs: runs.len(),
        ticks: runs.iter().map(|r| r.ticks.len()).sum(),
        recorded_method: scenario.run.methods.first().map(|m| m.name().to_owned()),
        methods: rank(scores),
    };
    write_outputs(&args.out, &report, &runs, &steps)?;
    Ok(report)
}

fn usage(e: OpenLoopError) -> anyhow::Error {
    match e {
        OpenLoopError::Record(r) => r.into(),
        other => UsageError(other.to_string()).into(),
    }
}

fn write_outputs(
    dir: &Path,
    report: &Report,
    runs: &[RecordedRun],
    steps: &[MethodRun],
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let json = serde_json::to_string_pretty(report).expect("a report serialises");
    let path = dir.join("reestimate.json");
    std::fs::write(&path, json + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    let mut csv = String::from(
        "method,run,tick,frame_seq,pred_robot_u,pred_robot_v,pred_target_u,pred_target_v,j11,j12,j21,j22,robot_err_px,target_err_px,change_err_px,jacobian_rel_err\n",
    );
    let num = |v: Option<f64>| {
        v.filter(|v| v.is_finite())
            .map_or(String::new(), |v| v.to_string())
    };
    for MethodRun {
        method,
        scores,
        estimates,
    } in steps
    {
        for (scores, estimates) in scores.iter().zip(estimates) {
            for (s, e) in scores.iter().zip(estimates) {
                let j = &e.jacobian;
                let _ = writeln!(
                    csv,
                    "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    method.name(),
                    s.run,
                    s.tick,
                    e.frame_seq.map_or(String::new(), |f| f.to_string()),
                    e.robot.x,
                    e.robot.y,
                    e.target.x,
                    e.target.y,
                    j[(0, 0)],
                    j[(0, 1)],
                    j[(1, 0)],
                    j[(1, 1)],
                    num(s.robot_err_px),
                    num(s.target_err_px),
                    num(s.change_err_px),
                    num(Some(s.jacobian_rel_err)),
                );
            }
        }
    }
    let path = dir.join("reestimate.csv");
    std::fs::write(&path, csv).with_context(|| format!("cannot write {}", path.display()))?;
    // Prediction error per step: over both markers and every run, RMS at each tick.
    let ticks = runs.iter().map(|r| r.ticks.len()).max().unwrap_or(0);
    let xs: Vec<f64> = (0..ticks).map(|i| i as f64).collect();
    let series: Vec<(String, Vec<Option<f64>>)> = steps
        .iter()
        .map(|MethodRun { method, scores, .. }| {
            let ys = (0..ticks)
                .map(|i| {
                    let errs: Vec<f64> = scores
                        .iter()
                        .filter_map(|r| r.get(i))
                        .flat_map(|s| [s.robot_err_px, s.target_err_px])
                        .flatten()
                        .collect();
                    (!errs.is_empty()).then(|| {
                        (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt()
                    })
                })
                .collect();
            (method.name().to_owned(), ys)
        })
        .collect();
    uvs_report::plot::series_svg(
        &dir.join("prediction.svg"),
        "prediction error, open loop over the recording",
        "step",
        "‖f̂_k − f_k‖, px (RMS over markers and runs)",
        &xs,
        &series,
    )?;
    Ok(())
}
