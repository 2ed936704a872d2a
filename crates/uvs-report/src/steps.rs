//! `steps.csv`: one row per (seed, method, step), formatted deterministically (shortest
//! round-trip floats, absent and non-finite values as empty fields), so the same runs give
//! byte-identical files.

use std::io::{self, Write};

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
    /// Robot image position the controller used (f̂_k or stale f), px (none: no estimate).
    pub predicted_robot_px: Option<[f64; 2]>,
    /// Target image position the controller used, px.
    pub predicted_target_px: Option<[f64; 2]>,
    /// Ĵ the controller used, row-major, px/mm.
    pub jacobian: Option<[f64; 4]>,
    /// True J at the robot, row-major, px/mm.
    pub true_jacobian: Option<[f64; 4]>,
    /// Commanded displacement, mm (none: no command for this tick).
    pub command: Option<[f64; 2]>,
    /// The displacement the robot executed over the period after this tick, mm (none: not
    /// known, the run ended or the robot's odometry was down).
    pub executed: Option<[f64; 2]>,
    /// What it executed: `fresh` (this tick's command), `late` (an earlier tick's), `held` (no
    /// command came: the one before, within `robot.hold_ms`), `none` (no command came),
    /// `stale` (only commands older than `robot.command_timeout_ms` came),
    /// `down` (its odometry was stalled or restarting) or `end` (the run's last tick).
    pub execution: &'static str,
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
cmd_x,cmd_y,exec_x,exec_y,exec,image_err_px,workspace_err_mm,jacobian_rel_err";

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
        nums(out, r.predicted_robot_px)?;
        nums(out, r.predicted_target_px)?;
        nums(out, r.jacobian)?;
        nums(out, r.true_jacobian)?;
        nums(out, r.command)?;
        nums(out, r.executed)?;
        write!(out, ",{}", r.execution)?;
        num(out, r.image_err_px)?;
        num(out, r.workspace_err_mm)?;
        num(out, r.jacobian_rel_err)?;
        writeln!(out)?;
    }
    Ok(())
}
