//! How a restarted service rejoins the run it left: the supervisor writes a [`Resume`] file
//! (bincode 2.0.1) from what it recorded off the bus and starts the service with
//! `--resume FILE`. The service then rebuilds its stage for the run's method and seed, takes
//! back its state from the file, reports ready for the run and goes on from the current tick.
//!
//! The state comes from the supervisor because a crash cannot take it there: iceoryx2's history
//! does not outlive a crashed publisher. What each stage needs:
//!
//! * the odometry: the robot's last published pose and odometry reading, and the clock's origin;
//! * the estimator: its journal ([`uvs_msg::EstimatorInput`] of every tick it estimated), which
//!   it replays through a fresh stage to get its exact state back (Ĵ, covariance, fit window,
//!   target predictor, odometry ring, exploration), plus the odometry of the ticks it missed;
//! * every other stage: nothing but the run.

use serde::{Deserialize, Serialize};
use std::path::Path;
use uvs_core::Vec2;
use uvs_core::delay::{FrameFeatures, Method, OdometryReading};
use uvs_msg::EstimatorInput;

/// A resume file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    /// The file could not be read or written.
    #[error("resume file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a resume file of this build.
    #[error("resume file {path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
}

/// The robot as the odometry last published it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// The tick of that sample.
    pub tick: u64,
    /// True position, mm.
    pub position: [f64; 2],
    /// True heading, rad.
    pub heading: f64,
    /// The odometry reading, mm.
    pub measured: [f64; 2],
}

/// One frame of a journal step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JournalFrame {
    /// Its sequence number.
    pub seq: u64,
    /// Robot marker, px.
    pub robot: Option<[f64; 2]>,
    /// Target marker, px.
    pub target: Option<[f64; 2]>,
    /// When it reached the estimator, ticks (real time).
    pub arrival: Option<f64>,
}

/// One tick of the estimator's journal: what its stage took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JournalStep {
    /// The tick.
    pub tick: u64,
    /// The odometry reading, mm.
    pub position: [f64; 2],
    /// The frames taken, oldest first.
    pub frames: Vec<JournalFrame>,
    /// The true Jacobian given (the oracle), row-major.
    pub true_j: Option<[f64; 4]>,
}

impl JournalStep {
    /// The step an [`EstimatorInput`] records.
    pub fn of(input: &EstimatorInput) -> Self {
        Self {
            tick: input.header.tick,
            position: input.position,
            frames: input
                .frames()
                .map(|f| JournalFrame {
                    seq: f.seq,
                    robot: f.robot.map(|v| [v.x, v.y]),
                    target: f.target.map(|v| [v.x, v.y]),
                    arrival: f.arrival,
                })
                .collect(),
            true_j: (input.has_true_j != 0).then_some(input.true_j),
        }
    }

    /// The odometry reading.
    pub fn reading(&self) -> OdometryReading<2> {
        OdometryReading {
            seq: self.tick,
            position: Vec2::from(self.position),
        }
    }

    /// The frames, as the stage takes them.
    pub fn frames(&self) -> Vec<FrameFeatures<2>> {
        self.frames
            .iter()
            .map(|f| FrameFeatures {
                seq: f.seq,
                robot: f.robot.map(Vec2::from),
                target: f.target.map(Vec2::from),
                arrival: f.arrival,
            })
            .collect()
    }

    /// The true Jacobian given, if any.
    pub fn true_jacobian(&self) -> Option<uvs_core::Mat2> {
        self.true_j
            .map(|j| uvs_core::Mat2::new(j[0], j[1], j[2], j[3]))
    }
}

/// What a restarted service needs to rejoin its run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Resume {
    /// The run index.
    pub run: u64,
    /// The run's method (its index in `Method::ALL`).
    pub method: u32,
    /// The run's seed.
    pub seed: u64,
    /// When the run's tick 0 began (CLOCK_MONOTONIC ns): the robot's clock is
    /// `origin_ns + k × period`.
    pub origin_ns: u64,
    /// The robot as last published (the odometry's own state).
    pub robot: Option<RobotState>,
    /// The estimator's journal, in tick order.
    pub journal: Vec<JournalStep>,
    /// Odometry readings of the ticks after the journal's last (the estimator missed them),
    /// in tick order.
    pub missed: Vec<(u64, [f64; 2])>,
}

/// Magic and version at the start of a resume file.
const MAGIC: &[u8; 8] = b"uvsres02";

impl Resume {
    /// The run's method.
    pub fn method(&self) -> Option<Method> {
        Method::ALL.get(self.method as usize).copied()
    }

    /// Writes the file (atomically: a temporary file renamed into place).
    pub fn write(&self, path: &Path) -> Result<(), ResumeError> {
        let io = |source| ResumeError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut bytes = MAGIC.to_vec();
        bincode::serde::encode_into_std_write(self, &mut bytes, bincode::config::standard())
            .map_err(|e| ResumeError::Format {
                path: path.display().to_string(),
                reason: e.to_string(),
            })?;
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, bytes).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads a file [`Resume::write`] wrote.
    pub fn read(path: &Path) -> Result<Self, ResumeError> {
        let bytes = std::fs::read(path).map_err(|source| ResumeError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let format = |reason: String| ResumeError::Format {
            path: path.display().to_string(),
            reason,
        };
        let body = bytes
            .strip_prefix(MAGIC.as_slice())
            .ok_or_else(|| format("not a resume file of this version".into()))?;
        let (resume, used): (Resume, usize) =
            bincode::serde::decode_from_slice(body, bincode::config::standard())
                .map_err(|e| format(e.to_string()))?;
        if used != body.len() {
            return Err(format(format!("{} bytes after the end", body.len() - used)));
        }
        Ok(resume)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resume_file_round_trips_bit_for_bit_and_a_bad_one_is_refused() {
        let r = Resume {
            run: 3,
            method: 2,
            seed: 7,
            origin_ns: 123_456_789,
            robot: Some(RobotState {
                tick: 150,
                position: [1.0 / 3.0, -2.5],
                heading: 0.1,
                measured: [f64::MIN_POSITIVE, 1e300],
            }),
            journal: vec![JournalStep {
                tick: 0,
                position: [0.1, 0.2],
                frames: vec![JournalFrame {
                    seq: 0,
                    robot: Some([320.125, 1.0 / 7.0]),
                    target: None,
                    arrival: Some(2.0 + 1.0 / 3.0),
                }],
                true_j: Some([1.0, 2.0, 3.0, 4.0]),
            }],
            missed: vec![(1, [0.3, 0.4])],
        };
        let dir = std::env::temp_dir().join(format!("uvs-resume-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("r.bin");
        r.write(&path).expect("write");
        assert_eq!(Resume::read(&path).expect("read"), r);
        std::fs::write(&path, b"uvsres02\xff\xff").expect("write");
        assert!(matches!(
            Resume::read(&path),
            Err(ResumeError::Format { .. })
        ));
        std::fs::write(&path, b"garbage").expect("write");
        assert!(matches!(
            Resume::read(&path),
            Err(ResumeError::Format { .. })
        ));
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
