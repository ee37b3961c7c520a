//! The safe latent graph as a [`petgraph`] directed graph, and its Graphviz export.
//!
//! Routing keeps its own Dijkstra and Yen ([`super::route`]): their tie-breaking fixes the routes
//! and the certificates stored with them, and petgraph's `dijkstra` returns distances without
//! predecessors. The petgraph view serves what petgraph is good at: a standard graph type a user
//! can hand to petgraph's algorithms (the routing tests use its `bellman_ford` and `astar` as the
//! independent oracle of ours), and the DOT export (`g2sd graph export --dot`), with every node
//! placed at its decoded prototype and the pruned nodes marked.

use std::fmt::Write as _;

use petgraph::dot::{Config, Dot};
use petgraph::graph::{DiGraph, NodeIndex};

use super::SafeGraph;

/// A node of the view: one used code of the latent graph.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeView {
    /// The VQ-VAE code.
    pub code: u32,
    /// The decoded prototype's `(x, y)`.
    pub position: [f64; 2],
    /// Dataset states encoded to this code.
    pub members: u64,
    /// Whether pruning kept the node.
    pub safe: bool,
    /// The margin the pruning policy used (`+∞` with no unsafe set).
    pub margin: f64,
}

/// An edge of the view: one transition of the latent graph.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeView {
    /// `W(from, to)`, the routing cost.
    pub weight: f64,
    /// `P(to | from)`.
    pub prob: f64,
    /// Supporting pairs in the dataset.
    pub count: u64,
    /// Whether pruning kept the edge.
    pub kept: bool,
}

/// Which edges a view holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EdgeSelection {
    /// Only the edges of the safe graph (what routing searches).
    Kept,
    /// Every edge between used codes, the pruned ones with `kept = false`.
    All,
}

/// The view and, per code, its node index (`None` for codes no state encodes to).
pub struct GraphView {
    /// The directed graph.
    pub graph: DiGraph<NodeView, EdgeView>,
    /// Per code, its node in [`GraphView::graph`].
    pub index: Vec<Option<NodeIndex>>,
}

impl GraphView {
    /// The node of `code`, if it is used.
    pub fn node(&self, code: u32) -> Option<NodeIndex> {
        self.index.get(code as usize).copied().flatten()
    }
}

impl SafeGraph<'_> {
    /// The safe graph as a petgraph [`DiGraph`]: every used code as a node (pruned ones marked),
    /// and the selected edges with their routing weights. With [`EdgeSelection::Kept`], the edges
    /// out of each node are exactly [`SafeGraph::adjacency`]'s, in its order.
    pub fn view(&self, edges: EdgeSelection) -> GraphView {
        let mut graph = DiGraph::new();
        let mut index = vec![None; self.graph.num_codes];
        for n in self.graph.nodes.iter().filter(|n| n.count > 0) {
            let code = n.code as usize;
            index[code] = Some(graph.add_node(NodeView {
                code: n.code,
                position: [n.prototype[0], n.prototype[1]],
                members: n.count,
                safe: self.node_safe[code],
                margin: self.node_margin[code],
            }));
        }
        for (e, &kept) in self.graph.edges.iter().zip(&self.edge_kept) {
            if !kept && edges == EdgeSelection::Kept {
                continue;
            }
            let (Some(a), Some(b)) = (index[e.from as usize], index[e.to as usize]) else {
                continue;
            };
            graph.add_edge(
                a,
                b,
                EdgeView {
                    weight: e.weight,
                    prob: e.prob,
                    count: e.count,
                    kept,
                },
            );
        }
        GraphView { graph, index }
    }

    /// The safe graph in Graphviz's DOT language, for `neato -n` (positions are pinned): each
    /// node at its prototype (72 points per maze unit; qpos y to the right and qpos x downwards, as in
    /// the maze pictures), kept nodes filled,
    /// pruned ones as red crosses, kept edges solid with their weight as tooltip and, with
    /// [`EdgeSelection::All`], pruned edges dashed and grey. Self-loops are left out.
    pub fn to_dot(&self, edges: EdgeSelection) -> String {
        let mut view = self.view(edges);
        view.graph.retain_edges(|g, e| {
            let (a, b) = g.edge_endpoints(e).expect("an edge of the view");
            a != b
        });
        let node_attributes = |_, (_, n): (NodeIndex, &NodeView)| {
            let margin = if n.margin.is_finite() {
                format!("{:.3}", n.margin)
            } else {
                "none".to_string()
            };
            let style = if n.safe {
                ""
            } else {
                ", shape=x, color=\"#d62728\", style=solid"
            };
            format!(
                "pos=\"{:.2},{:.2}!\", tooltip=\"code {}, {} members, margin {margin}\"{style}",
                n.position[1] * 72.0,
                -n.position[0] * 72.0,
                n.code,
                n.members,
            )
        };
        let edge_attributes = |_, e: petgraph::graph::EdgeReference<'_, EdgeView>| {
            let w = e.weight();
            let style = if w.kept {
                ""
            } else {
                ", style=dashed, color=\"#bbbbbb\""
            };
            format!(
                "tooltip=\"W = {:.4}, P = {:.4}, {} pairs\"{style}",
                w.weight, w.prob, w.count
            )
        };
        let body = Dot::with_attr_getters(
            &view.graph,
            &[
                Config::NodeNoLabel,
                Config::EdgeNoLabel,
                Config::GraphContentOnly,
            ],
            &edge_attributes,
            &node_attributes,
        );
        let mut out = String::new();
        let _ = writeln!(
            out,
            "digraph safe_graph {{\n    graph [label=\"graph {} on scene {}: {} of {} used nodes \
             and {} edges kept\", labelloc=t, outputorder=edgesfirst];\n    node [shape=circle, \
             width=0.08, fixedsize=true, label=\"\", style=filled, fillcolor=\"#1f77b4\", \
             color=\"#1f77b4\"];\n    edge [arrowsize=0.3, penwidth=0.6, color=\"#555555\"];",
            self.graph
                .content_hash
                .get(..12)
                .unwrap_or(&self.graph.content_hash),
            self.scene.name,
            self.safe_nodes(),
            view.graph.node_count(),
            self.kept_edges(),
        );
        let _ = write!(out, "{body:?}");
        out.push_str("}\n");
        out
    }
}
