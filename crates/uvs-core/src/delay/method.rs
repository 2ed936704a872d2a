//! The named methods and the switches of the compensation they are presets of: the paper's
//! three and this project's tracking.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
use thiserror::Error;

/// The parts of the compensation, each a switch: the paper's three and the tracking.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Compensation {
    /// Pair each image change with the odometry change of the same frames (step 1).
    pub align: bool,
    /// Fit Ĵ as a polynomial in p and extrapolate it to now (step 2).
    pub fit: bool,
    /// Predict the current robot and target image positions (step 3).
    pub precompensate: bool,
    /// Beyond the paper: the parts of `compensation.tracking` (a delayed-state filter of the
    /// robot's image, the target tracked in the plane by a bank of motion models).
    pub track: bool,
}

/// A named estimation method: a preset of [`Compensation`] switches, or the oracle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// No alignment, no fit, no pre-compensation: the paper's baseline.
    Traditional,
    /// Alignment only.
    Aligned,
    /// Alignment and pre-compensation with the newest Ĵ held constant (a Smith predictor).
    Smith,
    /// Alignment, fit and pre-compensation: the paper's method.
    Paper,
    /// Beyond the paper: alignment, the robot's image filtered at frame time and
    /// re-propagated with odometry, the target tracked in the plane by a bank of motion models
    /// ([`crate::delay::tracking`]).
    Tracking,
    /// True Jacobian and undelayed features: the lower bound. Reads ground truth.
    Oracle,
    /// `tracking` on undelayed frames (h = 0): the floor of any delay compensation with the
    /// estimated Jacobian.
    Undelayed,
}

impl Method {
    /// Every method, in report order.
    pub const ALL: [Method; 7] = [
        Method::Traditional,
        Method::Aligned,
        Method::Smith,
        Method::Paper,
        Method::Tracking,
        Method::Oracle,
        Method::Undelayed,
    ];

    /// The method's name as in configs and reports.
    pub fn name(self) -> &'static str {
        match self {
            Method::Traditional => "traditional",
            Method::Aligned => "aligned",
            Method::Smith => "smith",
            Method::Paper => "paper",
            Method::Tracking => "tracking",
            Method::Oracle => "oracle",
            Method::Undelayed => "undelayed",
        }
    }

    /// The switches of this preset (the oracle uses none of them).
    pub fn compensation(self) -> Compensation {
        let (align, fit, precompensate, track) = match self {
            Method::Traditional | Method::Oracle => (false, false, false, false),
            Method::Aligned => (true, false, false, false),
            Method::Smith => (true, false, true, false),
            Method::Paper => (true, true, true, false),
            Method::Tracking | Method::Undelayed => (true, false, true, true),
        };
        Compensation {
            align,
            fit,
            precompensate,
            track,
        }
    }

    /// True for the one method that reads ground truth.
    pub fn is_oracle(self) -> bool {
        self == Method::Oracle
    }

    /// True for the lower bounds that see every frame undelayed (h = 0): `oracle` and
    /// `undelayed`.
    pub fn sees_undelayed_frames(self) -> bool {
        matches!(self, Method::Oracle | Method::Undelayed)
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A method name that is not one of [`Method::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error(
    "unknown method {0:?}: allowed traditional, aligned, smith, paper, tracking, oracle, undelayed"
)]
pub struct UnknownMethod(pub String);

impl FromStr for Method {
    type Err = UnknownMethod;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownMethod(s.to_owned()))
    }
}
