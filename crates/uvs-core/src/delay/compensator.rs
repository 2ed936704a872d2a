//! The [`DelayCompensator`]: the paper's compensation around a base estimator, with its
//! configuration and errors (see the [`crate::delay`] module docs for the three steps).

use super::age::{AgeConfig, Alignment, FrameAgeEstimator, MAX_AGE};
use super::fit::{FitConfig, JacobianFit};
use super::method::{Compensation, Method};
use super::odometry::OdometryRing;
use super::samples::{Estimate, FrameFeatures, OdometryReading, Phase};
use super::target::{TargetConfig, TargetPredictor};
use super::tracking::{Landmark, PlaneTarget, RobotImageFilter, TrackingConfig, left_inverse};
use crate::estimator::{BaseEstimator, EstimatorSpec, JacobianEstimator, UpdateOutcome};
use crate::linalg::min_symmetric_eigenvalue;
use crate::polyfit::{MAX_DEGREE, MAX_WINDOW};
use nalgebra::{SMatrix, SVector, Vector2};
use thiserror::Error;

/// Where the initial Ĵ comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum InitialJacobian<const M: usize, const N: usize> {
    /// N exploratory moves (the columns of the matrix, mm); Ĵ₀ = ΔF·ΔP⁻¹ from the frames and the
    /// odometry they align with. A round whose frames were lost, or whose moves did not spread,
    /// is made again with a turned plan, and Ĵ₀ is then the least-squares fit of every pair the
    /// rounds saw.
    Explore(SMatrix<f64, N, N>),
    /// A given guess.
    Guess(SMatrix<f64, M, N>),
}

/// The bounds of the start: how long an exploratory move is commanded, and by when the start
/// must have reached servoing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartLimits {
    /// A move is commanded (toward its goal, from the odometry) until the robot has made at
    /// least half of it along its direction, or for this many ticks at most: a base that
    /// cannot move sideways turns first, within its own turn limit.
    pub move_ticks: u64,
    /// The start fails ([`Phase::StartFailed`]) if it has not reached servoing by this tick,
    /// counted from the run's first: no frame showed the robot, or its moves never spread.
    pub max_ticks: u64,
}

impl Default for StartLimits {
    fn default() -> Self {
        Self {
            move_ticks: 50,
            max_ticks: 250,
        }
    }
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
    /// The parts of the `tracking` method (used when `compensation.track`).
    pub tracking: TrackingConfig,
    /// The initial Jacobian.
    pub init: InitialJacobian<M, N>,
    /// The bounds of the start.
    pub start: StartLimits,
    /// Updates with ‖Δp‖ below this (mm) are skipped.
    pub min_step_mm: f64,
    /// Motion below `min_step_mm` adds up until it is enough for an update (off: each pair of
    /// frames is one update or none).
    pub accumulate: bool,
    /// Largest frame delay, in ticks, that odometry is kept for.
    pub max_delay_ticks: usize,
    /// How frames are matched with the odometry of their capture.
    pub alignment: Alignment,
    /// The frame-age estimator's settings (used with [`Alignment::Estimated`]).
    pub age: AgeConfig,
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
    /// The target is tracked in the plane, but the robot does not move in one.
    #[error(
        "compensation.tracking.plane_target needs a robot that moves in a plane (N = 2), not N = {0}"
    )]
    TrackingNeedsPlane(usize),
    /// Frame ages are estimated, but no exploratory moves would lock them.
    #[error(
        "compensation.alignment = \"estimated\" needs estimator.init.kind = \"explore\": the exploratory moves lock the frames' ages"
    )]
    AgesNeedExploration,
    /// Frame ages are estimated over more candidates than the estimator holds.
    #[error(
        "compensation.alignment = \"estimated\" with compensation.max_delay_ticks = {0}: at most {MAX_AGE} candidate ages"
    )]
    TooManyAges(usize),
}

/// The most (Δp, Δf) pairs of earlier rounds of exploratory moves kept for Ĵ₀, per motion
/// dimension.
const CARRIED_PAIRS_PER_DIM: usize = 4;

/// State of the exploratory initialisation.
#[derive(Debug, Clone)]
enum Init<const M: usize, const N: usize> {
    /// A round of moves since tick `start` (`None`: no frame has shown the robot yet, and it
    /// holds still). `seen` holds the frames of it that showed the robot, as (frame seq −
    /// start, robot), oldest first: those of the moves' ticks (0 … end, see [`Moving`]) and the
    /// first one after them, which stands in for the moves' last if that one is lost (the robot
    /// holds still after its moves, and its odometry says where it was). `carried` holds the
    /// (Δp, Δf) pairs that earlier rounds saw but that did not span the motion space (a frame
    /// lost merges two moves into one pair); they join this round's in a least-squares Ĵ₀.
    Exploring {
        start: Option<u64>,
        seen: Vec<(usize, SVector<f64, M>)>,
        carried: Vec<Pair<M, N>>,
        moving: Moving<N>,
    },
    Done,
    /// The start did not complete within [`StartLimits::max_ticks`]: hold still for good.
    Failed,
}

/// Where a round of exploratory moves is: move `index` (N: all made) toward `goal`, commanded
/// since tick `since` from the odometry's `from`; `end` is the tick (− start) the last move
/// ended at, once it has.
#[derive(Debug, Clone, Copy)]
struct Moving<const N: usize> {
    index: usize,
    goal: Option<(SVector<f64, N>, SVector<f64, N>)>,
    since: u64,
    end: Option<usize>,
}

impl<const N: usize> Moving<N> {
    const NEW: Self = Self {
        index: 0,
        goal: None,
        since: 0,
        end: None,
    };
}

/// One (Δp, Δf) pair of the exploration: the odometry's and the image's change between two
/// frames.
type Pair<const M: usize, const N: usize> = (SVector<f64, N>, SVector<f64, M>);

/// σ_min²/σ_max² of the moves ΔP whose Gram matrix (ΔPᵀΔP or ΔPΔPᵀ) this is; 0 when there
/// are none.
fn spread<const N: usize>(gram: &SMatrix<f64, N, N>) -> f64 {
    let hi = -min_symmetric_eigenvalue(&(-gram));
    if hi > 0.0 {
        min_symmetric_eigenvalue(gram) / hi
    } else {
        0.0
    }
}

/// Whether a Gram matrix of moves spreads well enough for a Ĵ₀ that is not noise: σ_min/σ_max
/// of ΔP at least 1/10.
fn spreads<const N: usize>(gram: &SMatrix<f64, N, N>) -> bool {
    spread(gram) >= 1.0 / 100.0
}

/// Ĵ₀ = ΔF·ΔPᵀ(ΔP·ΔPᵀ)⁻¹, the least-squares Jacobian of any number of (Δp, Δf) pairs (the
/// paper's ΔF·ΔP⁻¹ when they are N independent moves), if they spread (see [`spreads`]).
fn least_squares_jacobian<const M: usize, const N: usize>(
    pairs: &[Pair<M, N>],
) -> Option<SMatrix<f64, M, N>> {
    let mut pp = SMatrix::<f64, N, N>::zeros();
    let mut fp = SMatrix::<f64, M, N>::zeros();
    for (dp, df) in pairs {
        pp += dp * dp.transpose();
        fp += df * dp.transpose();
    }
    if !spreads(&pp) {
        return None;
    }
    pp.try_inverse()
        .map(|inv| fp * inv)
        .filter(crate::all_finite)
}

/// `plan` turned by `eighths` × 45° in the plane of its first two coordinates.
fn turned<const N: usize>(plan: &SMatrix<f64, N, N>, eighths: usize) -> SMatrix<f64, N, N> {
    use std::f64::consts::FRAC_1_SQRT_2 as H;
    let (c, s) = [(1.0, 0.0), (H, H), (0.0, 1.0), (-H, H)][eighths % 4];
    let mut out = *plan;
    if N >= 2 {
        for col in 0..N {
            let (x, y) = (plan[(0, col)], plan[(1, col)]);
            out[(0, col)] = c * x - s * y;
            out[(1, col)] = s * x + c * y;
        }
    }
    out
}

/// How well a round of `plan`'s moves would spread together with the `carried` pairs should
/// one of its frames before the last be lost: the least σ_min²/σ_max² of them all over which
/// one (frame 0 lost drops the first move's pair; frame c > 0 merges moves c − 1 and c).
fn spread_if_one_lost<const M: usize, const N: usize>(
    plan: &SMatrix<f64, N, N>,
    carried: &[Pair<M, N>],
) -> f64 {
    let base: SMatrix<f64, N, N> = carried.iter().map(|(dp, _)| dp * dp.transpose()).sum();
    (0..N)
        .map(|lost| {
            let mut gram = base;
            let mut merged = SVector::<f64, N>::zeros();
            for c in 0..N {
                let m = plan.column(c);
                match c {
                    _ if lost == 0 && c == 0 => continue,
                    _ if lost > 0 && c == lost - 1 => merged = m.into_owned(),
                    _ if lost > 0 && c == lost => gram += (merged + m) * (merged + m).transpose(),
                    _ => gram += m * m.transpose(),
                }
            }
            spread(&gram)
        })
        .fold(f64::INFINITY, f64::min)
}

/// The plan of the next round of exploratory moves: `plan` turned by 45°, 90° or 135°,
/// whichever spreads best with the `carried` pairs should one of the round's frames be lost
/// ([`spread_if_one_lost`]; 45° when none is better, as with nothing carried).
fn next_plan<const M: usize, const N: usize>(
    plan: &SMatrix<f64, N, N>,
    carried: &[Pair<M, N>],
) -> SMatrix<f64, N, N> {
    (1..4)
        .map(|eighths| turned(plan, eighths))
        .map(|candidate| (spread_if_one_lost(&candidate, carried), candidate))
        .reduce(|best, next| if next.0 > best.0 { next } else { best })
        .map_or(*plan, |(_, plan)| plan)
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
    /// Whether a frame has shown the robot yet: nothing moves before (sight before motion).
    sighted: bool,
    /// The newest frame that showed the robot: (frame number, robot).
    last_robot: Option<(u64, SVector<f64, M>)>,
    /// The frame the next update's motion is measured from: the newest, or with
    /// `accumulate` the last one that was followed by enough motion.
    reference: Option<(u64, SVector<f64, M>)>,
    last_seq: Option<u64>,
    last_outcome: Option<UpdateOutcome>,
    /// The current plan of exploratory moves (columns, mm).
    moves: SMatrix<f64, N, N>,
    /// `tracking`: the robot's image at frame time.
    robot_filter: RobotImageFilter<M, N>,
    /// `tracking`: the target's plane track.
    plane: PlaneTarget<M>,
    /// [`Alignment::Estimated`] on delayed frames: the frames' ages.
    ages: Option<FrameAgeEstimator<M, N>>,
}

/// The first two coordinates of a motion-space vector (callers check N = 2).
fn to_plane<const N: usize>(v: &SVector<f64, N>) -> Vector2<f64> {
    Vector2::new(v[0], v[1])
}

/// A plane vector in the motion space (callers check N = 2).
fn from_plane<const N: usize>(v: &Vector2<f64>) -> SVector<f64, N> {
    SVector::from_fn(|i, _| if i < 2 { v[i] } else { 0.0 })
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
                        seen: Vec::with_capacity(N + 2),
                        carried: Vec::new(),
                        moving: Moving::NEW,
                    },
                )
            }
        };
        let t = config.tracking;
        if config.compensation.track && t.plane_target && N != 2 {
            return Err(CompensatorError::TrackingNeedsPlane(N));
        }
        let init = if config.method.is_oracle() {
            Init::Done
        } else {
            init
        };
        // The floors see undelayed frames by definition: each frame's capture is its arrival.
        let estimate_ages = config.alignment == Alignment::Estimated;
        let ages = (estimate_ages && !config.method.sees_undelayed_frames())
            .then(|| FrameAgeEstimator::new(config.age, config.max_delay_ticks));
        if ages.is_some() {
            if config.max_delay_ticks > MAX_AGE {
                return Err(CompensatorError::TooManyAges(config.max_delay_ticks));
            }
            if matches!(init, Init::Done) {
                return Err(CompensatorError::AgesNeedExploration);
            }
        }
        Ok(Self {
            base: config.estimator.build(j0, config.min_step_mm),
            odometry: OdometryRing::new(config.max_delay_ticks + config.fit.window + N + 4),
            fit: JacobianFit::new(config.fit),
            target: TargetPredictor::new(config.target),
            init,
            sighted: false,
            last_robot: None,
            reference: None,
            last_seq: None,
            last_outcome: None,
            moves: match &config.init {
                InitialJacobian::Explore(m) => *m,
                InitialJacobian::Guess(_) => SMatrix::zeros(),
            },
            robot_filter: RobotImageFilter::default(),
            plane: PlaneTarget::new(t),
            ages,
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
        let estimated = self.config.alignment == Alignment::Estimated;
        for frame in frames {
            self.sighted |= frame.robot.is_some_and(|f| crate::all_finite(&f));
            if let Some(ages) = &mut self.ages {
                let servoing = matches!(self.init, Init::Done);
                let j = servoing.then(|| *self.base.jacobian());
                let moves_from = match self.init {
                    Init::Exploring { start, .. } => start,
                    Init::Done | Init::Failed => None,
                };
                ages.take(frame, k, j.as_ref(), moves_from, &self.odometry);
                while let Some(f) = self.ages.as_mut().and_then(|a| a.pop_ready()) {
                    self.take_frame(&f, k);
                }
            } else if estimated {
                // Undelayed frames (the floors): captured as they arrive.
                self.take_frame(&FrameFeatures { seq: k, ..*frame }, k);
            } else {
                self.take_frame(frame, k);
            }
        }
        let phase = self.advance_init(k);
        self.estimate(k, phase, true_jacobian)
    }

    /// A frame newer than the last taken goes to the estimator and, with `track`, the filters.
    fn take_frame(&mut self, frame: &FrameFeatures<M>, k: u64) {
        if self.last_seq.is_none_or(|s| frame.seq > s) {
            self.ingest(frame, k);
            if self.config.compensation.track {
                self.track(frame, k);
            }
            self.last_seq = Some(frame.seq);
        }
    }

    /// The frame-age estimator, when ages are estimated.
    pub fn ages(&self) -> Option<&FrameAgeEstimator<M, N>> {
        self.ages.as_ref()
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
            seen,
            moving,
            ..
        } = &mut self.init
            && let Some(i) = frame.seq.checked_sub(*start).map(|i| i as usize)
            && moving
                .end
                .is_none_or(|end| i <= end || seen.last().is_none_or(|(last, _)| *last <= end))
        {
            seen.push((i, f));
        }
        let mut keep_reference = false;
        if let (Init::Done, Some((s_prev, f_prev))) = (&self.init, self.reference) {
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
                // Too little motion to learn from: with `accumulate`, the next frame is compared
                // with the same reference, so motion adds up until it is informative.
                keep_reference =
                    self.config.accumulate && outcome == UpdateOutcome::SkippedSmallMotion;
                if outcome == UpdateOutcome::Applied && self.config.compensation.fit {
                    self.fit.push(at, *self.base.jacobian());
                }
            }
        }
        if !keep_reference {
            self.reference = Some((frame.seq, f));
        }
        self.last_robot = Some((frame.seq, f));
    }

    /// `tracking`: the robot's image filter and the target's plane track take frame `frame`
    /// at tick `k` (see [`crate::delay::tracking`]).
    fn track(&mut self, frame: &FrameFeatures<M>, k: u64) {
        let cfg = self.config.tracking;
        let servoing = matches!(self.init, Init::Done);
        let j = *self.base.jacobian();
        let at = self.odometry.get(frame.seq);
        let robot = frame.robot.filter(crate::all_finite);
        if !cfg.robot_filter {
            self.robot_filter.reset();
        }
        let predict_with = (servoing && cfg.robot_filter).then_some(&j);
        self.robot_filter.observe(
            frame.seq,
            robot.as_ref(),
            at,
            predict_with,
            cfg.pixel_sigma_px,
            cfg.motion_rel,
        );
        if !(cfg.plane_target && servoing && N == 2) {
            return;
        }
        let landmark = match (self.robot_filter.state(), at) {
            (Some((seq, image, cov)), Some(at)) if seq == frame.seq => {
                let local = SMatrix::<f64, M, 2>::from_fn(|m, n| j[(m, n)]);
                left_inverse(&local).map(|j_inv| Landmark {
                    seq,
                    at: to_plane(&at),
                    image,
                    cov,
                    j_inv,
                })
            }
            _ => None,
        };
        let horizon = (k + 1).saturating_sub(frame.seq).max(1);
        let target = frame
            .target
            .filter(crate::all_finite)
            .map(|g| (frame.seq, g, horizon));
        self.plane.observe(landmark, target);
    }

    fn advance_init(&mut self, k: u64) -> Phase<N> {
        let limits = self.config.start;
        let started = matches!(self.init, Init::Done) && self.sighted;
        if !started && k >= limits.max_ticks {
            // No sight of the robot, or moves that never spread, within the bound.
            self.init = Init::Failed;
        }
        match self.init {
            Init::Failed => return Phase::StartFailed,
            _ if !self.sighted => return Phase::Hold,
            Init::Done => return Phase::Servo,
            Init::Exploring { .. } => {}
        }
        let moves = self.moves;
        let missed = match self.init {
            Init::Exploring {
                start: Some(start), ..
            } => self.ages.as_ref().is_some_and(|a| a.missed_moves(start)),
            _ => false,
        };
        if matches!(self.init, Init::Exploring { start: None, .. }) {
            // The first round begins at the first sight, as every later one does.
            return self.restart_exploration(k, Vec::new());
        }
        let odometry_now = self.odometry.get(k);
        let Init::Exploring {
            start,
            seen,
            carried,
            moving,
        } = &mut self.init
        else {
            return Phase::Servo;
        };
        let start = start.unwrap_or(k);
        let i = k.saturating_sub(start) as usize;
        // Each move toward its goal until the robot made half of it along its direction (by
        // odometry), or for `move_ticks`: one tick for a base that moves as commanded.
        while moving.index < N {
            let Some(p) = odometry_now else {
                return Phase::Hold;
            };
            let m = moves.column(moving.index).into_owned();
            let (from, goal) = *moving.goal.get_or_insert_with(|| {
                moving.since = k;
                (p, p + m)
            });
            if k == moving.since {
                return Phase::Explore(m);
            }
            let made = (p - from).dot(&m) / m.norm_squared();
            if made < 0.5 && k - moving.since < limits.move_ticks {
                return Phase::Explore(goal - p);
            }
            moving.index += 1;
            moving.goal = None;
        }
        let end = *moving.end.get_or_insert(i);
        // The frames of the moves' ticks: start + 0 … end, or, the last of them lost (a camera
        // that skipped that exposure), the first one after it. Frames come in order, so those
        // of the first `end` ticks are seen[..end] if all came.
        let complete = seen.len() > end && seen[end - 1].0 == end - 1;
        // Or the round is over without them: a frame missing once a newer one is in never
        // comes (lost, or it did not show the robot). Over once the moves' last or one after it
        // is in, or once nothing came within the longest delay, or once the frame ages'
        // estimator saw the round's frames miss a move. The pairs the round did see (two
        // moves merged into one across a lost frame) are kept.
        let over = seen.last().is_some_and(|(last, _)| *last >= end)
            || i > end + self.config.max_delay_ticks + 1
            || missed;
        if !complete && !over {
            return Phase::Hold;
        }
        // Every pair of consecutive frames the round saw, aligned by their odometry.
        let odometry = &self.odometry;
        let round: Vec<Pair<M, N>> = seen
            .windows(2)
            .filter_map(|w| {
                let pa = odometry.get(start + w[0].0 as u64)?;
                let pb = odometry.get(start + w[1].0 as u64)?;
                Some((pb - pa, w[1].1 - w[0].1))
            })
            .collect();
        let aligned = round.len() + 1 == seen.len();
        let j0 = if complete && aligned && carried.is_empty() && end == N {
            // The paper's Ĵ₀ = ΔF·ΔP⁻¹ of the N moves, one a tick.
            let mut df = SMatrix::<f64, M, N>::zeros();
            let mut dp = SMatrix::<f64, N, N>::zeros();
            for (c, (p, f)) in round.iter().take(N).enumerate() {
                dp.set_column(c, p);
                df.set_column(c, f);
            }
            // The moves actually made (a unicycle, say, cannot move sideways) must spread.
            let spread = spreads(&(dp.transpose() * dp));
            dp.try_inverse()
                .map(|inv| df * inv)
                .filter(|j| spread && crate::all_finite(j))
        } else {
            None
        };
        // Otherwise every pair the rounds saw (a tick each while a move took several), in
        // least squares.
        let mut pairs = std::mem::take(carried);
        if j0.is_none() {
            pairs.extend(round);
        }
        match j0.or_else(|| least_squares_jacobian(&pairs)) {
            Some(j0) => {
                self.base.reset(j0);
                self.init = Init::Done;
                Phase::Servo
            }
            None => {
                // The moves were not seen or did not span: another round from now, with the
                // plan turned (so that a robot that could not make a move gets another).
                self.moves = next_plan(&self.moves, &pairs);
                let keep = CARRIED_PAIRS_PER_DIM * N;
                pairs.drain(..pairs.len().saturating_sub(keep));
                self.restart_exploration(k, pairs)
            }
        }
    }

    /// Starts a round of exploratory moves at tick `k` (whose frame may already be in),
    /// carrying the pairs earlier rounds saw.
    fn restart_exploration(&mut self, k: u64, carried: Vec<Pair<M, N>>) -> Phase<N> {
        let mut seen = Vec::with_capacity(N + 2);
        if let Some((_, f)) = self.last_robot.filter(|(s, _)| *s == k) {
            seen.push((0, f));
        }
        let moving = Moving {
            goal: self.odometry.get(k).map(|p| (p, p + self.moves.column(0))),
            since: k,
            ..Moving::NEW
        };
        self.init = Init::Exploring {
            start: Some(k),
            seen,
            carried,
            moving,
        };
        Phase::Explore(self.moves.column(0).into_owned())
    }

    fn estimate(
        &self,
        k: u64,
        phase: Phase<N>,
        true_jacobian: Option<&SMatrix<f64, M, N>>,
    ) -> Estimate<M, N> {
        let base_jacobian = *self.base.jacobian();
        let c = self.config.compensation;
        let newest = if c.track {
            self.robot_filter
                .state()
                .map(|(s, f, _)| (s, f))
                .or(self.last_robot)
        } else {
            self.last_robot
        };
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
        if c.track
            && self.config.tracking.plane_target
            && N == 2
            && let Some(pk) = self.odometry.get(k)
            && let Some((q, dq)) = self.plane.predict(k)
        {
            // ĝ_k = f̂_k + Ĵ_k (q̂_k − p_k), the feed-forward Ĵ_k (q̂_{k+1} − q̂_k).
            let pos = est.robot + est.jacobian * (from_plane::<N>(&q) - pk);
            let motion = est.jacobian * from_plane::<N>(&dq);
            if crate::all_finite(&pos) && crate::all_finite(&motion) {
                est.target = pos;
                est.target_motion = motion;
                return est;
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
