//! The camera stage: what the (simulated) camera delivers for the scene of tick k.
//!
//! * [`ImageCamera`] renders the frame into a caller-provided buffer (a loaned shared-memory
//!   slice in the pipeline); the features stage extracts the markers from it.
//! * [`DirectCamera`] skips the pixels: it projects the markers' centres through the camera and
//!   adds Gaussian pixel noise, for fast sweeps (`features = "direct"`).

pub mod host;

use uvs_core::Vec2;
use uvs_core::camera::Camera;
use uvs_core::delay::FrameFeatures;
use uvs_core::image::{FrameError, FrameGeometry};
use uvs_sim::render::{RenderConfig, SceneRenderer};
use uvs_sim::rng::{SimRng, Stream};

/// Projects marker centres and adds pixel noise. Draws the same number of random numbers every
/// frame, visible or not, so runs stay comparable across methods.
#[derive(Debug, Clone)]
pub struct DirectCamera {
    camera: Camera,
    width: f64,
    height: f64,
    sigma: f64,
    rng: SimRng,
}

impl DirectCamera {
    /// A camera of `width` × `height` pixels with pixel noise σ = `sigma_px`, seeded.
    pub fn new(camera: Camera, width: u32, height: u32, sigma_px: f64, seed: u64) -> Self {
        Self {
            camera,
            width: width as f64,
            height: height as f64,
            sigma: sigma_px,
            rng: SimRng::new(seed, Stream::PixelNoise),
        }
    }

    fn see(&mut self, p: &Vec2) -> Option<Vec2> {
        let noise = Vec2::new(self.rng.normal(), self.rng.normal()) * self.sigma;
        let px = self.camera.project_plane(p)?;
        let inside =
            px.x >= 0.0 && px.y >= 0.0 && px.x <= self.width - 1.0 && px.y <= self.height - 1.0;
        inside.then_some(px + noise)
    }

    /// The features of frame `seq` for the true robot and target positions (mm).
    pub fn observe(&mut self, seq: u64, robot: &Vec2, target: &Vec2) -> FrameFeatures<2> {
        let robot = self.see(robot);
        let target = self.see(target);
        FrameFeatures { seq, robot, target }
    }
}

/// Renders frames of the scene.
#[derive(Debug, Clone)]
pub struct ImageCamera {
    renderer: SceneRenderer,
}

impl ImageCamera {
    /// A rendering camera, its image noise seeded.
    pub fn new(camera: Camera, geometry: FrameGeometry, config: RenderConfig, seed: u64) -> Self {
        Self {
            renderer: SceneRenderer::new(camera, geometry, config, seed),
        }
    }

    /// The frame geometry.
    pub fn geometry(&self) -> &FrameGeometry {
        self.renderer.geometry()
    }

    /// Draws the next frame's background (level + noise) into `out` ahead of its exposure;
    /// [`expose`](Self::expose) then draws the scene on it. The bytes are those of
    /// [`capture`](Self::capture).
    pub fn background(&mut self, out: &mut [u8]) -> Result<(), FrameError> {
        self.renderer.background(out)
    }

    /// Draws the scene onto a frame whose background [`background`](Self::background) drew.
    pub fn expose(&self, robot: &Vec2, target: &Vec2, out: &mut [u8]) -> Result<(), FrameError> {
        self.renderer.markers(robot, target, out)
    }

    /// Renders the scene into `out` (exactly one frame).
    pub fn capture(
        &mut self,
        robot: &Vec2,
        target: &Vec2,
        out: &mut [u8],
    ) -> Result<(), FrameError> {
        self.renderer.render(robot, target, out)
    }
}
