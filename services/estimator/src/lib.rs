//! The estimator stage: features + odometry → estimate, hosting a [`DelayCompensator`] over the
//! configured base estimator and method.

pub mod host;

use uvs_core::Mat2;
use uvs_core::delay::{
    CompensatorConfig, CompensatorError, DelayCompensator, Estimate, FrameFeatures, OdometryReading,
};

/// The planar estimator stage (M = N = 2).
#[derive(Debug, Clone)]
pub struct EstimatorStage {
    compensator: DelayCompensator<2, 2>,
}

impl EstimatorStage {
    /// Builds the stage.
    pub fn new(config: CompensatorConfig<2, 2>) -> Result<Self, CompensatorError> {
        Ok(Self {
            compensator: DelayCompensator::new(config)?,
        })
    }

    /// The hosted compensator.
    pub fn compensator(&self) -> &DelayCompensator<2, 2> {
        &self.compensator
    }

    /// One tick: the newest frame's features (if a new one arrived), this tick's odometry, and
    /// the true Jacobian for the `oracle` method only.
    pub fn step(
        &mut self,
        frame: Option<&FrameFeatures<2>>,
        odometry: &OdometryReading<2>,
        true_jacobian: Option<&Mat2>,
    ) -> Estimate<2, 2> {
        self.compensator.step(frame, odometry, true_jacobian)
    }

    /// One real-time tick: every frame that arrived since the last tick (oldest first), this
    /// tick's odometry, and the true Jacobian for the `oracle` method only.
    pub fn step_frames<'a>(
        &mut self,
        frames: impl IntoIterator<Item = &'a FrameFeatures<2>>,
        odometry: &OdometryReading<2>,
        true_jacobian: Option<&Mat2>,
    ) -> Estimate<2, 2> {
        self.compensator
            .step_frames(frames, odometry, true_jacobian)
    }
}
