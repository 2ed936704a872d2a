//! The features stage: finds the robot's and the target's marker in a frame and reports their
//! sub-pixel centroids.
//!
//! The frame is read in place (it lives in shared memory in the pipeline) and is never trusted:
//! a buffer whose length does not match its geometry is an error, and any byte content gives a
//! result, never a panic. Per marker (a channel and a polarity):
//!
//! 1. the background level and noise are estimated robustly (median and MAD) from a coarse grid of
//!    samples, one every `coarse_step` pixels in each direction;
//! 2. the strongest grid sample above the detection threshold seeds a 4-connected flood fill
//!    over pixels above half the threshold, which gives the blob's extent;
//! 3. the centroid is the signal-weighted mean over the blob's box grown by `margin_px`, with
//!    signed weights (pixel − background), so zero-mean noise adds no bias and anti-aliased
//!    edge pixels count by their coverage.
//!
//! A marker is "not found" when no sample passes the threshold, when its blob touches the image
//! border (out of view or cut), or when its area is below `min_area_px` or above `max_area_px`.
//! All scratch memory is allocated once per geometry, so steady-state extraction allocates nothing.

pub mod host;

use serde::{Deserialize, Serialize};
use uvs_core::Vec2;
use uvs_core::image::{FrameError, FrameGeometry};

pub use uvs_core::image::{ExtractorConfig, MarkerSpec, Polarity};

/// Why a marker was not reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NotFound {
    /// Nothing above the threshold.
    NoBlob,
    /// The blob touches the image border: out of view or cut off.
    AtBorder,
    /// The blob is smaller than `min_area_px`.
    TooSmall,
    /// The blob is larger than `max_area_px`.
    TooLarge,
    /// The marker's channel is not in this frame's format.
    NoSuchChannel,
}

/// One marker's detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Sub-pixel centroid, px (pixel centres at integer coordinates).
    pub centroid: Vec2,
    /// Pixels in the blob.
    pub area_px: usize,
}

/// Both markers of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameDetections {
    /// The robot's marker.
    pub robot: Result<Detection, NotFound>,
    /// The target's marker.
    pub target: Result<Detection, NotFound>,
}

/// Background statistics of one channel.
#[derive(Debug, Clone, Copy)]
struct Background {
    level: f64,
    sigma: f64,
}

/// The feature extractor (see the module docs).
#[derive(Debug, Clone)]
pub struct FeatureExtractor {
    config: ExtractorConfig,
    geometry: Option<FrameGeometry>,
    visited: Vec<u64>,
    stack: Vec<u32>,
    filled: Vec<u32>,
}

impl FeatureExtractor {
    /// An extractor with the given settings.
    pub fn new(config: ExtractorConfig) -> Self {
        Self {
            config,
            geometry: None,
            visited: Vec::new(),
            stack: Vec::new(),
            filled: Vec::new(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &ExtractorConfig {
        &self.config
    }

    /// Finds both markers in `frame`, which must hold exactly one frame of `geometry`.
    pub fn extract(
        &mut self,
        geometry: &FrameGeometry,
        frame: &[u8],
    ) -> Result<FrameDetections, FrameError> {
        geometry.check(frame.len())?;
        if self.geometry.as_ref() != Some(geometry) {
            let pixels = geometry.width as usize * geometry.height as usize;
            self.visited = vec![0; pixels.div_ceil(64)];
            let cap = self.config.max_area_px.min(pixels) + 1;
            self.stack = Vec::with_capacity(4 * cap);
            self.filled = Vec::with_capacity(cap);
            self.geometry = Some(*geometry);
        }
        let robot = self.find(geometry, frame, self.config.robot);
        let target = self.find(geometry, frame, self.config.target);
        Ok(FrameDetections { robot, target })
    }

    fn background(&self, g: &FrameGeometry, frame: &[u8], channel: usize) -> Background {
        let mut hist = [0u32; 256];
        let step = self.config.coarse_step.max(1) as usize;
        let ch = g.format.channels();
        let mut n = 0u32;
        for y in (0..g.height as usize).step_by(step) {
            let row = &frame[y * g.stride as usize..];
            for x in (0..g.width as usize).step_by(step) {
                hist[row[x * ch + channel] as usize] += 1;
                n += 1;
            }
        }
        let quantile = |hist: &[u32; 256], q: u32| -> usize {
            let mut acc = 0;
            for (v, &c) in hist.iter().enumerate() {
                acc += c;
                if acc * 2 >= q {
                    return v;
                }
            }
            255
        };
        let level = quantile(&hist, n);
        let mut dev = [0u32; 256];
        for (v, &c) in hist.iter().enumerate() {
            dev[v.abs_diff(level)] += c;
        }
        let mad = quantile(&dev, n) as f64;
        Background {
            level: level as f64,
            sigma: (1.4826 * mad).max(0.5),
        }
    }

    fn find(
        &mut self,
        g: &FrameGeometry,
        frame: &[u8],
        spec: MarkerSpec,
    ) -> Result<Detection, NotFound> {
        let ch = g.format.channels();
        if spec.channel >= ch {
            return Err(NotFound::NoSuchChannel);
        }
        let bg = self.background(g, frame, spec.channel);
        let sign = match spec.polarity {
            Polarity::Bright => 1.0,
            Polarity::Dark => -1.0,
        };
        let (w, h, stride) = (g.width as usize, g.height as usize, g.stride as usize);
        let signal = |x: usize, y: usize| {
            sign * (frame[y * stride + x * ch + spec.channel] as f64 - bg.level)
        };
        let threshold = self
            .config
            .min_threshold
            .max(self.config.threshold_sigmas * bg.sigma);
        // 1. Strongest coarse sample.
        let step = self.config.coarse_step.max(1) as usize;
        let mut best: Option<(f64, usize, usize)> = None;
        for y in (0..h).step_by(step) {
            for x in (0..w).step_by(step) {
                let s = signal(x, y);
                if s > threshold && best.is_none_or(|(b, _, _)| s > b) {
                    best = Some((s, x, y));
                }
            }
        }
        let (_, sx, sy) = best.ok_or(NotFound::NoBlob)?;
        // 2. Flood fill over pixels above half the threshold.
        let fill = 0.5 * threshold;
        self.stack.clear();
        self.filled.clear();
        self.stack.push((sy * w + sx) as u32);
        let (mut x0, mut y0, mut x1, mut y1) = (sx, sy, sx, sy);
        let mut too_large = false;
        while let Some(i) = self.stack.pop() {
            let i = i as usize;
            let (word, bit) = (i / 64, 1u64 << (i % 64));
            if self.visited[word] & bit != 0 {
                continue;
            }
            let (x, y) = (i % w, i / w);
            if signal(x, y) <= fill {
                continue;
            }
            self.visited[word] |= bit;
            if self.filled.len() >= self.config.max_area_px {
                too_large = true;
                break;
            }
            self.filled.push(i as u32);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            if x > 0 {
                self.stack.push((i - 1) as u32);
            }
            if x + 1 < w {
                self.stack.push((i + 1) as u32);
            }
            if y > 0 {
                self.stack.push((i - w) as u32);
            }
            if y + 1 < h {
                self.stack.push((i + w) as u32);
            }
        }
        let area = self.filled.len();
        for &i in &self.filled {
            self.visited[i as usize / 64] = 0;
        }
        if too_large {
            return Err(NotFound::TooLarge);
        }
        if x0 == 0 || y0 == 0 || x1 + 1 >= w || y1 + 1 >= h {
            return Err(NotFound::AtBorder);
        }
        if area < self.config.min_area_px {
            return Err(NotFound::TooSmall);
        }
        // 3. Signed-weight centroid over the grown box.
        let m = self.config.margin_px as usize;
        let (bx0, by0) = (x0.saturating_sub(m), y0.saturating_sub(m));
        let (bx1, by1) = ((x1 + m).min(w - 1), (y1 + m).min(h - 1));
        let (mut sum, mut sum_x, mut sum_y) = (0.0, 0.0, 0.0);
        for y in by0..=by1 {
            for x in bx0..=bx1 {
                let s = signal(x, y);
                sum += s;
                sum_x += s * x as f64;
                sum_y += s * y as f64;
            }
        }
        if !(sum > 0.0) {
            return Err(NotFound::NoBlob);
        }
        Ok(Detection {
            centroid: Vec2::new(sum_x / sum, sum_y / sum),
            area_px: area,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use uvs_core::image::PixelFormat;

    #[test]
    fn size_mismatch_is_an_error_not_a_panic() {
        let g = FrameGeometry::packed(64, 48, PixelFormat::Mono8);
        let mut ex = FeatureExtractor::new(ExtractorConfig::default());
        assert!(matches!(
            ex.extract(&g, &[0u8; 10]),
            Err(FrameError::LengthMismatch { .. })
        ));
    }

    #[test]
    fn a_blank_frame_has_no_markers() {
        let g = FrameGeometry::packed(64, 48, PixelFormat::Rgb8);
        let mut ex = FeatureExtractor::new(ExtractorConfig::default());
        let d = ex.extract(&g, &vec![40u8; 64 * 48 * 3]).unwrap();
        assert_eq!(d.robot, Err(NotFound::NoBlob));
        assert_eq!(d.target, Err(NotFound::NoBlob));
        let mono = FrameGeometry::packed(64, 48, PixelFormat::Mono8);
        let d = ex.extract(&mono, &vec![40u8; 64 * 48]).unwrap();
        assert_eq!(d.target, Err(NotFound::NoSuchChannel));
    }

    #[test]
    fn a_square_blob_has_its_exact_centre_and_a_cut_one_is_at_the_border() {
        let g = FrameGeometry::packed(64, 48, PixelFormat::Mono8);
        let mut frame = vec![10u8; 64 * 48];
        for y in 20..26 {
            for x in 30..37 {
                frame[y * 64 + x] = 200;
            }
        }
        let mut ex = FeatureExtractor::new(ExtractorConfig {
            robot: MarkerSpec {
                channel: 0,
                polarity: Polarity::Bright,
            },
            ..Default::default()
        });
        let d = ex.extract(&g, &frame).unwrap().robot.unwrap();
        assert!((d.centroid - Vec2::new(33.0, 22.5)).norm() < 1e-12);
        assert_eq!(d.area_px, 42);
        for y in 0..5 {
            frame[y * 64 + 4] = 255;
            frame[y * 64 + 5] = 255;
        }
        for y in 20..26 {
            for x in 30..37 {
                frame[y * 64 + x] = 10;
            }
        }
        let d = ex.extract(&g, &frame).unwrap();
        assert_eq!(d.robot, Err(NotFound::AtBorder));
    }

    proptest! {
        #[test]
        fn any_bytes_and_any_size_never_panic(
            bytes in prop::collection::vec(any::<u8>(), 0..4000),
            width in 0u32..80,
            height in 0u32..60,
            rgb in any::<bool>(),
            pad in 0u32..5,
        ) {
            let format = if rgb { PixelFormat::Rgb8 } else { PixelFormat::Mono8 };
            let mut g = FrameGeometry::packed(width, height, format);
            g.stride += pad;
            let mut ex = FeatureExtractor::new(ExtractorConfig { coarse_step: 1, min_area_px: 1, ..Default::default() });
            let _ = ex.extract(&g, &bytes);
            // And on a buffer of exactly the right size, whatever its content.
            if let Ok(len) = g.byte_len() {
                let frame: Vec<u8> = (0..len).map(|i| bytes.get(i).copied().unwrap_or(i as u8)).collect();
                let d = ex.extract(&g, &frame);
                prop_assert!(d.is_ok());
                if let Ok(Ok(det)) = d.map(|d| d.robot) {
                    prop_assert!(det.centroid.iter().all(|v| v.is_finite()));
                }
            }
        }
    }
}
