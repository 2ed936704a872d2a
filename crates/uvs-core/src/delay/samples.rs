//! What the compensator takes in (a frame's features, an odometry reading) and gives out (the
//! estimate for the controller, with its phase).

use nalgebra::{SMatrix, SVector};

/// One frame's features, as the estimator receives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameFeatures<const M: usize> {
    /// Sequence number of the frame (the tick it was captured at).
    pub seq: u64,
    /// The robot's image features, if found.
    pub robot: Option<SVector<f64, M>>,
    /// The target's image features, if found.
    pub target: Option<SVector<f64, M>>,
    /// When the frame reached the estimator, in ticks of the robot's clock (tick k begins at
    /// k): real time only, where a frame comes at any time between two ticks. `None` in
    /// lock-step, where every frame is taken at a tick.
    pub arrival: Option<f64>,
}

/// One odometry reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryReading<const N: usize> {
    /// The tick it belongs to.
    pub seq: u64,
    /// The robot's measured position (mm).
    pub position: SVector<f64, N>,
}

/// What the controller should do this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase<const N: usize> {
    /// Make this exploratory move (mm) to initialise Ĵ.
    Explore(SVector<f64, N>),
    /// Hold still: no frame has shown the robot yet (sight before motion), or waiting for
    /// the frames of the exploratory moves.
    Hold,
    /// Servo on the estimate.
    Servo,
    /// Hold still for good: the start did not complete within its bound
    /// ([`super::StartLimits::max_ticks`]); the run has failed.
    StartFailed,
}

/// The estimator's output at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate<const M: usize, const N: usize> {
    /// The tick.
    pub tick: u64,
    /// Sequence number of the newest frame used (`None` before the first one).
    pub frame_seq: Option<u64>,
    /// What the controller should do.
    pub phase: Phase<N>,
    /// Ĵ for the controller (extrapolated to p_k when fitting).
    pub jacobian: SMatrix<f64, M, N>,
    /// Newest aligned (or traditional) base estimate, before any fit.
    pub base_jacobian: SMatrix<f64, M, N>,
    /// The robot's image position for the controller (f̂_k, or the stale f_s).
    pub robot: SVector<f64, M>,
    /// The target's image position for the controller.
    pub target: SVector<f64, M>,
    /// Predicted target image motion over the next tick (feed-forward).
    pub target_motion: SVector<f64, M>,
}
