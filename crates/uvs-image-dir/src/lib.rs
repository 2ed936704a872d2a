//! Frames as image files: a folder of PNG or JPEG frames, read in name order straight into
//! frame buffers of known geometry (the `images` camera source, recorded data), and frames
//! written as PNG (what `uvs sim --frames DIR` records).
//!
//! Files are never trusted: a file that is not a PNG or JPEG, is truncated, or is of another
//! size than the frame is an [`ImageError`], never a panic. Colour is converted to the frame's
//! format: a grey image into an rgb8 frame gives grey in every channel, a colour one into a
//! mono8 frame its luma (ITU-R BT.601 weights, as the JPEG decoder's), and alpha is dropped.

use std::path::{Path, PathBuf};
use thiserror::Error;
use uvs_core::image::{FrameGeometry, PixelFormat};

/// Why an image could not be listed, read, or written.
#[derive(Debug, Error)]
pub enum ImageError {
    /// The folder could not be listed.
    #[error("cannot list {dir}: {reason}")]
    List {
        /// The folder.
        dir: PathBuf,
        /// Why.
        reason: String,
    },
    /// The folder holds no `.png`, `.jpg` or `.jpeg` file.
    #[error("{0} holds no .png, .jpg or .jpeg file")]
    Empty(PathBuf),
    /// A file could not be read or written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A PNG file could not be decoded or encoded.
    #[error("{path}: not a valid PNG: {reason}")]
    Png {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A JPEG file could not be decoded.
    #[error("{path}: {source}")]
    Jpeg {
        /// The file.
        path: PathBuf,
        /// Why.
        source: uvs_jpeg::JpegError,
    },
    /// The image is not of the frame's size.
    #[error("{path}: {width}×{height}, the frames are {frame_width}×{frame_height}")]
    Size {
        /// The file.
        path: PathBuf,
        /// The image's width.
        width: u32,
        /// The image's height.
        height: u32,
        /// The frame's width.
        frame_width: u32,
        /// The frame's height.
        frame_height: u32,
    },
    /// The frame buffer does not hold exactly one frame of its geometry.
    #[error("frame buffer of {len} bytes for a {width}×{height} frame")]
    Buffer {
        /// The buffer's length.
        len: usize,
        /// The frame's width.
        width: u32,
        /// The frame's height.
        height: u32,
    },
}

/// What kind of image a file is, by its extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageKind {
    /// `.png`.
    Png,
    /// `.jpg` or `.jpeg`.
    Jpeg,
}

impl ImageKind {
    /// The kind of `path` by its extension (any case), if it is an image.
    pub fn of(path: &Path) -> Option<ImageKind> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "png" => Some(ImageKind::Png),
            "jpg" | "jpeg" => Some(ImageKind::Jpeg),
            _ => None,
        }
    }
}

/// A folder of frames: its PNG and JPEG files in name order (byte order of the file names, so
/// `000009.png` comes before `000010.png`). Other files are ignored.
#[derive(Debug, Clone)]
pub struct ImageDir {
    dir: PathBuf,
    files: Vec<PathBuf>,
    /// The file's bytes, reused from frame to frame.
    bytes: Vec<u8>,
    /// A decoded PNG before conversion, reused.
    decoded: Vec<u8>,
}

impl ImageDir {
    /// Lists `dir`.
    pub fn open(dir: &Path) -> Result<ImageDir, ImageError> {
        let list = |e: std::io::Error| ImageError::List {
            dir: dir.to_owned(),
            reason: e.to_string(),
        };
        let mut files = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(list)? {
            let path = entry.map_err(list)?.path();
            if path.is_file() && ImageKind::of(&path).is_some() {
                files.push(path);
            }
        }
        if files.is_empty() {
            return Err(ImageError::Empty(dir.to_owned()));
        }
        files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
        Ok(ImageDir {
            dir: dir.to_owned(),
            files,
            bytes: Vec::new(),
            decoded: Vec::new(),
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The number of frames.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Whether there are no frames (never, once opened).
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// The file of frame `i`.
    pub fn path(&self, i: usize) -> Option<&Path> {
        self.files.get(i).map(PathBuf::as_path)
    }

    /// Reads frame `i` (`None` past the last) into `out`, a buffer of exactly one frame of
    /// `geometry`.
    pub fn read_into(
        &mut self,
        i: usize,
        geometry: &FrameGeometry,
        out: &mut [u8],
    ) -> Option<Result<(), ImageError>> {
        let path = self.files.get(i)?;
        Some(read_file_into(
            path,
            geometry,
            out,
            &mut self.bytes,
            &mut self.decoded,
        ))
    }
}

fn check(geometry: &FrameGeometry, len: usize) -> Result<(), ImageError> {
    match geometry.byte_len() {
        Ok(n) if n == len => Ok(()),
        _ => Err(ImageError::Buffer {
            len,
            width: geometry.width,
            height: geometry.height,
        }),
    }
}

/// Reads the image file `path` into `out` (one frame of `geometry`), with `bytes` and `scratch`
/// as reusable buffers.
pub fn read_file_into(
    path: &Path,
    geometry: &FrameGeometry,
    out: &mut [u8],
    bytes: &mut Vec<u8>,
    scratch: &mut Vec<u8>,
) -> Result<(), ImageError> {
    use std::io::Read;
    check(geometry, out.len())?;
    let io = |e: std::io::Error| ImageError::Io {
        path: path.to_owned(),
        reason: e.to_string(),
    };
    bytes.clear();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(bytes))
        .map_err(io)?;
    match ImageKind::of(path) {
        Some(ImageKind::Jpeg) => {
            uvs_jpeg::decode_into(bytes, geometry, out).map_err(|source| match source {
                uvs_jpeg::JpegError::Geometry { width, height, .. } => ImageError::Size {
                    path: path.to_owned(),
                    width,
                    height,
                    frame_width: geometry.width,
                    frame_height: geometry.height,
                },
                source => ImageError::Jpeg {
                    path: path.to_owned(),
                    source,
                },
            })
        }
        _ => decode_png_into(bytes, geometry, out, scratch).map_err(|e| match e {
            PngFault::Size(width, height) => ImageError::Size {
                path: path.to_owned(),
                width,
                height,
                frame_width: geometry.width,
                frame_height: geometry.height,
            },
            PngFault::Invalid(reason) => ImageError::Png {
                path: path.to_owned(),
                reason,
            },
        }),
    }
}

enum PngFault {
    Size(u32, u32),
    Invalid(String),
}

/// Decodes a PNG of exactly `geometry`'s size into `out`, converting its colour.
fn decode_png_into(
    png_bytes: &[u8],
    geometry: &FrameGeometry,
    out: &mut [u8],
    scratch: &mut Vec<u8>,
) -> Result<(), PngFault> {
    let invalid = |e: png::DecodingError| PngFault::Invalid(e.to_string());
    // A frame, its alpha and 16-bit depth at most: no image claiming more is worth decoding.
    let limit = geometry.width as usize * geometry.height as usize * 8 + (1 << 16);
    let mut decoder = png::Decoder::new_with_limits(
        std::io::Cursor::new(png_bytes),
        png::Limits { bytes: limit },
    );
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().map_err(invalid)?;
    let (width, height) = {
        let info = reader.info();
        (info.width, info.height)
    };
    if (width, height) != (geometry.width, geometry.height) {
        return Err(PngFault::Size(width, height));
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| PngFault::Invalid("image too large".into()))?;
    scratch.resize(size, 0);
    let frame = reader.next_frame(scratch).map_err(invalid)?;
    let channels = match frame.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => {
            return Err(PngFault::Invalid("indexed colour left unexpanded".into()));
        }
    };
    let line = frame.line_size;
    let (w, stride) = (geometry.width as usize, geometry.stride as usize);
    for y in 0..geometry.height as usize {
        let src = &scratch[y * line..y * line + w * channels];
        let dst = &mut out[y * stride..];
        match (geometry.format, channels) {
            (PixelFormat::Mono8, 1 | 2) => {
                for (d, s) in dst.iter_mut().zip(src.chunks_exact(channels)) {
                    *d = s[0];
                }
            }
            (PixelFormat::Mono8, _) => {
                for (d, s) in dst.iter_mut().zip(src.chunks_exact(channels)) {
                    *d = luma(s[0], s[1], s[2]);
                }
            }
            (PixelFormat::Rgb8, 1 | 2) => {
                for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(channels)) {
                    d.fill(s[0]);
                }
            }
            (PixelFormat::Rgb8, _) => {
                for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(channels)) {
                    d.copy_from_slice(&s[..3]);
                }
            }
        }
    }
    Ok(())
}

/// BT.601 luma, rounded.
fn luma(r: u8, g: u8, b: u8) -> u8 {
    let y = 0.299 * r as f64 + 0.587 * g as f64 + 0.114 * b as f64;
    y.round().clamp(0.0, 255.0) as u8
}

/// Writes the frame `pixels` of `geometry` to `path` as a PNG (grey for mono8, RGB for rgb8;
/// fast compression: a 640×480 rgb8 frame of the rendered scene is written in a few ms).
pub fn write_png(path: &Path, geometry: &FrameGeometry, pixels: &[u8]) -> Result<(), ImageError> {
    check(geometry, pixels.len())?;
    let io = |e: std::io::Error| ImageError::Io {
        path: path.to_owned(),
        reason: e.to_string(),
    };
    let enc = |e: png::EncodingError| ImageError::Png {
        path: path.to_owned(),
        reason: e.to_string(),
    };
    let file = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    let mut encoder = png::Encoder::new(file, geometry.width, geometry.height);
    encoder.set_color(match geometry.format {
        PixelFormat::Mono8 => png::ColorType::Grayscale,
        PixelFormat::Rgb8 => png::ColorType::Rgb,
    });
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder.write_header().map_err(enc)?;
    let row = geometry.width as usize * geometry.format.channels();
    let mut stream = writer.stream_writer().map_err(enc)?;
    for y in 0..geometry.height as usize {
        let start = y * geometry.stride as usize;
        std::io::Write::write_all(&mut stream, &pixels[start..start + row]).map_err(io)?;
    }
    stream.finish().map_err(enc)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn geometry(width: u32, height: u32, format: PixelFormat) -> FrameGeometry {
        FrameGeometry::packed(width, height, format)
    }

    fn scratch_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("uvs-image-dir-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// A PNG written and read back is the frame, byte for byte, in either format.
        #[test]
        fn png_round_trips(w in 1u32..40, h in 1u32..30, rgb in any::<bool>(), seed in any::<u64>()) {
            let g = geometry(w, h, if rgb { PixelFormat::Rgb8 } else { PixelFormat::Mono8 });
            let n = g.byte_len().unwrap();
            let pixels: Vec<u8> = (0..n).map(|i| (seed.wrapping_mul(i as u64 + 1) >> 7) as u8).collect();
            let dir = scratch_dir(&format!("rt{w}x{h}{rgb}"));
            let path = dir.join("f.png");
            write_png(&path, &g, &pixels).unwrap();
            let mut back = vec![0u8; n];
            read_file_into(&path, &g, &mut back, &mut Vec::new(), &mut Vec::new()).unwrap();
            std::fs::remove_dir_all(&dir).unwrap();
            prop_assert_eq!(back, pixels);
        }

        /// Any bytes under a .png or .jpg name give an error or a frame, never a panic.
        #[test]
        fn garbage_files_are_errors(bytes in proptest::collection::vec(any::<u8>(), 0..600), jpg in any::<bool>()) {
            let g = geometry(8, 6, PixelFormat::Rgb8);
            let dir = scratch_dir(&format!("junk{jpg}{}", bytes.len()));
            let path = dir.join(if jpg { "x.jpg" } else { "x.png" });
            std::fs::write(&path, &bytes).unwrap();
            let mut out = vec![0u8; g.byte_len().unwrap()];
            let r = read_file_into(&path, &g, &mut out, &mut Vec::new(), &mut Vec::new());
            std::fs::remove_dir_all(&dir).unwrap();
            prop_assert!(r.is_err());
        }
    }

    #[test]
    fn a_folder_is_read_in_name_order_and_colour_is_converted() {
        let dir = scratch_dir("order");
        let rgb = geometry(4, 3, PixelFormat::Rgb8);
        let mono = geometry(4, 3, PixelFormat::Mono8);
        // Written out of order, with a file that is not an image.
        for (name, level) in [("000010.png", 10u8), ("000002.png", 2), ("000009.png", 9)] {
            write_png(&dir.join(name), &mono, &[level; 12]).unwrap();
        }
        std::fs::write(dir.join("notes.txt"), "not a frame").unwrap();
        let mut images = ImageDir::open(&dir).unwrap();
        assert_eq!(images.len(), 3);
        let mut out = vec![0u8; 36];
        let mut levels = Vec::new();
        for i in 0..3 {
            images.read_into(i, &rgb, &mut out).unwrap().unwrap();
            // Grey into rgb8: the same level in every channel.
            assert!(out.iter().all(|&v| v == out[0]));
            levels.push(out[0]);
        }
        assert_eq!(levels, [2, 9, 10]);
        assert!(images.read_into(3, &rgb, &mut out).is_none());
        // Colour into mono8: its luma.
        let colour = [200u8, 100, 50].repeat(12);
        write_png(&dir.join("000001.png"), &rgb, &colour).unwrap();
        let mut grey = vec![0u8; 12];
        let mut images = ImageDir::open(&dir).unwrap();
        images.read_into(0, &mono, &mut grey).unwrap().unwrap();
        assert_eq!(grey, vec![luma(200, 100, 50); 12]);
        assert_eq!(luma(200, 100, 50), 124);
        // Another size: named.
        let wide = geometry(5, 3, PixelFormat::Mono8);
        let mut out = vec![0u8; 15];
        let err = images.read_into(0, &wide, &mut out).unwrap().unwrap_err();
        assert!(
            matches!(
                err,
                ImageError::Size {
                    width: 4,
                    height: 3,
                    frame_width: 5,
                    ..
                }
            ),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_empty_folder_is_named() {
        let dir = scratch_dir("empty");
        assert!(matches!(ImageDir::open(&dir), Err(ImageError::Empty(_))));
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(matches!(ImageDir::open(&dir), Err(ImageError::List { .. })));
    }

    #[test]
    fn a_jpeg_file_is_decoded_into_the_frame() {
        let dir = scratch_dir("jpeg");
        let g = geometry(16, 8, PixelFormat::Rgb8);
        let pixels = vec![128u8; g.byte_len().unwrap()];
        let mut jpeg = Vec::new();
        uvs_jpeg::encode(&g, &pixels, 95, &mut jpeg).unwrap();
        std::fs::write(dir.join("a.JPG"), &jpeg).unwrap();
        let mut images = ImageDir::open(&dir).unwrap();
        let mut out = vec![0u8; pixels.len()];
        images.read_into(0, &g, &mut out).unwrap().unwrap();
        assert!(out.iter().all(|&v| v.abs_diff(128) <= 2));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
