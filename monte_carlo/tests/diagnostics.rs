//! Checks 20–21 of the theory spec: the Brownian-bridge diagnostics and their positive
//! control, an SE-kernel Gaussian-process bridge, which the paper's own scores cannot tell apart
//! from a Brownian bridge.

use g2sd_monte_carlo::bridge::BridgeScale;
use g2sd_monte_carlo::diagnostics::{
    correlation_check, fitted_sigma2, parabolic_profile_score, qv_check, variance_profile,
};
use g2sd_monte_carlo::gp_bridge::{Kernel, PinnedProcess};
use g2sd_monte_carlo::parallel;

/// `Φ⁻¹(1 − 1e-6)`: |z| threshold with two-sided false-failure probability 2e-6.
const Z: f64 = 4.753_424_308_822_899;

/// A process on [0, 2] pinned at 0, 1 and 2, on a grid of spacing 0.01.
fn two_segments(kernel: Kernel) -> PinnedProcess {
    let times: Vec<f64> = (0..=200).map(|i| f64::from(i) / 100.0).collect();
    let anchors: &[f64] = match kernel {
        // Brownian motion already vanishes at 0.
        Kernel::Brownian { .. } => &[1.0, 2.0],
        Kernel::SquaredExponential { .. } => &[0.0, 1.0, 2.0],
    };
    PinnedProcess::new(kernel, &times, anchors).unwrap()
}

/// Residuals at grid indices `i` and `j` over `n` draws.
fn pair(process: &PinnedProcess, i: usize, j: usize, n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = parallel::block_rng(seed, 0);
    (0..n)
        .map(|_| {
            let x = process.sample(&mut rng);
            (x[i], x[j])
        })
        .unzip()
}

/// Check 20: Brownian paths pinned by conditioning (not by construction) give near-anchor
/// Fisher z within 4.75; an SE-GP bridge (ℓ = 0.2) at a ± 0.01 is flagged with ρ ≈ −0.998.
#[test]
fn check20_near_anchor_correlation() {
    let n = 2000;
    let brownian = two_segments(Kernel::Brownian { sigma: 1.0 });
    // The conditioned Brownian covariance across the anchor is exactly zero (to rounding).
    let (l, r) = pair(&brownian, 99, 101, n, 2000);
    let d = correlation_check(&l, &r, Z).unwrap();
    assert!(d.consistent, "Brownian near-anchor {d:?}");
    let se = two_segments(Kernel::SquaredExponential {
        length: 0.2,
        variance: 1.0,
    });
    let (l, r) = pair(&se, 99, 101, n, 2001);
    let d = correlation_check(&l, &r, Z).unwrap();
    assert!(!d.consistent, "SE-GP near-anchor must be flagged: {d:?}");
    // The spec's value ρ ≈ −0.998; 0.005 covers the sampling error at N = 2000.
    assert!((d.value + 0.998).abs() < 0.005, "{d:?}");
}

/// Check 20 (continued): the paper measured mid-segment residuals; there a smooth process
/// (SE, ℓ = 0.1) looks independent too, so that measurement has no power.
#[test]
fn check20_mid_segment_correlation_has_no_power() {
    let se = two_segments(Kernel::SquaredExponential {
        length: 0.1,
        variance: 1.0,
    });
    let (l, r) = pair(&se, 50, 150, 2000, 2002);
    let d = correlation_check(&l, &r, Z).unwrap();
    assert!(d.consistent, "mid-segment SE correlation {d:?}");
    // Near the anchor the same process is flagged.
    let (l, r) = pair(&se, 99, 101, 2000, 2003);
    assert!(!correlation_check(&l, &r, Z).unwrap().consistent);
}

/// Check 21: quadratic variation and σ̂² of Brownian bridges are within 4.75 sd of the model,
/// for n ∈ {256, 1024}.
#[test]
fn check21_qv_and_fitted_sigma_for_brownian_bridges() {
    let (sigma, dt) = (1.3, 2.0);
    let bridge = BridgeScale::new(sigma, dt).unwrap();
    for (i, n) in [256usize, 1024].into_iter().enumerate() {
        let mut rng = parallel::block_rng(2100 + i as u64, 0);
        let paths: Vec<Vec<f64>> = (0..200).map(|_| bridge.grid_path(&mut rng, n)).collect();
        let d = qv_check(&paths[0], sigma, dt, Z).unwrap();
        assert!(d.consistent, "QV n={n}: {d:?}");
        let f = fitted_sigma2(&paths, sigma, dt, Z).unwrap();
        assert!(f.consistent, "sigma^2 n={n}: {f:?}");
        // Must-fail control: the nominal σ off by 5 % is rejected by the pooled fit.
        assert!(
            !fitted_sigma2(&paths, 1.05 * sigma, dt, Z)
                .unwrap()
                .consistent
        );
    }
}

/// Check 21 (positive control): an SE-GP bridge (ℓ = 0.2) scaled to the Brownian bridge's
/// mid-point variance has a profile correlation above 0.99 with the parabola, and fails QV.
#[test]
fn check21_smooth_bridge_fools_profile_but_fails_qv() {
    let (sigma, dt, n) = (1.0, 1.0, 256usize);
    let times: Vec<f64> = (0..=n).map(|i| i as f64 / n as f64).collect();
    let unit = PinnedProcess::new(
        Kernel::SquaredExponential {
            length: 0.2,
            variance: 1.0,
        },
        &times,
        &[0.0, 1.0],
    )
    .unwrap();
    // Match the mid-point variance σ²Δt/4 of the Brownian bridge.
    let variance = 0.25 * sigma * sigma * dt / unit.variance_profile()[n / 2];
    let se = PinnedProcess::new(
        Kernel::SquaredExponential {
            length: 0.2,
            variance,
        },
        &times,
        &[0.0, 1.0],
    )
    .unwrap();
    let (corr, r2) = parabolic_profile_score(&se.variance_profile());
    // Spec: correlation 0.994, R² 0.958 for this process; the exact profile is used here.
    assert!(corr > 0.99 && r2 > 0.9, "corr {corr}, R² {r2}");
    let mut rng = parallel::block_rng(2110, 0);
    let path = se.sample(&mut rng);
    let d = qv_check(&path, sigma, dt, Z).unwrap();
    assert!(!d.consistent, "SE-GP bridge must fail QV: {d:?}");
    // A smooth path's QV is O(h) = O(1/n): about 2 % of the Brownian value here. One path's QV
    // has few effective degrees of freedom (its increments are strongly correlated), so it
    // exceeds 5 % with a probability of a few per cent; the mean over 200 paths (standard error
    // well below 1 % of the Brownian value) does so with negligible probability.
    let mean_qv = (0..200)
        .map(|_| qv_check(&se.sample(&mut rng), sigma, dt, Z).unwrap().value)
        .sum::<f64>()
        / 200.0;
    assert!(mean_qv < 0.05 * d.expected, "{mean_qv} vs {}", d.expected);
    // The Brownian bridge's empirical profile scores as well, so the score cannot separate them
    // (8000 paths: the profile's relative error is about 1.6 %, and the correlation stays above
    // 0.99 except with negligible probability).
    let bridge = BridgeScale::new(sigma, dt).unwrap();
    let paths: Vec<Vec<f64>> = (0..8000).map(|_| bridge.grid_path(&mut rng, n)).collect();
    let (corr_b, _) = parabolic_profile_score(&variance_profile(&paths));
    assert!(corr_b > 0.99);
}

/// The Brownian kernel conditioned on anchors reproduces the bridge variance t(1 − t) per
/// segment exactly (1e-12: a few roundings in the conditioning).
#[test]
fn conditioned_brownian_variance_is_bridge_parabola() {
    let p = two_segments(Kernel::Brownian { sigma: 1.0 });
    for (i, v) in p.variance_profile().iter().enumerate() {
        let t = (i as f64 / 100.0) % 1.0;
        assert!((v - t * (1.0 - t)).abs() < 1e-12, "i = {i}: {v}");
    }
}

#[test]
fn diagnostics_bad_input() {
    assert!(correlation_check(&[1.0, 2.0, 3.0, 4.0], &[1.0], Z).is_err());
    assert!(qv_check(&[0.0, 1.0], 1.0, 1.0, Z).is_err());
    assert!(PinnedProcess::new(Kernel::Brownian { sigma: 1.0 }, &[0.5], &[0.0]).is_err());
}
