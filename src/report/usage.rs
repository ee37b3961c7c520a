//! Computed verdicts on the paper's claims about its usage-weight ablation (§6.3, Table 3), from
//! an `ablate usage` result.

use serde::Serialize;

use super::claims::Verdict;
use crate::ablation::usage::{DEFAULT_USAGE_WEIGHT, UsageAblation, UsageRun, same_weight};

/// A computed verdict on one of Table 3's claims.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UsageVerdict {
    /// A short stable name.
    pub id: &'static str,
    /// The paper's claim, and under which rules it is judged here.
    pub claim: String,
    /// The verdict on this result.
    pub verdict: Verdict,
    /// The numbers behind it.
    pub numbers: String,
}

/// The two weights of the paper's best regime, `α_usage ∈ [0.3, 0.4]`.
const BEST_REGIME: (f64, f64) = (0.3, 0.4);

fn run_of(a: &UsageAblation, w: f64, extended: bool) -> Option<&UsageRun> {
    let row = a.row(w)?;
    if extended {
        row.extended.as_ref()
    } else {
        Some(&row.paper)
    }
}

/// The verdicts of §6.3 on `a`, judged on G2SD with the paper's rules and, when the result has
/// it, on the extended G2SD (a rule set beyond the paper, named as such). Success comparisons are
/// paired by episode (exact two-sided McNemar) at family-wise level `alpha`, Bonferroni over the
/// comparisons of a claim:
///
/// - **`usage-collapse`**, "with α_usage = 0, codebook collapse limits graph coverage and reduces
///   success": the weight 0 must have fewer valid nodes than every positive weight run (one
///   training seed per weight: counts compared as measured) and a success below the paper's
///   default 0.4 on the same episodes. Holds when both do and the success difference is
///   significant at `alpha`; does not hold when a positive weight has no more valid nodes or 0
///   is significantly better; inconclusive otherwise.
/// - **`usage-best-regime`**, "the best regime is α_usage ∈ [0.3, 0.4]": the better of 0.3 and
///   0.4 by success must beat every other weight run, each at level `alpha / k` over the `k`
///   other weights. Holds when every comparison is significant in its favour; does not hold
///   when another weight beats the better of the two significantly; inconclusive otherwise.
///
/// A claim is `not yet checked` when a weight it needs (0, 0.3, 0.4, and one other) was not run.
pub fn usage_verdicts(a: &UsageAblation, alpha: f64) -> Vec<UsageVerdict> {
    let mut out = Vec::new();
    let rule_sets: &[(bool, &str)] = if a.rows.iter().any(|r| r.extended.is_some()) {
        &[
            (false, "the paper's G2SD"),
            (true, "the extended G2SD, beyond the paper"),
        ]
    } else {
        &[(false, "the paper's G2SD")]
    };
    for &(extended, rules) in rule_sets {
        out.push(collapse(a, alpha, extended, rules));
        out.push(best_regime(a, alpha, extended, rules));
    }
    out
}

fn not_yet(id: &'static str, claim: String, why: &str) -> UsageVerdict {
    UsageVerdict {
        id,
        claim,
        verdict: Verdict::NotYetChecked,
        numbers: why.to_string(),
    }
}

fn collapse(a: &UsageAblation, alpha: f64, extended: bool, rules: &str) -> UsageVerdict {
    let id = "usage-collapse";
    let claim = format!(
        "With α_usage = 0, codebook collapse limits graph coverage and reduces success (§6.3; \
         {rules})"
    );
    let (Some(zero), Some(default)) = (a.row(0.0), a.row(DEFAULT_USAGE_WEIGHT)) else {
        return not_yet(id, claim, "needs the weights 0 and 0.4");
    };
    let (Some(z), Some(d)) = (
        run_of(a, 0.0, extended),
        run_of(a, DEFAULT_USAGE_WEIGHT, extended),
    ) else {
        return not_yet(id, claim, "this rule set was not run");
    };
    let positive: Vec<_> = a.rows.iter().filter(|r| r.usage_weight > 0.0).collect();
    let fewest = positive.iter().all(|r| zero.valid_nodes < r.valid_nodes);
    let (gained, lost, p) = z.paired(d);
    let verdict = if !fewest || (gained > lost && p < alpha) {
        Verdict::DoesNotHold
    } else if lost > gained && p < alpha {
        Verdict::Holds
    } else {
        Verdict::Inconclusive
    };
    let fewest_positive = positive.iter().map(|r| r.valid_nodes).min().unwrap_or(0);
    UsageVerdict {
        id,
        claim,
        verdict,
        numbers: format!(
            "valid nodes {} at 0 against {} at 0.4 (fewest at a positive weight: {}); success \
             {:.2} against {:.2}, {} gained / {} lost by 0, McNemar p = {:.2e}",
            zero.valid_nodes,
            default.valid_nodes,
            fewest_positive,
            z.summary.success,
            d.summary.success,
            gained,
            lost,
            p
        ),
    }
}

fn best_regime(a: &UsageAblation, alpha: f64, extended: bool, rules: &str) -> UsageVerdict {
    let id = "usage-best-regime";
    let claim = format!("The best regime is α_usage ∈ [0.3, 0.4] (§6.3; {rules})");
    let inside = [BEST_REGIME.0, BEST_REGIME.1];
    let runs: Option<Vec<&UsageRun>> = inside.iter().map(|&w| run_of(a, w, extended)).collect();
    let Some(runs) = runs else {
        return not_yet(
            id,
            claim,
            "needs the weights 0.3 and 0.4, with this rule set",
        );
    };
    let (best_w, best) = if runs[1].successes() >= runs[0].successes() {
        (inside[1], runs[1])
    } else {
        (inside[0], runs[0])
    };
    let others: Vec<(f64, &UsageRun)> = a
        .rows
        .iter()
        .filter(|r| !inside.iter().any(|&w| same_weight(r.usage_weight, w)))
        .filter_map(|r| run_of(a, r.usage_weight, extended).map(|u| (r.usage_weight, u)))
        .collect();
    if others.is_empty() {
        return not_yet(id, claim, "needs a weight outside [0.3, 0.4]");
    }
    let level = alpha / others.len() as f64;
    let (mut all_better, mut refuted) = (true, false);
    let mut numbers = vec![format!(
        "best of 0.3 / 0.4: α = {best_w:.1}, success {:.2}",
        best.summary.success
    )];
    for (w, o) in &others {
        let (gained, lost, p) = best.paired(o);
        let significant = p < level;
        all_better &= significant && gained > lost;
        refuted |= significant && lost > gained;
        numbers.push(format!(
            "α = {w:.1}: {:.2} ({gained} / {lost}, p = {p:.2e})",
            o.summary.success
        ));
    }
    let verdict = if refuted {
        Verdict::DoesNotHold
    } else if all_better {
        Verdict::Holds
    } else {
        Verdict::Inconclusive
    };
    UsageVerdict {
        id,
        claim,
        verdict,
        numbers: format!(
            "{}; each comparison at level {level:.2e} (Bonferroni over {})",
            numbers.join("; "),
            others.len()
        ),
    }
}

/// The ablation's markdown file: a title, [`crate::ablation::usage_markdown`] and the verdicts of
/// [`usage_verdicts`] at family-wise level `alpha`.
pub fn usage_document(a: &UsageAblation, alpha: f64) -> String {
    let mut text = format!(
        "# Usage-weight ablation (paper Table 3)\n\n{}",
        crate::ablation::usage_markdown(a)
    );
    text.push_str("\nVerdicts on §6.3's claims (computed by `g2sd ablate usage`):\n\n");
    for v in usage_verdicts(a, alpha) {
        text.push_str(&format!(
            "- {}: **{}**. {}\n",
            v.claim, v.verdict, v.numbers
        ));
    }
    text
}
