//! Special functions the rest of the crate needs, written from their defining series and
//! continued fractions: `ln Γ`, the error function, the standard normal distribution and its
//! quantile, exponentially scaled modified Bessel functions `I₀`, `I₁`, and the confluent
//! hypergeometric function `₁F₁(a; b; −x)` for `x ≥ 0`.
//!
//! Accuracy targets are those the callers need (about 1e-14 relative); each function states its
//! method. The tests compare them with independent representations of the same quantity.

use std::f64::consts::{FRAC_2_SQRT_PI, PI, SQRT_2};

/// `ln(2π)/2`.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// Lanczos coefficients for g = 7, nine terms (relative accuracy about 1e-15 for x > 0).
const LANCZOS: [f64; 9] = [
    0.999_999_999_999_809_9,
    676.520_368_121_885_1,
    -1_259.139_216_722_402_8,
    771.323_428_777_653_1,
    -176.615_029_162_140_6,
    12.507_343_278_686_905,
    -0.138_571_095_265_720_12,
    9.984_369_578_019_572e-6,
    1.505_632_735_149_311_6e-7,
];

/// `ln Γ(x)` for `x > 0`, by the Lanczos approximation (g = 7).
pub fn ln_gamma(x: f64) -> f64 {
    if x < 0.5 {
        // Reflection keeps the approximation in its accurate range.
        return (PI / (PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let z = x - 1.0;
    let mut sum = LANCZOS[0];
    for (i, c) in LANCZOS.iter().enumerate().skip(1) {
        sum += c / (z + i as f64);
    }
    let t = z + 7.5;
    HALF_LN_2PI + (z + 0.5) * t.ln() - t + sum.ln()
}

/// The Stirling remainder `ln Γ(x) − [(x − ½) ln x − x + ln(2π)/2]` for `x > 0`.
///
/// For large `x` this is computed from its asymptotic series, so that `ln B(a, b)` for huge
/// arguments does not lose digits to cancellation.
pub fn stirling_remainder(x: f64) -> f64 {
    if x >= 10.0 {
        let r = 1.0 / (x * x);
        (1.0 / 12.0 - r * (1.0 / 360.0 - r * (1.0 / 1260.0 - r * (1.0 / 1680.0)))) / x
    } else {
        ln_gamma(x) - ((x - 0.5) * x.ln() - x + HALF_LN_2PI)
    }
}

/// `ln B(a, b) = ln Γ(a) + ln Γ(b) − ln Γ(a + b)` for `a, b > 0`, with the large parts of the
/// log-gammas cancelled analytically whenever an argument is large (so `ln B(5, 10⁹)` keeps
/// absolute accuracy ~1e-15 instead of losing digits to `ln Γ(10⁹) ≈ 2e10`).
pub fn ln_beta(a: f64, b: f64) -> f64 {
    let (small, large) = if a <= b { (a, b) } else { (b, a) };
    let s = a + b;
    if large < 10.0 {
        return ln_gamma(a) + ln_gamma(b) - ln_gamma(s);
    }
    // ln Γ(large) − ln Γ(s) = (large − ½) ln(large/s) − small ln s + small + δ(large) − δ(s).
    let ratio_term = (large - 0.5) * (-(small / large).ln_1p());
    let diff =
        ratio_term - small * s.ln() + small + stirling_remainder(large) - stirling_remainder(s);
    if small < 10.0 {
        ln_gamma(small) + diff
    } else {
        // ln Γ(small) by Stirling: (small − ½) ln small − small + ln(2π)/2 + δ(small).
        (small - 0.5) * small.ln() - small + HALF_LN_2PI + stirling_remainder(small) + diff
    }
}

/// The error function `erf(x)`.
///
/// For `|x| < 2.5` it uses the all-positive series
/// `erf x = (2/√π) e^{−x²} Σ 2ⁿ x^{2n+1} / (1·3·…·(2n+1))`, which has no cancellation; beyond
/// that, `1 − erfc(x)`.
pub fn erf(x: f64) -> f64 {
    let ax = x.abs();
    let v = if ax < 2.5 {
        erf_series(ax)
    } else {
        1.0 - erfc_continued_fraction(ax)
    };
    v.copysign(x)
}

/// The complementary error function `erfc(x) = 1 − erf(x)`, accurate in relative terms in the
/// upper tail (continued fraction for `x ≥ 2.5`).
pub fn erfc(x: f64) -> f64 {
    if x < 0.0 {
        2.0 - erfc(-x)
    } else if x < 2.5 {
        1.0 - erf_series(x)
    } else {
        erfc_continued_fraction(x)
    }
}

fn erf_series(x: f64) -> f64 {
    let x2 = x * x;
    let mut term = x;
    let mut sum = x;
    let mut n = 0.0;
    while term > 1e-17 * sum {
        n += 1.0;
        term *= 2.0 * x2 / (2.0 * n + 1.0);
        sum += term;
    }
    FRAC_2_SQRT_PI * (-x2).exp() * sum
}

/// `erfc(x) = e^{−x²}/√π · 1/(x + (1/2)/(x + 1/(x + (3/2)/(x + …))))`, evaluated by the modified
/// Lentz method. Converges quickly for `x ≥ 2.5`.
fn erfc_continued_fraction(x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut f = x;
    let mut c = x;
    let mut d = 0.0;
    for k in 1..500 {
        let a = k as f64 / 2.0;
        d = x + a * d;
        d = if d.abs() < TINY { TINY } else { d };
        c = x + a / c;
        c = if c.abs() < TINY { TINY } else { c };
        d = 1.0 / d;
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    (-x * x).exp() / (f * PI.sqrt())
}

/// The standard normal cdf `Φ(x)`, accurate in relative terms in both tails.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x / SQRT_2)
}

/// The standard normal survival function `1 − Φ(x)`, accurate in relative terms in the upper tail.
pub fn normal_sf(x: f64) -> f64 {
    0.5 * erfc(x / SQRT_2)
}

/// The standard normal density.
pub fn normal_pdf(x: f64) -> f64 {
    (-0.5 * x * x).exp() / (2.0 * PI).sqrt()
}

/// The standard normal quantile `Φ⁻¹(p)` for `0 < p < 1`.
///
/// A rational starting value (Abramowitz & Stegun 26.2.23, error below 4.5e-4) is refined by
/// Halley steps on the tail that is small, so the result is accurate in both tails.
pub fn normal_quantile(p: f64) -> f64 {
    // For p near 1 the input has already lost the digits of 1 − p; callers that know the upper
    // tail should pass it to `−normal_quantile(tail)` instead.
    if p > 0.5 {
        return -normal_quantile_lower(1.0 - p);
    }
    normal_quantile_lower(p)
}

/// `Φ⁻¹(p)` for `0 < p <= 1/2`.
fn normal_quantile_lower(p: f64) -> f64 {
    let t = (-2.0 * p.ln()).sqrt();
    let num = 2.515_517 + t * (0.802_853 + t * 0.010_328);
    let den = 1.0 + t * (1.432_788 + t * (0.189_269 + t * 0.001_308));
    let mut x = -(t - num / den);
    for _ in 0..4 {
        // Halley's method on Φ(x) − p, with the relative residual so the tail keeps its digits.
        let e = normal_cdf(x) - p;
        let u = e / normal_pdf(x);
        let step = u / (1.0 + 0.5 * x * u);
        x -= step;
        if step.abs() <= 1e-16 * x.abs().max(1.0) {
            break;
        }
    }
    x
}

/// `e^{−x} I₀(x)` for `x ≥ 0` (power series below 30, asymptotic expansion above).
pub fn bessel_i0_scaled(x: f64) -> f64 {
    bessel_i_scaled(0, x)
}

/// `e^{−x} I₁(x)` for `x ≥ 0` (power series below 30, asymptotic expansion above).
pub fn bessel_i1_scaled(x: f64) -> f64 {
    bessel_i_scaled(1, x)
}

fn bessel_i_scaled(nu: u32, x: f64) -> f64 {
    let nu_f = f64::from(nu);
    if x < 30.0 {
        // I_ν(x) = Σ (x/2)^{2k+ν} / (k! (k+ν)!), positive terms.
        let h = 0.5 * x;
        let mut term = if nu == 0 { 1.0 } else { h };
        let mut sum = term;
        let mut k = 0.0;
        while term > 1e-17 * sum {
            k += 1.0;
            term *= h * h / (k * (k + nu_f));
            sum += term;
        }
        sum * (-x).exp()
    } else {
        // e^{−x} I_ν(x) ~ (2πx)^{−1/2} Σ (−1)^k a_k(ν) / x^k, a_k = Π_{j≤k} (4ν² − (2j−1)²) / (k! 8^k).
        let mu = 4.0 * nu_f * nu_f;
        let mut term = 1.0;
        let mut sum = 1.0;
        for k in 1..40 {
            let j = 2.0 * k as f64 - 1.0;
            let next = -term * (mu - j * j) / (k as f64 * 8.0 * x);
            if next.abs() >= term.abs() {
                break;
            }
            term = next;
            sum += term;
            if term.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        sum / (2.0 * PI * x).sqrt()
    }
}

/// `₁F₁(a; b; −x)` for `x ≥ 0` and `b > 0`, `b − a > 0`.
///
/// For moderate `x` it applies Kummer's transformation `₁F₁(a; b; −x) = e^{−x} ₁F₁(b − a; b; x)`,
/// whose series has positive terms when `b − a > 0`. For large `x` it uses the asymptotic
/// expansion `Γ(b)/Γ(b − a) x^{−a} Σₙ (a)ₙ (a − b + 1)ₙ / n! · x^{−n}`, summed until its terms
/// stop decreasing (the error is then of the order of the smallest term, about `e^{−x}`).
pub fn hyp1f1_neg(a: f64, b: f64, x: f64) -> f64 {
    if x > 60.0 + 2.0 * b.abs() {
        let mut term = 1.0;
        let mut sum = 1.0;
        for n in 0..200 {
            let nf = n as f64;
            let next = term * (a + nf) * (a - b + 1.0 + nf) / ((nf + 1.0) * x);
            if next.abs() >= term.abs() && n > 0 {
                break;
            }
            term = next;
            sum += term;
            if term.abs() <= 1e-17 * sum.abs() {
                break;
            }
        }
        (ln_gamma(b) - ln_gamma(b - a) - a * x.ln()).exp() * sum
    } else {
        let c = b - a;
        let mut term = 1.0;
        let mut sum = 1.0;
        let mut n = 0.0;
        // Terms rise until n ≈ x and then fall; stop once past the peak and negligible.
        while n < x || term > 1e-17 * sum {
            term *= (c + n) / (b + n) * x / (n + 1.0);
            sum += term;
            n += 1.0;
        }
        (-x).exp() * sum
    }
}
