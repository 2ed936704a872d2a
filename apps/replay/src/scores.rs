//! How well a method's estimates of a recorded run fit what the run showed, scored without the
//! loop (the robot moved as recorded):
//!
//! - **prediction**: f̂_k, the image positions the estimate gave the controller at tick k,
//!   against the positions the frame captured at tick k showed once it arrived (h ticks
//!   later); what delay compensation is for;
//! - **image change**: Ĵ_k (p_{k+1} − p_k) against the change f_{k+1} − f_k the next frame
//!   showed, over ticks where the robot moved at least [`MIN_MOTION_MM`];
//! - **Jacobian**: ‖Ĵ_k − J_k‖_F / ‖J_k‖_F against the true J at the recorded robot, where the
//!   file has ground truth and the run's camera (as `steps.csv` measures it).

use crate::open_loop::RecordedRun;
use serde::Serialize;
use uvs_core::Vec2;
use uvs_core::camera::Camera;
use uvs_core::delay::Estimate;
use uvs_core::metrics::{MetricsConfig, StepErrors, summarize};

/// The least robot motion between two frames whose image change scores Ĵ, mm.
pub const MIN_MOTION_MM: f64 = 1.0;

/// One tick's scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepScore {
    /// The run.
    pub run: u64,
    /// The tick.
    pub tick: u64,
    /// ‖f̂_k − f_k‖ of the robot, px (none: no frame of tick k seen, or no estimate yet).
    pub robot_err_px: Option<f64>,
    /// ‖f̂_k − f_k‖ of the target, px.
    pub target_err_px: Option<f64>,
    /// ‖Ĵ_k Δp − Δf‖ of the robot, px.
    pub change_err_px: Option<f64>,
    /// ‖Δf‖ of that change, px.
    pub change_px: Option<f64>,
    /// ‖Ĵ_k − J_k‖_F / ‖J_k‖_F (NaN: no ground truth).
    pub jacobian_rel_err: f64,
}

/// One method's scores over every run of a recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodScore {
    /// The method.
    pub method: String,
    /// Its place by prediction error (1: the best).
    pub rank: usize,
    /// RMS prediction error over both markers, px.
    pub prediction_rms_px: f64,
    /// RMS prediction error of the robot, px.
    pub robot_rms_px: f64,
    /// RMS prediction error of the target, px.
    pub target_rms_px: f64,
    /// Marker positions scored.
    pub predictions: usize,
    /// RMS image-change error, px.
    pub change_rms_px: f64,
    /// Σ‖Ĵ Δp − Δf‖ / Σ‖Δf‖.
    pub change_rel_err: f64,
    /// Image changes scored.
    pub changes: usize,
    /// Median Jacobian error over each run's steady window (`metrics.steady_*`), then over runs
    /// (none: no ground truth).
    pub jacobian_rel_err_median: Option<f64>,
}

fn rms(values: impl Iterator<Item = f64>) -> (f64, usize) {
    let (sum, n) = values.fold((0.0, 0), |(s, n), v| (s + v * v, n + 1));
    (
        if n == 0 {
            f64::NAN
        } else {
            (sum / n as f64).sqrt()
        },
        n,
    )
}

/// Scores one run's estimates (one per recorded tick, as [`crate::open_loop::run_open_loop`]
/// gives them).
pub fn score_run(
    run: &RecordedRun,
    estimates: &[Estimate<2, 2>],
    camera: Option<&Camera>,
) -> Vec<StepScore> {
    let observed = run.observed();
    let reading = |tick: u64| {
        run.ticks
            .binary_search_by_key(&tick, |t| t.tick)
            .ok()
            .map(|i| run.ticks[i].reading.position)
    };
    run.ticks
        .iter()
        .zip(estimates)
        .map(|(t, e)| {
            let k = t.tick;
            let seen = observed.get(&k).copied();
            let estimated = e.frame_seq.is_some();
            let err =
                |f: Option<Vec2>, f_hat: Vec2| f.filter(|_| estimated).map(|f| (f_hat - f).norm());
            let robot_err_px = seen.and_then(|(r, _)| err(r, e.robot));
            let target_err_px = seen.and_then(|(_, g)| err(g, e.target));
            let change = match (
                seen.and_then(|s| s.0),
                observed.get(&(k + 1)).and_then(|s| s.0),
            ) {
                (Some(a), Some(b)) if estimated => reading(k)
                    .zip(reading(k + 1))
                    .map(|(p0, p1)| (p1 - p0, b - a))
                    .filter(|(dp, _)| dp.norm() >= MIN_MOTION_MM),
                _ => None,
            };
            let jacobian_rel_err = match (camera, &t.truth) {
                (Some(c), Some(truth)) => {
                    StepErrors::measure(
                        c,
                        &Vec2::from(truth.robot),
                        &Vec2::from(truth.target),
                        Some(&e.jacobian),
                    )
                    .jacobian_rel
                }
                _ => f64::NAN,
            };
            StepScore {
                run: run.run,
                tick: k,
                robot_err_px,
                target_err_px,
                change_err_px: change.map(|(dp, df)| (e.jacobian * dp - df).norm()),
                change_px: change.map(|(_, df)| df.norm()),
                jacobian_rel_err,
            }
        })
        .collect()
}

/// A method's scores over every run's steps.
pub fn score_method(method: &str, runs: &[Vec<StepScore>], metrics: &MetricsConfig) -> MethodScore {
    let steps = || runs.iter().flatten();
    let (robot_rms_px, robots) = rms(steps().filter_map(|s| s.robot_err_px));
    let (target_rms_px, targets) = rms(steps().filter_map(|s| s.target_err_px));
    let (prediction_rms_px, predictions) = rms(steps()
        .filter_map(|s| s.robot_err_px)
        .chain(steps().filter_map(|s| s.target_err_px)));
    debug_assert_eq!(predictions, robots + targets);
    let (change_rms_px, changes) = rms(steps().filter_map(|s| s.change_err_px));
    let (num, den) = steps().fold((0.0, 0.0), |(n, d), s| {
        match (s.change_err_px, s.change_px) {
            (Some(e), Some(c)) => (n + e, d + c),
            _ => (n, d),
        }
    });
    let medians: Vec<f64> = runs
        .iter()
        .map(|steps| {
            let errors: Vec<StepErrors> = steps
                .iter()
                .map(|s| StepErrors {
                    image_px: 0.0,
                    workspace_mm: 0.0,
                    jacobian_rel: s.jacobian_rel_err,
                })
                .collect();
            summarize(&errors, metrics).jacobian_rel_err_median
        })
        .filter(|m| m.is_finite())
        .collect();
    MethodScore {
        method: method.to_owned(),
        rank: 0,
        prediction_rms_px,
        robot_rms_px,
        target_rms_px,
        predictions,
        change_rms_px,
        change_rel_err: if den > 0.0 { num / den } else { f64::NAN },
        changes,
        jacobian_rel_err_median: median(&medians),
    }
}

fn median(v: &[f64]) -> Option<f64> {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => None,
        n if n % 2 == 1 => Some(v[n / 2]),
        n => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

/// Ranks methods by prediction error (NaN last), setting each one's [`MethodScore::rank`];
/// returns them best first.
pub fn rank(mut scores: Vec<MethodScore>) -> Vec<MethodScore> {
    scores.sort_by(|a, b| {
        let key = |s: &MethodScore| {
            if s.prediction_rms_px.is_nan() {
                f64::INFINITY
            } else {
                s.prediction_rms_px
            }
        };
        key(a).total_cmp(&key(b))
    });
    for (i, s) in scores.iter_mut().enumerate() {
        s.rank = i + 1;
    }
    scores
}

#[cfg(test)]
mod tests {
    use super::*;

    fn score(method: &str, rms: f64) -> MethodScore {
        MethodScore {
            method: method.into(),
            rank: 0,
            prediction_rms_px: rms,
            robot_rms_px: rms,
            target_rms_px: rms,
            predictions: 1,
            change_rms_px: 0.0,
            change_rel_err: 0.0,
            changes: 0,
            jacobian_rel_err_median: None,
        }
    }

    #[test]
    fn methods_rank_by_prediction_error_with_nan_last() {
        let ranked = rank(vec![score("a", 3.0), score("b", f64::NAN), score("c", 1.0)]);
        let names: Vec<(&str, usize)> =
            ranked.iter().map(|s| (s.method.as_str(), s.rank)).collect();
        assert_eq!(names, [("c", 1), ("a", 2), ("b", 3)]);
    }

    #[test]
    fn rms_and_median_of_what_there_is() {
        assert_eq!(rms([3.0, 4.0].into_iter()), ((12.5f64).sqrt(), 2));
        assert!(rms(std::iter::empty()).0.is_nan());
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[1.0, 2.0]), Some(1.5));
        assert_eq!(median(&[]), None);
    }
}
