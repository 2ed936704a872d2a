//! The [`DelayCompensator`]: the paper's compensation around a base estimator, with its
//! configuration and errors (see the [`crate::delay`] module docs for the three steps).

use super::fit::{FitConfig, JacobianFit};
use super::method::{Compensation, Method};
use super::odometry::OdometryRing;
use super::samples::{Estimate, FrameFeatures, OdometryReading, Phase};
use super::target::{TargetConfig, TargetPredictor};
use crate::estimator::{BaseEstimator, EstimatorSpec, JacobianEstimator, UpdateOutcome};
use crate::linalg::min_symmetric_eigenvalue;
use crate::polyfit::{MAX_DEGREE, MAX_WINDOW};
use nalgebra::{SMatrix, SVector};
use thiserror::Error;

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

/// State of the exploratory initialisation.
#[derive(Debug, Clone)]
enum Init<const M: usize, const N: usize> {
    /// Exploring since tick `start`; `frames[i]` holds the robot in frame start + i, for the
    /// N + 1 frames of the moves and the one after them (which stands in for the moves' last if
    /// that one is lost: the robot holds still after its moves).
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
    /// The Jacobian fit's window (empty unless the method fits).
    pub fn fit(&self) -> &JacobianFit<M, N> {
        &self.fit
    }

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
                let spans =
                    min_symmetric_eigenvalue(&gram) > 1e-9 * gram.norm().max(f64::MIN_POSITIVE);
                if !spans || !crate::all_finite(moves) {
                    return Err(CompensatorError::SingularMoves(N));
                }
                (
                    SMatrix::zeros(),
                    Init::Exploring {
                        start: None,
                        frames: vec![None; N + 2],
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
        // The frames of the moves: start + 0 … N, or, the last of them lost (a camera that
        // skipped that exposure), the one after it, where the robot stands as it did (its
        // odometry says where it was, so the pair is aligned all the same). A lost frame
        // before the last would merge two moves into one: that plan cannot be solved.
        let first_n = frames[..N].iter().all(Option::is_some);
        let last = if frames[N].is_some() { N } else { N + 1 };
        let at = |c: usize| if c < N { c } else { last };
        if first_n && frames[last].is_some() {
            let mut df = SMatrix::<f64, M, N>::zeros();
            let mut dp = SMatrix::<f64, N, N>::zeros();
            let mut ok = true;
            for c in 0..N {
                let (a, b) = (at(c), at(c + 1));
                match (
                    self.odometry.get(start + a as u64),
                    self.odometry.get(start + b as u64),
                    frames[a],
                    frames[b],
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
            let lo = min_symmetric_eigenvalue(&gram);
            let hi = -min_symmetric_eigenvalue(&(-gram));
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
        // Frames of the moves still in flight. Give up and restart if they never come: once a
        // frame newer than the moves' last is in while one of the others is missing, or one
        // newer than the frame after them while the last is missing too (frames come in order:
        // a lost frame, or one without the robot), or after the longest delay.
        let newest_useful = if first_n { N + 1 } else { N };
        let lost = self
            .last_seq
            .is_some_and(|s| s > start + newest_useful as u64);
        if lost || i > N + self.config.max_delay_ticks + 1 {
            return self.restart_exploration(k, &moves);
        }
        Phase::Hold
    }

    /// Starts the exploratory moves again at tick `k` (whose frame may already be in).
    fn restart_exploration(&mut self, k: u64, moves: &SMatrix<f64, N, N>) -> Phase<N> {
        let mut frames = vec![None; N + 2];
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
