//! The Clopper–Pearson (1934) exact binomial confidence interval.
//!
//! # Statement
//!
//! For `x` successes in `n` trials and level `α`, the two-sided interval is `[p_L, p_U]` with
//! `P(X ≥ x | p_L) = α/2` (and `p_L = 0` if `x = 0`) and `P(X ≤ x | p_U) = α/2` (and `p_U = 1` if
//! `x = n`). Equivalently `p_L = Beta⁻¹(α/2; x, n − x + 1)` and `p_U = Beta⁻¹(1 − α/2; x + 1, n − x)`.
//! Its coverage is at least `1 − α` for every `p`.
//!
//! # Method
//!
//! Each end is the root of a monotone function of the logit `t = ln(p/(1 − p))`: the log of the
//! binomial tail minus `ln(α/2)`, found by bisection on `t ∈ [−745, 745]` to full precision. The
//! tail at the root is the small one, which the log-space incomplete beta computes to full relative
//! accuracy, so both ends stay accurate in the rare-event corner (`x` near 0 or `n`, `n` up to
//! 10¹², `α` down to 1e-300). Working in the logit keeps `p` and `1 − p` both exact.

use super::Interval;
use super::beta::UnitPoint;
use super::binomial::{ln_lower_tail, ln_upper_tail};
use crate::error::{self, Result, TheoryError};

/// The two-sided Clopper–Pearson interval for `successes` out of `trials` at level `alpha`.
///
/// ```
/// use g2sd_monte_carlo::stats::clopper_pearson;
/// // No events in 10⁹ trials: the upper end is 1 − (α/2)^{1/n} ≈ ln(2/α)/n.
/// let ci = clopper_pearson(0, 1_000_000_000, 1e-6).unwrap();
/// assert_eq!(ci.low, 0.0);
/// // The approximation ln(2/α)/n is off by a relative ln(2/α)/(2n) ≈ 7e-9; 1e-6 is loose.
/// assert!((ci.high / (2e6_f64.ln() / 1e9) - 1.0).abs() < 1e-6);
/// ```
pub fn clopper_pearson(successes: u64, trials: u64, alpha: f64) -> Result<Interval> {
    error::count_at_least("trials", trials, 1, "trials >= 1")?;
    error::level("alpha", alpha)?;
    if successes > trials {
        return Err(TheoryError::CountOutOfRange {
            name: "successes",
            value: successes,
            expected: "successes <= trials",
        });
    }
    let target = (alpha / 2.0).ln();
    let low = if successes == 0 {
        0.0
    } else {
        solve_logit(|p| ln_upper_tail(successes, trials, p) - target, true).x
    };
    let high = if successes == trials {
        1.0
    } else {
        solve_logit(|p| ln_lower_tail(successes, trials, p) - target, false).x
    };
    Ok(Interval { low, high })
}

/// The one-sided `(1 − alpha)` upper Clopper–Pearson bound: `P(X ≤ x | p_U) = alpha`.
pub fn clopper_pearson_upper(successes: u64, trials: u64, alpha: f64) -> Result<f64> {
    Ok(clopper_pearson(
        successes,
        trials,
        2.0 * error::level("alpha", alpha)?.min(0.5),
    )?
    .high)
}

/// Finds the logit root of `g`, which is increasing in `p` if `increasing`, else decreasing.
fn solve_logit(g: impl Fn(UnitPoint) -> f64, increasing: bool) -> UnitPoint {
    let (mut lo, mut hi) = (-745.0_f64, 745.0_f64);
    for _ in 0..400 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        let below = g(UnitPoint::from_logit(mid)) < 0.0;
        if below == increasing {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    UnitPoint::from_logit(0.5 * (lo + hi))
}
