//! Time-delay compensation around any base estimator (the paper's section 3).
//!
//! At tick k the newest frame is f_s with s = k − h. The [`DelayCompensator`] has three separate
//! switches ([`Compensation`]):
//!
//! 1. **align**: pair Δf_s = f_s − f_s' with Δp_s = p_s − p_s' from the odometry ring, looked up
//!    by the frame's own sequence numbers (the traditional method pairs it with p_k − p_{k−(s−s')});
//! 2. **fit**: keep the last r aligned estimates and fit every element j_mn as a polynomial of
//!    degree v in p_n (eq. 8–12, [`crate::polyfit`]), then evaluate it at the current p;
//! 3. **pre-compensate**: predict the robot's current image f̂_k = f_s + Σ_{i=s+1}^{k} Ĵ_i Δp_i
//!    (section 3, after eq. 12), and the target's current image with a [`TargetPredictor`].
//!
//! The named [`Method`]s are presets of those switches. `oracle` bypasses estimation: the host
//! hands it the true Jacobian and undelayed frames, as the lower bound.

use crate::estimator::{BaseEstimator, EstimatorSpec, JacobianEstimator, UpdateOutcome};
use crate::polyfit::{MAX_DEGREE, MAX_WINDOW, PolyDesign, PolyFit};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
use thiserror::Error;

/// The three parts of the paper's compensation, each a switch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Compensation {
    /// Pair each image change with the odometry change of the same frames (step 1).
    pub align: bool,
    /// Fit Ĵ as a polynomial in p and extrapolate it to now (step 2).
    pub fit: bool,
    /// Predict the current robot and target image positions (step 3).
    pub precompensate: bool,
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
    /// True Jacobian and undelayed features: the lower bound. Reads ground truth.
    Oracle,
}

impl Method {
    /// Every method, in report order.
    pub const ALL: [Method; 5] = [
        Method::Traditional,
        Method::Aligned,
        Method::Smith,
        Method::Paper,
        Method::Oracle,
    ];

    /// The method's name as in configs and reports.
    pub fn name(self) -> &'static str {
        match self {
            Method::Traditional => "traditional",
            Method::Aligned => "aligned",
            Method::Smith => "smith",
            Method::Paper => "paper",
            Method::Oracle => "oracle",
        }
    }

    /// The switches of this preset (the oracle uses none of them).
    pub fn compensation(self) -> Compensation {
        let (align, fit, precompensate) = match self {
            Method::Traditional | Method::Oracle => (false, false, false),
            Method::Aligned => (true, false, false),
            Method::Smith => (true, false, true),
            Method::Paper => (true, true, true),
        };
        Compensation {
            align,
            fit,
            precompensate,
        }
    }

    /// True for the one method that reads ground truth.
    pub fn is_oracle(self) -> bool {
        self == Method::Oracle
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A method name that is not one of [`Method::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown method {0:?}: allowed traditional, aligned, smith, paper, oracle")]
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
    fn degree(self) -> usize {
        match self {
            TargetModel::None => 0,
            TargetModel::ConstantVelocity => 1,
            TargetModel::ConstantAcceleration => 2,
        }
    }
}

/// Settings of the polynomial fit of Ĵ (paper eq. 9–12).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitConfig {
    /// Polynomial degree v (eq. 9).
    pub degree: usize,
    /// Number r of aligned estimates in the window (eq. 10).
    pub window: usize,
    /// Weights β_i = decay^age, newest age 0; 1 gives the paper's β_i = 1.
    pub weight_decay: f64,
    /// Below this spread of p_n in the window (mm) the fit of column n is a weighted mean.
    pub min_spread_mm: f64,
    /// Evaluate at most this many window half-spreads from the window's centre; beyond, hold.
    pub max_extrapolation: f64,
    /// Anchor the fit at the newest estimate: Ĵ(p) = Ĵ_newest + ĵ(p) − ĵ(p_newest), so the fit
    /// supplies only the change of J since the newest aligned estimate (ours; the paper
    /// evaluates ĵ(p) directly, `false`).
    #[serde(default)]
    pub anchored: bool,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            degree: 2,
            window: 6,
            weight_decay: 1.0,
            min_spread_mm: 5.0,
            max_extrapolation: 2.5,
            anchored: false,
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

/// Where the initial Ĵ comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum InitialJacobian<const M: usize, const N: usize> {
    /// N exploratory moves (the columns of the matrix, mm); Ĵ₀ = ΔF·ΔP⁻¹ from the frames and the
    /// odometry they align with.
    Explore(SMatrix<f64, N, N>),
    /// A given guess.
    Guess(SMatrix<f64, M, N>),
}

/// Everything a [`DelayCompensator`] is configured with.
#[derive(Debug, Clone, PartialEq)]
pub struct CompensatorConfig<const M: usize, const N: usize> {
    /// The named method.
    pub method: Method,
    /// Its switches (normally `method.compensation()`; may be set freely for experiments).
    pub compensation: Compensation,
    /// The base estimator.
    pub estimator: EstimatorSpec,
    /// The Jacobian fit.
    pub fit: FitConfig,
    /// The target predictor.
    pub target: TargetConfig,
    /// The initial Jacobian.
    pub init: InitialJacobian<M, N>,
    /// Updates with ‖Δp‖ below this (mm) are skipped.
    pub min_step_mm: f64,
    /// Largest frame delay, in ticks, that odometry is kept for.
    pub max_delay_ticks: usize,
}

/// Why a compensator cannot be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CompensatorError {
    /// The fit window or degree is out of range.
    #[error(
        "fit.degree = {degree} with fit.window = {window}: need 1 ≤ window ≤ {MAX_WINDOW} and degree < window, degree ≤ {MAX_DEGREE}"
    )]
    BadFit {
        /// Requested degree.
        degree: usize,
        /// Requested window.
        window: usize,
    },
    /// The target window is out of range for its model.
    #[error(
        "target.window = {0}: need 1 ≤ window ≤ {MAX_WINDOW} and more points than the model's degree"
    )]
    BadTargetWindow(usize),
    /// The exploratory moves do not span the motion space.
    #[error("init.moves must be {0} linearly independent moves")]
    SingularMoves(usize),
}

/// One frame's features, as the estimator receives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameFeatures<const M: usize> {
    /// Sequence number of the frame (the tick it was captured at).
    pub seq: u64,
    /// The robot's image features, if found.
    pub robot: Option<SVector<f64, M>>,
    /// The target's image features, if found.
    pub target: Option<SVector<f64, M>>,
}

/// One odometry reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryReading<const N: usize> {
    /// The tick it belongs to.
    pub seq: u64,
    /// The robot's measured position (mm).
    pub position: SVector<f64, N>,
}

/// What the controller should do this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase<const N: usize> {
    /// Make this exploratory move (mm) to initialise Ĵ.
    Explore(SVector<f64, N>),
    /// Hold still: waiting for the frames of the exploratory moves.
    Hold,
    /// Servo on the estimate.
    Servo,
}

/// The estimator's output at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate<const M: usize, const N: usize> {
    /// The tick.
    pub tick: u64,
    /// Sequence number of the newest frame used (`None` before the first one).
    pub frame_seq: Option<u64>,
    /// What the controller should do.
    pub phase: Phase<N>,
    /// Ĵ for the controller (extrapolated to p_k when fitting).
    pub jacobian: SMatrix<f64, M, N>,
    /// Newest aligned (or traditional) base estimate, before any fit.
    pub base_jacobian: SMatrix<f64, M, N>,
    /// The robot's image position for the controller (f̂_k, or the stale f_s).
    pub robot: SVector<f64, M>,
    /// The target's image position for the controller.
    pub target: SVector<f64, M>,
    /// Predicted target image motion over the next tick (feed-forward).
    pub target_motion: SVector<f64, M>,
}

/// A ring of the newest odometry readings, looked up by sequence number (never by time).
#[derive(Debug, Clone)]
pub struct OdometryRing<const N: usize> {
    slots: Vec<Option<OdometryReading<N>>>,
}

impl<const N: usize> OdometryRing<N> {
    /// A ring that keeps the newest `capacity` readings.
    pub fn new(capacity: usize) -> Self {
        Self {
            slots: vec![None; capacity.max(1)],
        }
    }

    /// Stores a reading, evicting the one `capacity` ticks older.
    pub fn push(&mut self, reading: OdometryReading<N>) {
        let n = self.slots.len() as u64;
        self.slots[(reading.seq % n) as usize] = Some(reading);
    }

    /// The reading of tick `seq`, if still kept.
    pub fn get(&self, seq: u64) -> Option<SVector<f64, N>> {
        let n = self.slots.len() as u64;
        self.slots[(seq % n) as usize]
            .filter(|r| r.seq == seq)
            .map(|r| r.position)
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

/// The last r aligned estimates and the polynomial fits of every element of Ĵ over them.
#[derive(Debug, Clone)]
pub struct JacobianFit<const M: usize, const N: usize> {
    config: FitConfig,
    positions: [SVector<f64, N>; MAX_WINDOW],
    jacobians: [SMatrix<f64, M, N>; MAX_WINDOW],
    len: usize,
    /// fits[n][m]: j_mn as a function of p_n.
    fits: Option<[[PolyFit; M]; N]>,
}

impl<const M: usize, const N: usize> JacobianFit<M, N> {
    /// An empty window.
    pub fn new(config: FitConfig) -> Self {
        Self {
            config,
            positions: [SVector::zeros(); MAX_WINDOW],
            jacobians: [SMatrix::zeros(); MAX_WINDOW],
            len: 0,
            fits: None,
        }
    }

    /// Number of estimates in the window.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when the window is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Empties the window.
    pub fn clear(&mut self) {
        self.len = 0;
        self.fits = None;
    }

    /// Adds the estimate Ĵ_i made at position p_i, dropping the oldest beyond r, and refits.
    pub fn push(&mut self, p: SVector<f64, N>, j: SMatrix<f64, M, N>) {
        let r = self.config.window.clamp(1, MAX_WINDOW);
        if self.len == r {
            self.positions.copy_within(1..r, 0);
            self.jacobians.copy_within(1..r, 0);
            self.len -= 1;
        }
        self.positions[self.len] = p;
        self.jacobians[self.len] = j;
        self.len += 1;
        self.refit();
    }

    fn refit(&mut self) {
        let len = self.len;
        let mut ws = [0.0; MAX_WINDOW];
        for (age, w) in ws[..len].iter_mut().rev().enumerate() {
            *w = self.config.weight_decay.powi(age as i32);
        }
        let mut fits = [[PolyFit::constant(0.0); M]; N];
        for (n, column) in fits.iter_mut().enumerate() {
            let mut xs = [0.0; MAX_WINDOW];
            for (x, p) in xs.iter_mut().zip(&self.positions[..len]) {
                *x = p[n];
            }
            let Ok(design) = PolyDesign::new(
                &xs[..len],
                &ws[..len],
                self.config.degree,
                self.config.min_spread_mm,
            ) else {
                self.fits = None;
                return;
            };
            for (m, fit) in column.iter_mut().enumerate() {
                let mut ys = [0.0; MAX_WINDOW];
                for (y, j) in ys.iter_mut().zip(&self.jacobians[..len]) {
                    *y = j[(m, n)];
                }
                *fit = design.fit(&ys[..len]);
            }
        }
        self.fits = fits
            .iter()
            .flatten()
            .all(PolyFit::is_finite)
            .then_some(fits);
    }

    /// Ĵ(p) from the fits (eq. 8), or `None` while the window is empty.
    pub fn eval(&self, p: &SVector<f64, N>) -> Option<SMatrix<f64, M, N>> {
        let fits = self.fits.as_ref()?;
        let limit = self.config.max_extrapolation;
        let at = |fit: &PolyFit, x: f64| fit.eval(fit.clamp_abscissa(x, limit));
        let newest = self.len.checked_sub(1)?;
        let (p_new, j_new) = (&self.positions[newest], &self.jacobians[newest]);
        let j = SMatrix::from_fn(|m, n| {
            let fit = &fits[n][m];
            if self.config.anchored {
                j_new[(m, n)] + at(fit, p[n]) - at(fit, p_new[n])
            } else {
                at(fit, p[n])
            }
        });
        crate::all_finite(&j).then_some(j)
    }
}

impl PolyFit {
    /// Clamps `x` to within `limit` half-spreads of the fit window's centre.
    pub fn clamp_abscissa(&self, x: f64, limit: f64) -> f64 {
        let (c, h) = self.centre_scale();
        x.clamp(c - limit * h, c + limit * h)
    }
}

/// State of the exploratory initialisation.
#[derive(Debug, Clone)]
enum Init<const M: usize, const N: usize> {
    /// Exploring since tick `start`; `frames[i]` holds the robot in frame start + i.
    Exploring {
        start: Option<u64>,
        frames: Vec<Option<SVector<f64, M>>>,
    },
    Done,
}

/// The paper's delay compensation wrapped around a base estimator (see the module docs).
#[derive(Debug, Clone)]
pub struct DelayCompensator<const M: usize, const N: usize> {
    config: CompensatorConfig<M, N>,
    base: BaseEstimator<M, N>,
    odometry: OdometryRing<N>,
    fit: JacobianFit<M, N>,
    target: TargetPredictor<M>,
    init: Init<M, N>,
    last_robot: Option<(u64, SVector<f64, M>)>,
    last_seq: Option<u64>,
    last_outcome: Option<UpdateOutcome>,
    /// The current plan of exploratory moves (columns, mm).
    moves: SMatrix<f64, N, N>,
}

impl<const M: usize, const N: usize> DelayCompensator<M, N> {
    /// Builds a compensator; validates the fit and target windows and the exploratory moves.
    pub fn new(config: CompensatorConfig<M, N>) -> Result<Self, CompensatorError> {
        let FitConfig { degree, window, .. } = config.fit;
        if window == 0 || window > MAX_WINDOW || degree >= window || degree > MAX_DEGREE {
            return Err(CompensatorError::BadFit { degree, window });
        }
        let tw = config.target.window;
        if tw == 0 || tw > MAX_WINDOW || (config.target.model.degree() >= tw) {
            return Err(CompensatorError::BadTargetWindow(tw));
        }
        let (j0, init) = match &config.init {
            InitialJacobian::Guess(j) => (*j, Init::Done),
            InitialJacobian::Explore(moves) => {
                let gram = moves.transpose() * moves;
                let spans = crate::control::min_symmetric_eigenvalue(&gram)
                    > 1e-9 * gram.norm().max(f64::MIN_POSITIVE);
                if !spans || !crate::all_finite(moves) {
                    return Err(CompensatorError::SingularMoves(N));
                }
                (
                    SMatrix::zeros(),
                    Init::Exploring {
                        start: None,
                        frames: vec![None; N + 1],
                    },
                )
            }
        };
        let init = if config.method.is_oracle() {
            Init::Done
        } else {
            init
        };
        Ok(Self {
            base: config.estimator.build(j0, config.min_step_mm),
            odometry: OdometryRing::new(config.max_delay_ticks + config.fit.window + N + 4),
            fit: JacobianFit::new(config.fit),
            target: TargetPredictor::new(config.target),
            init,
            last_robot: None,
            last_seq: None,
            last_outcome: None,
            moves: match &config.init {
                InitialJacobian::Explore(m) => *m,
                InitialJacobian::Guess(_) => SMatrix::zeros(),
            },
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &CompensatorConfig<M, N> {
        &self.config
    }

    /// The outcome of the newest base-estimator update, if any.
    pub fn last_outcome(&self) -> Option<UpdateOutcome> {
        self.last_outcome
    }

    /// One tick: takes the newest frame (if one arrived), the current odometry and, for the
    /// oracle only, the true Jacobian; returns the estimate for the controller.
    pub fn step(
        &mut self,
        frame: Option<&FrameFeatures<M>>,
        odometry: &OdometryReading<N>,
        true_jacobian: Option<&SMatrix<f64, M, N>>,
    ) -> Estimate<M, N> {
        self.step_frames(frame, odometry, true_jacobian)
    }

    /// One tick that takes every frame that arrived since the last one, oldest first (in real
    /// time several can arrive within a tick; each is one (Δf, Δp) pair for the base estimator
    /// and one observation of the target). Frames not newer than the last taken are ignored.
    pub fn step_frames<'a>(
        &mut self,
        frames: impl IntoIterator<Item = &'a FrameFeatures<M>>,
        odometry: &OdometryReading<N>,
        true_jacobian: Option<&SMatrix<f64, M, N>>,
    ) -> Estimate<M, N> {
        let k = odometry.seq;
        if crate::all_finite(&odometry.position) {
            self.odometry.push(*odometry);
        }
        if let Init::Exploring {
            start: start @ None,
            ..
        } = &mut self.init
        {
            *start = Some(k);
        }
        for frame in frames {
            if self.last_seq.is_none_or(|s| frame.seq > s) {
                self.ingest(frame, k);
                self.last_seq = Some(frame.seq);
            }
        }
        let phase = self.advance_init(k);
        self.estimate(k, phase, true_jacobian)
    }

    fn ingest(&mut self, frame: &FrameFeatures<M>, k: u64) {
        if let Some(g) = frame.target.filter(crate::all_finite) {
            self.target.observe(frame.seq, g);
        }
        let Some(f) = frame.robot.filter(crate::all_finite) else {
            return;
        };
        if let Init::Exploring {
            start: Some(start),
            frames,
        } = &mut self.init
            && let Some(slot) = frame
                .seq
                .checked_sub(*start)
                .and_then(|i| frames.get_mut(i as usize))
        {
            *slot = Some(f);
        }
        if let (Init::Done, Some((s_prev, f_prev))) = (&self.init, self.last_robot) {
            let gap = frame.seq - s_prev;
            let df = f - f_prev;
            let aligned = self
                .odometry
                .get(frame.seq)
                .zip(self.odometry.get(s_prev))
                .map(|(a, b)| (a - b, a));
            let dp = if self.config.compensation.align {
                aligned
            } else {
                k.checked_sub(gap)
                    .and_then(|old| self.odometry.get(k).zip(self.odometry.get(old)))
                    .map(|(a, b)| (a - b, a))
            };
            if let Some((dp, at)) = dp {
                let outcome = self.base.update(&df, &dp);
                self.last_outcome = Some(outcome);
                if outcome == UpdateOutcome::Applied && self.config.compensation.fit {
                    self.fit.push(at, *self.base.jacobian());
                }
            }
        }
        self.last_robot = Some((frame.seq, f));
    }

    fn advance_init(&mut self, k: u64) -> Phase<N> {
        if !matches!(self.config.init, InitialJacobian::Explore(_)) {
            return Phase::Servo;
        }
        let moves = self.moves;
        let Init::Exploring { start, frames } = &mut self.init else {
            return Phase::Servo;
        };
        let start = *start.get_or_insert(k);
        let i = k.saturating_sub(start) as usize;
        if i < N {
            return Phase::Explore(moves.column(i).into_owned());
        }
        if frames.iter().all(Option::is_some) {
            let mut df = SMatrix::<f64, M, N>::zeros();
            let mut dp = SMatrix::<f64, N, N>::zeros();
            let mut ok = true;
            for c in 0..N {
                let (a, b) = (start + c as u64, start + c as u64 + 1);
                match (
                    self.odometry.get(a),
                    self.odometry.get(b),
                    frames[c],
                    frames[c + 1],
                ) {
                    (Some(pa), Some(pb), Some(fa), Some(fb)) => {
                        dp.set_column(c, &(pb - pa));
                        df.set_column(c, &(fb - fa));
                    }
                    _ => ok = false,
                }
            }
            // The moves actually made (a unicycle, say, cannot move sideways) must span the
            // motion space well, or Ĵ₀ would be noise: σ_min/σ_max of ΔP at least 1/10.
            let gram = dp.transpose() * dp;
            let lo = crate::control::min_symmetric_eigenvalue(&gram);
            let hi = -crate::control::min_symmetric_eigenvalue(&(-gram));
            let spread = lo >= hi / 100.0 && hi > 0.0;
            let j0 = dp.try_inverse().map(|inv| df * inv);
            match j0.filter(|j| ok && spread && crate::all_finite(j)) {
                Some(j0) => {
                    self.base.reset(j0);
                    self.init = Init::Done;
                    return Phase::Servo;
                }
                None => {
                    // The moves were not seen or did not span: explore again from now, with the
                    // plan turned by 45° so that a robot that could not make it gets another.
                    if N >= 2 {
                        let (c, s) = (
                            std::f64::consts::FRAC_1_SQRT_2,
                            std::f64::consts::FRAC_1_SQRT_2,
                        );
                        let mut turned = self.moves;
                        for col in 0..N {
                            let (x, y) = (self.moves[(0, col)], self.moves[(1, col)]);
                            turned[(0, col)] = c * x - s * y;
                            turned[(1, col)] = s * x + c * y;
                        }
                        self.moves = turned;
                    }
                    let moves = self.moves;
                    return self.restart_exploration(k, &moves);
                }
            }
        }
        // Frames of the moves still in flight. Give up and restart if they never come.
        if i > N + self.config.max_delay_ticks + 1 {
            return self.restart_exploration(k, &moves);
        }
        Phase::Hold
    }

    /// Starts the exploratory moves again at tick `k` (whose frame may already be in).
    fn restart_exploration(&mut self, k: u64, moves: &SMatrix<f64, N, N>) -> Phase<N> {
        let mut frames = vec![None; N + 1];
        if let Some((s, f)) = self.last_robot.filter(|(s, _)| *s == k) {
            debug_assert_eq!(s, k);
            frames[0] = Some(f);
        }
        self.init = Init::Exploring {
            start: Some(k),
            frames,
        };
        Phase::Explore(moves.column(0).into_owned())
    }

    fn estimate(
        &self,
        k: u64,
        phase: Phase<N>,
        true_jacobian: Option<&SMatrix<f64, M, N>>,
    ) -> Estimate<M, N> {
        let base_jacobian = *self.base.jacobian();
        let newest = self.last_robot;
        let mut est = Estimate {
            tick: k,
            frame_seq: self.last_seq,
            phase,
            jacobian: base_jacobian,
            base_jacobian,
            robot: newest.map(|(_, f)| f).unwrap_or_else(SVector::zeros),
            target: SVector::zeros(),
            target_motion: SVector::zeros(),
        };
        let c = self.config.compensation;
        let oracle = self.config.method.is_oracle();
        if oracle && let Some(j) = true_jacobian.filter(|j| crate::all_finite(*j)) {
            est.jacobian = *j;
            est.base_jacobian = *j;
        }
        let jac_at = |p: &SVector<f64, N>| -> SMatrix<f64, M, N> {
            if c.fit {
                self.fit.eval(p).unwrap_or(base_jacobian)
            } else {
                base_jacobian
            }
        };
        if c.fit
            && !oracle
            && let Some(pk) = self.odometry.get(k)
        {
            est.jacobian = jac_at(&pk);
        }
        if c.precompensate
            && !oracle
            && let Some((s, f)) = newest
        {
            let mut f_hat = f;
            let mut prev = self.odometry.get(s);
            for i in (s + 1)..=k {
                let cur = self.odometry.get(i);
                if let (Some(a), Some(b)) = (prev, cur) {
                    f_hat += jac_at(&b) * (b - a);
                }
                prev = cur;
            }
            if crate::all_finite(&f_hat) {
                est.robot = f_hat;
            }
        }
        if let Some((s, g)) = self.target.newest() {
            let at = if c.precompensate && !oracle { k } else { s };
            let (pos, motion) = self.target.predict(at).unwrap_or((g, SVector::zeros()));
            if crate::all_finite(&pos) && crate::all_finite(&motion) {
                est.target = pos;
                est.target_motion = motion;
            } else {
                est.target = g;
            }
        }
        est
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};

    fn config(method: Method) -> CompensatorConfig<2, 2> {
        CompensatorConfig {
            method,
            compensation: method.compensation(),
            estimator: EstimatorSpec::Rls {
                lambda: 0.9,
                p0: 1.0,
            },
            fit: FitConfig::default(),
            target: TargetConfig::default(),
            init: InitialJacobian::Explore(Matrix2::identity() * 20.0),
            min_step_mm: 0.5,
            max_delay_ticks: 8,
        }
    }

    #[test]
    fn methods_parse_and_name_round_trip() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
        }
        assert!("fast".parse::<Method>().is_err());
    }

    #[test]
    fn odometry_ring_looks_up_by_sequence_number() {
        let mut ring = OdometryRing::<2>::new(4);
        for s in 0..10u64 {
            ring.push(OdometryReading {
                seq: s,
                position: Vector2::new(s as f64, 0.0),
            });
        }
        assert_eq!(ring.get(9).unwrap().x, 9.0);
        assert_eq!(ring.get(6).unwrap().x, 6.0);
        assert!(ring.get(5).is_none(), "evicted");
        assert!(ring.get(10).is_none(), "not yet");
    }

    #[test]
    fn target_predictor_extrapolates_a_constant_velocity() {
        let mut p = TargetPredictor::<2>::new(TargetConfig {
            model: TargetModel::ConstantVelocity,
            window: 4,
        });
        for s in 0..6u64 {
            p.observe(s, Vector2::new(10.0 + 2.0 * s as f64, 5.0 - s as f64));
        }
        let (pos, motion) = p.predict(8).unwrap();
        assert!((pos - Vector2::new(26.0, -3.0)).norm() < 1e-9);
        assert!((motion - Vector2::new(2.0, -1.0)).norm() < 1e-9);
    }

    /// Drives a compensator on a linear camera (constant J) with delay h, robot moving along a
    /// curve, and returns the estimate at the end.
    fn run_linear(method: Method, h: u64) -> (Estimate<2, 2>, Matrix2<f64>, Vector2<f64>) {
        let j = Matrix2::new(0.5, 0.1, -0.05, -0.4);
        let mut comp = DelayCompensator::new(config(method)).unwrap();
        let mut frames = Vec::new();
        let mut p = Vector2::new(0.0, 0.0);
        let mut est = None;
        for k in 0..40u64 {
            frames.push(FrameFeatures {
                seq: k,
                robot: Some(j * p),
                target: Some(Vector2::new(100.0, 50.0)),
            });
            let frame = k.checked_sub(h).map(|s| frames[s as usize]);
            let e = comp.step(
                frame.as_ref(),
                &OdometryReading {
                    seq: k,
                    position: p,
                },
                None,
            );
            let a = k as f64 * 0.3;
            let dp = match e.phase {
                Phase::Explore(dp) => dp,
                Phase::Hold => Vector2::zeros(),
                Phase::Servo => Vector2::new(10.0 * a.cos(), 10.0 * a.sin()),
            };
            est = Some(e);
            p += dp;
        }
        (est.unwrap(), j, p)
    }

    #[test]
    fn exploration_initialises_and_aligned_methods_find_the_true_jacobian() {
        for method in [Method::Aligned, Method::Smith, Method::Paper] {
            let (est, j, _) = run_linear(method, 3);
            assert_eq!(est.phase, Phase::Servo);
            assert!(
                (est.jacobian - j).norm() < 1e-6 * j.norm(),
                "{method}: {}",
                est.jacobian
            );
        }
    }

    #[test]
    fn traditional_is_biased_by_the_delay_and_exact_without_it() {
        let (est, j, _) = run_linear(Method::Traditional, 3);
        assert!((est.jacobian - j).norm() > 0.1 * j.norm());
        let (est, j, _) = run_linear(Method::Traditional, 0);
        assert!(
            (est.jacobian - j).norm() < 1e-6 * j.norm(),
            "{} vs {}",
            est.jacobian,
            j
        );
    }

    #[test]
    fn precompensation_predicts_the_current_image() {
        // The last motion was applied after the last estimate: compare with the position before it.
        let j = Matrix2::new(0.5, 0.1, -0.05, -0.4);
        let mut comp = DelayCompensator::new(config(Method::Smith)).unwrap();
        let h = 2u64;
        let mut frames = Vec::new();
        let mut p = Vector2::zeros();
        for k in 0..30u64 {
            frames.push(FrameFeatures {
                seq: k,
                robot: Some(j * p),
                target: None,
            });
            let frame = k.checked_sub(h).map(|s| frames[s as usize]);
            let e = comp.step(
                frame.as_ref(),
                &OdometryReading {
                    seq: k,
                    position: p,
                },
                None,
            );
            if k > 12 {
                assert!(
                    (e.robot - j * p).norm() < 1e-6,
                    "tick {k}: {} vs {}",
                    e.robot,
                    j * p
                );
            }
            p += match e.phase {
                Phase::Explore(dp) => dp,
                Phase::Hold => Vector2::zeros(),
                Phase::Servo => Vector2::new(8.0, 3.0 * (k as f64).sin()),
            };
        }
    }

    #[test]
    fn collinear_exploration_is_retried_with_a_turned_plan() {
        // A robot that can only move along x during its first exploration: ΔP is singular, so the
        // compensator must not accept a Ĵ₀, and must explore again with another plan.
        let j = Matrix2::new(0.5, 0.1, -0.05, -0.4);
        let mut comp = DelayCompensator::new(config(Method::Paper)).unwrap();
        let mut p = Vector2::zeros();
        let mut frames = Vec::new();
        let mut servo_at = None;
        for k in 0..40u64 {
            frames.push(FrameFeatures {
                seq: k,
                robot: Some(j * p),
                target: None,
            });
            let frame = k.checked_sub(2).map(|s| frames[s as usize]);
            let e = comp.step(
                frame.as_ref(),
                &OdometryReading {
                    seq: k,
                    position: p,
                },
                None,
            );
            assert!(crate::all_finite(&e.jacobian));
            match e.phase {
                Phase::Explore(dp) if k < 2 => p += Vector2::new(dp.x, 0.0),
                Phase::Explore(dp) => p += dp,
                Phase::Hold => {}
                Phase::Servo => {
                    servo_at.get_or_insert(k);
                }
            }
        }
        let servo_at = servo_at.expect("initialised on the second attempt");
        assert!(
            servo_at > 4,
            "first attempt must be rejected (servo at {servo_at})"
        );
        let e = comp.step(
            None,
            &OdometryReading {
                seq: 40,
                position: p,
            },
            None,
        );
        assert!(
            (e.base_jacobian - j).norm() < 1e-6 * j.norm(),
            "{}",
            e.base_jacobian
        );
    }

    #[test]
    fn a_robot_that_never_moves_yields_no_nan() {
        let mut comp = DelayCompensator::new(config(Method::Paper)).unwrap();
        for k in 0..50u64 {
            let f = FrameFeatures {
                seq: k,
                robot: Some(Vector2::new(100.0, 100.0)),
                target: Some(Vector2::new(100.0, 100.0)),
            };
            let e = comp.step(
                Some(&f),
                &OdometryReading {
                    seq: k,
                    position: Vector2::zeros(),
                },
                None,
            );
            assert!(crate::all_finite(&e.jacobian) && crate::all_finite(&e.robot));
            assert!(crate::all_finite(&e.target) && crate::all_finite(&e.target_motion));
        }
    }

    #[test]
    fn bad_fit_settings_are_rejected() {
        let mut c = config(Method::Paper);
        c.fit.degree = 6;
        c.fit.window = 6;
        assert!(matches!(
            DelayCompensator::new(c),
            Err(CompensatorError::BadFit { .. })
        ));
        let mut c = config(Method::Paper);
        c.init = InitialJacobian::Explore(Matrix2::new(1.0, 2.0, 2.0, 4.0));
        assert!(matches!(
            DelayCompensator::new(c),
            Err(CompensatorError::SingularMoves(2))
        ));
    }
}
