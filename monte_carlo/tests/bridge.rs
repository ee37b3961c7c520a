//! Checks 6–9 of the theory spec: one-sided and pinned maxima, scaling in σ and Δt,
//! discretisation bias of grid maxima, the two-barrier formula and the Rao–Blackwellised
//! estimator. Must-fail control: a path generator with σ off by 5 %.

use g2sd_monte_carlo::bridge::{
    BridgeScale, grid_max_abs, no_exit_probability, pinned_max_exceeds, rb_exit_probability,
    refine_path, sample_pinned_max, sample_sup_given_grid,
};
use g2sd_monte_carlo::kolmogorov::{cdf, sf};
use g2sd_monte_carlo::parallel::{self, Moments};
use g2sd_monte_carlo::stats::McAssertion;
use rand::Rng;
use rand_distr::StandardNormal;

const ALPHA: f64 = 1e-6;
/// `Φ⁻¹(1 − 1e-6)`: the |z| threshold (two-sided false-failure probability 2e-6).
const Z: f64 = 4.753_424_308_822_899;

/// The maximum of a bridge from `x` to `y` over `h`, drawn exactly: a grid of `n` steps, then
/// the exact maximum of each sub-bridge given its endpoints.
fn exact_max<R: Rng>(rng: &mut R, x: f64, y: f64, sigma: f64, h: f64, n: usize) -> f64 {
    let bridge = BridgeScale::new(sigma, h).unwrap();
    let path: Vec<f64> = bridge
        .grid_path(rng, n)
        .iter()
        .enumerate()
        .map(|(i, b)| b + x + (y - x) * i as f64 / n as f64)
        .collect();
    let step = h / n as f64;
    path.windows(2)
        .map(|w| sample_pinned_max(rng, w[0], w[1], sigma, step))
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Check 6: P(max B° > b) = e^{-2b²} for the standard bridge, b ∈ [0.5, 2].
#[test]
fn check06_one_sided_maximum() {
    for (i, b) in [0.5, 1.0, 1.5, 2.0].into_iter().enumerate() {
        let seed = 600 + i as u64;
        let counts = parallel::count_events(seed, 200_000, |rng| {
            exact_max(rng, 0.0, 0.0, 1.0, 1.0, 8) > b
        });
        McAssertion::proportion("P(max B > b)", seed, counts, (-2.0 * b * b).exp(), ALPHA)
            .unwrap()
            .assert_pass();
    }
}

/// Check 6: pinned endpoints, P(max > m) = e^{-2(m−x)(m−y)/(σ²h)}.
#[test]
fn check06_pinned_endpoints() {
    let cases = [
        (0.3, -0.5, 0.8, 0.7, 1.0),
        (-1.0, 1.0, 1.4, 1.3, 0.5),
        (0.9, 0.2, 1.2, 0.4, 2.0),
    ];
    for (i, (x, y, m, sigma, h)) in cases.into_iter().enumerate() {
        let seed = 610 + i as u64;
        let counts =
            parallel::count_events(seed, 200_000, |rng| exact_max(rng, x, y, sigma, h, 4) > m);
        let exact = pinned_max_exceeds(x, y, m, sigma, h);
        McAssertion::proportion("pinned max", seed, counts, exact, ALPHA)
            .unwrap()
            .assert_pass();
    }
    assert_eq!(pinned_max_exceeds(0.5, 0.2, 0.4, 1.0, 1.0), 1.0);
}

/// Mean and variance of the Rao–Blackwellised estimate of P(sup|B| ≥ beta) on an n-step grid.
fn rb_moments(seed: u64, samples: u64, sigma: f64, dt: f64, beta: f64, n: usize) -> Moments {
    let bridge = BridgeScale::new(sigma, dt).unwrap();
    let h = bridge.grid_step(n);
    parallel::moments_of(seed, samples, |rng| {
        rb_exit_probability(&bridge.grid_path(rng, n), beta, sigma, h)
    })
}

/// Check 7: P(sup_{[0,Δt]} |B| > β) = Q(β/(σ√Δt)) for σ ∈ {0.1, 1, 3}, Δt ∈ {0.01, 1, 10},
/// through the grid path and the images formula at that scale (not through K's sampler).
#[test]
fn check07_scaling_in_sigma_and_dt() {
    for (i, sigma) in [0.1, 1.0, 3.0].into_iter().enumerate() {
        for (j, dt) in [0.01, 1.0, 10.0].into_iter().enumerate() {
            let seed = 700 + 3 * i as u64 + j as u64;
            let beta = 1.1 * sigma * f64::sqrt(dt);
            let m = rb_moments(seed, 40_000, sigma, dt, beta, 8);
            McAssertion::mean("scaling", seed, m, sf(1.1), None, ALPHA)
                .unwrap()
                .assert_pass();
        }
    }
    // The exact sampler at that scale, by Clopper–Pearson.
    let bridge = BridgeScale::new(3.0, 10.0).unwrap();
    let beta = 9.0;
    let counts = parallel::count_events(77, 400_000, |rng| bridge.sample_sup_abs(rng) > beta);
    McAssertion::proportion(
        "scaled sampler",
        77,
        counts,
        bridge.sup_abs_exceeds(beta),
        ALPHA,
    )
    .unwrap()
    .assert_pass();
}

/// Must-fail control: paths generated with σ off by 5 % are rejected against Q(β/(σ√Δt)).
#[test]
fn check07_control_sigma_off_by_five_percent() {
    let (sigma, dt) = (3.0, 0.01);
    let beta = 1.1 * sigma * f64::sqrt(dt);
    let bridge = BridgeScale::new(1.05 * sigma, dt).unwrap();
    let h = bridge.grid_step(8);
    let m = parallel::moments_of(71, 40_000, |rng| {
        rb_exit_probability(&bridge.grid_path(rng, 8), beta, sigma, h)
    });
    McAssertion::mean("sigma off 5%", 71, m, sf(1.1), None, ALPHA)
        .unwrap()
        .assert_fail();
}

/// Check 8 (construction invariants): grid maxima never exceed the continuous supremum drawn
/// given them, and refining a grid by exact midpoints never lowers its maximum. Both hold by
/// construction (the draw's bisection starts at the grid maximum; refinement keeps the grid
/// points), so this is a regression guard, not evidence: the evidence that the draws have the
/// right law is `check08_sup_given_grid_has_kolmogorov_law` and its must-fail control.
#[test]
fn check08_grid_max_below_continuous_sup_pathwise() {
    let bridge = BridgeScale::new(1.0, 1.0).unwrap();
    let mut rng = parallel::block_rng(800, 0);
    for _ in 0..2000 {
        let path = bridge.grid_path(&mut rng, 16);
        let h = bridge.grid_step(16);
        let sup = sample_sup_given_grid(&mut rng, &path, 1.0, h);
        let fine = refine_path(&mut rng, &path, 1.0, h);
        let sup_fine = sample_sup_given_grid(&mut rng, &fine, 1.0, h / 2.0);
        assert!(grid_max_abs(&path) <= sup);
        assert!(grid_max_abs(&path) <= grid_max_abs(&fine));
        assert!(grid_max_abs(&fine) <= sup_fine);
    }
}

/// Check 8 (exact part, in law): the continuous supremum drawn given a 4-step grid has law K.
#[test]
fn check08_sup_given_grid_has_kolmogorov_law() {
    let bridge = BridgeScale::new(1.0, 1.0).unwrap();
    let h = bridge.grid_step(4);
    let counts = parallel::count_events(801, 40_000, |rng| {
        let path = bridge.grid_path(rng, 4);
        sample_sup_given_grid(rng, &path, 1.0, h) > 1.0
    });
    McAssertion::proportion("sup given grid", 801, counts, sf(1.0), ALPHA)
        .unwrap()
        .assert_pass();
}

/// Check 8 (law over the whole range, and its must-fail control): 20 000 suprema drawn given
/// 4-step grids pass a KS test against the Kolmogorov distribution at 1e-6; the grid maxima of
/// the same paths, with no between-grid correction, fail it.
#[test]
fn check08_sup_given_grid_law_by_ks_and_uncorrected_control() {
    use g2sd_monte_carlo::stats::{ks_critical_value, ks_statistic};
    let bridge = BridgeScale::new(1.0, 1.0).unwrap();
    let h = bridge.grid_step(4);
    let mut rng = parallel::block_rng(802, 0);
    let (mut corrected, mut raw) = (Vec::new(), Vec::new());
    for _ in 0..20_000 {
        let path = bridge.grid_path(&mut rng, 4);
        corrected.push(sample_sup_given_grid(&mut rng, &path, 1.0, h));
        raw.push(grid_max_abs(&path));
    }
    let critical = ks_critical_value(20_000, ALPHA).unwrap();
    let d = ks_statistic(&mut corrected, cdf);
    assert!(d <= critical, "corrected: KS {d} vs {critical}");
    let d_raw = ks_statistic(&mut raw, cdf);
    assert!(
        d_raw > critical,
        "uncorrected grid maxima must fail: KS {d_raw} vs {critical}"
    );
}

/// Check 8 (bias): P̂_n(grid max > b) ≈ Q(b + 0.5826/√n) within 4.75 se plus a tenth of the
/// shift Q(b) − Q(b + 0.5826/√n) for the o(n^{-1/2}) remainder of the Broadie–Glasserman–Kou
/// correction. The remainder, measured in an independent simulation with 200 000 paths per case
/// (n = 16, 64; b = 1, 1.5), is at most 3 % of the shift (±1.3 %). Must-fail controls: the raw
/// prediction Q(b) and the half-shift prediction Q(b + 0.2913/√n) lie outside the same tolerance.
#[test]
fn check08_discretisation_bias_matches_bgk_shift() {
    let bridge = BridgeScale::new(1.0, 1.0).unwrap();
    const BETA_STAR: f64 = 0.582_597_157_939_010_6;
    for (i, n) in [16usize, 64].into_iter().enumerate() {
        for (j, b) in [1.0, 1.5].into_iter().enumerate() {
            let seed = 810 + 2 * i as u64 + j as u64;
            let counts = parallel::count_events(seed, 100_000, |rng| {
                grid_max_abs(&bridge.grid_path(rng, n)) > b
            });
            let p = counts.proportion();
            let pred = sf(b + BETA_STAR / (n as f64).sqrt());
            let se = (pred * (1.0 - pred) / counts.trials as f64).sqrt();
            // 4.75 se for the noise plus a tenth of the shift for the remainder. (The spec's
            // 1/n exceeded the whole probability at b = 1.5 and could not fail.)
            let tolerance = 4.75 * se + 0.1 * (sf(b) - pred);
            assert!((p - pred).abs() <= tolerance, "n={n} b={b}: {p} vs {pred}");
            let half = sf(b + 0.5 * BETA_STAR / (n as f64).sqrt());
            assert!(
                (p - half).abs() > tolerance,
                "n={n} b={b}: half shift {half}"
            );
            // The raw estimate is biased low by many standard errors: never use it for Q.
            assert!(sf(b) - p > 10.0 * se, "n={n} b={b}");
        }
    }
}

/// Check 9: the two-barrier formula equals 1 − Q(b) at x = y = 0, U = −L = b (rtol 1e-14), and
/// its scaled form 1 − Q(b/(σ√h)).
#[test]
fn check09_two_barrier_formula_identity() {
    // The value the spec checked to machine precision at b = 1.
    assert!(
        (no_exit_probability(0.0, 0.0, -1.0, 1.0, 1.0, 1.0) - 0.730_000_328_322_645_5).abs()
            < 2e-16
    );
    for i in 0..=100 {
        let b = 0.3 + 0.03 * f64::from(i);
        let p = no_exit_probability(0.0, 0.0, -b, b, 1.0, 1.0);
        // rtol 1e-14, with an absolute floor of 2e-15: the images sum adds O(1) terms.
        assert!((p - cdf(b)).abs() <= 1e-14 * cdf(b) + 2e-15, "b={b}");
        let (sigma, h) = (0.7, 2.5);
        let scaled = no_exit_probability(0.0, 0.0, -b, b, sigma, h);
        let f = cdf(b / (sigma * h.sqrt()));
        assert!((scaled - f).abs() <= 1e-14 * f + 2e-15, "scaled b={b}");
    }
    assert_eq!(no_exit_probability(1.2, 0.0, -1.0, 1.0, 1.0, 1.0), 0.0);
}

/// Check 9 (continued): the formula satisfies Chapman–Kolmogorov at the midpoint,
/// P(x→y on [0,h]) = ∫ φ_mid(m) P(x→m on [0,h/2]) P(m→y on [h/2,h]) dm, a deterministic identity
/// that does not use the formula's own derivation.
#[test]
fn check09_two_barrier_formula_chapman_kolmogorov() {
    let cases = [
        (0.3, -0.5, -1.0, 1.0, 1.0, 0.7),
        (0.0, 0.9, -0.4, 1.2, 0.8, 1.5),
        (0.1, 0.1, -2.0, 0.5, 1.3, 0.2),
    ];
    for (x, y, lo, hi, sigma, h) in cases {
        let direct = no_exit_probability(x, y, lo, hi, sigma, h);
        let mean = 0.5 * (x + y);
        let sd = 0.5 * sigma * h.sqrt();
        let steps = 20_000;
        let dm = (hi - lo) / steps as f64;
        let mut integral = 0.0;
        for k in 1..steps {
            let m = lo + dm * k as f64;
            let z = (m - mean) / sd;
            let density = (-0.5 * z * z).exp() / (sd * (2.0 * std::f64::consts::PI).sqrt());
            integral += density
                * no_exit_probability(x, m, lo, hi, sigma, h / 2.0)
                * no_exit_probability(m, y, lo, hi, sigma, h / 2.0);
        }
        integral *= dm;
        // Trapezoid rule on a smooth integrand vanishing at both barriers: error ~1e-9 with
        // 2·10⁴ points; 1e-7 leaves margin.
        assert!(
            (integral - direct).abs() < 1e-7,
            "{x},{y}: {integral} vs {direct}"
        );
    }
}

/// Check 9 (continued): the Rao–Blackwellised estimator is unbiased at n ∈ {4, 16}.
#[test]
fn check09_rb_estimator_unbiased() {
    for (i, n) in [4usize, 16].into_iter().enumerate() {
        for (j, b) in [1.0, 1.5].into_iter().enumerate() {
            let seed = 900 + 2 * i as u64 + j as u64;
            let m = rb_moments(seed, 100_000, 1.0, 1.0, b, n);
            let a = McAssertion::mean("RB unbiased", seed, m, sf(b), None, ALPHA).unwrap();
            a.assert_pass();
            // Rao–Blackwellisation lowers the variance below the Bernoulli indicator's.
            assert!(m.variance() < sf(b) * (1.0 - sf(b)));
            let z = (m.mean - sf(b)) / m.std_error();
            assert!(z.abs() < Z);
        }
    }
}

/// Standard normals from the crate's streams are usable directly (guards the test helpers).
#[test]
fn block_streams_are_independent() {
    let mut a = parallel::block_rng(1, 0);
    let mut b = parallel::block_rng(1, 1);
    let xa: f64 = a.sample(StandardNormal);
    let xb: f64 = b.sample(StandardNormal);
    assert_ne!(xa, xb);
}

/// Heavy variant of checks 8–9: 5·10⁵ paths at n = 256 and 2·10⁵ at n = 1024.
#[test]
#[ignore = "heavy: run with --release -- --ignored"]
fn check08_09_heavy() {
    let bridge = BridgeScale::new(1.0, 1.0).unwrap();
    for (i, (n, paths)) in [(256usize, 500_000u64), (1024, 200_000)]
        .into_iter()
        .enumerate()
    {
        let seed = 950 + i as u64;
        let m = rb_moments(seed, paths, 1.0, 1.0, 1.0, n);
        McAssertion::mean("RB heavy", seed, m, sf(1.0), None, ALPHA)
            .unwrap()
            .assert_pass();
        let counts = parallel::count_events(seed, paths, |rng| {
            grid_max_abs(&bridge.grid_path(rng, n)) > 1.0
        });
        let pred = sf(1.0 + 0.582_597_157_939_010_6 / (n as f64).sqrt());
        let se = (pred * (1.0 - pred) / counts.trials as f64).sqrt();
        assert!((counts.proportion() - pred).abs() <= 4.75 * se + 1.0 / n as f64);
    }
}

/// The direct exit probability keeps its relative precision far in the tail, where
/// `1 − no_exit_probability` is rounding: against the Kolmogorov tail for a bridge pinned at 0
/// (relative 1e-13, the accuracy of both series), and summing to 1 with the no-exit probability
/// where both are of order one (4 ulp).
#[test]
fn exit_probability_is_precise_in_the_tail() {
    use g2sd_monte_carlo::bridge::exit_probability;
    for b in [0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0] {
        let e = exit_probability(0.0, 0.0, -b, b, 1.0, 1.0);
        let q = sf(b);
        assert!((e / q - 1.0).abs() < 1e-13, "b = {b}: {e:e} vs {q:e}");
    }
    for &(x, y, lo, hi) in &[
        (0.1, -0.2, -1.0, 1.0),
        (0.9, 0.5, -0.3, 1.2),
        (-0.4, 0.0, -0.5, 2.0),
    ] {
        let sum =
            exit_probability(x, y, lo, hi, 0.7, 0.8) + no_exit_probability(x, y, lo, hi, 0.7, 0.8);
        assert!((sum - 1.0).abs() <= 4.0 * f64::EPSILON, "{sum}");
    }
    // The Rao–Blackwellised estimate of a flat path of 64 steps at b = 0.5: each sub-bridge
    // exits with Q(0.5·8) = Q(4) ≈ 2.5e-14, so P = −expm1(64·ln(1 − Q(4))) ≈ 1.6e-12, which
    // `1 − Π(1 − e_i)` gets wrong in the fourth digit.
    let path = vec![0.0; 65];
    let rb = rb_exit_probability(&path, 0.5, 1.0, 1.0 / 64.0);
    let exact = -(64.0 * (-sf(4.0)).ln_1p()).exp_m1();
    assert!((rb / exact - 1.0).abs() < 1e-12, "{rb:e} vs {exact:e}");
}
