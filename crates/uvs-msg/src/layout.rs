//! The samples as bytes outside shared memory: on the link between hosts and in recordings.
//!
//! Every sample type that leaves shared memory is a [`Layout`]: its iceoryx2 type name and the
//! version of its field layout, bumped whenever a field is added, removed, reordered or retyped.
//! A reader that meets another version than its own refuses the bytes by name and version
//! instead of decoding garbage. The encoding is bincode 2.0.1's fixed-width little-endian
//! ([`config`]): every field at its own width, so two hosts of different endianness agree and a
//! sample's size does not depend on its values.

use crate::{
    ClockOffset, CommandMsg, EstimateMsg, EstimatorInput, Features, FrameHeader, Odometry,
    RobotTwist, Truth,
};

/// The bincode configuration of every sample outside shared memory: standard, little-endian,
/// fixed-width integers.
pub fn config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
}

/// The kinds of sample that leave shared memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SampleType {
    /// [`Truth`].
    Truth,
    /// [`Odometry`].
    Odometry,
    /// A frame: its [`FrameHeader`], then its pixels.
    Frame,
    /// [`Features`].
    Features,
    /// [`EstimateMsg`].
    Estimate,
    /// [`CommandMsg`].
    Command,
    /// [`RobotTwist`].
    RobotTwist,
    /// [`EstimatorInput`].
    EstimatorInput,
    /// [`ClockOffset`].
    ClockOffset,
}

impl SampleType {
    /// Every kind.
    pub const ALL: [SampleType; 9] = [
        SampleType::Truth,
        SampleType::Odometry,
        SampleType::Frame,
        SampleType::Features,
        SampleType::Estimate,
        SampleType::Command,
        SampleType::RobotTwist,
        SampleType::EstimatorInput,
        SampleType::ClockOffset,
    ];

    /// The iceoryx2 type name (a frame: its user header's).
    pub fn type_name(self) -> &'static str {
        match self {
            SampleType::Truth => Truth::TYPE_NAME,
            SampleType::Odometry => Odometry::TYPE_NAME,
            SampleType::Frame => FrameHeader::TYPE_NAME,
            SampleType::Features => Features::TYPE_NAME,
            SampleType::Estimate => EstimateMsg::TYPE_NAME,
            SampleType::Command => CommandMsg::TYPE_NAME,
            SampleType::RobotTwist => RobotTwist::TYPE_NAME,
            SampleType::EstimatorInput => EstimatorInput::TYPE_NAME,
            SampleType::ClockOffset => ClockOffset::TYPE_NAME,
        }
    }

    /// The version of its layout that this build writes and reads.
    pub fn version(self) -> u32 {
        match self {
            SampleType::Truth => Truth::VERSION,
            SampleType::Odometry => Odometry::VERSION,
            SampleType::Frame => FrameHeader::VERSION,
            SampleType::Features => Features::VERSION,
            SampleType::Estimate => EstimateMsg::VERSION,
            SampleType::Command => CommandMsg::VERSION,
            SampleType::RobotTwist => RobotTwist::VERSION,
            SampleType::EstimatorInput => EstimatorInput::VERSION,
            SampleType::ClockOffset => ClockOffset::VERSION,
        }
    }

    /// The kind of an iceoryx2 type name.
    pub fn from_type_name(name: &str) -> Option<SampleType> {
        Self::ALL.into_iter().find(|t| t.type_name() == name)
    }
}

/// A sample type with a versioned layout (see the [module](self)).
pub trait Layout: bincode::Encode + bincode::Decode<()> + Copy {
    /// Its iceoryx2 type name (the `#[type_name]` of its derive).
    const TYPE_NAME: &'static str;
    /// The version of its field layout.
    const VERSION: u32;
    /// Its kind.
    const SAMPLE: SampleType;
}

macro_rules! layouts {
    ($($t:ty => $name:literal, $version:literal, $kind:ident;)*) => {$(
        impl Layout for $t {
            const TYPE_NAME: &'static str = $name;
            const VERSION: u32 = $version;
            const SAMPLE: SampleType = SampleType::$kind;
        }
    )*};
}

layouts! {
    Truth => "uvs::Truth", 1, Truth;
    Odometry => "uvs::Odometry", 1, Odometry;
    FrameHeader => "uvs::FrameHeader", 1, Frame;
    Features => "uvs::Features", 1, Features;
    EstimateMsg => "uvs::Estimate", 1, Estimate;
    CommandMsg => "uvs::Command", 1, Command;
    RobotTwist => "uvs::RobotTwist", 1, RobotTwist;
    EstimatorInput => "uvs::EstimatorInput", 1, EstimatorInput;
    ClockOffset => "uvs::ClockOffset", 1, ClockOffset;
}

/// Why bytes did not decode into a sample.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The bytes are not a sample of the type.
    #[error("{type_name} does not decode: {detail}")]
    Invalid {
        /// The type.
        type_name: &'static str,
        /// bincode's reason.
        detail: String,
    },
    /// Bytes left after the sample.
    #[error("{found} bytes after a {type_name}")]
    Trailing {
        /// The type.
        type_name: &'static str,
        /// Bytes left.
        found: usize,
    },
}

/// Appends the encoding of `sample` to `out`.
pub fn encode_into<T: Layout>(sample: &T, out: &mut Vec<u8>) {
    // Writing into a Vec cannot fail; a sample type whose encoding fails is a bug here.
    bincode::encode_into_std_write(sample, out, config()).expect("a sample always encodes");
}

/// Decodes a sample from the front of `bytes`; returns it and the bytes after it.
pub fn decode_prefix<T: Layout>(bytes: &[u8]) -> Result<(T, &[u8]), DecodeError> {
    let (sample, used) =
        bincode::decode_from_slice(bytes, config()).map_err(|e| DecodeError::Invalid {
            type_name: T::TYPE_NAME,
            detail: e.to_string(),
        })?;
    Ok((sample, &bytes[used..]))
}

/// Decodes a sample that is every byte of `bytes`.
pub fn decode<T: Layout>(bytes: &[u8]) -> Result<T, DecodeError> {
    match decode_prefix::<T>(bytes)? {
        (sample, []) => Ok(sample),
        (_, rest) => Err(DecodeError::Trailing {
            type_name: T::TYPE_NAME,
            found: rest.len(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Header, StageId};

    /// The `#[type_name]` of each struct in this crate's source, by struct name.
    fn declared_type_names() -> Vec<(String, String)> {
        let src = include_str!("lib.rs");
        let mut out = Vec::new();
        let mut pending = None;
        for line in src.lines() {
            let line = line.trim();
            if let Some(rest) = line.strip_prefix("#[type_name(\"") {
                pending = rest.strip_suffix("\")]").map(str::to_owned);
            } else if let Some(rest) = line.strip_prefix("pub struct ")
                && let Some(name) = pending.take()
            {
                let ident = rest.split([' ', '{', '<']).next().unwrap_or("").to_owned();
                out.push((ident, name));
            }
        }
        out
    }

    #[test]
    fn each_layouts_name_is_its_iceoryx2_type_name() {
        let declared = declared_type_names();
        let of = |ident: &str| {
            declared
                .iter()
                .find(|(i, _)| i == ident)
                .map(|(_, n)| n.as_str())
        };
        assert_eq!(of("Truth"), Some(Truth::TYPE_NAME));
        assert_eq!(of("Odometry"), Some(Odometry::TYPE_NAME));
        assert_eq!(of("FrameHeader"), Some(FrameHeader::TYPE_NAME));
        assert_eq!(of("Features"), Some(Features::TYPE_NAME));
        assert_eq!(of("EstimateMsg"), Some(EstimateMsg::TYPE_NAME));
        assert_eq!(of("CommandMsg"), Some(CommandMsg::TYPE_NAME));
        assert_eq!(of("RobotTwist"), Some(RobotTwist::TYPE_NAME));
        assert_eq!(of("EstimatorInput"), Some(EstimatorInput::TYPE_NAME));
        assert_eq!(of("ClockOffset"), Some(ClockOffset::TYPE_NAME));
        for t in SampleType::ALL {
            assert_eq!(SampleType::from_type_name(t.type_name()), Some(t));
        }
    }

    #[test]
    fn samples_round_trip_at_a_fixed_size() {
        let mut h = Header::new(7);
        h.frame_seq = 5;
        h.push_hop(StageId::Odometry, 11, 12);
        let a = Odometry {
            header: h,
            run: 3,
            position: [1.5, -2.25],
        };
        let b = Odometry {
            header: Header::new(u64::MAX - 1),
            run: u64::MAX,
            position: [f64::MAX, f64::MIN_POSITIVE],
        };
        let (mut ea, mut eb) = (Vec::new(), Vec::new());
        encode_into(&a, &mut ea);
        encode_into(&b, &mut eb);
        assert_eq!(
            ea.len(),
            eb.len(),
            "fixed-width: size independent of values"
        );
        assert_eq!(decode::<Odometry>(&ea), Ok(a));
        ea.push(0);
        assert_eq!(
            decode::<Odometry>(&ea),
            Err(DecodeError::Trailing {
                type_name: "uvs::Odometry",
                found: 1
            })
        );
        assert!(matches!(
            decode::<Odometry>(&eb[..eb.len() - 1]),
            Err(DecodeError::Invalid { .. })
        ));
    }
}
