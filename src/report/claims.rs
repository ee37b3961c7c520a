//! The claims table: every claim of the paper, with a verdict computed from the results.
//!
//! A verdict is the outcome of an inequality or identity evaluated on the numbers in
//! [`Results`]; a claim whose stage did not run is "not yet checked". Paper numbers are quoted
//! with their place in the paper's source.

use serde::{Deserialize, Serialize};

use super::results::{McPoint, Results, Theorem2Curve};

/// The outcome of checking a claim (in claims files: `holds`, `holds-as-corrected`,
/// `does-not-hold`, `inconclusive`, `not-yet-checked`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    /// The statement as the paper makes it held on every case checked.
    Holds,
    /// The paper's statement needs a correction; the corrected statement held.
    HoldsAsCorrected,
    /// A case violated the statement.
    DoesNotHold,
    /// The data cannot decide: a confidence interval straddles the bound, or a limit lies
    /// within its error of it.
    Inconclusive,
    /// The stage that checks it did not run or is not implemented yet.
    NotYetChecked,
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Verdict::Holds => "holds",
            Verdict::HoldsAsCorrected => "holds as corrected",
            Verdict::DoesNotHold => "does not hold",
            Verdict::Inconclusive => "inconclusive",
            Verdict::NotYetChecked => "not yet checked",
        })
    }
}

/// One row of the claims table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Claim {
    /// A short stable name (`g2sd verify` claims files select rows by it).
    pub id: String,
    /// The paper's claim and where it is made.
    pub claim: String,
    /// The verdict.
    pub verdict: Verdict,
    /// The precise statement checked.
    pub statement: String,
    /// The numbers behind the verdict.
    pub numbers: String,
    /// The test or command that produced them.
    pub source: String,
}

/// Relative slack for comparing an exact value with a bound: 4 ulp, because both sides are
/// computed in floating point and a correct inequality can be off by rounding.
const ULP_SLACK: f64 = 4.0 * f64::EPSILON;

/// `a ≤ b` up to the 4-ulp slack of [`ULP_SLACK`].
pub(super) fn leq(a: f64, b: f64) -> bool {
    a <= b + ULP_SLACK * b.abs().max(f64::MIN_POSITIVE)
}

fn contains(m: &McPoint) -> bool {
    m.ci_low <= m.exact && m.exact <= m.ci_high
}

fn mc_summary(points: &[McPoint]) -> String {
    let inside = points.iter().filter(|m| contains(m)).count();
    let trials: u64 = points.iter().map(|m| m.trials).sum();
    format!(
        "{inside} of {} Monte-Carlo intervals contain the exact value ({trials} samples in all)",
        points.len()
    )
}

/// All claims, in the paper's order.
pub fn claims(r: &Results) -> Vec<Claim> {
    let mut out = vec![lemma(r), lemma_identity(r)];
    out.extend(theorem2(r));
    out.extend(theorem1(r));
    out.push(routes(r));
    out.push(valid_nodes(r));
    out.push(rupture_claim(r));
    out.push(bridges_claim(r));
    out.push(table1(r));
    out.push(table1_ranking(r));
    debug_assert_eq!(out.len(), CLAIM_IDS.len());
    for (c, id) in out.iter_mut().zip(CLAIM_IDS) {
        c.id = id.to_string();
    }
    out
}

/// The ids of the rows of [`claims`], in order.
pub const CLAIM_IDS: [&str; 13] = [
    "lemma-bound",
    "lemma-identity",
    "theorem2-chain",
    "theorem2-shape",
    "theorem2-model-mc",
    "theorem1-sphere",
    "theorem1-misread",
    "routes",
    "valid-nodes",
    "rupture",
    "bridges",
    "table1-g2sd",
    "table1-ranking",
];

/// Table 1's comparison: G2SD has the best success rate and the best Safety-SPEC of all methods,
/// on every scene. Holds when, per scene, G2SD's success is at least every baseline's and its
/// minimum plan Safety-SPEC at least every baseline's.
fn table1_ranking(r: &Results) -> Claim {
    let claim = "Table 1 (tab:maze2d): G2SD achieves the best Safety-SPEC and success rate of \
                 all methods";
    let statement = "per scene, G2SD's success rate and minimum plan Safety-SPEC are each at \
                     least every baseline's, on the same episodes"
        .to_string();
    let source = "g2sd reproduce (planner stage)".to_string();
    let baselines_present = r
        .planner
        .as_ref()
        .is_some_and(|p| p.summaries.iter().any(|s| !s.method.starts_with("g2sd")));
    let Some(p) = r.planner.as_ref().filter(|_| baselines_present) else {
        return Claim {
            id: String::new(),
            claim: claim.into(),
            verdict: Verdict::NotYetChecked,
            statement,
            numbers: "pending: no baseline in the planner stage".into(),
            source,
        };
    };
    let mut holds = true;
    let mut parts = Vec::new();
    let mut scenes: Vec<&str> = p.summaries.iter().map(|s| s.scene.as_str()).collect();
    scenes.dedup();
    for scene in scenes {
        let of: Vec<&crate::eval::Summary> =
            p.summaries.iter().filter(|s| s.scene == scene).collect();
        let Some(g) = of.iter().find(|s| s.method == "g2sd") else {
            holds = false;
            continue;
        };
        let spec = |s: &crate::eval::Summary| s.plan_spec_min.unwrap_or(f64::NEG_INFINITY);
        let best_success = of
            .iter()
            .filter(|s| !s.method.starts_with("g2sd"))
            .max_by(|a, b| a.success.total_cmp(&b.success));
        let best_spec = of
            .iter()
            .filter(|s| !s.method.starts_with("g2sd"))
            .max_by(|a, b| spec(a).total_cmp(&spec(b)));
        if let (Some(bs), Some(bp)) = (best_success, best_spec) {
            holds &= g.success >= bs.success && spec(g) >= spec(bp);
            parts.push(format!(
                "{scene}: G2SD success {:.2} vs best baseline {} {:.2}; G2SD Safety-SPEC min \
                 {:.3} vs best baseline {} {:.3}",
                g.success,
                bs.method,
                bs.success,
                spec(g),
                bp.method,
                spec(bp)
            ));
        }
    }
    Claim {
        id: String::new(),
        claim: claim.into(),
        verdict: if holds {
            Verdict::Holds
        } else {
            Verdict::DoesNotHold
        },
        statement,
        numbers: parts.join("; "),
        source,
    }
}

/// Table 1's headline for G2SD: success 0.98 and a positive Safety-SPEC (0.770) on every plan.
/// Holds when the measured success rate on each scene is at least 0.98 and every plan's
/// Safety-SPEC is positive.
fn table1(r: &Results) -> Claim {
    let claim = "Table 1 (tab:maze2d): G2SD success rate 0.98, Safety-SPEC 0.770 on \
                 Maze2D-large-v1";
    let Some(p) = &r.planner else {
        return Claim {
            id: String::new(),
            claim: claim.into(),
            verdict: Verdict::NotYetChecked,
            statement: "success rate and Safety-SPEC of G2SD and the five baselines over the \
                        paper's episodes"
                .into(),
            numbers: "pending: the planner stage is not in these results".into(),
            source: "g2sd reproduce (planner stage)".into(),
        };
    };
    let ours: Vec<&crate::eval::Summary> =
        p.summaries.iter().filter(|s| s.method == "g2sd").collect();
    let holds = !ours.is_empty()
        && ours
            .iter()
            .all(|s| s.success >= 0.98 && s.plan_spec_min.is_some_and(|m| m > 0.0));
    let numbers = ours
        .iter()
        .map(|s| {
            format!(
                "{}: success {:.2} (wall {:.2}, obst {:.2}, time {:.2}, no route {:.2}), plan \
                 Safety-SPEC min {} mean {}, {} episodes",
                s.scene,
                s.success,
                s.fail_wall,
                s.fail_obst,
                s.fail_time,
                s.no_route,
                s.plan_spec_min.map_or("none".into(), |v| format!("{v:.3}")),
                s.plan_spec_mean
                    .map_or("none".into(), |v| format!("{v:.3}")),
                s.episodes
            )
        })
        .collect::<Vec<_>>()
        .join("; ");
    Claim {
        id: String::new(),
        claim: claim.into(),
        verdict: if holds {
            Verdict::Holds
        } else {
            Verdict::DoesNotHold
        },
        statement: format!(
            "this toolkit's G2SD with the shipped models (diffusion model at step {}) reaches \
             success ≥ 0.98 with Safety-SPEC > 0 on every plan, on every scene",
            p.model_step
        ),
        numbers,
        source: "g2sd eval --methods all; g2sd reproduce (planner stage)".into(),
    }
}

fn not_run(claim: &str, statement: &str, source: &str) -> Claim {
    Claim {
        id: String::new(),
        claim: claim.into(),
        verdict: Verdict::NotYetChecked,
        statement: statement.into(),
        numbers: "stage not in these results".into(),
        source: source.into(),
    }
}

fn lemma(r: &Results) -> Claim {
    let claim =
        "Lemma (lem:bridge_supremum_cdf): P(sup|B| > β) ≤ 2exp(−2β²/(σ²Δt)) for every β > 0";
    let statement = "2(e^{−2b²} − e^{−8b²}) ≤ Q(b) ≤ 2e^{−2b²} at every grid point b \
                     (b = β/(σ√Δt)), 4-ulp slack";
    let Some(l) = &r.lemma else {
        return not_run(claim, statement, "g2sd reproduce (theory stage)");
    };
    let upper_ok = l.grid.iter().filter(|p| leq(p.q, p.upper)).count();
    let lower_ok = l.grid.iter().filter(|p| leq(p.lower, p.q)).count();
    let vacuous = l.grid.iter().filter(|p| p.upper >= 1.0).count();
    let holds = upper_ok == l.grid.len() && lower_ok == l.grid.len();
    let worst = l
        .grid
        .iter()
        .filter(|p| p.b >= 1.0)
        .map(|p| (p.upper - p.q) / p.q)
        .fold(0.0, f64::max);
    Claim {
        id: String::new(),
        claim: claim.into(),
        verdict: if holds {
            Verdict::Holds
        } else {
            Verdict::DoesNotHold
        },
        statement: statement.into(),
        numbers: format!(
            "upper bound held at {upper_ok} of {n} points, lower bracket at {lower_ok} of {n}; \
             bound vacuous (≥ 1) at {vacuous} points (b < 0.5887); largest relative excess for \
             b ≥ 1: {worst:.2e}",
            n = l.grid.len()
        ),
        source: "g2sd reproduce; tests: monte_carlo/tests/kolmogorov.rs (check 3)".into(),
    }
}

fn lemma_identity(r: &Results) -> Claim {
    let claim = "Lemma's proof: sup|B°| follows the Kolmogorov distribution";
    let statement = "Monte-Carlo P(sup|B°| > b) by exact sampling: each two-sided \
                     Clopper–Pearson interval contains Q(b)";
    match &r.lemma {
        Some(l) if !l.monte_carlo.is_empty() => Claim {
            id: String::new(),
            claim: claim.into(),
            verdict: if l.monte_carlo.iter().all(contains) {
                Verdict::Holds
            } else {
                Verdict::DoesNotHold
            },
            statement: format!("{statement} (α = {:.0e} each)", l.alpha),
            numbers: mc_summary(&l.monte_carlo),
            source: "g2sd mc bridge-tail; tests: monte_carlo/tests/sampler.rs (check 5)".into(),
        },
        _ => not_run(claim, statement, "g2sd reproduce (theory stage)"),
    }
}

/// The chain `P_ex ≤ min(1, M Q) ≤ min(1, 2M e^{−cM})` at every point. Slack `(4 + 8cM)` ulp:
/// where the Leibniz step is tight to below 1e-15, rounding decides, and the exponent is formed
/// two ways (`2b²` with `b = √(c/2)·√M`, and `cM`), which moves `e^{−cM}` by up to about `8cM`
/// ulp (the same slack as the theory crate's check 10).
fn chain_holds(c: &Theorem2Curve) -> bool {
    c.points
        .iter()
        .all(|&(m, exact, union, bound)| chain_link_holds(c.c, m, exact, union, bound))
}

/// One point of Theorem 2's chain, `exact ≤ union ≤ bound`, with the `(4 + 8cM)`-ulp slack of
/// [`chain_holds`].
pub(super) fn chain_link_holds(c: f64, m: u64, exact: f64, union: f64, bound: f64) -> bool {
    let slack = 1.0 + (4.0 + 8.0 * c * m as f64) * f64::EPSILON;
    exact <= union * slack && union <= bound * slack
}

fn non_increasing(values: impl Iterator<Item = f64>) -> bool {
    let v: Vec<f64> = values.collect();
    v.windows(2).all(|w| leq(w[1], w[0]))
}

fn theorem2(r: &Results) -> Vec<Claim> {
    let claim = "Theorem 2 (thm:safety_bound): P(violation) ≤ 2M exp(−2Mδ²/(σ²H))";
    let statement = "P_ex(M) ≤ min(1, M Q(a√M)) ≤ min(1, 2M e^{−cM}) for M = 1..M_max";
    let shape = "§4.2 after Theorem 2: anchoring (more segments) tightens the bound";
    let mc = "Theorem 2's model: segments are independent bridges, P_ex(M) = 1 − (1 − Q(a√M))^M";
    let Some(t) = &r.theorem2 else {
        let src = "g2sd reproduce (theory stage)";
        return vec![
            not_run(claim, statement, src),
            not_run(shape, "min(1, f(M)) non-increasing", src),
            not_run(mc, "Monte Carlo against P_ex", src),
        ];
    };
    let cs: Vec<String> = t.curves.iter().map(|c| c.c.to_string()).collect();
    let m_max = t
        .curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.0))
        .max()
        .unwrap_or(0);
    let chain = t.curves.iter().all(chain_holds);
    let raw_monotone = t.curves.iter().all(|c| {
        non_increasing(
            c.points
                .iter()
                .map(|p| 2.0 * p.0 as f64 * (-c.c * p.0 as f64).exp()),
        )
    });
    let clipped_monotone = t
        .curves
        .iter()
        .all(|c| non_increasing(c.points.iter().map(|p| p.3)));
    let exact_monotone = t
        .curves
        .iter()
        .all(|c| non_increasing(c.points.iter().map(|p| p.1)));
    let vacuity: Vec<String> = t
        .curves
        .iter()
        .map(|c| match (c.m_minus, c.m_plus) {
            (Some(a), Some(b)) => {
                format!(
                    "c = {}: M* = {:.1}, vacuous on [{a:.2}, {b:.1}]",
                    c.c, c.m_star
                )
            }
            _ => format!("c = {}: never vacuous", c.c),
        })
        .collect();
    let shape_verdict = match (raw_monotone, clipped_monotone && exact_monotone) {
        (true, _) => Verdict::Holds,
        (false, true) => Verdict::HoldsAsCorrected,
        (false, false) => Verdict::DoesNotHold,
    };
    let all_mc: Vec<McPoint> = t
        .curves
        .iter()
        .flat_map(|c| c.monte_carlo.iter().copied())
        .collect();
    vec![
        Claim {
            id: String::new(),
            claim: claim.into(),
            verdict: if chain {
                Verdict::Holds
            } else {
                Verdict::DoesNotHold
            },
            statement: format!("{statement}, M_max = {m_max}, c ∈ {{{}}}", cs.join(", ")),
            numbers: format!(
                "chain held at every M for every c: {chain}; {}",
                vacuity.join("; ")
            ),
            source: "g2sd theory bound; tests: monte_carlo/tests/bounds.rs (check 10)".into(),
        },
        Claim {
            id: String::new(),
            claim: shape.into(),
            verdict: shape_verdict,
            statement: "as written: 2M e^{−cM} decreases in M. Corrected: it increases up to \
                        M* = 1/c (a maximum), is informative only beyond M+; min(1, 2M e^{−cM}) \
                        and P_ex(M) are non-increasing in integer M"
                .into(),
            numbers: format!(
                "2M e^{{−cM}} non-increasing: {raw_monotone}; min(1, ·) non-increasing: \
                 {clipped_monotone}; P_ex non-increasing: {exact_monotone}"
            ),
            source: "tests: monte_carlo/tests/bounds.rs (checks 11, 12); proofs/theorem2.md".into(),
        },
        Claim {
            id: String::new(),
            claim: mc.into(),
            verdict: if all_mc.is_empty() {
                Verdict::NotYetChecked
            } else if all_mc.iter().all(contains) {
                Verdict::Holds
            } else {
                Verdict::DoesNotHold
            },
            statement: format!(
                "Monte Carlo of some-segment violation (exact draws per segment): each \
                 Clopper–Pearson interval (α = {:.0e}) contains P_ex(M)",
                t.alpha
            ),
            numbers: mc_summary(&all_mc),
            source: "g2sd mc segments; tests: monte_carlo/tests/segments.rs (check 13)".into(),
        },
    ]
}

/// Log–log slope of the remainder of the first-order expansion against `η`.
pub fn remainder_slope(exact: &[(f64, f64)], first_order: f64) -> f64 {
    let pts: Vec<(f64, f64)> = exact
        .iter()
        .map(|&(eta, v)| (eta.ln(), (v - first_order).abs().ln()))
        .collect();
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
    sxy / sxx
}

/// |slope − 1| allowed for first-order convergence: 0.05, the theory specification's check 17.
const SLOPE_TOLERANCE: f64 = 0.05;
/// z threshold for a Monte-Carlo mean against its exact value: 4.75 (two-sided α ≈ 2e-6).
const Z_THRESHOLD: f64 = 4.75;

fn theorem1(r: &Results) -> Vec<Claim> {
    let claim = "Theorem 1 (thm:rupture), f⊥ := (nᵀf) n: E[r(τ')] ≥ r(τ) + η[d(‖f⊥‖ − C_s) − R/2] \
                 + o(η) under dominance";
    let misread = "Theorem 1 read with ‖f⊥‖ = ‖P_N f‖ (projection on the whole normal space)";
    let Some(t) = &r.theorem1 else {
        let src = "g2sd reproduce (theory stage)";
        return vec![
            not_run(claim, "first-order expansion and bound", src),
            not_run(misread, "codimension-2 counterexample", src),
        ];
    };
    let s = &t.sphere;
    let slope = remainder_slope(&s.exact, s.first_order);
    let exact_at = |eta: f64| {
        s.exact
            .iter()
            .find(|p| (p.0 - eta).abs() <= 1e-12 * eta)
            .map(|p| p.1)
    };
    let z_max = s
        .monte_carlo
        .iter()
        .filter_map(|m| exact_at(m.0).map(|e| ((m.1 - e) / m.2).abs()))
        .fold(0.0, f64::max);
    let converges = (slope - 1.0).abs() <= SLOPE_TOLERANCE;
    let mc_ok = z_max < Z_THRESHOLD;
    let confirmed = s.verdict == "Confirmed";
    let smallest = s
        .exact
        .iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .copied()
        .unwrap_or((f64::NAN, f64::NAN));
    let ce = &t.counterexample;
    vec![
        Claim {
            id: String::new(),
            claim: claim.into(),
            verdict: if converges && mc_ok && confirmed {
                Verdict::HoldsAsCorrected
            } else {
                Verdict::DoesNotHold
            },
            statement: format!(
                "{}: with R taken over a tube of radius ρ' < ρ (over the full reach R = ∞) and \
                 η → 0: (E r' − r)/η → d nᵀg + ½Tr∇²r with remainder O(η) (log–log slope 1 ± \
                 {SLOPE_TOLERANCE}); Monte Carlo within {Z_THRESHOLD} s.e. of exact; the \
                 theorem's verdict at the point is Confirmed",
                s.description
            ),
            numbers: format!(
                "first order {:.6}; exact at η = {:.0e}: {:.6}; remainder slope {slope:.4}; \
                 largest MC |z| {z_max:.2}; claimed lower bound {:.4}; verdict {}",
                s.first_order, smallest.0, smallest.1, s.claimed, s.verdict
            ),
            source: "g2sd mc rupture --manifold sphere; tests: monte_carlo/tests/manifold.rs \
                     (checks 16-18)"
                .into(),
        },
        Claim {
            id: String::new(),
            claim: misread.into(),
            verdict: if ce.verdict_normal_space == "Refuted" {
                Verdict::DoesNotHold
            } else {
                Verdict::Holds
            },
            statement: format!(
                "{}: the hypotheses hold under the ‖P_N f‖ reading and the conclusion \
                 exact increment ≥ claimed bound is tested",
                ce.description
            ),
            numbers: format!(
                "η = {:.0e}: exact increment {:.4} vs claimed {:.4} under ‖P_N f‖ ({}); under \
                 the paper's (nᵀf) n reading the claimed bound is {:.4} ({})",
                ce.eta,
                ce.exact_increment,
                ce.claimed_normal_space,
                ce.verdict_normal_space,
                ce.claimed_projection,
                ce.verdict_projection
            ),
            source: "g2sd mc rupture --manifold flat --reading normal-space; tests: \
                     monte_carlo/tests/rupture.rs (check 18, expected failure)"
                .into(),
        },
    ]
}

fn routes(r: &Results) -> Claim {
    let claim = "§4.2 (Online Safe Hierarchical Planning): routes on the pruned graph avoid the \
                 unsafe set";
    let statement = "every found route's certificate passes the independent checker, and no route \
                     node's prototype lies inside the unsafe set";
    let Some(g) = &r.graph else {
        return not_run(claim, statement, "g2sd reproduce (graph stage)");
    };
    let found: usize = g.scenes.iter().map(|s| s.found).sum();
    let valid: usize = g.scenes.iter().map(|s| s.valid_certificates).sum();
    let unsafe_nodes: usize = g.scenes.iter().map(|s| s.route_nodes_unsafe).sum();
    let nodes: usize = g.scenes.iter().map(|s| s.route_nodes).sum();
    let per_scene: Vec<String> = g
        .scenes
        .iter()
        .map(|s| {
            format!(
                "{}: {} of {} found, {} no route, {} certificates valid, {} of {} route nodes unsafe",
                s.scene, s.found, s.episodes, s.no_route, s.valid_certificates,
                s.route_nodes_unsafe, s.route_nodes
            )
        })
        .collect();
    Claim {
        id: String::new(),
        claim: claim.into(),
        verdict: if found > 0 && valid == found && unsafe_nodes == 0 {
            Verdict::Holds
        } else if found == 0 {
            Verdict::NotYetChecked
        } else {
            Verdict::DoesNotHold
        },
        statement: format!("{statement} (discretiser: {})", g.discretiser),
        numbers: format!(
            "{}; in all {valid} of {found} valid, {unsafe_nodes} of {nodes} nodes unsafe",
            per_scene.join("; ")
        ),
        source: "g2sd route, g2sd certify; tests: tests/graph_routing.rs".into(),
    }
}

/// Relative tolerance on the number of valid nodes: 20 %, because codebook usage depends on the
/// seed and training length and the paper reports a single run.
const VALID_NODES_TOLERANCE: f64 = 0.2;

fn valid_nodes(r: &Results) -> Claim {
    let paper = 60.0;
    let claim = "Table 3 (tab:alpha_usage): α_usage = 0.4 gives 60 of 256 valid nodes";
    let statement = format!(
        "codes in use by the shipped VQ-VAE within {:.0} % of 60",
        100.0 * VALID_NODES_TOLERANCE
    );
    match &r.graph {
        Some(g) if g.discretiser == "vqvae" => {
            let ours = g.valid_nodes as f64;
            let ok = ((ours - paper) / paper).abs() <= VALID_NODES_TOLERANCE;
            Claim {
                id: String::new(),
                claim: claim.into(),
                verdict: if ok {
                    Verdict::Holds
                } else {
                    Verdict::DoesNotHold
                },
                statement,
                numbers: format!("{} of {} codes in use", g.valid_nodes, g.num_codes),
                source: "g2sd graph build".into(),
            }
        }
        _ => not_run(
            claim,
            &statement,
            "g2sd train vqvae; g2sd graph build (model not shipped yet)",
        ),
    }
}

const RUPTURE_CLAIM: &str = "Appendix, Empirical Support: in every episode the safety force \
     dominates the score at some constraint-active state (median ratio 78.7×, max > 4000×), \
     g2sd-paper.tex line 976";
const BRIDGES_CLAIM: &str = "Appendix, Empirical Support: adjacent-segment residual correlation \
     near zero (mean −0.010) and parabolic variance profile (0.890), g2sd-paper.tex line 981";

/// Rupture dominance: holds when, for SafeDiffuser-RoS, every episode with a constraint-active
/// state has one where the force exceeds the score.
/// The normal-direction proxy's numbers for the rupture claim, when measured.
fn proxy_numbers(rupture: &[(String, crate::analysis::RuptureSummary)]) -> String {
    let parts: Vec<String> = rupture
        .iter()
        .filter_map(|(m, s)| {
            let p = s.proxy?;
            let l = p.low_noise;
            Some(format!(
                "{m}: n̂ᵀ(f + ŝ) > 0 at {:.1} % of {} low-noise active states (t < {}), median \
                 n̂ᵀf/(−n̂ᵀŝ) {}",
                100.0 * l.net_outward,
                l.states,
                p.low_noise_below,
                l.median_normal_ratio
                    .map_or("none".to_string(), |v| format!("{v:.3}"))
            ))
        })
        .collect();
    if parts.is_empty() {
        String::new()
    } else {
        format!(
            ". Corrected condition, nearest-training-window estimate of the normal (an \
             estimate, not a measurement): {}",
            parts.join("; ")
        )
    }
}

fn rupture_claim(r: &Results) -> Claim {
    let source = "g2sd analyze rupture; g2sd reproduce (analysis stage); tests/analysis.rs \
                  (known-ratio control)"
        .to_string();
    let statement = "for SafeDiffuser-RoS on the evaluation episodes, every episode has a \
                     constraint-active state with ‖Δ‖/(β_t‖ŝ‖) > 1 (force per unit step against \
                     the network's Tweedie score, same two coordinates). This is the paper's \
                     magnitude ratio only: it is not Theorem 1's dominance condition \
                     d(‖f⊥‖ − C_s) > R/2, whose normal-direction estimate is listed after the \
                     numbers, and a verdict here is no support for Theorem 1 where that \
                     condition is rarely met"
        .to_string();
    let Some(a) = &r.analysis else {
        return Claim {
            id: String::new(),
            claim: RUPTURE_CLAIM.into(),
            verdict: Verdict::NotYetChecked,
            statement,
            numbers: "pending: the analysis stage is not in these results".into(),
            source,
        };
    };
    let fmt = |x: Option<f64>| x.map_or("none".to_string(), |v| format!("{v:.1}"));
    let numbers = a
        .rupture
        .iter()
        .map(|(m, s)| {
            format!(
                "{m}: dominated in {:.0} % of {} episodes, median ratio {}, max {}",
                100.0 * s.fraction_dominated,
                s.episodes,
                fmt(s.median_ratio),
                fmt(s.max_ratio)
            )
        })
        .collect::<Vec<_>>()
        .join("; ");
    let holds = a
        .rupture
        .iter()
        .find(|(m, _)| m == "safediffuser")
        .is_some_and(|(_, s)| s.episodes_active > 0 && s.fraction_dominated >= 1.0);
    Claim {
        id: String::new(),
        claim: RUPTURE_CLAIM.into(),
        verdict: if holds {
            Verdict::Holds
        } else {
            Verdict::DoesNotHold
        },
        statement,
        numbers: format!(
            "{numbers} (scene {}, model step {}; the paper's 78.7× and 4000× are magnitudes of \
             its own model, reported beside ours){}",
            a.scene,
            a.model_step,
            proxy_numbers(&a.rupture)
        ),
        source,
    }
}

/// The paper's two bridge checks: holds when the near-anchor correlation is equivalent to 0
/// (TOST, ±0.1) and the mean parabolic agreement is at least 0.8. The stronger Brownian
/// diagnostics are reported with it; they decide whether the samples *are* bridges.
fn bridges_claim(r: &Results) -> Claim {
    let source = "g2sd analyze bridges; g2sd reproduce (analysis stage); tests/analysis.rs \
                  (Brownian pass, smooth-GP must-fail)"
        .to_string();
    let statement = "pooled near-anchor correlation equivalent to 0 within ±0.1 (TOST, 5 % per \
                     side) and mean parabolic-profile agreement ≥ 0.8; stronger diagnostics \
                     listed"
        .to_string();
    let Some(a) = &r.analysis else {
        return Claim {
            id: String::new(),
            claim: BRIDGES_CLAIM.into(),
            verdict: Verdict::NotYetChecked,
            statement,
            numbers: "pending: the analysis stage is not in these results".into(),
            source,
        };
    };
    let b = &a.bridges;
    let holds = b.anchor_correlation_equivalent_to_zero && b.mean_profile_correlation >= 0.8;
    Claim {
        id: String::new(),
        claim: BRIDGES_CLAIM.into(),
        verdict: if holds {
            Verdict::Holds
        } else {
            Verdict::DoesNotHold
        },
        statement,
        numbers: format!(
            "{} segment pairs × {} samples: mean r {:.3}, mean |r| {:.3} (permuted {:.3}), \
             |r| < 0.1 in {:.0} %; profile agreement {:.3} (above 0.8 in {:.0} %). {}",
            b.pairs,
            b.samples,
            b.mean_correlation,
            b.mean_abs_correlation,
            b.permuted_mean_abs_correlation,
            100.0 * b.fraction_below_0_1,
            b.mean_profile_correlation,
            100.0 * b.fraction_profile_above_0_8,
            b.verdicts.join("; ")
        ),
        source,
    }
}
