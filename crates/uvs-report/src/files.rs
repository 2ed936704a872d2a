//! The files a run writes: `uvs sim` and `uvs run` write steps.csv, summary.json,
//! trajectory.svg and error.svg ([`write_sim`]); `uvs sweep` writes sweep.json, sweep.csv and
//! sweep.svg ([`write_sweep`]).

use crate::plot::{PlotError, series_svg, trajectory_svg};
use crate::record::{RunRecord, SightedError};
use crate::steps::write_steps_csv;
use crate::summary::{
    FrameDelaySummary, MethodSummary, median_ms, summarize_frame_delays, summarize_runs,
    summary_table,
};
use serde::Serialize;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;
use uvs_config::Scenario;
use uvs_core::delay::Method;
use uvs_core::metrics::median;

/// A run's files could not be written.
#[derive(Debug, Error)]
pub enum ReportError {
    /// A directory or file could not be created or written.
    #[error("cannot write {}: {source}", path.display())]
    Io {
        /// The directory or file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A summary could not be serialised.
    #[error("cannot serialise the summary: {0}")]
    Json(#[from] serde_json::Error),
    /// A figure could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
}

type Result<T> = std::result::Result<T, ReportError>;

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write_file(path: &Path, contents: impl AsRef<[u8]>) -> Result<()> {
    std::fs::write(path, contents).map_err(io(path))
}

/// Per-method summaries of a batch, in method order.
pub fn method_summaries(methods: &[Method], records: &[RunRecord]) -> Vec<(String, MethodSummary)> {
    methods
        .iter()
        .map(|&m| {
            let runs: Vec<_> = records
                .iter()
                .filter(|r| r.method == m && r.complete)
                .map(|r| r.summary)
                .collect();
            (m.name().to_owned(), summarize_runs(&runs))
        })
        .collect()
}

/// The camera's delay in physical terms and in the ticks it becomes (`summary.json`'s `delay`).
#[derive(Serialize)]
struct DelayEntry {
    /// The robot's tick period, ms.
    period_ms: f64,
    /// The camera's delay, ms: lock-step h ticks of the period; real time the latency stage's
    /// `pipeline.latency.delay_ms`.
    camera_ms: f64,
    /// Real time: the half-width of its jitter, ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    jitter_ms: Option<f64>,
    /// The ticks from a frame's capture to the tick that took it: lock-step h; real time the
    /// mean over every delayed frame the estimator took (not `oracle`'s and `undelayed`'s), as
    /// measured (null without frames).
    ticks: Option<f64>,
    /// Real time: the fewest and most ticks a frame took.
    #[serde(skip_serializing_if = "Option::is_none")]
    ticks_range: Option<[i64; 2]>,
    /// Why the delay becomes these ticks.
    why: &'static str,
}

impl DelayEntry {
    fn of(scenario: &Scenario, delays: &[(String, FrameDelaySummary)]) -> Self {
        let p = &scenario.pipeline;
        if !scenario.realtime() {
            return DelayEntry {
                period_ms: p.period_ms,
                camera_ms: scenario.delay() as f64 * p.period_ms,
                jitter_ms: None,
                ticks: Some(scenario.delay() as f64),
                ticks_range: None,
                why: "lock-step: each frame reaches the estimator exactly h ticks after the tick it was captured at",
            };
        }
        // Of the methods whose frames the camera delays (not `oracle` and `undelayed`).
        let delays: Vec<&FrameDelaySummary> = delays
            .iter()
            .filter(|(m, _)| {
                m.parse::<Method>()
                    .is_ok_and(|m| !m.sees_undelayed_frames())
            })
            .map(|(_, d)| d)
            .collect();
        let frames: usize = delays.iter().map(|d| d.frames).sum();
        let ticks = (frames > 0).then(|| {
            delays
                .iter()
                .map(|d| d.lag_ticks_mean * d.frames as f64)
                .sum::<f64>()
                / frames as f64
        });
        let range = delays
            .iter()
            .filter(|d| d.frames > 0)
            .map(|d| [d.lag_ticks_min, d.lag_ticks_max])
            .reduce(|a, b| [a[0].min(b[0]), a[1].max(b[1])]);
        DelayEntry {
            period_ms: p.period_ms,
            camera_ms: p.latency.delay_ms,
            jitter_ms: Some(p.latency.jitter_ms),
            ticks,
            ticks_range: range,
            why: "real time: a frame is counted from the tick its capture falls in and is taken at the first tick after it arrives, so it becomes camera_ms / period_ms ticks plus the part of a tick its capture came after that tick's start, its transport and feature extraction, and its wait for the next tick: about one more (frames.csv has each frame's)",
        }
    }

    /// One line for the printed table's head.
    fn line(&self, realtime: bool) -> String {
        if !realtime {
            return format!(
                "delay h = {} ticks ({} ms at {} ms a tick)",
                self.ticks.unwrap_or(0.0),
                self.camera_ms,
                self.period_ms
            );
        }
        let became = match self.ticks {
            Some(t) => format!(", taken {t:.2} ticks after capture (mean)"),
            None => String::new(),
        };
        format!(
            "real time, camera delay {} ms = {:.2} robot periods of {} ms{became}",
            self.camera_ms,
            self.camera_ms / self.period_ms,
            self.period_ms
        )
    }
}

/// How each of `summary.json`'s errors was measured.
#[derive(Serialize)]
struct ErrorSources {
    /// What the figures could be measured against.
    measures: uvs_config::Measures,
    /// `steady_rms_mm`, `reach_step`, `peak_after_reach_mm`, `diverged_runs`.
    workspace_mm: &'static str,
    /// `steady_rms_px` (and `settle_step`).
    image_px: &'static str,
    /// `jacobian_rel_err_median`.
    jacobian: &'static str,
}

impl ErrorSources {
    fn of(m: uvs_config::Measures) -> Self {
        let from_features = "the camera's own view: in each frame the estimator took, the distance from the robot's marker to the target's, by the features, over the frames whose own tick is in the steady window (runs[].sighted)";
        ErrorSources {
            measures: m,
            workspace_mm: if m.truth {
                "the true robot position against the true target position"
            } else {
                "not measured: no ground truth (the robot's odometry and the config's target path are not the truth)"
            },
            image_px: if m.truth && m.camera_known {
                "the true positions projected by the config's camera"
            } else {
                from_features
            },
            jacobian: if m.truth && m.camera_known {
                "the config's camera's Jacobian at the true robot position"
            } else {
                "not measured: the camera is not the config's"
            },
        }
    }
}

/// `summaries` with what `m` cannot measure taken out, and the image error from the camera's
/// own view where the truth cannot be projected ([`ErrorSources`]).
fn measured(
    mut summaries: Vec<(String, MethodSummary)>,
    records: &[RunRecord],
    scenario: &Scenario,
) -> Vec<(String, MethodSummary)> {
    let m = scenario.measures();
    let (from, to) = (
        scenario.metrics.steady_from as u64,
        scenario.metrics.steady_to as u64,
    );
    for (name, s) in &mut summaries {
        if !m.truth {
            s.steady_rms_mm = None;
            s.reach_step = None;
            s.peak_after_reach_mm = None;
            s.diverged_runs = 0;
        }
        if !(m.truth && m.camera_known) {
            let mut v: Vec<f64> = records
                .iter()
                .filter(|r| r.method.name() == name && r.complete)
                .map(|r| {
                    SightedError::over(&r.sighted, from, to).map_or(f64::INFINITY, |e| e.rms_px)
                })
                .collect();
            s.steady_rms_px = Some(median(&mut v)).filter(|x| x.is_finite());
            s.settle_step = None;
            s.jacobian_rel_err_median = None;
        }
    }
    summaries
}

/// One run of a batch in `summary.json`'s `runs`.
#[derive(Serialize)]
struct RunEntry {
    method: &'static str,
    seed: u64,
    /// False: the run ended early (its figures are left out of the method's medians).
    complete: bool,
    /// Ticks recorded.
    ticks: usize,
    gaps: crate::outcome::Gaps,
    /// Real time: the machine's steal time during the run, ms (see `RunRecord::steal_ms`).
    #[serde(skip_serializing_if = "Option::is_none")]
    steal_ms: Option<f64>,
    /// How its start went: the first tick that servoed, or when it failed.
    start: crate::record::StartRecord,
    /// Real time: the camera's own view of its error over the steady window.
    #[serde(skip_serializing_if = "Option::is_none")]
    sighted: Option<SightedError>,
}

#[derive(Serialize)]
struct SummaryFile<'a> {
    /// `complete`, `interrupted` or `failed`.
    status: crate::outcome::BatchStatus,
    /// Why the batch ended early.
    #[serde(skip_serializing_if = "Option::is_none")]
    reason: Option<&'a str>,
    config: &'a Scenario,
    /// How each error was measured.
    errors: ErrorSources,
    mode: uvs_config::PipelineMode,
    /// h, the configured delay in ticks (what lock-step delays frames by).
    delay_ticks: usize,
    /// The camera's delay in ms and the ticks it becomes.
    delay: DelayEntry,
    seeds: u64,
    methods: serde_json::Map<String, serde_json::Value>,
    /// Per method: how old the frames the estimator took were, measured on the bus from their
    /// capture times (`uvs run` only).
    #[serde(skip_serializing_if = "serde_json::Map::is_empty")]
    measured_delay: serde_json::Map<String, serde_json::Value>,
    /// Every run that started, in order (the finished ones are `complete`).
    runs: Vec<RunEntry>,
    /// Every fault and restart.
    faults: &'a [crate::outcome::FaultRecord],
    /// What went wrong without ending the batch.
    #[serde(skip_serializing_if = "<[String]>::is_empty")]
    warnings: &'a [String],
    /// Across hosts: each other host's clock offset, as measured.
    #[serde(skip_serializing_if = "<[crate::outcome::ClockRecord]>::is_empty")]
    clocks: &'a [crate::outcome::ClockRecord],
}

/// Per method, the measured delay of the frames the estimator took (`uvs run` only).
pub fn measured_delays(
    methods: &[Method],
    records: &[RunRecord],
) -> Vec<(String, FrameDelaySummary)> {
    methods
        .iter()
        .filter_map(|&m| {
            let frames = || {
                records
                    .iter()
                    .filter(move |r| r.method == m)
                    .flat_map(|r| r.frames.iter())
            };
            let mut d = summarize_frame_delays(frames().map(|f| (f.lag_ticks, f.age_ns)))?;
            d.arrival_ms_p50 = median_ms(frames().filter_map(|f| f.arrival_ns));
            d.misaged = frames().any(|f| f.frame_tick.is_some()).then(|| {
                frames()
                    .filter(|f| f.frame_tick.is_some_and(|t| t != f.given_tick))
                    .count()
            });
            Some((m.name().to_owned(), d))
        })
        .collect()
}

/// The header of `frames.csv`.
pub const FRAMES_HEADER: &str =
    "seed,method,step,given_tick,frame_tick,lag_ticks,age_ms,arrival_ms";

/// Writes `frames.csv`: each frame an estimator took in the pipeline, with the capture tick it
/// was given and, in real time, its own (empty where unknown), and its ages as measured.
pub fn write_frames_csv(
    out: &mut impl std::io::Write,
    records: &[RunRecord],
) -> std::io::Result<()> {
    writeln!(out, "{FRAMES_HEADER}")?;
    for r in records {
        for f in &r.frames {
            let own = f.frame_tick.map(|t| t.to_string()).unwrap_or_default();
            let arrival = f
                .arrival_ns
                .map(|a| (a as f64 / 1e6).to_string())
                .unwrap_or_default();
            writeln!(
                out,
                "{},{},{},{},{own},{},{},{arrival}",
                r.seed,
                r.method.name(),
                f.tick,
                f.given_tick,
                f.lag_ticks,
                f.age_ns as f64 / 1e6
            )?;
        }
    }
    Ok(())
}

/// The measured delays as a table.
pub fn delay_table(delays: &[(String, FrameDelaySummary)]) -> String {
    let mut s = format!(
        "frames as the estimator took them (measured from capture times)\n{:<12} {:>7} {:>15} {:>9} {:>9} {:>9}\n",
        "method", "frames", "lag_ticks", "age_p50", "age_p99", "age_max"
    );
    for (name, d) in delays {
        s += &format!(
            "{:<12} {:>7} {:>7.2} [{}, {}] {:>6.2} ms {:>6.2} ms {:>6.2} ms\n",
            name,
            d.frames,
            d.lag_ticks_mean,
            d.lag_ticks_min,
            d.lag_ticks_max,
            d.age_ms_p50,
            d.age_ms_p99,
            d.age_ms_max
        );
    }
    s
}

/// Writes `steps.csv`, `summary.json`, `trajectory.svg` and `error.svg` into `dir` and returns
/// the summary table. `records` may end with a run that ended early (`outcome` says how the
/// batch ended); the method medians take the complete runs only.
pub fn write_sim(
    dir: &Path,
    scenario: &Scenario,
    methods: &[Method],
    records: &[RunRecord],
    outcome: &crate::outcome::BatchOutcome,
) -> Result<String> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let csv = dir.join("steps.csv");
    let mut out = BufWriter::new(File::create(&csv).map_err(io(&csv))?);
    write_steps_csv(&mut out, records.iter().flat_map(|r| r.rows.iter()))
        .and_then(|()| out.flush())
        .map_err(io(&csv))?;
    if records.iter().any(|r| !r.frames.is_empty()) {
        let csv = dir.join("frames.csv");
        let mut out = BufWriter::new(File::create(&csv).map_err(io(&csv))?);
        write_frames_csv(&mut out, records)
            .and_then(|()| out.flush())
            .map_err(io(&csv))?;
    }
    let summaries = measured(method_summaries(methods, records), records, scenario);
    let delays = measured_delays(methods, records);
    let delay = DelayEntry::of(scenario, &delays);
    let head = delay.line(scenario.realtime());
    let (from, to) = (
        scenario.metrics.steady_from as u64,
        scenario.metrics.steady_to as u64,
    );
    let file = SummaryFile {
        status: outcome.status,
        reason: outcome.reason.as_deref(),
        runs: records
            .iter()
            .map(|r| RunEntry {
                method: r.method.name(),
                seed: r.seed,
                complete: r.complete,
                ticks: r.rows.len().max(r.errors.len()),
                gaps: r.gaps,
                steal_ms: r.steal_ms,
                start: r.start,
                sighted: SightedError::over(&r.sighted, from, to),
            })
            .collect(),
        errors: ErrorSources::of(scenario.measures()),
        faults: &outcome.faults,
        warnings: &outcome.warnings,
        clocks: &outcome.clocks,
        config: scenario,
        mode: scenario.pipeline.mode,
        measured_delay: delays
            .iter()
            .map(|(m, d)| Ok((m.clone(), serde_json::to_value(d)?)))
            .collect::<std::result::Result<_, serde_json::Error>>()?,
        delay_ticks: scenario.delay(),
        delay,
        seeds: scenario.run.seeds,
        methods: summaries
            .iter()
            .map(|(m, s)| Ok((m.clone(), serde_json::to_value(s)?)))
            .collect::<std::result::Result<_, serde_json::Error>>()?,
    };
    let json = dir.join("summary.json");
    write_file(&json, serde_json::to_string_pretty(&file)? + "\n")?;
    // Figures: the first seed's paths, and the per-step median error over seeds.
    let first_seed = scenario.run.seed;
    let path = scenario.target_path();
    let target: Vec<[f64; 2]> = (0..scenario.run.steps)
        .map(|k| {
            let p = path.position(k);
            [p.x, p.y]
        })
        .collect();
    let robots: Vec<(String, Vec<[f64; 2]>)> = methods
        .iter()
        .filter_map(|&m| {
            records
                .iter()
                .find(|r| r.method == m && r.seed == first_seed)
                .map(|r| {
                    (
                        m.name().to_owned(),
                        r.rows.iter().map(|row| row.robot).collect(),
                    )
                })
        })
        .collect();
    trajectory_svg(
        &dir.join("trajectory.svg"),
        &format!(
            "Robot paths on the target ring, h = {} (seed {first_seed})",
            scenario.delay()
        ),
        &target,
        &robots,
    )?;
    let steps: Vec<f64> = (0..scenario.run.steps).map(|k| k as f64).collect();
    let errors: Vec<(String, Vec<Option<f64>>)> = methods
        .iter()
        .map(|&m| {
            let runs: Vec<&RunRecord> = records.iter().filter(|r| r.method == m).collect();
            let per_step = (0..scenario.run.steps as usize)
                .map(|k| {
                    let mut v: Vec<f64> = runs
                        .iter()
                        .filter_map(|r| r.errors.get(k))
                        .map(|e| {
                            if e.workspace_mm.is_nan() {
                                f64::INFINITY
                            } else {
                                e.workspace_mm
                            }
                        })
                        .collect();
                    Some(median(&mut v))
                })
                .collect();
            (m.name().to_owned(), per_step)
        })
        .collect();
    series_svg(
        &dir.join("error.svg"),
        &format!(
            "Tracking error, median over {} seeds, h = {}",
            scenario.run.seeds,
            scenario.delay()
        ),
        "step",
        "workspace error (mm)",
        &steps,
        &errors,
    )?;
    let mut table = summary_table(&head, scenario.run.seeds, &summaries);
    let m = scenario.measures();
    if !(m.truth && m.camera_known) {
        table += if m.truth {
            "the camera is not the config's: steady_px is each frame's robot-to-target marker distance (the features); settle and J_relerr are not measured\n"
        } else {
            "no ground truth: steady_px is each frame's robot-to-target marker distance (the features); mm, reach, settle, J_relerr and diverged are not measured\n"
        };
    }
    Ok(table)
}

/// One row of `sweep.json` / `sweep.csv`.
#[derive(Debug, Clone, Serialize)]
pub struct SweepRow {
    /// Delay h, ticks.
    pub delay: usize,
    /// Method.
    pub method: String,
    /// The method's figures at this delay.
    #[serde(flatten)]
    pub summary: MethodSummary,
}

fn opt(v: Option<f64>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

/// Writes `sweep.json`, `sweep.csv` and `sweep.svg` into `dir`.
pub fn write_sweep(dir: &Path, scenario: &Scenario, rows: &[SweepRow]) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let json = serde_json::json!({ "config": scenario, "seeds": scenario.run.seeds, "rows": rows });
    write_file(
        &dir.join("sweep.json"),
        serde_json::to_string_pretty(&json)? + "\n",
    )?;
    let mut csv = String::from(
        "delay,method,steady_rms_mm,steady_rms_px,reach_step,peak_after_reach_mm,settle_step,jacobian_rel_err_median,diverged_runs,runs\n",
    );
    for r in rows {
        let s = &r.summary;
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            r.delay,
            r.method,
            opt(s.steady_rms_mm),
            opt(s.steady_rms_px),
            opt(s.reach_step),
            opt(s.peak_after_reach_mm),
            opt(s.settle_step),
            opt(s.jacobian_rel_err_median),
            s.diverged_runs,
            s.runs
        );
    }
    write_file(&dir.join("sweep.csv"), csv)?;
    let mut delays: Vec<usize> = rows.iter().map(|r| r.delay).collect();
    delays.dedup();
    let mut methods: Vec<String> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method) {
            methods.push(r.method.clone());
        }
    }
    let series: Vec<(String, Vec<Option<f64>>)> = methods
        .iter()
        .map(|m| {
            let ys = delays
                .iter()
                .map(|&d| {
                    rows.iter()
                        .find(|r| r.delay == d && &r.method == m)
                        .and_then(|r| r.summary.steady_rms_mm)
                })
                .collect();
            (m.clone(), ys)
        })
        .collect();
    let xs: Vec<f64> = delays.iter().map(|&d| d as f64).collect();
    series_svg(
        &dir.join("sweep.svg"),
        &format!(
            "Steady-state error against delay, median over {} seeds",
            scenario.run.seeds
        ),
        "delay h (ticks)",
        "steady RMS workspace error (mm)",
        &xs,
        &series,
    )?;
    Ok(())
}
