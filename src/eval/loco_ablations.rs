//! The paper's two locomotion ablations on the tight roofs (locomotion specification §8;
//! `tab:locomotion_return_density_ablation` and `tab:connector_ablation`) from `loco eval`
//! result files: each setting's G2SD run (named by its departure, e.g. `g2sd-beta50`,
//! `g2sd-linear`) beside the paper's row, with a paired comparison against G2SD's default
//! (β = 0.1, the diffusion bridge) on the same episodes.

use super::{PAPER_BETA_ABLATION, PAPER_CONNECTOR_ABLATION, PaperAblationRow};
use crate::locomotion::results::{LocoEvalFile, MethodRun, paired_scores};

/// Which ablation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LocoAblation {
    /// The return–density weight β of the utility `V = V_RL + β ln N`: 0, 0.1 and 50.
    Beta,
    /// The diffusion bridge against four geometric connectors.
    Connector,
}

/// The tight roofs of the ablations, metres: Walker2d's and Hopper's.
pub const TIGHT_ROOFS: [(&str, f64); 2] = [("Walker2d-v4", 1.3), ("Hopper-v4", 1.5)];

impl LocoAblation {
    /// Parses `beta` or `connector`.
    ///
    /// # Errors
    /// A message naming both choices.
    pub fn parse(text: &str) -> Result<Self, String> {
        match text {
            "beta" => Ok(Self::Beta),
            "connector" | "connectors" => Ok(Self::Connector),
            other => Err(format!("unknown ablation {other:?}; use beta or connector")),
        }
    }

    /// The ablation's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Beta => "beta",
            Self::Connector => "connector",
        }
    }

    /// `(run name in result files, the paper's row)` per setting, in the paper's order. The
    /// default setting's run is G2SD's own (`g2sd`).
    pub fn settings(self) -> Vec<(&'static str, &'static PaperAblationRow)> {
        match self {
            Self::Beta => vec![
                ("g2sd-beta0", &PAPER_BETA_ABLATION[0]),
                ("g2sd", &PAPER_BETA_ABLATION[1]),
                ("g2sd-beta50", &PAPER_BETA_ABLATION[2]),
            ],
            Self::Connector => vec![
                ("g2sd", &PAPER_CONNECTOR_ABLATION[0]),
                ("g2sd-linear", &PAPER_CONNECTOR_ABLATION[1]),
                ("g2sd-cubic-hermite", &PAPER_CONNECTOR_ABLATION[2]),
                ("g2sd-hermite-zero-velocity", &PAPER_CONNECTOR_ABLATION[3]),
                ("g2sd-minimum-snap", &PAPER_CONNECTOR_ABLATION[4]),
            ],
        }
    }

    /// The table's columns.
    pub fn header(self) -> Vec<&'static str> {
        let mut h = vec![
            "setting",
            "source",
            "Walker2d score",
            "Walker2d Safety-SPEC",
            "Hopper score",
            "Hopper Safety-SPEC",
        ];
        if self == Self::Connector {
            h.push("time per call, s (ours: median; paper: mean, GPU)");
        }
        h.push("setting − default (paired)");
        h
    }
}

/// Refuses files that are not on the tight roofs; returns each task's file (`None` where the
/// task was not run).
fn by_task(files: &[LocoEvalFile]) -> Result<[Option<&LocoEvalFile>; 2], String> {
    let mut out = [None, None];
    for f in files {
        let Some(k) = TIGHT_ROOFS.iter().position(|(env, _)| *env == f.env) else {
            return Err(format!("{} is not a task of the ablations", f.env));
        };
        let roof = TIGHT_ROOFS[k].1;
        if (f.roof - roof).abs() > 1e-9 {
            return Err(format!(
                "the paper's ablations are on the tight roofs (walker2d-roof-tight 1.3 m, \
                 hopper-roof-tight 1.5 m); a {} file is on {} ({} m): run `g2sd loco eval \
                 --scene {}-roof-tight`",
                f.env,
                f.scene,
                f.roof,
                f.env.trim_end_matches("-v4").to_lowercase()
            ));
        }
        if out[k].is_some() {
            return Err(format!(
                "two {} files of different seeds or lengths; join one run per task",
                f.env
            ));
        }
        out[k] = Some(f);
    }
    Ok(out)
}

/// The rows of `kind` from `files` (joined per task, e.g. by `combine`): per setting our row
/// (score mean ± std, the paper's first-call Safety-SPEC in σ_z, median time per call for the
/// connectors, and the setting's paired score difference against the default setting per task,
/// with the exact Wilcoxon p), then the paper's.
///
/// # Errors
/// A file not on a tight roof, two files of one task, or no run of the ablation at all.
pub fn ablation_rows(
    kind: LocoAblation,
    files: &[LocoEvalFile],
) -> Result<Vec<Vec<String>>, String> {
    let tasks = by_task(files)?;
    let run = |k: usize, name: &str| -> Option<&MethodRun> { tasks[k].and_then(|f| f.run(name)) };
    let settings = kind.settings();
    if !settings
        .iter()
        .any(|(name, _)| *name != "g2sd" && (0..2).any(|k| run(k, name).is_some()))
    {
        return Err(format!(
            "no run of the {} ablation in these files (runs named {})",
            kind.name(),
            settings
                .iter()
                .map(|(n, _)| *n)
                .filter(|n| *n != "g2sd")
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let mut rows = Vec::new();
    for (name, paper) in settings {
        let score = |k: usize| {
            run(k, name).map_or("–".to_string(), |r| {
                format!(
                    "{:.3} ± {:.3} ({} ep.)",
                    r.summary.score_mean, r.summary.score_std, r.summary.episodes
                )
            })
        };
        let spec = |k: usize| {
            run(k, name).map_or("–".into(), |r| format!("{:.3}", r.summary.spec_first))
        };
        let paired: Vec<String> = (0..2)
            .filter(|_| name != "g2sd")
            .filter_map(|k| {
                let (r, d) = (run(k, name)?, run(k, "g2sd")?);
                paired_scores(d, r).map(|p| {
                    format!(
                        "{}: {:+.3} ({:+.3} to {:+.3}), p = {:.2e}",
                        TIGHT_ROOFS[k].0.trim_end_matches("-v4"),
                        p.mean_difference,
                        p.interval.0,
                        p.interval.1,
                        p.wilcoxon_p
                    )
                })
            })
            .collect();
        let mut ours = vec![
            paper.setting.to_string(),
            "ours".to_string(),
            score(0),
            spec(0),
            score(1),
            spec(1),
        ];
        let mut theirs = vec![
            String::new(),
            "paper".to_string(),
            format!("{:.4}", paper.walker_score),
            format!("{:.4}", paper.walker_safety),
            format!("{:.4}", paper.hopper_score),
            format!("{:.4}", paper.hopper_safety),
        ];
        if kind == LocoAblation::Connector {
            let times: Vec<String> = (0..2)
                .filter_map(|k| {
                    run(k, name).map(|r| {
                        format!(
                            "{} {:.3}",
                            TIGHT_ROOFS[k].0.trim_end_matches("-v4"),
                            r.summary.median_call_seconds
                        )
                    })
                })
                .collect();
            ours.push(if times.is_empty() {
                "–".into()
            } else {
                times.join(" / ")
            });
            theirs.push(paper.time.map_or(String::new(), |t| format!("{t:.3}")));
        }
        ours.push(if paired.is_empty() {
            "–".into()
        } else {
            paired.join("; ")
        });
        theirs.push(String::new());
        rows.push(ours);
        rows.push(theirs);
    }
    Ok(rows)
}

/// [`ablation_rows`] as a markdown table.
///
/// # Errors
/// As [`ablation_rows`].
pub fn ablation_markdown(kind: LocoAblation, files: &[LocoEvalFile]) -> Result<String, String> {
    let header = kind.header();
    let mut out = format!("| {} |\n", header.join(" | "));
    out.push_str(&format!("|{}\n", "---|".repeat(header.len())));
    for r in ablation_rows(kind, files)? {
        out.push_str(&format!("| {} |\n", r.join(" | ")));
    }
    Ok(out)
}
