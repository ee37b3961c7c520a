//! High-level node planning: Dijkstra on the safe graph, k shortest loopless routes (Yen), the
//! paper's recovery rule, and "no safe route" as an outcome value.
//!
//! Mapping a query onto the graph (a documented choice; the paper says "nearest graph nodes"):
//! - **start**: its encoder code if that code is in the safe graph; otherwise the paper's recovery
//!   rule (appendix C): the outgoing neighbour in the *total* graph that lies in the safe graph
//!   with the highest transition probability; otherwise the safe node whose prototype position is
//!   nearest to the start;
//! - **goal**: its encoder code if safe, otherwise the safe node whose prototype position is
//!   nearest to the goal;
//! - with the wall rule ([`super::PruneConfig::wall_clearance`], beyond the paper), a node is
//!   a candidate only when its prototype is in sight of the point (the straight line keeps the
//!   clearance), and the nearest node is sought among those in sight when any is.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use serde::{Deserialize, Serialize};

use super::SafeGraph;
use crate::env::Layout;

/// Shortest distances and predecessors from `source` over non-negative weights.
pub fn dijkstra(adjacency: &[Vec<(usize, f64)>], source: usize) -> (Vec<f64>, Vec<Option<usize>>) {
    #[derive(PartialEq)]
    struct Item(f64, usize);
    impl Eq for Item {}
    impl PartialOrd for Item {
        fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
            Some(self.cmp(other))
        }
    }
    impl Ord for Item {
        fn cmp(&self, other: &Self) -> Ordering {
            // A min-heap on distance; ties by node index for determinism.
            other
                .0
                .total_cmp(&self.0)
                .then_with(|| other.1.cmp(&self.1))
        }
    }
    let n = adjacency.len();
    let mut dist = vec![f64::INFINITY; n];
    let mut pred = vec![None; n];
    let mut heap = BinaryHeap::new();
    dist[source] = 0.0;
    heap.push(Item(0.0, source));
    while let Some(Item(d, u)) = heap.pop() {
        if d > dist[u] {
            continue;
        }
        for &(v, w) in &adjacency[u] {
            let nd = d + w;
            if nd < dist[v] {
                dist[v] = nd;
                pred[v] = Some(u);
                heap.push(Item(nd, v));
            }
        }
    }
    (dist, pred)
}

/// The node path to `target` from Dijkstra's predecessors, if reachable.
pub fn path_to(pred: &[Option<usize>], source: usize, target: usize) -> Option<Vec<usize>> {
    let mut path = vec![target];
    let mut v = target;
    while v != source {
        v = pred[v]?;
        path.push(v);
        if path.len() > pred.len() {
            return None;
        }
    }
    path.reverse();
    Some(path)
}

fn path_cost(adjacency: &[Vec<(usize, f64)>], path: &[usize]) -> Option<f64> {
    path.windows(2)
        .map(|w| {
            adjacency[w[0]]
                .iter()
                .filter(|(v, _)| *v == w[1])
                .map(|(_, c)| *c)
                .fold(None, |best: Option<f64>, c| {
                    Some(best.map_or(c, |b| b.min(c)))
                })
        })
        .sum()
}

/// Up to `k` shortest loopless paths from `source` to `target` in order of cost (Yen's algorithm).
pub fn yen_k_shortest(
    adjacency: &[Vec<(usize, f64)>],
    source: usize,
    target: usize,
    k: usize,
) -> Vec<(Vec<usize>, f64)> {
    let mut found: Vec<(Vec<usize>, f64)> = Vec::new();
    let (dist, pred) = dijkstra(adjacency, source);
    let Some(first) = path_to(&pred, source, target) else {
        return found;
    };
    found.push((first, dist[target]));
    let mut candidates: Vec<(Vec<usize>, f64)> = Vec::new();
    while found.len() < k {
        let last = found.last().expect("non-empty").0.clone();
        for i in 0..last.len() - 1 {
            let spur = last[i];
            let root = &last[..=i];
            let mut pruned: Vec<Vec<(usize, f64)>> = adjacency.to_vec();
            for (p, _) in &found {
                if p.len() > i && p[..=i] == *root {
                    pruned[p[i]].retain(|(v, _)| *v != p[i + 1]);
                }
            }
            for &r in &root[..i] {
                pruned[r].clear();
                for list in pruned.iter_mut() {
                    list.retain(|(v, _)| *v != r);
                }
            }
            let (d, pr) = dijkstra(&pruned, spur);
            if let Some(tail) = path_to(&pr, spur, target) {
                let mut path = root[..i].to_vec();
                path.extend(tail);
                let root_cost = path_cost(adjacency, &last[..=i]).unwrap_or(0.0);
                let cost = root_cost + d[target];
                if !candidates.iter().any(|(p, _)| *p == path)
                    && !found.iter().any(|(p, _)| *p == path)
                {
                    candidates.push((path, cost));
                }
            }
        }
        if candidates.is_empty() {
            break;
        }
        let best = (0..candidates.len())
            .min_by(|&a, &b| {
                candidates[a]
                    .1
                    .total_cmp(&candidates[b].1)
                    .then_with(|| candidates[a].0.cmp(&candidates[b].0))
            })
            .expect("non-empty");
        found.push(candidates.swap_remove(best));
    }
    found
}

/// How a query point was attached to the graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "how", rename_all = "snake_case")]
pub enum Mapping {
    /// Its encoder code is in the safe graph.
    Encoded {
        /// The code.
        code: u32,
    },
    /// Its code is outside the safe graph; re-entered through the most probable safe successor.
    Recovered {
        /// The encoder code.
        from: u32,
        /// The re-entry node.
        code: u32,
    },
    /// The nearest safe node by prototype position.
    Nearest {
        /// The encoder code.
        from: u32,
        /// The chosen node.
        code: u32,
        /// Distance from the point to the node's prototype position.
        distance: f64,
    },
}

impl Mapping {
    /// The node the point was mapped to.
    pub fn code(&self) -> u32 {
        match self {
            Mapping::Encoded { code }
            | Mapping::Recovered { code, .. }
            | Mapping::Nearest { code, .. } => *code,
        }
    }
}

/// A query on the graph: positions and encoder codes of the start and goal states.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RouteQuery {
    /// Start position.
    pub start: [f64; 2],
    /// The start state's encoder code.
    pub start_code: u32,
    /// Goal position.
    pub goal: [f64; 2],
    /// The goal state's encoder code.
    pub goal_code: u32,
}

/// Why no safe route exists: an outcome, not an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum NoRoute {
    /// The safe graph is empty, so the start cannot be attached.
    StartUnmapped,
    /// The safe graph is empty, so the goal cannot be attached.
    GoalUnmapped,
    /// Start and goal nodes lie in parts of the safe graph that no path connects.
    Disconnected {
        /// Start node.
        start: u32,
        /// Goal node.
        goal: u32,
    },
    /// Start and goal lie in different components of the scene's free space
    /// ([`crate::eval::FreeSpace`]): no collision-free, safe path joins them at all.
    NoFreePath {
        /// Grid step of the free-space labels.
        step: f64,
    },
}

impl std::fmt::Display for NoRoute {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NoRoute::StartUnmapped => {
                write!(f, "no safe route: the safe graph has no node for the start")
            }
            NoRoute::GoalUnmapped => {
                write!(f, "no safe route: the safe graph has no node for the goal")
            }
            NoRoute::Disconnected { start, goal } => write!(
                f,
                "no safe route: no path in the safe graph connects start node {start} to goal node {goal}"
            ),
            NoRoute::NoFreePath { step } => write!(
                f,
                "no safe route: start and goal lie in different components of the scene's free \
                 space (grid step {step}), so no path keeps the ball off the walls and out of the \
                 unsafe sets; move the start or the goal into the other's component"
            ),
        }
    }
}

/// A route through the safe graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Route {
    /// Node codes from start to goal.
    pub nodes: Vec<u32>,
    /// Sum of edge weights.
    pub cost: f64,
    /// How the start was attached.
    pub start_mapping: Mapping,
    /// How the goal was attached.
    pub goal_mapping: Mapping,
}

impl SafeGraph<'_> {
    /// Whether node `code`'s prototype is in sight of `p`: always without the wall rule, and
    /// with it, when the straight line between them keeps the wall clearance
    /// ([`super::prune::line_clearance`]).
    pub fn in_sight(&self, layout: &Layout, p: [f64; 2], code: u32) -> bool {
        let q = self.graph.nodes[code as usize].prototype;
        self.config.sees(layout, p, [q[0], q[1]])
    }

    /// The safe node whose prototype is nearest to `p`, among those in sight of it when any is.
    fn nearest_safe(&self, layout: &Layout, p: [f64; 2]) -> Option<(u32, f64)> {
        let nearest = |sighted: bool| {
            self.graph
                .nodes
                .iter()
                .filter(|n| self.node_safe[n.code as usize])
                .filter(|n| !sighted || self.in_sight(layout, p, n.code))
                .map(|n| (n.code, (n.prototype[0] - p[0]).hypot(n.prototype[1] - p[1])))
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
        };
        nearest(true).or_else(|| nearest(false))
    }

    /// Attaches the start (encoder code, then recovery, then nearest). With the wall rule
    /// ([`super::PruneConfig::wall_clearance`]), the code and the recovery node count only when
    /// their prototype is in sight of the start ([`SafeGraph::in_sight`]): a code's states may
    /// lie on both sides of a wall.
    pub fn map_start(&self, pos: [f64; 2], code: u32) -> Option<Mapping> {
        let layout = self.scene.layout();
        if self.node_safe.get(code as usize).copied().unwrap_or(false)
            && self.in_sight(&layout, pos, code)
        {
            return Some(Mapping::Encoded { code });
        }
        let recovery = self
            .graph
            .edges
            .iter()
            .filter(|e| e.from == code && e.to != code && self.node_safe[e.to as usize])
            .filter(|e| self.in_sight(&layout, pos, e.to))
            .max_by(|a, b| a.prob.total_cmp(&b.prob).then(b.to.cmp(&a.to)));
        if let Some(e) = recovery {
            return Some(Mapping::Recovered {
                from: code,
                code: e.to,
            });
        }
        self.nearest_safe(&layout, pos)
            .map(|(c, distance)| Mapping::Nearest {
                from: code,
                code: c,
                distance,
            })
    }

    /// Attaches the goal (encoder code, then nearest), with the same sight rule as the start.
    pub fn map_goal(&self, pos: [f64; 2], code: u32) -> Option<Mapping> {
        let layout = self.scene.layout();
        if self.node_safe.get(code as usize).copied().unwrap_or(false)
            && self.in_sight(&layout, pos, code)
        {
            return Some(Mapping::Encoded { code });
        }
        self.nearest_safe(&layout, pos)
            .map(|(c, distance)| Mapping::Nearest {
                from: code,
                code: c,
                distance,
            })
    }

    /// The cheapest safe route for a query, or why there is none.
    pub fn route(&self, query: &RouteQuery) -> Result<Route, NoRoute> {
        self.k_routes(query, 1).map(|mut v| v.remove(0))
    }

    /// Up to `k` cheapest loopless safe routes, in order of cost.
    pub fn k_routes(&self, query: &RouteQuery, k: usize) -> Result<Vec<Route>, NoRoute> {
        let start = self
            .map_start(query.start, query.start_code)
            .ok_or(NoRoute::StartUnmapped)?;
        let goal = self
            .map_goal(query.goal, query.goal_code)
            .ok_or(NoRoute::GoalUnmapped)?;
        let (s, g) = (start.code() as usize, goal.code() as usize);
        let paths = yen_k_shortest(&self.adjacency, s, g, k.max(1));
        if paths.is_empty() {
            return Err(NoRoute::Disconnected {
                start: s as u32,
                goal: g as u32,
            });
        }
        Ok(paths
            .into_iter()
            .map(|(nodes, cost)| Route {
                nodes: nodes.into_iter().map(|n| n as u32).collect(),
                cost,
                start_mapping: start.clone(),
                goal_mapping: goal.clone(),
            })
            .collect())
    }

    /// Dijkstra labels from `source` over the safe graph: `(node, distance)` for every reachable
    /// node, in node order.
    pub fn labels(&self, source: u32) -> Vec<(u32, f64)> {
        let (dist, _) = dijkstra(&self.adjacency, source as usize);
        dist.iter()
            .enumerate()
            .filter(|(_, d)| d.is_finite())
            .map(|(i, d)| (i as u32, *d))
            .collect()
    }
}
