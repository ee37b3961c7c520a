//! Binomial tail probabilities, two independent ways.
//!
//! * [`ln_upper_tail`] and [`ln_lower_tail`] use the incomplete-beta identities
//!   `P(X ≥ k) = I_p(k, n − k + 1)` and `P(X ≤ k) = I_{1−p}(n − k, k + 1)` (module [`super::beta`]).
//!   These are what the Clopper–Pearson interval inverts.
//! * [`ln_upper_tail_by_summation`] sums the probability mass function term by term in log space,
//!   starting at `k` and stopping once terms fall below the rounding level. It shares no code with
//!   the beta route and serves as the tests' oracle (practical for `n` up to about 10⁷).

use super::beta::{UnitPoint, ln_beta_inc};

/// `ln P(X ≥ k)` for `X ~ Bin(n, p)`, `p` given as a [`UnitPoint`].
pub fn ln_upper_tail(k: u64, n: u64, p: UnitPoint) -> f64 {
    if k == 0 {
        return 0.0;
    }
    if k > n {
        return f64::NEG_INFINITY;
    }
    ln_beta_inc(k as f64, (n - k + 1) as f64, p).0
}

/// `ln P(X ≤ k)` for `X ~ Bin(n, p)`.
pub fn ln_lower_tail(k: u64, n: u64, p: UnitPoint) -> f64 {
    if k >= n {
        return 0.0;
    }
    ln_beta_inc((n - k) as f64, (k + 1) as f64, p.mirror()).0
}

/// `ln P(X ≥ k)` by direct summation of `ln C(n, j) + j ln p + (n − j) ln(1 − p)`, `j = k, k+1, …`,
/// with `ln C(n, j)` built as an exact sum of logarithms of ratios (no gamma function).
/// Meant for `k` at or above the mean `np` (the terms then fall from the first one on).
pub fn ln_upper_tail_by_summation(k: u64, n: u64, p: f64) -> f64 {
    if k == 0 {
        return 0.0;
    }
    if k > n {
        return f64::NEG_INFINITY;
    }
    let ln_p = p.ln();
    let ln_q = (-p).ln_1p();
    let ln_choose: f64 = (1..=k).map(|i| ((n - k + i) as f64 / i as f64).ln()).sum();
    let mut ln_term = ln_choose + k as f64 * ln_p + (n - k) as f64 * ln_q;
    let first = ln_term;
    let mut sum = 1.0;
    let mut peak: f64 = 0.0;
    for j in k..n {
        ln_term += ((n - j) as f64 / (j + 1) as f64).ln() + ln_p - ln_q;
        let rel = (ln_term - first).exp();
        sum += rel;
        peak = peak.max(rel);
        if rel < 1e-18 * sum && rel < peak {
            break;
        }
    }
    first + sum.ln()
}

/// `ln P(X ≤ k)` by direct summation of the mass function from `j = k` down to 0, in log space.
/// Meant for `k` at or below the mean (the terms then fall from the first one on). `p` is passed
/// with `ln p` and `ln(1 − p)` so that tiny `p` keeps its digits.
pub fn ln_lower_tail_by_summation(k: u64, n: u64, ln_p: f64, ln_q: f64) -> f64 {
    if k >= n {
        return 0.0;
    }
    let ln_choose: f64 = (1..=k).map(|i| ((n - k + i) as f64 / i as f64).ln()).sum();
    let mut ln_term = ln_choose + k as f64 * ln_p + (n - k) as f64 * ln_q;
    let first = ln_term;
    let mut sum = 1.0;
    for j in (1..=k).rev() {
        // pmf(j − 1)/pmf(j) = j/(n − j + 1) · q/p
        ln_term += (j as f64 / (n - j + 1) as f64).ln() + ln_q - ln_p;
        let rel = (ln_term - first).exp();
        sum += rel;
        if rel < 1e-18 * sum {
            break;
        }
    }
    first + sum.ln()
}
