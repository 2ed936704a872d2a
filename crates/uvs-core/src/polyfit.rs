//! Weighted least-squares polynomial fits, solved stably (paper eq. 9–12).
//!
//! The paper writes the normal equations (12) for j(p) = a₀ + a₁p + … + a_v p^v with weights β_i
//! (eq. 10–11). Normal equations square the condition number, and raw powers of p in mm are badly
//! scaled, so here the abscissa is centred and scaled to s = (p − c)/h ∈ [−1, 1] and the weighted
//! Vandermonde system √β·V a = √β·j is solved by a QR factorization (modified Gram–Schmidt with
//! one re-orthogonalization, which is backward stable for least squares at these sizes). When the
//! window's spread of p cannot determine a degree-v fit (spread below `min_spread`, too few
//! points, or a column that is nearly a combination of the lower ones), the degree is lowered
//! until it can; degree 0 is the weighted mean.
//!
//! Everything lives on the stack: at most [`MAX_WINDOW`] points and degree [`MAX_DEGREE`].

// Index loops over fixed-size arrays read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use thiserror::Error;

/// Largest number of points in one fit.
pub const MAX_WINDOW: usize = 16;
/// Largest polynomial degree.
pub const MAX_DEGREE: usize = 3;
const COLS: usize = MAX_DEGREE + 1;
/// A column whose part orthogonal to the lower ones is below this fraction of its norm counts
/// as undetermined.
const RANK_TOL: f64 = 1e-6;

/// Why a fit could not be set up.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FitError {
    /// More points than [`MAX_WINDOW`] or mismatched lengths.
    #[error(
        "fit window has {points} points and {weights} weights (at most {MAX_WINDOW}, equal counts)"
    )]
    BadWindow {
        /// Number of abscissae given.
        points: usize,
        /// Number of weights given.
        weights: usize,
    },
    /// Degree above [`MAX_DEGREE`].
    #[error("polynomial degree {0} is above the maximum {MAX_DEGREE}")]
    DegreeTooHigh(usize),
}

/// The factorized design of one fit: abscissae, weights and the degree they can determine.
/// Several ordinates can be fitted against one design.
#[derive(Debug, Clone)]
pub struct PolyDesign {
    /// Orthonormal columns Q (only the first `len` rows are used).
    q: [[f64; MAX_WINDOW]; COLS],
    /// Upper-triangular R, r[row][col].
    r: [[f64; COLS]; COLS],
    sqrt_w: [f64; MAX_WINDOW],
    len: usize,
    centre: f64,
    scale: f64,
    degree: usize,
    empty: bool,
}

/// A fitted polynomial j(p) = Σ a_q s^q, s = (p − centre)/scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolyFit {
    centre: f64,
    scale: f64,
    degree: usize,
    coeffs: [f64; COLS],
}

/// Dot product over whole fixed-size columns (rows beyond the window are zero), which the
/// compiler unrolls and vectorizes.
#[inline(always)]
fn dot(a: &[f64; MAX_WINDOW], b: &[f64; MAX_WINDOW]) -> f64 {
    let mut acc = [0.0; 4];
    for i in (0..MAX_WINDOW).step_by(4) {
        for l in 0..4 {
            acc[l] += a[i + l] * b[i + l];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

#[inline(always)]
fn axpy(y: &mut [f64; MAX_WINDOW], c: f64, x: &[f64; MAX_WINDOW]) {
    for i in 0..MAX_WINDOW {
        y[i] -= c * x[i];
    }
}

impl PolyDesign {
    /// Sets up a fit of degree at most `degree` over abscissae `xs` with weights `ws` (β_i ∈ (0, 1];
    /// non-finite or non-positive weights drop the point). The degree actually used is lowered when
    /// the spread of `xs` (max − min over the weighted points) is below `min_spread`, or when the
    /// points cannot determine it.
    pub fn new(xs: &[f64], ws: &[f64], degree: usize, min_spread: f64) -> Result<Self, FitError> {
        if xs.len() > MAX_WINDOW || xs.len() != ws.len() {
            return Err(FitError::BadWindow {
                points: xs.len(),
                weights: ws.len(),
            });
        }
        if degree > MAX_DEGREE {
            return Err(FitError::DegreeTooHigh(degree));
        }
        let len = xs.len();
        let mut sqrt_w = [0.0; MAX_WINDOW];
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut used = 0usize;
        for (i, (&x, &w)) in xs.iter().zip(ws).enumerate() {
            if x.is_finite() && w.is_finite() && w > 0.0 {
                sqrt_w[i] = w.sqrt();
                lo = lo.min(x);
                hi = hi.max(x);
                used += 1;
            }
        }
        let (centre, scale) = if used == 0 {
            (0.0, 1.0)
        } else {
            let half = 0.5 * (hi - lo);
            (0.5 * (hi + lo), if half > 0.0 { half } else { 1.0 })
        };
        let mut max_degree = degree.min(used.saturating_sub(1));
        if !(hi - lo >= min_spread) {
            max_degree = 0;
        }
        let mut design = Self {
            q: [[0.0; MAX_WINDOW]; COLS],
            r: [[0.0; COLS]; COLS],
            sqrt_w,
            len,
            centre,
            scale,
            degree: 0,
            empty: used == 0,
        };
        if design.empty {
            return Ok(design);
        }
        let mut s = [0.0; MAX_WINDOW];
        for i in 0..len {
            if sqrt_w[i] > 0.0 {
                s[i] = (xs[i] - centre) / scale;
            }
        }
        let mut column = sqrt_w;
        for q in 0..=max_degree {
            let mut v = column;
            let norm_a = dot(&v, &v).sqrt();
            // Gram–Schmidt twice ("twice is enough").
            for _ in 0..2 {
                for j in 0..q {
                    let c = dot(&design.q[j], &v);
                    design.r[j][q] += c;
                    axpy(&mut v, c, &design.q[j]);
                }
            }
            let rqq = dot(&v, &v).sqrt();
            if q > 0 && !(rqq > RANK_TOL * norm_a) {
                break;
            }
            design.r[q][q] = rqq;
            let inv = 1.0 / rqq;
            for i in 0..MAX_WINDOW {
                design.q[q][i] = v[i] * inv;
            }
            design.degree = q;
            for i in 0..MAX_WINDOW {
                column[i] *= s[i];
            }
        }
        Ok(design)
    }

    /// The degree this design determines (≤ the requested one).
    pub fn degree(&self) -> usize {
        self.degree
    }

    /// Fits ordinates `ys` (one per abscissa). Points with non-finite ordinates must not occur:
    /// they make the result non-finite, which the caller checks with [`PolyFit::is_finite`].
    pub fn fit(&self, ys: &[f64]) -> PolyFit {
        let len = self.len.min(ys.len());
        let mut coeffs = [0.0; COLS];
        if !self.empty {
            let mut b = [0.0; MAX_WINDOW];
            for i in 0..len {
                if self.sqrt_w[i] > 0.0 {
                    b[i] = self.sqrt_w[i] * ys[i];
                }
            }
            // c = Qᵀ b, projected column by column (modified Gram–Schmidt on the right-hand side).
            let mut c = [0.0; COLS];
            for j in 0..=self.degree {
                c[j] = dot(&self.q[j], &b);
                axpy(&mut b, c[j], &self.q[j]);
            }
            // Back substitution R a = c.
            for q in (0..=self.degree).rev() {
                let mut acc = c[q];
                for k in (q + 1)..=self.degree {
                    acc -= self.r[q][k] * coeffs[k];
                }
                coeffs[q] = acc / self.r[q][q];
            }
        }
        PolyFit {
            centre: self.centre,
            scale: self.scale,
            degree: self.degree,
            coeffs,
        }
    }
}

impl PolyFit {
    /// Clamps `x` to within `limit` half-spreads of the fit window's centre.
    pub fn clamp_abscissa(&self, x: f64, limit: f64) -> f64 {
        let (c, h) = self.centre_scale();
        x.clamp(c - limit * h, c + limit * h)
    }

    /// A constant polynomial.
    pub fn constant(value: f64) -> Self {
        let mut coeffs = [0.0; COLS];
        coeffs[0] = value;
        Self {
            centre: 0.0,
            scale: 1.0,
            degree: 0,
            coeffs,
        }
    }

    /// The degree of the fit.
    pub fn degree(&self) -> usize {
        self.degree
    }

    /// The centre c and half-spread h of the window (s = (x − c)/h).
    pub fn centre_scale(&self) -> (f64, f64) {
        (self.centre, self.scale)
    }

    /// The value at `x` (eq. 9).
    pub fn eval(&self, x: f64) -> f64 {
        let s = (x - self.centre) / self.scale;
        let mut acc = 0.0;
        for q in (0..=self.degree).rev() {
            acc = acc * s + self.coeffs[q];
        }
        acc
    }

    /// The derivative d/dx at `x`.
    pub fn derivative(&self, x: f64) -> f64 {
        let s = (x - self.centre) / self.scale;
        let mut acc = 0.0;
        for q in (1..=self.degree).rev() {
            acc = acc * s + q as f64 * self.coeffs[q];
        }
        acc / self.scale
    }

    /// True when every coefficient is finite.
    pub fn is_finite(&self) -> bool {
        self.coeffs.iter().all(|c| c.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn recovers_a_known_quadratic() {
        let xs = [100.0, 112.0, 131.0, 140.0, 158.0, 171.0];
        let f = |x: f64| 0.3 - 0.002 * x + 1.5e-5 * x * x;
        let ys: Vec<f64> = xs.iter().map(|&x| f(x)).collect();
        let design = PolyDesign::new(&xs, &[1.0; 6], 2, 1.0).unwrap();
        assert_eq!(design.degree(), 2);
        let fit = design.fit(&ys);
        for x in [90.0, 120.0, 185.0, 200.0] {
            assert!((fit.eval(x) - f(x)).abs() < 1e-12, "x = {x}");
            assert!((fit.derivative(x) - (-0.002 + 3e-5 * x)).abs() < 1e-12);
        }
    }

    #[test]
    fn weights_select_the_trusted_points() {
        // Two clusters with different constants; zero-weight points are ignored entirely.
        let xs = [0.0, 1.0, 2.0, 3.0];
        let ys = [5.0, 5.0, 100.0, 100.0];
        let fit = PolyDesign::new(&xs, &[1.0, 1.0, 0.0, 0.0], 0, 0.0)
            .unwrap()
            .fit(&ys);
        assert!((fit.eval(10.0) - 5.0).abs() < 1e-12);
    }

    /// Weighted least squares (eq. 10–12) by hand: x = (0, 1, 2), y = (0, 1, 5), β = (1, 1, 4).
    /// Σβ = 6, Σβx = 9, Σβx² = 17, Σβy = 21, Σβxy = 41, so [6 9; 9 17](a, b) = (21, 41):
    /// a = −4/7, b = 19/7 (unweighted it would be a = −0.5, b = 2.5). A degree-0 fit of
    /// (0, 10) with β = (1, 3) is the weighted mean 7.5.
    #[test]
    fn fractional_weights_give_the_weighted_least_squares_fit() {
        let fit = PolyDesign::new(&[0.0, 1.0, 2.0], &[1.0, 1.0, 4.0], 1, 0.0)
            .unwrap()
            .fit(&[0.0, 1.0, 5.0]);
        let (a, b) = (-4.0 / 7.0, 19.0 / 7.0);
        for x in [-1.0, 0.0, 0.5, 2.0, 3.0] {
            assert!(
                (fit.eval(x) - (a + b * x)).abs() < 1e-12,
                "x = {x}: {}",
                fit.eval(x)
            );
        }
        let mean = PolyDesign::new(&[0.0, 5.0], &[1.0, 3.0], 0, 0.0)
            .unwrap()
            .fit(&[0.0, 10.0]);
        assert!((mean.eval(2.0) - 7.5).abs() < 1e-12);
    }

    /// A dropped point (weight 0) is never read, not even a non-finite ordinate of it; a fit to
    /// a non-finite ordinate that is read says so; the fit reports the degree it determined.
    #[test]
    fn dropped_points_are_never_read_and_non_finite_fits_say_so() {
        let design = PolyDesign::new(&[0.0, 1.0, 2.0, 3.0], &[1.0, 1.0, 1.0, 0.0], 2, 0.0).unwrap();
        let fit = design.fit(&[1.0, 3.0, 7.0, f64::NAN]);
        assert!(fit.is_finite());
        assert_eq!(fit.degree(), 2);
        // y = 1 + x + x² through the three kept points.
        assert!((fit.eval(3.0) - 13.0).abs() < 1e-12, "{}", fit.eval(3.0));
        assert!(!design.fit(&[1.0, f64::NAN, 7.0, 0.0]).is_finite());
        assert_eq!(
            PolyDesign::new(&[0.0, 1.0], &[1.0; 2], 2, 0.0)
                .unwrap()
                .fit(&[0.0, 1.0])
                .degree(),
            1
        );
    }

    #[test]
    fn degenerate_window_falls_back_to_the_mean() {
        // The robot did not move: every abscissa equal.
        let xs = [42.0; 6];
        let ys = [1.0, 2.0, 3.0, 1.0, 2.0, 3.0];
        let design = PolyDesign::new(&xs, &[1.0; 6], 2, 1.0).unwrap();
        assert_eq!(design.degree(), 0);
        let fit = design.fit(&ys);
        assert!((fit.eval(42.0) - 2.0).abs() < 1e-12);
        assert!((fit.eval(1e4) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn small_spread_or_few_points_lower_the_degree() {
        let design = PolyDesign::new(&[0.0, 0.1, 0.2], &[1.0; 3], 2, 5.0).unwrap();
        assert_eq!(design.degree(), 0);
        // Two distinct abscissae can only determine a line.
        let design = PolyDesign::new(&[0.0, 0.0, 10.0, 10.0], &[1.0; 4], 2, 1.0).unwrap();
        assert_eq!(design.degree(), 1);
        let fit = design.fit(&[1.0, 1.0, 3.0, 3.0]);
        assert!((fit.eval(5.0) - 2.0).abs() < 1e-12);
        let design = PolyDesign::new(&[], &[], 2, 1.0).unwrap();
        assert_eq!(design.fit(&[]).eval(3.0), 0.0);
    }

    #[test]
    fn bad_windows_are_errors() {
        assert!(PolyDesign::new(&[0.0; 17], &[1.0; 17], 1, 0.0).is_err());
        assert!(PolyDesign::new(&[0.0; 3], &[1.0; 2], 1, 0.0).is_err());
        assert!(PolyDesign::new(&[0.0; 3], &[1.0; 3], 4, 0.0).is_err());
    }

    proptest! {
        #[test]
        fn recovers_any_polynomial_of_its_degree(
            a in prop::array::uniform4(-10.0f64..10.0),
            x0 in -1e4f64..1e4,
            step in 1.0f64..50.0,
            n in 5usize..=MAX_WINDOW,
            degree in 0usize..=MAX_DEGREE,
        ) {
            let f = |x: f64| {
                let s = (x - x0) / 100.0;
                (0..=degree).rev().fold(0.0, |acc, q| acc * s + a[q])
            };
            let xs: Vec<f64> = (0..n).map(|i| x0 + step * i as f64 + (i * i) as f64 * 0.1).collect();
            let ys: Vec<f64> = xs.iter().map(|&x| f(x)).collect();
            let design = PolyDesign::new(&xs, &vec![1.0; n], degree, 1e-3).unwrap();
            prop_assert_eq!(design.degree(), degree);
            let fit = design.fit(&ys);
            let scale = 1.0 + a.iter().map(|c| c.abs()).sum::<f64>();
            for &x in &xs {
                prop_assert!((fit.eval(x) - f(x)).abs() <= 1e-8 * scale);
            }
        }

        #[test]
        fn fits_are_finite_on_any_finite_window(
            xs in prop::collection::vec(-1e6f64..1e6, 0..=MAX_WINDOW),
            degree in 0usize..=MAX_DEGREE,
        ) {
            let ys: Vec<f64> = xs.iter().map(|x| x.sin()).collect();
            let fit = PolyDesign::new(&xs, &vec![1.0; xs.len()], degree, 1e-6).unwrap().fit(&ys);
            prop_assert!(fit.is_finite());
            prop_assert!(fit.eval(0.0).is_finite());
        }
    }
}
