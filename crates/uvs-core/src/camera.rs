//! Pinhole camera with Brown–Conrady distortion over the world plane z = 0.
//!
//! Conventions are OpenCV's, so a real calibration can be pasted in:
//!
//! * camera frame: x right, y down, z along the optical axis;
//! * pixel = (fx·x_d + cx, fy·y_d + cy) where (x_d, y_d) are the distorted normalized coordinates
//!   of `cv::projectPoints` with coefficients (k1, k2, p1, p2, k3);
//! * world frame: right-handed, the robot moves on the plane z = 0, millimetres.
//!
//! The pose is given as a camera position and a look-at point in the world. The image's "up" is
//! the world +z axis projected into the image (the usual tripod camera); for a camera looking
//! straight down, the image's up is world +y.

use crate::{Mat2, Vec2, Vec3};
use nalgebra::{Matrix2x3, Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Intrinsic parameters, OpenCV's camera matrix without skew (pixels).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length along x, px.
    pub fx: f64,
    /// Focal length along y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
}

/// Brown–Conrady distortion coefficients in OpenCV's order (k1, k2, p1, p2, k3).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Distortion {
    /// Radial coefficient of r².
    pub k1: f64,
    /// Radial coefficient of r⁴.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// Radial coefficient of r⁶.
    pub k3: f64,
}

impl Distortion {
    /// Distorts normalized coordinates and returns them with d(x_d, y_d)/d(x, y).
    pub fn apply(&self, x: f64, y: f64) -> (Vec2, Mat2) {
        let Distortion { k1, k2, p1, p2, k3 } = *self;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // d(radial)/d(r2)
        let dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        let dxd_dx = radial + x * dradial * 2.0 * x + 2.0 * p1 * y + p2 * 6.0 * x;
        let dxd_dy = x * dradial * 2.0 * y + 2.0 * p1 * x + p2 * 2.0 * y;
        let dyd_dx = y * dradial * 2.0 * x + p1 * 2.0 * x + 2.0 * p2 * y;
        let dyd_dy = radial + y * dradial * 2.0 * y + p1 * 6.0 * y + 2.0 * p2 * x;
        (Vec2::new(xd, yd), Mat2::new(dxd_dx, dxd_dy, dyd_dx, dyd_dy))
    }

    /// Inverts [`Distortion::apply`] by fixed-point iteration (as `cv::undistortPoints`).
    pub fn remove(&self, xd: f64, yd: f64) -> Vec2 {
        let Distortion { k1, k2, p1, p2, k3 } = *self;
        let (mut x, mut y) = (xd, yd);
        for _ in 0..30 {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            if radial.abs() < 1e-12 {
                break;
            }
            let (nx, ny) = ((xd - dx) / radial, (yd - dy) / radial);
            let change = (nx - x).abs() + (ny - y).abs();
            (x, y) = (nx, ny);
            if change < 1e-15 {
                break;
            }
        }
        Vec2::new(x, y)
    }
}

/// Where the camera stands: its position and the point it looks at, world mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Optical centre in world coordinates, mm.
    pub position: [f64; 3],
    /// A world point on the optical axis, mm.
    pub look_at: [f64; 3],
}

/// Why a camera cannot be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CameraError {
    /// A parameter is not finite or not positive where it must be.
    #[error("camera.{field} = {value} is invalid: {allowed}")]
    Invalid {
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
    /// The camera does not see the plane z = 0 from above.
    #[error("camera pose is degenerate: {0}")]
    Degenerate(&'static str),
}

/// A calibrated camera model: intrinsics, distortion and pose. Only the simulator, the metrics and
/// the oracle use it; estimators never see it.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    intrinsics: Intrinsics,
    distortion: Distortion,
    /// World → camera rotation (rows are the camera axes in world coordinates).
    rotation: Matrix3<f64>,
    centre: Vec3,
}

impl Camera {
    /// The oblique camera of `configs/paper-ring.toml` (f = 1100 px, 640×480, 2.6 m from the
    /// scene, looking at [0, 470, 0] mm) with radial distortion `k1`: for tests and benchmarks.
    pub fn example(k1: f64) -> Result<Self, CameraError> {
        Self::new(
            Intrinsics {
                fx: 1100.0,
                fy: 1100.0,
                cx: 320.0,
                cy: 240.0,
            },
            Distortion {
                k1,
                ..Distortion::default()
            },
            Pose {
                position: [200.0, -500.0, 2500.0],
                look_at: [0.0, 470.0, 0.0],
            },
        )
    }

    /// Builds a camera from OpenCV-style parameters and a position + look-at pose.
    pub fn new(
        intrinsics: Intrinsics,
        distortion: Distortion,
        pose: Pose,
    ) -> Result<Self, CameraError> {
        for (field, value) in [("fx", intrinsics.fx), ("fy", intrinsics.fy)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CameraError::Invalid {
                    field,
                    value,
                    allowed: "a finite focal length > 0 px",
                });
            }
        }
        for (field, value) in [
            ("cx", intrinsics.cx),
            ("cy", intrinsics.cy),
            ("k1", distortion.k1),
            ("k2", distortion.k2),
            ("p1", distortion.p1),
            ("p2", distortion.p2),
            ("k3", distortion.k3),
        ] {
            if !value.is_finite() {
                return Err(CameraError::Invalid {
                    field,
                    value,
                    allowed: "a finite number",
                });
            }
        }
        let centre = Vec3::from(pose.position);
        let look = Vec3::from(pose.look_at);
        if !centre.iter().chain(look.iter()).all(|v| v.is_finite()) {
            return Err(CameraError::Degenerate(
                "position and look_at must be finite",
            ));
        }
        if centre.z <= 0.0 {
            return Err(CameraError::Degenerate(
                "the camera must stand above the plane (position z > 0)",
            ));
        }
        let axis = look - centre;
        if axis.norm() < 1e-9 {
            return Err(CameraError::Degenerate("look_at equals position"));
        }
        let z_c = axis.normalize();
        if z_c.z >= 0.0 {
            return Err(CameraError::Degenerate(
                "the camera must look down at the plane (look_at z < position z)",
            ));
        }
        let world_up = Vector3::z();
        let mut x_c = z_c.cross(&world_up);
        if x_c.norm() < 1e-9 {
            // Looking straight down: image up is world +y.
            x_c = z_c.cross(&Vector3::y());
        }
        let x_c = x_c.normalize();
        let y_c = z_c.cross(&x_c);
        let rotation = Matrix3::from_rows(&[x_c.transpose(), y_c.transpose(), z_c.transpose()]);
        Ok(Self {
            intrinsics,
            distortion,
            rotation,
            centre,
        })
    }

    /// The intrinsics.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// The distortion coefficients.
    pub fn distortion(&self) -> &Distortion {
        &self.distortion
    }

    /// World point → camera frame, mm.
    pub fn to_camera(&self, world: &Vec3) -> Vec3 {
        self.rotation * (world - self.centre)
    }

    /// Projects a world point to pixels; `None` when it is not in front of the camera.
    pub fn project(&self, world: &Vec3) -> Option<Vec2> {
        self.project_with_jacobian(world).map(|(px, _)| px)
    }

    /// Projects a point of the plane z = 0 (mm) to pixels.
    pub fn project_plane(&self, p: &Vec2) -> Option<Vec2> {
        self.project(&Vec3::new(p.x, p.y, 0.0))
    }

    /// Projects a world point and returns d(pixel)/d(world x, y, z).
    pub fn project_with_jacobian(&self, world: &Vec3) -> Option<(Vec2, Matrix2x3<f64>)> {
        let c = self.to_camera(world);
        if !(c.z > 1e-9) {
            return None;
        }
        let (x, y) = (c.x / c.z, c.y / c.z);
        let (d, dd) = self.distortion.apply(x, y);
        let Intrinsics { fx, fy, cx, cy } = self.intrinsics;
        let px = Vec2::new(fx * d.x + cx, fy * d.y + cy);
        let inv_z = 1.0 / c.z;
        let dn_dc = Matrix2x3::new(inv_z, 0.0, -x * inv_z, 0.0, inv_z, -y * inv_z);
        let k = Mat2::new(fx, 0.0, 0.0, fy);
        let jac = k * dd * dn_dc * self.rotation;
        Some((px, jac))
    }

    /// The true image Jacobian d(pixel)/d(plane x, y) at a plane point, px/mm. For metrics and the
    /// oracle only.
    pub fn plane_jacobian(&self, p: &Vec2) -> Option<Mat2> {
        self.project_with_jacobian(&Vec3::new(p.x, p.y, 0.0))
            .map(|(_, j)| j.fixed_view::<2, 2>(0, 0).into_owned())
    }

    /// Back-projects a pixel onto the plane z = `height` (mm); `None` if the ray does not meet it
    /// in front of the camera.
    pub fn back_project(&self, pixel: &Vec2, height: f64) -> Option<Vec2> {
        let Intrinsics { fx, fy, cx, cy } = self.intrinsics;
        let n = self
            .distortion
            .remove((pixel.x - cx) / fx, (pixel.y - cy) / fy);
        let ray = self.rotation.transpose() * Vec3::new(n.x, n.y, 1.0);
        if ray.z.abs() < 1e-12 {
            return None;
        }
        let t = (height - self.centre.z) / ray.z;
        if !(t > 0.0) {
            return None;
        }
        let hit = self.centre + ray * t;
        Some(Vec2::new(hit.x, hit.y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn intr() -> Intrinsics {
        Intrinsics {
            fx: 800.0,
            fy: 700.0,
            cx: 320.0,
            cy: 240.0,
        }
    }

    /// Camera 1000 mm above the origin, looking straight down: image x = world x, image y = −world y.
    fn overhead(d: Distortion) -> Camera {
        Camera::new(
            intr(),
            d,
            Pose {
                position: [0.0, 0.0, 1000.0],
                look_at: [0.0, 0.0, 0.0],
            },
        )
        .unwrap()
    }

    #[test]
    fn projection_matches_hand_computed_points_without_distortion() {
        let cam = overhead(Distortion::default());
        // (100, 50, 0) → x = 0.1, y = -0.05 → u = 800·0.1 + 320 = 400, v = 700·(−0.05) + 240 = 205.
        let px = cam.project_plane(&Vec2::new(100.0, 50.0)).unwrap();
        assert_relative_eq!(px, Vec2::new(400.0, 205.0), epsilon = 1e-9);
        let centre = cam.project_plane(&Vec2::zeros()).unwrap();
        assert_relative_eq!(centre, Vec2::new(320.0, 240.0), epsilon = 1e-9);
    }

    #[test]
    fn projection_matches_hand_computed_points_with_distortion() {
        let d = Distortion {
            k1: -0.2,
            k2: 0.05,
            p1: 0.001,
            p2: -0.002,
            k3: 0.01,
        };
        let cam = overhead(d);
        // x = 0.2, y = -0.1, r² = 0.05, radial = 1 − 0.01 + 0.000125 + 0.00000125 = 0.99012625
        // xd = 0.2·radial + 2·0.001·0.2·(−0.1) + (−0.002)·(0.05 + 0.08) = 0.19802525 − 0.00004 − 0.00026
        // yd = −0.1·radial + 0.001·(0.05 + 0.02) + 2·(−0.002)·0.2·(−0.1) = −0.099012625 + 0.00007 + 0.00008
        let xd = 0.2 * 0.990_126_25 - 0.000_04 - 0.000_26;
        let yd = -0.1 * 0.990_126_25 + 0.000_07 + 0.000_08;
        let px = cam.project_plane(&Vec2::new(200.0, 100.0)).unwrap();
        assert_relative_eq!(px.x, 800.0 * xd + 320.0, epsilon = 1e-9);
        assert_relative_eq!(px.y, 700.0 * yd + 240.0, epsilon = 1e-9);
    }

    #[test]
    fn oblique_camera_looks_at_its_target() {
        let cam = Camera::new(
            intr(),
            Distortion::default(),
            Pose {
                position: [0.0, -1000.0, 1000.0],
                look_at: [0.0, 500.0, 0.0],
            },
        )
        .unwrap();
        let px = cam.project_plane(&Vec2::new(0.0, 500.0)).unwrap();
        assert_relative_eq!(px, Vec2::new(320.0, 240.0), epsilon = 1e-9);
        // Farther points appear higher in the image (smaller v); +x appears to the right.
        let far = cam.project_plane(&Vec2::new(0.0, 800.0)).unwrap();
        let right = cam.project_plane(&Vec2::new(100.0, 500.0)).unwrap();
        assert!(far.y < 240.0);
        assert!(right.x > 320.0);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let d = Distortion {
            k1: -0.2,
            k2: 0.03,
            p1: 0.002,
            p2: 0.001,
            k3: 0.0,
        };
        let cam = Camera::new(
            intr(),
            d,
            Pose {
                position: [150.0, -900.0, 1100.0],
                look_at: [0.0, 450.0, 0.0],
            },
        )
        .unwrap();
        for p in [
            Vec2::new(0.0, 0.0),
            Vec2::new(-200.0, 700.0),
            Vec2::new(240.0, 900.0),
        ] {
            let j = cam.plane_jacobian(&p).unwrap();
            let h = 1e-4;
            let dx = (cam.project_plane(&(p + Vec2::new(h, 0.0))).unwrap()
                - cam.project_plane(&(p - Vec2::new(h, 0.0))).unwrap())
                / (2.0 * h);
            let dy = (cam.project_plane(&(p + Vec2::new(0.0, h))).unwrap()
                - cam.project_plane(&(p - Vec2::new(0.0, h))).unwrap())
                / (2.0 * h);
            assert_relative_eq!(j.column(0).into_owned(), dx, epsilon = 1e-6);
            assert_relative_eq!(j.column(1).into_owned(), dy, epsilon = 1e-6);
        }
    }

    #[test]
    fn back_projection_inverts_projection() {
        let d = Distortion {
            k1: -0.2,
            ..Default::default()
        };
        let cam = Camera::new(
            intr(),
            d,
            Pose {
                position: [0.0, -1000.0, 1200.0],
                look_at: [0.0, 500.0, 0.0],
            },
        )
        .unwrap();
        let p = Vec2::new(-180.0, 820.0);
        let px = cam.project_plane(&p).unwrap();
        let back = cam.back_project(&px, 0.0).unwrap();
        assert_relative_eq!(back, p, epsilon = 1e-6);
    }

    #[test]
    fn degenerate_poses_are_rejected() {
        let up = Camera::new(
            intr(),
            Distortion::default(),
            Pose {
                position: [0.0, 0.0, 100.0],
                look_at: [0.0, 0.0, 200.0],
            },
        );
        assert!(matches!(up, Err(CameraError::Degenerate(_))));
        let bad_f = Camera::new(
            Intrinsics { fx: -1.0, ..intr() },
            Distortion::default(),
            Pose {
                position: [0.0, 0.0, 100.0],
                look_at: [0.0, 0.0, 0.0],
            },
        );
        assert!(matches!(
            bad_f,
            Err(CameraError::Invalid { field: "fx", .. })
        ));
    }
}
