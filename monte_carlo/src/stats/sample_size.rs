//! Sample-size planning for estimating a probability `p`: how many independent trials give an
//! interval of a target half-width `w` (or relative error), at level `α`.
//!
//! * **Okamoto–Hoeffding** (Okamoto, 1959; Hoeffding, 1963): `P(|p̂ − p| ≥ w) ≤ 2e^{−2nw²}`, so
//!   `n = ⌈ln(2/α)/(2w²)⌉` suffices for every `p`: distribution-free, and pessimistic for rare
//!   events.
//! * **Relative Chernoff**: `P(|p̂ − p| ≥ εp) ≤ 2e^{−nε²p/3}` for `0 < ε ≤ 1`, so
//!   `n = ⌈3 ln(2/α)/(ε² p)⌉` gives a relative error `ε`: the right scale for rare events.
//! * **Exact Clopper–Pearson**: the smallest `n` (found by search) at which the two-sided
//!   Clopper–Pearson interval of the expected count `round(np)` has half-width at most `w`:
//!   what the toolkit's interval will report if the estimate lands at `p`.
//! * **Zero failures**: the failure-free trials that certify `p ≤ p_max`
//!   ([`super::zero_failure::zero_failure_trials_needed`]).

use serde::Serialize;

use super::clopper_pearson::clopper_pearson;
use super::zero_failure::zero_failure_trials_needed;
use crate::error::{self, Result, TheoryError};

/// The sizes of [`plan_samples`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SamplePlan {
    /// The probability planned for.
    pub p: f64,
    /// The target half-width.
    pub half_width: f64,
    /// The level.
    pub alpha: f64,
    /// Okamoto–Hoeffding's distribution-free size.
    pub hoeffding: u64,
    /// The relative Chernoff size for relative error `half_width / p` (none when that exceeds 1).
    pub chernoff_relative: Option<u64>,
    /// The exact Clopper–Pearson size.
    pub clopper_pearson: u64,
    /// Failure-free trials that certify `p ≤ half_width` (the zero-failure plan for a target
    /// upper bound).
    pub zero_failure: u64,
}

fn open_unit(name: &'static str, v: f64) -> Result<f64> {
    error::finite(name, v)?;
    if v > 0.0 && v < 1.0 {
        Ok(v)
    } else {
        Err(TheoryError::OutOfRange {
            name,
            value: v,
            expected: "a value strictly between 0 and 1",
        })
    }
}

/// `⌈ln(2/α)/(2w²)⌉`.
///
/// # Errors
/// For `w` outside `(0, 1)` or `α` outside `(0, 1)`.
pub fn hoeffding_samples(half_width: f64, alpha: f64) -> Result<u64> {
    open_unit("half_width", half_width)?;
    error::level("alpha", alpha)?;
    Ok(((2.0 / alpha).ln() / (2.0 * half_width * half_width)).ceil() as u64)
}

/// `⌈3 ln(2/α)/(ε² p)⌉`.
///
/// # Errors
/// For `p` or `α` outside `(0, 1)`, or `ε` outside `(0, 1]`.
pub fn chernoff_relative_samples(p: f64, relative: f64, alpha: f64) -> Result<u64> {
    open_unit("p", p)?;
    error::level("alpha", alpha)?;
    if !(relative > 0.0 && relative <= 1.0) {
        return Err(TheoryError::OutOfRange {
            name: "relative error",
            value: relative,
            expected: "0 < relative error <= 1",
        });
    }
    Ok((3.0 * (2.0 / alpha).ln() / (relative * relative * p)).ceil() as u64)
}

fn cp_half_width(p: f64, n: u64, alpha: f64) -> Result<f64> {
    let k = ((n as f64) * p).round() as u64;
    let ci = clopper_pearson(k.min(n), n, alpha)?;
    Ok(0.5 * (ci.high - ci.low))
}

/// The smallest `n` whose Clopper–Pearson interval at the count `round(np)` has half-width at
/// most `w`, by doubling and bisection (the half-width falls with `n` up to the rounding of the
/// count, so the result is the smallest such `n` up to that rounding).
///
/// # Errors
/// For `p`, `w` or `α` outside `(0, 1)`, or a target below what 2⁶² trials reach.
pub fn clopper_pearson_samples(p: f64, half_width: f64, alpha: f64) -> Result<u64> {
    open_unit("p", p)?;
    open_unit("half_width", half_width)?;
    error::level("alpha", alpha)?;
    let mut hi = 1u64;
    while cp_half_width(p, hi, alpha)? > half_width {
        if hi >= 1u64 << 62 {
            return Err(TheoryError::OutOfRange {
                name: "half_width",
                value: half_width,
                expected: "a half-width that 2^62 trials reach",
            });
        }
        hi *= 2;
    }
    let mut lo = hi / 2;
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if cp_half_width(p, mid, alpha)? > half_width {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(hi)
}

/// Every size for estimating `p` to half-width `w` at level `α`.
///
/// # Errors
/// As the functions it calls.
pub fn plan_samples(p: f64, half_width: f64, alpha: f64) -> Result<SamplePlan> {
    Ok(SamplePlan {
        p,
        half_width,
        alpha,
        hoeffding: hoeffding_samples(half_width, alpha)?,
        chernoff_relative: if half_width / p <= 1.0 {
            Some(chernoff_relative_samples(p, half_width / p, alpha)?)
        } else {
            None
        },
        clopper_pearson: clopper_pearson_samples(p, half_width, alpha)?,
        zero_failure: zero_failure_trials_needed(half_width, alpha)?,
    })
}
