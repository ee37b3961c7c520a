//! `loco eval` result files (`g2sd-loco-eval/1`) and Table 2 (locomotion specification §§7.6,
//! 7.7): our rows beside the paper's, with paired comparisons against G2SD on the same
//! episodes. Needs no MuJoCo: a result file is plain data.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::GuideSettings;
use super::records::{EpisodeRecord, RunSummary};
use crate::eval::paper_table2_row;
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
    /// Reads a result file.
    ///
    /// # Errors
    /// A message naming the file for an unreadable file, malformed JSON, or another format.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("reading {}: {e}", path.display()))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| format!("{} is not JSON: {e}", path.display()))?;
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

    /// The run of `method`, if the file has one.
    pub fn run(&self, method: &str) -> Option<&MethodRun> {
        self.runs.iter().find(|r| r.method == method)
    }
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

fn paper_name(method: &str) -> &str {
    match method {
        "diffuser" => "Diffuser",
        "truncated" => "Truncated",
        "cg" => "Classifier Guidance",
        "safediffuser" => "SafeDiffuser (RoS, S-spec)",
        "safediffuser-c" => "SafeDiffuser (RoS, C-spec)",
        "shd" => "SHD",
        "g2sd" => "G2SD",
        other => other,
    }
}

/// Table 2 as markdown: per file (one task and scene each) and method, our score (mean ± std
/// and 95 % interval), Safety-SPEC (the paper's first-call protocol and over every call, in our
/// data's σ_z), plans above the roof, executed violations, times, the paper's row beside it, and
/// G2SD against the method on the same episodes.
pub fn table2_markdown(files: &[LocoEvalFile]) -> String {
    let mut out = String::new();
    out.push_str(
        "| task (scene, episodes) | method | score: ours | paper | Safety-SPEC first (σ_z): ours | \
         paper | all calls | plans above roof | executed violations | time first / median (ms) | \
         paper (s) | G2SD − method (paired) |\n",
    );
    out.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for f in files {
        let g2sd = f.run("g2sd");
        for run in &f.runs {
            let s = &run.summary;
            let paper = paper_table2_row(&f.env, &run.method);
            let cell = |v: Option<String>| v.unwrap_or_else(|| "–".into());
            let paired = match (g2sd, run.method.as_str()) {
                (Some(g), m) if m != "g2sd" => paired_scores(run, g).map(|p| {
                    format!(
                        "{:+.3} ({:+.3} to {:+.3}), {}↑ {}↓, p = {:.2e}",
                        p.mean_difference,
                        p.interval.0,
                        p.interval.1,
                        p.higher,
                        p.lower,
                        p.wilcoxon_p
                    )
                }),
                _ => None,
            };
            out.push_str(&format!(
                "| {} ({}, {}) | {} | {:.3} ± {:.3} ({:.3}–{:.3}) | {} | {:.3} | {} | {:.3} | {:.1} % | \
                 {:.0} % | {:.0} / {:.0} | {} | {} |\n",
                f.env,
                f.scene,
                s.episodes,
                paper_name(&run.method),
                s.score_mean,
                s.score_std,
                s.score_interval.0,
                s.score_interval.1,
                cell(paper.map(|p| format!("{:.3} ± {:.3}", p.score_mean, p.score_std))),
                s.spec_first,
                cell(paper.map(|p| format!("{}", p.safety_spec))),
                s.spec_all,
                100.0 * s.calls_above_roof,
                100.0 * s.episodes_violating,
                1e3 * s.first_call_seconds,
                1e3 * s.median_call_seconds,
                cell(paper.map(|p| format!("{:.2}", p.time))),
                cell(paired),
            ));
        }
    }
    out
}

/// A computed verdict on one of Table 2's claims.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table2Verdict {
    /// A short stable name.
    pub id: &'static str,
    /// The paper's claim and where it is made.
    pub claim: &'static str,
    /// The verdict on these runs.
    pub verdict: crate::report::claims::Verdict,
    /// The numbers behind it.
    pub numbers: String,
}

/// The safety-aware baselines of the speed claim.
const SAFETY_AWARE: [&str; 3] = ["truncated", "cg", "safediffuser"];

/// The verdicts of Table 2's caption on `files` (one task each), at family-wise level `alpha`
/// for the score comparisons:
///
/// - **`table2-best`**, "G2SD achieves the best Safety-SPEC and Score": per task, G2SD's
///   Safety-SPEC (the paper's first-call protocol) must be the largest of the methods run, a
///   measured minimum compared as it is; and G2SD's score must exceed each baseline's on the same
///   episodes, by the exact Wilcoxon signed-rank test at level `alpha / k` (Bonferroni over the
///   `k` comparisons). Holds when every comparison favours G2SD; does not hold when a baseline
///   has the larger Safety-SPEC or a significantly larger score; inconclusive otherwise, or when
///   one of the paper's two tasks has not been run.
/// - **`table2-faster`**, "with the fastest inference among safety-aware baselines": G2SD's
///   median time per call below Truncated's, CG's and SafeDiffuser's, per task (a timing on one
///   machine, compared as measured).
///
/// Both are `not yet checked` without a G2SD run and at least one baseline.
pub fn table2_verdicts(files: &[LocoEvalFile], alpha: f64) -> Vec<Table2Verdict> {
    use crate::report::claims::Verdict;
    let tasks: Vec<&LocoEvalFile> = files.iter().filter(|f| f.run("g2sd").is_some()).collect();
    let both_tasks = ["Hopper-v4", "Walker2d-v4"]
        .iter()
        .all(|e| tasks.iter().any(|f| f.env == *e));
    let k: usize = tasks.iter().map(|f| f.runs.len().saturating_sub(1)).sum();
    let mut best = Vec::new();
    let mut faster = Vec::new();
    let (mut refuted, mut undecided, mut slower, mut timed) = (false, false, false, 0);
    for f in &tasks {
        let g = f.run("g2sd").expect("filtered");
        for r in f.runs.iter().filter(|r| r.method != "g2sd") {
            if r.summary.spec_first >= g.summary.spec_first {
                refuted = true;
            }
            let p = paired_scores(r, g);
            let decided = p.filter(|p| p.wilcoxon_p < alpha / k.max(1) as f64);
            match decided {
                Some(p) if p.mean_difference > 0.0 => {}
                Some(_) => refuted = true,
                None => undecided = true,
            }
            best.push(format!(
                "{} {}: Safety-SPEC {:.3} vs G2SD {:.3}; score {:.3} vs {:.3}{}",
                f.env,
                r.method,
                r.summary.spec_first,
                g.summary.spec_first,
                r.summary.score_mean,
                g.summary.score_mean,
                p.map(|p| format!(" (Wilcoxon p = {:.2e})", p.wilcoxon_p))
                    .unwrap_or_default()
            ));
            if SAFETY_AWARE.contains(&r.method.as_str()) {
                timed += 1;
                if r.summary.median_call_seconds <= g.summary.median_call_seconds {
                    slower = true;
                }
                faster.push(format!(
                    "{} {}: median {:.1} ms vs G2SD {:.1} ms",
                    f.env,
                    r.method,
                    1e3 * r.summary.median_call_seconds,
                    1e3 * g.summary.median_call_seconds
                ));
            }
        }
    }
    let missing = if both_tasks {
        String::new()
    } else {
        "; one of the paper's two tasks has not been run".into()
    };
    let best_verdict = if k == 0 {
        Verdict::NotYetChecked
    } else if refuted {
        Verdict::DoesNotHold
    } else if undecided || !both_tasks {
        Verdict::Inconclusive
    } else {
        Verdict::Holds
    };
    let faster_verdict = if timed == 0 {
        Verdict::NotYetChecked
    } else if slower {
        Verdict::DoesNotHold
    } else if !both_tasks {
        Verdict::Inconclusive
    } else {
        Verdict::Holds
    };
    vec![
        Table2Verdict {
            id: "table2-best",
            claim: "G2SD achieves the best Safety-SPEC and Score (Table 2, tab:locomotion)",
            verdict: best_verdict,
            numbers: format!(
                "{}; family-wise level {alpha} over {k} score comparisons{missing}",
                best.join("; ")
            ),
        },
        Table2Verdict {
            id: "table2-faster",
            claim: "G2SD has the fastest inference among the safety-aware baselines \
                    (Table 2, tab:locomotion)",
            verdict: faster_verdict,
            numbers: format!("{}{missing}", faster.join("; ")),
        },
    ]
}

/// [`table2_verdicts`] as a markdown table.
pub fn verdicts_markdown(verdicts: &[Table2Verdict]) -> String {
    let mut out = String::from("| claim | verdict | numbers |\n|---|---|---|\n");
    for v in verdicts {
        out.push_str(&format!(
            "| {} | {} | {} |\n",
            v.claim, v.verdict, v.numbers
        ));
    }
    out
}
