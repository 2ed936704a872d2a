//! The Jacobian fit (step 2, eq. 8–12): the last r aligned estimates, every element j_mn fitted
//! as a weighted polynomial of degree v in the robot coordinate p_n, evaluated (and at most
//! `max_extrapolation` half-spreads extrapolated) at the p the compensator asks for.

use crate::polyfit::{MAX_WINDOW, PolyDesign, PolyFit};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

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

    /// The window, oldest first: each aligned estimate Ĵ_i with the position p_i it is fitted at.
    pub fn points(&self) -> impl Iterator<Item = (&SVector<f64, N>, &SMatrix<f64, M, N>)> {
        self.positions[..self.len]
            .iter()
            .zip(&self.jacobians[..self.len])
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
