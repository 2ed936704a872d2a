//! What crosses the link between hosts: one Zenoh message per sample, a small versioned header
//! and the sample in bincode 2.0.1's fixed-width little-endian encoding (so two hosts of
//! different endianness agree), a frame's pixels appended as they are.
//!
//! ```text
//! magic "uvsw" | version u8 | kind u8 | sample (bincode) | pixels (frames only)
//! ```
//!
//! Decoding never trusts the bytes: a short, foreign or newer message, a sample that does not
//! decode, or pixels that do not match the frame header are each a [`WireError`].

use bincode::{Decode, Encode};
use uvs_msg::FrameHeader;

/// The first bytes of every message.
pub const MAGIC: [u8; 4] = *b"uvsw";
/// The version of this format.
pub const VERSION: u8 = 1;
/// Bytes before the sample: magic, version, kind.
pub const PREFIX_LEN: usize = 6;

/// What a message carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// One fixed-size sample (`Truth`, `Control`, `Ready`, `Features`, …).
    Sample = 1,
    /// A frame: its [`FrameHeader`], then its pixels.
    Frame = 2,
    /// A clock probe of the offset exchange ([`crate::clock`]).
    Clock = 3,
    /// A frame as JPEG: its [`FrameHeader`], then the JPEG.
    JpegFrame = 4,
}

/// The kind byte of a message, if it has a uvs prefix of this version.
pub fn kind_of(msg: &[u8]) -> Option<u8> {
    (msg.len() >= PREFIX_LEN && msg[..4] == MAGIC && msg[4] == VERSION).then(|| msg[5])
}

/// Encodes a frame as its header and a JPEG of its pixels.
pub fn encode_jpeg_frame(header: &FrameHeader, jpeg: &[u8], out: &mut Vec<u8>) {
    encode(Kind::JpegFrame, header, out);
    out.extend_from_slice(jpeg);
}

/// Decodes a JPEG frame: its header and the JPEG (borrowed from `msg`; decoding it is the
/// caller's, into its frame buffer).
pub fn decode_jpeg_frame(msg: &[u8]) -> Result<(FrameHeader, &[u8]), WireError> {
    let body = body(msg, Kind::JpegFrame)?;
    let (header, used): (FrameHeader, usize) =
        bincode::decode_from_slice(body, config()).map_err(|e| WireError::Sample(e.to_string()))?;
    Ok((header, &body[used..]))
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Fewer bytes than the prefix.
    #[error("message of {0} bytes is shorter than its {PREFIX_LEN}-byte prefix")]
    Short(usize),
    /// Not a uvs message.
    #[error("not a uvs message (magic {0:02x?})")]
    Magic([u8; 4]),
    /// A version this build does not read.
    #[error("wire version {0}, this build reads {VERSION}")]
    Version(u8),
    /// Another kind than the topic carries.
    #[error("a message of kind {found} where kind {expected:?} was expected")]
    Kind {
        /// The kind the topic carries.
        expected: Kind,
        /// The kind byte found.
        found: u8,
    },
    /// The sample did not decode.
    #[error("sample does not decode: {0}")]
    Sample(String),
    /// A frame's JPEG did not decode into it.
    #[error("frame's JPEG: {0}")]
    Jpeg(String),
    /// Bytes left after a sample.
    #[error("{0} bytes after the sample")]
    Trailing(usize),
    /// A frame's pixels do not match its header.
    #[error(
        "frame of {width}×{height}, stride {stride}: {found} bytes of pixels where {expected} were expected"
    )]
    Pixels {
        /// Pixels per row.
        width: u32,
        /// Rows.
        height: u32,
        /// Bytes per row.
        stride: u32,
        /// Bytes the header implies.
        expected: usize,
        /// Bytes the message has.
        found: usize,
    },
}

fn config() -> impl bincode::config::Config {
    uvs_msg::layout::config()
}

fn put_prefix(kind: Kind, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(kind as u8);
}

fn body(msg: &[u8], kind: Kind) -> Result<&[u8], WireError> {
    if msg.len() < PREFIX_LEN {
        return Err(WireError::Short(msg.len()));
    }
    let magic = [msg[0], msg[1], msg[2], msg[3]];
    if magic != MAGIC {
        return Err(WireError::Magic(magic));
    }
    if msg[4] != VERSION {
        return Err(WireError::Version(msg[4]));
    }
    if msg[5] != kind as u8 {
        return Err(WireError::Kind {
            expected: kind,
            found: msg[5],
        });
    }
    Ok(&msg[PREFIX_LEN..])
}

/// Encodes one sample of `kind` into `out` (cleared first; its capacity is reused).
pub fn encode<T: Encode>(kind: Kind, sample: &T, out: &mut Vec<u8>) {
    put_prefix(kind, out);
    // Writing into a Vec cannot fail; a sample type whose encoding fails is a bug here.
    bincode::encode_into_std_write(sample, out, config()).expect("a sample always encodes");
}

/// Decodes one sample of `kind`; every byte must belong to it.
pub fn decode<T: Decode<()>>(kind: Kind, msg: &[u8]) -> Result<T, WireError> {
    let body = body(msg, kind)?;
    let (sample, used) =
        bincode::decode_from_slice(body, config()).map_err(|e| WireError::Sample(e.to_string()))?;
    match body.len() - used {
        0 => Ok(sample),
        n => Err(WireError::Trailing(n)),
    }
}

/// The bytes of pixels a frame header implies (`stride × height`; 0 for "no frame yet").
pub fn pixel_bytes(h: &FrameHeader) -> usize {
    if h.valid == 0 {
        0
    } else {
        h.stride as usize * h.height as usize
    }
}

/// Encodes a frame: its header, then its pixels as they are.
pub fn encode_frame(header: &FrameHeader, pixels: &[u8], out: &mut Vec<u8>) {
    encode(Kind::Frame, header, out);
    out.extend_from_slice(pixels);
}

/// Decodes a frame: its header and its pixels (borrowed from `msg`), which must be exactly as
/// many bytes as the header implies.
pub fn decode_frame(msg: &[u8]) -> Result<(FrameHeader, &[u8]), WireError> {
    let body = body(msg, Kind::Frame)?;
    let (header, used): (FrameHeader, usize) =
        bincode::decode_from_slice(body, config()).map_err(|e| WireError::Sample(e.to_string()))?;
    let pixels = &body[used..];
    let expected = pixel_bytes(&header);
    if pixels.len() != expected {
        return Err(WireError::Pixels {
            width: header.width,
            height: header.height,
            stride: header.stride,
            expected,
            found: pixels.len(),
        });
    }
    Ok((header, pixels))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use uvs_msg::{Header, StageId, Truth};

    fn truth(tick: u64) -> Truth {
        let mut h = Header::new(tick);
        h.tick_ns = tick.wrapping_add(1_000);
        h.push_hop(StageId::Odometry, 5, 6);
        Truth::new(h, 3, [1.5, -2.0], 0.25, [300.0, 400.0])
    }

    #[test]
    fn a_sample_crosses_unchanged_and_its_size_is_fixed() {
        let mut buf = Vec::new();
        encode(Kind::Sample, &truth(7), &mut buf);
        let len = buf.len();
        assert_eq!(decode::<Truth>(Kind::Sample, &buf), Ok(truth(7)));
        encode(Kind::Sample, &truth(u64::MAX), &mut buf);
        assert_eq!(
            buf.len(),
            len,
            "fixed-width integers: one size for every value"
        );
    }

    #[test]
    fn a_frame_crosses_with_its_pixels_and_a_mismatch_is_refused() {
        let header = FrameHeader {
            header: Header::new(4),
            run: 1,
            width: 3,
            height: 2,
            stride: 9,
            format: uvs_msg::pixel_format::RGB8,
            valid: 1,
            reserved: 0,
        };
        let pixels: Vec<u8> = (0..18).collect();
        let mut buf = Vec::new();
        encode_frame(&header, &pixels, &mut buf);
        let (h, p) = decode_frame(&buf).expect("decodes");
        assert_eq!((h, p), (header, &pixels[..]));
        buf.pop();
        assert!(matches!(
            decode_frame(&buf),
            Err(WireError::Pixels {
                expected: 18,
                found: 17,
                ..
            })
        ));
    }

    #[test]
    fn foreign_and_mismatched_messages_are_refused() {
        let mut buf = Vec::new();
        encode(Kind::Sample, &truth(1), &mut buf);
        assert_eq!(
            decode::<Truth>(Kind::Sample, &buf[..3]),
            Err(WireError::Short(3))
        );
        assert!(matches!(
            decode::<Truth>(Kind::Frame, &buf),
            Err(WireError::Kind { found: 1, .. })
        ));
        let mut newer = buf.clone();
        newer[4] = VERSION + 1;
        assert_eq!(
            decode::<Truth>(Kind::Sample, &newer),
            Err(WireError::Version(VERSION + 1))
        );
        let mut longer = buf.clone();
        longer.push(0);
        assert_eq!(
            decode::<Truth>(Kind::Sample, &longer),
            Err(WireError::Trailing(1))
        );
        assert!(matches!(
            decode::<Truth>(Kind::Sample, &buf[..buf.len() - 1]),
            Err(WireError::Sample(_))
        ));
    }

    proptest! {
        #[test]
        fn any_bytes_decode_to_a_sample_or_an_error_never_a_panic(
            bytes in prop::collection::vec(any::<u8>(), 0..600),
            keep_prefix in any::<bool>(),
        ) {
            let mut msg = bytes;
            if keep_prefix && msg.len() >= PREFIX_LEN {
                msg[..4].copy_from_slice(&MAGIC);
                msg[4] = VERSION;
                msg[5] = Kind::Frame as u8;
            }
            let _ = decode::<Truth>(Kind::Sample, &msg);
            if let Ok((h, p)) = decode_frame(&msg) {
                prop_assert_eq!(p.len(), pixel_bytes(&h));
            }
        }

        #[test]
        fn every_truth_round_trips(tick in any::<u64>(), x in any::<f64>(), run in any::<u64>()) {
            let mut t = truth(tick);
            t.robot[0] = x;
            t.run = run;
            let mut buf = Vec::new();
            encode(Kind::Sample, &t, &mut buf);
            let back: Truth = decode(Kind::Sample, &buf).expect("decodes");
            prop_assert_eq!(back.robot[0].to_bits(), x.to_bits());
            prop_assert_eq!((back.header, back.run), (t.header, t.run));
        }
    }
}
