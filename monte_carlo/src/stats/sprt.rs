//! Wald's sequential probability ratio test for a Bernoulli probability.
//!
//! # Statement
//!
//! To decide between `H₀: p = p₀` and `H₁: p = p₁` (`p₀ < p₁`; by monotonicity this covers
//! `p ≤ p₀` against `p ≥ p₁`, with `(p₀, p₁)` the indifference region), accumulate
//! `Λ = x ln(p₁/p₀) + (n − x) ln((1 − p₁)/(1 − p₀))` after `n` trials with `x` events. Accept `H₁`
//! once `Λ ≥ ln((1 − β)/α)`, accept `H₀` once `Λ ≤ ln(β/(1 − α))`, and continue otherwise. Wald's
//! inequalities bound the error rates by about `α` and `β` whatever the stopping time, so the test
//! may be checked after every batch (Younes & Simmons 2002 use it for statistical model checking).

use crate::error::{self, Result, TheoryError};
use serde::{Deserialize, Serialize};

/// The state of the test after the trials seen so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SprtDecision {
    /// Evidence favours `p ≤ p₀`.
    AcceptNull,
    /// Evidence favours `p ≥ p₁`.
    AcceptAlternative,
    /// Not yet decided: draw more.
    Continue,
}

/// A running Wald SPRT.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sprt {
    step_event: f64,
    step_no_event: f64,
    lower: f64,
    upper: f64,
    llr: f64,
    trials: u64,
    events: u64,
}

impl Sprt {
    /// A test of `p ≤ p0` against `p ≥ p1` with error rates `alpha` (false alternative) and
    /// `beta` (false null).
    pub fn new(p0: f64, p1: f64, alpha: f64, beta: f64) -> Result<Self> {
        error::level("p0", p0)?;
        error::level("p1", p1)?;
        error::level("alpha", alpha)?;
        error::level("beta", beta)?;
        if p1 <= p0 {
            return Err(TheoryError::OutOfRange {
                name: "p1",
                value: p1,
                expected: "p1 > p0 (the indifference region is (p0, p1))",
            });
        }
        Ok(Self {
            step_event: (p1 / p0).ln(),
            step_no_event: ((1.0 - p1) / (1.0 - p0)).ln(),
            lower: (beta / (1.0 - alpha)).ln(),
            upper: ((1.0 - beta) / alpha).ln(),
            llr: 0.0,
            trials: 0,
            events: 0,
        })
    }

    /// Adds a batch of `trials` with `events` occurrences and returns the decision so far.
    pub fn update(&mut self, events: u64, trials: u64) -> SprtDecision {
        let events = events.min(trials);
        self.llr += events as f64 * self.step_event + (trials - events) as f64 * self.step_no_event;
        self.trials += trials;
        self.events += events;
        self.decision()
    }

    /// The decision for the trials seen so far.
    pub fn decision(&self) -> SprtDecision {
        if self.llr >= self.upper {
            SprtDecision::AcceptAlternative
        } else if self.llr <= self.lower {
            SprtDecision::AcceptNull
        } else {
            SprtDecision::Continue
        }
    }

    /// The log-likelihood ratio so far.
    pub fn log_likelihood_ratio(&self) -> f64 {
        self.llr
    }

    /// Trials seen so far.
    pub fn trials(&self) -> u64 {
        self.trials
    }

    /// Events seen so far.
    pub fn events(&self) -> u64 {
        self.events
    }
}

/// The outcome of [`run_sequential`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SequentialOutcome {
    /// The decision when sampling stopped (`Continue`: the sample budget ran out first).
    pub decision: SprtDecision,
    /// Trials drawn.
    pub trials: u64,
    /// Events among them.
    pub events: u64,
    /// Batches drawn.
    pub batches: u64,
}

/// Draws batches of `batch` trials (`draw(k, n)` returns the counts of batch `k` of size `n`,
/// each batch on its own random stream) until the SPRT of `p ≤ theta − delta` against
/// `p ≥ theta + delta` decides, or `max_trials` are drawn.
///
/// # Errors
/// [`TheoryError`] for an indifference region outside `(0, 1)`, a zero batch, or levels outside
/// `(0, 1)`; and whatever `draw` returns.
pub fn run_sequential<F>(
    theta: f64,
    delta: f64,
    alpha: f64,
    beta: f64,
    batch: u64,
    max_trials: u64,
    mut draw: F,
) -> Result<SequentialOutcome>
where
    F: FnMut(u64, u64) -> Result<crate::parallel::Counts>,
{
    error::count_at_least("batch", batch, 1, "batch >= 1")?;
    error::positive("delta", delta)?;
    let mut test = Sprt::new(theta - delta, theta + delta, alpha, beta)?;
    let mut batches = 0u64;
    while test.trials() < max_trials {
        let n = batch.min(max_trials - test.trials());
        let counts = draw(batches, n)?;
        batches += 1;
        if test.update(counts.hits, counts.trials) != SprtDecision::Continue {
            break;
        }
    }
    Ok(SequentialOutcome {
        decision: test.decision(),
        trials: test.trials(),
        events: test.events(),
        batches,
    })
}
