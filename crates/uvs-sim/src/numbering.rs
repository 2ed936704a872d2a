//! How a simulated camera numbers its frames: honestly, or in one of the ways that make the
//! numbers useless to the estimator (`camera.sequence`), so that estimating frame ages
//! (`compensation.alignment = "estimated"`) is tested against a camera that really gives no
//! usable stamp.

use serde::{Deserialize, Serialize};

/// A camera's frame numbering (`camera.sequence`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameNumbering {
    /// Frame k is numbered k, the tick of the robot pose it shows (the default).
    #[default]
    Counted,
    /// Every frame is numbered 0.
    Constant,
    /// Each frame gets a number drawn from the run's seed: neither ordered nor unique.
    Scrambled,
}

impl FrameNumbering {
    /// True for the default, so configs that do not set it serialise as before.
    pub fn is_counted(&self) -> bool {
        *self == FrameNumbering::Counted
    }

    /// The number of the frame of tick `tick` in the run of seed `seed` (below 2⁶³, so never
    /// the buses' "no frame" marker).
    pub fn number(self, tick: u64, seed: u64) -> u64 {
        match self {
            FrameNumbering::Counted => tick,
            FrameNumbering::Constant => 0,
            FrameNumbering::Scrambled => mix(tick ^ mix(seed.wrapping_add(0x5851_f42d))) >> 1,
        }
    }
}

/// SplitMix64's finaliser: a bijection of u64 that scatters neighbouring inputs.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counted_is_the_tick_and_the_others_carry_no_order() {
        let seq =
            |n: FrameNumbering, seed| (0..200u64).map(|k| n.number(k, seed)).collect::<Vec<_>>();
        assert_eq!(
            seq(FrameNumbering::Counted, 3),
            (0..200).collect::<Vec<_>>()
        );
        assert!(seq(FrameNumbering::Constant, 3).iter().all(|&s| s == 0));
        let s = seq(FrameNumbering::Scrambled, 3);
        let rising = s.windows(2).filter(|w| w[1] > w[0]).count();
        assert!((60..140).contains(&rising), "{rising} of 199 steps rise");
        assert!(s.iter().all(|&x| x < 1 << 63));
        assert_eq!(
            s,
            seq(FrameNumbering::Scrambled, 3),
            "same seed, same numbers"
        );
        assert_ne!(s, seq(FrameNumbering::Scrambled, 4));
    }
}
