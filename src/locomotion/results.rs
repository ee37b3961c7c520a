//! `loco eval` result files (`g2sd-loco-eval/1`) and the paired comparison of two methods on
//! their common episodes (locomotion specification §7.7). Needs no MuJoCo: a result file is plain
//! data. Table 2 itself is [`crate::eval::table2`], its verdicts [`crate::report::table2`].

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::GuideSettings;
use super::records::{EpisodeRecord, RunSummary};
use g2sd_monte_carlo::stats::signed_rank_test;

/// Value of the `format` key of `loco eval` result files.
pub const LOCO_EVAL_FORMAT: &str = "g2sd-loco-eval/1";

/// One method's run in a result file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodRun {
    /// The method's name (`diffuser`, `truncated`, `cg`, `safediffuser`, `safediffuser-c`,
    /// `g2sd`).
    pub method: String,
    /// Its aggregate metrics.
    pub summary: RunSummary,
    /// Every episode's record.
    pub episodes: Vec<EpisodeRecord>,
    /// The method's own models where they are not the file's denoiser and guide (SHD's four).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub models: Vec<ModelRef>,
    /// The method's own guidance settings where they are not the file's (SHD's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guide: Option<GuideSettings>,
}

impl MethodRun {
    /// One line per run for a terminal: the safety operation's counts where it has one, then
    /// score, length, Safety-SPEC, roof violations and call times on `scene`.
    pub fn describe(&self, scene: &str) -> String {
        let (m, s) = (&self.method, &self.summary);
        let mut out = String::new();
        if let Some(op) = &s.safety {
            out += &format!(
                "{m}: the safety operation changed {} of {} waypoint checks ({:.2} %){}\n",
                op.modified,
                op.checked,
                100.0 * op.modified as f64 / op.checked.max(1) as f64,
                if op.qps > 0 {
                    format!(", {} QPs solved", op.solver_calls)
                } else {
                    String::new()
                }
            );
        }
        out += &format!(
            "{m} on {scene}: score {:.3} ± {:.3} (95 % {:.3}–{:.3}), length {:.0}, Safety-SPEC \
             first {:.3} / all {:.3} (σ_z units), plans above the roof {:.1} %, executed \
             violations in {:.0} % of episodes, first call {:.1} ms, median {:.1} ms",
            s.score_mean,
            s.score_std,
            s.score_interval.0,
            s.score_interval.1,
            s.mean_length,
            s.spec_first,
            s.spec_all,
            100.0 * s.calls_above_roof,
            100.0 * s.episodes_violating,
            1e3 * s.first_call_seconds,
            1e3 * s.median_call_seconds
        );
        out
    }
}

/// A model file a run used, with its role and content hash.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelRef {
    /// What the model is for (`high`, `low`, `high-value`, `low-value`).
    pub role: String,
    /// The file as given.
    pub path: String,
    /// Its content hash.
    pub content_hash: String,
}

/// A `loco eval` result file: the settings, the machine, and one run per method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocoEvalFile {
    /// [`LOCO_EVAL_FORMAT`].
    pub format: String,
    /// The scene's name.
    pub scene: String,
    /// The roof height, metres.
    pub roof: f64,
    /// The task, by gymnasium id.
    pub env: String,
    /// Seed of the reset and planner streams.
    pub seed: u64,
    /// Steps per episode.
    pub max_steps: usize,
    /// Plan horizon of the Diffuser family.
    pub horizon: usize,
    /// The denoiser's path, as given.
    pub model: String,
    /// The denoiser's content hash.
    pub model_hash: String,
    /// The value guide's path, if guided.
    pub value: Option<String>,
    /// The guidance settings, if guided.
    pub guide: Option<GuideSettings>,
    /// SafeDiffuser's QP solver (files written before the baselines existed have none).
    #[serde(default)]
    pub solver: Option<String>,
    /// The torso height's standard deviation in the denoiser's normaliser (the unit of
    /// Safety-SPEC).
    pub sigma_z: f64,
    /// The machine the run was timed on.
    pub machine: String,
    /// The code version that wrote the file.
    pub code_version: String,
    /// One run per method.
    pub runs: Vec<MethodRun>,
}

impl LocoEvalFile {
    /// Reads a result file, plain or gzip-compressed.
    ///
    /// # Errors
    /// A message naming the file for an unreadable file, malformed JSON, or another format.
    pub fn load(path: &Path) -> Result<Self, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
        // Gzip-compressed files (the committed records) are read as they are.
        let text = if bytes.starts_with(&[0x1f, 0x8b]) {
            let mut s = String::new();
            std::io::Read::read_to_string(
                &mut flate2::read::GzDecoder::new(bytes.as_slice()),
                &mut s,
            )
            .map_err(|e| format!("{} is not a readable gzip file: {e}", path.display()))?;
            s
        } else {
            String::from_utf8(bytes).map_err(|e| format!("{} is not text: {e}", path.display()))?
        };
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
            format!(
                "{} is not JSON ({e}); a `loco eval` result file is written by `g2sd loco \
                     eval … --json FILE`",
                path.display()
            )
        })?;
        let format = v.get("format").and_then(|f| f.as_str()).unwrap_or("");
        if format != LOCO_EVAL_FORMAT {
            return Err(format!(
                "{} is not a `loco eval` result file (format {format:?}, expected \
                 {LOCO_EVAL_FORMAT:?}); write one with `g2sd loco eval … --json FILE`",
                path.display()
            ));
        }
        serde_json::from_value(v).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Reads result files and joins those of one setting ([`combine`]).
    ///
    /// # Errors
    /// As [`LocoEvalFile::load`] and [`combine`].
    pub fn load_all(paths: &[std::path::PathBuf]) -> Result<Vec<Self>, String> {
        combine(
            paths
                .iter()
                .map(|p| Self::load(p))
                .collect::<Result<Vec<_>, _>>()?,
        )
    }

    /// The same file without the per-call records, plans and executed states (scores, lengths
    /// and summaries kept): what a report stores.
    pub fn without_traces(&self) -> Self {
        let mut f = self.clone();
        for r in &mut f.runs {
            for e in &mut r.episodes {
                e.calls.clear();
                e.first_plan.clear();
                e.first_plan_actions.clear();
                e.executed_qpos.clear();
            }
        }
        f
    }

    /// The run of `method`, if the file has one.
    pub fn run(&self, method: &str) -> Option<&MethodRun> {
        self.runs.iter().find(|r| r.method == method)
    }
}

/// Joins result files of one task, scene, seed and episode length into one file per such group,
/// so that methods run by separate `loco eval` commands are tabled and paired together. The
/// runs keep Table 2's method order. A run that uses the file's denoiser and guide (every method
/// but SHD) may only join a file with the same denoiser, guide, horizon and solver.
///
/// # Errors
/// A message naming both files' settings for a method run twice in one group, or a run whose
/// denoiser settings differ from the group's.
pub fn combine(files: Vec<LocoEvalFile>) -> Result<Vec<LocoEvalFile>, String> {
    let key = |f: &LocoEvalFile| {
        (
            f.env.clone(),
            f.scene.clone(),
            f.roof.to_bits(),
            f.seed,
            f.max_steps,
        )
    };
    let same_denoiser = |a: &LocoEvalFile, b: &LocoEvalFile| {
        a.model_hash == b.model_hash
            && a.guide == b.guide
            && a.horizon == b.horizon
            && a.solver == b.solver
    };
    let mut out: Vec<LocoEvalFile> = Vec::new();
    for f in files {
        let Some(group) = out.iter_mut().find(|g| key(g) == key(&f)) else {
            out.push(f);
            continue;
        };
        for run in f.runs.iter() {
            if group.run(&run.method).is_some() {
                return Err(format!(
                    "{} is run twice on {} (seed {}, {} steps); pass one result per method",
                    run.method, f.scene, f.seed, f.max_steps
                ));
            }
            if run.models.is_empty() && !same_denoiser(group, &f) {
                return Err(format!(
                    "{} on {} was run with another denoiser, guide, horizon or solver than the \
                     other methods of that scene; run them with the same settings",
                    run.method, f.scene
                ));
            }
        }
        group.runs.extend(f.runs);
    }
    // A G2SD run under a departure (`g2sd-…`) stands in G2SD's place.
    let order = |m: &str| {
        super::roof_filter::LOCO_METHODS
            .iter()
            .position(|x| m == *x || (*x == "g2sd" && m.starts_with("g2sd-")))
            .unwrap_or(usize::MAX)
    };
    for g in &mut out {
        g.runs.sort_by_key(|r| order(&r.method));
    }
    Ok(out)
}

/// Two methods' scores paired by episode (§7.7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairedScores {
    /// Episodes in both runs.
    pub episodes: usize,
    /// Mean of `score(b) − score(a)`.
    pub mean_difference: f64,
    /// Its 95 % Student-t interval.
    pub interval: (f64, f64),
    /// Episodes where `b` scored higher.
    pub higher: usize,
    /// Episodes where `b` scored lower.
    pub lower: usize,
    /// The exact two-sided Wilcoxon signed-rank p-value of the differences.
    pub wilcoxon_p: f64,
}

/// `b` against `a` on the episodes both ran (matched by index); `None` without common episodes.
pub fn paired_scores(a: &MethodRun, b: &MethodRun) -> Option<PairedScores> {
    // In episode order, so that the sums do not depend on the records' order.
    let mut pairs: Vec<(usize, f64)> = b
        .episodes
        .iter()
        .filter_map(|eb| {
            a.episodes
                .iter()
                .find(|ea| ea.episode == eb.episode)
                .map(|ea| (eb.episode, eb.score - ea.score))
        })
        .collect();
    pairs.sort_by_key(|p| p.0);
    let diffs: Vec<f64> = pairs.into_iter().map(|p| p.1).collect();
    if diffs.is_empty() {
        return None;
    }
    let (mean, interval) = if diffs.len() > 1 {
        crate::rl::mean_interval(&diffs)
    } else {
        (diffs[0], (diffs[0], diffs[0]))
    };
    Some(PairedScores {
        episodes: diffs.len(),
        mean_difference: mean,
        interval,
        higher: diffs.iter().filter(|&&d| d > 0.0).count(),
        lower: diffs.iter().filter(|&&d| d < 0.0).count(),
        wilcoxon_p: signed_rank_test(&diffs).p_two_sided,
    })
}

/// How a G2SD run departs from the paper's rules, for its name ([`g2sd_run_name`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct G2sdDepartures<'a> {
    /// The connector replacing every diffusion bridge, by name.
    pub connector: Option<&'a str>,
    /// The routing rule.
    pub rule: super::RouteRule,
    /// The pruning rule.
    pub prune: crate::graph::PrunePolicy,
    /// The density weight β (the paper's: 0.1).
    pub beta: f64,
    /// The pruning threshold on a node's roof margin, metres (the paper's: 0).
    pub prune_threshold: f64,
}

impl Default for G2sdDepartures<'_> {
    /// The paper's rules: no departure.
    fn default() -> Self {
        Self {
            connector: None,
            rule: super::RouteRule::default(),
            prune: crate::graph::PrunePolicy::Prototype,
            beta: super::CostWeights::default().beta,
            prune_threshold: 0.0,
        }
    }
}

/// The name of a G2SD run: `g2sd` under the paper's rules, or with each departure the ablations
/// make appended (`g2sd-minimum-snap`, `g2sd-members`, `g2sd-max-utility`, `g2sd-k3`,
/// `g2sd-beta50`, `g2sd-threshold0.05`), so that such rows are never read as G2SD's.
pub fn g2sd_run_name(d: G2sdDepartures<'_>) -> String {
    let G2sdDepartures {
        connector,
        rule,
        prune,
        beta,
        prune_threshold,
    } = d;
    let mut name = String::from("g2sd");
    if let Some(c) = connector {
        name.push_str(&format!("-{c}"));
    }
    if prune == crate::graph::PrunePolicy::Members {
        name.push_str("-members");
    }
    if rule.goal == super::RouteGoal::MaxUtility {
        name.push_str("-max-utility");
    }
    if let Some(k) = rule.max_edges {
        name.push_str(&format!("-k{k}"));
    }
    if beta != super::CostWeights::default().beta {
        name.push_str(&format!("-beta{beta}"));
    }
    if prune_threshold != 0.0 {
        name.push_str(&format!("-threshold{prune_threshold}"));
    }
    name
}
