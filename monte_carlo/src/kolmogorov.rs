//! The Kolmogorov distribution: the law of `K = sup_{t∈[0,1]} |B°_t|` for a standard Brownian
//! bridge `B°`.
//!
//! # Statement
//!
//! With `Q(b) = P(K > b)` and `F(b) = 1 − Q(b)`,
//!
//! * alternating form: `Q(b) = 2 Σ_{k≥1} (−1)^{k−1} e^{−2k²b²}`,
//! * Jacobi-theta form: `F(b) = (√(2π)/b) Σ_{k≥1} e^{−(2k−1)²π²/(8b²)}`,
//! * density: `f(b) = 8b Σ_{k≥1} (−1)^{k−1} k² e^{−2k²b²}
//!   = (√(2π)/b²) Σ_{k≥1} ((2k−1)²π²/(4b²) − 1) e^{−(2k−1)²π²/(8b²)}`.
//!
//! Both series converge for every `b > 0`; each is fast on one side of the median
//! (`b ≈ 0.8276`). [`kolmogorov`] evaluates the theta form for `b ≤` [`CUTOVER`], where the cdf
//! is the small, accurately computed quantity, and the alternating form above it, where the
//! survival function is. The other one is its complement. Series are summed until the next term
//! is below the rounding level of the sum, not to a fixed number of terms.
//!
//! # Accuracy (checked in `tests/kolmogorov.rs`)
//!
//! * `sf` relative error ≤ 2e-14 for `b ≥ 0.3`; `cdf` relative error ≤ 1e-13 on `[0.05, 0.82]`;
//! * [`ln_sf`] keeps full relative accuracy of `ln Q` where `Q` underflows (`b` up to 1e150);
//! * [`inverse_sf`] and [`inverse_cdf`] round trips to rtol 1e-10 for `p` down to 1e-300 and
//!   2⁻⁵² respectively.
//!
//! # Departures from the paper
//!
//! None: the paper quotes the alternating series only. The theta form is the standard identity
//! (Poisson summation) needed for an accurate lower tail.

use crate::error::{self, Result};
use std::f64::consts::{LN_2, PI};

/// The argument at which evaluation switches from the theta series to the alternating series.
pub const CUTOVER: f64 = 0.82;

/// The median of the Kolmogorov distribution, `Q⁻¹(1/2)`.
pub const MEDIAN: f64 = 0.827_573_555_189_907_7;

/// `√(2π)`.
const SQRT_2PI: f64 = 2.506_628_274_631_000_7;

/// `π²/8` split into a double and the rounding error of that double.
const PI2_8_HI: f64 = 1.233_700_550_136_169_7;
const PI2_8_LO: f64 = 7.831_619_385_924_639e-17;

/// Below this argument `e^{−π²/(8b²)}` underflows, and `F(b)` is zero in double precision.
const UNDERFLOW_B: f64 = 0.0406;

/// The survival function, the cdf and the density of `K` at one point, computed together.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct KolmogorovValues {
    /// `Q(b) = P(K > b)`.
    pub sf: f64,
    /// `F(b) = P(K ≤ b)`.
    pub cdf: f64,
    /// The density `f(b)`.
    pub pdf: f64,
}

/// `Q(b)`, `F(b)` and `f(b)` together. For `b ≤ 0` (and NaN) it returns `sf = 1, cdf = 0, pdf = 0`.
///
/// ```
/// let v = g2sd_monte_carlo::kolmogorov::kolmogorov(1.0);
/// // Q(1) from the reference table; 1e-15 is a few ulps of the value.
/// assert!((v.sf - 0.26999967167735456).abs() < 1e-15);
/// ```
pub fn kolmogorov(b: f64) -> KolmogorovValues {
    if b.is_nan() || b <= UNDERFLOW_B {
        return KolmogorovValues {
            sf: 1.0,
            cdf: 0.0,
            pdf: 0.0,
        };
    }
    if b <= CUTOVER {
        let (cdf, pdf) = theta_cdf_pdf(b);
        KolmogorovValues {
            sf: 1.0 - cdf,
            cdf,
            pdf,
        }
    } else {
        let (sf, pdf) = alternating_sf_pdf(b);
        KolmogorovValues {
            sf,
            cdf: 1.0 - sf,
            pdf,
        }
    }
}

/// `Q(b) = P(K > b)`.
pub fn sf(b: f64) -> f64 {
    kolmogorov(b).sf
}

/// `F(b) = P(K ≤ b)`.
pub fn cdf(b: f64) -> f64 {
    kolmogorov(b).cdf
}

/// The density `f(b)`.
pub fn pdf(b: f64) -> f64 {
    kolmogorov(b).pdf
}

/// `ln Q(b)`, accurate where `Q(b)` itself underflows.
///
/// Above the cut-over, `ln Q = ln 2 − 2b² + ln(1 − v³ + v⁸ − …)` with `v = e^{−2b²}`; below it,
/// `ln(1 − F)`.
pub fn ln_sf(b: f64) -> f64 {
    if b.is_nan() || b <= UNDERFLOW_B {
        return 0.0;
    }
    if b <= CUTOVER {
        (-theta_cdf_pdf(b).0).ln_1p()
    } else {
        LN_2 - 2.0 * b * b + alternating_tail_factor(b).0.ln()
    }
}

/// `ln F(b)`, accurate where `F(b)` underflows (`b` below about 0.04). Returns `−∞` for `b ≤ 0`.
pub fn ln_cdf(b: f64) -> f64 {
    if b.is_nan() || b <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if b <= CUTOVER {
        let (s, _) = theta_sums(b);
        let (hi, lo) = theta_exponent(b);
        (SQRT_2PI / b).ln() - hi - lo + s.ln()
    } else {
        (-alternating_sf_pdf(b).0).ln_1p()
    }
}

/// `Q(b)` from the alternating series alone, at any `b > 0`. Slow below 0.3; for checks.
pub fn sf_alternating_series(b: f64) -> f64 {
    let v = (-2.0 * b * b).exp();
    let mut sum = 0.0;
    let mut sign = 1.0;
    for k in 1..10_000u32 {
        let k = f64::from(k);
        let term = (-2.0 * k * k * b * b).exp();
        sum += sign * term;
        sign = -sign;
        if term < 1e-18 * v {
            break;
        }
    }
    2.0 * sum
}

/// `F(b)` from the theta series alone, at any `b > 0`. Slow above 3; for checks.
pub fn cdf_theta_series(b: f64) -> f64 {
    let a = PI * PI / (8.0 * b * b);
    let mut sum = 0.0;
    for k in 1..10_000u32 {
        let j = f64::from(2 * k - 1);
        let term = (-j * j * a).exp();
        sum += term;
        if term < 1e-18 * sum {
            break;
        }
    }
    SQRT_2PI / b * sum
}

/// The sums of the theta form relative to their first term:
/// `s = Σ_k u^{(2k−1)²−1}` and `t = Σ_k ((2k−1)²π²/(4b²) − 1) u^{(2k−1)²−1}`, `u = e^{−π²/(8b²)}`.
///
/// `u^{(2k−1)²−1} = u^{4k(k−1)}`, so consecutive terms differ by the factor `u^{8k}`, which is
/// updated by one multiplication with `u⁸`: one exponential for the whole sum.
fn theta_sums(b: f64) -> (f64, f64) {
    let a = PI * PI / (8.0 * b * b);
    theta_sums_with(a, (-8.0 * a).exp())
}

/// [`theta_sums`] with the exponent `a = π²/(8b²)` and `u⁸` supplied.
fn theta_sums_with(a: f64, u8: f64) -> (f64, f64) {
    let (mut s, mut t) = (1.0, 2.0 * a - 1.0);
    let (mut rel, mut ratio) = (1.0, u8);
    for k in 1..64u32 {
        rel *= ratio;
        ratio *= u8;
        if rel < 1e-18 {
            break;
        }
        let j = f64::from(2 * k + 1);
        s += rel;
        t += (2.0 * j * j * a - 1.0) * rel;
    }
    (s, t)
}

/// The theta exponent `π²/(8b²)` as an unevaluated sum `hi + lo`.
///
/// At `b = 0.05` the exponent is about 493, so a relative error of a few ulps in it would cost
/// 1e-13 in `F`; the split (error-free product `b²` via `fma`, and the tail of `π²/8`) keeps the
/// result at the accuracy of `exp` itself.
fn theta_exponent(b: f64) -> (f64, f64) {
    let b2 = b * b;
    let b2_err = b.mul_add(b, -b2);
    let hi = PI2_8_HI / b2;
    let r = (-hi).mul_add(b2, PI2_8_HI);
    let lo = (r - hi * b2_err + PI2_8_LO) / b2;
    (hi, lo)
}

/// `(F(b), f(b))` from the theta form, `0.0406 < b ≤ CUTOVER` (and beyond, more slowly).
fn theta_cdf_pdf(b: f64) -> (f64, f64) {
    let (hi, lo) = theta_exponent(b);
    let u = (-hi).exp() * (1.0 - lo);
    let u2 = u * u;
    let u4 = u2 * u2;
    let (s, t) = theta_sums_with(hi, u4 * u4);
    let w = SQRT_2PI / b;
    (w * u * s, (w / b * u * t).max(0.0))
}

/// The alternating sums relative to their first term:
/// `(Σ_k (−1)^{k−1} v^{k²−1}, Σ_k (−1)^{k−1} k² v^{k²−1})`, `v = e^{−2b²}`.
///
/// Consecutive terms differ by `v^{2k+1}`, updated by one multiplication with `v²`, so the sum
/// costs one exponential.
fn alternating_tail_factor(b: f64) -> (f64, f64) {
    alternating_sums((-2.0 * b * b).exp())
}

/// [`alternating_tail_factor`] with `v = e^{−2b²}` supplied.
fn alternating_sums(v: f64) -> (f64, f64) {
    let v2 = v * v;
    let (mut s, mut t) = (1.0, 1.0);
    let (mut rel, mut ratio) = (1.0, v2 * v);
    let mut sign = 1.0;
    for k in 2..64u32 {
        rel *= ratio;
        ratio *= v2;
        if rel < 1e-18 {
            break;
        }
        sign = -sign;
        let k = f64::from(k);
        s += sign * rel;
        t += sign * k * k * rel;
    }
    (s, t)
}

/// `(Q(b), f(b))` from the alternating form.
fn alternating_sf_pdf(b: f64) -> (f64, f64) {
    let v = (-2.0 * b * b).exp();
    let (s, t) = alternating_sums(v);
    ((2.0 * v * s).clamp(0.0, 1.0), (8.0 * b * v * t).max(0.0))
}

/// `d ln Q / db = −f/Q`, computed without forming `f` or `Q` (so it stays finite in the deep tail).
fn ln_sf_slope(b: f64) -> f64 {
    if b <= CUTOVER {
        let v = kolmogorov(b);
        -v.pdf / v.sf
    } else {
        let (s, t) = alternating_tail_factor(b);
        -4.0 * b * t / s
    }
}

/// `d ln F / db = f/F`, computed from the sums so it stays finite where `F` underflows.
fn ln_cdf_slope(b: f64) -> f64 {
    if b <= CUTOVER {
        let (s, t) = theta_sums(b);
        t / (b * s)
    } else {
        let v = kolmogorov(b);
        v.pdf / v.cdf
    }
}

/// The `b` with `Q(b) = p`, for `0 < p ≤ 1`. `inverse_sf(1) = 0`.
///
/// Above the median it solves `ln Q(b) = ln p` by safeguarded Newton on a bracket; below the
/// median (`p > 1/2`) it solves `ln F(b) = ln(1 − p)`. Close to `p = 1` the input `p` itself
/// carries little information about `b`: use [`inverse_cdf`] with `1 − p` computed exactly.
///
/// ```
/// let b = g2sd_monte_carlo::kolmogorov::inverse_sf(0.05).unwrap();
/// // Q⁻¹(0.05) from the reference table; 1e-13 allows a few ulps of Newton convergence.
/// assert!((b - 1.3580986393225507).abs() < 1e-13);
/// ```
pub fn inverse_sf(p: f64) -> Result<f64> {
    error::probability("p", p)?;
    if p == 1.0 {
        return Ok(0.0);
    }
    Ok(if p <= 0.5 {
        invert_upper(p.ln())
    } else {
        invert_lower((-p).ln_1p())
    })
}

/// The `b` with `F(b) = p`, for `0 < p < 1`.
///
/// Below the median it solves `ln F(b) = ln p`; above it, `ln Q(b) = ln(1 − p)`.
pub fn inverse_cdf(p: f64) -> Result<f64> {
    error::finite("p", p)?;
    if !(p > 0.0 && p < 1.0) {
        return Err(crate::TheoryError::OutOfRange {
            name: "p",
            value: p,
            expected: "0 < p < 1",
        });
    }
    Ok(if p <= 0.5 {
        invert_lower(p.ln())
    } else {
        invert_upper((-p).ln_1p())
    })
}

/// Solves `ln Q(b) = target` for `target ≤ ln(1/2)`, i.e. `b ≥ MEDIAN`.
fn invert_upper(target: f64) -> f64 {
    // Q(b) ≤ 2e^{−2b²}, so Q is already below p at the Lemma's inverse: an upper end.
    let hi = ((LN_2 - target) / 2.0).sqrt().max(MEDIAN) + 1e-3;
    let start = ((LN_2 - target) / 2.0).sqrt().max(MEDIAN);
    newton_bracketed(|b| ln_sf(b) - target, ln_sf_slope, CUTOVER, hi, start)
}

/// Solves `ln F(b) = target` for `target ≤ ln(1/2)`, i.e. `b ≤ MEDIAN`.
fn invert_lower(target: f64) -> f64 {
    // From ln F ≈ ln(√(2π)/b) − π²/(8b²): two fixed-point steps give a good start.
    let mut start: f64 = 0.5;
    for _ in 0..2 {
        let l = (SQRT_2PI / start).ln() - target;
        start = (PI * PI / (8.0 * l)).sqrt().min(MEDIAN);
    }
    newton_bracketed(|b| ln_cdf(b) - target, ln_cdf_slope, 0.02, 0.84, start)
}

/// Newton's method on a monotone `g` with a bracket `[lo, hi]` around its root: a step that
/// would leave the bracket is replaced by bisection, and the bracket shrinks every iteration.
fn newton_bracketed(
    g: impl Fn(f64) -> f64,
    slope: impl Fn(f64) -> f64,
    mut lo: f64,
    mut hi: f64,
    start: f64,
) -> f64 {
    let g_lo_sign = g(lo).signum();
    let mut x = start.clamp(lo, hi);
    for _ in 0..200 {
        let gx = g(x);
        if gx == 0.0 {
            return x;
        }
        if gx.signum() == g_lo_sign {
            lo = x;
        } else {
            hi = x;
        }
        let newton = x - gx / slope(x);
        let next = if newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        if (next - x).abs() <= 2.0 * f64::EPSILON * x.abs() || hi - lo <= f64::EPSILON * hi {
            return next;
        }
        x = next;
    }
    x
}
