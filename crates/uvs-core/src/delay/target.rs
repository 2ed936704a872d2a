//! The target predictor: the target is seen in the same delayed frame as the robot, so its
//! current image position (and its motion over the next tick, the controller's feed-forward) is
//! predicted with a polynomial in time fitted to its newest observations. At a high frame rate
//! each point of the fit is the mean of `spacing` frames, so that a window of at most
//! [`MAX_WINDOW`] points spans the same time at any rate (and its noise averages out).

use crate::polyfit::{MAX_WINDOW, PolyDesign, PolyFit};
use nalgebra::SVector;
use serde::{Deserialize, Serialize};

/// How the target's current image position is predicted from delayed frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetModel {
    /// The target is taken where it was last seen; no feed-forward.
    None,
    /// A straight-line fit over the window, extrapolated.
    ConstantVelocity,
    /// A quadratic fit over the window, extrapolated (follows curved paths).
    ConstantAcceleration,
}

impl TargetModel {
    pub(crate) fn degree(self) -> usize {
        match self {
            TargetModel::None => 0,
            TargetModel::ConstantVelocity => 1,
            TargetModel::ConstantAcceleration => 2,
        }
    }
}

/// Settings of the target predictor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetConfig {
    /// The motion model.
    pub model: TargetModel,
    /// How many of the newest points (each the mean of `spacing` frames) the model is fitted
    /// to.
    pub window: usize,
    /// Frames averaged into one point of the window (default 1: each frame is a point).
    #[serde(default = "one")]
    pub spacing: usize,
}

fn one() -> usize {
    1
}

impl Default for TargetConfig {
    fn default() -> Self {
        Self {
            model: TargetModel::ConstantVelocity,
            window: 4,
            spacing: 1,
        }
    }
}

/// Fits the target's image track with a polynomial in time and extrapolates it.
#[derive(Debug, Clone)]
pub struct TargetPredictor<const M: usize> {
    config: TargetConfig,
    /// The window's points: the mean frame number and the mean image position of each.
    times: [f64; MAX_WINDOW],
    points: [SVector<f64, M>; MAX_WINDOW],
    len: usize,
    /// The frames of the point being gathered: the sums of their numbers and positions, and
    /// how many.
    gathering: (f64, SVector<f64, M>, usize),
    /// The newest frame seen.
    latest: Option<(u64, SVector<f64, M>)>,
    fits: Option<[PolyFit; M]>,
    /// The design of the last fit and the point offsets it was made for: points usually come
    /// evenly spaced, so the design is reused.
    design: Option<([f64; MAX_WINDOW], usize, PolyDesign)>,
}

impl<const M: usize> TargetPredictor<M> {
    /// A predictor with the given model and window.
    pub fn new(config: TargetConfig) -> Self {
        Self {
            config,
            times: [0.0; MAX_WINDOW],
            points: [SVector::zeros(); MAX_WINDOW],
            len: 0,
            gathering: (0.0, SVector::zeros(), 0),
            latest: None,
            fits: None,
            design: None,
        }
    }

    /// Adds an observation of the target in frame `seq`.
    pub fn observe(&mut self, seq: u64, g: SVector<f64, M>) {
        self.latest = Some((seq, g));
        let spacing = self.config.spacing.max(1);
        let (times, sum, n) = &mut self.gathering;
        *times += seq as f64;
        *sum += g;
        *n += 1;
        if *n == spacing {
            let (t, p) = (*times / spacing as f64, *sum / spacing as f64);
            self.gathering = (0.0, SVector::zeros(), 0);
            self.push(t, p);
        }
    }

    /// Adds a point at time `t` (ticks) to the window and fits the model again.
    fn push(&mut self, t: f64, g: SVector<f64, M>) {
        let w = self.config.window.clamp(1, MAX_WINDOW);
        if self.len == w {
            self.times.copy_within(1..w, 0);
            self.points.copy_within(1..w, 0);
            self.len -= 1;
        }
        self.times[self.len] = t;
        self.points[self.len] = g;
        self.len += 1;
        self.fits = None;
        if self.config.model != TargetModel::None && self.len >= 2 {
            let newest = self.times[self.len - 1];
            let mut key = [0.0; MAX_WINDOW];
            let mut xs = [0.0; MAX_WINDOW];
            for i in 0..self.len {
                key[i] = newest - self.times[i];
                xs[i] = -key[i];
            }
            let cached = matches!(&self.design, Some((k, l, _)) if *k == key && *l == self.len);
            if !cached {
                self.design = PolyDesign::new(
                    &xs[..self.len],
                    &[1.0; MAX_WINDOW][..self.len],
                    self.config.model.degree(),
                    0.5,
                )
                .ok()
                .map(|d| (key, self.len, d));
            }
            if let Some((_, _, design)) = &self.design {
                let fits = std::array::from_fn(|m| {
                    let mut ys = [0.0; MAX_WINDOW];
                    for (y, p) in ys.iter_mut().zip(&self.points[..self.len]) {
                        *y = p[m];
                    }
                    design.fit(&ys[..self.len])
                });
                if fits.iter().all(PolyFit::is_finite) {
                    self.fits = Some(fits);
                }
            }
        }
    }

    /// The newest observation, if any.
    pub fn newest(&self) -> Option<(u64, SVector<f64, M>)> {
        self.latest
    }

    /// Predicted position at tick `at` and motion over the tick after it.
    pub fn predict(&self, at: u64) -> Option<(SVector<f64, M>, SVector<f64, M>)> {
        let (_, g) = self.newest()?;
        match &self.fits {
            None => Some((g, SVector::zeros())),
            Some(fits) => {
                let t = at as f64 - self.times[self.len - 1];
                let pos = SVector::from_fn(|m, _| fits[m].eval(t));
                let next = SVector::from_fn(|m, _| fits[m].eval(t + 1.0));
                Some((pos, next - pos))
            }
        }
    }
}
