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

pub use uvs_core::image::{ColorRange, ExtractorConfig, MarkerSpec, Polarity};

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
        if let Some(range) = spec.color {
            return self.find_by_color(g, frame, range);
        }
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
        self.filled.clear();
        let blob = self.flood(w, h, sy * w + sx, |x, y| signal(x, y) > fill);
        for &i in &self.filled {
            self.visited[i as usize / 64] = 0;
        }
        let Blob {
            area,
            x0,
            y0,
            x1,
            y1,
            too_large,
            ..
        } = blob;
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

/// One connected blob of a flood fill.
#[derive(Debug, Clone, Copy)]
struct Blob {
    area: usize,
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
    /// Sums of the pixels' coordinates.
    sum_x: f64,
    sum_y: f64,
    /// It has more than `max_area_px` pixels (the fill stopped there).
    too_large: bool,
}

impl Blob {
    fn at_border(&self, w: usize, h: usize) -> bool {
        self.x0 == 0 || self.y0 == 0 || self.x1 + 1 >= w || self.y1 + 1 >= h
    }
}

impl FeatureExtractor {
    /// The 4-connected blob of pixels `inside` around `seed` (a pixel index), not yet visited;
    /// its pixels are marked visited and appended to `filled` (the caller clears the marks).
    fn flood(
        &mut self,
        w: usize,
        h: usize,
        seed: usize,
        inside: impl Fn(usize, usize) -> bool,
    ) -> Blob {
        let start = self.filled.len();
        self.stack.clear();
        self.stack.push(seed as u32);
        let (sx, sy) = (seed % w, seed / w);
        let mut blob = Blob {
            area: 0,
            x0: sx,
            y0: sy,
            x1: sx,
            y1: sy,
            sum_x: 0.0,
            sum_y: 0.0,
            too_large: false,
        };
        while let Some(i) = self.stack.pop() {
            let i = i as usize;
            let (word, bit) = (i / 64, 1u64 << (i % 64));
            if self.visited[word] & bit != 0 {
                continue;
            }
            let (x, y) = (i % w, i / w);
            if !inside(x, y) {
                continue;
            }
            self.visited[word] |= bit;
            if self.filled.len() - start >= self.config.max_area_px {
                blob.too_large = true;
                break;
            }
            self.filled.push(i as u32);
            blob.sum_x += x as f64;
            blob.sum_y += y as f64;
            (blob.x0, blob.y0, blob.x1, blob.y1) = (
                blob.x0.min(x),
                blob.y0.min(y),
                blob.x1.max(x),
                blob.y1.max(y),
            );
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
        blob.area = self.filled.len() - start;
        blob
    }

    /// A marker found by colour: of the blobs of in-range pixels that the coarse grid meets, the
    /// largest that is whole (not at the border) and of an allowed area; its centroid is the
    /// mean of its pixels. Without one, why the largest blob is not it.
    fn find_by_color(
        &mut self,
        g: &FrameGeometry,
        frame: &[u8],
        range: ColorRange,
    ) -> Result<Detection, NotFound> {
        if g.format.channels() != 3 {
            return Err(NotFound::NoSuchChannel);
        }
        let (w, h, stride) = (g.width as usize, g.height as usize, g.stride as usize);
        let inside = |x: usize, y: usize| {
            let p = y * stride + x * 3;
            range.contains(frame[p], frame[p + 1], frame[p + 2])
        };
        let step = self.config.coarse_step.max(1) as usize;
        let (min, max) = (self.config.min_area_px, self.config.max_area_px);
        self.filled.clear();
        let mut best: Option<Blob> = None;
        let mut largest: Option<Blob> = None;
        for y in (0..h).step_by(step) {
            for x in (0..w).step_by(step) {
                let i = y * w + x;
                if self.visited[i / 64] & (1u64 << (i % 64)) != 0 || !inside(x, y) {
                    continue;
                }
                let blob = self.flood(w, h, i, inside);
                if largest.is_none_or(|l| blob.area > l.area) {
                    largest = Some(blob);
                }
                let whole = !blob.too_large && !blob.at_border(w, h);
                if whole
                    && (min..=max).contains(&blob.area)
                    && best.is_none_or(|b| blob.area > b.area)
                {
                    best = Some(blob);
                }
            }
        }
        for &i in &self.filled {
            self.visited[i as usize / 64] = 0;
        }
        if let Some(b) = best {
            return Ok(Detection {
                centroid: Vec2::new(b.sum_x / b.area as f64, b.sum_y / b.area as f64),
                area_px: b.area,
            });
        }
        Err(match largest {
            None => NotFound::NoBlob,
            Some(l) if l.too_large => NotFound::TooLarge,
            Some(l) if l.at_border(w, h) => NotFound::AtBorder,
            Some(l) if l.area < min => NotFound::TooSmall,
            Some(_) => NotFound::TooLarge,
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
                color: None,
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

    fn red() -> MarkerSpec {
        MarkerSpec {
            channel: 0,
            polarity: Polarity::Bright,
            color: Some(ColorRange::Hsv {
                hue_deg: [330.0, 30.0],
                saturation: [0.5, 1.0],
                value: [0.3, 1.0],
            }),
        }
    }

    fn paint(
        frame: &mut [u8],
        w: usize,
        xs: std::ops::Range<usize>,
        ys: std::ops::Range<usize>,
        rgb: [u8; 3],
    ) {
        for y in ys {
            for x in xs.clone() {
                frame[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&rgb);
            }
        }
    }

    #[test]
    fn a_colour_marker_is_the_largest_whole_blob_of_its_colour() {
        let g = FrameGeometry::packed(64, 48, PixelFormat::Rgb8);
        let mut frame = vec![90u8; 64 * 48 * 3];
        let mut ex = FeatureExtractor::new(ExtractorConfig {
            robot: red(),
            target: MarkerSpec {
                color: Some(ColorRange::Rgb {
                    r: [0, 80],
                    g: [150, 255],
                    b: [0, 80],
                }),
                ..red()
            },
            ..Default::default()
        });
        // A small red speck, a large red square, a larger red blob cut by the border, and a
        // green square.
        paint(&mut frame, 64, 2..4, 30..32, [250, 10, 10]);
        paint(&mut frame, 64, 20..28, 10..16, [200, 30, 20]);
        paint(&mut frame, 64, 50..64, 30..48, [255, 0, 0]);
        paint(&mut frame, 64, 40..46, 4..8, [20, 220, 30]);
        let d = ex.extract(&g, &frame).unwrap();
        let robot = d.robot.unwrap();
        assert_eq!(robot.area_px, 48);
        assert!((robot.centroid - Vec2::new(23.5, 12.5)).norm() < 1e-12);
        let target = d.target.unwrap();
        assert!((target.centroid - Vec2::new(42.5, 5.5)).norm() < 1e-12);
        // Without the square: the largest is cut by the border.
        paint(&mut frame, 64, 20..28, 10..16, [90, 90, 90]);
        assert_eq!(
            ex.extract(&g, &frame).unwrap().robot,
            Err(NotFound::AtBorder)
        );
        // Grey everywhere: nothing; a mono frame has no colour.
        let grey = vec![90u8; 64 * 48 * 3];
        assert_eq!(ex.extract(&g, &grey).unwrap().robot, Err(NotFound::NoBlob));
        let mono = FrameGeometry::packed(64, 48, PixelFormat::Mono8);
        assert_eq!(
            ex.extract(&mono, &vec![0u8; 64 * 48]).unwrap().robot,
            Err(NotFound::NoSuchChannel)
        );
    }

    proptest! {
        /// Colour markers on any bytes: a result, never a panic, and a finite centroid.
        #[test]
        fn colour_markers_on_any_bytes_never_panic(
            bytes in prop::collection::vec(any::<u8>(), 0..3000),
            width in 1u32..40,
            height in 1u32..30,
            step in 1u32..5,
        ) {
            let g = FrameGeometry::packed(width, height, PixelFormat::Rgb8);
            let frame: Vec<u8> = (0..g.byte_len().unwrap()).map(|i| bytes.get(i).copied().unwrap_or(200)).collect();
            let mut ex = FeatureExtractor::new(ExtractorConfig {
                robot: red(),
                target: MarkerSpec { color: Some(ColorRange::Rgb { r: [0, 255], g: [100, 255], b: [0, 255] }), ..red() },
                coarse_step: step,
                min_area_px: 1,
                ..Default::default()
            });
            let d = ex.extract(&g, &frame).unwrap();
            for det in [d.robot, d.target].into_iter().flatten() {
                prop_assert!(det.centroid.iter().all(|v| v.is_finite()));
                prop_assert!(det.area_px >= 1);
            }
            // The scratch memory is left clean: the same frame gives the same result again.
            prop_assert_eq!(ex.extract(&g, &frame).unwrap(), d);
        }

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
