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

/// Where to look for one marker.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerSpec {
    /// Channel index (0 for mono8).
    pub channel: usize,
    /// Brighter or darker than the background.
    pub polarity: Polarity,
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
            },
            target: MarkerSpec {
                channel: 1,
                polarity: Polarity::Bright,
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
