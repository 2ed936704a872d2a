//! Tracking a point that moves in the plane from noisy, irregular position measurements: three
//! Kalman motion models and a bank that forecasts with whichever of them has forecast best.
//!
//! * [`MotionModel::ConstantVelocity`]: state [x, y, vx, vy], white acceleration.
//! * [`MotionModel::ConstantAcceleration`]: state [x, y, vx, vy, ax, ay], white jerk.
//! * [`MotionModel::CoordinatedTurn`]: state [x, y, vx, vy, ω], constant speed on a circle of
//!   turn rate ω (an extended Kalman filter on the exact discretisation; Bar-Shalom, Li &
//!   Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, §11.7).
//!
//! Time is in ticks (measurements carry a tick number; gaps are allowed), positions in mm.
//! The [`ModelBank`] runs every enabled model on every measurement and scores each by the
//! error of the forecast it made `horizon` ticks before a measurement, normalised by that
//! measurement's covariance (what the delay compensation needs is exactly that forecast); the
//! best-scored model's forecast is the bank's.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

/// A motion model of the [`ModelBank`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionModel {
    /// Constant velocity (white-noise acceleration).
    ConstantVelocity,
    /// Constant acceleration (white-noise jerk).
    ConstantAcceleration,
    /// Coordinated turn: constant speed and turn rate.
    CoordinatedTurn,
}

impl MotionModel {
    /// Every model, in bank order (ties in score go to the earlier one).
    pub const ALL: [MotionModel; 3] = [
        MotionModel::ConstantVelocity,
        MotionModel::ConstantAcceleration,
        MotionModel::CoordinatedTurn,
    ];

    pub(crate) fn index(self) -> usize {
        self as usize
    }
}

/// Process noise and priors of the motion models (per tick, mm; configs may state them in
/// seconds, e.g. `cv_accel_mm2_s3`, turned into ticks of the period before they reach here).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionNoise {
    /// Constant velocity: acceleration spectral density, mm²/tick³.
    pub cv_accel: f64,
    /// Constant acceleration: jerk spectral density, mm²/tick⁵.
    pub ca_jerk: f64,
    /// Coordinated turn: acceleration spectral density, mm²/tick³.
    pub ct_accel: f64,
    /// Coordinated turn: turn-rate spectral density, rad²/tick³ (default 1e-7: a turn held
    /// at a near-constant rate, as a ring is; the bank's constant acceleration covers
    /// paths whose turn rate changes).
    pub ct_turn: f64,
    /// Prior σ of a new track's speed, mm/tick.
    pub speed_prior: f64,
    /// Prior σ of a new track's acceleration, mm/tick².
    pub accel_prior: f64,
    /// Prior σ of a new track's turn rate, rad/tick.
    pub turn_prior: f64,
    /// Forgetting factor of the forecast scores per measurement (0 < λ < 1).
    pub score_forgetting: f64,
}

impl Default for MotionNoise {
    fn default() -> Self {
        Self {
            cv_accel: 0.5,
            ca_jerk: 0.1,
            ct_accel: 0.001,
            ct_turn: 1e-7,
            speed_prior: 30.0,
            accel_prior: 2.0,
            turn_prior: 0.2,
            score_forgetting: 0.9,
        }
    }
}

/// A Gaussian state estimate of S components whose first two are the position.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Gaussian<const S: usize> {
    x: SVector<f64, S>,
    p: SMatrix<f64, S, S>,
}

impl<const S: usize> Gaussian<S> {
    /// A state at position `z` (covariance `r`), every other component zero with variance
    /// `prior[i]²`.
    fn at(z: &Vector2<f64>, r: &Matrix2<f64>, prior: [f64; S]) -> Self {
        let mut x = SVector::<f64, S>::zeros();
        x[0] = z.x;
        x[1] = z.y;
        let mut p = SMatrix::<f64, S, S>::from_diagonal(&SVector::from_fn(|i, _| prior[i].powi(2)));
        p.fixed_view_mut::<2, 2>(0, 0).copy_from(r);
        Self { x, p }
    }

    /// The Kalman update with a measurement `z` (covariance `r`) of the two state components
    /// from `at` (0: the position, 2: the velocity), in Joseph form. Returns false (and
    /// changes nothing) when the innovation covariance is singular or the result is not finite.
    fn update(&mut self, at: usize, z: &Vector2<f64>, r: &Matrix2<f64>) -> bool {
        let nu = z - self.x.fixed_rows::<2>(at);
        let Some(s_inv) = (self.p.fixed_view::<2, 2>(at, at) + r).try_inverse() else {
            return false;
        };
        let k: SMatrix<f64, S, 2> = self.p.fixed_columns::<2>(at) * s_inv;
        let mut ikh = SMatrix::<f64, S, S>::identity();
        let mut cols = ikh.fixed_columns_mut::<2>(at);
        cols -= k;
        let x = self.x + k * nu;
        let p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        let p = (p + p.transpose()) * 0.5;
        if !(crate::all_finite(&x) && crate::all_finite(&p)) {
            return false;
        }
        self.x = x;
        self.p = p;
        true
    }
}

/// Coefficients of the discretised white-noise process of an integrator chain with `order`
/// derivatives over `dt` (order 1: velocity driven by white acceleration; order 2:
/// acceleration driven by white jerk), as c[i][j] for derivative orders i, j.
fn chain_noise(order: usize, dt: f64) -> [[f64; 3]; 3] {
    let mut c = [[0.0; 3]; 3];
    // Q_ij = dt^(2·order + 1 − i − j) / ((order − i)! (order − j)! (2·order + 1 − i − j)).
    let fact = |n: usize| (1..=n).product::<usize>() as f64;
    for (i, row) in c.iter_mut().enumerate().take(order + 1) {
        for (j, v) in row.iter_mut().enumerate().take(order + 1) {
            let e = 2 * order + 1 - i - j;
            *v = dt.powi(e as i32) / (fact(order - i) * fact(order - j) * e as f64);
        }
    }
    c
}

/// One model's filter.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Filter {
    Cv(Gaussian<4>),
    Ca(Gaussian<6>),
    Ct(Gaussian<5>),
}

/// Below this |ω·dt| the turn's terms are taken from their series (the closed forms cancel).
const SMALL_TURN: f64 = 1e-3;

/// sin(ωT)/ω and (1 − cos ωT)/ω over T = `dt`, with their series near ω = 0.
fn turn_terms(w: f64, dt: f64) -> (f64, f64) {
    let a = w * dt;
    if a.abs() < SMALL_TURN {
        let a2 = a * a;
        (
            dt * (1.0 - a2 / 6.0 + a2 * a2 / 120.0),
            dt * a * (0.5 - a2 / 24.0 + a2 * a2 / 720.0),
        )
    } else {
        (a.sin() / w, (1.0 - a.cos()) / w)
    }
}

impl Filter {
    fn new(model: MotionModel, z: &Vector2<f64>, r: &Matrix2<f64>, n: &MotionNoise) -> Self {
        let (v, a, w) = (n.speed_prior, n.accel_prior, n.turn_prior);
        match model {
            MotionModel::ConstantVelocity => Filter::Cv(Gaussian::at(z, r, [0.0, 0.0, v, v])),
            MotionModel::ConstantAcceleration => {
                Filter::Ca(Gaussian::at(z, r, [0.0, 0.0, v, v, a, a]))
            }
            MotionModel::CoordinatedTurn => Filter::Ct(Gaussian::at(z, r, [0.0, 0.0, v, v, w])),
        }
    }

    /// Propagates mean and covariance `dt` ticks ahead.
    fn predict(&mut self, dt: f64, n: &MotionNoise) {
        match self {
            Filter::Cv(g) => {
                let mut f = SMatrix::<f64, 4, 4>::identity();
                f[(0, 2)] = dt;
                f[(1, 3)] = dt;
                g.x = f * g.x;
                g.p = f * g.p * f.transpose() + kron_noise::<4>(1, dt, n.cv_accel);
            }
            Filter::Ca(g) => {
                let mut f = SMatrix::<f64, 6, 6>::identity();
                for a in 0..2 {
                    f[(a, 2 + a)] = dt;
                    f[(a, 4 + a)] = dt * dt / 2.0;
                    f[(2 + a, 4 + a)] = dt;
                }
                g.x = f * g.x;
                g.p = f * g.p * f.transpose() + kron_noise::<6>(2, dt, n.ca_jerk);
            }
            Filter::Ct(g) => {
                let f = ct_jacobian(&g.x, dt);
                g.x = ct_mean(&g.x, dt);
                let mut q = SMatrix::<f64, 5, 5>::zeros();
                q.fixed_view_mut::<4, 4>(0, 0)
                    .copy_from(&kron_noise::<4>(1, dt, n.ct_accel));
                q[(4, 4)] = n.ct_turn * dt;
                g.p = f * g.p * f.transpose() + q;
            }
        }
    }

    fn update(&mut self, at: usize, z: &Vector2<f64>, r: &Matrix2<f64>) -> bool {
        match self {
            Filter::Cv(g) => g.update(at, z, r),
            Filter::Ca(g) => g.update(at, z, r),
            Filter::Ct(g) => g.update(at, z, r),
        }
    }

    /// The mean position `dt` ticks ahead (no covariance).
    fn position_after(&self, dt: f64) -> Vector2<f64> {
        match self {
            Filter::Cv(g) => Vector2::new(g.x[0] + dt * g.x[2], g.x[1] + dt * g.x[3]),
            Filter::Ca(g) => {
                let h = dt * dt / 2.0;
                Vector2::new(
                    g.x[0] + dt * g.x[2] + h * g.x[4],
                    g.x[1] + dt * g.x[3] + h * g.x[5],
                )
            }
            Filter::Ct(g) => ct_mean(&g.x, dt).fixed_rows::<2>(0).into_owned(),
        }
    }
}

/// The white-noise covariance of an integrator chain of `order` in both axes, for a state
/// laid out [x, y, ẋ, ẏ, (ẍ, ÿ)].
fn kron_noise<const S: usize>(order: usize, dt: f64, q: f64) -> SMatrix<f64, S, S> {
    let c = chain_noise(order, dt);
    let mut out = SMatrix::<f64, S, S>::zeros();
    for i in 0..=order {
        for j in 0..=order {
            for a in 0..2 {
                out[(2 * i + a, 2 * j + a)] = q * c[i][j];
            }
        }
    }
    out
}

/// The coordinated-turn mean `dt` ticks ahead.
fn ct_mean(x: &SVector<f64, 5>, dt: f64) -> SVector<f64, 5> {
    let (vx, vy, w) = (x[2], x[3], x[4]);
    let (s_w, c_w) = turn_terms(w, dt);
    let (s, c) = ((w * dt).sin(), (w * dt).cos());
    SVector::<f64, 5>::new(
        x[0] + s_w * vx - c_w * vy,
        x[1] + c_w * vx + s_w * vy,
        c * vx - s * vy,
        s * vx + c * vy,
        w,
    )
}

/// The Jacobian of [`ct_mean`] with respect to the state.
fn ct_jacobian(x: &SVector<f64, 5>, dt: f64) -> SMatrix<f64, 5, 5> {
    let (vx, vy, w) = (x[2], x[3], x[4]);
    let (s_w, c_w) = turn_terms(w, dt);
    let (s, c) = ((w * dt).sin(), (w * dt).cos());
    // d(sin(ωT)/ω)/dω and d((1 − cos ωT)/ω)/dω, with their series near ω = 0.
    let a = w * dt;
    let (ds, dc) = if a.abs() < SMALL_TURN {
        let a2 = a * a;
        (
            dt * dt * a * (-1.0 / 3.0 + a2 / 30.0),
            dt * dt * (0.5 - a2 / 8.0 + a2 * a2 / 144.0),
        )
    } else {
        (
            (dt * c * w - s) / (w * w),
            (dt * s * w - (1.0 - c)) / (w * w),
        )
    };
    let mut f = SMatrix::<f64, 5, 5>::identity();
    f[(0, 2)] = s_w;
    f[(0, 3)] = -c_w;
    f[(0, 4)] = ds * vx - dc * vy;
    f[(1, 2)] = c_w;
    f[(1, 3)] = s_w;
    f[(1, 4)] = dc * vx + ds * vy;
    f[(2, 2)] = c;
    f[(2, 3)] = -s;
    f[(2, 4)] = -dt * s * vx - dt * c * vy;
    f[(3, 2)] = s;
    f[(3, 3)] = c;
    f[(3, 4)] = dt * c * vx - dt * s * vy;
    f
}

/// How many forecasts per model the bank keeps (the longest horizon it scores, in ticks).
pub const MAX_HORIZON: usize = 32;

/// One model of the bank: its filter, its pending forecasts and its score.
#[derive(Debug, Clone)]
struct Member {
    model: MotionModel,
    filter: Option<Filter>,
    /// Forecasts of the position at a tick, by tick modulo [`MAX_HORIZON`].
    forecasts: [Option<(u64, Vector2<f64>)>; MAX_HORIZON],
    /// Exponentially forgotten mean of the normalised squared forecast errors.
    score: f64,
    /// How many forecasts have been scored.
    scored: u32,
}

/// The bank of motion models (see the module docs).
#[derive(Debug, Clone)]
pub struct ModelBank {
    noise: MotionNoise,
    members: [Member; 3],
    enabled: [bool; 3],
    /// Tick of the newest measurement.
    last: Option<u64>,
}

impl ModelBank {
    /// A bank of the given models (an empty list means every model).
    pub fn new(models: &[MotionModel], noise: MotionNoise) -> Self {
        let mut enabled = [models.is_empty(); 3];
        for m in models {
            enabled[m.index()] = true;
        }
        Self {
            noise,
            members: MotionModel::ALL.map(|model| Member {
                model,
                filter: None,
                forecasts: [None; MAX_HORIZON],
                score: 0.0,
                scored: 0,
            }),
            enabled,
            last: None,
        }
    }

    /// Forgets every track.
    pub fn reset(&mut self) {
        for m in &mut self.members {
            m.filter = None;
            m.forecasts = [None; MAX_HORIZON];
            m.score = 0.0;
            m.scored = 0;
        }
        self.last = None;
    }

    /// Tick of the newest measurement taken.
    pub fn last_tick(&self) -> Option<u64> {
        self.last
    }

    /// Takes a position measurement `z` (covariance `r`) at `tick`, and has each model
    /// forecast the position `horizon` ticks later (1 ≤ horizon ≤ [`MAX_HORIZON`]). A
    /// measurement not newer than the last, or not finite, is ignored.
    pub fn observe(&mut self, tick: u64, z: &Vector2<f64>, r: &Matrix2<f64>, horizon: u64) {
        if self.last.is_some_and(|l| tick <= l) || !crate::all_finite(z) || !crate::all_finite(r) {
            return;
        }
        let dt = self.last.map_or(0.0, |l| (tick - l) as f64);
        let r_inv = r.try_inverse().filter(crate::all_finite);
        let noise = self.noise;
        let forgetting = noise.score_forgetting.clamp(0.0, 1.0);
        for (m, on) in self.members.iter_mut().zip(self.enabled) {
            if !on {
                continue;
            }
            let slot = (tick % MAX_HORIZON as u64) as usize;
            if let (Some((at, forecast)), Some(r_inv)) = (m.forecasts[slot], r_inv)
                && at == tick
            {
                let e = z - forecast;
                let d2 = (e.transpose() * r_inv * e)[0];
                if d2.is_finite() {
                    m.score = forgetting * m.score + (1.0 - forgetting) * d2;
                    m.scored += 1;
                }
            }
            m.forecasts[slot] = None;
            match &mut m.filter {
                Some(f) => {
                    let before = *f;
                    f.predict(dt, &noise);
                    if !f.update(0, z, r) {
                        *f = before;
                    }
                }
                None => m.filter = Some(Filter::new(m.model, z, r, &noise)),
            }
            let h = horizon.clamp(1, MAX_HORIZON as u64);
            if let Some(f) = &m.filter {
                let at = tick + h;
                let forecast = f.position_after(h as f64);
                if crate::all_finite(&forecast) {
                    m.forecasts[(at % MAX_HORIZON as u64) as usize] = Some((at, forecast));
                }
            }
        }
        self.last = Some(tick);
    }

    /// Takes a measurement `v` (covariance `r`) of the velocity at the newest measurement's
    /// tick (mm/tick), e.g. from the image motion between two sightings.
    pub fn observe_velocity(&mut self, v: &Vector2<f64>, r: &Matrix2<f64>) {
        if !(crate::all_finite(v) && crate::all_finite(r)) {
            return;
        }
        for (m, on) in self.members.iter_mut().zip(self.enabled) {
            if let (true, Some(f)) = (on, &mut m.filter) {
                f.update(2, v, r);
            }
        }
    }

    /// The model whose forecasts have scored best so far (the first enabled one until any has
    /// been scored).
    pub fn best(&self) -> Option<MotionModel> {
        self.members
            .iter()
            .zip(self.enabled)
            .filter(|(m, on)| *on && m.filter.is_some())
            .map(|(m, _)| m)
            .reduce(|best, m| {
                let better = m.scored > 0 && (best.scored == 0 || m.score < best.score);
                if better { m } else { best }
            })
            .map(|m| m.model)
    }

    /// The forecast score of `model` (`None` until it has been scored).
    pub fn score(&self, model: MotionModel) -> Option<f64> {
        let m = &self.members[model.index()];
        (m.scored > 0).then_some(m.score)
    }

    /// The best model's position at `tick` and its motion over the tick after.
    pub fn predict(&self, tick: u64) -> Option<(Vector2<f64>, Vector2<f64>)> {
        let last = self.last?;
        let f = self.members[self.best()?.index()].filter.as_ref()?;
        let dt = tick as f64 - last as f64;
        let pos = f.position_after(dt);
        let next = f.position_after(dt + 1.0);
        (crate::all_finite(&pos) && crate::all_finite(&next)).then(|| (pos, next - pos))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bank(models: &[MotionModel]) -> ModelBank {
        ModelBank::new(models, MotionNoise::default())
    }

    fn circle(k: f64) -> Vector2<f64> {
        let w = 0.0628;
        Vector2::new(240.0 * (w * k).sin(), 480.0 + 240.0 * (1.0 - (w * k).cos()))
    }

    #[test]
    fn white_noise_coefficients_match_the_textbook() {
        let c = chain_noise(1, 2.0);
        assert!((c[0][0] - 8.0 / 3.0).abs() < 1e-12);
        assert!((c[0][1] - 2.0).abs() < 1e-12);
        assert!((c[1][1] - 2.0).abs() < 1e-12);
        let c = chain_noise(2, 1.0);
        assert!((c[0][0] - 1.0 / 20.0).abs() < 1e-12);
        assert!((c[0][1] - 1.0 / 8.0).abs() < 1e-12);
        assert!((c[0][2] - 1.0 / 6.0).abs() < 1e-12);
        assert!((c[2][2] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_turn_jacobian_is_the_derivative_of_the_turn() {
        for x in [
            SVector::<f64, 5>::new(1.0, 2.0, 10.0, -4.0, 0.07),
            SVector::<f64, 5>::new(1.0, 2.0, 10.0, -4.0, 0.0),
            SVector::<f64, 5>::new(-3.0, 0.5, -2.0, 7.0, -0.4),
        ] {
            for dt in [0.5, 1.0, 3.0] {
                let f = ct_jacobian(&x, dt);
                for j in 0..5 {
                    let mut d = SVector::<f64, 5>::zeros();
                    d[j] = 1e-6;
                    let num = (ct_mean(&(x + d), dt) - ct_mean(&(x - d), dt)) / 2e-6;
                    for i in 0..5 {
                        assert!(
                            (f[(i, j)] - num[i]).abs() < 1e-5,
                            "∂{i}/∂{j} at {x:?}, dt {dt}: {} vs {}",
                            f[(i, j)],
                            num[i]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_turn_is_predicted_exactly_by_the_turn_model() {
        let mut b = bank(&[MotionModel::CoordinatedTurn]);
        let r = Matrix2::identity() * 1e-4;
        for k in 0..40u64 {
            b.observe(k, &circle(k as f64), &r, 3);
        }
        let (pos, motion) = b.predict(45).unwrap();
        assert!(
            (pos - circle(45.0)).norm() < 0.05,
            "{pos} vs {}",
            circle(45.0)
        );
        assert!((motion - (circle(46.0) - circle(45.0))).norm() < 0.01);
    }

    #[test]
    fn the_bank_picks_the_model_that_forecasts_best() {
        // On a circle the turn model forecasts best; on a straight line with a constant
        // acceleration the acceleration model does.
        let r = Matrix2::identity() * 0.01;
        let mut b = bank(&[]);
        for k in 0..60u64 {
            b.observe(k, &circle(k as f64), &r, 5);
        }
        assert_eq!(b.best(), Some(MotionModel::CoordinatedTurn));
        let mut b = bank(&[]);
        for k in 0..60u64 {
            let t = k as f64;
            b.observe(k, &Vector2::new(0.05 * t * t, 3.0 * t), &r, 5);
        }
        assert_eq!(b.best(), Some(MotionModel::ConstantAcceleration));
        let (pos, _) = b.predict(65).unwrap();
        assert!((pos - Vector2::new(0.05 * 65.0 * 65.0, 195.0)).norm() < 0.5);
    }

    #[test]
    fn gaps_between_measurements_are_bridged() {
        let mut b = bank(&[MotionModel::ConstantVelocity]);
        let r = Matrix2::identity() * 1e-4;
        for k in (0..60u64).step_by(3) {
            b.observe(k, &Vector2::new(2.0 * k as f64, -(k as f64)), &r, 4);
        }
        let (pos, motion) = b.predict(60).unwrap();
        assert!((pos - Vector2::new(120.0, -60.0)).norm() < 1e-3);
        assert!((motion - Vector2::new(2.0, -1.0)).norm() < 1e-4);
    }

    #[test]
    fn stale_or_bad_measurements_change_nothing() {
        let mut b = bank(&[]);
        let r = Matrix2::identity();
        b.observe(5, &Vector2::new(1.0, 1.0), &r, 2);
        let before = b.predict(7);
        b.observe(5, &Vector2::new(9.0, 9.0), &r, 2);
        b.observe(4, &Vector2::new(9.0, 9.0), &r, 2);
        b.observe(6, &Vector2::new(f64::NAN, 9.0), &r, 2);
        b.observe(6, &Vector2::new(1.0, 1.0), &(r * f64::INFINITY), 2);
        assert_eq!(b.predict(7), before);
        assert_eq!(b.last_tick(), Some(5));
    }
}
