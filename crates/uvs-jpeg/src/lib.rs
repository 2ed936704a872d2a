//! JPEG for uvs frames: [`encode`] a frame's pixels (mono8 or rgb8, any stride), and
//! [`decode_into`] a JPEG straight into a frame buffer whose geometry is known beforehand (a
//! loaned shared-memory sample: no buffer between). Used on the link between hosts, where a
//! frame crosses as JPEG, and for cameras that send JPEG.
//!
//! Pure Rust: `jpeg-encoder` to encode, `zune-jpeg` to decode. Decoding never trusts its input:
//! a JPEG of another size or layout than the frame expects, or one that does not decode, is a
//! [`JpegError`], never a panic, and the decoder is told the frame's size as its limit, so a
//! hostile header cannot make it allocate more.

use uvs_core::image::{FrameGeometry, PixelFormat};

/// The quality a frame is encoded at unless a config says otherwise.
pub const DEFAULT_QUALITY: u8 = 90;

/// Why a frame could not be encoded or decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JpegError {
    /// A quality outside 1..=100.
    #[error("JPEG quality {0}: allowed 1 to 100")]
    Quality(u8),
    /// A side longer than JPEG allows.
    #[error("a {width}×{height} frame: JPEG allows at most 65535 px a side")]
    TooLarge {
        /// Pixels per row.
        width: u32,
        /// Rows.
        height: u32,
    },
    /// The pixels do not fill the geometry.
    #[error(
        "{found} bytes of pixels where the {width}×{height} frame (stride {stride}) needs {needed}"
    )]
    Pixels {
        /// Pixels per row.
        width: u32,
        /// Rows.
        height: u32,
        /// Bytes per row.
        stride: u32,
        /// Bytes it needs.
        needed: usize,
        /// Bytes given.
        found: usize,
    },
    /// The encoder failed.
    #[error("JPEG encoding failed: {0}")]
    Encode(String),
    /// The bytes are not a JPEG that decodes.
    #[error("not a JPEG that decodes: {0}")]
    Decode(String),
    /// A JPEG of another size than the frame.
    #[error("a {found_width}×{found_height} JPEG, where a {width}×{height} frame was expected")]
    Geometry {
        /// The frame's width.
        width: u32,
        /// The frame's height.
        height: u32,
        /// The JPEG's width.
        found_width: usize,
        /// The JPEG's height.
        found_height: usize,
    },
}

fn check(geometry: &FrameGeometry, len: usize) -> Result<usize, JpegError> {
    let (width, height) = (geometry.width, geometry.height);
    if width > u16::MAX as u32 || height > u16::MAX as u32 {
        return Err(JpegError::TooLarge { width, height });
    }
    let needed = geometry.byte_len().map_err(|_| JpegError::Pixels {
        width,
        height,
        stride: geometry.stride,
        needed: 0,
        found: len,
    })?;
    if len < needed {
        return Err(JpegError::Pixels {
            width,
            height,
            stride: geometry.stride,
            needed,
            found: len,
        });
    }
    Ok(needed)
}

/// The bytes of one packed row.
fn row_len(geometry: &FrameGeometry) -> usize {
    geometry.width as usize * geometry.format.channels()
}

/// Encodes the frame `pixels` of `geometry` at `quality` (1–100; from 90 up the colours are not
/// subsampled) into `out` (cleared first; its capacity is reused).
pub fn encode(
    geometry: &FrameGeometry,
    pixels: &[u8],
    quality: u8,
    out: &mut Vec<u8>,
) -> Result<(), JpegError> {
    if !(1..=100).contains(&quality) {
        return Err(JpegError::Quality(quality));
    }
    check(geometry, pixels.len())?;
    out.clear();
    let row = row_len(geometry);
    let packed: std::borrow::Cow<'_, [u8]> = if geometry.stride as usize == row {
        std::borrow::Cow::Borrowed(&pixels[..row * geometry.height as usize])
    } else {
        std::borrow::Cow::Owned(
            pixels
                .chunks(geometry.stride as usize)
                .take(geometry.height as usize)
                .flat_map(|r| &r[..row])
                .copied()
                .collect(),
        )
    };
    let color = match geometry.format {
        PixelFormat::Mono8 => jpeg_encoder::ColorType::Luma,
        PixelFormat::Rgb8 => jpeg_encoder::ColorType::Rgb,
    };
    jpeg_encoder::Encoder::new(&mut *out, quality)
        .encode(
            &packed,
            geometry.width as u16,
            geometry.height as u16,
            color,
        )
        .map_err(|e| JpegError::Encode(e.to_string()))
}

/// Decodes `jpeg` into `out`, a buffer of `geometry` (its rows `stride` apart); the JPEG must be
/// of exactly that size, and is converted to the frame's layout (a grey JPEG into an rgb8 frame
/// gives grey in every channel; a colour one into a mono8 frame, its luma).
pub fn decode_into(jpeg: &[u8], geometry: &FrameGeometry, out: &mut [u8]) -> Result<(), JpegError> {
    check(geometry, out.len())?;
    let colorspace = match geometry.format {
        PixelFormat::Mono8 => zune_core::colorspace::ColorSpace::Luma,
        PixelFormat::Rgb8 => zune_core::colorspace::ColorSpace::RGB,
    };
    let options = zune_core::options::DecoderOptions::default()
        .jpeg_set_out_colorspace(colorspace)
        .set_max_width(geometry.width as usize)
        .set_max_height(geometry.height as usize);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(
        zune_core::bytestream::ZCursor::new(jpeg),
        options,
    );
    decoder
        .decode_headers()
        .map_err(|e| JpegError::Decode(e.to_string()))?;
    let (w, h) = decoder
        .dimensions()
        .ok_or_else(|| JpegError::Decode("no frame header".into()))?;
    if (w, h) != (geometry.width as usize, geometry.height as usize) {
        return Err(JpegError::Geometry {
            width: geometry.width,
            height: geometry.height,
            found_width: w,
            found_height: h,
        });
    }
    let row = row_len(geometry);
    if geometry.stride as usize == row {
        decoder
            .decode_into(&mut out[..row * h])
            .map_err(|e| JpegError::Decode(e.to_string()))
    } else {
        let mut packed = vec![0u8; row * h];
        decoder
            .decode_into(&mut packed)
            .map_err(|e| JpegError::Decode(e.to_string()))?;
        for (dst, src) in out
            .chunks_mut(geometry.stride as usize)
            .zip(packed.chunks(row))
        {
            dst[..row].copy_from_slice(src);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A smooth test image (JPEG's own kind): a gradient with a disk.
    fn image(g: &FrameGeometry) -> Vec<u8> {
        let c = g.format.channels();
        let mut p = vec![0u8; g.byte_len().expect("geometry")];
        for y in 0..g.height as usize {
            for x in 0..g.width as usize {
                let disk = (x as f64 - 40.0).powi(2) + (y as f64 - 30.0).powi(2) < 144.0;
                for k in 0..c {
                    p[y * g.stride as usize + x * c + k] = if disk {
                        [220, 30, 40][k % 3]
                    } else {
                        ((x + y) / 2 + 40 * k) as u8
                    };
                }
            }
        }
        p
    }

    #[test]
    fn a_frame_comes_back_close_and_of_its_size_even_with_padded_rows() {
        for g in [
            FrameGeometry::packed(96, 64, PixelFormat::Rgb8),
            FrameGeometry {
                stride: 96 * 3 + 8,
                ..FrameGeometry::packed(96, 64, PixelFormat::Rgb8)
            },
            FrameGeometry::packed(96, 64, PixelFormat::Mono8),
        ] {
            let pixels = image(&g);
            let mut jpeg = Vec::new();
            encode(&g, &pixels, DEFAULT_QUALITY, &mut jpeg).expect("encodes");
            assert!(
                jpeg.len() < pixels.len() / 3,
                "{} of {}",
                jpeg.len(),
                pixels.len()
            );
            let mut back = vec![0u8; pixels.len()];
            decode_into(&jpeg, &g, &mut back).expect("decodes");
            let row = row_len(&g);
            let (mut sum, mut n) = (0u64, 0u64);
            for (a, b) in pixels
                .chunks(g.stride as usize)
                .zip(back.chunks(g.stride as usize))
            {
                for (x, y) in a[..row].iter().zip(&b[..row]) {
                    sum += (*x as i64 - *y as i64).unsigned_abs();
                    n += 1;
                }
            }
            let mean = sum as f64 / n as f64;
            assert!(
                mean < 2.0,
                "{g:?}: pixels off by {mean:.2} grey levels on average"
            );
        }
    }

    #[test]
    fn a_jpeg_of_another_size_or_layout_is_refused() {
        let g = FrameGeometry::packed(32, 16, PixelFormat::Rgb8);
        let mut jpeg = Vec::new();
        encode(&g, &image(&g), 80, &mut jpeg).expect("encodes");
        let other = FrameGeometry::packed(16, 32, PixelFormat::Rgb8);
        let mut out = vec![0u8; other.byte_len().expect("geometry")];
        assert!(matches!(
            decode_into(&jpeg, &other, &mut out),
            Err(JpegError::Geometry { .. } | JpegError::Decode(_))
        ));
        let mono = FrameGeometry::packed(32, 16, PixelFormat::Mono8);
        let mut gray = Vec::new();
        encode(&mono, &image(&mono), 80, &mut gray).expect("encodes");
        // A grey JPEG fills an rgb8 frame with its grey in every channel.
        let mut out = vec![0u8; g.byte_len().expect("geometry")];
        decode_into(&gray, &g, &mut out).expect("decodes");
        assert!(out.chunks(3).all(|p| p[0] == p[1] && p[1] == p[2]));
        assert_eq!(
            encode(&g, &image(&g), 0, &mut jpeg),
            Err(JpegError::Quality(0))
        );
        assert!(matches!(
            encode(&g, &[0u8; 10], 80, &mut jpeg),
            Err(JpegError::Pixels { .. })
        ));
    }

    proptest! {
        /// Garbage, or a real JPEG cut or corrupted anywhere, decodes or is refused: never a
        /// panic, never a write past the frame.
        #[test]
        fn any_bytes_decode_or_are_refused(
            cut in 0usize..2000,
            flips in prop::collection::vec((0usize..2000, any::<u8>()), 0..8),
            garbage in prop::collection::vec(any::<u8>(), 0..300),
            use_garbage in any::<bool>(),
        ) {
            let g = FrameGeometry::packed(40, 24, PixelFormat::Rgb8);
            let mut jpeg = Vec::new();
            encode(&g, &image(&g), 75, &mut jpeg).expect("encodes");
            let mut bytes = if use_garbage { garbage } else { jpeg };
            bytes.truncate(cut.max(1));
            for (at, v) in flips {
                if let Some(b) = bytes.get_mut(at) {
                    *b = v;
                }
            }
            let mut out = vec![0u8; g.byte_len().expect("geometry")];
            let _ = decode_into(&bytes, &g, &mut out);
        }
    }
}
