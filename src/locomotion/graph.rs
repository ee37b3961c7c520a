//! The locomotion latent graph (locomotion specification §§3.2–3.5; paper App. A): nodes are
//! VQ codes with members among the dataset's states, edges join the codes of states `N` steps
//! apart inside one episode, and the route minimises the paper's edge cost
//! `W(i, j) = λ_d·(V(z_i) − V(z_j)) + λ_p·(−ln P(j | i))` with utilities
//! `V(z) = V_RL(D(z)) + β·ln N(z)`.
//!
//! **The cost telescopes.** Around any cycle the potential terms cancel, so no cycle is
//! negative, and the cost of a path `z_0 … z_M` is `λ_d·(V(z_0) − V(z_M)) + λ_p·Σ −ln P`. The
//! minimum over paths with at least one edge is therefore Dijkstra on `−ln P ≥ 0` from `z_0`
//! followed by the choice of the end node `argmin_{z ≠ z_0} λ_p·D_p(z) − λ_d·V(z)` (ties: the
//! smaller `D_p`, then the smaller code). Naive Dijkstra on `W` itself is invalid: `W` is
//! negative wherever utility rises.
//!
//! Self-loops count in `P` (they shape the transition probabilities) but are never routed along.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::graph::route::{dijkstra, path_to};

/// Value of the `format` key of a locomotion graph file.
pub const LOCO_GRAPH_FORMAT: &str = "g2sd-loco-graph/1";

/// One node: a code with at least one member.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocoNode {
    /// The VQ code.
    pub code: u32,
    /// Members `N(z)` among the dataset's states.
    pub count: usize,
    /// The decoded prototype `D(z)`, in observation units.
    pub prototype: Vec<f64>,
    /// Mean of the members.
    pub member_mean: Vec<f64>,
    /// Per-component minimum of the members.
    pub member_min: Vec<f64>,
    /// Per-component maximum of the members.
    pub member_max: Vec<f64>,
    /// `V_RL(D(z))`, return units.
    pub v_rl: f64,
}

/// A directed edge with its transition count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LocoEdge {
    /// Source code.
    pub from: u32,
    /// Target code.
    pub to: u32,
    /// Dataset pairs `(s_h, s_{h+N})` with these codes.
    pub count: usize,
}

/// The weights of the route cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CostWeights {
    /// `λ_p`, the weight of `−ln P` (1.0).
    pub lambda_p: f64,
    /// `λ_d`, the weight of the utility difference (0.1).
    pub lambda_d: f64,
    /// `β`, the density weight of the utility (0.1).
    pub beta: f64,
}

impl Default for CostWeights {
    /// The paper's locomotion weights: `(λ_p, λ_d) = (1.0, 0.1)`, `β = 0.1`.
    fn default() -> Self {
        Self {
            lambda_p: 1.0,
            lambda_d: 0.1,
            beta: 0.1,
        }
    }
}

/// The locomotion graph with its provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocoGraph {
    /// [`LOCO_GRAPH_FORMAT`].
    pub format: String,
    /// The task.
    pub env: String,
    /// The segment length `N` of the edges.
    pub horizon: usize,
    /// Codebook size `Z`.
    pub codebook_size: usize,
    /// Content hashes of the dataset, the VQ-VAE and the `V_RL` file.
    pub dataset_hash: String,
    /// See `dataset_hash`.
    pub vq_hash: String,
    /// See `dataset_hash`.
    pub value_hash: String,
    /// Nodes in code order.
    pub nodes: Vec<LocoNode>,
    /// Edges in `(from, to)` order, self-loops included.
    pub edges: Vec<LocoEdge>,
}

/// The pieces [`LocoGraph::from_codes`] needs besides the codes.
pub struct GraphInputs<'a> {
    /// The task.
    pub env: &'a str,
    /// `N`.
    pub horizon: usize,
    /// `Z`.
    pub codebook_size: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Row-major observations of the dataset.
    pub observations: &'a [f32],
    /// The dataset's episodes (row ranges).
    pub episodes: &'a [std::ops::Range<usize>],
    /// Decoded prototypes of every code.
    pub prototypes: &'a [Vec<f64>],
    /// `V_RL` of every prototype.
    pub prototype_values: &'a [f64],
    /// Provenance: dataset, VQ-VAE and value hashes.
    pub hashes: (&'a str, &'a str, &'a str),
}

impl LocoGraph {
    /// Builds the graph from the code of every dataset row.
    ///
    /// # Panics
    /// Never for consistent inputs: codes below `Z`, one per row.
    pub fn from_codes(codes: &[u32], inputs: &GraphInputs<'_>) -> Self {
        let d = inputs.obs_dim;
        /// Count, sum, minimum and maximum of a code's members.
        struct Members {
            count: usize,
            sum: Vec<f64>,
            min: Vec<f64>,
            max: Vec<f64>,
        }
        let mut stats: BTreeMap<u32, Members> = BTreeMap::new();
        for (i, &c) in codes.iter().enumerate() {
            let o = &inputs.observations[i * d..(i + 1) * d];
            let e = stats.entry(c).or_insert_with(|| Members {
                count: 0,
                sum: vec![0.0; d],
                min: vec![f64::INFINITY; d],
                max: vec![f64::NEG_INFINITY; d],
            });
            e.count += 1;
            for (k, &v) in o.iter().enumerate() {
                let v = f64::from(v);
                e.sum[k] += v;
                e.min[k] = e.min[k].min(v);
                e.max[k] = e.max[k].max(v);
            }
        }
        let nodes = stats
            .into_iter()
            .map(|(code, m)| LocoNode {
                code,
                count: m.count,
                prototype: inputs.prototypes[code as usize].clone(),
                member_mean: m.sum.iter().map(|s| s / m.count as f64).collect(),
                member_min: m.min,
                member_max: m.max,
                v_rl: inputs.prototype_values[code as usize],
            })
            .collect();
        let mut counts: BTreeMap<(u32, u32), usize> = BTreeMap::new();
        for ep in inputs.episodes {
            for h in ep.start..ep.end.saturating_sub(inputs.horizon) {
                *counts
                    .entry((codes[h], codes[h + inputs.horizon]))
                    .or_default() += 1;
            }
        }
        let edges = counts
            .into_iter()
            .map(|((from, to), count)| LocoEdge { from, to, count })
            .collect();
        Self {
            format: LOCO_GRAPH_FORMAT.into(),
            env: inputs.env.into(),
            horizon: inputs.horizon,
            codebook_size: inputs.codebook_size,
            dataset_hash: inputs.hashes.0.into(),
            vq_hash: inputs.hashes.1.into(),
            value_hash: inputs.hashes.2.into(),
            nodes,
            edges,
        }
    }

    /// The node of `code`, if it has members.
    pub fn node(&self, code: u32) -> Option<&LocoNode> {
        self.nodes
            .binary_search_by_key(&code, |n| n.code)
            .ok()
            .map(|k| &self.nodes[k])
    }

    /// The utility `V(z) = V_RL(D(z)) + β·ln N(z)` of every node, in node order.
    pub fn utilities(&self, beta: f64) -> Vec<f64> {
        self.nodes
            .iter()
            .map(|n| n.v_rl + beta * (n.count as f64).ln())
            .collect()
    }

    /// `P(j | i)` of every edge: its count over the total out of `i` (self-loops included).
    pub fn transition_probabilities(&self) -> Vec<(u32, u32, f64)> {
        let mut out_total: BTreeMap<u32, usize> = BTreeMap::new();
        for e in &self.edges {
            *out_total.entry(e.from).or_default() += e.count;
        }
        self.edges
            .iter()
            .map(|e| (e.from, e.to, e.count as f64 / out_total[&e.from] as f64))
            .collect()
    }
}

/// Which end node a route goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RouteGoal {
    /// The end that minimises `Σ W` (spec §3.5, the default): the exact minimiser over paths.
    #[default]
    MinCost,
    /// The reachable node of the highest utility `V` (ties: smaller `Σ −ln P`, then smaller
    /// code), reached by the cheapest path (`--route-goal max-utility`, a named alternative).
    MaxUtility,
}

impl RouteGoal {
    /// `min-cost` or `max-utility`.
    ///
    /// # Errors
    /// A message naming the two.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "min-cost" => Ok(Self::MinCost),
            "max-utility" => Ok(Self::MaxUtility),
            other => Err(format!(
                "unknown route goal {other:?}; use min-cost or max-utility"
            )),
        }
    }
}

/// How routes are chosen: the end node and an optional bound on the number of edges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RouteRule {
    /// The end node.
    pub goal: RouteGoal,
    /// At most this many edges (`--max-route-edges K`): a K-round Bellman–Ford on `W` instead of
    /// Dijkstra on `−ln P`. `None`: unbounded (the spec's default).
    pub max_edges: Option<usize>,
}

/// A route from a start node: codes `z_0 … z_M` (`M ≥ 1`) and its cost `Σ W`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocoRoute {
    /// The codes, start first.
    pub codes: Vec<u32>,
    /// `Σ_k W(z_k, z_{k+1})`.
    pub cost: f64,
}

/// The routing of one graph under one safe set and cost: every safe start node's route,
/// computed once.
#[derive(Debug, Clone)]
pub struct RouteTable {
    /// Safe codes, ascending.
    pub safe: Vec<u32>,
    /// `P(j | i)` of the safe, non-loop edges, by source.
    pub out: BTreeMap<u32, Vec<(u32, f64)>>,
    /// Utilities by code.
    pub utility: BTreeMap<u32, f64>,
    /// The cost weights.
    pub weights: CostWeights,
    /// How routes are chosen.
    pub rule: RouteRule,
    /// Each safe start's route (none when no safe node is reachable from it).
    pub routes: BTreeMap<u32, Option<LocoRoute>>,
}

impl RouteTable {
    /// Routes every safe node of `graph` (the codes for which `safe` holds), under `weights`,
    /// with the spec's rule (the exact minimiser of `Σ W`).
    pub fn new(graph: &LocoGraph, safe: &dyn Fn(&LocoNode) -> bool, weights: CostWeights) -> Self {
        Self::with_rule(graph, safe, weights, RouteRule::default())
    }

    /// As [`RouteTable::new`], choosing routes by `rule`.
    pub fn with_rule(
        graph: &LocoGraph,
        safe: &dyn Fn(&LocoNode) -> bool,
        weights: CostWeights,
        rule: RouteRule,
    ) -> Self {
        let safe_codes: Vec<u32> = graph
            .nodes
            .iter()
            .filter(|n| safe(n))
            .map(|n| n.code)
            .collect();
        let is_safe = |c: u32| safe_codes.binary_search(&c).is_ok();
        let mut out: BTreeMap<u32, Vec<(u32, f64)>> = BTreeMap::new();
        for (from, to, p) in graph.transition_probabilities() {
            if from != to && is_safe(from) && is_safe(to) {
                out.entry(from).or_default().push((to, p));
            }
        }
        let utility: BTreeMap<u32, f64> = graph
            .nodes
            .iter()
            .zip(graph.utilities(weights.beta))
            .map(|(n, u)| (n.code, u))
            .collect();
        let mut table = Self {
            safe: safe_codes.clone(),
            out,
            utility,
            weights,
            rule,
            routes: BTreeMap::new(),
        };
        for &z in &safe_codes {
            let r = table.route_from(z);
            table.routes.insert(z, r);
        }
        table
    }

    /// The route from `start` under the table's rule: by default the exact minimiser of `Σ W`
    /// over paths of at least one edge inside the safe graph (module docs); none when `start`
    /// reaches no other safe node.
    pub fn route_from(&self, start: u32) -> Option<LocoRoute> {
        if let Some(k) = self.rule.max_edges {
            return self.route_bounded(start, k);
        }
        let index = |c: u32| self.safe.binary_search(&c).ok();
        let s = index(start)?;
        let adjacency: Vec<Vec<(usize, f64)>> = self
            .safe
            .iter()
            .map(|c| {
                self.out
                    .get(c)
                    .map(|v| {
                        v.iter()
                            .filter_map(|&(to, p)| index(to).map(|j| (j, -p.ln())))
                            .collect()
                    })
                    .unwrap_or_default()
            })
            .collect();
        let (dist, pred) = dijkstra(&adjacency, s);
        let w = self.weights;
        let (d, end) = self.choose_end(s, &dist, |j, d| {
            w.lambda_p * d - w.lambda_d * self.utility[&self.safe[j]]
        })?;
        let path = path_to(&pred, s, end)?;
        let codes: Vec<u32> = path.iter().map(|&j| self.safe[j]).collect();
        let cost =
            w.lambda_d * (self.utility[&start] - self.utility[&self.safe[end]]) + w.lambda_p * d;
        Some(LocoRoute { codes, cost })
    }

    /// The route of at most `k` edges (`k ≥ 1`) from `start`: a `k`-round Bellman–Ford on `W`
    /// (which may be negative; a cycle's `W` is `λ_p·Σ −ln P ≥ 0`, so walks do not pay), then the
    /// end by the rule's goal among the nodes reached within `k` edges (ties: smaller cost, then
    /// smaller code).
    fn route_bounded(&self, start: u32, k: usize) -> Option<LocoRoute> {
        let index = |c: u32| self.safe.binary_search(&c).ok();
        let s = index(start)?;
        let n = self.safe.len();
        // best[v]: the cheapest cost of a walk of 1..=round edges from s to v, and for the path,
        // per round, the predecessor and the round it was set in.
        let mut cost = vec![f64::INFINITY; n];
        let mut frontier = vec![f64::INFINITY; n];
        frontier[s] = 0.0;
        let mut pred: Vec<Vec<Option<(usize, usize)>>> = Vec::with_capacity(k);
        let mut best_round = vec![0usize; n];
        for round in 1..=k.max(1) {
            let mut next = vec![f64::INFINITY; n];
            let mut p = vec![None; n];
            for (i, &c) in frontier.iter().enumerate() {
                if !c.is_finite() {
                    continue;
                }
                for &(to, prob) in self.out.get(&self.safe[i]).map_or(&[][..], Vec::as_slice) {
                    let Some(j) = index(to) else { continue };
                    let w = self.weight(self.safe[i], to, prob);
                    if c + w < next[j] {
                        next[j] = c + w;
                        p[j] = Some((i, round - 1));
                    }
                }
            }
            for j in 0..n {
                if j != s && next[j] < cost[j] {
                    cost[j] = next[j];
                    best_round[j] = round;
                }
            }
            pred.push(p);
            frontier = next;
        }
        let (c, end) = self.choose_end(s, &cost, |_, c| c)?;
        // Walk back through the rounds: the walk to `end` ends in round best_round[end].
        let mut codes = vec![self.safe[end]];
        let (mut v, mut round) = (end, best_round[end]);
        while round > 0 {
            let (u, r) = pred[round - 1][v]?;
            codes.push(self.safe[u]);
            v = u;
            round = r;
        }
        codes.reverse();
        (codes[0] == start).then_some(LocoRoute { codes, cost: c })
    }

    /// The end node among those reached (`cost[j]` finite, `j ≠ s`): the least
    /// `min_cost_score(j, cost[j])` under [`RouteGoal::MinCost`], the highest utility under
    /// [`RouteGoal::MaxUtility`]; ties to the smaller cost, then the earlier (smaller) code.
    /// Returns the end's cost and index.
    fn choose_end(
        &self,
        s: usize,
        cost: &[f64],
        min_cost_score: impl Fn(usize, f64) -> f64,
    ) -> Option<(f64, usize)> {
        let mut best: Option<(f64, f64, usize)> = None;
        for (j, &c) in cost.iter().enumerate() {
            if j == s || !c.is_finite() {
                continue;
            }
            let score = match self.rule.goal {
                RouteGoal::MinCost => min_cost_score(j, c),
                RouteGoal::MaxUtility => -self.utility[&self.safe[j]],
            };
            if best.is_none_or(|(bs, bc, _)| score < bs || (score == bs && c < bc)) {
                best = Some((score, c, j));
            }
        }
        best.map(|(_, c, j)| (c, j))
    }

    /// `W(i, j) = λ_d·(V(i) − V(j)) + λ_p·(−ln P(j | i))` for an edge of probability `p`.
    fn weight(&self, from: u32, to: u32, p: f64) -> f64 {
        let w = self.weights;
        w.lambda_d * (self.utility[&from] - self.utility[&to]) + w.lambda_p * -p.ln()
    }

    /// `W(i, j)` of a safe edge.
    pub fn edge_cost(&self, from: u32, to: u32) -> Option<f64> {
        let p = self.out.get(&from)?.iter().find(|(t, _)| *t == to)?.1;
        Some(self.weight(from, to, p))
    }

    /// The recovery start of an unsafe current code (paper App. C): its safe out-neighbour in
    /// the whole graph with the highest `P(j | z)` (ties: higher utility, then smaller code).
    /// `None` when it has none: the caller then takes the nearest safe code.
    pub fn recovery_neighbour(&self, graph: &LocoGraph, code: u32) -> Option<u32> {
        let mut best: Option<(f64, f64, u32)> = None;
        for (from, to, p) in graph.transition_probabilities() {
            if from != code || to == code || self.safe.binary_search(&to).is_err() {
                continue;
            }
            let u = self.utility[&to];
            let better = match best {
                None => true,
                Some((bp, bu, bc)) => p > bp || (p == bp && (u > bu || (u == bu && to < bc))),
            };
            if better {
                best = Some((p, u, to));
            }
        }
        best.map(|b| b.2)
    }
}

/// Builds the graph of `data` under `vq`, with edges `horizon` rows apart and `V_RL` of every
/// decoded prototype from `value`.
///
/// # Errors
/// A message naming a VQ-VAE or value file of another task or dataset.
pub fn build_graph(
    data: &crate::dataset::LocomotionDataset,
    vq: &super::LocoVqVae,
    value: &crate::rl::ValueFunction,
    value_hash: &str,
    horizon: usize,
) -> Result<LocoGraph, String> {
    if vq.dataset_hash != data.meta.content_hash {
        return Err(format!(
            "the VQ-VAE was trained on dataset {:?}, not on this one ({:?}); train it on this dataset",
            vq.dataset_hash, data.meta.content_hash
        ));
    }
    if value.dataset_hash != data.meta.content_hash {
        return Err(format!(
            "the value file was fitted on dataset {:?}, not on this one ({:?}); run `g2sd rl value` on it",
            value.dataset_hash, data.meta.content_hash
        ));
    }
    if horizon == 0 {
        return Err("the segment length N must be at least 1".into());
    }
    let observations: Vec<Vec<f64>> = (0..data.len())
        .map(|i| data.observation(i).iter().map(|&v| f64::from(v)).collect())
        .collect();
    let codes = vq.encode(&observations).map_err(|e| e.to_string())?;
    let prototypes = vq.prototypes().map_err(|e| e.to_string())?;
    let flat: Vec<f32> = prototypes
        .iter()
        .flat_map(|p| p.iter().map(|&v| v as f32))
        .collect();
    let values = value.predict(&flat).map_err(|e| e.to_string())?;
    let episodes = super::episodes(data);
    let vq_hash = vq.content_hash().map_err(|e| e.to_string())?;
    let inputs = GraphInputs {
        env: &data.meta.env,
        horizon,
        codebook_size: vq.config.codebook_size,
        obs_dim: data.obs_dim,
        observations: &data.observations,
        episodes: &episodes,
        prototypes: &prototypes,
        prototype_values: &values,
        hashes: (&data.meta.content_hash, &vq_hash, value_hash),
    };
    Ok(LocoGraph::from_codes(&codes, &inputs))
}

impl LocoGraph {
    /// SHA-256 of the graph's JSON (every field, nodes and edges in their order): the identity
    /// an edge cache is keyed by.
    ///
    /// # Errors
    /// A message when the graph does not serialise (a non-finite number).
    pub fn content_hash(&self) -> Result<String, String> {
        let text = serde_json::to_vec(self).map_err(|e| e.to_string())?;
        Ok(crate::io::sha256_hex([text.as_slice()]))
    }

    /// Writes the graph as JSON, atomically.
    ///
    /// # Errors
    /// A message for a file that cannot be written.
    pub fn save(&self, path: &std::path::Path) -> Result<(), String> {
        let text = serde_json::to_string(self).map_err(|e| e.to_string())?;
        crate::io::write_atomic(path, text.as_bytes())
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))
    }

    /// Reads a graph and checks it against the files it must belong to: the VQ-VAE's content
    /// hash and the denoiser's task.
    ///
    /// # Errors
    /// A one-line message naming the mismatch (a Maze2D graph, another VQ-VAE, another task) and
    /// the fix.
    pub fn load(path: &std::path::Path, vq_hash: &str, env: &str) -> Result<Self, String> {
        let shown = path.display();
        let text =
            std::fs::read_to_string(path).map_err(|e| format!("{shown}: cannot read: {e}"))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format!("{shown}: not a JSON file: {e}"))?;
        if value["format"] != LOCO_GRAPH_FORMAT {
            return Err(format!(
                "{shown}: not a locomotion graph (format {}); build one with `g2sd loco graph`",
                value["format"]
            ));
        }
        let g: Self = serde_json::from_value(value).map_err(|e| format!("{shown}: {e}"))?;
        if g.vq_hash != vq_hash {
            return Err(format!(
                "{shown}: built with VQ-VAE {:?}, not with this one ({vq_hash:?}); rebuild the graph",
                g.vq_hash
            ));
        }
        if g.env != env {
            return Err(format!(
                "{shown}: a {} graph for a {env} planner; pass the {env} graph",
                g.env
            ));
        }
        Ok(g)
    }
}

/// Whether a node is safe under a roof scene (locomotion specification §3.4): the scene's margin
/// of the prototype's pose is at least `threshold`, and the prototype passes the task's health
/// rules (`qpos = [0, D(z)[0 … nq−2]]`, `qvel = D(z)[nq−1 …]`).
#[cfg(feature = "mujoco")]
pub fn node_safe(
    node: &LocoNode,
    scene: &crate::env::locomotion::RoofScene,
    threshold: f64,
) -> bool {
    node_safe_by(node, scene, threshold, crate::graph::PrunePolicy::Prototype)
}

/// [`node_safe`] under a pruning policy: [`crate::graph::PrunePolicy::Prototype`] is the
/// paper's rule; [`crate::graph::PrunePolicy::Members`] (`--prune members`, the project's rule)
/// asks the worst margin over the node's member states (from their per-coordinate minima and
/// maxima, [`crate::env::locomotion::RoofScene::worst_margin`]) to reach `threshold`, the health
/// rules still judged on the prototype.
#[cfg(feature = "mujoco")]
pub fn node_safe_by(
    node: &LocoNode,
    scene: &crate::env::locomotion::RoofScene,
    threshold: f64,
    policy: crate::graph::PrunePolicy,
) -> bool {
    let nq = scene.task.nq();
    let pose = |v: &[f64]| -> Vec<f64> {
        std::iter::once(0.0)
            .chain(v[..nq - 1].iter().copied())
            .collect()
    };
    let qpos = pose(&node.prototype);
    let qvel = &node.prototype[nq - 1..];
    let margin = match policy {
        crate::graph::PrunePolicy::Prototype => scene.margin(&qpos),
        crate::graph::PrunePolicy::Members => {
            scene.worst_margin(&pose(&node.member_min), &pose(&node.member_max))
        }
    };
    margin >= threshold && scene.task.unhealthy(&qpos, qvel).is_none()
}
