//! Online image-Jacobian estimators over feature dimension `M` and motion dimension `N`.
//!
//! Every estimator refines Ĵ from pairs (Δf, Δp) with Δf ≈ J Δp. All of them share the same
//! guards: an update whose ‖Δp‖ is below the configured minimum, or whose inputs are not finite,
//! is skipped; an update that would produce a non-finite Ĵ (or covariance) is rolled back. So no
//! estimator ever yields NaN or infinity.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// What happened to one (Δf, Δp) pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateOutcome {
    /// Ĵ was updated.
    Applied,
    /// ‖Δp‖ was below the minimum: nothing can be learned from it.
    SkippedSmallMotion,
    /// Δf or Δp had a non-finite entry.
    SkippedNonFinite,
    /// The update would have produced a non-finite estimate and was rolled back.
    RolledBack,
}

/// An online estimator of the image Jacobian J (M×N).
pub trait JacobianEstimator<const M: usize, const N: usize> {
    /// The current estimate Ĵ.
    fn jacobian(&self) -> &SMatrix<f64, M, N>;
    /// Restarts from the given Ĵ and the estimator's initial covariance.
    fn reset(&mut self, j0: SMatrix<f64, M, N>);
    /// Refines Ĵ with one pair Δf ≈ J Δp.
    fn update(&mut self, df: &SVector<f64, M>, dp: &SVector<f64, N>) -> UpdateOutcome;
}

fn gate<const M: usize, const N: usize>(
    df: &SVector<f64, M>,
    dp: &SVector<f64, N>,
    min_step: f64,
) -> Option<UpdateOutcome> {
    if !(crate::all_finite(df) && crate::all_finite(dp)) {
        return Some(UpdateOutcome::SkippedNonFinite);
    }
    if !(dp.norm() >= min_step) || dp.norm() == 0.0 {
        return Some(UpdateOutcome::SkippedSmallMotion);
    }
    None
}

/// Broyden's rank-one update: Ĵ ← Ĵ + α (Δf − Ĵ Δp) Δpᵀ / (Δpᵀ Δp).
///
/// With α = 1 the secant condition Ĵ Δp = Δf holds after each update.
#[derive(Debug, Clone, PartialEq)]
pub struct BroydenEstimator<const M: usize, const N: usize> {
    j: SMatrix<f64, M, N>,
    alpha: f64,
    min_step: f64,
}

impl<const M: usize, const N: usize> BroydenEstimator<M, N> {
    /// A Broyden estimator with step `alpha` ∈ (0, 1] and minimum ‖Δp‖ `min_step`.
    pub fn new(j0: SMatrix<f64, M, N>, alpha: f64, min_step: f64) -> Self {
        Self {
            j: j0,
            alpha,
            min_step,
        }
    }
}

impl<const M: usize, const N: usize> JacobianEstimator<M, N> for BroydenEstimator<M, N> {
    fn jacobian(&self) -> &SMatrix<f64, M, N> {
        &self.j
    }

    fn reset(&mut self, j0: SMatrix<f64, M, N>) {
        self.j = j0;
    }

    fn update(&mut self, df: &SVector<f64, M>, dp: &SVector<f64, N>) -> UpdateOutcome {
        if let Some(skip) = gate(df, dp, self.min_step) {
            return skip;
        }
        let innovation = df - self.j * dp;
        let next = self.j + innovation * dp.transpose() * (self.alpha / dp.norm_squared());
        if !crate::all_finite(&next) {
            return UpdateOutcome::RolledBack;
        }
        self.j = next;
        UpdateOutcome::Applied
    }
}

/// Recursive least squares with forgetting factor λ (paper eq. 6–7, after Piepmeier et al. 2004):
///
/// Ĵ ← Ĵ + (Δf − Ĵ Δp) Δpᵀ P / (λ + Δpᵀ P Δp),
/// P ← (P − P Δp Δpᵀ P / (λ + Δpᵀ P Δp)) / λ.
///
/// The robot features have no explicit time dependence (the camera is static), so the paper's
/// term ∂f/∂t·T is zero here. With λ < 1 and poor excitation P grows; its trace is capped at
/// `p_cap` × trace(P₀) to bound that wind-up.
#[derive(Debug, Clone, PartialEq)]
pub struct RlsEstimator<const M: usize, const N: usize> {
    j: SMatrix<f64, M, N>,
    p: SMatrix<f64, N, N>,
    p0: f64,
    lambda: f64,
    min_step: f64,
    p_cap: f64,
}

impl<const M: usize, const N: usize> RlsEstimator<M, N> {
    /// An RLS estimator with forgetting factor `lambda` ∈ (0, 1], covariance P₀ = `p0`·I (mm⁻²) and
    /// minimum ‖Δp‖ `min_step`.
    pub fn new(j0: SMatrix<f64, M, N>, lambda: f64, p0: f64, min_step: f64) -> Self {
        Self {
            j: j0,
            p: SMatrix::identity() * p0,
            p0,
            lambda,
            min_step,
            p_cap: 1.0,
        }
    }

    /// The current covariance P.
    pub fn covariance(&self) -> &SMatrix<f64, N, N> {
        &self.p
    }
}

impl<const M: usize, const N: usize> JacobianEstimator<M, N> for RlsEstimator<M, N> {
    fn jacobian(&self) -> &SMatrix<f64, M, N> {
        &self.j
    }

    fn reset(&mut self, j0: SMatrix<f64, M, N>) {
        self.j = j0;
        self.p = SMatrix::identity() * self.p0;
    }

    fn update(&mut self, df: &SVector<f64, M>, dp: &SVector<f64, N>) -> UpdateOutcome {
        if let Some(skip) = gate(df, dp, self.min_step) {
            return skip;
        }
        let p_dp = self.p * dp;
        let denom = self.lambda + dp.dot(&p_dp);
        let innovation = df - self.j * dp;
        let j = self.j + innovation * p_dp.transpose() / denom;
        let mut p = (self.p - p_dp * p_dp.transpose() / denom) / self.lambda;
        // Keep P symmetric and bounded.
        p = (p + p.transpose()) * 0.5;
        let cap = self.p_cap * self.p0 * N as f64;
        let trace = p.trace();
        if trace > cap {
            p *= cap / trace;
        }
        if !(crate::all_finite(&j) && crate::all_finite(&p) && trace > 0.0) {
            return UpdateOutcome::RolledBack;
        }
        self.j = j;
        self.p = p;
        UpdateOutcome::Applied
    }
}

/// A Kalman filter on vec(J) with a random-walk model: vec(J)ₖ = vec(J)ₖ₋₁ + w, w ~ N(0, q·I),
/// and measurement Δf = J Δp + v, v ~ N(0, r·I).
///
/// With P₀ = p0·I, Q = q·I and R = r·I the covariance of vec(J) stays I_M ⊗ P (every row of J
/// sees the same regressor Δp with independent, equal noise), so the filter is carried exactly
/// with one N×N matrix P shared by the M rows. Q is added once per applied update; the
/// covariance update uses Joseph's form.
#[derive(Debug, Clone, PartialEq)]
pub struct KalmanEstimator<const M: usize, const N: usize> {
    j: SMatrix<f64, M, N>,
    p: SMatrix<f64, N, N>,
    p0: f64,
    q: f64,
    r: f64,
    min_step: f64,
}

impl<const M: usize, const N: usize> KalmanEstimator<M, N> {
    /// A Kalman estimator with process noise `q` ((px/mm)² per update), measurement noise `r`
    /// (px²), initial covariance `p0` ((px/mm)²) and minimum ‖Δp‖ `min_step`.
    pub fn new(j0: SMatrix<f64, M, N>, q: f64, r: f64, p0: f64, min_step: f64) -> Self {
        Self {
            j: j0,
            p: SMatrix::identity() * p0,
            p0,
            q,
            r,
            min_step,
        }
    }

    /// The per-row covariance P (vec(J) has covariance I_M ⊗ P).
    pub fn covariance(&self) -> &SMatrix<f64, N, N> {
        &self.p
    }
}

impl<const M: usize, const N: usize> JacobianEstimator<M, N> for KalmanEstimator<M, N> {
    fn jacobian(&self) -> &SMatrix<f64, M, N> {
        &self.j
    }

    fn reset(&mut self, j0: SMatrix<f64, M, N>) {
        self.j = j0;
        self.p = SMatrix::identity() * self.p0;
    }

    fn update(&mut self, df: &SVector<f64, M>, dp: &SVector<f64, N>) -> UpdateOutcome {
        if let Some(skip) = gate(df, dp, self.min_step) {
            return skip;
        }
        let p_pred = self.p + SMatrix::<f64, N, N>::identity() * self.q;
        let p_dp = p_pred * dp;
        let s = dp.dot(&p_dp) + self.r;
        let gain = p_dp / s;
        let innovation = df - self.j * dp;
        let j = self.j + innovation * gain.transpose();
        let a = SMatrix::<f64, N, N>::identity() - gain * dp.transpose();
        let mut p = a * p_pred * a.transpose() + gain * gain.transpose() * self.r;
        p = (p + p.transpose()) * 0.5;
        if !(crate::all_finite(&j) && crate::all_finite(&p)) {
            return UpdateOutcome::RolledBack;
        }
        self.j = j;
        self.p = p;
        UpdateOutcome::Applied
    }
}

/// Which base estimator to use, with its parameters (the `[estimator]` config section).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EstimatorSpec {
    /// Broyden's update with step `alpha` ∈ (0, 1].
    Broyden {
        /// Step size α.
        alpha: f64,
    },
    /// Recursive least squares (paper eq. 6–7).
    Rls {
        /// Forgetting factor λ ∈ (0, 1].
        lambda: f64,
        /// Initial covariance P₀ = p0·I, mm⁻².
        p0: f64,
    },
    /// Kalman filter on vec(J).
    Kalman {
        /// Random-walk process noise per update, (px/mm)².
        q: f64,
        /// Measurement noise of Δf, px².
        r: f64,
        /// Initial covariance, (px/mm)².
        p0: f64,
    },
}

impl EstimatorSpec {
    /// The short name: `broyden`, `rls` or `kalman`.
    pub fn name(&self) -> &'static str {
        match self {
            EstimatorSpec::Broyden { .. } => "broyden",
            EstimatorSpec::Rls { .. } => "rls",
            EstimatorSpec::Kalman { .. } => "kalman",
        }
    }

    /// Builds the estimator with initial Ĵ `j0` and minimum ‖Δp‖ `min_step`.
    pub fn build<const M: usize, const N: usize>(
        &self,
        j0: SMatrix<f64, M, N>,
        min_step: f64,
    ) -> BaseEstimator<M, N> {
        match *self {
            EstimatorSpec::Broyden { alpha } => {
                BaseEstimator::Broyden(BroydenEstimator::new(j0, alpha, min_step))
            }
            EstimatorSpec::Rls { lambda, p0 } => {
                BaseEstimator::Rls(RlsEstimator::new(j0, lambda, p0, min_step))
            }
            EstimatorSpec::Kalman { q, r, p0 } => {
                BaseEstimator::Kalman(KalmanEstimator::new(j0, q, r, p0, min_step))
            }
        }
    }
}

/// Any of the base estimators, dispatched statically.
#[derive(Debug, Clone, PartialEq)]
pub enum BaseEstimator<const M: usize, const N: usize> {
    /// See [`BroydenEstimator`].
    Broyden(BroydenEstimator<M, N>),
    /// See [`RlsEstimator`].
    Rls(RlsEstimator<M, N>),
    /// See [`KalmanEstimator`].
    Kalman(KalmanEstimator<M, N>),
}

impl<const M: usize, const N: usize> JacobianEstimator<M, N> for BaseEstimator<M, N> {
    fn jacobian(&self) -> &SMatrix<f64, M, N> {
        match self {
            BaseEstimator::Broyden(e) => e.jacobian(),
            BaseEstimator::Rls(e) => e.jacobian(),
            BaseEstimator::Kalman(e) => e.jacobian(),
        }
    }

    fn reset(&mut self, j0: SMatrix<f64, M, N>) {
        match self {
            BaseEstimator::Broyden(e) => e.reset(j0),
            BaseEstimator::Rls(e) => e.reset(j0),
            BaseEstimator::Kalman(e) => e.reset(j0),
        }
    }

    fn update(&mut self, df: &SVector<f64, M>, dp: &SVector<f64, N>) -> UpdateOutcome {
        match self {
            BaseEstimator::Broyden(e) => e.update(df, dp),
            BaseEstimator::Rls(e) => e.update(df, dp),
            BaseEstimator::Kalman(e) => e.update(df, dp),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, SMatrix, Vector2};
    use proptest::prelude::*;

    fn motions() -> Vec<Vector2<f64>> {
        (0..40)
            .map(|i| {
                let a = i as f64 * 0.7;
                Vector2::new(15.0 * a.cos(), 12.0 * (1.3 * a).sin() + 3.0)
            })
            .collect()
    }

    fn true_j() -> Matrix2<f64> {
        Matrix2::new(0.42, -0.07, 0.05, -0.31)
    }

    #[test]
    fn rls_recovers_a_constant_jacobian_from_exact_data() {
        let mut est = RlsEstimator::<2, 2>::new(Matrix2::identity(), 1.0, 1e6, 1e-6);
        for dp in motions() {
            assert_eq!(est.update(&(true_j() * dp), &dp), UpdateOutcome::Applied);
        }
        assert!(
            (est.jacobian() - true_j()).norm() < 1e-8,
            "{}",
            est.jacobian()
        );
    }

    #[test]
    fn rls_with_forgetting_recovers_a_constant_jacobian() {
        let mut est = RlsEstimator::<2, 2>::new(Matrix2::zeros(), 0.9, 1.0, 1e-6);
        for dp in motions().into_iter().cycle().take(400) {
            est.update(&(true_j() * dp), &dp);
        }
        assert!(
            (est.jacobian() - true_j()).norm() < 1e-9,
            "{}",
            est.jacobian()
        );
    }

    #[test]
    fn kalman_recovers_a_constant_jacobian_from_exact_data() {
        let mut est = KalmanEstimator::<2, 2>::new(Matrix2::identity(), 0.0, 1e-12, 1e3, 1e-6);
        for dp in motions() {
            assert_eq!(est.update(&(true_j() * dp), &dp), UpdateOutcome::Applied);
        }
        assert!(
            (est.jacobian() - true_j()).norm() < 1e-8,
            "{}",
            est.jacobian()
        );
    }

    /// The hand-computed step of the tests below: J₀ = diag(0.5, −0.5), Δp = (2, 1),
    /// Δf = (3, −1), so the innovation Δf − J₀Δp = (2, −0.5).
    fn one_step() -> (Matrix2<f64>, Vector2<f64>, Vector2<f64>) {
        (
            Matrix2::new(0.5, 0.0, 0.0, -0.5),
            Vector2::new(2.0, 1.0),
            Vector2::new(3.0, -1.0),
        )
    }

    /// One step of eq. 6–7 by hand: λ = 0.8, P₀ = 0.5·I, so PΔp = (1, 0.5), ΔpᵀPΔp = 2.5 and
    /// the denominator λ + ΔpᵀPΔp = 3.3; Ĵ₁ = J₀ + (2, −0.5)(1, 0.5)ᵀ / 3.3 and
    /// P₁ = (P₀ − (1, 0.5)(1, 0.5)ᵀ / 3.3) / 0.8 (trace 0.7765 < the cap 1.0).
    #[test]
    fn one_rls_step_is_eq_6_and_7() {
        let (j0, dp, df) = one_step();
        let mut est = RlsEstimator::<2, 2>::new(j0, 0.8, 0.5, 1e-6);
        assert_eq!(est.update(&df, &dp), UpdateOutcome::Applied);
        let d = 3.3;
        let j1 = Matrix2::new(0.5 + 2.0 / d, 1.0 / d, -0.5 / d, -0.5 - 0.25 / d);
        assert!((est.jacobian() - j1).norm() < 1e-14, "{}", est.jacobian());
        let p1 = Matrix2::new(0.5 - 1.0 / d, -0.5 / d, -0.5 / d, 0.5 - 0.25 / d) / 0.8;
        assert!(
            (est.covariance() - p1).norm() < 1e-14,
            "{}",
            est.covariance()
        );
    }

    /// With λ < 1 and motion along x only, P's y–y entry grows by 1/λ each step until the
    /// trace reaches its cap p_cap · trace(P₀) = 1 · 0.5 · 2, where it is held.
    #[test]
    fn rls_covariance_wind_up_is_capped_at_the_initial_trace() {
        let mut est = RlsEstimator::<2, 2>::new(Matrix2::identity(), 0.5, 0.5, 1e-6);
        est.update(&Vector2::new(1.0, 0.0), &Vector2::new(1.0, 0.0));
        // One step: P_yy = 0.5 / 0.5 = 1 and P_xx = (0.5 − 0.25 / 1) / 0.5 = 0.5: trace 1.5,
        // scaled to 1.
        let p = est.covariance();
        assert!((p.trace() - 1.0).abs() < 1e-14, "{p}");
        assert!((p[(1, 1)] / p[(0, 0)] - 2.0).abs() < 1e-12, "{p}");
        for _ in 0..20 {
            est.update(&Vector2::new(1.0, 0.0), &Vector2::new(1.0, 0.0));
            assert!(est.covariance().trace() <= 1.0 + 1e-12);
        }
    }

    /// One Kalman step by hand: P₀ = 0.5·I, q = 0.1 gives P⁻ = 0.6·I, P⁻Δp = (1.2, 0.6),
    /// S = ΔpᵀP⁻Δp + r = 3 + 1 = 4, gain (0.3, 0.15); Ĵ₁ = J₀ + (2, −0.5)(0.3, 0.15)ᵀ and
    /// P₁ = P⁻ − P⁻ΔpΔpᵀP⁻ / S = [[0.24, −0.18], [−0.18, 0.51]] (Joseph's form, same value).
    #[test]
    fn one_kalman_step_by_hand() {
        let (j0, dp, df) = one_step();
        let mut est = KalmanEstimator::<2, 2>::new(j0, 0.1, 1.0, 0.5, 1e-6);
        assert_eq!(est.update(&df, &dp), UpdateOutcome::Applied);
        let j1 = j0 + Matrix2::new(0.6, 0.3, -0.15, -0.075);
        assert!((est.jacobian() - j1).norm() < 1e-14, "{}", est.jacobian());
        let p1 = Matrix2::new(0.24, -0.18, -0.18, 0.51);
        assert!(
            (est.covariance() - p1).norm() < 1e-14,
            "{}",
            est.covariance()
        );
    }

    /// One Broyden step by hand: α = 0.5, ΔpᵀΔp = 5: Ĵ₁ = J₀ + 0.5 (2, −0.5)(2, 1)ᵀ / 5.
    #[test]
    fn one_broyden_step_by_hand() {
        let (j0, dp, df) = one_step();
        let mut est = BroydenEstimator::<2, 2>::new(j0, 0.5, 1e-6);
        assert_eq!(est.update(&df, &dp), UpdateOutcome::Applied);
        let j1 = j0 + Matrix2::new(0.4, 0.2, -0.1, -0.05);
        assert!((est.jacobian() - j1).norm() < 1e-14, "{}", est.jacobian());
    }

    /// On noisy data (σ = 0.5 px on every Δf, r = σ², q = 0) the Kalman estimate converges and its
    /// error stays within 4 standard deviations its own covariance gives, element by element; the
    /// covariance shrinks like 1 / samples.
    #[test]
    fn kalman_on_noisy_data_is_within_its_own_covariance() {
        let sigma = 0.5;
        let mut est = KalmanEstimator::<2, 2>::new(Matrix2::zeros(), 0.0, sigma * sigma, 1.0, 1e-6);
        let mut noise = Lcg(12345);
        for dp in motions().into_iter().cycle().take(400) {
            let df = true_j() * dp + Vector2::new(noise.gauss(), noise.gauss()) * sigma;
            est.update(&df, &dp);
        }
        let err = est.jacobian() - true_j();
        let p = est.covariance();
        for m in 0..2 {
            for n in 0..2 {
                let sd = p[(n, n)].sqrt();
                assert!(
                    err[(m, n)].abs() < 4.0 * sd,
                    "J[{m}{n}] off by {} with σ {sd}",
                    err[(m, n)]
                );
            }
        }
        // 400 steps of ~12 mm: the per-element deviation is σ / (√400 · ~10 mm), ≈ 0.003 px/mm.
        assert!(err.norm() < 0.01, "{err}");
        assert!(p.trace() < 1e-4, "{p}");
    }

    /// `reset` restarts from the given Ĵ and the initial covariance P₀ = p0·I.
    #[test]
    fn reset_restarts_from_the_given_jacobian_and_p0() {
        let (j0, dp, df) = one_step();
        let j_new = Matrix2::new(1.0, 2.0, 3.0, 4.0);
        let mut b = BroydenEstimator::<2, 2>::new(j0, 0.5, 1e-6);
        b.update(&df, &dp);
        b.reset(j_new);
        assert_eq!(*b.jacobian(), j_new);
        let mut r = RlsEstimator::<2, 2>::new(j0, 0.8, 0.5, 1e-6);
        r.update(&df, &dp);
        r.reset(j_new);
        assert_eq!(
            (*r.jacobian(), *r.covariance()),
            (j_new, Matrix2::identity() * 0.5)
        );
        let mut k = KalmanEstimator::<2, 2>::new(j0, 0.1, 1.0, 0.5, 1e-6);
        k.update(&df, &dp);
        k.reset(j_new);
        assert_eq!(
            (*k.jacobian(), *k.covariance()),
            (j_new, Matrix2::identity() * 0.5)
        );
    }

    /// An update whose Ĵ would overflow is rolled back and leaves the estimate as it was, for
    /// every estimator (its covariance stays finite, so only Ĵ's check catches it); so is an RLS
    /// update with a zero covariance, which can learn nothing.
    #[test]
    fn an_overflowing_or_empty_update_is_rolled_back() {
        let j0 = Matrix2::new(1.5e308, 0.0, 0.0, 1.0);
        let (dp, df) = (Vector2::new(1.0, 0.0), Vector2::new(-1.7e308, 0.0));
        let mut ests: Vec<(&str, BaseEstimator<2, 2>)> = vec![
            (
                "broyden",
                EstimatorSpec::Broyden { alpha: 1.0 }.build(j0, 1e-6),
            ),
            (
                "rls",
                EstimatorSpec::Rls {
                    lambda: 0.9,
                    p0: 1.0,
                }
                .build(j0, 1e-6),
            ),
            (
                "kalman",
                EstimatorSpec::Kalman {
                    q: 0.0,
                    r: 1.0,
                    p0: 1.0,
                }
                .build(j0, 1e-6),
            ),
        ];
        for (name, est) in &mut ests {
            assert_eq!(est.update(&df, &dp), UpdateOutcome::RolledBack, "{name}");
            assert_eq!(*est.jacobian(), j0, "{name}");
        }
        let mut empty = RlsEstimator::<2, 2>::new(Matrix2::identity(), 0.9, 0.0, 1e-6);
        assert_eq!(
            empty.update(&Vector2::new(1.0, 1.0), &Vector2::new(1.0, 0.0)),
            UpdateOutcome::RolledBack
        );
    }

    #[test]
    fn specs_name_their_kind_as_the_config_does() {
        assert_eq!(EstimatorSpec::Broyden { alpha: 0.5 }.name(), "broyden");
        assert_eq!(
            EstimatorSpec::Rls {
                lambda: 0.9,
                p0: 1.0
            }
            .name(),
            "rls"
        );
        assert_eq!(
            EstimatorSpec::Kalman {
                q: 0.0,
                r: 1.0,
                p0: 1.0
            }
            .name(),
            "kalman"
        );
    }

    /// A small deterministic Gaussian source for the tests (LCG + Box–Muller).
    struct Lcg(u64);

    impl Lcg {
        fn uniform(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }

        fn gauss(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    #[test]
    fn generic_dimensions_work_for_an_arm_with_four_points() {
        let j = SMatrix::<f64, 8, 6>::from_fn(|r, c| ((r * 7 + c * 3) % 11) as f64 * 0.1 - 0.4);
        let mut est = RlsEstimator::<8, 6>::new(SMatrix::zeros(), 1.0, 1e6, 1e-9);
        for i in 0..60 {
            let dp = SVector::<f64, 6>::from_fn(|r, _| ((i * 13 + r * 5) % 17) as f64 - 8.0);
            est.update(&(j * dp), &dp);
        }
        assert!((est.jacobian() - j).norm() < 1e-6);
    }

    #[test]
    fn small_and_non_finite_motions_are_skipped() {
        let mut est = RlsEstimator::<2, 2>::new(Matrix2::identity(), 0.95, 1.0, 0.5);
        let before = *est.jacobian();
        assert_eq!(
            est.update(&Vector2::new(1.0, 1.0), &Vector2::new(0.1, 0.1)),
            UpdateOutcome::SkippedSmallMotion
        );
        assert_eq!(
            est.update(&Vector2::new(f64::NAN, 1.0), &Vector2::new(10.0, 0.0)),
            UpdateOutcome::SkippedNonFinite
        );
        assert_eq!(
            est.update(&Vector2::new(1.0, 1.0), &Vector2::new(f64::INFINITY, 0.0)),
            UpdateOutcome::SkippedNonFinite
        );
        assert_eq!(*est.jacobian(), before);
    }

    proptest! {
        #[test]
        fn broyden_satisfies_the_secant_condition(
            j in prop::array::uniform4(-2.0f64..2.0),
            steps in prop::collection::vec((-50.0f64..50.0, -50.0f64..50.0, -20.0f64..20.0, -20.0f64..20.0), 1..20),
        ) {
            let mut est = BroydenEstimator::<2, 2>::new(Matrix2::from_row_slice(&j), 1.0, 1e-3);
            for (dx, dy, fx, fy) in steps {
                let dp = Vector2::new(dx, dy);
                let df = Vector2::new(fx, fy);
                if est.update(&df, &dp) == UpdateOutcome::Applied {
                    let residual = est.jacobian() * dp - df;
                    prop_assert!(residual.norm() <= 1e-9 * (1.0 + df.norm() + est.jacobian().norm() * dp.norm()));
                }
            }
        }

        #[test]
        fn estimators_never_yield_non_finite_values(
            steps in prop::collection::vec((-1e6f64..1e6, -1e6f64..1e6, -1e9f64..1e9, -1e9f64..1e9), 1..40),
            which in 0usize..3,
        ) {
            let spec = [
                EstimatorSpec::Broyden { alpha: 0.8 },
                EstimatorSpec::Rls { lambda: 0.5, p0: 1e3 },
                EstimatorSpec::Kalman { q: 1e-3, r: 0.5, p0: 1.0 },
            ][which];
            let mut est = spec.build::<2, 2>(Matrix2::identity(), 1e-9);
            for (dx, dy, fx, fy) in steps {
                est.update(&Vector2::new(fx, fy), &Vector2::new(dx, dy));
                prop_assert!(crate::all_finite(est.jacobian()));
            }
        }
    }
}
