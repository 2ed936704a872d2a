//! Scene rendering: disk markers on the plane, seen through the camera, into an 8-bit frame.
//!
//! Each marker is a disk of a given diameter (mm) lying on the plane z = 0. A pixel's value is
//! background + noise + amplitude × coverage, where coverage is the fraction of the pixel whose
//! back-projection falls inside the disk: pixels well inside or outside are decided from their
//! centre's back-projection and the pixel's footprint on the plane; boundary pixels are
//! supersampled (S × S points mapped through the local inverse Jacobian). So the intensity
//! centroid of a noise-free render is the disk's image centroid to a small fraction of a pixel.
//!
//! Noise is Gaussian per byte, drawn from a 256-entry table of the quantized normal
//! distribution indexed by a random byte (one ChaCha8 byte per pixel channel), which keeps a
//! 640×480 RGB frame well under a millisecond.
//!
//! The background (level + noise) does not depend on the scene, so a host with idle time can
//! draw the next frame's ahead ([`SceneRenderer::background`]) and only the markers at the
//! exposure ([`SceneRenderer::markers`]); [`SceneRenderer::render`] is the two at once. The
//! bytes are the same either way: backgrounds are drawn from the noise stream in frame order.

use crate::rng::{SimRng, Stream};
use serde::{Deserialize, Serialize};
use uvs_core::Vec2;
use uvs_core::camera::Camera;
use uvs_core::image::{FrameError, FrameGeometry};

/// How one marker is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerStyle {
    /// Disk diameter on the plane, mm.
    pub diameter_mm: f64,
    /// Channel the marker is drawn into (0 for mono8; 0, 1 or 2 for rgb8).
    pub channel: usize,
    /// Added to the background at full coverage (negative draws a dark marker).
    pub amplitude: i16,
}

/// Renderer settings (the `[render]` config section).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderConfig {
    /// Background level per channel (mono8 uses the first).
    pub background: [u8; 3],
    /// Standard deviation of the per-byte noise, gray levels.
    pub noise_sigma: f64,
    /// Subsamples per axis on boundary pixels.
    pub supersample: u32,
    /// The robot's marker.
    pub robot: MarkerStyle,
    /// The target's marker.
    pub target: MarkerStyle,
}

/// Draws scenes into caller-provided frame buffers (which will be shared memory).
#[derive(Debug, Clone)]
pub struct SceneRenderer {
    camera: Camera,
    geometry: FrameGeometry,
    config: RenderConfig,
    /// Per channel (up to 3), random byte → background + noise, clamped: one lookup per byte.
    shade: [[u8; 256]; 3],
    rng: SimRng,
}

/// Inverse of the standard normal CDF (Acklam's rational approximation, |error| < 1.2e-9).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

impl SceneRenderer {
    /// A renderer for `geometry` frames through `camera`, with its noise drawn from `seed`.
    pub fn new(camera: Camera, geometry: FrameGeometry, config: RenderConfig, seed: u64) -> Self {
        // A random byte b is the noise quantile (b + 0.5) / 256 of N(0, sigma²).
        let noise: [i16; 256] = std::array::from_fn(|i| {
            let z = normal_quantile((i as f64 + 0.5) / 256.0);
            (config.noise_sigma * z).round().clamp(-255.0, 255.0) as i16
        });
        let shade = std::array::from_fn(|c| {
            std::array::from_fn(|b| (config.background[c] as i16 + noise[b]).clamp(0, 255) as u8)
        });
        Self {
            camera,
            geometry,
            config,
            shade,
            rng: SimRng::new(seed, Stream::Image),
        }
    }

    /// The frame geometry this renderer writes.
    pub fn geometry(&self) -> &FrameGeometry {
        &self.geometry
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Renders the robot and target markers (plane positions, mm) into `out`, which must be
    /// exactly one frame of this renderer's geometry.
    pub fn render(
        &mut self,
        robot: &Vec2,
        target: &Vec2,
        out: &mut [u8],
    ) -> Result<(), FrameError> {
        self.background(out)?;
        self.markers(robot, target, out)
    }

    /// Draws the next frame's background (level + noise, every byte of `out` including the row
    /// padding) into `out`, which must be exactly one frame; [`markers`](Self::markers) then
    /// draws the scene on it.
    pub fn background(&mut self, out: &mut [u8]) -> Result<(), FrameError> {
        self.geometry.check(out.len())?;
        self.fill_background(out);
        Ok(())
    }

    /// Draws the robot and target markers (plane positions, mm) onto a frame whose background
    /// [`background`](Self::background) drew.
    pub fn markers(&self, robot: &Vec2, target: &Vec2, out: &mut [u8]) -> Result<(), FrameError> {
        self.geometry.check(out.len())?;
        let (target_style, robot_style) = (self.config.target, self.config.robot);
        self.draw_disk(target, &target_style, out);
        self.draw_disk(robot, &robot_style, out);
        Ok(())
    }

    fn fill_background(&mut self, out: &mut [u8]) {
        let g = self.geometry;
        let ch = g.format.channels();
        let row_bytes = g.width as usize * ch;
        let bg = self.config.background;
        let with_noise = self.config.noise_sigma > 0.0;
        for row in out.chunks_exact_mut(g.stride as usize) {
            let (pixels, pad) = row.split_at_mut(row_bytes);
            pad.fill(0);
            if with_noise {
                self.rng.fill_bytes(pixels);
                match ch {
                    1 => {
                        let [s0, _, _] = &self.shade;
                        for b in pixels.iter_mut() {
                            *b = s0[*b as usize];
                        }
                    }
                    _ => {
                        let [s0, s1, s2] = &self.shade;
                        for px in pixels.chunks_exact_mut(3) {
                            px[0] = s0[px[0] as usize];
                            px[1] = s1[px[1] as usize];
                            px[2] = s2[px[2] as usize];
                        }
                    }
                }
            } else {
                for px in pixels.chunks_exact_mut(ch) {
                    px.copy_from_slice(&bg[..ch]);
                }
            }
        }
    }

    fn draw_disk(&self, centre: &Vec2, style: &MarkerStyle, out: &mut [u8]) {
        let g = self.geometry;
        let ch = g.format.channels();
        if style.channel >= ch
            || !(style.diameter_mm > 0.0)
            || !centre.iter().all(|v| v.is_finite())
        {
            return;
        }
        let r = 0.5 * style.diameter_mm;
        // Bounding box of the disk's image.
        let (mut lo, mut hi) = (Vec2::repeat(f64::INFINITY), Vec2::repeat(f64::NEG_INFINITY));
        for i in 0..24 {
            let a = std::f64::consts::TAU * i as f64 / 24.0;
            let q = centre + Vec2::new(a.cos(), a.sin()) * (r * 1.1);
            let Some(px) = self.camera.project_plane(&q) else {
                return;
            };
            lo = lo.inf(&px);
            hi = hi.sup(&px);
        }
        let x0 = (lo.x.floor() - 1.0).max(0.0);
        let y0 = (lo.y.floor() - 1.0).max(0.0);
        let x1 = (hi.x.ceil() + 1.0).min(g.width as f64 - 1.0);
        let y1 = (hi.y.ceil() + 1.0).min(g.height as f64 - 1.0);
        if !(x0 <= x1 && y0 <= y1) {
            return;
        }
        let s = self.config.supersample.clamp(1, 16);
        let inv_s = 1.0 / s as f64;
        let r2 = r * r;
        for y in (y0 as u32)..=(y1 as u32) {
            for x in (x0 as u32)..=(x1 as u32) {
                let pixel = Vec2::new(x as f64, y as f64);
                let Some(q) = self.camera.back_project(&pixel, 0.0) else {
                    continue;
                };
                let Some(inv) = self.camera.plane_jacobian(&q).and_then(|j| j.try_inverse()) else {
                    continue;
                };
                let foot = [(0.5, 0.5), (0.5, -0.5)]
                    .iter()
                    .map(|&(a, b)| (inv * Vec2::new(a, b)).norm())
                    .fold(0.0, f64::max);
                let d = (q - centre).norm();
                let coverage = if d + foot <= r {
                    1.0
                } else if d - foot >= r {
                    0.0
                } else {
                    let mut inside = 0u32;
                    for sy in 0..s {
                        for sx in 0..s {
                            let off = Vec2::new(
                                (sx as f64 + 0.5) * inv_s - 0.5,
                                (sy as f64 + 0.5) * inv_s - 0.5,
                            );
                            if (q + inv * off - centre).norm_squared() <= r2 {
                                inside += 1;
                            }
                        }
                    }
                    inside as f64 * inv_s * inv_s
                };
                if coverage > 0.0 {
                    let i = y as usize * g.stride as usize + x as usize * ch + style.channel;
                    let add = (style.amplitude as f64 * coverage).round() as i16;
                    out[i] = (out[i] as i16 + add).clamp(0, 255) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uvs_core::camera::{Distortion, Intrinsics, Pose};
    use uvs_core::image::PixelFormat;

    fn camera() -> Camera {
        Camera::new(
            Intrinsics {
                fx: 600.0,
                fy: 600.0,
                cx: 320.0,
                cy: 240.0,
            },
            Distortion::default(),
            Pose {
                position: [0.0, -900.0, 1300.0],
                look_at: [0.0, 480.0, 0.0],
            },
        )
        .unwrap()
    }

    fn config(noise: f64) -> RenderConfig {
        RenderConfig {
            background: [40, 40, 40],
            noise_sigma: noise,
            supersample: 8,
            robot: MarkerStyle {
                diameter_mm: 40.0,
                channel: 0,
                amplitude: 180,
            },
            target: MarkerStyle {
                diameter_mm: 40.0,
                channel: 1,
                amplitude: 180,
            },
        }
    }

    #[test]
    fn noise_quantile_is_accurate() {
        assert!(normal_quantile(0.5).abs() < 1e-12);
        assert!((normal_quantile(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((normal_quantile(0.001) + 3.090_232_306).abs() < 1e-8);
    }

    #[test]
    fn renders_markers_in_their_channels_and_checks_the_buffer() {
        let g = FrameGeometry::packed(640, 480, PixelFormat::Rgb8);
        let mut r = SceneRenderer::new(camera(), g, config(0.0), 1);
        let mut buf = vec![0u8; g.byte_len().unwrap()];
        let robot = Vec2::new(0.0, 480.0);
        r.render(&robot, &Vec2::new(200.0, 700.0), &mut buf)
            .unwrap();
        let px = camera().project_plane(&robot).unwrap();
        let i = (px.y.round() as usize * 640 + px.x.round() as usize) * 3;
        assert_eq!(&buf[i..i + 3], &[220, 40, 40]);
        assert_eq!(&buf[0..3], &[40, 40, 40]);
        assert!(r.render(&robot, &robot, &mut buf[..100]).is_err());
    }

    #[test]
    fn a_background_drawn_ahead_gives_the_same_frames() {
        let g = FrameGeometry {
            stride: 640 * 3 + 8,
            ..FrameGeometry::packed(640, 480, PixelFormat::Rgb8)
        };
        let mut at_once = SceneRenderer::new(camera(), g, config(3.0), 5);
        let mut ahead = SceneRenderer::new(camera(), g, config(3.0), 5);
        let mut fa = vec![0u8; g.byte_len().unwrap()];
        let mut fb = vec![1u8; fa.len()];
        let target = Vec2::new(200.0, 700.0);
        let mut frames = Vec::new();
        for k in 0..4 {
            let robot = Vec2::new(10.0 * k as f64, 480.0);
            at_once.render(&robot, &target, &mut fa).unwrap();
            ahead.background(&mut fb).unwrap();
            ahead.markers(&robot, &target, &mut fb).unwrap();
            assert_eq!(fa, fb, "frame {k}");
            frames.push(fa.clone());
        }
        // Fresh noise every frame, so the check above has teeth: same scene, other bytes.
        at_once
            .render(&Vec2::new(30.0, 480.0), &target, &mut fa)
            .unwrap();
        assert_ne!(frames[3], fa);
        assert!(ahead.markers(&target, &target, &mut fb[..10]).is_err());
    }

    #[test]
    fn noise_has_the_configured_spread_and_is_seeded() {
        let g = FrameGeometry::packed(320, 240, PixelFormat::Mono8);
        let mut a = SceneRenderer::new(camera(), g, config(3.0), 9);
        let mut b = SceneRenderer::new(camera(), g, config(3.0), 9);
        let mut fa = vec![0u8; g.byte_len().unwrap()];
        let mut fb = fa.clone();
        let far = Vec2::new(1e5, 1e5);
        a.render(&far, &far, &mut fa).unwrap();
        b.render(&far, &far, &mut fb).unwrap();
        assert_eq!(fa, fb);
        let n = fa.len() as f64;
        let mean = fa.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = fa.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!((mean - 40.0).abs() < 0.05, "mean {mean}");
        assert!((var.sqrt() - 3.0).abs() < 0.15, "sigma {}", var.sqrt());
    }
}
