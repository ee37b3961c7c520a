//! Checks 14–17 and 19 of the theory spec: Hessian closed forms against finite differences, the
//! exact one-step formulas against Monte Carlo, the first-order limit, and noise-only drift.

#[path = "../../tests/common/mod.rs"]
mod common;

use g2sd_monte_carlo::manifold::{
    AnalyticManifold, Circle3, FlatSubspace, Sphere, chi3_mean, noncentral_chi_mean,
    one_step_monte_carlo, rice_mean,
};
use g2sd_monte_carlo::stats::McAssertion;

const ALPHA: f64 = 1e-6;

/// A point at distance ratio `ratio` (|x|/R for spheres, ρ_cyl/R for the circle) in a fixed,
/// non-axis-aligned direction.
fn point(n: usize, scale: f64, lift: f64) -> Vec<f64> {
    let dir: Vec<f64> = (0..n).map(|i| 1.0 + 0.37 * i as f64).collect();
    let len = dir.iter().map(|c| c * c).sum::<f64>().sqrt();
    let mut x: Vec<f64> = dir.iter().map(|c| scale * c / len).collect();
    if n == 3 {
        // For the circle in ℝ³, put the in-plane radius at `scale` and add a lift along x₃.
        let rc = x[0].hypot(x[1]);
        x[0] *= scale / rc;
        x[1] *= scale / rc;
        x[2] = lift;
    }
    x
}

fn shifted(x: &[f64], h: f64, v: &[f64]) -> Vec<f64> {
    x.iter().zip(v).map(|(a, b)| a + h * b).collect()
}

/// `vᵀ ∇²r u` by central differences with step h.
fn fd_bilinear<M: AnalyticManifold>(m: &M, x: &[f64], u: &[f64], v: &[f64], h: f64) -> f64 {
    let pp: Vec<f64> = u.iter().zip(v).map(|(a, b)| a + b).collect();
    let pm: Vec<f64> = u.iter().zip(v).map(|(a, b)| a - b).collect();
    (m.r(&shifted(x, h, &pp)) - m.r(&shifted(x, h, &pm)) - m.r(&shifted(x, -h, &pm))
        + m.r(&shifted(x, -h, &pp)))
        / (4.0 * h * h)
}

fn check_hessian<M: AnalyticManifold>(m: &M, x: &[f64], label: &str) {
    let h = 1e-4;
    let n = m.ambient_dim();
    // Tolerance: rtol 1e-6 (spec) with an absolute floor of 1e-6 — the second difference of
    // r ≈ O(1) carries rounding ~4ε r/h² ≈ 2e-7 per term.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1.0);
    let mut trace = 0.0;
    for i in 0..n {
        let mut e = vec![0.0; n];
        e[i] = 1.0;
        trace += (m.r(&shifted(x, h, &e)) - 2.0 * m.r(x) + m.r(&shifted(x, -h, &e))) / (h * h);
    }
    assert!(
        close(trace, m.trace_hessian(x)),
        "{label}: trace fd {trace} vs {}",
        m.trace_hessian(x)
    );
    let pairs = m.hessian_eigenpairs(x);
    assert_eq!(pairs.len(), n);
    let eig_sum: f64 = pairs.iter().map(|p| p.0).sum();
    // The eigenvalues add up to the closed-form trace (1e-12: a sum of n doubles).
    assert!((eig_sum - m.trace_hessian(x)).abs() <= 1e-12 * n as f64);
    for (a, (la, va)) in pairs.iter().enumerate() {
        for (b, (_, vb)) in pairs.iter().enumerate() {
            let fd = fd_bilinear(m, x, va, vb, h);
            let expected = if a == b { *la } else { 0.0 };
            assert!(
                close(fd, expected),
                "{label}: v{a}ᵀHv{b} fd {fd} vs {expected}"
            );
        }
    }
}

/// Check 14: Tr ∇²r and the eigenpairs against central finite differences (h = 1e-4).
#[test]
fn check14_hessian_closed_forms() {
    for (n, k) in [(2usize, 1usize), (5, 2), (8, 3), (8, 7)] {
        let m = FlatSubspace::new(n, k).unwrap();
        check_hessian(&m, &point(n, 1.3, 0.0), "flat");
    }
    for k in [1usize, 2, 4, 9] {
        for ratio in [0.2, 0.5, 0.9, 1.5, 3.0] {
            let m = Sphere::new(k, 2.0).unwrap();
            check_hessian(
                &m,
                &point(k + 1, 2.0 * ratio, 0.0),
                &format!("S^{k} at {ratio}"),
            );
        }
    }
    for (ratio, lift) in [(0.2, 0.05), (0.7, 0.2), (1.4, -0.3), (3.0, 0.5)] {
        let m = Circle3::new(1.5).unwrap();
        check_hessian(
            &m,
            &point(3, 1.5 * ratio, lift),
            &format!("circle3 at {ratio}"),
        );
    }
    // The spec's spot value: p = 4, R = 2, |x| = 1 gives Tr = 4 − 3·2/1 = −2.
    let m = Sphere::new(3, 2.0).unwrap();
    assert!((m.trace_hessian(&[1.0, 0.0, 0.0, 0.0]) + 2.0).abs() < 1e-15);
}

/// Check 15: flat one-step mean (z with the exact variance) and variance (z on the mean of
/// (r − exact mean)², with its estimated standard error).
#[test]
fn check15_flat_one_step_mean_and_variance() {
    let cases = [
        (6usize, 2usize, 0.05),
        (8, 5, 0.5),
        (3, 1, 1e-3),
        (4, 0, 0.2),
    ];
    for (i, (n, k, eta)) in cases.into_iter().enumerate() {
        let m = FlatSubspace::new(n, k).unwrap();
        let x = point(n, 1.1, 0.0);
        let g: Vec<f64> = (0..n).map(|j| 0.5 - 0.2 * j as f64).collect();
        let seed = 1500 + i as u64;
        let samples = 200_000;
        let (values, squares) = one_step_monte_carlo(&m, &x, &g, eta, samples, seed).unwrap();
        let exact = m.exact_one_step_mean(&x, &g, eta);
        let var = m.exact_one_step_variance(&x, &g, eta).unwrap();
        let se = (var / samples as f64).sqrt();
        McAssertion::mean("flat mean", seed, values, exact, Some(se), ALPHA)
            .unwrap()
            .assert_pass();
        McAssertion::mean("flat variance", seed, squares, var, None, ALPHA)
            .unwrap()
            .assert_pass();
    }
}

/// Check 16: sphere one-step mean by Monte Carlo for p ∈ {2, 3, 10}, and the circle in ℝ³.
#[test]
fn check16_sphere_one_step_mean() {
    let cases = [
        (1usize, 0.5, 0.1),
        (2, 1.3, 1e-3),
        (2, 2.0, 0.05),
        (9, 0.8, 0.01),
        (9, 1.5, 0.1),
    ];
    for (i, (k, ratio, eta)) in cases.into_iter().enumerate() {
        let radius = 1.2;
        let m = Sphere::new(k, radius).unwrap();
        let x = point(k + 1, radius * ratio, 0.0);
        let g: Vec<f64> = (0..=k).map(|j| 0.3 * (j as f64).cos()).collect();
        let seed = 1600 + i as u64;
        let (values, _) = one_step_monte_carlo(&m, &x, &g, eta, 400_000, seed).unwrap();
        let exact = m.exact_one_step_mean(&x, &g, eta);
        McAssertion::mean("sphere mean", seed, values, exact, None, ALPHA)
            .unwrap()
            .assert_pass();
    }
    let m = Circle3::new(1.0).unwrap();
    let x = point(3, 1.2, 0.3);
    let (values, _) = one_step_monte_carlo(&m, &x, &[0.2, -0.1, 0.4], 0.05, 400_000, 1690).unwrap();
    let exact = m.exact_one_step_mean(&x, &[0.2, -0.1, 0.4], 0.05);
    McAssertion::mean("circle3 mean", 1690, values, exact, None, ALPHA)
        .unwrap()
        .assert_pass();
}

/// Must-fail control for check 16: the sphere formula with p replaced by p − 1 (a plausible
/// slip: the manifold's dimension instead of the ambient one) is rejected.
#[test]
fn check16_control_wrong_dimension_is_rejected() {
    let m = Sphere::new(2, 1.0).unwrap();
    let x = point(3, 1.3, 0.0);
    let eta = 0.05;
    let (values, _) = one_step_monte_carlo(&m, &x, &[0.0; 3], eta, 400_000, 1691).unwrap();
    let mu = 1.3_f64;
    let wrong = 0.5 * (mu * mu + 2.0 * eta + 1.0) - noncentral_chi_mean(2, mu, eta);
    McAssertion::mean("wrong p", 1691, values, wrong, None, ALPHA)
        .unwrap()
        .assert_fail();
}

/// Check 16 (deterministic): the p = 3 erf form equals the ₁F₁ form (rtol 1e-14), and the Rice
/// form equals the ₁F₁ form for p = 2 (rtol 1e-13, the scaled Bessel series' accuracy).
#[test]
fn check16_closed_forms_agree() {
    for i in 0..=60 {
        let mu = 0.05 + 0.05 * f64::from(i);
        for eta in [1e-3, 1e-2, 0.1, 0.5, 2.0] {
            let a = chi3_mean(mu, eta);
            let b = noncentral_chi_mean(3, mu, eta);
            assert!(
                ((a - b) / a).abs() <= 1e-14,
                "p=3 mu={mu} eta={eta}: {a} vs {b}"
            );
            let a = rice_mean(mu, eta);
            let b = noncentral_chi_mean(2, mu, eta);
            assert!(
                ((a - b) / a).abs() <= 1e-13,
                "p=2 mu={mu} eta={eta}: {a} vs {b}"
            );
        }
    }
    // μ = 0: E|X| = √(2η) Γ((p+1)/2)/Γ(p/2); for p = 2 that is √(πη/2). 1e-15 relative.
    assert!(
        (noncentral_chi_mean(2, 0.0, 0.3) - (std::f64::consts::PI * 0.3 / 2.0).sqrt()).abs()
            < 1e-15
    );
}

/// The remainder (E r' − r)/η − [d nᵀg + ½ Tr ∇²r] at η = 10⁻¹ … 10⁻⁵ from the exact formulas.
fn remainders<M: AnalyticManifold>(m: &M, x: &[f64], g: &[f64]) -> Vec<(f64, f64)> {
    let n = m.normal(x).unwrap();
    let d = m.distance(x);
    let lead = d * n.iter().zip(g).map(|(a, b)| a * b).sum::<f64>() + 0.5 * m.trace_hessian(x);
    (1..=5)
        .map(|e| {
            let eta = 10f64.powi(-e);
            let inc = (m.exact_one_step_mean(x, g, eta) - m.r(x)) / eta;
            (eta, (inc - lead).abs())
        })
        .collect()
}

fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    let (xs, ys): (Vec<f64>, Vec<f64>) = points.iter().map(|(e, r)| (e.ln(), r.ln())).unzip();
    let mx = xs.iter().sum::<f64>() / n;
    let my = ys.iter().sum::<f64>() / n;
    let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = xs.iter().map(|x| (x - mx) * (x - mx)).sum();
    sxy / sxx
}

/// Check 17: the first-order limit, with remainder of order η: log–log slope 1 ± 0.05.
#[test]
fn check17_first_order_limit() {
    // With g = 0 on S² ⊂ ℝ³ the p = 3 mean is |μ| + η/|μ| up to e^{-|μ|²/2η} terms, so the
    // first-order formula is exact and the remainder is exponentially small, not linear.
    let sphere = Sphere::new(2, 1.0).unwrap();
    let x = [1.3, 0.0, 0.0];
    for (eta, r) in remainders(&sphere, &x, &[0.0; 3]) {
        // At η = 0.1 the exponential terms are ~3e-6; below η = 1e-2 only rounding is left
        // (~2e-16/η ≤ 2e-11). A linear remainder would be ~η·0.4.
        let tol = if eta > 0.05 { 1e-4 } else { 1e-9 };
        assert!(r <= tol, "S², g = 0, η = {eta}: {r}");
    }
    // On the circle (p = 2) with g = 0 the next term of the Rice mean's expansion gives the
    // remainder R η/(8|μ|³) + O(η²): check it at η = 1e-4 to 1e-3 relative.
    let circle = Sphere::new(1, 1.0).unwrap();
    let (eta, r) = remainders(&circle, &[1.3, 0.0], &[0.0; 2])[3];
    let predicted = eta / (8.0 * 1.3_f64.powi(3));
    assert!(
        ((r - predicted) / predicted).abs() < 1e-3,
        "circle remainder {r} vs {predicted}"
    );
    let cases = [
        (remainders(&sphere, &x, &[0.4, -0.2, 0.1]), "S²"),
        (remainders(&circle, &[1.3, 0.0], &[0.0; 2]), "circle"),
        (
            remainders(
                &Sphere::new(9, 2.0).unwrap(),
                &point(10, 1.4, 0.0),
                &[0.3; 10],
            ),
            "S^9",
        ),
        (
            remainders(
                &Circle3::new(1.0).unwrap(),
                &point(3, 1.2, 0.2),
                &[0.5, 0.1, -0.4],
            ),
            "circle3",
        ),
        (
            remainders(
                &FlatSubspace::new(6, 2).unwrap(),
                &point(6, 1.0, 0.0),
                &[1.0; 6],
            ),
            "flat",
        ),
    ];
    for (rem, label) in cases {
        let s = slope(&rem);
        assert!((s - 1.0).abs() <= 0.05, "{label}: slope {s}");
    }
}

/// Check 19: noise only (s = f = 0) on flat M: E r' − r = η(n − k)/2 exactly, and by Monte Carlo.
#[test]
fn check19_noise_alone_raises_expected_distance() {
    for m in 1..=100usize {
        let n = m + 3;
        let flat = FlatSubspace::new(n, 3).unwrap();
        let x = point(n, 0.7, 0.0);
        let eta = 0.01;
        let inc = flat.exact_one_step_mean(&x, &vec![0.0; n], eta) - flat.r(&x);
        // 1e-14 relative: r and E r' differ only by η m/2 added to the same double.
        assert!(
            (inc - eta * m as f64 / 2.0).abs() <= 1e-14 * flat.r(&x).max(1.0),
            "m = {m}"
        );
    }
    for (i, m) in [1usize, 10, 100].into_iter().enumerate() {
        let n = m + 2;
        let flat = FlatSubspace::new(n, 2).unwrap();
        let x = point(n, 0.5, 0.0);
        let g = vec![0.0; n];
        let eta = 0.02;
        let seed = 1900 + i as u64;
        let (values, _) = one_step_monte_carlo(&flat, &x, &g, eta, 200_000, seed).unwrap();
        let var = flat.exact_one_step_variance(&x, &g, eta).unwrap();
        let exact = flat.r(&x) + eta * m as f64 / 2.0;
        McAssertion::mean(
            "noise only",
            seed,
            values,
            exact,
            Some((var / 200_000.0).sqrt()),
            ALPHA,
        )
        .unwrap()
        .assert_pass();
        assert!(values.mean > flat.r(&x), "noise alone must raise E r");
    }
}

/// Bad input: wrong dimensions and non-finite entries are errors; the normal is undefined on M.
#[test]
fn manifold_bad_input() {
    let m = Sphere::new(2, 1.0).unwrap();
    let err = one_step_monte_carlo(&m, &[1.0, 0.0], &[0.0; 3], 0.1, 10, 1).unwrap_err();
    assert_eq!(
        err.to_string(),
        "point has length 2 but the ambient space has dimension 3; pass a vector of length 3"
    );
    assert!(one_step_monte_carlo(&m, &[1.0, f64::NAN, 0.0], &[0.0; 3], 0.1, 10, 1).is_err());
    assert!(m.normal(&[1.0, 0.0, 0.0]).is_err());
    assert!(Sphere::new(2, -1.0).is_err());
    assert!(FlatSubspace::new(3, 3).is_err());
}

proptest::proptest! {
    #![proptest_config(common::property_config(256))]

    /// Random spheres and points: the closed-form trace matches finite differences, and the
    /// eigenvalues sum to it.
    #[test]
    fn prop_sphere_trace_matches_finite_differences(
        k in 1usize..7,
        radius in 0.5f64..3.0,
        ratio in 0.3f64..2.5,
        seed in 0u64..1000,
    ) {
        proptest::prop_assume!((ratio - 1.0).abs() > 0.05);
        let m = Sphere::new(k, radius).unwrap();
        let mut dir: Vec<f64> = (0..=k).map(|i| ((seed + 1) as f64 * (i as f64 + 0.7)).sin()).collect();
        let len = dir.iter().map(|c| c * c).sum::<f64>().sqrt();
        dir.iter_mut().for_each(|c| *c *= radius * ratio / len);
        let h = 1e-4;
        let mut fd = 0.0;
        for i in 0..=k {
            let mut e = vec![0.0; k + 1];
            e[i] = 1.0;
            fd += (m.r(&shifted(&dir, h, &e)) - 2.0 * m.r(&dir) + m.r(&shifted(&dir, -h, &e))) / (h * h);
        }
        // r reaches ~10 here, so each second difference carries rounding ~4ε·10/h² ≈ 1e-6 and
        // the sum of up to 7 of them ~6e-6: 1e-5 (check 14's 1e-6 is for r = O(1)).
        let exact = m.trace_hessian(&dir);
        proptest::prop_assert!((fd - exact).abs() <= 1e-5 * exact.abs().max(1.0));
    }
}

/// Must-fail control of the step convention: the theorem's step is `τ + ηg + √η z`; Langevin's
/// Euler–Maruyama step `τ + ηg + √(2η) z` doubles the noise term. Monte Carlo of the `√(2η)`
/// step (drawn as the `√η'` step with `η' = 2η` and drift `g/2`) is rejected against the
/// `√η` exact mean, while the `√η` step passes (flat line in ℝ³, τ = (0, 0.1, 0), η = 0.01:
/// exact means 0.015 and 0.025, standard error about 5e-5 at 10⁵ steps).
#[test]
fn control_the_sqrt_two_eta_step_convention_is_rejected() {
    let m = FlatSubspace::new(3, 1).unwrap();
    let x = [0.0, 0.1, 0.0];
    let g = [0.3, -0.2, 0.1];
    let eta = 0.01;
    let exact = m.exact_one_step_mean(&x, &g, eta);
    let (right, _) = one_step_monte_carlo(&m, &x, &g, eta, 100_000, 1695).unwrap();
    McAssertion::mean("sqrt(eta) step", 1695, right, exact, None, ALPHA)
        .unwrap()
        .assert_pass();
    let half: Vec<f64> = g.iter().map(|v| 0.5 * v).collect();
    let (langevin, _) = one_step_monte_carlo(&m, &x, &half, 2.0 * eta, 100_000, 1696).unwrap();
    McAssertion::mean("sqrt(2 eta) step", 1696, langevin, exact, None, ALPHA)
        .unwrap()
        .assert_fail();
}
