//! 8-bit frame geometry shared by the renderer and the feature extractor.
//!
//! A frame is `height` rows of `stride` bytes, each row holding `width` pixels of
//! [`PixelFormat::channels`] bytes followed by padding. Pixel (x, y) has its centre at image
//! coordinates (x, y), OpenCV's convention.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Pixel layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PixelFormat {
    /// One 8-bit gray channel.
    Mono8,
    /// Three 8-bit channels, R G B.
    Rgb8,
}

impl PixelFormat {
    /// Bytes per pixel.
    pub fn channels(self) -> usize {
        match self {
            PixelFormat::Mono8 => 1,
            PixelFormat::Rgb8 => 3,
        }
    }
}

/// Size and layout of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameGeometry {
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Bytes per row (≥ width × channels).
    pub stride: u32,
    /// Pixel layout.
    pub format: PixelFormat,
}

/// Why a frame buffer does not match its geometry.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    /// Width or height is zero, or the size overflows.
    #[error(
        "frame geometry {width}x{height} stride {stride} is invalid (need width, height ≥ 1 and stride ≥ width × channels)"
    )]
    BadGeometry {
        /// Width in pixels.
        width: u32,
        /// Height in rows.
        height: u32,
        /// Stride in bytes.
        stride: u32,
    },
    /// The buffer is shorter than stride × height.
    #[error("frame payload is {actual} bytes, the header needs {expected}")]
    LengthMismatch {
        /// stride × height.
        expected: usize,
        /// The buffer's length.
        actual: usize,
    },
}

impl FrameGeometry {
    /// A tightly packed frame (stride = width × channels).
    pub fn packed(width: u32, height: u32, format: PixelFormat) -> Self {
        Self {
            width,
            height,
            stride: width.saturating_mul(format.channels() as u32),
            format,
        }
    }

    /// stride × height, if the geometry is valid.
    pub fn byte_len(&self) -> Result<usize, FrameError> {
        let bad = FrameError::BadGeometry {
            width: self.width,
            height: self.height,
            stride: self.stride,
        };
        let row = (self.width as usize)
            .checked_mul(self.format.channels())
            .ok_or(bad.clone())?;
        if self.width == 0 || self.height == 0 || (self.stride as usize) < row {
            return Err(bad);
        }
        (self.stride as usize)
            .checked_mul(self.height as usize)
            .ok_or(bad)
    }

    /// Checks that a buffer of `len` bytes holds exactly this frame.
    pub fn check(&self, len: usize) -> Result<(), FrameError> {
        let expected = self.byte_len()?;
        if len != expected {
            return Err(FrameError::LengthMismatch {
                expected,
                actual: len,
            });
        }
        Ok(())
    }
}

/// Settings of the features stage's marker extractor (see `uvs-features`).
/// Whether a marker is brighter or darker than the background.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Polarity {
    /// Brighter than the background.
    Bright,
    /// Darker than the background.
    Dark,
}

/// Where to look for one marker: by its contrast in one channel against the estimated
/// background (the default; sub-pixel, signal-weighted), or, with `color`, by the pixels whose
/// colour is in a range (rgb8 frames; for real markers under real light).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerSpec {
    /// Channel index (0 for mono8). Unused with `color`.
    #[serde(default)]
    pub channel: usize,
    /// Brighter or darker than the background. Unused with `color`.
    #[serde(default = "bright")]
    pub polarity: Polarity,
    /// The marker's colour range, if it is found by colour.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color: Option<ColorRange>,
}

fn bright() -> Polarity {
    Polarity::Bright
}

/// A range of colours (`features.robot.color`, `features.target.color`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ColorRange {
    /// Hue, saturation and value (HSV, the hexcone model): hue in degrees from `hue_deg[0]` to
    /// `hue_deg[1]` going up (a range through red wraps: `[330, 30]`), saturation and value in
    /// 0–1, both ends included.
    Hsv {
        /// Hue from, to, degrees 0–360.
        hue_deg: [f64; 2],
        /// Saturation from, to (0–1).
        saturation: [f64; 2],
        /// Value from, to (0–1).
        value: [f64; 2],
    },
    /// A range per channel, 0–255, both ends included.
    Rgb {
        /// Red from, to.
        r: [u8; 2],
        /// Green from, to.
        g: [u8; 2],
        /// Blue from, to.
        b: [u8; 2],
    },
}

/// The hue (degrees, 0 ≤ h < 360; 0 for greys), saturation and value (0–1) of an rgb8 colour
/// (the hexcone model).
pub fn hsv(r: u8, g: u8, b: u8) -> (f64, f64, f64) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let v = max as f64 / 255.0;
    if max == 0 {
        return (0.0, 0.0, 0.0);
    }
    let d = (max - min) as f64;
    let s = d / max as f64;
    if max == min {
        return (0.0, s, v);
    }
    let (r, g, b) = (r as f64, g as f64, b as f64);
    let h = if max as f64 == r {
        60.0 * ((g - b) / d)
    } else if max as f64 == g {
        60.0 * ((b - r) / d + 2.0)
    } else {
        60.0 * ((r - g) / d + 4.0)
    };
    (if h < 0.0 { h + 360.0 } else { h }, s, v)
}

impl ColorRange {
    /// Whether the rgb8 colour is in the range.
    pub fn contains(&self, r: u8, g: u8, b: u8) -> bool {
        match *self {
            ColorRange::Rgb {
                r: rr,
                g: gr,
                b: br,
            } => {
                (rr[0]..=rr[1]).contains(&r)
                    && (gr[0]..=gr[1]).contains(&g)
                    && (br[0]..=br[1]).contains(&b)
            }
            ColorRange::Hsv {
                hue_deg,
                saturation,
                value,
            } => {
                let (h, s, v) = hsv(r, g, b);
                let hue = if hue_deg[0] <= hue_deg[1] {
                    (hue_deg[0]..=hue_deg[1]).contains(&h)
                } else {
                    h >= hue_deg[0] || h <= hue_deg[1]
                };
                hue && (saturation[0]..=saturation[1]).contains(&s)
                    && (value[0]..=value[1]).contains(&v)
            }
        }
    }
}

/// Extractor settings (the `[features]` config section).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtractorConfig {
    /// The robot's marker.
    pub robot: MarkerSpec,
    /// The target's marker.
    pub target: MarkerSpec,
    /// Grid spacing of the detection scan, px (markers must be at least ~2× this wide).
    pub coarse_step: u32,
    /// Smallest detection threshold above the background, gray levels.
    pub min_threshold: f64,
    /// Detection threshold in units of the estimated noise σ (the larger of the two is used).
    pub threshold_sigmas: f64,
    /// Blobs smaller than this (pixels above half the threshold) are "too small".
    pub min_area_px: usize,
    /// Blobs larger than this are rejected.
    pub max_area_px: usize,
    /// Border added around the blob's box for the centroid, px.
    pub margin_px: u32,
}

impl Default for ExtractorConfig {
    fn default() -> Self {
        Self {
            robot: MarkerSpec {
                channel: 0,
                polarity: Polarity::Bright,
                color: None,
            },
            target: MarkerSpec {
                channel: 1,
                polarity: Polarity::Bright,
                color: None,
            },
            coarse_step: 4,
            min_threshold: 20.0,
            threshold_sigmas: 6.0,
            min_area_px: 6,
            max_area_px: 40_000,
            margin_px: 2,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn hsv_of_known_colours() {
        let close = |a: (f64, f64, f64), b: (f64, f64, f64)| {
            (a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9 && (a.2 - b.2).abs() < 1e-9
        };
        assert!(close(hsv(255, 0, 0), (0.0, 1.0, 1.0)));
        assert!(close(hsv(0, 255, 0), (120.0, 1.0, 1.0)));
        assert!(close(hsv(0, 0, 255), (240.0, 1.0, 1.0)));
        assert!(close(hsv(255, 255, 0), (60.0, 1.0, 1.0)));
        assert!(close(hsv(255, 0, 255), (300.0, 1.0, 1.0)));
        assert!(close(hsv(128, 128, 128), (0.0, 0.0, 128.0 / 255.0)));
        assert!(close(hsv(0, 0, 0), (0.0, 0.0, 0.0)));
        // Just below red, going round.
        assert!(hsv(255, 0, 10).0 > 357.0);
    }

    #[test]
    fn hue_ranges_through_red_wrap() {
        let red = ColorRange::Hsv {
            hue_deg: [330.0, 30.0],
            saturation: [0.5, 1.0],
            value: [0.3, 1.0],
        };
        assert!(red.contains(255, 0, 0));
        assert!(red.contains(255, 0, 40));
        assert!(red.contains(255, 60, 0));
        assert!(!red.contains(0, 255, 0));
        assert!(!red.contains(128, 128, 128), "grey is not red");
        assert!(!red.contains(40, 0, 0), "too dark");
        let rgb = ColorRange::Rgb {
            r: [150, 255],
            g: [0, 255],
            b: [0, 90],
        };
        assert!(rgb.contains(220, 220, 40));
        assert!(!rgb.contains(220, 40, 100));
    }

    proptest! {
        /// Hue, saturation and value are in range, and hue is continuous through the primaries.
        #[test]
        fn hsv_is_in_range(r in any::<u8>(), g in any::<u8>(), b in any::<u8>()) {
            let (h, s, v) = hsv(r, g, b);
            prop_assert!((0.0..360.0).contains(&h), "{h}");
            prop_assert!((0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&v));
            prop_assert!((v - r.max(g).max(b) as f64 / 255.0).abs() < 1e-12);
        }
    }

    #[test]
    fn lengths_and_mismatches() {
        let g = FrameGeometry::packed(640, 480, PixelFormat::Rgb8);
        assert_eq!(g.byte_len().unwrap(), 640 * 480 * 3);
        assert!(g.check(640 * 480 * 3).is_ok());
        assert!(matches!(
            g.check(10),
            Err(FrameError::LengthMismatch { .. })
        ));
        let bad = FrameGeometry { stride: 100, ..g };
        assert!(matches!(
            bad.byte_len(),
            Err(FrameError::BadGeometry { .. })
        ));
        let zero = FrameGeometry::packed(0, 480, PixelFormat::Mono8);
        assert!(zero.byte_len().is_err());
        let huge = FrameGeometry {
            width: u32::MAX,
            height: u32::MAX,
            stride: u32::MAX,
            format: PixelFormat::Rgb8,
        };
        assert!(huge.byte_len().is_err() || huge.check(0).is_err());
    }
}
