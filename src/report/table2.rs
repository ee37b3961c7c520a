//! Computed verdicts on the claims of Table 2's caption, from `loco eval` result files.

use serde::Serialize;

use super::claims::Verdict;
use crate::locomotion::results::{LocoEvalFile, paired_scores};

/// A computed verdict on one of Table 2's claims.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table2Verdict {
    /// A short stable name.
    pub id: &'static str,
    /// The paper's claim and where it is made.
    pub claim: &'static str,
    /// The verdict on these runs.
    pub verdict: Verdict,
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
