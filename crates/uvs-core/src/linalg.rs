//! Small dense linear algebra the control law and the delay compensation share, over nalgebra's
//! fixed-size matrices.

use nalgebra::SMatrix;

/// Smallest eigenvalue of a symmetric N×N matrix (cyclic Jacobi rotations).
pub fn min_symmetric_eigenvalue<const N: usize>(a: &SMatrix<f64, N, N>) -> f64 {
    let mut a = *a;
    let scale = a.norm().max(f64::MIN_POSITIVE);
    for _ in 0..64 {
        let mut off = 0.0;
        for p in 0..N {
            for q in (p + 1)..N {
                off += a[(p, q)] * a[(p, q)];
            }
        }
        if off.sqrt() <= 1e-15 * scale {
            break;
        }
        for p in 0..N {
            for q in (p + 1)..N {
                let apq = a[(p, q)];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for r in 0..N {
                    let (arp, arq) = (a[(r, p)], a[(r, q)]);
                    a[(r, p)] = c * arp - s * arq;
                    a[(r, q)] = s * arp + c * arq;
                }
                for r in 0..N {
                    let (apr, aqr) = (a[(p, r)], a[(q, r)]);
                    a[(p, r)] = c * apr - s * aqr;
                    a[(q, r)] = s * apr + c * aqr;
                }
            }
        }
    }
    (0..N).map(|i| a[(i, i)]).fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    #[test]
    fn jacobi_finds_the_smallest_eigenvalue() {
        let a = Matrix3::new(4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 1.0);
        let expected = a.symmetric_eigenvalues().min();
        assert!((min_symmetric_eigenvalue(&a) - expected).abs() < 1e-12);
    }

    proptest::proptest! {
        /// The smallest eigenvalue of any symmetric matrix up to 4×4 agrees with nalgebra's
        /// eigen-decomposition.
        #[test]
        fn jacobi_agrees_with_nalgebra_on_any_symmetric_matrix(
            entries in proptest::collection::vec(-100.0f64..100.0, 16),
            n in 2usize..=4,
        ) {
            use nalgebra::{Matrix2, Matrix3, Matrix4};
            let at = |r: usize, c: usize| entries[r.min(c) * 4 + r.max(c)];
            let (got, want, scale) = match n {
                2 => {
                    let a = Matrix2::from_fn(at);
                    (min_symmetric_eigenvalue(&a), a.symmetric_eigenvalues().min(), a.norm())
                }
                3 => {
                    let a = Matrix3::from_fn(at);
                    (min_symmetric_eigenvalue(&a), a.symmetric_eigenvalues().min(), a.norm())
                }
                _ => {
                    let a = Matrix4::from_fn(at);
                    (min_symmetric_eigenvalue(&a), a.symmetric_eigenvalues().min(), a.norm())
                }
            };
            proptest::prop_assert!((got - want).abs() <= 1e-10 * scale.max(1.0), "{got} vs {want}");
        }
    }
}
