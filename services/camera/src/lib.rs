//! The camera stage: what the (simulated) camera delivers for the scene of tick k.
//!
//! * [`ImageCamera`] renders the frame into a caller-provided buffer (a loaned shared-memory
//!   slice in the pipeline); the features stage extracts the markers from it.
//! * [`DirectCamera`] skips the pixels: it projects the markers' centres through the camera and
//!   adds Gaussian pixel noise, for fast sweeps (`features = "direct"`).
//! * [`FolderCamera`] reads recorded frames from a folder of PNG or JPEG files
//!   (`camera.source = { kind = "images" }`); [`FrameSource`] is either that or the renderer.
//! * [`live`] hosts a live source: an IP camera's MJPEG stream or a V4L2 device.

pub mod host;
pub mod live;
pub mod server;
#[cfg(feature = "v4l2")]
pub mod v4l2;

use uvs_core::Vec2;
use uvs_core::camera::Camera;
use uvs_core::delay::FrameFeatures;
use uvs_core::image::{FrameError, FrameGeometry};
use uvs_image_dir::{ImageDir, ImageError};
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
    target_offset: Vec2,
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
            target_offset: Vec2::zeros(),
            rng: SimRng::new(seed, Stream::PixelNoise),
        }
    }

    /// The camera with the target marker's centroid `offset_px` off its centre's projection
    /// (`noise.target_offset_px`).
    pub fn with_target_offset(mut self, offset_px: [f64; 2]) -> Self {
        self.target_offset = Vec2::new(offset_px[0], offset_px[1]);
        self
    }

    fn see(&mut self, p: &Vec2, offset: Vec2) -> Option<Vec2> {
        let noise = Vec2::new(self.rng.normal(), self.rng.normal()) * self.sigma;
        let px = self.camera.project_plane(p)? + offset;
        let inside =
            px.x >= 0.0 && px.y >= 0.0 && px.x <= self.width - 1.0 && px.y <= self.height - 1.0;
        inside.then_some(px + noise)
    }

    /// The features of frame `seq` for the true robot and target positions (mm).
    pub fn observe(&mut self, seq: u64, robot: &Vec2, target: &Vec2) -> FrameFeatures<2> {
        let robot = self.see(robot, Vec2::zeros());
        let target = self.see(target, self.target_offset);
        FrameFeatures {
            seq,
            robot,
            target,
            arrival: None,
        }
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

/// Recorded frames: image i of a folder (name order) is the i-th frame. A frame that cannot be
/// read (past the last image, a broken file, another size) is black, so it shows no marker,
/// and the reason is returned to be counted.
#[derive(Debug, Clone)]
pub struct FolderCamera {
    images: ImageDir,
    geometry: FrameGeometry,
}

impl FolderCamera {
    /// The frames of `dir`, read as frames of `geometry`.
    pub fn open(dir: &std::path::Path, geometry: FrameGeometry) -> Result<Self, ImageError> {
        Ok(Self {
            images: ImageDir::open(dir)?,
            geometry,
        })
    }

    /// The number of images.
    pub fn len(&self) -> usize {
        self.images.len()
    }

    /// Whether there are none (never, once opened).
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// The frame geometry.
    pub fn geometry(&self) -> &FrameGeometry {
        &self.geometry
    }

    /// Reads frame `i` into `out` (exactly one frame); a frame that cannot be read is black,
    /// and why is returned.
    pub fn capture(&mut self, i: u64, out: &mut [u8]) -> Result<(), FolderMiss> {
        let read = usize::try_from(i)
            .ok()
            .and_then(|i| self.images.read_into(i, &self.geometry, out));
        let miss = match read {
            Some(Ok(())) => return Ok(()),
            Some(Err(e)) => FolderMiss::Unreadable(e),
            None => FolderMiss::PastTheEnd(self.images.len()),
        };
        out.fill(0);
        Err(miss)
    }
}

/// Why a [`FolderCamera`] frame is black.
#[derive(Debug, thiserror::Error)]
pub enum FolderMiss {
    /// Past the last image (the folder holds this many).
    #[error("past the last of the folder's {0} images")]
    PastTheEnd(usize),
    /// The image could not be read.
    #[error(transparent)]
    Unreadable(#[from] ImageError),
}

/// Where an image camera's frames come from: the renderer, or recorded frames.
#[derive(Debug, Clone)]
pub enum FrameSource {
    /// The simulated scene, rendered.
    Render(Box<ImageCamera>),
    /// A folder of recorded frames.
    Folder(Box<FolderCamera>),
}

impl FrameSource {
    /// The frame source a scenario's `camera.source` names, for frames of `geometry` (the
    /// renderer seeded with `seed`); `None` for a source that is not a folder or the renderer.
    pub fn of(
        scenario: &uvs_config::Scenario,
        camera: Camera,
        geometry: FrameGeometry,
        seed: u64,
    ) -> Option<Result<FrameSource, ImageError>> {
        match &scenario.camera.source {
            uvs_config::CameraSource::Render => Some(Ok(FrameSource::Render(Box::new(
                ImageCamera::new(camera, geometry, scenario.render, seed),
            )))),
            uvs_config::CameraSource::Images { dir, .. } => {
                Some(FolderCamera::open(dir, geometry).map(|f| FrameSource::Folder(Box::new(f))))
            }
            _ => None,
        }
    }

    /// Frame `k` into `out`: the scene of the robot and target positions (mm) rendered, or
    /// image k of the folder. A folder's miss leaves the frame black and says why.
    pub fn capture(
        &mut self,
        k: u64,
        robot: &Vec2,
        target: &Vec2,
        out: &mut [u8],
    ) -> Result<(), CaptureError> {
        match self {
            FrameSource::Render(cam) => Ok(cam.capture(robot, target, out)?),
            FrameSource::Folder(folder) => Ok(folder.capture(k, out)?),
        }
    }
}

/// Why [`FrameSource::capture`] gave no (or a black) frame.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The buffer does not fit the geometry.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// The folder's frame is black.
    #[error(transparent)]
    Folder(#[from] FolderMiss),
}
