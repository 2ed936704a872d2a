//! The figures of `summary.json` and the printed tables: each method's medians over seeds, and
//! the measured delays of the frames the estimator took.

use serde::Serialize;
use uvs_core::metrics::{RunSummary, median};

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
    /// Smallest lag, ticks (negative: a frame newer than the tick that took it, which a
    /// correct pipeline never shows; reported as measured, never clamped).
    pub lag_ticks_min: i64,
    /// Largest lag, ticks.
    pub lag_ticks_max: i64,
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
    /// From capture to the frame's features being published, median, ms: the age on arrival,
    /// before the frame waits for the estimator's tick (`None` where no stage stamped it).
    pub arrival_ms_p50: Option<f64>,
    /// Frames given a capture tick other than their own (a camera that numbers uselessly and
    /// estimated ages; `None` where their own ticks were not seen).
    pub misaged: Option<usize>,
}

/// Summarises (lag in ticks, age in ns) pairs; `None` when there are none.
pub fn summarize_frame_delays(
    delays: impl IntoIterator<Item = (i64, u64)>,
) -> Option<FrameDelaySummary> {
    let (lags, mut ages): (Vec<i64>, Vec<f64>) = delays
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
        lag_ticks_mean: lags.iter().sum::<i64>() as f64 / n as f64,
        lag_ticks_min: lags.iter().copied().min().unwrap_or(0),
        lag_ticks_max: lags.iter().copied().max().unwrap_or(0),
        age_ms_min: ages[0],
        age_ms_p50: rank(0.5),
        age_ms_p99: rank(0.99),
        age_ms_mean: ages.iter().sum::<f64>() / n as f64,
        age_ms_max: ages[n - 1],
        arrival_ms_p50: None,
        misaged: None,
    })
}

/// The median of ages in ns, in ms; `None` when there are none.
pub fn median_ms(ages_ns: impl IntoIterator<Item = u64>) -> Option<f64> {
    let mut v: Vec<u64> = ages_ns.into_iter().collect();
    if v.is_empty() {
        return None;
    }
    v.sort_unstable();
    Some(v[(v.len() - 1) / 2] as f64 / 1e6)
}
