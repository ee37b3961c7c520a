//! The empirical Bernstein interval for the mean of variables in `[0, 1]` (Maurer & Pontil,
//! 2009, Theorem 4): with probability at least `1 − δ`,
//! `E X ≤ X̄ + √(2 V ln(2/δ)/n) + 7 ln(2/δ)/(3(n − 1))`, `V` the unbiased sample variance.
//!
//! Applied to each side at `δ = α/2`, it gives a two-sided interval of level `α` that, unlike a
//! z-interval, keeps a positive width when every observation is tiny: a rare-event estimate of
//! 10⁻⁸ from a million paths is reported with an honest upper end, not a zero-width interval.

use super::Interval;
use crate::error::{Result, TheoryError};

/// The two-sided empirical Bernstein interval of level `alpha` for the mean of `n ≥ 2`
/// observations in `[0, 1]` with sample mean `mean` and unbiased sample variance `variance`,
/// clipped to `[0, 1]`.
///
/// # Errors
/// [`TheoryError`] for `n < 2`, `alpha` outside `(0, 1)`, or a mean or variance that no sample
/// in `[0, 1]` can have.
pub fn empirical_bernstein(mean: f64, variance: f64, n: u64, alpha: f64) -> Result<Interval> {
    if n < 2 {
        return Err(TheoryError::CountOutOfRange {
            name: "n",
            value: n,
            expected: "n >= 2",
        });
    }
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(TheoryError::OutOfRange {
            name: "alpha",
            value: alpha,
            expected: "0 < alpha < 1",
        });
    }
    if !(0.0..=1.0).contains(&mean) {
        return Err(TheoryError::OutOfRange {
            name: "mean",
            value: mean,
            expected: "0 <= mean <= 1 (observations in [0, 1])",
        });
    }
    // The largest unbiased variance of n values in [0, 1] is n/(4(n − 1)).
    let max_variance = 0.25 * n as f64 / (n as f64 - 1.0);
    if !(0.0..=max_variance * (1.0 + 1e-12)).contains(&variance) {
        return Err(TheoryError::OutOfRange {
            name: "variance",
            value: variance,
            expected: "0 <= variance <= n/(4(n - 1)) (observations in [0, 1])",
        });
    }
    let nf = n as f64;
    let log_term = (4.0 / alpha).ln(); // ln(2/δ) with δ = α/2 per side
    let half = (2.0 * variance * log_term / nf).sqrt() + 7.0 * log_term / (3.0 * (nf - 1.0));
    Ok(Interval {
        low: (mean - half).max(0.0),
        high: (mean + half).min(1.0),
    })
}
