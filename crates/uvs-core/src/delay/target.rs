//! The target predictor: the target is seen in the same delayed frame as the robot, so its
//! current image position (and its motion over the next tick, the controller's feed-forward) is
//! predicted with a polynomial in time fitted to its newest observations.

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
    /// How many of the newest target observations the model is fitted to.
    pub window: usize,
}

impl Default for TargetConfig {
    fn default() -> Self {
        Self {
            model: TargetModel::ConstantVelocity,
            window: 4,
        }
    }
}

/// Fits the target's image track with a polynomial in time and extrapolates it.
#[derive(Debug, Clone)]
pub struct TargetPredictor<const M: usize> {
    config: TargetConfig,
    seqs: [u64; MAX_WINDOW],
    points: [SVector<f64, M>; MAX_WINDOW],
    len: usize,
    fits: Option<[PolyFit; M]>,
    /// The design of the last fit and the frame offsets it was made for: frames usually arrive
    /// evenly spaced, so the design is reused.
    design: Option<([u64; MAX_WINDOW], usize, PolyDesign)>,
}

impl<const M: usize> TargetPredictor<M> {
    /// A predictor with the given model and window.
    pub fn new(config: TargetConfig) -> Self {
        Self {
            config,
            seqs: [0; MAX_WINDOW],
            points: [SVector::zeros(); MAX_WINDOW],
            len: 0,
            fits: None,
            design: None,
        }
    }

    /// Adds an observation of the target in frame `seq`.
    pub fn observe(&mut self, seq: u64, g: SVector<f64, M>) {
        let w = self.config.window.clamp(1, MAX_WINDOW);
        if self.len == w {
            self.seqs.copy_within(1..w, 0);
            self.points.copy_within(1..w, 0);
            self.len -= 1;
        }
        self.seqs[self.len] = seq;
        self.points[self.len] = g;
        self.len += 1;
        self.fits = None;
        if self.config.model != TargetModel::None && self.len >= 2 {
            let newest = self.seqs[self.len - 1];
            let mut key = [0u64; MAX_WINDOW];
            let mut xs = [0.0; MAX_WINDOW];
            for i in 0..self.len {
                key[i] = newest - self.seqs[i];
                xs[i] = -(key[i] as f64);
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
        self.len
            .checked_sub(1)
            .map(|i| (self.seqs[i], self.points[i]))
    }

    /// Predicted position at tick `at` and motion over the tick after it.
    pub fn predict(&self, at: u64) -> Option<(SVector<f64, M>, SVector<f64, M>)> {
        let (newest, g) = self.newest()?;
        match &self.fits {
            None => Some((g, SVector::zeros())),
            Some(fits) => {
                let t = at as f64 - newest as f64;
                let pos = SVector::from_fn(|m, _| fits[m].eval(t));
                let next = SVector::from_fn(|m, _| fits[m].eval(t + 1.0));
                Some((pos, next - pos))
            }
        }
    }
}
