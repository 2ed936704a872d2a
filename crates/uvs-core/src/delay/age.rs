//! Frame ages when frames carry no trustworthy stamp (`compensation.alignment = "estimated"`).
//!
//! The paper aligns a frame with the odometry of its capture by the frame's own sequence
//! number. A camera whose numbers are missing, constant or scrambled (or whose clock is not the
//! robot's) leaves only the image and the odometry. [`FrameAgeEstimator`] finds each frame's
//! age d (capture tick = arrival tick − d) from them, online:
//!
//! * **Lock.** Until the robot's image first moves, nothing tells the ages apart. The
//!   exploratory moves do: the robot stood still, made one move a tick and holds, so its image
//!   shows N + 1 still poses with one frame between each two, and the first N frames in a row
//!   that moved are those of the moves' ticks, whatever the delay and its jitter. Failing that
//!   (a lost frame merged two moves), each candidate constant age d ∈ 0 … D pairs the kept
//!   frames' image changes Δf with the odometry changes Δp between their candidate capture
//!   ticks, scored by how much of the image motion a linear map of the odometry leaves
//!   unexplained and how much of the odometry a linear map of the image motion leaves
//!   unexplained: s(d) = R_f/‖ΔF‖² + R_p/‖ΔP‖² ∈ [0, 2]. Only the true age pairs motion with
//!   motion and stillness with stillness. Neither needs Ĵ.
//! * **Follow.** Then the age is a hidden state that a Viterbi filter follows frame by frame.
//!   The state is a jitter window's base b and the age d ∈ b … b + w: ages within the window
//!   are free (a jittered link brings ages that differ frame to frame), a base that changes
//!   costs −ln `change_prob` (whatever the size of the change). w is one less than the most
//!   frames that came in one tick (at most [`MAX_JITTER`]): 0 for a constant delay, where the
//!   state is the age alone. The likelihood of a pair of frames is that of their image change
//!   given Ĵ·(p_c − p_c') for candidate capture ticks c' < c, with noise 2σ² +
//!   (`motion_rel`·‖Ĵ Δp‖)²; evidence within [`EVIDENCE_DEAD_ZONE`] of the best pair's is
//!   taken as none, so that the small biases of smooth motion do not add up into a drift. A
//!   moving robot's image places a frame on its own path to a fraction of a tick, so a delay
//!   that changes mid-run is followed
//!   within a frame or two; a still robot leaves the belief as it was (and its age does not
//!   matter then). In real time a frame may be stale, exposed a tick after the pose it
//!   shows (the robot made its tick late), and two frames may then show one pose: each keeps
//!   its pose's age, the second is not given out again, and the frames after them keep
//!   theirs. The camera exposes once a tick, so only a stale frame can have the capture of
//!   the frame before it, and a state that gives it that capture pays for being stale (a
//!   still robot's frames would otherwise be read as repeats whenever the arrival phase lay
//!   between two captures). Every hypothesis is kept within a floor of the best, so a wrong
//!   one can be left again once the motion shows it (the degenerate motion of Li & Mourikis,
//!   IJRR 2014, only delays that).

use super::odometry::OdometryRing;
use super::samples::FrameFeatures;
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// How a frame is matched with the odometry of its capture (`compensation.alignment`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Alignment {
    /// By the frame's own sequence number (the tick of its capture), as the paper does.
    #[default]
    Sequence,
    /// Sequence numbers and capture times ignored: each frame's age is estimated from the image
    /// motion and the odometry ([`FrameAgeEstimator`]).
    Estimated,
}

impl Alignment {
    /// True for the default, so configs that do not set it serialise as before.
    pub fn is_sequence(&self) -> bool {
        *self == Alignment::Sequence
    }
}

/// Settings of the [`FrameAgeEstimator`] (`[compensation.age]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgeConfig {
    /// Prior probability, per frame, that the delay changes (by one tick or several: one
    /// event; the ages a jitter makes differ frame to frame cost nothing), in (0, 1).
    pub change_prob: f64,
    /// Noise of each image coordinate the estimator assumes, px.
    pub pixel_sigma_px: f64,
    /// Relative error of Ĵ·Δp the estimator assumes.
    pub motion_rel: f64,
}

impl Default for AgeConfig {
    fn default() -> Self {
        Self {
            change_prob: 0.001,
            pixel_sigma_px: 0.5,
            motion_rel: 0.1,
        }
    }
}

impl AgeConfig {
    /// True for the defaults, so configs that do not set them serialise as before.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// The largest age, in ticks, the estimator considers.
pub const MAX_AGE: usize = 32;

/// A candidate's lock score must be below this ([0, 2]; the true age scores about the noise).
const LOCK_SCORE: f64 = 0.15;

/// … and every other candidate's at least this much above it …
const LOCK_MARGIN: f64 = 0.1;

/// … and this many times it.
const LOCK_RATIO: f64 = 4.0;

/// The image must have moved between two frames by this many sigmas of an image change's
/// noise (√2 σ a coordinate) before a lock.
const LOCK_MOTION_SIGMAS: f64 = 4.0;

/// Log-belief of the other ages when a lock is made.
const LOCK_PRIOR: f64 = -20.0;

/// Log-belief of the ages a tick off the one locked on the exploratory moves.
const JITTER_PRIOR: f64 = -3.0;

/// The most ticks after its tick that the robot may execute the first exploratory move (a
/// command that came late) for a lock on the moves.
const MAX_LATE_MOVE: u64 = 4;

/// A frame of the exploratory moves moved by this many sigmas of an image change's noise.
const MOVE_SIGMAS: f64 = 3.0;

/// A pair of ages whose log-likelihood is within this of the best pair's is taken as as
/// likely (see [`FrameAgeEstimator::follow`]).
pub const EVIDENCE_DEAD_ZONE: f64 = 1.0;

/// Log-cost of each tick of a change of the base beyond its first (a delay that changes, by
/// one tick or by several, is one event: its cost is −ln `change_prob` and this a tick more).
const EXTRA_TICK_COST: f64 = 0.1;

/// No age's log-belief falls further below the best than this.
const BELIEF_FLOOR: f64 = -60.0;

/// Forgetting factor, per frame, of the arrival phase's mean and variance ([`ArrivalPhase`]).
const PHASE_FORGETTING: f64 = 0.95;

/// The arrival phase's variance never falls below this, ticks² (a twentieth of a tick).
const PHASE_VAR_FLOOR: f64 = 0.05 * 0.05;

/// The most an arrival phase that misfits costs a state, nats: enough to settle the ages that
/// the motion leaves as likely (within [`EVIDENCE_DEAD_ZONE`]), too little to overrule a clear
/// fit of the motion (a frame held up on its way has a phase far off the usual).
const PHASE_COST_CAP: f64 = 4.0;

/// The log-cost of a stale frame, exposed a tick after the pose it shows (real time: the
/// robot made its tick late, after the camera's exposure, and still stood where it was): about
/// −ln of their share at a camera phase of 0.5 ms (one exposure in 27 idle, one in 13 beside two
/// busy loops). More than [`EVIDENCE_DEAD_ZONE`], so that the arrival phase still places a frame
/// the motion leaves open; under [`PHASE_COST_CAP`], so that a frame the motion shows a tick
/// older than its arrival keeps its pose's age. (Unit test, one exposure in twelve stale: 3 of
/// 363 frames wrong at 1.0–1.5, 4 at 2.0–2.5, 5–6 at 3.0–3.5, at most two in a row.)
const STALE_COST: f64 = 2.5;

/// While exploring, the log-cost of placing a frame at or before the capture given to the frame
/// before (frames come in capture order): as likely as that frame's capture being wrong. Less
/// than a clear phase misfit ([`PHASE_COST_CAP`]), more than the phase's doubt about a frame
/// near the middle of two places.
const ORDER_COST: f64 = 3.0;

/// A phase residual is clipped to this many standard deviations before it updates the mean and
/// variance (a frame held up once moves them little; a latency that really changed, over a few
/// frames).
const PHASE_CLIP_SIGMAS: f64 = 3.0;

/// Forgetting factor, per frame, of the squared errors seen (`residual_var`).
const RESIDUAL_FORGETTING: f64 = 0.95;

/// The part of y's variance that the least-squares linear map from x explains, tr(C G⁻¹ Cᵀ),
/// from the Gram matrix G = Σ x xᵀ and the cross term C = Σ y xᵀ (G barely regularised, so a
/// direction x never took explains nothing rather than failing).
fn explained<const R: usize, const C: usize>(
    gram: &SMatrix<f64, C, C>,
    cross: &SMatrix<f64, R, C>,
) -> Option<f64> {
    let ridge = 1e-9 * gram.trace() + f64::MIN_POSITIVE;
    (gram + SMatrix::<f64, C, C>::identity() * ridge)
        .try_inverse()
        .map(|inv| (cross * inv * cross.transpose()).trace())
}

/// The widest jitter window, ticks: ages base … base + this are the window's.
pub const MAX_JITTER: usize = 3;

/// ln P(base = b, age = b + o), up to a constant, indexed `[b][o]`; −∞ for states not possible.
type Belief = [[f64; MAX_JITTER + 1]; MAX_AGE + 1];

/// A frame kept while the ages are not locked: its arrival tick and its features.
type Arrival<const M: usize> = (u64, FrameFeatures<M>);

/// The robot's image in the newest frame that showed it, with the belief over that frame's
/// age.
#[derive(Debug, Clone, Copy)]
struct Reference<const M: usize> {
    arrival: u64,
    image: SVector<f64, M>,
    /// Over the (base, age) states of that frame.
    belief: Belief,
}

/// Where in its tick a frame arrives, given its place in the jitter window (real time only):
/// for a frame taken at tick k with offset o = age − base, its phase is `arrival − k + o`
/// (its latency less the base, ticks), the same for every frame but for the link's jitter.
/// The motion tells ages apart only relative to one another (a whole run of frames a tick
/// off fits the motion as well, but for the path's curvature); the phase tells them apart
/// absolutely, so the frames of a jittered link keep their own ages within the window.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ArrivalPhase {
    /// Its mean, ticks.
    mean: f64,
    /// Its variance, ticks² (at least [`PHASE_VAR_FLOOR`]).
    var: f64,
    /// The frames it was drawn from (while few, each weighs as much as every other).
    frames: usize,
}

impl ArrivalPhase {
    /// The phase of the frames given their captures at a lock, from their latencies
    /// (arrival − capture, ticks) and the jitter window's base. `None` without arrival times
    /// (lock-step). A window wider than one age spreads the phase over about a tick.
    fn at_lock(latencies: &Moments, base: usize, jitter: usize) -> Option<Self> {
        let (mean, sample) = latencies.mean_var()?;
        let spread = if jitter > 0 { 1.0 / 12.0 } else { 0.0 };
        Some(Self {
            mean: mean - base as f64,
            var: sample.max(spread).max(PHASE_VAR_FLOOR),
            frames: latencies.n,
        })
    }

    /// The log-cost of a frame that arrived at `arrived` and was taken at tick `taken` having
    /// offset `offset` in its window: half its squared z-score (of the predictive variance),
    /// at most [`PHASE_COST_CAP`].
    fn cost(&self, arrived: f64, taken: u64, offset: usize) -> f64 {
        let r = self.residual(arrived, taken, offset);
        (0.5 * r * r / self.predictive_var()).min(PHASE_COST_CAP)
    }

    /// The variance of the next frame's phase: the phase's own and its mean's uncertainty,
    /// var (1 + 1/n) over the n frames it rests on (a lock's few, or the forgetting's
    /// memory).
    fn predictive_var(&self) -> f64 {
        let memory = 1.0 / (1.0 - PHASE_FORGETTING);
        let n = (self.frames.max(1) as f64).min(memory);
        self.var * (1.0 + 1.0 / n)
    }

    /// The phase of a frame less the mean, ticks.
    fn residual(&self, arrived: f64, taken: u64, offset: usize) -> f64 {
        arrived - taken as f64 + offset as f64 - self.mean
    }

    /// Takes the phase of a frame given its offset (its residual clipped first).
    fn update(&mut self, arrived: f64, taken: u64, offset: usize) {
        let limit = PHASE_CLIP_SIGMAS * self.var.sqrt();
        let r = self.residual(arrived, taken, offset).clamp(-limit, limit);
        self.frames += 1;
        let a = (1.0 - PHASE_FORGETTING).max(1.0 / self.frames as f64);
        self.mean += a * r;
        self.var = ((1.0 - a) * self.var + a * r * r).max(PHASE_VAR_FLOOR);
    }
}

/// Whether a frame taken at tick `taken` that arrived at `arrived` (ticks) may be `age` ticks
/// old: not captured after it arrived.
fn causal(taken: u64, age: usize, arrived: f64) -> bool {
    taken as f64 - age as f64 <= arrived
}

/// Count, sum and sum of squares of some numbers.
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    n: usize,
    sum: f64,
    sum_sq: f64,
}

impl Moments {
    /// Adds `x`.
    fn push(&mut self, x: f64) {
        self.n += 1;
        self.sum += x;
        self.sum_sq += x * x;
    }

    /// The mean and the (population) variance, if any number was added.
    fn mean_var(&self) -> Option<(f64, f64)> {
        (self.n > 0).then(|| {
            let mean = self.sum / self.n as f64;
            (mean, (self.sum_sq / self.n as f64 - mean * mean).max(0.0))
        })
    }
}

/// Estimates the age of frames that carry no trustworthy stamp (see the module docs).
#[derive(Debug, Clone)]
pub struct FrameAgeEstimator<const M: usize, const N: usize> {
    config: AgeConfig,
    /// Ages 0 … `max_age` are candidates.
    max_age: usize,
    /// Before the lock: the newest arrivals.
    unlocked: VecDeque<Arrival<M>>,
    /// After the lock: the newest frame that showed the robot.
    reference: Option<Reference<M>>,
    /// The age of the newest frame.
    age: usize,
    /// The base of the newest frame's jitter window (its age is base … base + `jitter`).
    base: usize,
    /// The jitter window's width, ticks: one less than the most frames that arrived in one
    /// tick (a camera one frame a tick brings two in one tick only when its frames' ages
    /// differ), at most [`MAX_JITTER`].
    jitter: usize,
    /// The newest arrival tick and how many frames came in it.
    in_tick: (u64, usize),
    /// The capture tick given to the newest frame.
    last_capture: Option<u64>,
    /// The mean squared error per image coordinate of the chosen ages' pairs, forgotten by
    /// [`RESIDUAL_FORGETTING`] a frame: the noise actually seen, when it exceeds the model's.
    residual_var: f64,
    /// Real time: where in their tick the frames arrive (from the lock on).
    phase: Option<ArrivalPhase>,
    /// The start of the round of exploratory moves whose frames showed fewer than N moves
    /// before the robot held still: that round gives no lock.
    missed: Option<u64>,
    /// Frames given their capture tick, waiting to be taken.
    ready: VecDeque<FrameFeatures<M>>,
}

impl<const M: usize, const N: usize> FrameAgeEstimator<M, N> {
    /// An estimator of ages 0 … `max_age` (at most [`MAX_AGE`]).
    pub fn new(config: AgeConfig, max_age: usize) -> Self {
        let max_age = max_age.min(MAX_AGE);
        let keep = max_age + 2 * N + 8;
        Self {
            config,
            max_age,
            unlocked: VecDeque::with_capacity(keep),
            reference: None,
            age: 0,
            base: 0,
            jitter: 0,
            in_tick: (u64::MAX, 0),
            last_capture: None,
            residual_var: 0.0,
            phase: None,
            missed: None,
            ready: VecDeque::with_capacity(keep),
        }
    }

    /// Whether the ages are locked.
    pub fn locked(&self) -> bool {
        self.reference.is_some()
    }

    /// Whether the frames of the round of exploratory moves that began at tick `start` showed
    /// fewer than N moves and then the robot holding still (real time): nothing will lock on
    /// that round, and another can begin at once.
    pub fn missed_moves(&self, start: u64) -> bool {
        self.missed == Some(start)
    }

    /// The newest frame's estimated age, ticks, once locked.
    pub fn age(&self) -> Option<usize> {
        self.locked().then_some(self.age)
    }

    /// Takes a frame that arrived at tick `arrival` (its own `seq` is ignored). `jacobian` is
    /// the current Ĵ once servoing (`None` while exploring), `odometry` the readings so far.
    /// The frames whose capture tick is known come out of [`Self::pop_ready`] with `seq` set to
    /// it, in order: this one, or, at the lock, every kept frame.
    ///
    /// `moves_from` is the tick at which a round of N exploratory moves began, while one is
    /// under way: the robot stood still before it, made one move a tick, and holds still after
    /// it, so its image shows N + 1 still poses with one frame each between them, whatever the
    /// delay and its jitter ([`Self::lock_on_moves`]).
    pub fn take(
        &mut self,
        frame: &FrameFeatures<M>,
        arrival: u64,
        jacobian: Option<&SMatrix<f64, M, N>>,
        moves_from: Option<u64>,
        odometry: &OdometryRing<N>,
    ) {
        self.in_tick = match self.in_tick {
            (tick, n) if tick == arrival => (tick, n + 1),
            _ => (arrival, 1),
        };
        self.jitter = self.jitter.max(self.in_tick.1 - 1).min(MAX_JITTER);
        if self.reference.is_none() {
            if self.unlocked.len() == self.unlocked.capacity() {
                self.unlocked.pop_front();
            }
            self.unlocked.push_back((arrival, *frame));
            // Frames that carry their arrival times (real time) lock on the moves alone while
            // a round of them is under way: the candidates' scores assume one age for all the
            // kept frames, and the captures of a jittered link's frames that this gets wrong
            // would anchor the arrival phase a fraction of a tick off.
            let locked = match moves_from {
                Some(start) => self.lock_on_moves(start, odometry) || frame.arrival.is_some(),
                None => false,
            };
            // While a round of moves is under way the ages lock on its moves alone: the frames
            // of the robot holding still before them fit every age that stillness allows, and
            // the candidates' scores would take one of them a frame before the moves show.
            if !locked && moves_from.is_none() {
                self.try_lock(odometry);
            }
            return;
        }
        let robot = frame.robot.filter(crate::all_finite);
        if let (Some(j), Some(f)) = (jacobian, robot) {
            self.follow(arrival, frame.arrival, &f, j, odometry);
        } else if let Some(f) = robot.filter(|_| self.reference.is_some()) {
            // Exploring still (no Ĵ yet): the locked base holds, and the arrival phase (real
            // time) places the frame within its window.
            let last = self.last_capture;
            let threshold = self.move_threshold();
            if let (Some(phase), Some(arrived)) = (self.phase.as_mut(), frame.arrival) {
                let base = self.base;
                // Whether the image moved since the frame before, and where the odometry had
                // the robot at that frame's capture: a place where the odometry moved since,
                // for an image that did not (or the other way round), costs PHASE_COST_CAP, a
                // clear misfit (the robot holds still but for the moves, so this needs no Ĵ).
                let before = self.reference.map(|r| {
                    let capture = r.arrival as i64 - self.age as i64;
                    (
                        (f - r.image).norm() > threshold,
                        Self::position(odometry, capture),
                    )
                });
                // A place at or before the frame given out last costs ORDER_COST: that frame's
                // capture was wrong, or this one's is.
                let fits = |o: usize| {
                    let capture = arrival as i64 - (base + o) as i64;
                    let out_of_order = last.is_some_and(|l| capture <= l as i64);
                    let misfit = match (before, Self::position(odometry, capture)) {
                        (Some((image_moved, Some(p0))), Some(p)) => image_moved != (p != p0),
                        _ => false,
                    };
                    phase.cost(arrived, arrival, o)
                        + if out_of_order { ORDER_COST } else { 0.0 }
                        + if misfit { PHASE_COST_CAP } else { 0.0 }
                };
                let offset = (0..=self.jitter.min(self.max_age - base))
                    .filter(|&o| causal(arrival, base + o, arrived))
                    .min_by(|&a, &b| fits(a).total_cmp(&fits(b)))
                    .unwrap_or(0);
                phase.update(arrived, arrival, offset);
                self.age = base + offset;
                let belief = self.belief_around(self.age, base, JITTER_PRIOR);
                if let Some(reference) = self.reference.as_mut() {
                    reference.belief = belief;
                }
            }
            if let Some(reference) = self.reference.as_mut() {
                reference.arrival = arrival;
                reference.image = f;
            }
        }
        self.release(arrival, frame);
    }

    /// The next frame whose capture tick is known, oldest first.
    pub fn pop_ready(&mut self) -> Option<FrameFeatures<M>> {
        self.ready.pop_front()
    }

    /// Forgets the lock and every kept frame.
    pub fn reset(&mut self) {
        self.unlocked.clear();
        self.ready.clear();
        self.reference = None;
        self.age = 0;
        self.base = 0;
        self.jitter = 0;
        self.in_tick = (u64::MAX, 0);
        self.last_capture = None;
        self.residual_var = 0.0;
        self.phase = None;
        self.missed = None;
    }

    /// The frame arrived at `arrival`, given the current age, as ready (unless that would not
    /// be after the frame before: frames come in capture order).
    fn release(&mut self, arrival: u64, frame: &FrameFeatures<M>) {
        if let Some(capture) = arrival.checked_sub(self.age as u64) {
            self.push_ready(capture, frame);
        }
    }

    /// The frame, captured at `capture`, as ready, if that is after the frame before (frames
    /// come in capture order). True if it was.
    fn push_ready(&mut self, capture: u64, frame: &FrameFeatures<M>) -> bool {
        if self.last_capture.is_some_and(|last| capture <= last) {
            return false;
        }
        self.last_capture = Some(capture);
        self.ready.push_back(FrameFeatures {
            seq: capture,
            ..*frame
        });
        true
    }

    /// A belief over (base, age) states: `age` and `base` certain up to `neighbours` for
    /// either a tick off and [`LOCK_PRIOR`] for further, a state as likely as the less likely
    /// of its age and its base (without jitter the two are one: a belief over ages).
    fn belief_around(&self, age: usize, base: usize, neighbours: f64) -> Belief {
        let prior = |x: usize, at: usize| match x.abs_diff(at) {
            0 => 0.0,
            1 => neighbours,
            _ => LOCK_PRIOR,
        };
        let mut belief = [[f64::NEG_INFINITY; MAX_JITTER + 1]; MAX_AGE + 1];
        for (b, row) in belief.iter_mut().enumerate().take(self.max_age + 1) {
            for (o, state) in row.iter_mut().enumerate().take(self.jitter + 1) {
                if b + o <= self.max_age {
                    *state = prior(b + o, age).min(prior(b, base));
                }
            }
        }
        belief
    }

    /// How far the robot's image moves between two frames before it moved ([`MOVE_SIGMAS`]
    /// noise sigmas of an image change), px.
    fn move_threshold(&self) -> f64 {
        MOVE_SIGMAS * std::f64::consts::SQRT_2 * self.config.pixel_sigma_px
    }

    /// The odometry at candidate capture tick `capture` (before the first tick, the robot
    /// stood at the first reading).
    fn position(odometry: &OdometryRing<N>, capture: i64) -> Option<SVector<f64, N>> {
        odometry.get(capture.max(0) as u64)
    }

    /// The lock score of age `d` over the kept frames ([0, 2], lower is better) and the mean
    /// squared error per image coordinate that the best linear map leaves, or `None` when the
    /// odometry of a candidate capture is no longer kept.
    fn lock_score(&self, d: usize, odometry: &OdometryRing<N>) -> Option<(f64, f64)> {
        let mut sff = SMatrix::<f64, M, M>::zeros();
        let mut spp = SMatrix::<f64, N, N>::zeros();
        let mut sfp = SMatrix::<f64, M, N>::zeros();
        let mut prev: Option<(SVector<f64, N>, SVector<f64, M>)> = None;
        let mut pairs = 0usize;
        for (arrival, frame) in &self.unlocked {
            let Some(f) = frame.robot.filter(crate::all_finite) else {
                continue;
            };
            let p = Self::position(odometry, *arrival as i64 - d as i64)?;
            if let Some((p0, f0)) = prev {
                let (dp, df) = (p - p0, f - f0);
                sff += df * df.transpose();
                spp += dp * dp.transpose();
                sfp += df * dp.transpose();
                pairs += 1;
            }
            prev = Some((p, f));
        }
        let (tf, tp) = (sff.trace(), spp.trace());
        if tp <= f64::MIN_POSITIVE {
            // Every motion paired with stillness.
            return Some((2.0, f64::INFINITY));
        }
        let unexplained = (tf - explained(&spp, &sfp)?).max(0.0);
        let rf = unexplained / tf;
        let rp = (tp - explained(&sff, &sfp.transpose())?).max(0.0) / tp;
        let mse = unexplained / (pairs.max(1) * M) as f64;
        Some(((rf + rp).min(2.0), mse)).filter(|(s, _)| s.is_finite())
    }

    /// Locks on a round of N exploratory moves that began at tick `start`: among the robot's
    /// frames that arrived since, the first N in a row that each moved (by more than
    /// [`MOVE_SIGMAS`] noise sigmas of an image change) are the frames of the N ticks at which
    /// the odometry moved (start + 1 … start + N, or later by up to [`MAX_LATE_MOVE`] ticks
    /// when the robot executed the first move late), the one before them that of the tick
    /// before, and those after them follow one a tick. True if it locked. Unlike the
    /// candidates' scores this needs no constant delay: a jitter that brings two frames in one
    /// tick changes nothing. A frame of the moves that was lost merges two moves into one,
    /// and nothing is locked on that round; where the frames carry arrival times, two still
    /// frames in a row after fewer than N moves (more than one stale exposure explains) mark
    /// the round missed ([`Self::missed_moves`]), so that the next one need not wait for the
    /// longest delay.
    fn lock_on_moves(&mut self, start: u64, odometry: &OdometryRing<N>) -> bool {
        let threshold = self.move_threshold();
        let robot = |(arrival, frame): &Arrival<M>| {
            (*arrival >= start)
                .then_some(frame.robot)
                .flatten()
                .filter(crate::all_finite)
        };
        // The last frame before the first that moved, and how many moved in a row since.
        let (mut first, mut in_a_row) = (None, 0);
        // The frames between two moves that did not move (bit i: the i-th shown): each repeats
        // the pose before it, a stale frame (real time: the robot made that move after the
        // exposure; the odometry says it moved at every tick of the round).
        let mut repeats = 0u64;
        let mut prev: Option<SVector<f64, M>> = None;
        // Frames in a row that did not move, since the first that did.
        let mut stills = 0;
        // Lock-step: a frame came after the N that moved, so the run is known not to be longer
        // (or, if it is, whether its first was noise); and the image changes of the run's first
        // frame and the least of the others'.
        let mut after = false;
        let (mut first_change, mut rest_change) = (0.0, f64::INFINITY);
        let shown = || {
            self.unlocked
                .iter()
                .filter_map(move |entry| Some((entry, robot(entry)?)))
        };
        for (i, ((_, frame), image)) in shown().enumerate() {
            let change = prev.map_or(0.0, |p| (image - p).norm());
            let moved = change > threshold;
            prev = Some(image);
            let timed = frame.arrival.is_some();
            stills = if moved { 0 } else { stills + 1 };
            match first {
                None if moved => {
                    (first, in_a_row) = (Some(i - 1), 1);
                    (first_change, rest_change) = (change, f64::INFINITY);
                }
                Some(_) if in_a_row < N && moved => {
                    in_a_row += 1;
                    rest_change = rest_change.min(change);
                }
                Some(_) if in_a_row < N && timed && stills > 1 => {
                    // A stale exposure repeats one pose once; the robot holds after its moves.
                    self.missed = Some(start);
                    return false;
                }
                Some(_) if in_a_row < N && timed && i < 64 => repeats |= 1 << i,
                // Fewer than N moved in a row (pixel noise over a threshold while the robot
                // still held, waiting for its first frame; or a lost frame): not the moves.
                Some(_) if in_a_row < N => (first, in_a_row) = (None, 0),
                // More than N in a row, the first a fraction of the others: pixel noise over
                // the threshold while the robot held still, waiting for its first frame; the
                // moves are the N after it.
                Some(f)
                    if !timed
                        && !after
                        && moved
                        && first_change < 0.5 * rest_change.min(change) =>
                {
                    first = Some(f + 1);
                    (first_change, rest_change) = (rest_change, change);
                }
                Some(_) if !timed => {
                    after = true;
                    break;
                }
                _ => {}
            }
        }
        let repeat = |i: usize| i < 64 && (repeats >> i) & 1 == 1;
        let timed = self
            .unlocked
            .back()
            .is_some_and(|(_, f)| f.arrival.is_some());
        // After two or more still frames (the robot waiting for its first frame) pixel noise
        // may have passed the threshold once: lock-step then waits for the frame after the run.
        let sure = |f: &usize| after || timed || *f < 2;
        let Some(first) = first.filter(|f| in_a_row == N && sure(f)) else {
            return false;
        };
        // The moves as the odometry saw them: N ticks in a row from the first that moved (the
        // move of tick `start` shows at start + 1 unless the robot executed it late).
        let moved_at = |t: u64| {
            t.checked_sub(1)
                .and_then(|before| Some((odometry.get(t)?, odometry.get(before)?)))
                .is_some_and(|(p, p0)| p != p0)
        };
        let Some(first_move) = (start + 1..=start + 1 + MAX_LATE_MOVE).find(|&t| moved_at(t))
        else {
            return false;
        };
        if !(first_move..first_move + N as u64).all(moved_at) {
            return false;
        }
        // Frame `first` is the frame of the tick before the first move.
        let Some(oldest) = (first_move - 1).checked_sub(first as u64) else {
            return false;
        };
        let kept = std::mem::take(&mut self.unlocked);
        let mut newest = None;
        let mut youngest = usize::MAX;
        let mut latencies = Moments::default();
        let shown = kept.iter().filter(|entry| robot(entry).is_some());
        let moves_end = first + N + repeats.count_ones() as usize;
        for (index, (arrival, frame)) in shown.enumerate() {
            // One a tick, but never younger than it arrived; a repeat shows the pose of the
            // tick before its own (and is not given out again), and the frames after it keep
            // theirs.
            let capture = (oldest + index as u64 - repeat(index) as u64).min(*arrival);
            if self.push_ready(capture, frame) {
                newest = Some((*arrival, capture, frame.robot));
                youngest = youngest.min((arrival - capture) as usize);
                // The latencies of the frames whose captures are certain: the moves' and the
                // one before them.
                if let Some(arrived) = frame
                    .arrival
                    .filter(|_| (first..=moves_end).contains(&index))
                {
                    latencies.push(arrived - capture as f64);
                }
            }
        }
        self.unlocked = kept;
        self.unlocked.clear();
        let Some((arrival, capture, Some(image))) = newest else {
            return false;
        };
        self.age = (arrival - capture) as usize;
        // The window's base: the youngest age of the moves' frames (the ages they showed widen
        // the window too).
        self.jitter = self
            .jitter
            .max(self.age - youngest.min(self.age))
            .min(MAX_JITTER);
        self.base = youngest
            .min(self.age)
            .max(self.age.saturating_sub(self.jitter));
        self.time_window(&latencies);
        // The newest frame's age, with a tick either way as likely as a jitter makes it.
        self.reference = Some(Reference {
            arrival,
            image,
            belief: self.belief_around(self.age, self.base, JITTER_PRIOR),
        });
        true
    }

    /// At a lock, with the latencies (arrival − capture, ticks) of the frames given their
    /// captures: where the frames carry arrival times (real time), the jitter window is made
    /// as wide as it may be ([`MAX_JITTER`]) and centred on the ages those latencies make
    /// (a frame is taken at the first tick after it arrived, half a tick later on average),
    /// and the arrival phase is anchored there. The phase, not the window's edges, then tells
    /// the ages within it apart: the few frames of a lock need not show the window's width,
    /// nor where it begins.
    fn time_window(&mut self, latencies: &Moments) {
        let Some((mean, _)) = latencies.mean_var() else {
            return;
        };
        let width = MAX_JITTER.min(self.max_age);
        let centred = (mean + 0.5 - width as f64 / 2.0).round().max(0.0) as usize;
        let base = centred.min(self.max_age - width);
        // The newest frame's age stays within the window.
        self.base = base.max(self.age.saturating_sub(width)).min(self.age);
        self.jitter = width;
        self.phase = ArrivalPhase::at_lock(latencies, self.base, self.jitter);
    }

    /// Locks the ages once one candidate explains the kept frames' motion and no other comes
    /// close; every kept frame is then ready.
    fn try_lock(&mut self, odometry: &OdometryRing<N>) {
        let sigma = self.config.pixel_sigma_px.max(1e-6);
        let mut moved = 0.0f64;
        let mut prev: Option<SVector<f64, M>> = None;
        for f in self
            .unlocked
            .iter()
            .filter_map(|(_, f)| f.robot.filter(crate::all_finite))
        {
            if let Some(p) = prev {
                moved = moved.max((f - p).norm());
            }
            prev = Some(f);
        }
        if moved <= LOCK_MOTION_SIGMAS * std::f64::consts::SQRT_2 * sigma {
            return;
        }
        let mut scores = [f64::INFINITY; MAX_AGE + 1];
        let mut mse = [f64::INFINITY; MAX_AGE + 1];
        for d in 0..=self.max_age {
            (scores[d], mse[d]) = self
                .lock_score(d, odometry)
                .unwrap_or((f64::INFINITY, f64::INFINITY));
        }
        let (best, best_score) =
            scores
                .iter()
                .enumerate()
                .fold(
                    (0, f64::INFINITY),
                    |acc, (d, &s)| if s < acc.1 { (d, s) } else { acc },
                );
        let runner_up = scores
            .iter()
            .enumerate()
            .filter(|(d, _)| *d != best)
            .map(|(_, &s)| s)
            .fold(f64::INFINITY, f64::min);
        let clear = runner_up >= (best_score + LOCK_MARGIN).max(LOCK_RATIO * best_score);
        if !(best_score < LOCK_SCORE && clear) {
            return;
        }
        self.age = best;
        self.base = best;
        // The noise the still frames showed, the error floor to begin with.
        self.residual_var = mse[best];
        let kept = std::mem::take(&mut self.unlocked);
        let mut latencies = Moments::default();
        for (arrival, frame) in &kept {
            self.release(*arrival, frame);
            if let Some(arrived) = frame.arrival {
                latencies.push(arrived - *arrival as f64 + best as f64);
            }
        }
        self.time_window(&latencies);
        let belief = self.belief_around(self.age, self.base, LOCK_PRIOR);
        self.reference = kept.iter().rev().find_map(|(arrival, frame)| {
            frame
                .robot
                .filter(crate::all_finite)
                .map(|image| Reference {
                    arrival: *arrival,
                    image,
                    belief,
                })
        });
        self.unlocked = kept;
        self.unlocked.clear();
    }

    /// One Viterbi step over the pair (reference frame, this frame). The state is the jitter
    /// window's base b and the age d ∈ b … b + `jitter`: a base that changes costs −ln
    /// `change_prob` (and [`EXTRA_TICK_COST`] a further tick); within the window every age is
    /// as likely a priori (a jittered link brings ages that differ frame to frame, and a cost
    /// on each would drag the filter off the true ages whenever two frames share a tick). In
    /// real time, where the frame `arrived` at a known time, each state also costs its misfit
    /// of the arrival phase ([`ArrivalPhase::cost`]), which tells the ages within the window
    /// apart.
    fn follow(
        &mut self,
        arrival: u64,
        arrived: Option<f64>,
        image: &SVector<f64, M>,
        jacobian: &SMatrix<f64, M, N>,
        odometry: &OdometryRing<N>,
    ) {
        let Some(reference) = self.reference else {
            return;
        };
        let cfg = self.config;
        let change_cost = -cfg.change_prob.clamp(1e-12, 0.5).ln();
        let var_px = 2.0 * cfg.pixel_sigma_px * cfg.pixel_sigma_px + 1e-9;
        let df = image - reference.image;
        let ages = self.max_age + 1;
        // The reference frame's candidate captures and their odometry, once.
        let mut before: [Option<(i64, SVector<f64, N>)>; MAX_AGE + 1] = [None; MAX_AGE + 1];
        for (d0, slot) in before.iter_mut().enumerate().take(ages) {
            let capture0 = reference.arrival as i64 - d0 as i64;
            let possible = (0..=d0.min(MAX_JITTER))
                .any(|o0| reference.belief[d0 - o0][o0] != f64::NEG_INFINITY);
            if possible {
                *slot = Self::position(odometry, capture0).map(|p0| (capture0, p0));
            }
        }
        // The log-likelihood of each pair of ages (this frame's, the reference's) and its
        // squared error per coordinate.
        let mut log_l = [[f64::NEG_INFINITY; MAX_AGE + 1]; MAX_AGE + 1];
        let mut errors = [[0.0; MAX_AGE + 1]; MAX_AGE + 1];
        for d in 0..ages {
            let capture = arrival as i64 - d as i64;
            // Never captured after it arrived (real time: its arrival time says when).
            if capture < 0 || arrived.is_some_and(|a| !causal(arrival, d, a)) {
                continue;
            }
            let Some(p) = Self::position(odometry, capture) else {
                continue;
            };
            for (d0, slot) in before.iter().enumerate().take(ages) {
                let Some((capture0, p0)) = *slot else {
                    continue;
                };
                // Frames come in capture order. In real time two may show one pose: a robot
                // whose tick came after the camera's exposure still stood where it was.
                if capture0 > capture || (capture0 == capture && arrived.is_none()) {
                    continue;
                }
                let predicted = jacobian * (p - p0);
                let rel = cfg.motion_rel * predicted.norm();
                let var = (var_px + rel * rel).max(self.residual_var);
                let e2 = (df - predicted).norm_squared();
                log_l[d][d0] = -0.5 * e2 / var - 0.5 * M as f64 * var.ln();
                errors[d][d0] = e2 / M as f64;
            }
        }
        // Evidence within EVIDENCE_DEAD_ZONE of the best pair's is none: under smooth motion
        // the ages a tick apart fit equally well but for small biases (Ĵ's error, the
        // noise's growth with the motion) that would add up frame by frame into a drift; a
        // delay that really changes misfits by far more.
        let most = log_l
            .iter()
            .flatten()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        for l in log_l.iter_mut().flatten().filter(|l| l.is_finite()) {
            *l = (*l + EVIDENCE_DEAD_ZONE).min(most);
        }
        // The arrival phase's misfit of each offset within the window (none in lock-step).
        // A state may also be a stale frame's: exposed a tick after the pose it shows, at
        // offset o − 1, for STALE_COST more. A frame given the reference's own capture can
        // only be stale (the camera exposes once a tick): it pays that cost whatever the
        // phase says of offset o.
        let mut phase_cost = [0.0; MAX_JITTER + 1];
        let mut stale_cost = [0.0; MAX_JITTER + 1];
        let mut stale = [false; MAX_JITTER + 1];
        if let (Some(phase), Some(arrived)) = (self.phase, arrived) {
            for o in 0..=self.jitter {
                let fresh = phase.cost(arrived, arrival, o);
                let exposed_later = o.checked_sub(1).map_or(f64::INFINITY, |e| {
                    phase.cost(arrived, arrival, e) + STALE_COST
                });
                phase_cost[o] = fresh.min(exposed_later);
                stale_cost[o] = exposed_later;
                stale[o] = exposed_later < fresh;
            }
        }
        let mut belief = [[f64::NEG_INFINITY; MAX_JITTER + 1]; MAX_AGE + 1];
        // Each state's best predecessor's squared error per coordinate, and whether the
        // frame is stale on that path.
        let mut error = [[0.0; MAX_JITTER + 1]; MAX_AGE + 1];
        let mut via_stale = [[false; MAX_JITTER + 1]; MAX_AGE + 1];
        for b in 0..ages {
            for o in 0..=self.jitter.min(self.max_age - b) {
                let d = b + o;
                for b0 in 0..ages {
                    for o0 in 0..=MAX_JITTER.min(self.max_age - b0) {
                        let prior = reference.belief[b0][o0];
                        let l = log_l[d][b0 + o0];
                        if prior == f64::NEG_INFINITY || l == f64::NEG_INFINITY {
                            continue;
                        }
                        let cost = match b.abs_diff(b0) {
                            0 => 0.0,
                            n => change_cost + EXTRA_TICK_COST * (n - 1) as f64,
                        };
                        let repeat = reference.arrival + d as u64 == arrival + (b0 + o0) as u64;
                        let phase = if repeat { stale_cost[o] } else { phase_cost[o] };
                        let score = prior - cost + l - phase;
                        if score > belief[b][o] {
                            belief[b][o] = score;
                            error[b][o] = errors[d][b0 + o0];
                            via_stale[b][o] = repeat || stale[o];
                        }
                    }
                }
            }
        }
        let best = belief
            .iter()
            .flatten()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        if !best.is_finite() {
            // No candidate fits the odometry kept: the age holds.
            self.reference = Some(Reference {
                arrival,
                image: *image,
                ..reference
            });
            return;
        }
        for b in belief.iter_mut().flatten().filter(|b| b.is_finite()) {
            *b = (*b - best).max(BELIEF_FLOOR);
        }
        // The best state; the current one on a tie (a still robot leaves it).
        let (mut base, mut offset) = (self.base, self.age - self.base);
        for (b, row) in belief.iter().enumerate() {
            for (o, &v) in row.iter().enumerate() {
                if v > belief[base][offset] + 1e-9 {
                    (base, offset) = (b, o);
                }
            }
        }
        (self.base, self.age) = (base, base + offset);
        if let (Some(phase), Some(arrived)) = (self.phase.as_mut(), arrived) {
            phase.update(arrived, arrival, offset - via_stale[base][offset] as usize);
        }
        self.residual_var = RESIDUAL_FORGETTING * self.residual_var
            + (1.0 - RESIDUAL_FORGETTING) * error[base][offset];
        self.reference = Some(Reference {
            arrival,
            image: *image,
            belief,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::delay::samples::OdometryReading;
    use nalgebra::{Matrix2, Vector2};
    use proptest::prelude::*;

    /// The robot's path: still until tick 5, the two exploratory moves, still until 10, then
    /// a circle of radius `radius` at `speed` mm a tick.
    fn path(k: u64, radius: f64, speed: f64) -> Vector2<f64> {
        let explored = Vector2::new(30.0, 30.0);
        match k {
            0..=5 => Vector2::zeros(),
            6 => Vector2::new(30.0, 0.0),
            7..=10 => explored,
            _ => {
                let phase = (k - 10) as f64 * speed / radius;
                explored + radius * Vector2::new(phase.sin(), 1.0 - phase.cos())
            }
        }
    }

    /// A deterministic noise in [−a, a] for tick `k` and coordinate `i`.
    fn noise(k: u64, i: u64, a: f64) -> f64 {
        let x = ((k * 7919 + i * 104_729) % 1000) as f64 / 1000.0;
        a * (2.0 * x - 1.0)
    }

    /// Runs `ticks` ticks of a camera `j` whose frame of tick c arrives at tick `arrival(c)`
    /// (non-decreasing: two can come in one tick), every frame numbered 0, the exploratory
    /// moves (from tick 5) told when `told_moves`; returns each taken frame as (arrival, true
    /// capture, estimated capture).
    fn run(
        j: Matrix2<f64>,
        arrival: impl Fn(u64) -> u64,
        ticks: u64,
        speed: f64,
        told_moves: bool,
    ) -> Vec<(u64, u64, u64)> {
        run_with(j, j, arrival, ticks, speed, told_moves)
    }

    /// [`run`] with the follower given `j_hat` for Ĵ.
    fn run_with(
        j: Matrix2<f64>,
        j_hat: Matrix2<f64>,
        arrival: impl Fn(u64) -> u64,
        ticks: u64,
        speed: f64,
        told_moves: bool,
    ) -> Vec<(u64, u64, u64)> {
        run_timed(j, j_hat, arrival, |_| None, ticks, speed, told_moves)
    }

    /// [`run_with`] with each frame of tick c stamped as arrived at `arrived(c)` (ticks).
    fn run_timed(
        j: Matrix2<f64>,
        j_hat: Matrix2<f64>,
        arrival: impl Fn(u64) -> u64,
        arrived: impl Fn(u64) -> Option<f64>,
        ticks: u64,
        speed: f64,
        told_moves: bool,
    ) -> Vec<(u64, u64, u64)> {
        run_shown(j, j_hat, arrival, arrived, |c| c, ticks, speed, told_moves)
    }

    /// [`run_timed`] with the exposure of tick c showing the pose of tick `shows(c)` (c, or
    /// c − 1 where the robot's tick came after the exposure), the frame's true capture.
    #[allow(clippy::too_many_arguments)]
    fn run_shown(
        j: Matrix2<f64>,
        j_hat: Matrix2<f64>,
        arrival: impl Fn(u64) -> u64,
        arrived: impl Fn(u64) -> Option<f64>,
        shows: impl Fn(u64) -> u64,
        ticks: u64,
        speed: f64,
        told_moves: bool,
    ) -> Vec<(u64, u64, u64)> {
        let mut ages = FrameAgeEstimator::<2, 2>::new(AgeConfig::default(), 16);
        let mut odometry = OdometryRing::<2>::new(64);
        let mut out = Vec::new();
        let mut next = 0u64;
        for k in 0..ticks {
            odometry.push(OdometryReading {
                seq: k,
                position: path(k, 400.0, speed),
            });
            while arrival(next) <= k {
                let exposure = next;
                next += 1;
                let c = shows(exposure);
                let f = j * path(c, 400.0, speed)
                    + Vector2::new(320.0 + noise(c, 0, 0.5), 240.0 + noise(c, 1, 0.5));
                // The true capture rides in the target's place, which the estimator never
                // reads.
                let frame = FrameFeatures {
                    seq: 0,
                    robot: Some(f),
                    target: Some(Vector2::new(c as f64, 0.0)),
                    arrival: arrived(exposure),
                };
                let servoing = k >= 14;
                let moves_from = (told_moves && !servoing).then_some(5);
                ages.take(&frame, k, servoing.then_some(&j_hat), moves_from, &odometry);
                while let Some(f) = ages.pop_ready() {
                    let truth = f.target.map_or(u64::MAX, |t| t.x as u64);
                    out.push((k, truth, f.seq));
                }
            }
        }
        out
    }

    /// The most frames in a row given a capture other than their own.
    fn longest_wrong_run(out: &[(u64, u64, u64)]) -> usize {
        out.iter()
            .fold((0, 0), |(run, most), (_, c, e)| {
                let run = if c != e { run + 1 } else { 0 };
                (run, most.max(run))
            })
            .1
    }

    #[test]
    fn locks_on_the_exploratory_moves_and_follows_a_longer_delay_at_once() {
        let j = Matrix2::new(0.44, 0.05, -0.03, 0.31);
        // 3 ticks, then 5 from the frame of tick 40 on: ticks 43 and 44 bring nothing.
        let out = run(j, |c| c + if c < 40 { 3 } else { 5 }, 80, 15.0, false);
        let first = out.first().expect("locked");
        assert!(first.0 <= 5 + 3 + 2, "locked at tick {}", first.0);
        for &(arrival, truth, estimated) in &out {
            assert_eq!(estimated, truth, "the frame that arrived at tick {arrival}");
        }
        assert!(out.iter().any(|&(a, c, _)| a == 45 && c == 40));
    }

    /// The arrival tick of the frame of tick c whose age is drawn 2 or 3 ticks per frame, in
    /// capture order (a frame never overtakes the one before).
    fn jittered_arrival(c: u64) -> u64 {
        let age = |c: u64| 2 + (noise(c, 2, 1.0) > 0.0) as u64;
        (0..=c).map(|i| i + age(i)).max().unwrap_or(0)
    }

    #[test]
    fn the_moves_lock_a_jittered_delay_and_every_frame_gets_its_capture() {
        let j = Matrix2::new(0.44, 0.05, -0.03, 0.31);
        // 2 or 3 ticks, drawn per frame, in order: two frames often arrive in one tick.
        let arrival = jittered_arrival;
        let together = (0..60u64).filter(|&c| arrival(c) == arrival(c + 1)).count();
        assert!(together >= 3, "{together} pairs of frames share a tick");
        let out = run(j, arrival, 60, 15.0, true);
        assert!(out.first().is_some_and(|f| f.0 <= 7 + 3 + 1), "{out:?}");
        assert!(out.len() >= 50, "{} frames taken", out.len());
        let wrong: Vec<_> = out.iter().filter(|(_, c, e)| c != e).collect();
        assert!(wrong.is_empty(), "{wrong:?}");
    }

    /// Slow smooth motion leaves ages a tick apart nearly as likely, and the small biases of
    /// a Ĵ 10 % off (and turned) must not add up into a drift over a long run: with ages
    /// jittered 2 or 3 ticks a frame, a frame given a wrong capture is one of at most 4 in a
    /// row, and 95 % keep their own. (Measured: 9 of 392 wrong; a filter that charges each
    /// change of age, as before the jitter window, drifted from tick 22 on and gave 350
    /// wrong.)
    #[test]
    fn a_jittered_delay_does_not_drift_over_a_long_smooth_run_with_a_biased_jacobian() {
        let j = Matrix2::new(0.44, 0.05, -0.03, 0.31);
        let turn = nalgebra::Rotation2::new(0.1);
        let j_hat = turn.matrix() * j * 0.9;
        let out = run_with(j, j_hat, jittered_arrival, 400, 4.0, true);
        assert!(out.len() >= 350, "{} frames taken", out.len());
        let wrong: Vec<_> = out.iter().filter(|(_, c, e)| c != e).collect();
        assert!(
            wrong.len() * 20 <= out.len(),
            "{} wrong: {wrong:?}",
            wrong.len()
        );
        let longest = longest_wrong_run(&out);
        assert!(longest <= 4, "{longest} wrong in a row: {wrong:?}");
    }

    /// A link of 30–50 ms at 20 ms ticks, in capture order: the frame of tick c arrives at
    /// c + 1.5 + u (u drawn in [0, 1) per frame, never before the frame before) and is taken
    /// at the first tick from then on.
    fn timed_arrival(c: u64) -> f64 {
        (0..=c)
            .map(|i| i as f64 + 1.5 + uniform(i))
            .fold(0.0, f64::max)
    }

    /// A number in [0, 1) drawn for `i` (splitmix64), independent from one `i` to the next.
    fn uniform(i: u64) -> f64 {
        let mut z = i.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) as f64 / 2f64.powi(64)
    }

    /// The jitter of [`timed_arrival`] over a long, slow, smooth run with a biased Ĵ: the
    /// motion tells ages a tick apart from one another only relatively, so without arrival
    /// times a run of frames a tick off goes unnoticed until the window's edge; where in its
    /// tick each frame arrived tells them apart.
    #[test]
    fn arrival_times_keep_every_jittered_frame_at_its_own_age() {
        let j = Matrix2::new(0.44, 0.05, -0.03, 0.31);
        let turn = nalgebra::Rotation2::new(0.1);
        let j_hat = turn.matrix() * j * 0.9;
        let taken = |c: u64| timed_arrival(c).ceil() as u64;
        let wrong = |out: &[(u64, u64, u64)]| out.iter().filter(|(_, c, e)| c != e).count();
        let blind = run_with(j, j_hat, taken, 400, 4.0, true);
        let timed = run_timed(j, j_hat, taken, |c| Some(timed_arrival(c)), 400, 4.0, true);
        eprintln!(
            "wrong: {} of {} without arrival times, {} of {} with",
            wrong(&blind),
            blind.len(),
            wrong(&timed),
            timed.len()
        );
        assert!(timed.len() >= 380, "{} frames taken", timed.len());
        // A latency within a tenth of a tick of either end of the link's range reads as well
        // one tick the other way (1.45 for 2.45): the phase cannot place that frame, and the
        // motion, while the robot holds still or moves smoothly, may not either.
        for &(arrival, truth, given) in timed.iter().filter(|(_, c, e)| c != e) {
            let latency = timed_arrival(truth) - truth as f64;
            assert!(
                !(1.6..=2.4).contains(&latency),
                "the frame of tick {truth} (latency {latency:.3} ticks, taken at {arrival}) given {given}"
            );
        }
        assert!(wrong(&timed) * 100 <= timed.len(), "{timed:?}");
        // Measured: 17 of 385 wrong without arrival times, 2 of 393 with.
        assert!(wrong(&timed) * 4 <= wrong(&blind));
    }

    /// A busy machine's robot sometimes makes its tick after the camera's exposure, which then
    /// shows the pose of the tick before: the frame is stale, and may show the same pose as
    /// the frame before it. Such a frame keeps the age of its pose, the arrival phase that of
    /// its exposure, and nothing after it shifts. (Measured: 2 of 362 frames wrong, 4 before
    /// a frame given the previous frame's capture paid for being stale; at most two in a row.
    /// Before two frames could show one pose, the first stale frame shifted every
    /// frame after it a tick young: 353 of 384 wrong.)
    #[test]
    fn a_stale_frame_keeps_its_poses_age_and_shifts_nothing_after_it() {
        let j = Matrix2::new(0.44, 0.05, -0.03, 0.31);
        let turn = nalgebra::Rotation2::new(0.1);
        let j_hat = turn.matrix() * j * 0.9;
        let taken = |c: u64| timed_arrival(c).ceil() as u64;
        // One exposure in twelve, after the moves, drawn.
        let stale = |c: u64| c > 20 && uniform(c + 7777) < 1.0 / 12.0;
        let shows = |c: u64| if stale(c) { c - 1 } else { c };
        let staled = (0..400).filter(|&c| stale(c)).count();
        assert!(staled >= 20, "{staled} stale exposures");
        let out = run_shown(
            j,
            j_hat,
            taken,
            |c| Some(timed_arrival(c)),
            shows,
            400,
            8.0,
            true,
        );
        let wrong: Vec<_> = out.iter().filter(|(_, c, e)| c != e).collect();
        eprintln!(
            "{staled} stale exposures; {} of {} frames wrong: {wrong:?}",
            wrong.len(),
            out.len()
        );
        assert!(out.len() >= 350, "{} frames taken", out.len());
        assert!(wrong.len() * 50 <= out.len(), "{wrong:?}");
        let longest = longest_wrong_run(&out);
        assert!(longest <= 2, "{longest} wrong in a row: {wrong:?}");
    }

    /// A robot that holds still after its moves shows one pose in every frame: only the arrival
    /// phase then tells a frame's capture, and where the phase lies between two captures, the
    /// one before (the previous frame's) reads as likely as its own. A camera exposes once a
    /// tick, so a frame given the previous frame's capture is a stale one, and pays for it.
    /// (Measured: 184 of 187 frames given out, 3 a tick off; when such a frame paid nothing,
    /// 169 given out and 31 off.)
    #[test]
    fn a_still_robots_frames_are_each_given_their_own_capture() {
        let j = Matrix2::new(0.44, 0.05, -0.03, 0.31);
        let taken = |c: u64| timed_arrival(c).ceil() as u64;
        let out = run_timed(j, j, taken, |c| Some(timed_arrival(c)), 200, 0.0, true);
        let followed: Vec<_> = out.iter().filter(|(k, _, _)| *k >= 14).collect();
        let exposures = (0..200).filter(|&c| (14..200).contains(&taken(c))).count();
        let wrong: Vec<_> = followed.iter().filter(|(_, c, e)| c != e).collect();
        eprintln!(
            "{} of {exposures} frames given out, {} wrong: {wrong:?}",
            followed.len(),
            wrong.len()
        );
        assert!(followed.len() * 100 >= exposures * 97, "{followed:?}");
        assert!(wrong.len() * 100 <= followed.len() * 3, "{wrong:?}");
    }

    /// A stale frame among the exploratory moves' (the exposure of tick 7 shows the pose of
    /// tick 6, the robot's second move made after it) repeats the pose before it: the moves
    /// still lock, and at once, the repeat is not given out again, and every frame gets a
    /// capture at which the odometry had the robot where its image shows it. Before repeats
    /// were allowed, nothing locked on that round. The three frames of a lock also anchor the
    /// arrival phase a fraction of a tick off here (their latencies 1.67–1.83 ticks, the link's
    /// 1.5–2.5): with the phase alone, the still frames after the moves were given a tick
    /// young, and so was every frame after them (48 of 53), until the exploring branch checked
    /// a still image against the odometry.
    #[test]
    fn a_stale_frame_among_the_moves_still_locks_them() {
        let j = Matrix2::new(0.44, 0.05, -0.03, 0.31);
        let taken = |c: u64| timed_arrival(c).ceil() as u64;
        let shows = |c: u64| if c == 7 { 6 } else { c };
        let out = run_shown(
            j,
            j,
            taken,
            |c| Some(timed_arrival(c)),
            shows,
            60,
            15.0,
            true,
        );
        assert!(out.first().is_some_and(|f| f.0 <= 7 + 3 + 1), "{out:?}");
        assert_eq!(out.iter().filter(|(_, c, _)| *c == 6).count(), 1, "{out:?}");
        assert!(out.len() >= 45, "{} frames taken", out.len());
        let pose = |c: u64| path(c, 400.0, 15.0);
        let misplaced: Vec<_> = out
            .iter()
            .filter(|(_, c, e)| pose(*c) != pose(*e))
            .collect();
        assert!(misplaced.is_empty(), "{misplaced:?}");
        let wrong = out.iter().filter(|(_, c, e)| c != e).count();
        assert!(wrong <= 1, "{wrong} given another capture: {out:?}");
    }

    #[test]
    fn a_still_robot_locks_nothing() {
        let j = Matrix2::new(0.44, 0.05, -0.03, 0.31);
        let mut ages = FrameAgeEstimator::<2, 2>::new(AgeConfig::default(), 16);
        let mut odometry = OdometryRing::<2>::new(64);
        for k in 0..40u64 {
            odometry.push(OdometryReading {
                seq: k,
                position: Vector2::zeros(),
            });
            let frame = FrameFeatures {
                seq: k,
                robot: Some(Vector2::new(noise(k, 0, 0.5), noise(k, 1, 0.5))),
                target: None,
                arrival: None,
            };
            ages.take(&frame, k, Some(&j), None, &odometry);
            assert!(ages.pop_ready().is_none(), "tick {k}");
        }
        assert!(!ages.locked() && ages.age().is_none());
    }

    proptest! {
        /// Any camera, any fixed delay up to 8 ticks, any speed on the circle: the ages lock
        /// within two frames of the second move and every frame then gets its own capture.
        #[test]
        fn every_frame_gets_its_capture_tick(
            h in 0u64..=8,
            a in 0.2f64..1.0,
            b in -0.3f64..0.3,
            c in -0.3f64..0.3,
            d in 0.2f64..1.0,
            speed in 5.0f64..40.0,
        ) {
            let j = Matrix2::new(a, b, c, d);
            prop_assume!(j.determinant().abs() > 0.05);
            let out = run(j, |c| c + h, 60, speed, false);
            prop_assert!(!out.is_empty());
            prop_assert!(out[0].0 <= 7 + h + 2, "locked at tick {}", out[0].0);
            for &(arrival, truth, estimated) in &out {
                prop_assert_eq!(estimated, truth, "arrival {}", arrival);
            }
        }
    }
}
