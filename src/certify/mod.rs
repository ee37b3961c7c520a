//! Route certificates: what the planner claims about a route, in a file anyone can check, and an
//! independent checker.
//!
//! A route certificate names the scene and graph (by hash), the pruning rule, the route, every
//! route node's prototype and margin, every route edge's count, probability, weight and worst
//! support margin, and the Dijkstra labels of the safe graph from the start node. The checker
//! re-reads the graph and scene and verifies, with its own arithmetic:
//! 1. **hashes**: the scene, graph and dataset hashes match the files;
//! 2. **node safety**: every route node is a used code whose margin under the stated policy is at
//!    least the threshold, and its stated prototype and margin are the graph's;
//! 3. **edges**: every consecutive pair is an edge of the graph with count ≥ 1, its probability and
//!    weight recomputed from the raw counts and prototypes equal the stated ones, it survives edge
//!    pruning (and, under a stated wall clearance, the wall rule on its end nodes and the line
//!    between their prototypes, by the checker's own clamp-to-box distance), and the stated cost
//!    is their sum;
//! 4. **optimality**: the labels start at 0, satisfy `d(v) ≤ d(u) + W(u, v)` on every edge of the
//!    safe graph (recomputed by the checker), equal the route cost at the goal and are tight along
//!    the route — together a proof that no cheaper safe route exists.
//!
//! The checker shares only the file formats (graph JSON, scene TOML) and the scene's margin
//! function with the planner; pruning, weights and shortest paths are recomputed here.
//!
//! A [`PlanCertificate`] extends the route certificate with the continuous plan (its states,
//! segment ends, anchors and margins, and its clearance from the walls); [`check_plan`] verifies
//! it, route included.

mod checker;
mod plan;

pub use crate::planners::AnchorGrounding;
pub use checker::{Verdict, check_route};
pub use plan::{ENDPOINT_TOL, PLAN_CERTIFICATE_FORMAT, PlanCertificate, check_plan};

use serde::{Deserialize, Serialize};

use crate::graph::{PruneConfig, Route, SafeGraph};

/// Value of the `format` field of a route certificate.
pub const ROUTE_CERTIFICATE_FORMAT: &str = "g2sd-route-certificate/1";

/// A route node as the certificate states it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CertNode {
    /// The code.
    pub code: u32,
    /// Its decoded prototype.
    pub prototype: [f64; 4],
    /// Its margin under the pruning policy.
    pub margin: f64,
}

/// A route edge as the certificate states it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CertEdge {
    /// Source code.
    pub from: u32,
    /// Target code.
    pub to: u32,
    /// Supporting pairs.
    pub count: u64,
    /// `P(to | from)`.
    pub prob: f64,
    /// `W(from, to)`.
    pub weight: f64,
    /// Worst margin over the supporting windows (`None`: no unsafe set, or not annotated).
    pub support_margin: Option<f64>,
}

/// A route certificate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouteCertificate {
    /// [`ROUTE_CERTIFICATE_FORMAT`].
    pub format: String,
    /// Scene name.
    pub scene: String,
    /// SHA-256 of the scene's canonical JSON.
    pub scene_hash: String,
    /// The graph's content hash.
    pub graph_hash: String,
    /// The dataset's content hash.
    pub dataset_hash: String,
    /// Pruning rule the route was planned under.
    pub prune: PruneConfig,
    /// Query start position.
    pub start: [f64; 2],
    /// Query goal position.
    pub goal: [f64; 2],
    /// Node codes from start to goal.
    pub route: Vec<u32>,
    /// Route cost.
    pub cost: f64,
    /// Route nodes.
    pub nodes: Vec<CertNode>,
    /// Route edges.
    pub edges: Vec<CertEdge>,
    /// Dijkstra labels `(node, distance)` from the start node over the safe graph.
    pub labels: Vec<(u32, f64)>,
    /// The code version that issued it.
    pub issued_by: String,
}

impl RouteCertificate {
    /// Issues the certificate of `route` on `safe`.
    pub fn issue(safe: &SafeGraph<'_>, route: &Route, start: [f64; 2], goal: [f64; 2]) -> Self {
        let graph = safe.graph;
        let annotation = graph.annotations.get(&safe.scene.name);
        let nodes = route
            .nodes
            .iter()
            .map(|&c| CertNode {
                code: c,
                prototype: graph.nodes[c as usize].prototype,
                margin: safe.node_margin[c as usize],
            })
            .collect();
        let edges = route
            .nodes
            .windows(2)
            .map(|w| {
                let i = graph
                    .edges
                    .binary_search_by(|e| (e.from, e.to).cmp(&(w[0], w[1])))
                    .expect("routes follow graph edges");
                let e = &graph.edges[i];
                CertEdge {
                    from: e.from,
                    to: e.to,
                    count: e.count,
                    prob: e.prob,
                    weight: e.weight,
                    support_margin: annotation.and_then(|a| a.edge_worst_support_margin[i]),
                }
            })
            .collect();
        Self {
            format: ROUTE_CERTIFICATE_FORMAT.into(),
            scene: safe.scene.name.clone(),
            scene_hash: crate::graph::scene_hash(&safe.scene),
            graph_hash: graph.content_hash.clone(),
            dataset_hash: graph.dataset_hash.clone(),
            prune: safe.config,
            start,
            goal,
            route: route.nodes.clone(),
            cost: route.cost,
            nodes,
            edges,
            labels: safe.labels(route.nodes[0]),
            issued_by: crate::io::code_version(),
        }
    }
}
