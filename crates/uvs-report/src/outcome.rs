//! How a batch ended, for `summary.json`: its status and reason, each run's gaps, and every
//! fault and restart with the tick the tracking recovered at.

use serde::Serialize;
use uvs_core::metrics::{MetricsConfig, StepErrors};

/// How a batch ended (`summary.json`'s `"status"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BatchStatus {
    /// Every run ran all its ticks.
    Complete,
    /// SIGINT or SIGTERM ended it; what was recorded is written.
    Interrupted,
    /// A service exhausted its restarts (or may not restart), or a run stalled; what was
    /// recorded is written.
    Failed,
}

/// Ticks of a run that lack a sample: nothing is made up for them, they are counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Gaps {
    /// Ticks with no ground truth (the odometry was down or stalled: the robot stood still).
    pub truth: u64,
    /// Ticks with no estimate.
    pub estimate: u64,
    /// Ticks with no command.
    pub command: u64,
    /// Periods in which the robot executed no command (none arrived, only stale ones did, or
    /// its odometry was down).
    pub stood_still: u64,
}

/// One fault (injected with `--fault`, or an exit nobody asked for) and what followed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FaultRecord {
    /// The service.
    pub service: String,
    /// The run (index in the batch) it happened in.
    pub run: u64,
    /// The newest tick when it happened.
    pub tick: u64,
    /// `kill`, `term`, `stop=MS` (injected), or `exit` (the service exited by itself).
    pub kind: String,
    /// How the service exited, if it did.
    pub exit: Option<String>,
    /// The newest tick when the restarted service was started (null: not restarted).
    pub restarted_at_tick: Option<u64>,
    /// The first tick from which the tracking error stayed within 2× its steady RMS before
    /// the fault for [`RECOVERY_HOLD`] ticks (null: it never did, or there was no steady
    /// error before the fault to compare with).
    pub recovered_tick: Option<u64>,
}

/// Ticks the error must stay back within its band to count as recovered.
pub const RECOVERY_HOLD: usize = 5;

/// The fewest steady ticks before a fault that give it a steady RMS to recover to.
pub const MIN_STEADY_BEFORE: usize = 5;

/// The first tick ≥ `fault_tick` from which the workspace error stays within 2× its RMS over
/// the steady window before the fault (`steady_from` .. `fault_tick`) for [`RECOVERY_HOLD`]
/// ticks (or to the end of the run).
pub fn recovered_tick(
    errors: &[StepErrors],
    fault_tick: u64,
    metrics: &MetricsConfig,
) -> Option<u64> {
    let fault = (fault_tick as usize).min(errors.len());
    let before = errors.get(metrics.steady_from..fault)?;
    if before.len() < MIN_STEADY_BEFORE {
        return None;
    }
    let rms =
        (before.iter().map(|e| e.workspace_mm.powi(2)).sum::<f64>() / before.len() as f64).sqrt();
    let band = 2.0 * rms;
    (fault..errors.len())
        .find(|&t| {
            errors[t..(t + RECOVERY_HOLD).min(errors.len())]
                .iter()
                .all(|e| e.workspace_mm <= band)
        })
        .map(|t| t as u64)
}

/// How a batch ended: `summary.json`'s status, reason, faults and warnings.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct BatchOutcome {
    /// How it ended.
    pub status: BatchStatus,
    /// Why, when it ended early.
    pub reason: Option<String>,
    /// Every fault and restart, in order.
    pub faults: Vec<FaultRecord>,
    /// What went wrong without ending the batch (e.g. an estimator that took no frame).
    pub warnings: Vec<String>,
}

impl BatchOutcome {
    /// A batch that ran to its end with nothing to report.
    pub fn complete() -> Self {
        Self {
            status: BatchStatus::Complete,
            reason: None,
            faults: Vec::new(),
            warnings: Vec::new(),
        }
    }
}

/// Warnings about runs that ran but cannot have servoed: an estimator that got no frame with
/// a marker in it (frames too large to deliver in time, markers outside the image, a camera
/// that never ran).
pub fn warnings(records: &[crate::RunRecord]) -> Vec<String> {
    records
        .iter()
        .filter(|r| {
            !r.rows.is_empty()
                && r.rows
                    .iter()
                    .all(|row| row.observed_robot_px.is_none() && row.observed_target_px.is_none())
        })
        .map(|r| {
            format!(
                "{} seed {}: the estimator got no frame with a marker in {} ticks: it never saw the scene (frames too large or too slow for the period, or markers outside the image)",
                r.method.name(),
                r.seed,
                r.rows.len()
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn errs(ws: &[f64]) -> Vec<StepErrors> {
        ws.iter()
            .map(|&w| StepErrors {
                image_px: w,
                workspace_mm: w,
                jacobian_rel: 0.0,
            })
            .collect()
    }

    #[test]
    fn recovery_is_the_first_tick_that_stays_within_twice_the_steady_rms() {
        let m = MetricsConfig {
            steady_from: 2,
            ..Default::default()
        };
        // Steady 1 mm before the fault at tick 8 (band 2 mm); the error grows, then back
        // within 2 mm from tick 12, with a one-tick excursion at 11 after a dip at 10.
        let e = errs(&[
            50.0, 9.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 6.0, 9.0, 1.5, 3.0, 2.0, 1.0, 1.0, 1.0, 1.0,
            1.0,
        ]);
        assert_eq!(recovered_tick(&e, 8, &m), Some(12));
        // Never back within the band.
        let e = errs(&[50.0, 9.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 6.0, 9.0, 3.0, 3.0]);
        assert_eq!(recovered_tick(&e, 8, &m), None);
        // Too few steady ticks before the fault to compare with.
        assert_eq!(recovered_tick(&e, 5, &m), None);
        // A fault that does not disturb anything has recovered at once.
        let e = errs(&[50.0, 9.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(recovered_tick(&e, 8, &m), Some(8));
    }
}
