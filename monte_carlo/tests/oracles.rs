//! The crate's linear algebra and special functions against independent libraries: nalgebra for
//! the analytic manifolds' Hessian eigenpairs and tangent bases, statrs for the normal quantile
//! and the regularised incomplete beta function. These are deterministic comparisons (no
//! statistical tolerance), each with a control the comparison must reject.

use g2sd_monte_carlo::manifold::{AnalyticManifold, Circle3, FlatSubspace, Sphere};
use g2sd_monte_carlo::special::normal_quantile;
use g2sd_monte_carlo::stats::beta::{UnitPoint, ln_beta_inc};
use nalgebra::{DMatrix, SymmetricEigen};
use statrs::distribution::{ContinuousCDF, Normal};

/// The Hessian of `r = d²/2` at `x` by central second differences of step `h`, symmetrised.
fn fd_hessian(m: &dyn AnalyticManifold, x: &[f64], h: f64) -> DMatrix<f64> {
    let n = x.len();
    let r = |dx: &[(usize, f64)]| {
        let mut y = x.to_vec();
        for &(i, d) in dx {
            y[i] += d;
        }
        let d = m.distance(&y);
        0.5 * d * d
    };
    let mut hm = DMatrix::zeros(n, n);
    for i in 0..n {
        for j in 0..n {
            hm[(i, j)] = (r(&[(i, h), (j, h)]) - r(&[(i, h), (j, -h)]) - r(&[(i, -h), (j, h)])
                + r(&[(i, -h), (j, -h)]))
                / (4.0 * h * h);
        }
    }
    (&hm + hm.transpose()) * 0.5
}

/// The Hessian `Σ λ v vᵀ` assembled from closed-form eigenpairs.
fn from_pairs(pairs: &[(f64, Vec<f64>)], n: usize) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(n, n);
    for (l, v) in pairs {
        let v = DMatrix::from_column_slice(n, 1, v);
        out += &v * v.transpose() * *l;
    }
    out
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// A manifold and the points it is checked at.
type Case = (Box<dyn AnalyticManifold>, Vec<Vec<f64>>);

fn manifolds() -> Vec<Case> {
    vec![
        (
            Box::new(FlatSubspace::new(4, 2).unwrap()),
            vec![vec![0.3, -0.7, 0.4, 0.2], vec![1.1, 0.5, -0.3, 0.6]],
        ),
        (
            Box::new(Sphere::new(2, 1.5).unwrap()),
            vec![vec![0.9, 0.8, 0.6], vec![-1.2, 0.4, 0.9]],
        ),
        (
            Box::new(Circle3::new(1.2).unwrap()),
            vec![vec![0.9, 0.6, 0.2], vec![-0.5, 1.0, -0.3]],
        ),
    ]
}

/// The closed-form eigenvalues of `∇²r` equal nalgebra's eigenvalues of a finite-difference
/// Hessian, and the eigenvectors reassemble the same matrix; orthonormality is checked too.
#[test]
fn hessian_eigenpairs_match_nalgebra_on_a_finite_difference_hessian() {
    for (m, points) in manifolds() {
        let n = m.ambient_dim();
        for x in &points {
            let pairs = m.hessian_eigenpairs(x);
            assert_eq!(pairs.len(), n);
            let fd = fd_hessian(m.as_ref(), x, 1e-4);
            let theirs = sorted(
                SymmetricEigen::new(fd.clone())
                    .eigenvalues
                    .iter()
                    .copied()
                    .collect(),
            );
            let ours = sorted(pairs.iter().map(|p| p.0).collect());
            for (a, b) in ours.iter().zip(&theirs) {
                // Second differences of step 1e-4 on r of size O(1): error about 1e-7.
                assert!(
                    (a - b).abs() < 1e-5,
                    "eigenvalues {ours:?} vs nalgebra {theirs:?}"
                );
            }
            let assembled = from_pairs(&pairs, n);
            assert!(
                (&assembled - &fd).amax() < 1e-5,
                "Σλvvᵀ differs from the Hessian"
            );
            let trace: f64 = ours.iter().sum();
            assert!((trace - m.trace_hessian(x)).abs() < 1e-12);
            let v = DMatrix::from_fn(n, n, |i, j| pairs[j].1[i]);
            assert!((v.transpose() * &v - DMatrix::identity(n, n)).amax() < 1e-12);
            // Control: one eigenvalue perturbed by 1e-3 is caught by the same comparison.
            let mut wrong = pairs.clone();
            wrong[0].0 += 1e-3;
            assert!((from_pairs(&wrong, n) - &fd).amax() > 1e-5);
        }
    }
}

/// The tangent basis is orthonormal and spans the tangent space: its projector equals the one
/// spanned by nalgebra's eigenvectors of eigenvalue 1 of the projection's Jacobian (central
/// differences of π at a point of the manifold, accurate to about 1e-10).
#[test]
fn tangent_bases_span_the_tangent_space_found_by_nalgebra() {
    for (m, points) in manifolds() {
        let (n, k) = (m.ambient_dim(), m.dim());
        for x in &points {
            let p = m.project(x);
            let basis = m.tangent_basis(x);
            assert_eq!(basis.len(), k);
            let b = DMatrix::from_fn(n, k, |i, j| basis[j][i]);
            assert!((b.transpose() * &b - DMatrix::identity(k, k)).amax() < 1e-12);
            let h = 1e-6;
            let jac = DMatrix::from_fn(n, n, |i, j| {
                let (mut a, mut c) = (p.clone(), p.clone());
                a[j] += h;
                c[j] -= h;
                (m.project(&a)[i] - m.project(&c)[i]) / (2.0 * h)
            });
            // At a point of the manifold the projection's Jacobian is the tangent projector;
            // its eigenvectors of eigenvalue 1 span the tangent space.
            let eig = SymmetricEigen::new((&jac + jac.transpose()) * 0.5);
            let mut order: Vec<usize> = (0..n).collect();
            order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
            let span = DMatrix::from_fn(n, k, |i, j| eig.eigenvectors[(i, order[j])]);
            let theirs = &span * span.transpose();
            let ours = &b * b.transpose();
            assert!(
                (&ours - &theirs).amax() < 1e-8,
                "tangent projectors differ at {x:?}"
            );
            // Control: the normal projector is far from the tangent one.
            let normal = DMatrix::identity(n, n) - &theirs;
            assert!((&ours - normal).amax() > 0.5);
        }
    }
}

/// `Φ⁻¹` against statrs' normal quantile over the central range and both tails.
#[test]
fn normal_quantile_matches_statrs() {
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut worst: f64 = 0.0;
    for k in 1..2000 {
        let p = k as f64 / 2000.0;
        let (ours, theirs) = (normal_quantile(p), normal.inverse_cdf(p));
        worst = worst.max((ours - theirs).abs() / theirs.abs().max(1.0));
    }
    for e in 2..=15 {
        let p = 10f64.powi(-e);
        let (ours, theirs) = (normal_quantile(p), normal.inverse_cdf(p));
        worst = worst.max((ours - theirs).abs() / theirs.abs());
    }
    assert!(worst < 1e-9, "worst relative difference {worst:e}");
    // Control: the quantile of a shifted probability is told apart.
    assert!((normal_quantile(0.975) - normal.inverse_cdf(0.975 + 1e-6)).abs() > 1e-7);
}

/// `I_x(a, b)` against statrs' `beta_reg` where statrs converges, and the regime where it does
/// not: for large, comparable `a` and `b` its continued fraction stops at a fixed iteration cap
/// and returns an unconverged value, the measured reason the crate keeps its own.
#[test]
fn incomplete_beta_matches_statrs_where_statrs_converges() {
    let mut worst: f64 = 0.0;
    for &(a, b) in &[
        (0.5, 0.5),
        (2.0, 3.0),
        (10.0, 0.5),
        (0.5, 40.0),
        (30.0, 70.0),
    ] {
        for k in 1..50 {
            let x = k as f64 / 50.0;
            let ours = ln_beta_inc(a, b, UnitPoint::new(x)).0.exp();
            let theirs = statrs::function::beta::beta_reg(a, b, x);
            worst = worst.max((ours - theirs).abs());
        }
    }
    assert!(worst < 1e-12, "worst absolute difference {worst:e}");
    // Large parameters at the mean: the exact value is close to 1/2 (the median of a Beta(a, a)
    // is exactly 1/2), which ours returns and statrs' capped fraction misses.
    let a = 1e6;
    let ours = ln_beta_inc(a, a, UnitPoint::new(0.5)).0.exp();
    assert!((ours - 0.5).abs() < 1e-9, "ours {ours}");
    let theirs = statrs::function::beta::beta_reg(a, a, 0.5);
    assert!(
        (theirs - 0.5).abs() > 1e-3,
        "statrs converged at a = b = 1e6 ({theirs}); the stated reason no longer holds"
    );
}
