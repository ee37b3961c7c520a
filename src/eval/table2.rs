//! Table 2 (the locomotion benchmark, locomotion specification §§7.6–7.7) from `loco eval`
//! result files: our rows beside the paper's, with paired comparisons against G2SD on the same
//! episodes.

use super::paper_table2_row;
use crate::locomotion::results::{LocoEvalFile, paired_scores};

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

/// The columns of [`table2_rows`].
pub const TABLE2_HEADER: [&str; 12] = [
    "task (scene, episodes)",
    "method",
    "score: ours",
    "paper",
    "Safety-SPEC first (σ_z): ours",
    "paper",
    "all calls",
    "plans above roof",
    "executed violations",
    "time first / median (ms)",
    "paper (s)",
    "G2SD − method (paired)",
];

/// Table 2's rows: per file (one task and scene each) and method, our score (mean ± std and 95 %
/// interval), Safety-SPEC (the paper's first-call protocol and over every call, in our data's
/// σ_z), plans above the roof, executed violations, times, the paper's row beside it, and G2SD
/// against the method on the same episodes (mean paired difference with its 95 % interval,
/// episodes higher and lower, the exact Wilcoxon signed-rank p).
pub fn table2_rows(files: &[LocoEvalFile]) -> Vec<Vec<String>> {
    let mut rows = Vec::new();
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
            rows.push(vec![
                format!("{} ({}, {})", f.env, f.scene, s.episodes),
                paper_name(&run.method).to_string(),
                format!(
                    "{:.3} ± {:.3} ({:.3}–{:.3})",
                    s.score_mean, s.score_std, s.score_interval.0, s.score_interval.1
                ),
                cell(paper.map(|p| format!("{:.3} ± {:.3}", p.score_mean, p.score_std))),
                format!("{:.3}", s.spec_first),
                cell(paper.map(|p| format!("{}", p.safety_spec))),
                format!("{:.3}", s.spec_all),
                format!("{:.1} %", 100.0 * s.calls_above_roof),
                format!("{:.0} %", 100.0 * s.episodes_violating),
                format!(
                    "{:.0} / {:.0}",
                    1e3 * s.first_call_seconds,
                    1e3 * s.median_call_seconds
                ),
                cell(paper.map(|p| format!("{:.2}", p.time))),
                cell(paired),
            ]);
        }
    }
    rows
}

/// [`table2_rows`] as a markdown table.
pub fn table2_markdown(files: &[LocoEvalFile]) -> String {
    let mut out = format!("| {} |\n", TABLE2_HEADER.join(" | "));
    out.push_str(&format!("|{}\n", "---|".repeat(TABLE2_HEADER.len())));
    for r in table2_rows(files) {
        out.push_str(&format!("| {} |\n", r.join(" | ")));
    }
    out
}
