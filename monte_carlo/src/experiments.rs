//! The Monte-Carlo experiments of `g2sd mc`, each an estimate with its interval against the exact
//! value it should match: the bridge tail `P(sup|B| > b)` (the Lemma), the violation rate of `M`
//! segments (Theorem 2), and one sampler step near an analytic manifold (Theorem 1).
//!
//! Each experiment is split where sharding needs it: the **blocks** of a run (drawn by any
//! process, [`parallel`]'s block-wise streams, so any subset of blocks is the same in every
//! process), and the **finish**, which turns the merged [`BlockStat`] into the reported output.
//! The parameters are what a shard file records and a merge checks.

use serde::{Deserialize, Serialize};

use crate::bounds::SegmentModel;
use crate::bridge::{BridgeScale, grid_max_abs, rb_exit_probability};
use crate::error::{Result, TheoryError};
use crate::kolmogorov;
use crate::manifold::{
    AnalyticManifold, LIMIT_LEVELS, NormalForceReading, RuptureInputs, RuptureVerdict,
    evaluate_rupture, one_step_monte_carlo,
};
use crate::parallel;
use crate::shards::BlockStat;
use crate::stats::{Interval, SamplePlan, clopper_pearson, empirical_bernstein, plan_samples};

/// How the bridge tail is estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TailMethod {
    /// Exact draws of `sup|B|` by inversion (unbiased).
    Exact,
    /// Raw maxima of a grid path (biased low: for demonstration).
    Grid,
    /// Grid path plus the exact between-grid no-exit probability (unbiased).
    GridCorrected,
}

impl TailMethod {
    /// The name in outputs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Exact => "exact",
            Self::Grid => "grid",
            Self::GridCorrected => "grid-corrected",
        }
    }
}

/// The parameters of a bridge-tail run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TailParams {
    /// The level `b` (unit bridge).
    pub b: f64,
    /// The estimator.
    pub method: TailMethod,
    /// Grid steps of the grid estimators.
    pub grid_steps: usize,
    /// Level of the interval.
    pub alpha: f64,
    /// Paths.
    pub samples: u64,
    /// Seed of the block streams.
    pub seed: u64,
}

fn invalid(name: &'static str, value: f64, expected: &'static str) -> TheoryError {
    TheoryError::OutOfRange {
        name,
        value,
        expected,
    }
}

impl TailParams {
    /// Checks the parameters.
    ///
    /// # Errors
    /// [`TheoryError::OutOfRange`] for `b ≤ 0`, fewer than 2 samples or no grid step.
    pub fn validate(&self) -> Result<()> {
        if !(self.b.is_finite() && self.b > 0.0) {
            return Err(invalid("b", self.b, "a finite b > 0"));
        }
        check_samples(self.samples)?;
        if self.grid_steps == 0 {
            return Err(invalid("grid_steps", 0.0, "at least 1"));
        }
        Ok(())
    }
}

/// At least two samples.
///
/// # Errors
/// [`TheoryError::OutOfRange`] otherwise.
pub fn check_samples(samples: u64) -> Result<()> {
    if samples < 2 {
        return Err(invalid("samples", samples as f64, "at least 2"));
    }
    Ok(())
}

/// The blocks `blocks` of a bridge-tail run: counts of `sup|B| > b` for the exact and grid
/// estimators, moments of the per-path exit probability for the corrected grid.
///
/// # Errors
/// As [`TailParams::validate`].
pub fn tail_blocks(p: &TailParams, blocks: std::ops::Range<u64>) -> Result<Vec<(u64, BlockStat)>> {
    p.validate()?;
    let bridge = BridgeScale::new(1.0, 1.0)?;
    let (b, n) = (p.b, p.grid_steps);
    Ok(match p.method {
        TailMethod::Exact | TailMethod::Grid => {
            let grid = p.method == TailMethod::Grid;
            parallel::count_events_in(p.seed, p.samples, blocks, |rng| {
                let sup = if grid {
                    grid_max_abs(&bridge.grid_path(rng, n))
                } else {
                    bridge.sample_sup_abs(rng)
                };
                sup > b
            })
            .into_iter()
            .map(|(j, c)| (j, BlockStat::Counts(c)))
            .collect()
        }
        TailMethod::GridCorrected => {
            let h = bridge.grid_step(n);
            parallel::moments_of_in(p.seed, p.samples, blocks, |rng| {
                rb_exit_probability(&bridge.grid_path(rng, n), b, 1.0, h)
            })
            .into_iter()
            .map(|(j, m)| (j, BlockStat::Moments(m)))
            .collect()
        }
    })
}

/// The result of a bridge-tail run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TailOutput {
    /// The estimator's name.
    pub method: &'static str,
    /// The estimate.
    pub estimate: f64,
    /// Lower end of the interval.
    pub ci_low: f64,
    /// Upper end of the interval.
    pub ci_high: f64,
    /// Level of the interval.
    pub alpha: f64,
    /// The exact `Q(b)`.
    pub exact: f64,
    /// `ln Q(b)`, exact where `Q(b)` underflows.
    pub ln_exact: f64,
    /// Samples for a 10 % relative half-width at the exact value.
    pub plan: Option<SamplePlan>,
    /// Whether the interval holds the exact value.
    pub consistent: bool,
    /// Paths.
    pub samples: u64,
    /// Seed.
    pub seed: u64,
}

/// The output of a bridge-tail run from its merged statistic: Clopper–Pearson for counts, an
/// empirical-Bernstein interval for the corrected grid's bounded per-path values (a z-interval
/// around a near-zero variance collapses for rare events).
///
/// # Errors
/// [`TheoryError::Undefined`] for a statistic of the other kind; interval errors.
pub fn finish_tail(p: &TailParams, stat: &BlockStat) -> Result<TailOutput> {
    let (estimate, interval): (f64, Interval) = match (p.method, stat) {
        (TailMethod::Exact | TailMethod::Grid, BlockStat::Counts(counts)) => (
            counts.proportion(),
            clopper_pearson(counts.hits, counts.trials, p.alpha)?,
        ),
        (TailMethod::GridCorrected, BlockStat::Moments(m)) => {
            let variance = m.variance().clamp(0.0, f64::INFINITY);
            (
                m.mean,
                empirical_bernstein(m.mean.clamp(0.0, 1.0), variance, m.n, p.alpha)?,
            )
        }
        _ => {
            return Err(TheoryError::Undefined {
                what: "the merged statistic",
                why: "the shards' statistics do not match the run's method; merge the shards of \
                      one run",
            });
        }
    };
    let exact = kolmogorov::sf(p.b);
    Ok(TailOutput {
        method: p.method.name(),
        estimate,
        ci_low: interval.low,
        ci_high: interval.high,
        alpha: p.alpha,
        exact,
        ln_exact: kolmogorov::ln_sf(p.b),
        plan: relative_plan(exact, p.alpha),
        consistent: interval.contains(exact),
        samples: p.samples,
        seed: p.seed,
    })
}

/// The parameters of a segments run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegParams {
    /// `a = δ/(σ√H)`.
    pub a: f64,
    /// Segments `M`.
    pub segments: u64,
    /// Level of the interval.
    pub alpha: f64,
    /// Paths.
    pub samples: u64,
    /// Seed.
    pub seed: u64,
}

/// The blocks `blocks` of a segments run: counts of a violation in some of the `M` segments.
///
/// # Errors
/// [`TheoryError::OutOfRange`] for fewer than 2 samples; as [`SegmentModel::from_a`].
pub fn segment_blocks(
    p: &SegParams,
    blocks: std::ops::Range<u64>,
) -> Result<Vec<(u64, BlockStat)>> {
    check_samples(p.samples)?;
    SegmentModel::from_a(p.a)?;
    let (a, m) = (p.a, p.segments);
    Ok(parallel::count_events_in(p.seed, p.samples, blocks, |rng| {
        crate::segments::violates_by_segments(rng, a, m)
    })
    .into_iter()
    .map(|(j, c)| (j, BlockStat::Counts(c)))
    .collect())
}

/// The result of a segments run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentsOutput {
    /// The estimate.
    pub estimate: f64,
    /// Lower end of the interval.
    pub ci_low: f64,
    /// Upper end of the interval.
    pub ci_high: f64,
    /// Level of the interval.
    pub alpha: f64,
    /// The exact `P_ex(M)`.
    pub exact: f64,
    /// `ln P_ex(M)`, finite where `P_ex` underflows.
    pub ln_exact: f64,
    /// Samples for a 10 % relative half-width at the exact value.
    pub plan: Option<SamplePlan>,
    /// The union bound `min(1, M Q(a√M))`.
    pub union: f64,
    /// The paper's bound `min(1, 2M e^{−cM})`.
    pub bound: f64,
    /// `ln(2M e^{−cM})`, the paper's bound before the cap at 1.
    pub ln_bound: f64,
    /// Whether the paper's bound is 1.
    pub vacuous: bool,
    /// Whether the interval holds the exact value.
    pub consistent: bool,
    /// Segments `M`.
    pub segments: u64,
    /// Paths.
    pub samples: u64,
    /// Seed.
    pub seed: u64,
}

/// The output of a segments run from its merged counts.
///
/// # Errors
/// [`TheoryError::Undefined`] for a statistic that is not counts; as [`SegmentModel::report`].
pub fn finish_segments(p: &SegParams, stat: &BlockStat) -> Result<SegmentsOutput> {
    let BlockStat::Counts(counts) = stat else {
        return Err(TheoryError::Undefined {
            what: "the merged statistic",
            why: "a segments run merges counts; merge the shards of one run",
        });
    };
    let model = SegmentModel::from_a(p.a)?;
    let report = model.report(p.segments)?;
    let ci = clopper_pearson(counts.hits, counts.trials, p.alpha)?;
    Ok(SegmentsOutput {
        estimate: counts.proportion(),
        ci_low: ci.low,
        ci_high: ci.high,
        alpha: p.alpha,
        exact: report.exact,
        ln_exact: model.ln_exact(p.segments),
        plan: relative_plan(report.exact, p.alpha),
        union: report.union,
        bound: report.bound,
        ln_bound: model.ln_raw_bound(p.segments as f64),
        vacuous: report.vacuous,
        consistent: ci.contains(report.exact),
        segments: p.segments,
        samples: p.samples,
        seed: p.seed,
    })
}

/// The sample sizes for a 10 % relative half-width at `p` (none outside (0, 1) or beyond 2⁶²).
pub fn relative_plan(p: f64, alpha: f64) -> Option<SamplePlan> {
    (p > 0.0 && p < 1.0)
        .then(|| plan_samples(p, 0.1 * p, alpha).ok())
        .flatten()
}

/// One sampler step near an analytic manifold: Theorem 1's quantities exactly, by Monte Carlo
/// and in the limit η → 0, with the verdict.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RuptureOutput {
    /// The manifold's name.
    pub manifold: &'static str,
    /// The step size η.
    pub eta: f64,
    /// The distance `d` of the point.
    pub distance: f64,
    /// `E[r'] − r`, exact.
    pub exact_change: f64,
    /// `E[r'] − r` by Monte Carlo.
    pub mc_change: f64,
    /// Its standard error.
    pub mc_std_error: f64,
    /// `η [d nᵀg + Tr/2]`.
    pub first_order_change: f64,
    /// `η lim (E[r'] − r)/η`, extrapolated.
    pub limit_change: f64,
    /// The extrapolation's error estimate.
    pub limit_error: f64,
    /// The extrapolation's order.
    pub limit_order: usize,
    /// Theorem 1's claimed change `η [d(|f⊥| − C_s) − R/2]`.
    pub claimed_change: f64,
    /// The dominance ratio.
    pub dominance: f64,
    /// The normal force.
    pub normal_force: f64,
    /// `|f⊥|`.
    pub f_perp_norm: f64,
    /// `Tr ∇²r`.
    pub trace_hessian: f64,
    /// The curvature bound, where finite.
    pub curvature_bound: Option<f64>,
    /// Whether the hypotheses hold.
    pub hypotheses_hold: bool,
    /// Whether the conclusion holds at this η.
    pub holds_at_eta: bool,
    /// Whether the conclusion holds in the limit (`None`: undecided).
    pub conclusion_holds: Option<bool>,
    /// The verdict.
    pub verdict: RuptureVerdict,
    /// How the normal force is read.
    pub reading: NormalForceReading,
    /// Monte-Carlo samples.
    pub samples: u64,
    /// Seed.
    pub seed: u64,
}

/// Theorem 1's check at `inputs` on `m` named `name`, with a Monte-Carlo step of `samples`
/// draws from `seed`.
///
/// # Errors
/// As [`evaluate_rupture`] and [`one_step_monte_carlo`].
pub fn rupture<M: AnalyticManifold>(
    m: &M,
    name: &'static str,
    inputs: &RuptureInputs,
    reading: NormalForceReading,
    samples: u64,
    seed: u64,
) -> Result<RuptureOutput> {
    check_samples(samples)?;
    let report = evaluate_rupture(m, inputs, reading)?;
    let g: Vec<f64> = inputs
        .score
        .iter()
        .zip(&inputs.force)
        .map(|(s, f)| s + f)
        .collect();
    let (values, _) = one_step_monte_carlo(m, &inputs.point, &g, inputs.eta, samples, seed)?;
    let r0 = m.r(&inputs.point);
    let eta = inputs.eta;
    Ok(RuptureOutput {
        manifold: name,
        eta,
        distance: report.distance,
        exact_change: eta * report.exact_increment,
        mc_change: values.mean - r0,
        mc_std_error: values.std_error(),
        first_order_change: eta * report.first_order_increment,
        limit_change: eta * report.limit.limit,
        limit_error: eta * report.limit.error,
        limit_order: report.limit.order,
        claimed_change: eta * report.claimed_increment,
        dominance: report.dominance,
        normal_force: report.normal_force,
        f_perp_norm: report.f_perp_norm,
        trace_hessian: report.trace_hessian,
        curvature_bound: report
            .curvature_bound
            .is_finite()
            .then_some(report.curvature_bound),
        hypotheses_hold: report.hypotheses_hold,
        holds_at_eta: report.holds_at_eta,
        conclusion_holds: report.conclusion_holds,
        verdict: report.verdict,
        reading,
        samples,
        seed,
    })
}

/// Settings of a sequential decision ([`sequential`]): Wald's SPRT of `p ≤ θ − δ` against
/// `p ≥ θ + δ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SequentialParams {
    /// θ, the centre of the indifference region.
    pub theta: f64,
    /// δ, the half-width of the indifference region.
    pub delta: f64,
    /// The probability of accepting `p ≥ θ + δ` when `p ≤ θ − δ` (also the interval's level).
    pub alpha: f64,
    /// The probability of accepting `p ≤ θ − δ` when `p ≥ θ + δ`.
    pub beta: f64,
    /// Trials per batch.
    pub batch: u64,
    /// The sample budget.
    pub max_trials: u64,
    /// Seed; batch `k` draws from the stream of `seed + k·0x9E3779B97F4A7C15`.
    pub seed: u64,
}

/// The result of a sequential decision, against the exact value.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequentialOutput {
    /// The decision when sampling stopped.
    pub decision: crate::stats::SprtDecision,
    /// What the decision says about p.
    pub reading: String,
    /// θ.
    pub theta: f64,
    /// δ.
    pub delta: f64,
    /// The error rate α.
    pub alpha: f64,
    /// The error rate β.
    pub beta: f64,
    /// Trials drawn.
    pub trials: u64,
    /// Batches drawn.
    pub batches: u64,
    /// Events per trial.
    pub estimate: f64,
    /// Lower end of the Clopper–Pearson interval at level α.
    pub ci_low: f64,
    /// Its upper end.
    pub ci_high: f64,
    /// The exact probability.
    pub exact: f64,
    /// Whether the decision agrees with the exact value (any decision is right inside the
    /// indifference region).
    pub consistent: bool,
    /// Seed.
    pub seed: u64,
}

/// Runs the SPRT of `params` on batches of draws of `event` and sets the decision against
/// `exact`.
///
/// # Errors
/// As [`crate::stats::sprt::run_sequential`] and [`clopper_pearson`].
pub fn sequential<F>(params: &SequentialParams, exact: f64, event: F) -> Result<SequentialOutput>
where
    F: Fn(&mut rand_chacha::ChaCha8Rng) -> bool + Sync,
{
    use crate::stats::SprtDecision;
    let p = params;
    let out = crate::stats::sprt::run_sequential(
        p.theta,
        p.delta,
        p.alpha,
        p.beta,
        p.batch,
        p.max_trials,
        |k, n| {
            let batch_seed = p.seed.wrapping_add(k.wrapping_mul(0x9E37_79B9_7F4A_7C15));
            Ok(parallel::count_events(batch_seed, n, &event))
        },
    )?;
    let (theta, delta, alpha, beta, seed) = (p.theta, p.delta, p.alpha, p.beta, p.seed);
    let ci = clopper_pearson(out.events, out.trials, alpha)?;
    let (lo, hi) = (theta - delta, theta + delta);
    let (consistent, reading) = match out.decision {
        SprtDecision::AcceptNull => (exact < hi, format!("p ≤ {lo}")),
        SprtDecision::AcceptAlternative => (exact > lo, format!("p ≥ {hi}")),
        SprtDecision::Continue => (true, format!("undecided after {} samples", out.trials)),
    };
    Ok(SequentialOutput {
        decision: out.decision,
        reading,
        theta,
        delta,
        alpha,
        beta,
        trials: out.trials,
        batches: out.batches,
        estimate: out.events as f64 / out.trials as f64,
        ci_low: ci.low,
        ci_high: ci.high,
        exact,
        consistent,
        seed,
    })
}

fn interval_word(consistent: bool) -> &'static str {
    if consistent {
        "inside the interval"
    } else {
        "outside the interval"
    }
}

/// The sample-size line of a plan, when there is one.
fn plan_line(plan: Option<&SamplePlan>) -> String {
    plan.map_or(String::new(), |p| {
        format!(
            "samples for ±10 % at the exact value: {} (Clopper–Pearson), {} (relative Chernoff)\n",
            p.clopper_pearson,
            p.chernoff_relative
                .map_or("—".to_string(), |n| n.to_string())
        )
    })
}

impl TailOutput {
    /// A plain-text summary of the run at threshold `b`, one fact per line.
    #[must_use]
    pub fn summary(&self, b: f64) -> String {
        format!(
            "P(sup|B| > {b}) by {}, {} paths, seed {}\nestimate  {:.6e}\ninterval  [{:.6e}, \
             {:.6e}] at alpha = {:e}\nexact Q   {:.6e}  (ln Q = {:.6}; {})\n{}",
            self.method,
            self.samples,
            self.seed,
            self.estimate,
            self.ci_low,
            self.ci_high,
            self.alpha,
            self.exact,
            self.ln_exact,
            interval_word(self.consistent),
            plan_line(self.plan.as_ref())
        )
    }
}

impl SegmentsOutput {
    /// A plain-text summary of the run at `a`, with both bounds.
    #[must_use]
    pub fn summary(&self, a: f64) -> String {
        format!(
            "violation in some of M = {} segments, a = {a}, {} paths\nestimate       {:.6e}  \
             interval [{:.6e}, {:.6e}]\nexact P_ex(M)  {:.6e}  (ln P_ex = {:.6}; {})\n{}union \
             bound    {:.6e}\npaper's bound  {:.6e}{}\n",
            self.segments,
            self.samples,
            self.estimate,
            self.ci_low,
            self.ci_high,
            self.exact,
            self.ln_exact,
            interval_word(self.consistent),
            plan_line(self.plan.as_ref()),
            self.union,
            self.bound,
            if self.vacuous { "  (vacuous)" } else { "" }
        )
    }
}

impl RuptureOutput {
    /// A plain-text summary: the changes of `E[d²/2]` exactly, by Monte Carlo, to first order
    /// and in the limit, Theorem 1's claim, and the verdict.
    #[must_use]
    pub fn summary(&self) -> String {
        let conclusion = match self.conclusion_holds {
            Some(true) => "holds",
            Some(false) => "fails",
            None => "undecided",
        };
        format!(
            "one step near the {} manifold, eta = {}, d = {}\nE[r'] - r exact          {:.6e}\n\
             E[r'] - r Monte Carlo    {:.6e} +- {:.1e}\nfirst order eta[d n.g + Tr/2]  {:.6e}\n\
             limit eta * lim (E[r'] - r)/eta  {:.6e} +- {:.1e} (extrapolated from eta/2^k, k = \
             0..{LIMIT_LEVELS}, order {})\nTheorem 1's claim eta[d(|f_perp| - C_s) - R/2]  \
             {:.6e}\ndominance {} ({:?} reading); hypotheses {}; conclusion in the limit {}; at \
             this eta {}; verdict {:?}\n",
            self.manifold,
            self.eta,
            self.distance,
            self.exact_change,
            self.mc_change,
            self.mc_std_error,
            self.first_order_change,
            self.limit_change,
            self.limit_error,
            self.limit_order,
            self.claimed_change,
            self.dominance,
            self.reading,
            if self.hypotheses_hold { "hold" } else { "fail" },
            conclusion,
            if self.holds_at_eta { "holds" } else { "fails" },
            self.verdict
        )
    }
}

impl SequentialOutput {
    /// A plain-text summary: the decision, the estimate and whether the exact value agrees.
    #[must_use]
    pub fn summary(&self) -> String {
        format!(
            "sequential test of p ≤ {} against p ≥ {} (alpha {:e}, beta {:e}): {} after {} \
             samples in {} batches\nestimate {:.6e}, interval [{:.6e}, {:.6e}]; exact {:.6e} \
             ({})\n",
            self.theta - self.delta,
            self.theta + self.delta,
            self.alpha,
            self.beta,
            self.reading,
            self.trials,
            self.batches,
            self.estimate,
            self.ci_low,
            self.ci_high,
            self.exact,
            if self.consistent {
                "consistent with the decision"
            } else {
                "CONTRADICTS the decision"
            }
        )
    }
}

impl SamplePlan {
    /// A plain-text table of the four sample sizes.
    #[must_use]
    pub fn summary(&self) -> String {
        let chernoff = match self.chernoff_relative {
            Some(n) => format!(
                "  relative Chernoff (±{:.3} %) {:>14} samples\n",
                100.0 * self.half_width / self.p,
                n
            ),
            None => {
                "  relative Chernoff           (half-width above p: not applicable)\n".to_string()
            }
        };
        format!(
            "estimating p = {:e} to ±{:e} at alpha = {:e}:\n  exact Clopper–Pearson       \
             {:>14} samples\n  Okamoto–Hoeffding (any p)   {:>14} samples\n{chernoff}  zero \
             failures for p ≤ {:e} {:>14} failure-free samples\n",
            self.p,
            self.half_width,
            self.alpha,
            self.clopper_pearson,
            self.hoeffding,
            self.half_width,
            self.zero_failure
        )
    }
}
