//! Run records of uvs and the files made from them: this crate owns every output format.
//!
//! * [`StepRow`]: one row of `steps.csv` per (seed, method, step);
//! * [`write_steps_csv`]: the CSV, formatted deterministically (shortest round-trip floats), so
//!   the same runs give byte-identical files;
//! * [`MethodSummary`] and [`summarize_methods`]: medians over seeds for `summary.json`;
//! * [`plot`]: the trajectory and error figures (SVG, plotters);
//! * [`record`]: a finished run ([`RunRecord`]) and [`record_step`], which turns a step's
//!   samples into its `steps.csv` row for `uvs sim` and the pipeline's recorder alike;
//! * [`files`]: the files a run or a sweep writes ([`write_sim`], [`write_sweep`]).

pub mod files;
pub mod plot;
pub mod record;

pub use files::{
    ReportError, SweepRow, delay_table, measured_delays, method_summaries, write_sim, write_sweep,
};
pub use record::{FrameDelay, RunRecord, StepInputs, record_step};

use serde::Serialize;
use std::io::{self, Write};
use uvs_core::metrics::{RunSummary, median};

/// One step of one run, as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRow {
    /// Seed of the run.
    pub seed: u64,
    /// Method name.
    pub method: &'static str,
    /// Tick.
    pub step: u64,
    /// Newest frame the estimator had used.
    pub frame_seq: Option<u64>,
    /// True robot position, mm.
    pub robot: [f64; 2],
    /// True target position, mm.
    pub target: [f64; 2],
    /// True image position of the robot, px.
    pub robot_px: Option<[f64; 2]>,
    /// True image position of the target, px.
    pub target_px: Option<[f64; 2]>,
    /// Robot as observed in the frame delivered this tick (delayed, noisy), px.
    pub observed_robot_px: Option<[f64; 2]>,
    /// Target as observed in the frame delivered this tick, px.
    pub observed_target_px: Option<[f64; 2]>,
    /// Robot image position the controller used (f̂_k or stale f), px.
    pub predicted_robot_px: [f64; 2],
    /// Target image position the controller used, px.
    pub predicted_target_px: [f64; 2],
    /// Ĵ the controller used, row-major, px/mm.
    pub jacobian: [f64; 4],
    /// True J at the robot, row-major, px/mm.
    pub true_jacobian: Option<[f64; 4]>,
    /// Commanded displacement, mm.
    pub command: [f64; 2],
    /// Image error through the true camera, px.
    pub image_err_px: f64,
    /// Workspace error, mm.
    pub workspace_err_mm: f64,
    /// Relative Jacobian error.
    pub jacobian_rel_err: f64,
}

/// The header of `steps.csv`.
pub const STEPS_HEADER: &str = "seed,method,step,frame_seq,robot_x,robot_y,target_x,target_y,\
robot_u,robot_v,target_u,target_v,obs_robot_u,obs_robot_v,obs_target_u,obs_target_v,\
pred_robot_u,pred_robot_v,pred_target_u,pred_target_v,j11,j12,j21,j22,tj11,tj12,tj21,tj22,\
cmd_x,cmd_y,image_err_px,workspace_err_mm,jacobian_rel_err";

fn num(out: &mut impl Write, v: f64) -> io::Result<()> {
    if v.is_finite() {
        write!(out, ",{v}")
    } else {
        write!(out, ",")
    }
}

fn nums<const K: usize>(out: &mut impl Write, v: Option<[f64; K]>) -> io::Result<()> {
    match v {
        Some(v) => v.iter().try_for_each(|&x| num(out, x)),
        None => (0..K).try_for_each(|_| write!(out, ",")),
    }
}

/// Writes `steps.csv` (header and rows); non-finite and absent values are empty fields.
pub fn write_steps_csv<'a>(
    out: &mut impl Write,
    rows: impl IntoIterator<Item = &'a StepRow>,
) -> io::Result<()> {
    writeln!(out, "{STEPS_HEADER}")?;
    for r in rows {
        write!(out, "{},{},{},", r.seed, r.method, r.step)?;
        if let Some(s) = r.frame_seq {
            write!(out, "{s}")?;
        }
        nums(out, Some(r.robot))?;
        nums(out, Some(r.target))?;
        nums(out, r.robot_px)?;
        nums(out, r.target_px)?;
        nums(out, r.observed_robot_px)?;
        nums(out, r.observed_target_px)?;
        nums(out, Some(r.predicted_robot_px))?;
        nums(out, Some(r.predicted_target_px))?;
        nums(out, Some(r.jacobian))?;
        nums(out, r.true_jacobian)?;
        nums(out, Some(r.command))?;
        num(out, r.image_err_px)?;
        num(out, r.workspace_err_mm)?;
        num(out, r.jacobian_rel_err)?;
        writeln!(out)?;
    }
    Ok(())
}

/// One method's figures over seeds, as in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodSummary {
    /// Median steady-state RMS workspace error, mm.
    pub steady_rms_mm: Option<f64>,
    /// Median steady-state RMS image error, px.
    pub steady_rms_px: Option<f64>,
    /// Median reach step (null when most runs never reach).
    pub reach_step: Option<f64>,
    /// Median peak workspace error after reaching, mm.
    pub peak_after_reach_mm: Option<f64>,
    /// Median settle step (null when most runs never settle).
    pub settle_step: Option<f64>,
    /// Median of the runs' median relative Jacobian errors.
    pub jacobian_rel_err_median: Option<f64>,
    /// Number of runs that diverged.
    pub diverged_runs: usize,
    /// Number of runs.
    pub runs: usize,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn median_of(runs: &[RunSummary], f: impl Fn(&RunSummary) -> f64) -> Option<f64> {
    let mut v: Vec<f64> = runs
        .iter()
        .map(|r| {
            let x = f(r);
            if x.is_nan() { f64::INFINITY } else { x }
        })
        .collect();
    finite(median(&mut v))
}

/// Medians over a method's runs; absent or non-finite values count as +∞, so a median that
/// falls on them is null.
pub fn summarize_runs(runs: &[RunSummary]) -> MethodSummary {
    let opt = |o: Option<f64>| o.unwrap_or(f64::INFINITY);
    MethodSummary {
        steady_rms_mm: median_of(runs, |r| r.steady_rms_mm),
        steady_rms_px: median_of(runs, |r| r.steady_rms_px),
        reach_step: median_of(runs, |r| opt(r.reach_step.map(|s| s as f64))),
        peak_after_reach_mm: median_of(runs, |r| opt(r.peak_after_reach_mm)),
        settle_step: median_of(runs, |r| opt(r.settle_step.map(|s| s as f64))),
        jacobian_rel_err_median: median_of(runs, |r| r.jacobian_rel_err_median),
        diverged_runs: runs.iter().filter(|r| r.diverged).count(),
        runs: runs.len(),
    }
}

/// Summaries of several methods, in the given order.
pub fn summarize_methods<'a>(
    runs: impl IntoIterator<Item = (&'a str, &'a [RunSummary])>,
) -> Vec<(String, MethodSummary)> {
    runs.into_iter()
        .map(|(m, r)| (m.to_owned(), summarize_runs(r)))
        .collect()
}

/// Formats an optional figure for a table.
pub fn cell(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(v) => format!("{v:.decimals$}"),
        None => "-".to_owned(),
    }
}

/// The summary table printed on stdout.
pub fn summary_table(delay: &str, seeds: u64, methods: &[(String, MethodSummary)]) -> String {
    let mut s = format!(
        "{delay}, {seeds} seeds (medians)\n{:<12} {:>10} {:>10} {:>7} {:>10} {:>8} {:>9} {:>9}\n",
        "method", "steady_mm", "steady_px", "reach", "peak_mm", "settle", "J_relerr", "diverged"
    );
    for (name, m) in methods {
        s += &format!(
            "{:<12} {:>10} {:>10} {:>7} {:>10} {:>8} {:>9} {:>6}/{:<2}\n",
            name,
            cell(m.steady_rms_mm, 2),
            cell(m.steady_rms_px, 2),
            cell(m.reach_step, 0),
            cell(m.peak_after_reach_mm, 1),
            cell(m.settle_step, 0),
            cell(m.jacobian_rel_err_median, 4),
            m.diverged_runs,
            m.runs
        );
    }
    s
}

/// How old the frames the estimator took were, as measured from the samples' stamps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameDelaySummary {
    /// Ticks that took a new frame (the newest of them, when several arrived in one tick).
    pub frames: usize,
    /// Ticks between a frame's own tick and the tick that took it: mean, min, max.
    pub lag_ticks_mean: f64,
    /// Smallest lag, ticks.
    pub lag_ticks_min: u64,
    /// Largest lag, ticks.
    pub lag_ticks_max: u64,
    /// From capture to the estimator, ms: smallest.
    pub age_ms_min: f64,
    /// Median, ms.
    pub age_ms_p50: f64,
    /// 99th percentile (nearest rank), ms.
    pub age_ms_p99: f64,
    /// Mean, ms.
    pub age_ms_mean: f64,
    /// Largest, ms.
    pub age_ms_max: f64,
}

/// Summarises (lag in ticks, age in ns) pairs; `None` when there are none.
pub fn summarize_frame_delays(
    delays: impl IntoIterator<Item = (u64, u64)>,
) -> Option<FrameDelaySummary> {
    let (lags, mut ages): (Vec<u64>, Vec<f64>) = delays
        .into_iter()
        .map(|(lag, age)| (lag, age as f64 / 1e6))
        .unzip();
    if lags.is_empty() {
        return None;
    }
    ages.sort_by(f64::total_cmp);
    let n = ages.len();
    let rank = |q: f64| ages[((q * n as f64).ceil() as usize).clamp(1, n) - 1];
    Some(FrameDelaySummary {
        frames: n,
        lag_ticks_mean: lags.iter().sum::<u64>() as f64 / n as f64,
        lag_ticks_min: lags.iter().copied().min().unwrap_or(0),
        lag_ticks_max: lags.iter().copied().max().unwrap_or(0),
        age_ms_min: ages[0],
        age_ms_p50: rank(0.5),
        age_ms_p99: rank(0.99),
        age_ms_mean: ages.iter().sum::<f64>() / n as f64,
        age_ms_max: ages[n - 1],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_delays_summarise_lags_and_ages() {
        assert_eq!(summarize_frame_delays([]), None);
        // 100 frames: lag 2 except one of 3; ages 1..=100 ms.
        let d =
            summarize_frame_delays((1..=100u64).map(|i| (2 + u64::from(i == 50), i * 1_000_000)))
                .expect("frames");
        assert_eq!(d.frames, 100);
        assert!((d.lag_ticks_mean - 2.01).abs() < 1e-12);
        assert_eq!((d.lag_ticks_min, d.lag_ticks_max), (2, 3));
        assert_eq!((d.age_ms_min, d.age_ms_p50), (1.0, 50.0));
        assert_eq!(d.age_ms_p99, 99.0);
        assert_eq!(d.age_ms_max, 100.0);
        assert!((d.age_ms_mean - 50.5).abs() < 1e-12);
    }

    fn run(rms: f64, reach: Option<usize>, diverged: bool) -> RunSummary {
        RunSummary {
            reach_step: reach,
            peak_after_reach_mm: reach.map(|_| 20.0),
            settle_step: None,
            steady_rms_mm: rms,
            steady_rms_px: rms / 2.0,
            jacobian_rel_err_median: 0.1,
            diverged,
        }
    }

    #[test]
    fn medians_count_missing_values_as_infinite() {
        let runs = [
            run(1.0, Some(8), false),
            run(3.0, None, false),
            run(f64::NAN, None, true),
        ];
        let s = summarize_runs(&runs);
        assert_eq!(s.steady_rms_mm, Some(3.0));
        assert_eq!(s.reach_step, None, "two of three never reached");
        assert_eq!(s.settle_step, None);
        assert_eq!(s.diverged_runs, 1);
        assert_eq!(s.runs, 3);
    }

    #[test]
    fn csv_rows_are_deterministic_and_complete() {
        let row = StepRow {
            seed: 1,
            method: "paper",
            step: 3,
            frame_seq: Some(1),
            robot: [0.1, 2.0],
            target: [3.0, 4.0],
            robot_px: Some([1.5, 2.5]),
            target_px: None,
            observed_robot_px: None,
            observed_target_px: None,
            predicted_robot_px: [0.0, 0.0],
            predicted_target_px: [1.0, 1.0],
            jacobian: [0.5, 0.0, 0.0, -0.5],
            true_jacobian: None,
            command: [1.0, f64::NAN],
            image_err_px: 1.0,
            workspace_err_mm: 2.0,
            jacobian_rel_err: 0.25,
        };
        let mut out = Vec::new();
        write_steps_csv(&mut out, [&row]).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let header_fields = lines[0].split(',').count();
        assert_eq!(lines[1].split(',').count(), header_fields);
        assert!(lines[1].starts_with("1,paper,3,1,0.1,2,3,4,1.5,2.5,,,"));
        assert!(lines[1].ends_with(",1,,1,2,0.25"));
    }
}
