//! A finished run as the recorder keeps it, and the one function that turns a step's samples
//! into its errors and its `steps.csv` row: `uvs sim` and the pipeline's recorder both use it,
//! so their files agree bit for bit.

use crate::outcome::Gaps;
use crate::steps::StepRow;
use uvs_core::camera::Camera;
use uvs_core::delay::{Estimate, FrameFeatures, Method, Phase};
use uvs_core::metrics::{RunSummary, StepErrors};
use uvs_core::{Mat2, Vec2};

/// One finished run.
#[derive(Debug, Clone)]
pub struct RunRecord {
    /// The method.
    pub method: Method,
    /// The seed.
    pub seed: u64,
    /// Per-step rows (empty unless recorded).
    pub rows: Vec<StepRow>,
    /// Per-step errors.
    pub errors: Vec<StepErrors>,
    /// The run's figures.
    pub summary: RunSummary,
    /// False when the run ended early: `rows` and `errors` hold the ticks up to its end.
    pub complete: bool,
    /// Ticks that lacked a sample, and periods the robot stood still.
    pub gaps: Gaps,
    /// Real time: the machine's steal time from the run's start to its record, ms summed over
    /// CPUs (`/proc/stat`): time the hypervisor gave to others while this VM's vCPUs were ready.
    /// `None` in lock-step and where it cannot be read.
    pub steal_ms: Option<f64>,
    /// Each frame the estimator took, as measured on the bus (empty for `uvs sim`).
    pub frames: Vec<FrameDelay>,
    /// Capture → command, ns, of every command that derives from a frame, from the recorder's
    /// copy of the commands (empty for `uvs sim`): what `uvs bench pipeline` compares with and
    /// without the probe.
    pub end_to_end_ns: Vec<u64>,
    /// How its start went.
    pub start: StartRecord,
    /// Real time: each frame the estimator took that showed both markers, as its own tick and
    /// the distance in it from the robot's marker to the target's, px, from its features
    /// (empty for `uvs sim`): the error the camera itself sees.
    pub sighted: Vec<(u64, f64)>,
}

/// The camera's own view of a run's error over ticks `from..=to`: the RMS and the largest of
/// the robot-to-target marker distances of the frames whose own tick lies there.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SightedError {
    /// Frames in the window.
    pub frames: usize,
    /// RMS distance, px.
    pub rms_px: f64,
    /// Largest distance, px.
    pub max_px: f64,
}

impl SightedError {
    /// Over the frames of `sighted` whose own tick is within `from..=to`; `None` without any.
    pub fn over(sighted: &[(u64, f64)], from: u64, to: u64) -> Option<Self> {
        let d: Vec<f64> = sighted
            .iter()
            .filter(|(k, _)| (from..=to).contains(k))
            .map(|&(_, d)| d)
            .collect();
        (!d.is_empty()).then(|| SightedError {
            frames: d.len(),
            rms_px: (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt(),
            max_px: d.iter().copied().fold(0.0, f64::max),
        })
    }
}

/// How a run's start went, from its estimates' phases: when it began to servo, or that it
/// failed ([`Phase::StartFailed`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StartRecord {
    /// The first tick that servoed (`None`: none did).
    pub servo_from: Option<u64>,
    /// The tick the start failed at, if it did.
    pub failed_at: Option<u64>,
}

impl StartRecord {
    /// Takes the phase of tick `tick`'s estimate (`None`: no estimate was recorded).
    pub fn observe(&mut self, tick: u64, phase: Option<&Phase<2>>) {
        match phase {
            Some(Phase::Servo) => {
                self.servo_from.get_or_insert(tick);
            }
            Some(Phase::StartFailed) => {
                self.failed_at.get_or_insert(tick);
            }
            _ => {}
        }
    }

    /// Why the start of a run that ran all its `ticks` did not complete, if it did not.
    pub fn failure(&self, ticks: usize) -> Option<String> {
        match (self.failed_at, self.servo_from) {
            (Some(at), _) => Some(format!(
                "its start did not complete by tick {at} (estimator.init.max_ticks): no frame showed the robot, or the moves it made did not span the plane; the robot was held still"
            )),
            (None, None) => Some(format!(
                "its start did not complete within the run's {ticks} ticks (no frame showed the robot, or its moves did not span the plane)"
            )),
            (None, Some(_)) => None,
        }
    }
}

/// How old a frame was when the estimator took it, measured from the samples' stamps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameDelay {
    /// The tick that took it.
    pub tick: u64,
    /// The capture tick the estimator gave it (its number, or with `camera.sequence` other
    /// than `"counted"` the age it estimated).
    pub given_tick: u64,
    /// The frame's own tick (the robot's tick it shows), found by its capture time; `None`
    /// when the recorder did not see it.
    pub frame_tick: Option<u64>,
    /// The tick that took it minus the frame's own tick (with `camera.sequence` other than
    /// `"counted"`, minus the capture tick the estimator gave it).
    pub lag_ticks: i64,
    /// From its capture to the estimator's receipt of the tick that took it, ns.
    pub age_ns: u64,
    /// From its capture to its features' publication (the frame ready for the estimator,
    /// before it waits for a tick), ns; `None` without a features hop.
    pub arrival_ns: Option<u64>,
}

fn arr(v: Vec2) -> [f64; 2] {
    [v.x, v.y]
}

fn row_major(j: &Mat2) -> [f64; 4] {
    [j[(0, 0)], j[(0, 1)], j[(1, 0)], j[(1, 1)]]
}

/// What one step of a run consists of, as the recorder sees it.
#[derive(Debug, Clone, Copy)]
pub struct StepInputs<'a> {
    /// The run's seed.
    pub seed: u64,
    /// The run's method.
    pub method: Method,
    /// The tick.
    pub tick: u64,
    /// True robot position, mm.
    pub robot: Vec2,
    /// True target position, mm.
    pub target: Vec2,
    /// The features delivered to the estimator this tick (`None`: no frame yet).
    pub delivered: Option<&'a FrameFeatures<2>>,
    /// The estimate (`None`: none was recorded for this tick).
    pub estimate: Option<&'a Estimate<2, 2>>,
    /// The command (`None`: none was recorded for this tick).
    pub command: Option<Vec2>,
    /// What the robot executed over the period after this tick, and its name (see
    /// [`StepRow::execution`]).
    pub executed: (Option<Vec2>, &'static str),
}

impl StepInputs<'_> {
    /// Lock-step: every command is executed, over the period after its tick.
    pub fn fresh(command: Vec2) -> (Option<Vec2>, &'static str) {
        (Some(command), "fresh")
    }
}

/// Turns one step into its errors and its `steps.csv` row, measuring with the true camera.
/// `uvs sim` and the pipeline's recorder both use this, so their files agree bit for bit.
pub fn record_step(camera: &Camera, s: StepInputs<'_>) -> (StepErrors, StepRow) {
    let true_j = camera.plane_jacobian(&s.robot);
    let robot_px = camera.project_plane(&s.robot);
    let target_px = camera.project_plane(&s.target);
    let est = s.estimate;
    let e = StepErrors::measure(camera, &s.robot, &s.target, est.map(|e| &e.jacobian));
    let row = StepRow {
        seed: s.seed,
        method: s.method.name(),
        step: s.tick,
        frame_seq: est.and_then(|e| e.frame_seq),
        robot: arr(s.robot),
        target: arr(s.target),
        robot_px: robot_px.map(arr),
        target_px: target_px.map(arr),
        observed_robot_px: s.delivered.and_then(|f| f.robot).map(arr),
        observed_target_px: s.delivered.and_then(|f| f.target).map(arr),
        predicted_robot_px: est.map(|e| arr(e.robot)),
        predicted_target_px: est.map(|e| arr(e.target)),
        jacobian: est.map(|e| row_major(&e.jacobian)),
        true_jacobian: true_j.as_ref().map(row_major),
        command: s.command.map(arr),
        executed: s.executed.0.map(arr),
        execution: s.executed.1,
        image_err_px: e.image_px,
        workspace_err_mm: e.workspace_mm,
        jacobian_rel_err: e.jacobian_rel,
    };
    (e, row)
}
