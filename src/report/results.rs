//! The results file `results.json`: what `g2sd reproduce` measured, in a versioned schema that
//! `g2sd report` reads.
//!
//! # Schema `g2sd-results/1`
//!
//! One JSON object with `format = "g2sd-results/1"`, a [`Provenance`], and one optional section
//! per stage. A stage that did not run is absent (`null`), and every claim that depends on it is
//! reported as "not yet checked". Numbers are plain JSON numbers (`f64` round-trips exactly);
//! probabilities are in `[0, 1]`; counts are integers. [`Results::validate`] states the
//! consistency rules a file must satisfy before a report is written from it.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::ReportError;

/// Value of the `format` field this code writes and reads.
pub const RESULTS_FORMAT: &str = "g2sd-results/1";

/// Everything one run measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// [`RESULTS_FORMAT`].
    pub format: String,
    /// Where the numbers came from.
    pub provenance: Provenance,
    /// Dataset statistics.
    pub dataset: Option<DatasetSection>,
    /// The environment against the recorded MuJoCo traces and D4RL plans.
    pub env_validation: Option<EnvSection>,
    /// The latent graph and the routes planned on it.
    pub graph: Option<GraphSection>,
    /// The Kolmogorov distribution and the Lemma.
    pub lemma: Option<LemmaSection>,
    /// Theorem 2's bound.
    pub theorem2: Option<Theorem2Section>,
    /// Theorem 1 on analytic manifolds.
    pub theorem1: Option<Theorem1Section>,
    /// The planners on the episode benchmark (Table 1's columns), per scene.
    #[serde(default)]
    pub planner: Option<PlannerSection>,
    /// The empirical checks of the theory on the planner (rupture dominance, bridge diagnostics).
    #[serde(default)]
    pub analysis: Option<AnalysisSection>,
    /// Table 2 (the locomotion benchmark): `loco eval` result files without their traces, one
    /// task and scene each.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub locomotion: Option<Vec<crate::locomotion::results::LocoEvalFile>>,
    /// The locomotion ablations on the tight roofs (β and connectors): `loco eval` result files
    /// without their traces, one task each.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loco_ablations: Option<Vec<crate::locomotion::results::LocoEvalFile>>,
    /// The usage-weight ablation of Table 3 (`g2sd ablate usage`), when one is included.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub usage_ablation: Option<crate::ablation::UsageAblation>,
    /// The claims file's verdicts (`g2sd verify` on this run), from which the report's claims
    /// table is written; absent, the table is [`super::claims::claims`] of these results.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verification: Option<super::verify::Verification>,
}

/// Rupture dominance in guided sampling and the bridge diagnostics of G2SD's segments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnalysisSection {
    /// Optimiser steps behind the diffusion model.
    pub model_step: usize,
    /// Scene of the rupture measurement.
    pub scene: String,
    /// Episodes per guided method.
    pub episodes: usize,
    /// Per guided method.
    pub rupture: Vec<(String, crate::analysis::RuptureSummary)>,
    /// The bridge diagnostics (per-pair rows dropped).
    pub bridges: crate::analysis::BridgeReport,
}

/// The episode benchmark: one summary per method and scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannerSection {
    /// The diffusion model used, with its training step.
    pub model: String,
    /// Optimiser steps behind the model's weights.
    pub model_step: usize,
    /// Seed of the episode sets.
    pub seed: u64,
    /// One summary per (method, scene).
    pub summaries: Vec<crate::eval::Summary>,
    /// Per scene, every method's plan for one episode (the Figure 1 analogue).
    #[serde(default)]
    pub examples: Vec<ExamplePlans>,
}

/// Every method's plan for one episode, for the paper's Figure 1 analogue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExamplePlans {
    /// Scene name.
    pub scene: String,
    /// Episode index in the stage's episode set.
    pub episode: usize,
    /// Start position.
    pub start: [f64; 2],
    /// Goal position.
    pub goal: [f64; 2],
    /// `(method, planned positions, plan Safety-SPEC, outcome)`.
    pub plans: Vec<(String, Vec<[f64; 2]>, f64, crate::eval::Outcome)>,
}

/// Seeds, hashes, code version, machine and run times.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The code version that wrote the file.
    pub code_version: String,
    /// The machine's processor (`model name` of `/proc/cpuinfo`), or `unknown`.
    pub machine: String,
    /// Number of worker threads used.
    pub threads: usize,
    /// The command line that produced the results.
    pub command: String,
    /// Named seeds, e.g. `("routes", 0)`.
    pub seeds: Vec<(String, u64)>,
    /// Named content hashes of the inputs (dataset, VQ-VAE, graph).
    pub hashes: Vec<(String, String)>,
    /// Wall-clock seconds per stage.
    pub stage_seconds: Vec<(String, f64)>,
}

/// Summary of the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSection {
    /// The statistics of the file.
    pub stats: crate::dataset::DatasetStats,
    /// Whether the file was (re)generated in this run.
    pub regenerated: bool,
    /// Seconds to generate it, when it was.
    pub generate_seconds: Option<f64>,
}

/// One replayed trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceReplay {
    /// File name of the trace.
    pub name: String,
    /// The replay's report.
    pub report: crate::env::trace::ReplayReport,
}

/// The environment validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSection {
    /// The replayed traces.
    pub replays: Vec<TraceReplay>,
    /// The Q-iteration plans against D4RL's.
    pub plans: crate::env::trace::PlanCheck,
    /// The PD controller against the recorded generator trace.
    pub controller: crate::env::trace::ControllerCheck,
    /// Tolerance on position and velocity errors of a replay.
    pub replay_tolerance: f64,
    /// Tolerance on waypoint and action errors of the controller.
    pub controller_tolerance: f64,
}

/// The graph, its pruning and the routes for one scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphSection {
    /// How states were discretised: `vqvae` (the shipped model) or `cells` (a stand-in).
    pub discretiser: String,
    /// Why that discretiser was used.
    pub discretiser_note: String,
    /// Codebook size.
    pub num_codes: usize,
    /// Codes with at least one member state.
    pub valid_nodes: usize,
    /// Directed edges.
    pub edges: usize,
    /// Per scene.
    pub scenes: Vec<SceneRoutes>,
}

/// Routes and certificates on one scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRoutes {
    /// Scene name.
    pub scene: String,
    /// Nodes kept by safety pruning.
    pub safe_nodes: usize,
    /// Edges kept.
    pub kept_edges: usize,
    /// Start/goal pairs tried.
    pub episodes: usize,
    /// Pairs with a route.
    pub found: usize,
    /// Pairs without one.
    pub no_route: usize,
    /// Routes whose certificate the independent checker accepted.
    pub valid_certificates: usize,
    /// The first rejection, if any (claim and detail).
    pub first_rejection: Option<String>,
    /// Route nodes over all found routes.
    pub route_nodes: usize,
    /// Route nodes whose prototype lies inside the unsafe set.
    pub route_nodes_unsafe: usize,
    /// Data for the route figure.
    pub figure: RouteFigure,
}

/// What the route figure draws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouteFigure {
    /// Prototype positions of the valid nodes, with whether pruning kept them.
    pub nodes: Vec<([f64; 2], bool)>,
    /// Kept edges as position pairs (at most a few thousand, the heaviest-supported).
    pub edges: Vec<[[f64; 2]; 2]>,
    /// One certified route: start, node prototypes, goal.
    pub route: Vec<[f64; 2]>,
}

/// The Kolmogorov distribution and the Lemma.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LemmaSection {
    /// Grid of `b` with `Q(b)`, the Lemma's bound `2e^{−2b²}` and the lower bracket
    /// `2(e^{−2b²} − e^{−8b²})`.
    pub grid: Vec<LemmaPoint>,
    /// Monte-Carlo estimates of `Q(b)` with the exact sampler.
    pub monte_carlo: Vec<McPoint>,
    /// Two-sided level of every interval.
    pub alpha: f64,
}

/// One grid point of the Lemma.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LemmaPoint {
    /// `b`.
    pub b: f64,
    /// `Q(b)`.
    pub q: f64,
    /// `2e^{−2b²}` (not clipped at 1).
    pub upper: f64,
    /// `2(e^{−2b²} − e^{−8b²})`.
    pub lower: f64,
}

/// A Monte-Carlo estimate of a probability against its exact value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct McPoint {
    /// Abscissa (`b` for the Lemma, `M` for Theorem 2).
    pub x: f64,
    /// Events.
    pub hits: u64,
    /// Trials.
    pub trials: u64,
    /// Clopper–Pearson interval, low end.
    pub ci_low: f64,
    /// Clopper–Pearson interval, high end.
    pub ci_high: f64,
    /// The exact value.
    pub exact: f64,
    /// Seed of the random streams.
    pub seed: u64,
}

/// Theorem 2 for several `c`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Theorem2Section {
    /// One curve per `c`.
    pub curves: Vec<Theorem2Curve>,
    /// Two-sided level of every interval.
    pub alpha: f64,
}

/// Theorem 2 at one `c`, for `M = 1..=max_segments`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Theorem2Curve {
    /// `c = 2δ²/(σ²H)`.
    pub c: f64,
    /// `M`, `P_ex(M)`, `min(1, M Q(a√M))`, `min(1, 2M e^{−cM})`, in that order.
    pub points: Vec<(u64, f64, f64, f64)>,
    /// `M* = 1/c`.
    pub m_star: f64,
    /// `M₋`, if the bound is ever vacuous.
    pub m_minus: Option<f64>,
    /// `M₊`, if the bound is ever vacuous.
    pub m_plus: Option<f64>,
    /// Monte-Carlo estimates of `P_ex(M)` by exact segment draws.
    pub monte_carlo: Vec<McPoint>,
}

/// Theorem 1 on analytic manifolds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Theorem1Section {
    /// The sphere case: first-order convergence.
    pub sphere: ConvergenceCase,
    /// The codimension-2 counterexample under both readings of `‖f⊥‖`.
    pub counterexample: Counterexample,
}

/// `(E r' − r)/η` against the first-order prediction as `η` shrinks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConvergenceCase {
    /// What the case is, in words.
    pub description: String,
    /// The first-order prediction `d nᵀg + ½ Tr ∇²r`.
    pub first_order: f64,
    /// Exact `(E r' − r)/η` per `η`.
    pub exact: Vec<(f64, f64)>,
    /// Monte-Carlo `(E r' − r)/η` per `η`: `(η, estimate, standard error)`.
    pub monte_carlo: Vec<(f64, f64, f64)>,
    /// Samples per Monte-Carlo point.
    pub samples: u64,
    /// Seed.
    pub seed: u64,
    /// Theorem 1's verdict at the point with the paper's reading (`Confirmed`, ...).
    pub verdict: String,
    /// The theorem's lower bound `d(nᵀf − C_s) − R/2` at the point.
    pub claimed: f64,
}

/// The codimension-2 counterexample of the specification, §3.3.4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Counterexample {
    /// The setting, in words.
    pub description: String,
    /// `η`.
    pub eta: f64,
    /// The exact `(E r' − r)/η`.
    pub exact_increment: f64,
    /// The claimed lower bound under the `‖P_N f‖` reading.
    pub claimed_normal_space: f64,
    /// The verdict under the `‖P_N f‖` reading.
    pub verdict_normal_space: String,
    /// The claimed lower bound under the paper's `(nᵀf) n` reading.
    pub claimed_projection: f64,
    /// The verdict under the paper's reading.
    pub verdict_projection: String,
}

fn inconsistent(message: String) -> ReportError {
    ReportError::Inconsistent(message)
}

impl Results {
    /// An empty results set with the given provenance.
    pub fn new(provenance: Provenance) -> Self {
        Self {
            format: RESULTS_FORMAT.into(),
            provenance,
            dataset: None,
            env_validation: None,
            graph: None,
            lemma: None,
            theorem2: None,
            theorem1: None,
            planner: None,
            analysis: None,
            locomotion: None,
            usage_ablation: None,
            loco_ablations: None,
            verification: None,
        }
    }

    /// Reads `DIR/results.json` and validates it.
    ///
    /// # Errors
    /// [`ReportError::MissingResults`] when the directory or the file does not exist,
    /// [`ReportError::Io`] when it cannot be read, [`ReportError::Parse`] when it is not a results
    /// file, [`ReportError::Format`] for another schema version, [`ReportError::Inconsistent`]
    /// when [`Results::validate`] fails.
    pub fn load(dir: &Path) -> Result<Self, ReportError> {
        let path = dir.join("results.json");
        if !path.is_file() {
            return Err(ReportError::MissingResults(dir.display().to_string()));
        }
        let text = std::fs::read_to_string(&path).map_err(|e| ReportError::Io {
            path: path.display().to_string(),
            source: e,
        })?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| ReportError::Parse {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
        let format = value.get("format").and_then(|f| f.as_str()).unwrap_or("");
        if format != RESULTS_FORMAT {
            return Err(ReportError::Format {
                path: path.display().to_string(),
                found: format.to_string(),
            });
        }
        let results: Self = serde_json::from_value(value).map_err(|e| ReportError::Parse {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        results.validate()?;
        Ok(results)
    }

    /// Writes `DIR/results.json` atomically.
    ///
    /// # Errors
    /// [`ReportError::Io`].
    pub fn save(&self, dir: &Path) -> Result<(), ReportError> {
        let path = dir.join("results.json");
        let json = serde_json::to_string_pretty(self).expect("results serialise");
        crate::io::write_atomic(&path, json.as_bytes()).map_err(|e| ReportError::Io {
            path: path.display().to_string(),
            source: e,
        })
    }

    /// Checks the rules every results file satisfies: counts add up (found + no route =
    /// episodes, valid ≤ found, unsafe route nodes ≤ route nodes), Monte-Carlo hits ≤ trials with
    /// an interval that is ordered and inside `[0, 1]`, probabilities inside `[0, 1]`, numbers
    /// finite, and curves non-empty.
    ///
    /// # Errors
    /// [`ReportError::Inconsistent`] naming the first rule broken.
    pub fn validate(&self) -> Result<(), ReportError> {
        if let Some(g) = &self.graph {
            for s in &g.scenes {
                if s.found + s.no_route != s.episodes {
                    return Err(inconsistent(format!(
                        "scene {}: found {} + no route {} != episodes {}",
                        s.scene, s.found, s.no_route, s.episodes
                    )));
                }
                if s.valid_certificates > s.found || s.route_nodes_unsafe > s.route_nodes {
                    return Err(inconsistent(format!(
                        "scene {}: {} valid certificates for {} routes, {} unsafe of {} route nodes",
                        s.scene, s.valid_certificates, s.found, s.route_nodes_unsafe, s.route_nodes
                    )));
                }
            }
        }
        if let Some(l) = &self.lemma {
            if l.grid.is_empty() {
                return Err(inconsistent("lemma: the grid is empty".into()));
            }
            for p in &l.grid {
                check_probability("lemma grid Q", p.q)?;
                if !(p.b.is_finite() && p.upper.is_finite() && p.lower.is_finite()) {
                    return Err(inconsistent(format!("lemma grid: b = {} not finite", p.b)));
                }
            }
            l.monte_carlo
                .iter()
                .try_for_each(|m| check_mc("lemma", m))?;
        }
        if let Some(t) = &self.theorem2 {
            if t.curves.is_empty() {
                return Err(inconsistent("theorem2: no curves".into()));
            }
            for c in &t.curves {
                if c.points.is_empty() {
                    return Err(inconsistent(format!("theorem2 c = {}: no points", c.c)));
                }
                for &(_, e, u, b) in &c.points {
                    for v in [e, u, b] {
                        check_probability("theorem2", v)?;
                    }
                }
                c.monte_carlo
                    .iter()
                    .try_for_each(|m| check_mc("theorem2", m))?;
            }
        }
        if let Some(t) = &self.theorem1
            && t.sphere.exact.is_empty()
        {
            return Err(inconsistent("theorem1: no exact points".into()));
        }
        Ok(())
    }
}

fn check_probability(what: &str, p: f64) -> Result<(), ReportError> {
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(inconsistent(format!(
            "{what}: probability {p} outside [0, 1]"
        )))
    }
}

fn check_mc(what: &str, m: &McPoint) -> Result<(), ReportError> {
    if m.hits > m.trials || m.trials == 0 {
        return Err(inconsistent(format!(
            "{what} Monte Carlo at x = {}: {} hits in {} trials",
            m.x, m.hits, m.trials
        )));
    }
    if !(0.0 <= m.ci_low && m.ci_low <= m.ci_high && m.ci_high <= 1.0) {
        return Err(inconsistent(format!(
            "{what} Monte Carlo at x = {}: interval [{}, {}] is not inside [0, 1]",
            m.x, m.ci_low, m.ci_high
        )));
    }
    check_probability(what, m.exact)
}
