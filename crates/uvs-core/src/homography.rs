//! The plane-to-image homography of an uncalibrated camera, estimated online from the robot's
//! own frames: its odometry p and where the image showed it, f.
//!
//! A pinhole camera maps the plane z = 0 to its image by a homography (Hartley & Zisserman,
//! *Multiple View Geometry*, 2nd ed., §2.3): f = (A p + b) / (1 + cᵀp). Written as
//! f = A p + b − f·cᵀp it is linear in its eight parameters (the direct linear transform,
//! §4.1 ibid.), so recursive least squares estimates them frame by frame. What it knows that a
//! local Jacobian does not is how the image scale changes across the plane (c): it maps a
//! target hundreds of mm from the robot without the bias of the robot's own Jacobian. Lens
//! distortion makes it an approximation, which its forgetting keeps local.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

/// Plane coordinates are scaled by this (mm) and image coordinates by [`IMAGE_SCALE`] (px),
/// so that the parameters are of one order.
const PLANE_SCALE: f64 = 100.0;
/// See [`PLANE_SCALE`].
const IMAGE_SCALE: f64 = 100.0;

/// An online estimate of a plane-to-image homography (see the module docs), kept in
/// information form: the forgotten normal equations of the linear model, solved with a prior
/// that holds the perspective terms near zero until the frames determine them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneHomography {
    /// [a11, a12, b1, a21, a22, b2, c1, c2] in scaled units.
    theta: SVector<f64, 8>,
    /// Σ λ^age φφᵀ and Σ λ^age φ·y.
    gram: SMatrix<f64, 8, 8>,
    moment: SVector<f64, 8>,
    prior: SVector<f64, 8>,
    lambda: f64,
    frames: u32,
}

impl PlaneHomography {
    /// An estimate with forgetting factor `lambda` per frame and prior σ `perspective` of the
    /// perspective terms c (per 100 mm; 0 means an affine camera).
    pub fn new(lambda: f64, perspective: f64) -> Self {
        // Prior precisions relative to the noise of a scaled image coordinate (about 0.005,
        // i.e. 0.5 px): the affine terms nearly free, the perspective ones held by their prior.
        let noise2 = 0.005_f64.powi(2);
        let free = noise2 / 100.0;
        let c = noise2 / perspective.max(1e-9).powi(2);
        Self {
            theta: SVector::zeros(),
            gram: SMatrix::zeros(),
            moment: SVector::zeros(),
            prior: SVector::from([free, free, free, free, free, free, c, c]),
            lambda: lambda.clamp(0.5, 1.0),
            frames: 0,
        }
    }

    /// How many frames it has taken.
    pub fn frames(&self) -> u32 {
        self.frames
    }

    /// Takes a frame: the robot at `at` (mm) seen at `image` (px). Non-finite input is ignored.
    pub fn update(&mut self, at: &Vector2<f64>, image: &Vector2<f64>) {
        if !(crate::all_finite(at) && crate::all_finite(image)) {
            return;
        }
        let (x, y) = (at.x / PLANE_SCALE, at.y / PLANE_SCALE);
        let (u, v) = (image.x / IMAGE_SCALE, image.y / IMAGE_SCALE);
        let pu = SVector::<f64, 8>::from([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]);
        let pv = SVector::<f64, 8>::from([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]);
        let gram = self.gram * self.lambda + pu * pu.transpose() + pv * pv.transpose();
        let moment = self.moment * self.lambda + pu * u + pv * v;
        let Some(chol) = (gram + SMatrix::from_diagonal(&self.prior)).cholesky() else {
            return;
        };
        let theta = chol.solve(&moment);
        if crate::all_finite(&theta) {
            self.gram = gram;
            self.moment = moment;
            self.theta = theta;
            self.frames += 1;
        }
    }

    /// The image of plane point `at` (mm), if it is in front of the camera's horizon.
    pub fn project(&self, at: &Vector2<f64>) -> Option<Vector2<f64>> {
        let t = &self.theta;
        let (x, y) = (at.x / PLANE_SCALE, at.y / PLANE_SCALE);
        let w = 1.0 + t[6] * x + t[7] * y;
        (w > 1e-6).then(|| {
            Vector2::new(t[0] * x + t[1] * y + t[2], t[3] * x + t[4] * y + t[5]) * IMAGE_SCALE / w
        })
    }

    /// The plane point (mm) whose image is `image` (px): (A − f cᵀ) p = f − b, solved.
    pub fn unproject(&self, image: &Vector2<f64>) -> Option<Vector2<f64>> {
        let t = &self.theta;
        let (u, v) = (image.x / IMAGE_SCALE, image.y / IMAGE_SCALE);
        let m = Matrix2::new(
            t[0] - u * t[6],
            t[1] - u * t[7],
            t[3] - v * t[6],
            t[4] - v * t[7],
        );
        let p = m.try_inverse()? * Vector2::new(u - t[2], v - t[5]) * PLANE_SCALE;
        crate::all_finite(&p).then_some(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Camera;

    fn camera() -> Camera {
        Camera::example(0.0).unwrap()
    }

    #[test]
    fn a_pinhole_camera_is_learnt_from_an_l_and_a_line_and_maps_far_points() {
        // The robot's first frames: two exploratory moves, then a straight approach.
        let cam = camera();
        let mut h = PlaneHomography::new(1.0, 0.1);
        let mut path = vec![
            Vector2::new(0.0, 0.0),
            Vector2::new(30.0, 0.0),
            Vector2::new(30.0, 30.0),
        ];
        path.extend((1..8).map(|i| Vector2::new(30.0 + 10.0 * i as f64, 30.0 + 60.0 * i as f64)));
        for p in &path {
            h.update(p, &cam.project_plane(p).unwrap());
        }
        assert_eq!(h.frames(), 10);
        // A target 450 mm from the robot's last position, beyond every frame, maps within 5 mm
        // (the perspective across the path is barely seen); the robot's own Jacobian is off by
        // tens of mm.
        let robot = *path.last().unwrap();
        let target = robot + Vector2::new(150.0, 420.0);
        let image = cam.project_plane(&target).unwrap();
        let by_h = h.unproject(&image).unwrap();
        assert!((by_h - target).norm() < 5.0, "{by_h} vs {target}");
        let j = cam.plane_jacobian(&robot).unwrap();
        let by_j = robot + j.try_inverse().unwrap() * (image - cam.project_plane(&robot).unwrap());
        assert!((by_j - target).norm() > 10.0, "{by_j}");
        assert!((h.project(&target).unwrap() - image).norm() < 2.0);
        assert!((h.unproject(&h.project(&target).unwrap()).unwrap() - target).norm() < 1e-6);
    }

    #[test]
    fn bad_input_changes_nothing() {
        let mut h = PlaneHomography::new(0.99, 0.1);
        let before = h;
        h.update(&Vector2::new(f64::NAN, 0.0), &Vector2::new(1.0, 1.0));
        h.update(&Vector2::new(0.0, 0.0), &Vector2::new(f64::INFINITY, 1.0));
        assert_eq!(h, before);
        assert!(
            h.unproject(&Vector2::new(10.0, 10.0)).is_none(),
            "nothing learnt yet"
        );
    }
}
