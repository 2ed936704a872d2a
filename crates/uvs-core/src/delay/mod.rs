//! Time-delay compensation around any base estimator (the paper's section 3).
//!
//! At tick k the newest frame is f_s with s = k − h. The [`DelayCompensator`] has three separate
//! switches ([`Compensation`]):
//!
//! 1. **align**: pair Δf_s = f_s − f_s' with Δp_s = p_s − p_s' from the odometry ring, looked up
//!    by the frame's own sequence numbers (the traditional method pairs it with p_k − p_{k−(s−s')});
//! 2. **fit**: keep the last r aligned estimates and fit every element j_mn as a polynomial of
//!    degree v in p_n (eq. 8–12, [`crate::polyfit`]), then evaluate it at the current p;
//! 3. **pre-compensate**: predict the robot's current image f̂_k = f_s + Σ_{i=s+1}^{k} Ĵ_i Δp_i
//!    (section 3, after eq. 12), and the target's current image with a [`TargetPredictor`].
//!
//! Beyond the paper, a fourth switch, **track** ([`tracking`]): the robot's image filtered at
//! frame time and re-propagated with odometry, and the target tracked in the plane by a bank of
//! motion models ([`crate::track`]).
//!
//! The named [`Method`]s are presets of those switches. `oracle` bypasses estimation: the host
//! hands it the true Jacobian and undelayed frames, as the lower bound; `undelayed` is
//! `tracking` on undelayed frames, the floor with an estimated Jacobian.
//!
//! Frames without a trustworthy stamp: [`age`] estimates each one's age from the image motion
//! and the odometry (`compensation.alignment = "estimated"`).
//!
//! Modules: [`method`] (the presets), [`odometry`] (the ring, step 1), [`fit`] (step 2),
//! [`target`] (the target's prediction, step 3), [`tracking`] (beyond the paper),
//! [`compensator`] (all together) and
//! [`samples`] (what goes in and out).

pub mod age;
pub mod compensator;
pub mod fit;
pub mod method;
pub mod odometry;
pub mod samples;
pub mod target;
#[cfg(test)]
mod tests;
pub mod tracking;

pub use age::{AgeConfig, Alignment, FrameAgeEstimator};
pub use compensator::{
    CompensatorConfig, CompensatorError, DelayCompensator, InitialJacobian, StartLimits,
};
pub use fit::{FitConfig, JacobianFit};
pub use method::{Compensation, Method, UnknownMethod};
pub use odometry::OdometryRing;
pub use samples::{Estimate, FrameFeatures, OdometryReading, Phase};
pub use target::{TargetConfig, TargetModel, TargetPredictor};
pub use tracking::{ModelSet, RobotImageFilter, TrackingConfig};
