//! Claims files and their verdicts, for `g2sd verify`: a CI asserts the paper's inequalities by
//! listing them in a TOML file with the verdict it expects, and gates on the exit code.
//!
//! # Format `g2sd-claims/1`
//!
//! ```toml
//! format = "g2sd-claims/1"
//! results = "reports/example"        # optional: a `g2sd reproduce` results directory
//!
//! [[claim]]
//! id = "lemma-bound"
//! paper = "Lemma (lem:bridge_supremum_cdf): P(sup|B| > β) ≤ 2exp(−2β²/(σ²Δt))"
//! expect = "holds"                    # holds | holds-as-corrected | does-not-hold | inconclusive
//! alpha = 1e-6                        # total error probability of the claim's Monte Carlo
//! seed = 0
//! check = { kind = "lemma-bound", b = [0.6, 1.0, 2.0, 4.0] }
//! ```
//!
//! Each claim runs one [`Check`]; its [`Verdict`] is compared with `expect`. A statistical check
//! decides three ways: `holds` when every confidence interval lies on the claimed side of the
//! bound, `does-not-hold` when one lies wholly on the other side, `inconclusive` otherwise, so
//! a verdict is wrong with probability at most the claim's `alpha` (Bonferroni over its
//! intervals). Exact checks carry no `alpha`.
//!
//! A bound can be mutated (`form = "one-sided"`, `scale = 0.99`) to make a claim that must fail:
//! the must-fail controls of a CI.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use g2sd_monte_carlo::bounds::SegmentModel;
use g2sd_monte_carlo::bridge::BridgeScale;
use g2sd_monte_carlo::kolmogorov;
use g2sd_monte_carlo::manifold::{
    AnalyticManifold, Circle3, FlatSubspace, NormalForceReading, RuptureInputs, RuptureReport,
    RuptureVerdict, Sphere, evaluate_rupture,
};
use g2sd_monte_carlo::parallel;
use g2sd_monte_carlo::segments::count_by_segments;
use g2sd_monte_carlo::stats::{Interval, clopper_pearson};

use super::ReportError;
use super::claims::{Claim, Verdict, chain_link_holds, claims, leq};
use super::results::Results;
use crate::analysis::SegmentRow;

/// Value of the `format` field of a claims file.
pub const CLAIMS_FORMAT: &str = "g2sd-claims/1";

/// A claims file.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimsFile {
    /// [`CLAIMS_FORMAT`].
    pub format: String,
    /// A results directory (`results.json` of `g2sd reproduce`) for the [`Check::Results`]
    /// claims, relative to the working directory.
    #[serde(default)]
    pub results: Option<PathBuf>,
    /// The claims, in order.
    #[serde(rename = "claim")]
    pub claims: Vec<ClaimSpec>,
}

fn default_alpha() -> f64 {
    1e-6
}

fn one() -> f64 {
    1.0
}

/// One claim: what the paper says, the check that decides it, and the verdict expected.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimSpec {
    /// A short unique name (shown in the table; a failing CI names it).
    pub id: String,
    /// The paper's claim and where it is made.
    pub paper: String,
    /// The verdict a correct toolkit and paper produce.
    pub expect: Verdict,
    /// Total probability that a statistical check returns a wrong decisive verdict.
    #[serde(default = "default_alpha")]
    pub alpha: f64,
    /// Seed of the check's random streams.
    #[serde(default)]
    pub seed: u64,
    /// The check.
    pub check: Check,
}

/// The form of the Lemma's bound `2e^{−2b²}`, for must-fail mutations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BoundForm {
    /// The paper's two-sided bound `2e^{−2b²}` on `P(sup|B| > b)`.
    #[default]
    TwoSided,
    /// The one-sided bound `e^{−2b²}` (true of `sup B`, false of `sup|B|`): a mutation.
    OneSided,
}

impl BoundForm {
    fn lemma(self, b: f64, scale: f64) -> f64 {
        let one_sided = (-2.0 * b * b).exp();
        scale
            * match self {
                Self::TwoSided => 2.0 * one_sided,
                Self::OneSided => one_sided,
            }
    }
}

/// Which analytic manifold a Theorem 1 point lies near.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ManifoldName {
    /// The span of the first `k` axes of `ℝⁿ` (`n` = the point's length).
    Flat,
    /// The sphere of radius `radius` about 0 in `ℝⁿ`.
    Sphere,
    /// The circle of radius `radius` in the `x₁x₂`-plane of `ℝ³`.
    Circle3,
}

/// The reading of `‖f_⊥‖` in Theorem 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReadingName {
    /// The paper's `f_⊥ := (nᵀf) n`.
    #[default]
    Projection,
    /// `‖P_N f‖`, false in codimension ≥ 2.
    NormalSpace,
}

/// One point at which Theorem 1 is evaluated.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ManifoldPoint {
    /// The manifold.
    pub manifold: ManifoldName,
    /// Radius of a sphere or circle.
    #[serde(default = "one")]
    pub radius: f64,
    /// Dimension of a flat subspace.
    #[serde(default)]
    pub k: usize,
    /// The iterate `τ`.
    pub point: Vec<f64>,
    /// The score (default 0).
    #[serde(default)]
    pub score: Vec<f64>,
    /// `C_s` (default `‖s‖`).
    #[serde(default)]
    pub score_bound: Option<f64>,
    /// The safety force.
    pub force: Vec<f64>,
    /// The largest step of the `η → 0` extrapolation.
    pub eta: f64,
    /// The tube radius `ρ'` over which `R` is taken.
    pub tube_radius: f64,
}

/// What a claim checks.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Check {
    /// The Lemma's bound against the exact Kolmogorov tail: `Q(b) ≤ scale·bound(b)` at every `b`
    /// (exact; 4-ulp slack).
    LemmaBound {
        /// Thresholds `b = β/(σ√Δt)`.
        b: Vec<f64>,
        /// The bound's form.
        #[serde(default)]
        form: BoundForm,
        /// A factor on the bound.
        #[serde(default = "one")]
        scale: f64,
    },
    /// The Lemma's bound against Monte Carlo of exact bridge suprema: Clopper–Pearson intervals
    /// of `P(sup|B°| > b)` against `scale·bound(b)`, three ways.
    LemmaMonteCarlo {
        /// Thresholds.
        b: Vec<f64>,
        /// Bridges per threshold.
        samples: u64,
        /// The bound's form.
        #[serde(default)]
        form: BoundForm,
        /// A factor on the bound.
        #[serde(default = "one")]
        scale: f64,
    },
    /// Theorem 2's chain under its model, exactly: `P_ex(M) ≤ min(1, M Q(a√M)) ≤ min(1,
    /// scale·2M e^{−cM})` for `M = 1..=m_max`.
    Theorem2Chain {
        /// Exponents `c = 2δ²/(σ²H)`.
        c: Vec<f64>,
        /// Largest `M`.
        m_max: u64,
        /// A factor on the bound.
        #[serde(default = "one")]
        scale: f64,
    },
    /// Theorem 2's bound against Monte Carlo of its model (independent exact bridges per
    /// segment), three ways.
    Theorem2MonteCarlo {
        /// `a = δ/(σ√H)`.
        a: f64,
        /// Segment counts `M`.
        segments: Vec<u64>,
        /// Paths per `M`.
        samples: u64,
        /// A factor on the bound.
        #[serde(default = "one")]
        scale: f64,
    },
    /// Theorem 2 on the planner: the violation counts of sampled G2SD plans (`g2sd analyze
    /// segments`) against the bound with the fitted σ, three ways, per segment count.
    Theorem2Planner {
        /// The segments file.
        segments: PathBuf,
        /// A factor on the bound.
        #[serde(default = "one")]
        scale: f64,
    },
    /// "The violation probability falls as M grows", on the planner's counts: every step to a
    /// larger `M` a significant decrease (holds), some step a significant increase (does not
    /// hold), else inconclusive.
    ViolationFallsWithM {
        /// The segments file.
        segments: PathBuf,
    },
    /// Theorem 1 judged in the `η → 0` limit at several points: refuted at one point, does not
    /// hold; undecided at one, or the hypotheses met at none, inconclusive; else holds (as
    /// corrected: `R` over a tube `ρ' < ρ`).
    Theorem1Limit {
        /// The reading of `‖f_⊥‖`.
        #[serde(default)]
        reading: ReadingName,
        /// The points.
        points: Vec<ManifoldPoint>,
    },
    /// A row of the report's claims table, computed from the results directory.
    Results {
        /// The row's id ([`Claim::id`]).
        row: String,
    },
}

/// A claim's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// The claim's id.
    pub id: String,
    /// The paper's claim.
    pub paper: String,
    /// The expected verdict.
    pub expected: Verdict,
    /// The computed verdict.
    pub verdict: Verdict,
    /// Whether they agree.
    pub as_expected: bool,
    /// The statement checked.
    pub statement: String,
    /// The numbers behind the verdict.
    pub numbers: String,
}

/// Every claim's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verification {
    /// `g2sd-verification/1`.
    pub format: String,
    /// The outcomes, in the file's order.
    pub outcomes: Vec<Outcome>,
    /// Whether every verdict is as expected.
    pub all_as_expected: bool,
}

impl Verification {
    /// The outcomes as claims-table rows.
    pub fn claims(&self) -> Vec<Claim> {
        self.outcomes
            .iter()
            .map(|o| Claim {
                id: o.id.clone(),
                claim: o.paper.clone(),
                verdict: o.verdict,
                statement: o.statement.clone(),
                numbers: o.numbers.clone(),
                source: "g2sd verify".into(),
            })
            .collect()
    }
}

fn bad(msg: String) -> ReportError {
    ReportError::Invalid(msg)
}

impl ClaimsFile {
    /// Reads and validates a claims file.
    ///
    /// # Errors
    /// [`ReportError::Invalid`] naming the file and the problem.
    pub fn load(path: &Path) -> Result<Self, ReportError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            bad(format!(
                "cannot read the claims file {}: {e}; pass an existing TOML file (the shipped \
                 one is claims/paper.toml)",
                path.display()
            ))
        })?;
        let file: Self = toml::from_str(&text)
            .map_err(|e| bad(format!("claims file {}: {e}", path.display())))?;
        file.validate()
            .map_err(|e| bad(format!("claims file {}: {e}", path.display())))?;
        Ok(file)
    }

    /// Checks the file's consistency: format, unique ids, parameters in range.
    ///
    /// # Errors
    /// A message naming the claim and the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != CLAIMS_FORMAT {
            return Err(format!(
                "format is {:?}, expected {CLAIMS_FORMAT:?}",
                self.format
            ));
        }
        if self.claims.is_empty() {
            return Err("no [[claim]]".into());
        }
        let mut ids: Vec<&str> = self.claims.iter().map(|c| c.id.as_str()).collect();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("claim id {:?} appears twice", w[0]));
        }
        for c in &self.claims {
            c.validate().map_err(|e| format!("claim {:?}: {e}", c.id))?;
            if matches!(c.check, Check::Results { .. }) && self.results.is_none() {
                return Err(format!(
                    "claim {:?} reads a results row but the file names no `results` directory",
                    c.id
                ));
            }
        }
        Ok(())
    }
}

fn positive_finite(name: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("{name} must be finite and positive, got {v}"))
    }
}

impl ClaimSpec {
    fn validate(&self) -> Result<(), String> {
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            return Err(format!("alpha must lie in (0, 1), got {}", self.alpha));
        }
        let nonempty = |name: &str, n: usize| {
            if n == 0 {
                Err(format!("{name} is empty"))
            } else {
                Ok(())
            }
        };
        match &self.check {
            Check::LemmaBound { b, scale, .. } => {
                nonempty("b", b.len())?;
                b.iter().try_for_each(|&v| positive_finite("b", v))?;
                positive_finite("scale", *scale)
            }
            Check::LemmaMonteCarlo {
                b, samples, scale, ..
            } => {
                nonempty("b", b.len())?;
                b.iter().try_for_each(|&v| positive_finite("b", v))?;
                if *samples == 0 {
                    return Err("samples must be at least 1".into());
                }
                positive_finite("scale", *scale)
            }
            Check::Theorem2Chain { c, m_max, scale } => {
                nonempty("c", c.len())?;
                c.iter().try_for_each(|&v| positive_finite("c", v))?;
                if *m_max == 0 {
                    return Err("m_max must be at least 1".into());
                }
                // Beyond cM ≈ 708 the probabilities are subnormal doubles and lose the relative
                // precision the comparison needs (c = 2, M = 359 "breaks" the chain by rounding).
                if let Some(&cmax) = c.iter().max_by(|a, b| a.total_cmp(b)) {
                    if cmax * *m_max as f64 > UNDERFLOW_EXPONENT {
                        return Err(format!(
                            "m_max = {m_max} with c = {cmax}: e^{{−cM}} is subnormal beyond M = \
                             {}, where the comparison loses its precision; lower m_max",
                            (UNDERFLOW_EXPONENT / cmax).floor()
                        ));
                    }
                }
                positive_finite("scale", *scale)
            }
            Check::Theorem2MonteCarlo {
                a,
                segments,
                samples,
                scale,
            } => {
                positive_finite("a", *a)?;
                nonempty("segments", segments.len())?;
                if segments.contains(&0) || *samples == 0 {
                    return Err("segments and samples must be at least 1".into());
                }
                positive_finite("scale", *scale)
            }
            Check::Theorem2Planner { scale, .. } => positive_finite("scale", *scale),
            Check::ViolationFallsWithM { .. } | Check::Results { .. } => Ok(()),
            Check::Theorem1Limit { points, .. } => nonempty("points", points.len()),
        }
    }
}

impl ClaimsFile {
    /// Loads the results its [`Check::Results`] claims read: from `dir` if given, else from the
    /// file's `results` directory (relative to `base`); `None` when no claim reads results.
    ///
    /// # Errors
    /// As [`Results::load`].
    pub fn load_results(
        &self,
        dir: Option<&Path>,
        base: &Path,
    ) -> Result<Option<Results>, ReportError> {
        if !self
            .claims
            .iter()
            .any(|c| matches!(c.check, Check::Results { .. }))
        {
            return Ok(None);
        }
        match dir.map(Path::to_path_buf).or_else(|| self.results.clone()) {
            Some(d) => Results::load(&base.join(d)).map(Some),
            None => Ok(None),
        }
    }
}

/// Runs every claim of `file`, the [`Check::Results`] rows on `results`; `base` resolves the
/// relative paths the file names (the working directory for the CLI).
///
/// # Errors
/// [`ReportError::Invalid`] when an input a claim needs is missing or malformed (bad input, not
/// a failed claim).
pub fn verify(
    file: &ClaimsFile,
    results: Option<&Results>,
    base: &Path,
) -> Result<Verification, ReportError> {
    let table = results.map(claims);
    let mut outcomes = Vec::with_capacity(file.claims.len());
    for spec in &file.claims {
        let (verdict, statement, numbers) = run_check(spec, table.as_deref(), base)
            .map_err(|e| bad(format!("claim {:?}: {e}", spec.id)))?;
        outcomes.push(Outcome {
            id: spec.id.clone(),
            paper: spec.paper.clone(),
            expected: spec.expect,
            verdict,
            as_expected: verdict == spec.expect,
            statement,
            numbers,
        });
    }
    let all_as_expected = outcomes.iter().all(|o| o.as_expected);
    Ok(Verification {
        format: "g2sd-verification/1".into(),
        outcomes,
        all_as_expected,
    })
}

type Checked = (Verdict, String, String);

/// The three-way decision of an interval against an upper bound.
fn three_way(ci: &Interval, bound: f64) -> Verdict {
    if ci.high <= bound {
        Verdict::Holds
    } else if ci.low > bound {
        Verdict::DoesNotHold
    } else {
        Verdict::Inconclusive
    }
}

/// Combines per-case verdicts: any `DoesNotHold` decides; then any `Inconclusive`.
fn combine(vs: &[Verdict]) -> Verdict {
    if vs.contains(&Verdict::DoesNotHold) {
        Verdict::DoesNotHold
    } else if vs.contains(&Verdict::Inconclusive) || vs.is_empty() {
        Verdict::Inconclusive
    } else {
        Verdict::Holds
    }
}

/// The largest exponent `cM` of [`Check::Theorem2Chain`]: `e^{−700}` is still a normal double
/// (the smallest is about `e^{−708.4}`).
const UNDERFLOW_EXPONENT: f64 = 700.0;

fn run_check(spec: &ClaimSpec, table: Option<&[Claim]>, base: &Path) -> Result<Checked, String> {
    let err = |e: g2sd_monte_carlo::TheoryError| e.to_string();
    match &spec.check {
        Check::LemmaBound { b, form, scale } => {
            let mut worst: Option<(f64, f64, f64)> = None;
            let mut fails = 0;
            for &bi in b {
                let q = kolmogorov::sf(bi);
                let bound = form.lemma(bi, *scale);
                if !leq(q, bound) {
                    fails += 1;
                    if worst.is_none_or(|w| q / bound > w.1 / w.2) {
                        worst = Some((bi, q, bound));
                    }
                }
            }
            let numbers = match worst {
                None => format!("Q(b) ≤ bound at all {} thresholds", b.len()),
                Some((bi, q, bound)) => format!(
                    "Q(b) > bound at {fails} of {} thresholds; worst b = {bi}: Q = {q:.6e} > \
                     {bound:.6e}",
                    b.len()
                ),
            };
            Ok((
                if fails == 0 {
                    Verdict::Holds
                } else {
                    Verdict::DoesNotHold
                },
                format!(
                    "exact Kolmogorov tail Q(b) ≤ {} at b ∈ {b:?} (4-ulp slack)",
                    bound_name(*form, *scale)
                ),
                numbers,
            ))
        }
        Check::LemmaMonteCarlo {
            b,
            samples,
            form,
            scale,
        } => {
            let bridge = BridgeScale::new(1.0, 1.0).map_err(err)?;
            let per = spec.alpha / b.len() as f64;
            let mut verdicts = Vec::new();
            let mut parts = Vec::new();
            for (i, &bi) in b.iter().enumerate() {
                let counts = parallel::count_events(spec.seed + i as u64, *samples, |rng| {
                    bridge.sample_sup_abs(rng) > bi
                });
                let ci = clopper_pearson(counts.hits, counts.trials, per).map_err(err)?;
                let bound = form.lemma(bi, *scale);
                let v = three_way(&ci, bound);
                parts.push(format!(
                    "b = {bi}: {}/{} [{:.5}, {:.5}] vs {bound:.5} ({v})",
                    counts.hits, counts.trials, ci.low, ci.high
                ));
                verdicts.push(v);
            }
            Ok((
                combine(&verdicts),
                format!(
                    "Monte Carlo of P(sup|B°| > b) by exact sampling: each Clopper–Pearson \
                     interval (α = {per:.1e}) against {}; holds when all lie below, does not \
                     hold when one lies above",
                    bound_name(*form, *scale)
                ),
                parts.join("; "),
            ))
        }
        Check::Theorem2Chain { c, m_max, scale } => {
            let mut broken = Vec::new();
            for &ci in c {
                let model = SegmentModel::from_c(ci).map_err(err)?;
                for m in 1..=*m_max {
                    let exact = model.exact(m);
                    let union = model.union(m);
                    let bound = (scale * model.raw_bound(m as f64)).min(1.0);
                    if !chain_link_holds(ci, m, exact, union, bound) {
                        broken.push(format!(
                            "c = {ci}, M = {m}: P_ex {exact:.4e}, M·Q {union:.4e}, bound \
                             {bound:.4e}"
                        ));
                    }
                }
            }
            let n = broken.len();
            Ok((
                if n == 0 {
                    Verdict::Holds
                } else {
                    Verdict::DoesNotHold
                },
                format!(
                    "P_ex(M) ≤ min(1, M Q(a√M)) ≤ min(1, {}2M e^{{−cM}}) for M = 1..{m_max}, c \
                     ∈ {c:?}, exactly",
                    scale_prefix(*scale)
                ),
                if n == 0 {
                    format!(
                        "the chain held at all {} (c, M) pairs",
                        c.len() as u64 * m_max
                    )
                } else {
                    format!(
                        "broken at {n} pairs, first: {}",
                        broken.first().cloned().unwrap_or_default()
                    )
                },
            ))
        }
        Check::Theorem2MonteCarlo {
            a,
            segments,
            samples,
            scale,
        } => {
            let model = SegmentModel::from_a(*a).map_err(err)?;
            let per = spec.alpha / segments.len() as f64;
            let mut verdicts = Vec::new();
            let mut parts = Vec::new();
            for (i, &m) in segments.iter().enumerate() {
                let counts =
                    count_by_segments(*a, m, *samples, spec.seed + i as u64).map_err(err)?;
                let ci = clopper_pearson(counts.hits, counts.trials, per).map_err(err)?;
                let bound = (scale * model.raw_bound(m as f64)).min(1.0);
                let v = three_way(&ci, bound);
                parts.push(format!(
                    "M = {m}: {}/{} [{:.4e}, {:.4e}] vs bound {bound:.4e}, exact {:.4e} ({v})",
                    counts.hits,
                    counts.trials,
                    ci.low,
                    ci.high,
                    model.exact(m)
                ));
                verdicts.push(v);
            }
            Ok((
                combine(&verdicts),
                format!(
                    "Monte Carlo of the model's some-segment violation, a = {a}: each \
                     Clopper–Pearson interval (α = {per:.1e}) against min(1, {}2M e^{{−cM}})",
                    scale_prefix(*scale)
                ),
                parts.join("; "),
            ))
        }
        Check::Theorem2Planner { segments, scale } => {
            let (rows, meta) = load_segments(&base.join(segments))?;
            let per = spec.alpha / rows.len() as f64;
            let mut verdicts = Vec::new();
            let mut parts = Vec::new();
            for r in &rows {
                let ci = clopper_pearson(r.violations, r.plans, per).map_err(err)?;
                let bound = (scale * r.bound).min(1.0);
                let v = if bound >= 1.0 {
                    Verdict::Holds
                } else {
                    three_way(&ci, bound)
                };
                parts.push(format!(
                    "M = {} (N = {}): {}/{} [{:.3}, {:.3}] vs bound {bound:.3}{} ({v})",
                    r.segments,
                    r.segment_len,
                    r.violations,
                    r.plans,
                    ci.low,
                    ci.high,
                    if bound >= 1.0 { ", vacuous" } else { "" }
                ));
                verdicts.push(v);
            }
            Ok((
                combine(&verdicts),
                format!(
                    "G2SD's sampled plans ({meta}): per segment count M, the Clopper–Pearson \
                     interval (α = {per:.1e}) of the fraction of plans leaving the δ-tube \
                     against {}the paper's bound with the fitted σ; a vacuous bound holds \
                     trivially",
                    scale_prefix(*scale)
                ),
                parts.join("; "),
            ))
        }
        Check::ViolationFallsWithM { segments } => {
            let (mut rows, meta) = load_segments(&base.join(segments))?;
            rows.sort_by_key(|r| r.segments);
            if rows.len() < 2 {
                return Err("needs rows of at least two segment counts".into());
            }
            let per = spec.alpha / (rows.len() as f64);
            let cis = rows
                .iter()
                .map(|r| clopper_pearson(r.violations, r.plans, per).map_err(err))
                .collect::<Result<Vec<_>, _>>()?;
            let mut verdicts = Vec::new();
            let mut parts = Vec::new();
            for i in 1..rows.len() {
                let (lo, hi) = (&cis[i - 1], &cis[i]);
                let v = if hi.high < lo.low {
                    Verdict::Holds
                } else if hi.low > lo.high {
                    Verdict::DoesNotHold
                } else {
                    Verdict::Inconclusive
                };
                parts.push(format!(
                    "M {} → {}: {:.2} → {:.2} ({})",
                    rows[i - 1].segments,
                    rows[i].segments,
                    rows[i - 1].frequency,
                    rows[i].frequency,
                    match v {
                        Verdict::Holds => "significant fall",
                        Verdict::DoesNotHold => "significant rise",
                        _ => "undecided",
                    }
                ));
                verdicts.push(v);
            }
            Ok((
                combine(&verdicts),
                format!(
                    "G2SD's sampled plans ({meta}): for each step to the next larger M, the \
                     violation frequency falls significantly (Clopper–Pearson intervals at α = \
                     {per:.1e} each, disjoint)"
                ),
                parts.join("; "),
            ))
        }
        Check::Theorem1Limit { reading, points } => {
            let reading_t = match reading {
                ReadingName::Projection => NormalForceReading::Projection,
                ReadingName::NormalSpace => NormalForceReading::NormalSpaceNorm,
            };
            let mut counts = [0usize; 4];
            let mut parts = Vec::new();
            for p in points {
                let rep = evaluate_point(p, reading_t).map_err(err)?;
                let slot = match rep.verdict {
                    RuptureVerdict::Confirmed => 0,
                    RuptureVerdict::Refuted => 1,
                    RuptureVerdict::Inconclusive => 2,
                    RuptureVerdict::NotApplicable => 3,
                };
                counts[slot] += 1;
                parts.push(format!(
                    "{:?} at {:?}: limit {:.6} ± {:.1e} vs bound {:.6} (at η = {:.0e}: {:.6}) \
                     → {:?}",
                    p.manifold,
                    p.point,
                    rep.limit.limit,
                    rep.limit.error,
                    rep.claimed_increment,
                    p.eta,
                    rep.exact_increment,
                    rep.verdict
                ));
            }
            let verdict = if counts[1] > 0 {
                Verdict::DoesNotHold
            } else if counts[2] > 0 || counts[0] == 0 {
                Verdict::Inconclusive
            } else if *reading == ReadingName::Projection {
                Verdict::HoldsAsCorrected
            } else {
                Verdict::Holds
            };
            Ok((
                verdict,
                format!(
                    "Theorem 1 ({reading:?} reading of ‖f⊥‖, R over a tube ρ' < ρ) judged in \
                     the η → 0 limit: the exact increment extrapolated from η/2^k against the \
                     claimed bound, decided outside the extrapolation's error; {} points \
                     ({} confirmed, {} refuted, {} undecided, {} outside the hypotheses)",
                    points.len(),
                    counts[0],
                    counts[1],
                    counts[2],
                    counts[3]
                ),
                parts.join("; "),
            ))
        }
        Check::Results { row } => {
            let table = table.ok_or("no results directory was loaded")?;
            let claim = table.iter().find(|c| &c.id == row).ok_or_else(|| {
                let ids: Vec<&str> = table.iter().map(|c| c.id.as_str()).collect();
                format!("no claims-table row {row:?}; rows: {ids:?}")
            })?;
            Ok((
                claim.verdict,
                claim.statement.clone(),
                format!("{} (from {})", claim.numbers, claim.source),
            ))
        }
    }
}

fn bound_name(form: BoundForm, scale: f64) -> String {
    let base = match form {
        BoundForm::TwoSided => "2e^{−2b²}",
        BoundForm::OneSided => "e^{−2b²} (one-sided: a mutation)",
    };
    format!("{}{base}", scale_prefix(scale))
}

fn scale_prefix(scale: f64) -> String {
    if scale == 1.0 {
        String::new()
    } else {
        format!("{scale}·")
    }
}

fn load_segments(path: &Path) -> Result<(Vec<SegmentRow>, String), String> {
    #[derive(Deserialize)]
    struct File {
        model_step: usize,
        delta: f64,
        rows: Vec<SegmentRow>,
    }
    let text = std::fs::read_to_string(path).map_err(|e| {
        format!(
            "cannot read the segments file {}: {e}; write it with `g2sd analyze segments --out`",
            path.display()
        )
    })?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| format!("segments file {}: {e}", path.display()))?;
    let format = value.get("format").and_then(|f| f.as_str()).unwrap_or("");
    if format != "g2sd-segments/1" {
        return Err(format!(
            "{} has format {format:?}, not a segments file (g2sd-segments/1); write one with \
             `g2sd analyze segments --out`",
            path.display()
        ));
    }
    let f: File = serde_json::from_value(value)
        .map_err(|e| format!("segments file {}: {e}", path.display()))?;
    if f.rows.is_empty() {
        return Err(format!("{} has no rows", path.display()));
    }
    if let Some(r) = f
        .rows
        .iter()
        .find(|r| r.violations > r.plans || r.plans == 0)
    {
        return Err(format!(
            "{}: row M = {} has {} violations of {} plans",
            path.display(),
            r.segments,
            r.violations,
            r.plans
        ));
    }
    let meta = format!("model step {}, δ = {}", f.model_step, f.delta);
    Ok((f.rows, meta))
}

fn evaluate_point(
    p: &ManifoldPoint,
    reading: NormalForceReading,
) -> g2sd_monte_carlo::Result<RuptureReport> {
    let n = p.point.len();
    let score = if p.score.is_empty() {
        vec![0.0; n]
    } else {
        p.score.clone()
    };
    let norm = score.iter().map(|c| c * c).sum::<f64>().sqrt();
    let inputs = RuptureInputs {
        point: p.point.clone(),
        score,
        score_bound: p.score_bound.unwrap_or(norm),
        force: p.force.clone(),
        eta: p.eta,
        tube_radius: p.tube_radius,
    };
    fn on<M: AnalyticManifold>(
        m: &M,
        i: &RuptureInputs,
        r: NormalForceReading,
    ) -> g2sd_monte_carlo::Result<RuptureReport> {
        evaluate_rupture(m, i, r)
    }
    match p.manifold {
        ManifoldName::Flat => on(&FlatSubspace::new(n, p.k)?, &inputs, reading),
        ManifoldName::Sphere => on(
            &Sphere::new(n.saturating_sub(1), p.radius)?,
            &inputs,
            reading,
        ),
        ManifoldName::Circle3 => on(&Circle3::new(p.radius)?, &inputs, reading),
    }
}
