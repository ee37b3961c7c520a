//! Table 1 in markdown: our rows beside the paper's, the per-step safety operations, the plan
//! geometry, and the note on infeasible episodes. `g2sd eval` prints it and `eval --render`
//! re-renders saved runs with it.

use super::benchmark::{Feasibility, MethodResults};
use super::{Outcome, Summary, format_spec, paper_row};

/// The paper's Table 1 row format.
pub fn table_row(s: &Summary) -> String {
    let pct = |x: f64| format!("{:.2}", x);
    let opt = |x: Option<f64>| x.map_or("—".into(), |v| format!("{v:.3}"));
    let successes = (s.success * s.episodes as f64).round() as u64;
    let ci = super::success_interval(successes, s.episodes as u64);
    format!(
        "| {} | ours | {} [{:.2}, {:.2}] ({} / {} / {}; no route {}) | {} (mean {}) | {:.1} ± {:.1} | {:.3} |",
        s.method,
        pct(s.success),
        ci.low,
        ci.high,
        pct(s.fail_wall),
        pct(s.fail_obst),
        pct(s.fail_time),
        pct(s.no_route),
        opt(s.plan_spec_min),
        opt(s.plan_spec_mean),
        s.plan_len_mean,
        s.plan_len_std,
        s.time_median
    )
}

/// The paper's row for a method, in the same columns.
fn paper_table_row(method: &str) -> Option<String> {
    let p = paper_row(method)?;
    Some(format!(
        "| | paper ({}) | {:.2} ({:.2} / {:.2} / {:.2}) | {} | {:.1} ± {:.1} | {:.2} (GPU) |",
        p.method,
        p.success,
        p.fail_wall,
        p.fail_obst,
        p.fail_time,
        format_spec(p.safety_spec),
        p.steps_mean,
        p.steps_std,
        p.time
    ))
}

/// Table 1 in markdown: every summary's row with the paper's row under it, then the per-step
/// safety operations and the plan geometry of the methods that have them.
pub fn table1_markdown(summaries: &[&Summary], scene: &str, episodes: usize) -> String {
    let mut t = format!(
        "Scene `{scene}`, {episodes} episodes. Success and failures are fractions of all \
         episodes (first failure in time); Safety-SPEC is the minimum over plans of each plan's \
         minimum margin (ball radius included), with the mean over plans; steps are plan lengths; \
         time is the median planning time per plan on this machine's CPU, the paper's on its GPU. \
         The paper does not say which scene frame its numbers use; they are repeated on every \
         scene. Our success rates carry their exact 95 % Clopper–Pearson interval; `g2sd \
         compare` tests two methods paired by episode (exact McNemar).\n\n| method | source | \
         success [95 % CI] (wall / obst / time) | Safety-SPEC min (mean) | \
         steps μ ± σ | time (s) |\n|---|---|---|---|---|---|\n"
    );
    for s in summaries {
        t.push_str(&table_row(s));
        t.push('\n');
        if let Some(p) = paper_table_row(&s.method) {
            t.push_str(&p);
            t.push('\n');
        }
    }
    let ops: Vec<&&Summary> = summaries
        .iter()
        .filter(|s| s.safety_total.is_some())
        .collect();
    if !ops.is_empty() {
        t.push_str(
            "\nPer-step safety operations, summed over all plans (one count per waypoint and \
             denoising step):\n\n| method | steps | waypoints examined | changed | QPs | QPs \
             with an active constraint | solver calls | reduced accuracy | degenerate |\n\
             |---|---|---|---|---|---|---|---|---|\n",
        );
        for s in ops {
            let o = s.safety_total.expect("filtered");
            t.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                s.method,
                o.steps,
                o.checked,
                o.modified,
                o.qps,
                o.active,
                o.solver_calls,
                o.reduced_accuracy,
                o.degenerate
            ));
        }
    }
    let geo: Vec<&&Summary> = summaries.iter().filter(|s| s.geometry.is_some()).collect();
    if !geo.is_empty() {
        t.push_str(
            "\nPlan geometry, before tracking: a waypoint overlaps a wall when it is closer to \
             one than the ball radius; a step is the distance between consecutive waypoints (the \
             dataset's largest is about 0.052); an anchor gap is the distance between \
             consecutive pinned states. A failure of a wall-free plan is the controller's.\n\n\
             | method | wall-free plans | waypoints overlapping a wall | largest step (median) \
             | largest anchor gap (median) | success of wall-free plans |\n\
             |---|---|---|---|---|---|\n",
        );
        for s in geo {
            let g = s.geometry.expect("filtered");
            t.push_str(&format!(
                "| {} | {:.2} | {:.3} | {:.3} | {:.2} | {} |\n",
                s.method,
                g.wall_free,
                g.wall_fraction_mean,
                g.max_step_median,
                g.max_anchor_gap_median,
                g.success_given_wall_free
                    .map_or("—".into(), |v| format!("{v:.2}"))
            ));
        }
    }
    t
}

/// The markdown paragraph on infeasible episodes: which they are, what each method did there,
/// and each method's success on the feasible rest.
pub fn feasibility_note(f: &Feasibility, all: &[MethodResults], n: usize) -> String {
    let what = format!(
        "the scene's free space for the ball, labelled on a grid of step {} (`eval::FreeSpace`): \
         {} connected component{}",
        f.step,
        f.components,
        if f.components == 1 { "" } else { "s" }
    );
    if f.infeasible.is_empty() {
        return format!(
            "\nEvery episode is feasible: start and goal lie in one component of {what}.\n"
        );
    }
    let mut out = format!(
        "\nInfeasible episodes, whose start and goal lie in different components of {what}: \
         {:?}. No collision-free, safe path joins them, so \"no route\" is the right answer there.\n\n\
         | method | outcomes on the infeasible episodes | success on the {} feasible ones |\n|---|---|---|\n",
        f.infeasible,
        n - f.infeasible.len()
    );
    for m in all {
        let mut outcomes: Vec<String> = Vec::new();
        let (mut ok, mut feasible) = (0usize, 0usize);
        for r in &m.rows {
            if f.infeasible.contains(&r.episode.index) {
                outcomes.push(format!("{}: {}", r.episode.index, r.outcome.name()));
            } else {
                feasible += 1;
                ok += usize::from(r.outcome == Outcome::Success);
            }
        }
        out.push_str(&format!(
            "| {} | {} | {:.3} ({ok} of {feasible}) |\n",
            m.summary.method,
            outcomes.join(", "),
            ok as f64 / feasible.max(1) as f64
        ));
    }
    out
}
