//! Checks 1–4 of the theory spec: the Kolmogorov distribution's values, series agreement, the
//! Leibniz bracket, and the inverses. All deterministic.

#[path = "../../tests/common/mod.rs"]
mod common;

use g2sd_monte_carlo::kolmogorov::{
    self, cdf, cdf_theta_series, inverse_cdf, inverse_sf, kolmogorov, ln_cdf, ln_sf, pdf, sf,
    sf_alternating_series,
};
use proptest::prelude::*;

/// One row of `tests/data/kolmogorov_reference.csv` (mpmath at 50 digits; SciPy's pdf).
struct Row {
    b: f64,
    sf: f64,
    cdf: f64,
    pdf: f64,
}

fn reference() -> Vec<Row> {
    let text = include_str!("data/kolmogorov_reference.csv");
    text.lines()
        .skip(1)
        .map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            let num = |i: usize| f[i].parse::<f64>().expect("numeric column");
            Row {
                b: num(0),
                sf: num(3),
                cdf: num(4),
                pdf: num(8),
            }
        })
        .collect()
}

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

/// Check 1: Q, F and the density against the 50-digit reference table.
#[test]
fn check01_values_match_reference_table() {
    let rows = reference();
    assert_eq!(rows.len(), 10, "the reference table has ten rows");
    for r in &rows {
        let v = kolmogorov(r.b);
        // Spec tolerances: sf rtol 1e-13, cdf rtol 1e-12 (the mpmath columns are exact to 1e-16+).
        assert!(
            rel(v.sf, r.sf) <= 1e-13,
            "sf at {}: {} vs {}",
            r.b,
            v.sf,
            r.sf
        );
        assert!(
            rel(v.cdf, r.cdf) <= 1e-12,
            "cdf at {}: {} vs {}",
            r.b,
            v.cdf,
            r.cdf
        );
        // The pdf column is SciPy's, which truncates the alternating density series after three
        // terms: at b = 1 the omitted term 128 e^{-32} is 1.5e-12 of the value. 5e-12 allows for
        // that; the 50-digit density is checked on the dense grid below at 1e-13.
        assert!(
            rel(v.pdf, r.pdf) <= 5e-12,
            "pdf at {}: {} vs {}",
            r.b,
            v.pdf,
            r.pdf
        );
    }
}

/// Check 1 (continued): the tabulated values of SciPy's own test suite.
#[test]
fn check01_scipy_test_vectors() {
    // rtol 1e-13: the spec's sf tolerance; these values are correctly rounded.
    assert!(rel(sf(0.5), 0.963_945_243_664_875_1) <= 1e-13);
    assert!(rel(sf(1.0), 0.269_999_671_677_354_56) <= 1e-13);
    assert!(rel(sf(2.0), 6.709_252_557_796_953e-4) <= 1e-13);
    assert!(rel(sf(0.827_573_555_189_907_7), 0.5) <= 1e-13);
    // The cdf at 0.2 from mpmath (theory spec §1.3); rtol 1e-12 as for the table.
    assert!(rel(cdf(0.2), 5.050_407_338_670_071e-13) <= 1e-12);
}

/// Check 1 (continued): the tighter accuracy targets of the crate, against the 50-digit rows
/// that fall in their ranges (sf for b ≥ 0.3, cdf on [0.05, 0.82]).
#[test]
fn check01_accuracy_targets_on_reference_rows() {
    for r in reference() {
        if r.b >= 0.3 {
            // 2e-14: the crate's documented sf accuracy.
            assert!(rel(sf(r.b), r.sf) <= 2e-14, "sf at {}", r.b);
        }
        if (0.05..=0.82).contains(&r.b) {
            // 1e-13: the crate's documented cdf accuracy.
            assert!(rel(cdf(r.b), r.cdf) <= 1e-13, "cdf at {}", r.b);
        }
    }
}

/// The crate's accuracy targets on a dense 240-point grid of 40-digit mpmath values
/// (`tests/data/kolmogorov_mpmath_grid.csv`, made by `make_mpmath_grid.py` beside it).
#[test]
fn check01_accuracy_targets_on_dense_grid() {
    let text = include_str!("data/kolmogorov_mpmath_grid.csv");
    let mut rows = 0;
    for line in text.lines().skip(1) {
        let f: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let (b, q, c, d) = (f[0], f[1], f[2], f[3]);
        let v = kolmogorov(b);
        if b >= 0.3 {
            // 2e-14: the documented sf accuracy (the 4-term truncation near the cut-over is what
            // makes SciPy reach 1e-14; summing to rounding level does better).
            assert!(rel(v.sf, q) <= 2e-14, "sf at {b}: {} vs {q}", v.sf);
            // 1e-13 for the density on the same range.
            assert!(rel(v.pdf, d) <= 1e-13, "pdf at {b}: {} vs {d}", v.pdf);
        }
        if (0.05..=0.82).contains(&b) {
            // 1e-13: the documented cdf accuracy, down to F ≈ 1e-213 at b = 0.05, where the
            // argument π²/(8b²) ≈ 493 of the exponential alone contributes ~5e-14.
            assert!(rel(v.cdf, c) <= 1e-13, "cdf at {b}: {} vs {c}", v.cdf);
            assert!(rel(v.pdf, d) <= 1e-13, "pdf at {b}: {} vs {d}", v.pdf);
        }
        rows += 1;
    }
    assert_eq!(rows, 240);
}

/// Check 2: the two series agree, Q_alt + F_theta = 1 on [0.3, 3].
#[test]
fn check02_series_agree() {
    for i in 0..=270 {
        let b = 0.3 + 0.01 * f64::from(i);
        let s = sf_alternating_series(b) + cdf_theta_series(b);
        // abs 1e-15: both sums are of O(1) terms, each rounded to ~1 ulp.
        assert!(
            (s - 1.0).abs() <= 1e-15,
            "b = {b}: Q_alt + F_theta - 1 = {}",
            s - 1.0
        );
    }
}

/// Check 2 (continued): the density's two forms agree, via the evaluator on both sides of the
/// cut-over (the theta form just below, the alternating just above) and a central difference.
#[test]
fn check02_density_is_derivative_of_cdf() {
    for i in 1..=100 {
        let b = 0.2 + 0.03 * f64::from(i);
        let h = 1e-5;
        let fd = (cdf(b + h) - cdf(b - h)) / (2.0 * h);
        // Central difference: truncation ~h² f''' ~ 1e-9, rounding ~1e-16/h = 1e-11.
        assert!(
            (fd - pdf(b)).abs() <= 1e-8,
            "b = {b}: fd {fd} vs pdf {}",
            pdf(b)
        );
    }
}

fn grid_1000() -> impl Iterator<Item = f64> {
    (0..1000).map(|i| 0.05 + (6.0 - 0.05) * f64::from(i) / 999.0)
}

/// Check 3: the Leibniz bracket 2(e^{-2b²} − e^{-8b²}) ≤ Q ≤ 2e^{-2b²}, Q ≤ 1, Q decreasing,
/// pdf ≥ 0, on a 1000-point grid.
#[test]
fn check03_leibniz_bracket_and_shape() {
    let mut previous = f64::INFINITY;
    for b in grid_1000() {
        let q = sf(b);
        let upper = 2.0 * (-2.0 * b * b).exp();
        let lower = 2.0 * ((-2.0 * b * b).exp() - (-8.0 * b * b).exp());
        // One ulp of slack, as the spec allows: the bracket is tight to 1e-16 relative at b ≳ 2.
        let ulp = f64::EPSILON * q;
        assert!(q <= upper + ulp, "upper bracket at {b}");
        assert!(q >= lower - ulp, "lower bracket at {b}");
        assert!((0.0..=1.0).contains(&q));
        assert!(q <= previous, "Q not decreasing at {b}");
        assert!(pdf(b) >= 0.0);
        previous = q;
    }
}

/// Check 4: Q(Q⁻¹(p)) = p for p ∈ [1e-300, 0.5].
#[test]
fn check04_inverse_sf_round_trip() {
    for i in 0..=600 {
        let p = 0.5 * 10f64.powf(-f64::from(i) * 299.7 / 600.0);
        let b = inverse_sf(p).unwrap();
        // rtol 1e-10 (SciPy's test tolerance); compared in logs where Q underflows nowhere here.
        let back = ln_sf(b).exp();
        assert!(rel(back, p) <= 1e-10, "p = {p}: b = {b}, Q(b) = {back}");
    }
}

/// Check 4: F(F⁻¹(p)) = p for p ∈ [2⁻⁵², 0.5].
#[test]
fn check04_inverse_cdf_round_trip() {
    let lo = 2f64.powi(-52);
    for i in 0..=500 {
        let p = lo * (0.5 / lo).powf(f64::from(i) / 500.0);
        let b = inverse_cdf(p).unwrap();
        // rtol 1e-10, as check 4 requires.
        assert!(
            rel(cdf(b), p) <= 1e-10,
            "p = {p}: b = {b}, F(b) = {}",
            cdf(b)
        );
    }
}

/// Check 4: the quantiles of the theory spec §1.3 and SciPy's `kolmogi(0.5)`.
#[test]
fn check04_known_quantiles() {
    let cases = [
        (0.5, 0.827_573_555_189_907_7),
        (0.05, 1.358_098_639_322_550_7),
        (0.01, 1.627_623_611_518_950_4),
        (1e-3, 1.949_474_603_504_375_3),
        (1e-6, 2.693_386_134_452_709_7),
        (1e-9, 3.272_339_607_796_412_4),
    ];
    for (p, b) in cases {
        // rtol 1e-10 as check 4; the reference quantiles are correctly rounded.
        assert!(rel(inverse_sf(p).unwrap(), b) <= 1e-10, "Q⁻¹({p})");
    }
}

/// Round trips in b: inverting the side that carries the information returns b.
#[test]
fn inverse_round_trips_in_b() {
    for i in 1..=200 {
        let b = 0.06 + 0.05 * f64::from(i);
        let v = kolmogorov(b);
        let back = if b < kolmogorov::MEDIAN {
            inverse_cdf(v.cdf).unwrap()
        } else {
            inverse_sf(v.sf).unwrap()
        };
        // 1e-12: the inverse's conditioning (|F/(b f)| ≲ 10 here) times ~1e-14 value accuracy.
        assert!(rel(back, b) <= 1e-12, "b = {b}: back {back}");
    }
}

/// The log-domain survival function keeps working where Q underflows.
#[test]
fn ln_sf_deep_tail() {
    for b in [5.0, 10.0, 19.0, 30.0, 1e3, 1e150] {
        let exact = std::f64::consts::LN_2 - 2.0 * b * b;
        // Beyond b = 5 the correction ln(1 − e^{-6b²}) is below 1e-65: the relative error is
        // that of ln 2 − 2b² itself.
        assert!(rel(ln_sf(b), exact) <= 1e-15, "b = {b}");
    }
    // Continuity at the cut-over between the two branches of ln_sf and ln_cdf.
    let (below, above) = (0.82, 0.820_000_000_000_001);
    // 1e-13: the jump between the series must be at their truncation error, not more.
    assert!((ln_sf(below) - ln_sf(above)).abs() < 1e-13);
    assert!((ln_cdf(below) - ln_cdf(above)).abs() < 1e-13);
    // Deep lower tail: ln F from the theta form with u underflowing.
    let b = 0.02;
    let exact =
        (2.506_628_274_631_000_7_f64 / b).ln() - std::f64::consts::PI.powi(2) / (8.0 * b * b);
    assert!(rel(ln_cdf(b), exact) <= 1e-15);
}

/// Bad input is an error with a message that names the argument and the fix.
#[test]
fn inverse_rejects_bad_probabilities() {
    let msg = inverse_sf(1.5).unwrap_err().to_string();
    assert_eq!(msg, "p = 1.5 is out of range; it must satisfy 0 < p <= 1");
    let msg = inverse_sf(f64::NAN).unwrap_err().to_string();
    assert_eq!(
        msg,
        "p must be a finite number, got NaN; pass a finite value"
    );
    assert!(inverse_cdf(0.0).is_err());
    assert!(inverse_cdf(1.0).is_err());
    assert_eq!(inverse_sf(1.0).unwrap(), 0.0);
}

proptest! {
    #![proptest_config(common::property_config(256))]

    /// sf + cdf = 1 to rounding, and the values are probabilities.
    #[test]
    fn prop_sf_plus_cdf_is_one(b in 0.0f64..8.0) {
        let v = kolmogorov(b);
        // Each of sf, cdf is computed and the other is its complement: equality up to 1 ulp of 1.
        prop_assert!((v.sf + v.cdf - 1.0).abs() <= f64::EPSILON);
        prop_assert!((0.0..=1.0).contains(&v.sf));
        prop_assert!(v.pdf >= 0.0);
    }

    /// Monotonicity between any two points.
    #[test]
    fn prop_sf_monotone(b1 in 0.01f64..7.0, b2 in 0.01f64..7.0) {
        let (lo, hi) = if b1 < b2 { (b1, b2) } else { (b2, b1) };
        prop_assert!(sf(lo) >= sf(hi));
    }

    /// The inverse of a random tail probability is a root of the tail.
    #[test]
    fn prop_inverse_sf(lp in -690.0f64..-0.7) {
        let p = lp.exp();
        let b = inverse_sf(p).unwrap();
        // rtol 1e-10 in p, as check 4.
        prop_assert!(((ln_sf(b) - lp).abs()) <= 1e-10);
    }
}
