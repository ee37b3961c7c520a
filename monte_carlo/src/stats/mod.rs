//! Estimators and tests for asserting Monte-Carlo results: exact and approximate binomial
//! intervals, z-tests with known variance, zero-failure bounds, a sequential test, the
//! Kolmogorov–Smirnov statistic, the exact Wilcoxon signed-rank test, and an assertion record.
//!
//! # How the crate's tests use them
//!
//! Monte-Carlo estimates are compared with *exact* values, never with bounds: a two-sided
//! Clopper–Pearson interval at `α = 1e-6` must contain the exact probability, or `|z| < 4.753`
//! (two-sided false-failure probability `2e-6`) for a mean with known or estimated standard error.
//! Bounds are checked deterministically: exact value ≤ bound.

pub mod assertion;
pub mod bernstein;
pub mod beta;
pub mod binomial;
pub mod clopper_pearson;
pub mod ks;
pub mod sample_size;
pub mod signed_rank;
pub mod sprt;
pub mod wilson;
pub mod zero_failure;
pub mod ztest;

pub use assertion::{McAssertion, Verdict};
pub use bernstein::empirical_bernstein;
pub use clopper_pearson::{clopper_pearson, clopper_pearson_upper};
pub use ks::{ks_critical_value, ks_statistic};
pub use sample_size::{SamplePlan, plan_samples};
pub use signed_rank::{SignedRank, signed_rank_test};
pub use sprt::{Sprt, SprtDecision};
pub use wilson::wilson;
pub use zero_failure::zero_failure_upper_bound;
pub use ztest::{ZTest, z_test, z_threshold};

use serde::{Deserialize, Serialize};

/// A closed interval `[low, high]` of probabilities or real values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Lower end.
    pub low: f64,
    /// Upper end.
    pub high: f64,
}

impl Interval {
    /// Whether `value` lies in `[low, high]`.
    pub fn contains(&self, value: f64) -> bool {
        self.low <= value && value <= self.high
    }

    /// `high − low`.
    pub fn width(&self) -> f64 {
        self.high - self.low
    }
}
