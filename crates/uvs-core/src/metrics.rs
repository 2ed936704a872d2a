//! Per-step errors and per-run summary figures.

use serde::{Deserialize, Serialize};

/// The errors of one step, measured with the *true* camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepErrors {
    /// ‖image(robot) − image(target)‖ through the true camera, px.
    pub image_px: f64,
    /// ‖robot − target‖ on the plane, mm.
    pub workspace_mm: f64,
    /// ‖Ĵ − J‖_F / ‖J‖_F with J the true Jacobian at the robot.
    pub jacobian_rel: f64,
}

impl StepErrors {
    /// Measures one step through the true `camera`: the robot and target on the plane (mm) and
    /// the Ĵ the controller used, if any. A point the camera does not see, or no Ĵ, gives NaN.
    pub fn measure(
        camera: &crate::camera::Camera,
        robot: &crate::Vec2,
        target: &crate::Vec2,
        jacobian: Option<&crate::Mat2>,
    ) -> Self {
        let image_px = match (camera.project_plane(robot), camera.project_plane(target)) {
            (Some(a), Some(b)) => (a - b).norm(),
            _ => f64::NAN,
        };
        let jacobian_rel = match (camera.plane_jacobian(robot), jacobian) {
            (Some(j), Some(e)) => (e - j).norm() / j.norm(),
            _ => f64::NAN,
        };
        Self {
            image_px,
            workspace_mm: (robot - target).norm(),
            jacobian_rel,
        }
    }
}

/// Thresholds and the steady-state window of a run summary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsConfig {
    /// The target counts as reached below this workspace error, mm.
    pub reach_mm: f64,
    /// The run counts as settled once the image error stays below this, px.
    pub settle_px: f64,
    /// The run diverged if the workspace error exceeds this, mm (or is not finite).
    pub diverge_mm: f64,
    /// First step of the steady-state window (inclusive).
    pub steady_from: usize,
    /// Last step of the steady-state window (inclusive).
    pub steady_to: usize,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            reach_mm: 15.0,
            settle_px: 2.0,
            diverge_mm: 1000.0,
            steady_from: 20,
            steady_to: 99,
        }
    }
}

/// The figures of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// First step with workspace error below `reach_mm`.
    pub reach_step: Option<usize>,
    /// Largest workspace error after `reach_step`, mm.
    pub peak_after_reach_mm: Option<f64>,
    /// First step after which the image error stays below `settle_px`.
    pub settle_step: Option<usize>,
    /// RMS workspace error over the steady window, mm.
    pub steady_rms_mm: f64,
    /// RMS image error over the steady window, px.
    pub steady_rms_px: f64,
    /// Median relative Jacobian error over the steady window.
    pub jacobian_rel_err_median: f64,
    /// Whether the run diverged.
    pub diverged: bool,
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        (sum / n as f64).sqrt()
    }
}

/// The median of finite and non-finite values alike (NaN sorts last); NaN when empty.
pub fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(|a, b| a.total_cmp(b));
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Summarises one run's per-step errors.
pub fn summarize(steps: &[StepErrors], config: &MetricsConfig) -> RunSummary {
    let reach_step = steps.iter().position(|s| s.workspace_mm < config.reach_mm);
    let peak_after_reach_mm = reach_step.map(|r| {
        steps[r..]
            .iter()
            .map(|s| s.workspace_mm)
            .fold(
                0.0,
                |a: f64, b| if b.is_nan() { f64::NAN } else { a.max(b) },
            )
    });
    let settle_step = match steps.iter().rposition(|s| !(s.image_px < config.settle_px)) {
        None if steps.is_empty() => None,
        None => Some(0),
        Some(last_bad) if last_bad + 1 < steps.len() => Some(last_bad + 1),
        Some(_) => None,
    };
    let to = config.steady_to.min(steps.len().saturating_sub(1));
    let window = if config.steady_from <= to && !steps.is_empty() {
        &steps[config.steady_from..=to]
    } else {
        &steps[0..0]
    };
    let mut jac: Vec<f64> = window.iter().map(|s| s.jacobian_rel).collect();
    RunSummary {
        reach_step,
        peak_after_reach_mm,
        settle_step,
        steady_rms_mm: rms(window.iter().map(|s| s.workspace_mm)),
        steady_rms_px: rms(window.iter().map(|s| s.image_px)),
        jacobian_rel_err_median: median(&mut jac),
        diverged: steps
            .iter()
            .any(|s| !(s.workspace_mm <= config.diverge_mm) || !s.image_px.is_finite()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steps(ws: &[f64], px: &[f64]) -> Vec<StepErrors> {
        ws.iter()
            .zip(px)
            .map(|(&w, &p)| StepErrors {
                image_px: p,
                workspace_mm: w,
                jacobian_rel: w / 100.0,
            })
            .collect()
    }

    #[test]
    fn summary_figures_on_a_known_run() {
        let s = steps(
            &[400.0, 100.0, 14.0, 20.0, 3.0, 4.0, 0.0],
            &[100.0, 30.0, 3.0, 5.0, 1.0, 1.5, 0.5],
        );
        let cfg = MetricsConfig {
            steady_from: 4,
            steady_to: 99,
            ..Default::default()
        };
        let r = summarize(&s, &cfg);
        assert_eq!(r.reach_step, Some(2));
        assert_eq!(r.peak_after_reach_mm, Some(20.0));
        assert_eq!(r.settle_step, Some(4));
        assert!((r.steady_rms_mm - (25.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((r.jacobian_rel_err_median - 0.03).abs() < 1e-12);
        assert!(!r.diverged);
    }

    #[test]
    fn never_settling_and_diverging_runs() {
        let s = steps(&[400.0, 2000.0, f64::NAN], &[1.0, 1.0, 5.0]);
        let r = summarize(&s, &MetricsConfig::default());
        assert_eq!(r.reach_step, None);
        assert_eq!(r.settle_step, None);
        assert!(r.diverged);
        assert!(r.steady_rms_mm.is_nan(), "window beyond the run");
    }

    #[test]
    fn median_of_even_and_odd_counts() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&mut []).is_nan());
    }
}
