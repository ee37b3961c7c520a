//! The zero-failure upper confidence bound.
//!
//! # Statement
//!
//! If no event is seen in `n` independent trials, `{p : (1 − p)^n ≥ α}` is a one-sided `(1 − α)`
//! confidence set, so `p ≤ 1 − α^{1/n} ≈ ln(1/α)/n` (the "rule of three" for `α = 0.05`). It is
//! the Clopper–Pearson upper bound at `x = 0`.

use crate::error::{self, Result};

/// `1 − alpha^{1/trials}`, computed as `−expm1(ln(alpha)/trials)` so it keeps its digits for large
/// `trials`.
pub fn zero_failure_upper_bound(trials: u64, alpha: f64) -> Result<f64> {
    error::count_at_least("trials", trials, 1, "trials >= 1")?;
    error::level("alpha", alpha)?;
    Ok(-(alpha.ln() / trials as f64).exp_m1())
}

/// The smallest number of failure-free trials that certifies `p ≤ p_max` at level `alpha`:
/// `⌈ln α / ln(1 − p_max)⌉`.
pub fn zero_failure_trials_needed(p_max: f64, alpha: f64) -> Result<u64> {
    error::level("p_max", p_max)?;
    error::level("alpha", alpha)?;
    Ok((alpha.ln() / (-p_max).ln_1p()).ceil() as u64)
}
