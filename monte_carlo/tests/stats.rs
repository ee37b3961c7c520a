//! The statistical layer: Clopper–Pearson against a log-space binomial tail, Wilson, the normal
//! quantile, z-tests, zero-failure bounds, the SPRT and the assertion record.

#[path = "../../tests/common/mod.rs"]
mod common;

use g2sd_monte_carlo::parallel::{self, Counts, Moments};
use g2sd_monte_carlo::special::{erf, erfc, normal_cdf, normal_quantile};
use g2sd_monte_carlo::stats::beta::UnitPoint;
use g2sd_monte_carlo::stats::binomial::{
    ln_lower_tail, ln_lower_tail_by_summation, ln_upper_tail, ln_upper_tail_by_summation,
};
use g2sd_monte_carlo::stats::zero_failure::zero_failure_trials_needed;
use g2sd_monte_carlo::stats::{
    McAssertion, Sprt, SprtDecision, Verdict, clopper_pearson, wilson, z_test, z_threshold,
    zero_failure_upper_bound,
};
use proptest::prelude::*;

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

/// The two ends of a Clopper–Pearson interval are roots of the binomial tails, checked with the
/// summation oracle, which shares no code with the incomplete-beta route.
fn assert_cp_ends_are_tail_roots(x: u64, n: u64, alpha: f64) {
    let ci = clopper_pearson(x, n, alpha).unwrap();
    let target = (alpha / 2.0).ln();
    if x > 0 {
        let l = ln_upper_tail_by_summation(x, n, ci.low);
        // 1e-9 relative in the tail probability: the root is solved to ~1e-15 in the logit,
        // and the oracle's own rounding over up to ~1e4 terms is ~1e-12.
        assert!(
            (l - target).abs() <= 1e-9,
            "x={x} n={n}: ln P(X>=x|p_L) = {l}"
        );
    } else {
        assert_eq!(ci.low, 0.0);
    }
    if x < n && ci.high <= 0.5 {
        let l = ln_lower_tail_by_summation(x, n, ci.high.ln(), (-ci.high).ln_1p());
        assert!(
            (l - target).abs() <= 1e-9,
            "x={x} n={n}: ln P(X<=x|p_U) = {l}"
        );
    } else if x == n {
        assert_eq!(ci.high, 1.0);
    }
    // Near 1 the oracle cannot take p_U in double precision; check the mirror identity instead:
    // p_U(x, n) = 1 − p_L(n − x, n). 4e-16 absolute: both ends are accurate to rounding.
    let mirror = clopper_pearson(n - x, n, alpha).unwrap();
    assert!(
        (ci.high - (1.0 - mirror.low)).abs() <= 4e-16,
        "mirror x={x} n={n}"
    );
}

#[test]
fn clopper_pearson_ends_solve_the_binomial_tails() {
    for &(x, n) in &[
        (1, 10),
        (5, 10),
        (9, 10),
        (12, 40),
        (3, 1000),
        (997, 1000),
        (500, 1000),
        (27_000, 100_000),
        (2, 1_000_000),
        (999_999, 1_000_000),
    ] {
        for alpha in [0.05, 1e-6, 1e-12] {
            assert_cp_ends_are_tail_roots(x, n, alpha);
        }
    }
}

/// Cross-check with an independent implementation's Beta quantiles (SciPy 1.17, Boost's
/// incomplete-beta inverse), at the suite's level α = 1e-6.
#[test]
fn clopper_pearson_matches_beta_quantiles() {
    let cases = [
        (
            269_500,
            1_000_000,
            0.267_332_846_553_650_4,
            0.271_674_663_504_994_36,
        ),
        (3, 1000, 1.448_915_096_477_157e-5, 0.021_937_562_897_516_236),
        (997, 1000, 0.978_062_437_102_576_3, 0.999_985_510_849_035_6),
        (12, 40, 0.051_497_980_657_955_98, 0.688_733_564_785_823_3),
    ];
    for (x, n, lo, hi) in cases {
        let ci = clopper_pearson(x, n, 1e-6).unwrap();
        // 1e-9: both sides solve the same equations to ~1e-12; the slack covers the reference's
        // own root tolerance.
        assert!(rel(ci.low, lo) <= 1e-9, "{x}/{n}: low {} vs {lo}", ci.low);
        assert!(
            rel(ci.high, hi) <= 1e-9,
            "{x}/{n}: high {} vs {hi}",
            ci.high
        );
    }
    // The theory spec's example [0.26739, 0.27161] is the interval with 1e-6 in *each* tail.
    let ci = clopper_pearson(269_500, 1_000_000, 2e-6).unwrap();
    assert!((ci.low - 0.26739).abs() < 5e-6 && (ci.high - 0.27161).abs() < 5e-6);
}

/// The rare-event corner: closed forms at x = 0, 1, n and huge n.
#[test]
fn clopper_pearson_rare_event_corner() {
    let alpha = 1e-6;
    for n in [1u64, 7, 1000, 1_000_000_000, 1_000_000_000_000] {
        let ci = clopper_pearson(0, n, alpha).unwrap();
        let exact = -((alpha / 2.0).ln() / n as f64).exp_m1();
        // 1e-12: the closed form 1 − (α/2)^{1/n} against the root; both accurate to ~1e-15.
        assert!(
            rel(ci.high, exact) <= 1e-12,
            "x=0 n={n}: {} vs {exact}",
            ci.high
        );
        let ci = clopper_pearson(n, n, alpha).unwrap();
        // x = n mirrors x = 0: 1 − p_L = 1 − (α/2)^{1/n}. p_L is a double near 1, so compare
        // absolutely at its rounding level (2.3e-16).
        assert!(((1.0 - ci.low) - exact).abs() <= 2.3e-16, "x=n n={n}");
        // x = 1: P(X ≥ 1 | p) = 1 − (1 − p)^n = α/2.
        if n > 1 {
            let ci = clopper_pearson(1, n, alpha).unwrap();
            let exact = -((-alpha / 2.0).ln_1p() / n as f64).exp_m1();
            assert!(
                rel(ci.low, exact) <= 1e-12,
                "x=1 n={n}: {} vs {exact}",
                ci.low
            );
        }
    }
    // x = 1 of 1e9 with the oracle for the upper end.
    assert_cp_ends_are_tail_roots(1, 1_000_000_000, alpha);
}

/// Exact coverage (no simulation): for n = 30 and a grid of p, the probability that the
/// interval contains p is at least 1 − α, summing the binomial mass over x.
#[test]
fn clopper_pearson_has_exact_coverage() {
    let n = 30u64;
    let alpha = 0.1;
    let intervals: Vec<_> = (0..=n)
        .map(|x| clopper_pearson(x, n, alpha).unwrap())
        .collect();
    for i in 1..200 {
        let p = f64::from(i) / 200.0;
        let cover: f64 = (0..=n)
            .filter(|&x| intervals[x as usize].contains(p))
            .map(|x| {
                let up = ln_upper_tail_by_summation(x, n, p).exp();
                let up_next = if x < n {
                    ln_upper_tail_by_summation(x + 1, n, p).exp()
                } else {
                    0.0
                };
                up - up_next
            })
            .sum();
        // 1e-12: the coverage is a sum of ~30 probabilities, each with ~1e-15 error.
        assert!(cover >= 1.0 - alpha - 1e-12, "p = {p}: coverage {cover}");
    }
}

/// The beta route and the summation route agree on the tails themselves.
#[test]
fn binomial_tails_two_ways() {
    for &(k, n, p) in &[
        (3u64, 10u64, 0.1),
        (40, 100, 0.3),
        (900, 1000, 0.85),
        (5, 100_000, 1e-5),
    ] {
        let a = ln_upper_tail(k, n, UnitPoint::new(p));
        let b = ln_upper_tail_by_summation(k, n, p);
        // 1e-12 absolute in the log: both are accurate to ~1e-14 here.
        assert!(
            (a - b).abs() <= 1e-12,
            "upper k={k} n={n} p={p}: {a} vs {b}"
        );
        let kl = (n as f64 * p) as u64 / 2;
        let a = ln_lower_tail(kl, n, UnitPoint::new(p));
        let b = ln_lower_tail_by_summation(kl, n, p.ln(), (-p).ln_1p());
        assert!(
            (a - b).abs() <= 1e-12,
            "lower k={kl} n={n} p={p}: {a} vs {b}"
        );
    }
}

#[test]
fn wilson_matches_closed_form_and_brackets_estimate() {
    let ci = wilson(269_500, 1_000_000, 2e-6).unwrap();
    // The spec's example (1e-6 per tail): [0.26740, 0.27161], quoted to 5 digits.
    assert!((ci.low - 0.26740).abs() < 5e-6 && (ci.high - 0.27161).abs() < 5e-6);
    for (x, n) in [(0u64, 10u64), (3, 10), (10, 10), (500, 1000)] {
        let ci = wilson(x, n, 0.05).unwrap();
        let p = x as f64 / n as f64;
        assert!(ci.low <= p && p <= ci.high);
        assert!(ci.low >= 0.0 && ci.high <= 1.0);
    }
}

#[test]
fn normal_functions() {
    // Reference values from mpmath at 30 digits; 1e-14 relative is a few ulps.
    let cases = [
        (0.5, 0.520_499_877_813_046_5, 0.479_500_122_186_953_5),
        (1.0, 0.842_700_792_949_714_9, 0.157_299_207_050_285_13),
        (3.0, 0.999_977_909_503_001_4, 2.209_049_699_858_544e-5),
        (5.0, 0.999_999_999_998_462_6, 1.537_459_794_428_035e-12),
        (10.0, 1.0, 2.088_487_583_762_545e-45),
    ];
    for (x, e, c) in cases {
        assert!(rel(erf(x), e) <= 1e-14, "erf({x})");
        assert!(rel(erfc(x), c) <= 1e-13, "erfc({x})");
    }
    // Φ⁻¹(1e-6) and Φ⁻¹(0.975), mpmath; 1e-14 relative.
    assert!(rel(normal_quantile(1e-6), -4.753_424_308_822_899) <= 1e-14);
    assert!(rel(normal_quantile(0.975), 1.959_963_984_540_054) <= 1e-14);
    for i in 1..=300 {
        let p = 10f64.powi(-i);
        // Round trip rtol 1e-12 down to 1e-300: Halley on the relative tail residual.
        assert!(rel(normal_cdf(normal_quantile(p)), p) <= 1e-12, "p = {p}");
    }
    assert!(rel(z_threshold(2e-6).unwrap(), 4.753_424_308_822_899) <= 1e-12);
}

#[test]
fn z_test_flags_large_deviations() {
    let t = z_test(0.27, 0.27, 0.001, 1e-6).unwrap();
    assert!(t.consistent && t.z == 0.0 && (t.p_value - 1.0).abs() < 1e-15);
    let t = z_test(0.2755, 0.27, 0.001, 1e-6).unwrap();
    assert!(
        !t.consistent,
        "5.5 standard errors must be rejected at α = 1e-6"
    );
    assert!(z_test(0.27, 0.27, 0.0, 1e-6).is_err());
}

#[test]
fn zero_failure_bounds() {
    // Exactly, N ≥ ln α / ln(1 − p): 13,809 trials certify p ≤ 1e-3 at α = 1e-6, and 138,149
    // certify p ≤ 1e-4. (The spec's 13,816 and 138,156 are the approximation ln(1/α)/p.)
    assert_eq!(zero_failure_trials_needed(1e-3, 1e-6).unwrap(), 13_809);
    assert_eq!(zero_failure_trials_needed(1e-4, 1e-6).unwrap(), 138_149);
    assert!(zero_failure_upper_bound(13_808, 1e-6).unwrap() > 1e-3);
    let b = zero_failure_upper_bound(13_809, 1e-6).unwrap();
    assert!(b <= 1e-3 && b > 0.99e-3);
    // It is the one-sided Clopper–Pearson bound at x = 0 (two-sided at 2α); rtol 1e-12.
    let cp = clopper_pearson(0, 13_809, 2e-6).unwrap().high;
    assert!(rel(b, cp) <= 1e-12);
}

#[test]
fn sprt_decides_and_respects_error_rates() {
    let mut t = Sprt::new(0.01, 0.02, 1e-6, 1e-6).unwrap();
    assert_eq!(t.update(0, 10), SprtDecision::Continue);
    // Sequential Bernoulli draws at p = p0 must end in AcceptNull (wrong decision ≤ ~1e-6).
    let decide = |p: f64, seed: u64| {
        let mut t = Sprt::new(0.01, 0.02, 1e-6, 1e-6).unwrap();
        let mut batch = 0u64;
        loop {
            let c = parallel::count_events(seed.wrapping_add(batch), 10_000, |rng| {
                g2sd_monte_carlo::sampler::uniform53(rng) < p
            });
            batch += 1;
            let d = t.update(c.hits, c.trials);
            if d != SprtDecision::Continue {
                return (d, t.trials());
            }
        }
    };
    assert_eq!(decide(0.01, 11).0, SprtDecision::AcceptNull);
    assert_eq!(decide(0.02, 12).0, SprtDecision::AcceptAlternative);
    // Must-fail control: a true p of 0.03, above the region, is not accepted as p ≤ 0.01.
    assert_eq!(decide(0.03, 13).0, SprtDecision::AcceptAlternative);
    assert!(Sprt::new(0.02, 0.01, 1e-6, 1e-6).is_err());
}

#[test]
fn assertion_record_serialises_and_judges() {
    let counts = Counts {
        hits: 269_500,
        trials: 1_000_000,
    };
    let a = McAssertion::proportion("Q(1)", 7, counts, 0.269_999_671_677_354_56, 1e-6).unwrap();
    assert_eq!(a.verdict, Verdict::Pass);
    let json = serde_json::to_string(&a).unwrap();
    let back: McAssertion = serde_json::from_str(&json).unwrap();
    assert_eq!(back, a);
    assert!(json.contains("\"seed\":7") && json.contains("clopper-pearson"));
    let wrong = McAssertion::proportion("Q(0.9)", 7, counts, 0.4, 1e-6).unwrap();
    wrong.assert_fail();
    let mut m = Moments {
        n: 0,
        mean: 0.0,
        m2: 0.0,
    };
    for i in 0..100 {
        m.push(f64::from(i));
    }
    McAssertion::mean("mean", 1, m, 49.5, None, 1e-6)
        .unwrap()
        .assert_pass();
}

#[test]
fn bad_input_messages() {
    assert_eq!(
        clopper_pearson(5, 3, 0.05).unwrap_err().to_string(),
        "successes = 5 is out of range; it must satisfy successes <= trials"
    );
    assert_eq!(
        clopper_pearson(1, 3, 1.5).unwrap_err().to_string(),
        "alpha = 1.5 is out of range; it must satisfy 0 < alpha < 1"
    );
    assert_eq!(
        wilson(0, 0, 0.05).unwrap_err().to_string(),
        "trials = 0 is out of range; it must satisfy trials >= 1"
    );
}

proptest! {
    #![proptest_config(common::property_config(256))]

    /// The interval contains the point estimate and is nested as α shrinks.
    #[test]
    fn prop_cp_contains_estimate_and_nests(n in 1u64..5000, frac in 0.0f64..=1.0) {
        let x = ((n as f64) * frac).round() as u64;
        let wide = clopper_pearson(x, n, 1e-6).unwrap();
        let narrow = clopper_pearson(x, n, 0.05).unwrap();
        let p = x as f64 / n as f64;
        prop_assert!(wide.low <= p && p <= wide.high);
        prop_assert!(wide.low <= narrow.low && narrow.high <= wide.high);
    }
}

/// The empirical Bernstein interval keeps a width of at least 7 ln(4/α)/(3(n − 1)) when every
/// observation is near zero (a z-interval collapses there), nests as α shrinks, is clipped to
/// [0, 1], and refuses moments no sample in [0, 1] has.
#[test]
fn empirical_bernstein_interval_keeps_its_width_for_rare_events() {
    use g2sd_monte_carlo::stats::empirical_bernstein;
    let n = 1_000_000u64;
    let floor = 7.0 * (4.0f64 / 1e-6).ln() / (3.0 * (n as f64 - 1.0));
    let ci = empirical_bernstein(2.2e-20, 1e-35, n, 1e-6).unwrap();
    assert!(ci.low == 0.0 && ci.high >= floor, "{ci:?}");
    // An exact rare-event value of 3e-8 lies inside, as the z-interval of the same moments
    // ([2.2e-20 ± 4.9·3e-21]) did not.
    assert!(ci.contains(3e-8));
    let wide = empirical_bernstein(0.3, 0.2, 1000, 1e-9).unwrap();
    let narrow = empirical_bernstein(0.3, 0.2, 1000, 1e-2).unwrap();
    assert!(wide.low <= narrow.low && narrow.high <= wide.high);
    let clipped = empirical_bernstein(0.999, 0.001, 10, 1e-6).unwrap();
    assert_eq!(clipped.high, 1.0);
    assert!(empirical_bernstein(0.5, 0.27, 10, 1e-6).is_ok()); // ≤ 10/36
    assert!(empirical_bernstein(0.5, 0.27, 1000, 1e-6).is_err()); // > 1000/3996
    assert!(empirical_bernstein(1.5, 0.0, 10, 1e-6).is_err());
    assert!(empirical_bernstein(0.5, 0.1, 1, 1e-6).is_err());
}

/// Sample-size planning: the closed forms as stated, the Clopper–Pearson size reaching its
/// target where half of it does not, and the zero-failure size certifying its bound.
#[test]
fn sample_sizes_reach_their_targets() {
    use g2sd_monte_carlo::stats::plan_samples;
    use g2sd_monte_carlo::stats::zero_failure::zero_failure_upper_bound;
    let plan = plan_samples(0.27, 1e-3, 1e-6).unwrap();
    assert_eq!(plan.hoeffding, ((2.0f64 / 1e-6).ln() / 2e-6).ceil() as u64);
    let rel = 1e-3 / 0.27;
    assert_eq!(
        plan.chernoff_relative,
        Some((3.0 * (2.0f64 / 1e-6).ln() / (rel * rel * 0.27)).ceil() as u64)
    );
    let half = |n: u64| {
        let k = (n as f64 * 0.27).round() as u64;
        let ci = clopper_pearson(k, n, 1e-6).unwrap();
        0.5 * (ci.high - ci.low)
    };
    let n = plan.clopper_pearson;
    assert!(half(n) <= 1e-3 && half(n / 2) > 1e-3, "{n}");
    // The normal approximation z²p(1 − p)/w² with z = 4.892 is within a few per cent of it, and
    // Hoeffding (distribution-free) is larger.
    let normal = 4.8916_f64.powi(2) * 0.27 * 0.73 / 1e-6;
    assert!((n as f64 / normal - 1.0).abs() < 0.05, "{n} vs {normal}");
    assert!(plan.hoeffding > n);
    // Zero failures: the size certifies p ≤ 1e-3 and one fewer does not.
    let z = plan.zero_failure;
    assert!(zero_failure_upper_bound(z, 1e-6).unwrap() <= 1e-3);
    assert!(zero_failure_upper_bound(z - 1, 1e-6).unwrap() > 1e-3);
    // A half-width above p has no relative Chernoff size; bad input is refused.
    assert_eq!(
        plan_samples(1e-4, 1e-3, 1e-6).unwrap().chernoff_relative,
        None
    );
    assert!(plan_samples(0.3, 0.0, 1e-6).is_err());
    assert!(plan_samples(1.2, 0.01, 1e-6).is_err());
}

/// The sequential runner on Bernoulli draws of known p: it accepts the side p lies on (each
/// wrong decision has probability at most about 1e-6), stops early, and reports `Continue`
/// when the budget runs out inside the indifference region.
#[test]
fn sequential_runner_decides_the_side_of_a_known_probability() {
    use g2sd_monte_carlo::parallel;
    use g2sd_monte_carlo::stats::SprtDecision;
    use g2sd_monte_carlo::stats::sprt::run_sequential;
    use rand::Rng;
    let run = |p: f64, max: u64| {
        run_sequential(0.2, 0.02, 1e-6, 1e-6, 1000, max, |k, n| {
            Ok(parallel::count_events(40 + k, n, |rng| {
                rng.random::<f64>() < p
            }))
        })
        .unwrap()
    };
    let high = run(0.3, 1_000_000);
    assert_eq!(high.decision, SprtDecision::AcceptAlternative);
    assert!(high.trials < 100_000, "stops early: {high:?}");
    let low = run(0.1, 1_000_000);
    assert_eq!(low.decision, SprtDecision::AcceptNull);
    // At the centre of the region with a small budget the test cannot decide: after 200 draws
    // the log-likelihood ratio has mean ≈ 0 and sd 1.4, against boundaries at ±13.8 (false
    // failure far below 1e-9; with 2000 draws it would be about 2e-3).
    let mid = run(0.2, 200);
    assert_eq!((mid.decision, mid.trials), (SprtDecision::Continue, 200));
    assert!(run_sequential(0.01, 0.02, 1e-6, 1e-6, 10, 10, |_, _| unreachable!()).is_err());
}

/// The sequential experiment of `mc --sequential` on draws of a known p = 0.3 against θ = 0.2,
/// δ = 0.02: it accepts p ≥ θ + δ (a wrong decision has probability at most about 1e-6) and
/// judges the decision consistent with the exact value; control: the same decision read
/// against an exact value below θ − δ is a contradiction, and one inside the indifference
/// region is not.
#[test]
fn the_sequential_experiment_judges_its_decision_against_the_exact_value() {
    use g2sd_monte_carlo::experiments::{SequentialParams, sequential};
    use g2sd_monte_carlo::stats::SprtDecision;
    use rand::Rng;
    let params = SequentialParams {
        theta: 0.2,
        delta: 0.02,
        alpha: 1e-6,
        beta: 1e-6,
        batch: 1000,
        max_trials: 1_000_000,
        seed: 7,
    };
    let draw = |rng: &mut rand_chacha::ChaCha8Rng| rng.random::<f64>() < 0.3;
    let out = sequential(&params, 0.3, draw).unwrap();
    assert_eq!(out.decision, SprtDecision::AcceptAlternative);
    assert_eq!(out.reading, "p ≥ 0.22");
    assert!(out.consistent);
    assert!(out.ci_low < 0.3 && 0.3 < out.ci_high, "{out:?}");
    assert!(out.summary().contains("consistent with the decision"));
    // Controls on the same draws: an exact value below θ − δ contradicts the decision; one in
    // the indifference region does not.
    let wrong = sequential(&params, 0.1, draw).unwrap();
    assert_eq!((wrong.decision, wrong.trials), (out.decision, out.trials));
    assert!(!wrong.consistent);
    assert!(wrong.summary().contains("CONTRADICTS"));
    assert!(sequential(&params, 0.19, draw).unwrap().consistent);
}
