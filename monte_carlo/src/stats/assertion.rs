//! A record of one statistical assertion, for tests and reports.
//!
//! An [`McAssertion`] keeps everything needed to reproduce and judge a Monte-Carlo check: its
//! name, seed, sample size, level, estimate, interval, the exact value it was compared with, the
//! method, and the verdict. It serialises with serde, so a test can print it on failure and a
//! report can store it as provenance.

use super::{Interval, clopper_pearson, z_test};
use crate::error::Result;
use crate::parallel::{Counts, Moments};
use serde::{Deserialize, Serialize};

/// Whether the exact value was consistent with the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Verdict {
    /// The interval contains the exact value.
    Pass,
    /// The interval excludes the exact value.
    Fail,
}

/// One Monte-Carlo assertion and its outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct McAssertion {
    /// What is being checked.
    pub name: String,
    /// The seed of the run.
    pub seed: u64,
    /// Number of draws.
    pub samples: u64,
    /// Two-sided level of the interval.
    pub alpha: f64,
    /// The Monte-Carlo estimate.
    pub estimate: f64,
    /// The confidence interval around it.
    pub interval: Interval,
    /// The exact value it is compared with.
    pub exact: f64,
    /// `"clopper-pearson"` or `"z"`.
    pub method: String,
    /// The outcome.
    pub verdict: Verdict,
}

impl McAssertion {
    /// A Clopper–Pearson assertion that `exact` lies in the interval of `counts`.
    pub fn proportion(
        name: &str,
        seed: u64,
        counts: Counts,
        exact: f64,
        alpha: f64,
    ) -> Result<Self> {
        let interval = clopper_pearson(counts.hits, counts.trials, alpha)?;
        Ok(Self {
            name: name.to_owned(),
            seed,
            samples: counts.trials,
            alpha,
            estimate: counts.proportion(),
            interval,
            exact,
            method: "clopper-pearson".to_owned(),
            verdict: verdict(interval.contains(exact)),
        })
    }

    /// A z assertion that `exact` is within `Φ⁻¹(1 − α/2)` standard errors of the mean of
    /// `moments`, using `std_error` if given (e.g. from a known variance) or the sample's.
    pub fn mean(
        name: &str,
        seed: u64,
        moments: Moments,
        exact: f64,
        std_error: Option<f64>,
        alpha: f64,
    ) -> Result<Self> {
        let se = std_error.unwrap_or_else(|| moments.std_error());
        let z = z_test(moments.mean, exact, se, alpha)?;
        Ok(Self {
            name: name.to_owned(),
            seed,
            samples: moments.n,
            alpha,
            estimate: moments.mean,
            interval: Interval {
                low: moments.mean - z.threshold * se,
                high: moments.mean + z.threshold * se,
            },
            exact,
            method: "z".to_owned(),
            verdict: verdict(z.consistent),
        })
    }

    /// Whether the verdict is [`Verdict::Pass`].
    pub fn passed(&self) -> bool {
        self.verdict == Verdict::Pass
    }

    /// Panics with the full record unless the assertion passed.
    pub fn assert_pass(&self) {
        assert!(self.passed(), "statistical assertion failed: {self:?}");
    }

    /// Panics with the full record unless the assertion failed (for must-fail controls).
    pub fn assert_fail(&self) {
        assert!(
            !self.passed(),
            "must-fail control was not rejected: {self:?}"
        );
    }
}

fn verdict(ok: bool) -> Verdict {
    if ok { Verdict::Pass } else { Verdict::Fail }
}
