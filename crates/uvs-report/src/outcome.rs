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
    /// The newest tick when the restarted service said it was ready for the run (it had
    /// rebuilt its stage and taken back its state).
    pub rejoined_at_tick: Option<u64>,
    /// `stop=MS`: the newest tick when the service was continued (SIGCONT).
    pub continued_at_tick: Option<u64>,
    /// Lock-step: the run started again from tick 0 after the restart (`rejoined_at_tick` 0),
    /// and this many ticks recorded before the fault were replayed and found equal, to the
    /// bit (null: real time, where a restarted service rejoins the run at its tick).
    pub replayed_ticks: Option<u64>,
    /// When the tracking error was back within 2× its steady RMS before the fault, to stay
    /// ([`recovered_tick`]; null: it never was, or there was no steady error before the fault
    /// to compare with).
    pub recovered_tick: Option<u64>,
}

impl FaultRecord {
    /// The tick the service was back (rejoined after its restart, or continued), if it came
    /// back.
    pub fn back_tick(&self) -> Option<u64> {
        self.rejoined_at_tick
            .or(self.continued_at_tick)
            .or(self.restarted_at_tick)
    }
}

/// Ticks the error must stay back within its band to count as recovered.
pub const RECOVERY_HOLD: usize = 5;

/// Ticks after the service is back within which the fault may still disturb the tracking (a
/// frame or command in flight, the delay line refilling); an excursion later is not counted as
/// the fault's (a natural one: the target path's own bends).
pub const DISTURBED_AFTER: usize = 5;

/// The fewest steady ticks before a fault that give it a steady RMS to recover to.
pub const MIN_STEADY_BEFORE: usize = 5;

/// When the tracking recovered from a fault at `fault_tick` whose service was back at
/// `back_tick`: the band is 2× the workspace error's RMS over the steady window before the fault
/// (`steady_from` .. `fault_tick`); recovery is the first tick after the last one out of the
/// band between the fault and [`DISTURBED_AFTER`] ticks after the service was back from which
/// the error's RMS over [`RECOVERY_HOLD`] ticks (or to the end of the run) is within the band.
/// A fault whose error never left the band recovered at once (`fault_tick`).
pub fn recovered_tick(
    errors: &[StepErrors],
    fault_tick: u64,
    back_tick: Option<u64>,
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
    let out = |t: usize| !(errors[t].workspace_mm <= band);
    let back = back_tick.map_or(fault, |b| (b as usize).max(fault));
    let window_end = (back + DISTURBED_AFTER).min(errors.len());
    let from = match (fault..window_end).rev().find(|&t| out(t)) {
        None => return Some(fault_tick),
        Some(last_out) => last_out + 1,
    };
    // Back within the band: the RMS over the next RECOVERY_HOLD ticks (one tick of the path's
    // own bends beyond 2× the steady RMS is common: every 20-30 ticks on the paper's ring).
    let rms_from = |t: usize| {
        let w = &errors[t..(t + RECOVERY_HOLD).min(errors.len())];
        (w.iter().map(|e| e.workspace_mm.powi(2)).sum::<f64>() / w.len() as f64).sqrt()
    };
    (from..errors.len())
        .find(|&t| rms_from(t) <= band)
        .map(|t| t as u64)
}

/// How a batch ended: `summary.json`'s status, reason, faults and warnings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BatchOutcome {
    /// How it ended.
    pub status: BatchStatus,
    /// Why, when it ended early.
    pub reason: Option<String>,
    /// Every fault and restart, in order.
    pub faults: Vec<FaultRecord>,
    /// What went wrong without ending the batch (e.g. an estimator that took no frame).
    pub warnings: Vec<String>,
    /// Across hosts: the offset of each other host's clock, as this host's bridge last
    /// measured it (empty on one host).
    pub clocks: Vec<ClockRecord>,
}

/// Another host's clock relative to this one's, as `summary.json` gives it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClockRecord {
    /// The other host.
    pub host: String,
    /// Its clock minus this host's, ms (the stamps that came from it were moved by minus
    /// this).
    pub offset_ms: f64,
    /// The true offset is within `offset_ms ± bound_ms` (half the round trip of the exchange
    /// it comes from), ms.
    pub bound_ms: f64,
    /// Exchanges in the bridge's window.
    pub exchanges: u32,
}

impl BatchOutcome {
    /// A batch that ran to its end with nothing to report.
    pub fn complete() -> Self {
        Self {
            status: BatchStatus::Complete,
            reason: None,
            faults: Vec::new(),
            warnings: Vec::new(),
            clocks: Vec::new(),
        }
    }
}

/// One line for each run that ran all its ticks but whose start did not complete
/// ([`crate::StartRecord::failure`]): such a batch has failed.
pub fn start_failures(records: &[crate::RunRecord]) -> Vec<String> {
    records
        .iter()
        .filter(|r| r.complete)
        .filter_map(|r| {
            let why = r.start.failure(r.errors.len())?;
            Some(format!("{} seed {}: {why}", r.method.name(), r.seed))
        })
        .collect()
}

impl BatchOutcome {
    /// Marks a batch that ended complete as failed when a run's start did not complete
    /// ([`start_failures`]): the first such run is the reason, every one a warning.
    pub fn fail_incomplete_starts(&mut self, records: &[crate::RunRecord]) {
        let failures = start_failures(records);
        if let Some(first) = failures.first()
            && self.status == BatchStatus::Complete
        {
            self.status = BatchStatus::Failed;
            self.reason = Some(first.clone());
        }
        self.warnings.extend(failures);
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
    fn recovery_is_after_the_last_tick_out_of_twice_the_steady_rms() {
        let m = MetricsConfig {
            steady_from: 2,
            ..Default::default()
        };
        let steady = [50.0, 9.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
        let run = |after: &[f64]| errs(&[&steady[..], after].concat());
        // Steady 1 mm before the fault at tick 8 (band 2 mm); the error grows, dips at 10,
        // is out again at 11 and back from 12 to stay.
        let e = run(&[6.0, 9.0, 1.5, 3.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(recovered_tick(&e, 8, Some(8), &m), Some(12));
        // The disturbance shows only after the service is back (at 9): still counted, up to
        // DISTURBED_AFTER ticks after.
        let e = run(&[1.0, 1.0, 1.0, 1.0, 8.0, 8.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(recovered_tick(&e, 8, Some(9), &m), Some(14));
        // Later than that, it is not the fault's.
        let e = run(&[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 8.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(recovered_tick(&e, 8, Some(9), &m), Some(8));
        // Never back within the band to stay.
        let e = run(&[6.0, 9.0, 3.0, 3.0]);
        assert_eq!(recovered_tick(&e, 8, None, &m), None);
        // Too few steady ticks before the fault to compare with.
        assert_eq!(recovered_tick(&e, 5, None, &m), None);
        // A fault that does not disturb anything recovered at once.
        let e = run(&[1.0; 20]);
        assert_eq!(recovered_tick(&e, 8, Some(9), &m), Some(8));
        // Back in the band in RMS over the hold: one tick of a bend (3 mm, at tick 14) just
        // after the disturbed window does not push recovery past it.
        let e = run(&[6.0, 9.0, 1.0, 1.0, 1.0, 1.0, 3.0, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(recovered_tick(&e, 8, Some(8), &m), Some(10));
        // An excursion long after the service was back is not the fault's.
        let mut after = [1.0; 30];
        after[25] = 9.0;
        assert_eq!(recovered_tick(&run(&after), 8, Some(9), &m), Some(8));
    }
}
