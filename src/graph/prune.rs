//! Safety pruning: the safe subgraph `G_safe ⊆ G_total` for a scene.
//!
//! A node is unsafe when its safety margin is below the threshold (default 0), where the node's
//! margin depends on the policy:
//! - [`PrunePolicy::Prototype`], the paper's rule: the margin of the decoded prototype `D(z)`;
//! - [`PrunePolicy::Members`]: the worst margin over every dataset state assigned to the code.
//!
//! Unused codes (no members) are never in the safe graph. Beyond the paper, **edge pruning** (on by
//! default, `prune_edges`) also drops an edge when any dataset window supporting it leaves the
//! safe set, so a route cannot jump across an unsafe region between two safe nodes. Optionally
//! (`max_prototype_gap`), an edge whose prototypes lie farther apart than a bridge can travel is
//! dropped as well. Also optionally (`wall_clearance`), the map decides: a node whose prototype
//! lies closer to a wall than the clearance is dropped (the ball cannot be there), and so is an
//! edge whose prototypes' straight line does ([`line_clearance`]), so that a bridge is never
//! pinned inside a wall or asked to cut a corner between two prototypes.

use serde::{Deserialize, Serialize};

use super::{GraphError, LatentGraph, SceneAnnotation};
use crate::env::{Layout, Scene};

/// Which states decide whether a node is safe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PrunePolicy {
    /// The node's decoded prototype (the paper).
    #[default]
    Prototype,
    /// Every member state of the node.
    Members,
}

impl PrunePolicy {
    /// `prototype` or `members`.
    ///
    /// # Errors
    /// A message naming the two.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "prototype" => Ok(Self::Prototype),
            "members" => Ok(Self::Members),
            other => Err(format!(
                "unknown pruning policy {other:?}; use prototype or members"
            )),
        }
    }
}

/// Pruning settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PruneConfig {
    /// Node rule.
    pub policy: PrunePolicy,
    /// Also drop edges whose supporting windows leave the safe set.
    pub prune_edges: bool,
    /// Minimum margin a node (and, with edge pruning, a supporting window) must keep.
    pub threshold: f64,
    /// Beyond the paper: also drop an edge whose end nodes' prototypes lie farther apart than
    /// this (world units), so that a route grounded on prototypes never asks a bridge for more
    /// than it can travel (a 32-step segment reaches about 1.67). `None`: no such rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_prototype_gap: Option<f64>,
    /// Beyond the paper: drop nodes whose prototype position, and edges whose prototypes'
    /// straight line ([`line_clearance`]), come closer than this to a wall (world units; the
    /// ball's radius is 0.1). `None`: walls are not consulted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_clearance: Option<f64>,
}

/// Largest spacing of the points at which [`line_clearance`] samples a line.
pub const SIGHT_STEP: f64 = 0.02;

/// The points at which a line from `a` to `b` is checked against the walls: `a + (b − a)·i/n`
/// for `i = 0, …, n`, with `n = max(1, ⌈‖b − a‖ / SIGHT_STEP⌉)`. The wall distance is
/// 1-Lipschitz, so the line's true clearance is at least the sampled one minus `SIGHT_STEP / 2`.
pub fn line_points(a: [f64; 2], b: [f64; 2]) -> impl Iterator<Item = [f64; 2]> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let n = ((dx.hypot(dy) / SIGHT_STEP).ceil() as usize).max(1);
    (0..=n).map(move |i| {
        let t = i as f64 / n as f64;
        [a[0] + dx * t, a[1] + dy * t]
    })
}

/// The smallest signed wall distance over [`line_points`] of `a → b`.
pub fn line_clearance(layout: &Layout, a: [f64; 2], b: [f64; 2]) -> f64 {
    line_points(a, b)
        .map(|p| layout.wall_distance(p))
        .fold(f64::INFINITY, f64::min)
}

impl PruneConfig {
    /// Whether `a` and `b` see each other under the wall rule: always without it, and with it
    /// when the straight line between them keeps the clearance ([`line_clearance`]). A point
    /// "sees itself" when it keeps the clearance.
    pub fn sees(&self, layout: &Layout, a: [f64; 2], b: [f64; 2]) -> bool {
        self.wall_clearance
            .is_none_or(|c| line_clearance(layout, a, b) >= c)
    }
}

impl Default for PruneConfig {
    fn default() -> Self {
        Self {
            policy: PrunePolicy::Prototype,
            prune_edges: true,
            threshold: 0.0,
            max_prototype_gap: None,
            wall_clearance: None,
        }
    }
}

/// The safe subgraph of a latent graph for one scene.
#[derive(Debug, Clone)]
pub struct SafeGraph<'g> {
    /// The full graph.
    pub graph: &'g LatentGraph,
    /// The scene.
    pub scene: Scene,
    /// Pruning settings.
    pub config: PruneConfig,
    /// Per code: the margin the policy uses (`+∞` with no unsafe set, `−∞` for unused codes).
    pub node_margin: Vec<f64>,
    /// Per code: whether it is in the safe graph.
    pub node_safe: Vec<bool>,
    /// Per edge: whether it is in the safe graph.
    pub edge_kept: Vec<bool>,
    /// Per code: `(to, weight)` of the kept outgoing edges.
    pub adjacency: Vec<Vec<(usize, f64)>>,
}

impl<'g> SafeGraph<'g> {
    /// Prunes `graph` for `scene`.
    ///
    /// # Errors
    /// [`GraphError::SceneNotAnnotated`] when the policy or edge pruning needs dataset statistics
    /// the graph does not hold for this scene; [`GraphError::Mismatch`] when the annotated scene
    /// differs from `scene`.
    pub fn new(
        graph: &'g LatentGraph,
        scene: &Scene,
        config: PruneConfig,
    ) -> Result<Self, GraphError> {
        let needs_annotation = config.policy == PrunePolicy::Members || config.prune_edges;
        let annotation: Option<&SceneAnnotation> = graph.annotations.get(&scene.name);
        if let Some(a) = annotation {
            if a.scene != *scene {
                return Err(GraphError::Mismatch(format!(
                    "the graph's statistics for scene {:?} were computed for a different scene definition; re-annotate it",
                    scene.name
                )));
            }
        } else if needs_annotation && !scene.unsafe_sets.is_empty() {
            return Err(GraphError::SceneNotAnnotated(scene.name.clone()));
        }
        let value = |m: Option<f64>| m.unwrap_or(f64::INFINITY);
        let node_margin: Vec<f64> = graph
            .nodes
            .iter()
            .enumerate()
            .map(|(i, n)| {
                if n.count == 0 {
                    return f64::NEG_INFINITY;
                }
                match (config.policy, annotation) {
                    (PrunePolicy::Members, Some(a)) => value(a.node_worst_member_margin[i]),
                    _ => scene.margin([n.prototype[0], n.prototype[1]]),
                }
            })
            .collect();
        if let Some(c) = config.wall_clearance {
            if !(c.is_finite() && c > 0.0) {
                return Err(GraphError::Mismatch(format!(
                    "the wall clearance must be a positive distance (the ball's radius is 0.1), \
                     not {c}"
                )));
            }
        }
        let layout = scene.layout();
        let clear = |a: [f64; 2], b: [f64; 2]| config.sees(&layout, a, b);
        let pos = |code: u32| {
            let p = graph.nodes[code as usize].prototype;
            [p[0], p[1]]
        };
        let node_safe: Vec<bool> = node_margin
            .iter()
            .zip(&graph.nodes)
            .map(|(&m, n)| m >= config.threshold && clear(pos(n.code), pos(n.code)))
            .collect();
        let edge_kept: Vec<bool> = graph
            .edges
            .iter()
            .enumerate()
            .map(|(i, e)| {
                let ends = node_safe[e.from as usize] && node_safe[e.to as usize];
                let support = !config.prune_edges
                    || annotation
                        .is_none_or(|a| value(a.edge_worst_support_margin[i]) >= config.threshold);
                let reach = config.max_prototype_gap.is_none_or(|g| {
                    let (a, b) = (
                        graph.nodes[e.from as usize].prototype,
                        graph.nodes[e.to as usize].prototype,
                    );
                    (a[0] - b[0]).hypot(a[1] - b[1]) <= g
                });
                ends && support && reach && clear(pos(e.from), pos(e.to))
            })
            .collect();
        let mut adjacency = vec![Vec::new(); graph.num_codes];
        for (e, &kept) in graph.edges.iter().zip(&edge_kept) {
            if kept {
                adjacency[e.from as usize].push((e.to as usize, e.weight));
            }
        }
        Ok(Self {
            graph,
            scene: scene.clone(),
            config,
            node_margin,
            node_safe,
            edge_kept,
            adjacency,
        })
    }

    /// Nodes in the safe graph.
    pub fn safe_nodes(&self) -> usize {
        self.node_safe.iter().filter(|&&s| s).count()
    }

    /// Edges in the safe graph.
    pub fn kept_edges(&self) -> usize {
        self.edge_kept.iter().filter(|&&k| k).count()
    }

    /// The `(x, y)` of every used code's prototype, with whether pruning kept the node: what
    /// pictures of the safe graph draw.
    pub fn node_positions(&self) -> Vec<([f64; 2], bool)> {
        self.graph
            .nodes
            .iter()
            .filter(|n| n.count > 0)
            .map(|n| {
                (
                    [n.prototype[0], n.prototype[1]],
                    self.node_safe[n.code as usize],
                )
            })
            .collect()
    }

    /// The kept edges other than self-loops as pairs of prototype positions, the most supported
    /// first.
    pub fn kept_edge_positions(&self) -> Vec<[[f64; 2]; 2]> {
        let mut kept: Vec<&super::Edge> = self
            .graph
            .edges
            .iter()
            .zip(&self.edge_kept)
            .filter(|(e, k)| **k && e.from != e.to)
            .map(|(e, _)| e)
            .collect();
        kept.sort_by_key(|e| std::cmp::Reverse(e.count));
        let pos = |code: u32| {
            let p = self.graph.nodes[code as usize].prototype;
            [p[0], p[1]]
        };
        kept.into_iter().map(|e| [pos(e.from), pos(e.to)]).collect()
    }
}
