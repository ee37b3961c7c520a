//! The Wilson (1927) score interval for a binomial proportion.
//!
//! # Statement
//!
//! With `p̂ = x/n` and `z = Φ⁻¹(1 − α/2)`, the interval is
//! `(p̂ + z²/(2n) ± z √(p̂(1 − p̂)/n + z²/(4n²))) / (1 + z²/n)`: the set of `p` that a two-sided
//! score test with the null variance `p(1 − p)/n` does not reject. Approximate (its coverage can
//! dip below `1 − α`) but tighter than Clopper–Pearson.

use super::Interval;
use crate::error::{self, Result, TheoryError};
use crate::special::normal_quantile;

/// The two-sided Wilson interval for `successes` out of `trials` at level `alpha`.
pub fn wilson(successes: u64, trials: u64, alpha: f64) -> Result<Interval> {
    error::count_at_least("trials", trials, 1, "trials >= 1")?;
    error::level("alpha", alpha)?;
    if successes > trials {
        return Err(TheoryError::CountOutOfRange {
            name: "successes",
            value: successes,
            expected: "successes <= trials",
        });
    }
    let n = trials as f64;
    let p = successes as f64 / n;
    let z = -normal_quantile(alpha / 2.0);
    let z2 = z * z;
    let centre = p + z2 / (2.0 * n);
    let half = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    let denom = 1.0 + z2 / n;
    Ok(Interval {
        // At x = 0 (x = n) the end is exactly 0 (1); rounding would leave it a hair off.
        low: if successes == 0 {
            0.0
        } else {
            ((centre - half) / denom).max(0.0)
        },
        high: if successes == trials {
            1.0
        } else {
            ((centre + half) / denom).min(1.0)
        },
    })
}
