//! The independent route-certificate checker.

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::{ROUTE_CERTIFICATE_FORMAT, RouteCertificate};
use crate::env::Scene;
use crate::env::layout::WALL_HALF_SIZE;
use crate::graph::{LatentGraph, PrunePolicy};

/// Relative tolerance for recomputed floating-point quantities: the checker redoes the same
/// arithmetic (a log, a hypot, sums of at most a few hundred terms), so honest values agree to a
/// few ulps; 1e-9 leaves room for summation order and nothing else.
const RTOL: f64 = 1e-9;

/// The checker's verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// Whether every claim holds.
    pub valid: bool,
    /// The first claim that failed: `format`, `hashes`, `node_safety`, `edges` or `optimality`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failed_claim: Option<String>,
    /// What failed, in words.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

impl Verdict {
    pub(crate) fn fail(claim: &str, detail: String) -> Self {
        Self {
            valid: false,
            failed_claim: Some(claim.into()),
            detail: Some(detail),
        }
    }
}

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= RTOL * (1.0 + a.abs().max(b.abs()))
}

fn hex_sha256(bytes: &[u8]) -> String {
    let mut h = Sha256::new();
    h.update((bytes.len() as u64).to_le_bytes());
    h.update(bytes);
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// The checker's own view of the safe graph.
struct View {
    margin: Vec<f64>,
    safe: Vec<bool>,
    /// `(from, to) → (weight, kept)` recomputed from counts and prototypes.
    edges: BTreeMap<(u32, u32), (f64, f64, bool)>,
}

fn view(cert: &RouteCertificate, graph: &LatentGraph, scene: &Scene) -> View {
    let annotation = graph.annotations.get(&scene.name);
    let inf = |m: Option<f64>| m.unwrap_or(f64::INFINITY);
    let margin: Vec<f64> = graph
        .nodes
        .iter()
        .enumerate()
        .map(|(i, n)| match (n.count, cert.prune.policy, annotation) {
            (0, _, _) => f64::NEG_INFINITY,
            (_, PrunePolicy::Members, Some(a)) => inf(a.node_worst_member_margin[i]),
            (_, PrunePolicy::Members, None) if !scene.unsafe_sets.is_empty() => f64::NEG_INFINITY,
            _ => scene.margin([n.prototype[0], n.prototype[1]]),
        })
        .collect();
    // The optional wall rule, with the checker's own clamp-to-box distance at the same sample
    // points as the pruning (`line_points`).
    let walls = super::plan::wall_centres(scene);
    let line_clear = |a: [f64; 4], b: [f64; 4]| {
        cert.prune.wall_clearance.is_none_or(|c| {
            crate::graph::prune::line_points([a[0], a[1]], [b[0], b[1]]).all(|p| {
                walls
                    .iter()
                    .all(|&w| super::plan::box_distance(p, w, WALL_HALF_SIZE) >= c)
            })
        })
    };
    let safe: Vec<bool> = margin
        .iter()
        .zip(&graph.nodes)
        .map(|(&m, n)| m >= cert.prune.threshold && line_clear(n.prototype, n.prototype))
        .collect();
    let mut out_total: BTreeMap<u32, u64> = BTreeMap::new();
    for e in &graph.edges {
        *out_total.entry(e.from).or_default() += e.count;
    }
    let c = graph.config;
    let edges = graph
        .edges
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let prob = e.count as f64 / out_total[&e.from] as f64;
            let (a, b) = (
                graph.nodes[e.from as usize].prototype,
                graph.nodes[e.to as usize].prototype,
            );
            let dx = a[0] - b[0];
            let dy = a[1] - b[1];
            let weight = c.lambda_dist * (dx * dx + dy * dy).sqrt() - c.lambda_prob * prob.ln();
            let support_ok = !cert.prune.prune_edges
                || scene.unsafe_sets.is_empty()
                || annotation
                    .is_some_and(|a| inf(a.edge_worst_support_margin[i]) >= cert.prune.threshold);
            // The optional reach rule, on the same prototype distance as the weight.
            let reach_ok = cert
                .prune
                .max_prototype_gap
                .is_none_or(|g| (dx * dx + dy * dy).sqrt() <= g);
            let kept = e.count >= 1
                && safe[e.from as usize]
                && safe[e.to as usize]
                && support_ok
                && reach_ok
                && line_clear(a, b);
            ((e.from, e.to), (prob, weight, kept))
        })
        .collect();
    View {
        margin,
        safe,
        edges,
    }
}

/// Checks a route certificate against the graph and scene it names.
pub fn check_route(cert: &RouteCertificate, graph: &LatentGraph, scene: &Scene) -> Verdict {
    if cert.format != ROUTE_CERTIFICATE_FORMAT {
        return Verdict::fail(
            "format",
            format!(
                "format {:?} is not {ROUTE_CERTIFICATE_FORMAT:?}",
                cert.format
            ),
        );
    }
    if let Some(v) = check_hashes(cert, graph, scene) {
        return v;
    }
    if cert.route.is_empty()
        || cert.nodes.len() != cert.route.len()
        || cert.edges.len() + 1 != cert.route.len()
    {
        return Verdict::fail(
            "format",
            format!(
                "route of {} nodes with {} node and {} edge records",
                cert.route.len(),
                cert.nodes.len(),
                cert.edges.len()
            ),
        );
    }
    let v = view(cert, graph, scene);
    check_nodes(cert, graph, &v)
        .or_else(|| check_edges(cert, &v))
        .or_else(|| check_optimality(cert, &v))
        .unwrap_or(Verdict {
            valid: true,
            failed_claim: None,
            detail: None,
        })
}

fn check_hashes(cert: &RouteCertificate, graph: &LatentGraph, scene: &Scene) -> Option<Verdict> {
    let scene_json = serde_json::to_vec(scene).expect("scenes serialise");
    let scene_hash = hex_sha256(&scene_json);
    if scene.name != cert.scene || scene_hash != cert.scene_hash {
        return Some(Verdict::fail(
            "hashes",
            format!(
                "scene {:?} has hash {scene_hash}, the certificate names {:?} with {}",
                scene.name, cert.scene, cert.scene_hash
            ),
        ));
    }
    if graph.content_hash != cert.graph_hash {
        return Some(Verdict::fail(
            "hashes",
            format!(
                "graph hash {} differs from the certificate's {}",
                graph.content_hash, cert.graph_hash
            ),
        ));
    }
    if graph.dataset_hash != cert.dataset_hash {
        return Some(Verdict::fail(
            "hashes",
            format!(
                "the graph's dataset {} differs from the certificate's {}",
                graph.dataset_hash, cert.dataset_hash
            ),
        ));
    }
    None
}

fn check_nodes(cert: &RouteCertificate, graph: &LatentGraph, v: &View) -> Option<Verdict> {
    for (k, (&code, node)) in cert.route.iter().zip(&cert.nodes).enumerate() {
        let fail = |d: String| {
            Some(Verdict::fail(
                "node_safety",
                format!("route node {k} (code {code}): {d}"),
            ))
        };
        let Some(g) = graph.nodes.get(code as usize) else {
            return fail(format!("no such code in a codebook of {}", graph.num_codes));
        };
        if node.code != code {
            return fail(format!("the node record names code {}", node.code));
        }
        if g.count == 0 {
            return fail("the code has no member states, so it is not a graph node".into());
        }
        if node.prototype != g.prototype {
            return fail(format!(
                "stated prototype {:?} is not the graph's {:?}",
                node.prototype, g.prototype
            ));
        }
        let m = v.margin[code as usize];
        if !v.safe[code as usize] {
            return fail(format!(
                "margin {m:.4} is below the threshold {} under the {:?} policy, or its prototype \
                 is closer to a wall than the stated clearance {:?}: the node is pruned",
                cert.prune.threshold, cert.prune.policy, cert.prune.wall_clearance
            ));
        }
        if !(close(node.margin, m) || node.margin == m) {
            return fail(format!(
                "stated margin {} differs from the recomputed {m}",
                node.margin
            ));
        }
    }
    None
}

fn check_edges(cert: &RouteCertificate, v: &View) -> Option<Verdict> {
    let mut total = 0.0;
    for (k, (pair, e)) in cert.route.windows(2).zip(&cert.edges).enumerate() {
        let fail = |d: String| {
            Some(Verdict::fail(
                "edges",
                format!("route edge {k} ({} → {}): {d}", pair[0], pair[1]),
            ))
        };
        if (e.from, e.to) != (pair[0], pair[1]) {
            return fail(format!("the edge record names {} → {}", e.from, e.to));
        }
        let Some(&(prob, weight, kept)) = v.edges.get(&(pair[0], pair[1])) else {
            return fail("the graph has no such edge (no supporting pair in the data)".into());
        };
        if e.count < 1 {
            return fail("stated count is 0".into());
        }
        if !close(e.prob, prob) {
            return fail(format!(
                "stated probability {} differs from the recomputed {prob}",
                e.prob
            ));
        }
        if !close(e.weight, weight) {
            return fail(format!(
                "stated weight {} differs from the recomputed {weight}",
                e.weight
            ));
        }
        if !kept {
            return fail(
                "the edge is pruned: an end node is unsafe, a supporting window leaves the safe \
                 set, its prototypes lie beyond the stated maximum gap, or the line between them \
                 comes closer to a wall than the stated clearance"
                    .into(),
            );
        }
        total += weight;
    }
    if !close(total, cert.cost) {
        return Some(Verdict::fail(
            "edges",
            format!(
                "stated cost {} differs from the sum of edge weights {total}",
                cert.cost
            ),
        ));
    }
    None
}

fn check_optimality(cert: &RouteCertificate, v: &View) -> Option<Verdict> {
    let fail = |d: String| Some(Verdict::fail("optimality", d));
    let labels: BTreeMap<u32, f64> = cert.labels.iter().copied().collect();
    if labels.len() != cert.labels.len() {
        return fail("a node is labelled twice".into());
    }
    let start = cert.route[0];
    if labels.get(&start) != Some(&0.0) {
        return fail(format!("the start node {start} does not carry label 0"));
    }
    for (&n, &d) in &labels {
        if !v.safe.get(n as usize).copied().unwrap_or(false) {
            return fail(format!("labelled node {n} is not in the safe graph"));
        }
        if !(d.is_finite() && d >= 0.0) {
            return fail(format!(
                "node {n} has label {d}, not a finite non-negative number"
            ));
        }
    }
    let reached: BTreeSet<u32> = labels.keys().copied().collect();
    for (&(from, to), &(_, w, kept)) in &v.edges {
        if !kept {
            continue;
        }
        let Some(&du) = labels.get(&from) else {
            continue;
        };
        match labels.get(&to) {
            None => {
                return fail(format!(
                    "node {to} is reachable through safe edge {from} → {to} but has no label"
                ));
            }
            Some(&dv) if dv > du + w && !close(dv, du + w) => {
                return fail(format!(
                    "labels violate d({to}) ≤ d({from}) + W: {dv} > {du} + {w}"
                ));
            }
            _ => {}
        }
    }
    let goal = *cert.route.last().expect("non-empty");
    match labels.get(&goal) {
        Some(&d) if close(d, cert.cost) => {}
        other => {
            return fail(format!(
                "goal label {other:?} differs from the route cost {}",
                cert.cost
            ));
        }
    }
    for pair in cert.route.windows(2) {
        let (du, dv) = (labels.get(&pair[0]), labels.get(&pair[1]));
        let w = v.edges[&(pair[0], pair[1])].1;
        match (du, dv) {
            (Some(&a), Some(&b)) if close(b, a + w) => {}
            _ => {
                return fail(format!(
                    "labels are not tight along route edge {} → {}: {dv:?} vs {du:?} + {w}",
                    pair[0], pair[1]
                ));
            }
        }
    }
    debug_assert!(reached.contains(&goal));
    None
}
