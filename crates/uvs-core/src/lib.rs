//! The science of uvs, pure and deterministic.
//!
//! * [`camera`]: a pinhole camera with Brown–Conrady distortion (OpenCV conventions) over the plane
//!   z = 0, its projection and its true image Jacobian (used only for metrics and the oracle).
//! * [`estimator`]: online image-Jacobian estimators behind one trait, [`estimator::JacobianEstimator`]:
//!   Broyden, recursive least squares (paper eq. 6–7) and a Kalman filter on vec(J).
//! * [`homography`]: the camera's plane-to-image homography, estimated online from the
//!   robot's own frames (the direct linear transform by recursive least squares).
//! * [`polyfit`]: stable weighted least-squares polynomial fits (paper eq. 9–12).
//! * [`delay`]: the paper's time-delay compensation as a wrapper around any base estimator.
//! * [`track`]: a point tracked in the plane by a bank of Kalman motion models (constant
//!   velocity, constant acceleration, coordinated turn) scored by their forecasts.
//! * [`control`]: the image-based control law with a damped pseudo-inverse.
//! * [`drive`]: the point-tracking law that turns a displacement command into a
//!   differential-drive base's step (v, ω over a tick).
//! * [`linalg`]: the small linear algebra both of them share.
//! * [`image`]: 8-bit frame geometry shared by the renderer and the feature extractor.
//! * [`metrics`]: per-step errors and per-run summary figures.
//!
//! Nothing here does I/O, reads a clock or touches shared memory: given the same inputs, every
//! function returns the same bits.

pub mod camera;
pub mod control;
pub mod delay;
pub mod drive;
pub mod estimator;
pub mod homography;
pub mod image;
pub mod linalg;
pub mod metrics;
pub mod polyfit;
pub mod track;

pub use nalgebra;

/// A 2-vector of f64 (image point in px, or plane point in mm).
pub type Vec2 = nalgebra::Vector2<f64>;
/// A 3-vector of f64.
pub type Vec3 = nalgebra::Vector3<f64>;
/// A 2×2 matrix of f64 (the planar image Jacobian, px per mm).
pub type Mat2 = nalgebra::Matrix2<f64>;

/// True when every entry of a matrix is finite.
pub fn all_finite<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> bool {
    m.iter().all(|x| x.is_finite())
}
