//! Checks 10–12 of the theory spec: the chain of Theorem 2's inequalities, the shape of the
//! paper's bound in M (non-monotone, vacuous on [M−, M+]), and the monotonicity of the exact
//! model probability. Plus the Lemma's bound and the Lambert W function. All deterministic.

#[path = "../../tests/common/mod.rs"]
mod common;

use g2sd_monte_carlo::bounds::{
    SegmentModel, lemma_bound, lemma_bound_scaled, lemma_vacuity_threshold,
};
use g2sd_monte_carlo::kolmogorov::sf;
use g2sd_monte_carlo::lambert_w::{BRANCH_POINT, lambert_w0, lambert_wm1};
use g2sd_monte_carlo::segments::segment_no_exit;
use proptest::prelude::*;
use std::f64::consts::E;

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

fn a_grid() -> impl Iterator<Item = f64> {
    (0..=59).map(|i| 0.05 + (3.0 - 0.05) * f64::from(i) / 59.0)
}

/// The Lemma: Q(b) ≤ min(1, 2e^{-2b²}) everywhere, vacuous exactly below √(ln 2 / 2).
#[test]
fn lemma_bound_dominates_exact_tail() {
    for i in 1..=1000 {
        let b = 6.0 * f64::from(i) / 1000.0;
        // One ulp of slack: at b ≳ 2 the bound and Q agree to 1e-14 relative.
        assert!(sf(b) <= lemma_bound(b) * (1.0 + f64::EPSILON), "b = {b}");
    }
    let t = lemma_vacuity_threshold();
    assert!((t - 0.588_705_011_257_737_4).abs() < 1e-15);
    assert_eq!(lemma_bound(t * 0.999), 1.0);
    assert!(lemma_bound(t * 1.001) < 1.0);
    // Scaled: β = 1, σ = 2, Δt = 0.25 is b = 1.
    assert_eq!(
        lemma_bound_scaled(1.0, 2.0, 0.25).unwrap(),
        lemma_bound(1.0)
    );
    assert!(lemma_bound_scaled(1.0, -2.0, 0.25).is_err());
}

/// Check 10: P_ex ≤ min(1, M Q(a√M)) ≤ min(1, 2M e^{-cM}) for M ∈ [1, 400], a ∈ [0.05, 3].
#[test]
fn check10_theorem2_chain() {
    for a in a_grid() {
        let model = SegmentModel::from_a(a).unwrap();
        for m in 1..=400u64 {
            let exact = model.exact(m);
            let union = model.union(m);
            let bound = model.bound(m);
            // The chain holds exactly in real arithmetic. Where b = a√M ≳ 2.4 the Leibniz step
            // Q ≤ 2e^{-2b²} is tight to e^{-6b²} < 1e-15, so rounding decides: the exponent is
            // formed two ways (2b² with b = √(c/2)·√M, and cM), each with up to four roundings,
            // which moves e^{-cM} by up to ~8cM ulps. Slack (4 + 8cM) ulps.
            let cm = model.c() * m as f64;
            let slack = 1.0 + (4.0 + 8.0 * cm) * f64::EPSILON;
            if bound < 1e-300 {
                // Subnormal territory: compare ln(M Q) ≤ ln f instead, with the same relative
                // slack on the exponent (8 ulps of cM, in absolute terms of the log).
                let b = a * (m as f64).sqrt();
                let ln_union = (m as f64).ln() + g2sd_monte_carlo::kolmogorov::ln_sf(b);
                let ln_f = model.ln_raw_bound(m as f64);
                assert!(
                    ln_union <= ln_f + 8.0 * cm * f64::EPSILON,
                    "a={a} M={m} (logs)"
                );
                continue;
            }
            assert!(exact <= union * slack, "a={a} M={m}: {exact} > {union}");
            assert!(union <= bound * slack, "a={a} M={m}: {union} > {bound}");
        }
    }
}

/// Check 10 (continued): the two numbers of the spec's table where the bound is informative.
#[test]
fn check10_informative_regime_is_nearly_exact() {
    for (c, m, p_ex, bound) in [
        (0.5, 20u64, 1.81e-3, 1.82e-3),
        (0.05, 214, 9.60e-3, 9.65e-3),
    ] {
        let model = SegmentModel::from_c(c).unwrap();
        // The table quotes three digits: 0.5 % relative.
        assert!(
            rel(model.exact(m), p_ex) < 5e-3,
            "c={c}: {}",
            model.exact(m)
        );
        assert!(
            rel(model.bound(m), bound) < 5e-3,
            "c={c}: {}",
            model.bound(m)
        );
    }
}

/// Check 11: the shape of the bound. min(1, f) is non-increasing on integers;
/// f(M+1) > f(M) ⇔ M < 1/(e^c − 1), and then f(M) ≥ 1; max f = 2/(ec) at 1/c; f(M±) = 1.
#[test]
fn check11_shape_of_bound() {
    for i in 0..=400 {
        let c = 0.01 * (5.0_f64 / 0.01).powf(f64::from(i) / 400.0);
        let model = SegmentModel::from_c(c).unwrap();
        let threshold = model.increase_threshold();
        // Up to cM = 700: beyond it f underflows into subnormals, where rounding, not the
        // function, decides the comparison (the log-domain bound is checked in the proptest).
        let m_max = (700.0 / c) as u64;
        for m in 1..=m_max.min(20_000) {
            let (fm, fnext) = (model.raw_bound(m as f64), model.raw_bound((m + 1) as f64));
            assert!(
                model.bound(m + 1) <= model.bound(m),
                "c={c} M={m}: min(1,f) increased"
            );
            let rises = fnext > fm;
            let m_f = m as f64;
            // Skip integers within 1e-9 of the threshold, where rounding decides the comparison.
            if (m_f - threshold).abs() > 1e-9 * threshold {
                assert_eq!(rises, m_f < threshold, "c={c} M={m}");
            }
            if rises {
                assert!(
                    fm >= 1.0,
                    "c={c} M={m}: rising part outside the vacuous region"
                );
            }
        }
        // The maximum: f(1/c) = 2/(ec), and f is below it at neighbouring reals. 1e-14: a few ulps.
        let m_star = model.m_star();
        assert!(rel(model.raw_bound(m_star), 2.0 / (E * c)) <= 1e-14);
        assert!(model.raw_bound(m_star * 1.01) < model.raw_bound(m_star));
        assert!(model.raw_bound(m_star * 0.99) < model.raw_bound(m_star));
        match model.vacuous_interval() {
            Some((lo, hi)) => {
                assert!(c <= 2.0 / E);
                // rtol 1e-12 on f(M±) = 1 (spec). Within 1e-3 of c = 2/e the two roots merge
                // and f is flat at its maximum, so the residual is tiny while M± are ill-posed.
                assert!((model.raw_bound(lo) - 1.0).abs() <= 1e-12, "c={c} M-={lo}");
                assert!((model.raw_bound(hi) - 1.0).abs() <= 1e-12, "c={c} M+={hi}");
                assert!(lo <= m_star && m_star <= hi);
            }
            None => assert!(c > 2.0 / E, "c={c}: missing vacuous interval"),
        }
    }
}

/// Check 11 (continued): the spec's table of 1/c, M+ and the M needed for bounds 1e-2, 1e-3.
#[test]
fn check11_table_of_m_plus_and_m_needed() {
    let table = [
        (0.05, Some(107.4), 214u64, 264u64),
        (0.2, Some(17.9), 46, 59),
        (0.5, Some(4.31), 17, 22),
        (2.0, None, 4, 5),
    ];
    for (c, m_plus, n2, n3) in table {
        let model = SegmentModel::from_c(c).unwrap();
        match (model.vacuous_interval(), m_plus) {
            // The table has three or four significant digits: 0.1 % relative.
            (Some((_, hi)), Some(expected)) => assert!(rel(hi, expected) < 1e-3, "c={c}: {hi}"),
            (None, None) => {}
            other => panic!("c={c}: {other:?}"),
        }
        assert_eq!(model.segments_needed(1e-2).unwrap(), n2, "c={c}");
        assert_eq!(model.segments_needed(1e-3).unwrap(), n3, "c={c}");
        // Brute force: the first M where min(1, f) ≤ eps.
        for eps in [1e-2, 1e-3, 1e-9] {
            let brute = (1..100_000).find(|&m| model.bound(m) <= eps).unwrap();
            assert_eq!(
                model.segments_needed(eps).unwrap(),
                brute,
                "c={c} eps={eps}"
            );
        }
    }
}

/// Check 12: P_ex(M) is non-increasing in M, and nested refinement M → kM never increases it.
#[test]
fn check12_exact_probability_is_monotone() {
    for i in 0..=28 {
        let a = 0.1 + 0.05 * f64::from(i);
        let model = SegmentModel::from_a(a).unwrap();
        let values: Vec<f64> = (1..=1200u64).map(|m| model.exact(m)).collect();
        for m in 1..400usize {
            // Two ulps: consecutive values can be equal to rounding (both 1.0 at small a).
            assert!(
                values[m] <= values[m - 1] * (1.0 + 2.0 * f64::EPSILON),
                "a={a} M={}",
                m + 1
            );
            for k in [2usize, 3] {
                assert!(values[k * m - 1] <= values[m - 1] * (1.0 + 2.0 * f64::EPSILON));
            }
        }
    }
}

/// The segment no-exit probability through the images formula equals 1 − Q(a√M) (rtol 1e-14).
#[test]
fn segment_no_exit_is_kolmogorov_cdf() {
    for a in [0.2, 0.5, 1.0] {
        for m in [1u64, 4, 16, 64] {
            let b = a * (m as f64).sqrt();
            let f = g2sd_monte_carlo::kolmogorov::cdf(b);
            // The images sum adds O(1) terms, so it is accurate to ~1e-15 absolutely: where
            // F is tiny (b = 0.2, F = 5e-13) only that absolute accuracy is possible. Elsewhere
            // 1e-14 relative (check 9's identity, scaled by 1/M).
            let err = (segment_no_exit(a, m) - f).abs();
            assert!(err <= 2e-15 + 1e-14 * f, "a={a} M={m}: {err}");
        }
    }
}

/// Lambert W: residuals w e^w = x on both branches, the branch point, and bad input.
#[test]
fn lambert_w_branches() {
    for i in 0..=1000 {
        let x = BRANCH_POINT * (1.0 - f64::from(i) / 1000.0).powi(3);
        if x >= 0.0 {
            continue;
        }
        let w0 = lambert_w0(x).unwrap();
        let wm = lambert_wm1(x).unwrap();
        // Residual relative to |x|: 1e-14 away from the branch point, where W is ill-conditioned.
        let tol = if i < 5 { 1e-10 } else { 1e-14 };
        assert!(((w0 * w0.exp() - x) / x).abs() <= tol, "W0({x})");
        assert!(((wm * wm.exp() - x) / x).abs() <= tol, "W-1({x})");
        assert!(w0 >= -1.0 - 1e-7 && wm <= -1.0 + 1e-7);
    }
    for x in [0.1, 1.0, E, 10.0, 1e6, 1e300] {
        let w = lambert_w0(x).unwrap();
        // Compare w + ln w = ln x, which stays finite for x = 1e300; 1e-14 relative (absolute
        // near ln x = 0).
        assert!(
            (w + w.ln() - x.ln()).abs() <= 1e-14 * x.ln().abs().max(1.0),
            "W0({x})"
        );
    }
    assert!((lambert_w0(E).unwrap() - 1.0).abs() < 1e-15);
    assert!((lambert_wm1(-2.0 * (-2.0_f64).exp()).unwrap() + 2.0).abs() < 1e-14);
    assert_eq!(
        lambert_w0(-0.5).unwrap_err().to_string(),
        "x = -0.5 is out of range; it must satisfy x >= -1/e (about -0.367879)"
    );
    assert!(lambert_wm1(0.5).is_err());
}

/// The report collects the same numbers and marks vacuity as a value.
#[test]
fn report_fields() {
    let model = SegmentModel::new(1.0, 2.0, 40.0).unwrap();
    // c = 2·1/(4·40) = 0.0125
    assert!(rel(model.c(), 0.0125) < 1e-15);
    let r = model.report(10).unwrap();
    // At M = 10, b = a√M = 0.25 and each segment violates with probability 1 − 1e-7: the
    // exact value is 1 to double precision while the bound is vacuous (f = 17.6).
    assert!(r.vacuous && r.bound == 1.0 && r.exact > 0.999);
    assert!(r.m_minus.is_some() && r.m_plus.is_some());
    let r = SegmentModel::from_c(2.0).unwrap().report(3).unwrap();
    assert!(!r.vacuous && r.m_minus.is_none() && r.m_plus.is_none());
    assert!(model.report(0).is_err());
    assert_eq!(
        SegmentModel::new(1.0, 0.0, 1.0).unwrap_err().to_string(),
        "sigma = 0 is out of range; it must satisfy value > 0"
    );
}

proptest! {
    #![proptest_config(common::property_config(256))]

    /// The chain at random (c, M), including the log-domain bound far below the smallest double.
    #[test]
    fn prop_chain(c in 0.001f64..10.0, m in 1u64..100_000) {
        let model = SegmentModel::from_c(c).unwrap();
        // (4 + 8cM) ulps, for the reason given in check 10: the exponent cM = 2b² is formed two
        // ways, each within about 2 ulp relative, and e^{−x} turns an absolute error ε in x into
        // a relative error ε, so the two sides of the chain can differ by about 4cM ulp plus the
        // 4 ulp of the products; the slack is twice that. (Derived, not fitted: the saved
        // regression case c = 3.21, M = 16 has union/bound = 1 + 7.1·10⁻¹⁵, 32 ulp, against a slack of
        // 1 + 9.2·10⁻¹⁴.)
        let slack = 1.0 + (4.0 + 8.0 * c * m as f64) * f64::EPSILON;
        prop_assert!(model.exact(m) <= model.union(m) * slack);
        prop_assert!(model.union(m) <= model.bound(m) * slack);
        let lf = model.ln_raw_bound(m as f64);
        // ln f agrees with ln of f wherever f is a normal double; 1e-12 absolute in the log.
        let f = model.raw_bound(m as f64);
        if f > 1e-300 {
            prop_assert!((lf - f.ln()).abs() <= 1e-12 * lf.abs().max(1.0));
        }
    }
}

/// `ln P_ex(M)` agrees with `ln` of the direct value where that is representable (relative
/// 1e-12 across the switch at Q = 1e-8), and stays finite, tracking `ln M + ln Q`, far below the
/// smallest double.
#[test]
fn ln_exact_is_finite_where_the_probability_underflows() {
    use g2sd_monte_carlo::bounds::SegmentModel;
    use g2sd_monte_carlo::kolmogorov::ln_sf;
    let model = SegmentModel::from_a(0.6).unwrap();
    for m in [1u64, 4, 16, 40, 60, 100, 400] {
        let direct = model.exact(m).ln();
        let ln = model.ln_exact(m);
        assert!(
            (ln / direct - 1.0).abs() < 1e-12,
            "M = {m}: {ln} vs {direct}"
        );
    }
    let far = SegmentModel::from_a(3.0).unwrap();
    let m = 200u64;
    assert_eq!(far.exact(m), 0.0);
    let ln = far.ln_exact(m);
    let expected = (m as f64).ln() + ln_sf(3.0 * (m as f64).sqrt());
    assert!(
        ln.is_finite() && (ln - expected).abs() < 1e-9 * expected.abs(),
        "{ln} vs {expected}"
    );
    assert!(ln <= far.ln_raw_bound(m as f64));
}
