//! Building the latent graph from a discretised dataset, and its file format (JSON).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::GraphError;
use crate::dataset::Dataset;
use crate::env::Scene;
use crate::io::{sha256_hex, write_atomic};

/// Value of the `format` field of a graph file.
pub const GRAPH_FORMAT: &str = "g2sd-latent-graph/1";

/// Settings of the graph construction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraphConfig {
    /// Temporal horizon `N` of an edge: pairs `(s_h, s_{h+N})` (paper: 32).
    pub horizon: usize,
    /// Weight `λ_prob` of the transition cost `−ln P(zⱼ | zᵢ)` (paper: 1.0).
    pub lambda_prob: f64,
    /// Weight `λ_dist` of the prototype distance (paper: 0.2).
    pub lambda_dist: f64,
    /// Supporting pairs `(s_h, s_{h+N})` stored per edge ([`Edge::support`]), evenly spaced over
    /// the edge's occurrences in dataset order; 0 stores none (graphs written before this field
    /// existed read as 0 and keep their content hash).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub supports_per_edge: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// Supporting pairs stored per edge by default: none, so the default graph is the paper's and
/// keeps its content hash. `g2sd graph build --supports-per-edge 128` stores enough for
/// [`crate::planners::Grounding::EdgeSupport`] (about 13 kB of JSON per edge).
pub const DEFAULT_SUPPORTS_PER_EDGE: usize = 0;

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            horizon: 32,
            lambda_prob: 1.0,
            lambda_dist: 0.2,
            supports_per_edge: DEFAULT_SUPPORTS_PER_EDGE,
        }
    }
}

/// One code of the discretisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeStats {
    /// The code.
    pub code: u32,
    /// Dataset states assigned to it, `N(z)`. Zero for unused codes.
    pub count: u64,
    /// The decoded prototype `D(z)`, `(x, y, vx, vy)`.
    pub prototype: [f64; 4],
    /// Mean of the member states (the prototype if there are none).
    pub mean: [f64; 4],
    /// Lower corner of the members' position bounding box.
    pub bbox_min: [f64; 2],
    /// Upper corner of the members' position bounding box.
    pub bbox_max: [f64; 2],
}

/// One directed edge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Edge {
    /// Source code.
    pub from: u32,
    /// Target code.
    pub to: u32,
    /// Supporting pairs `(s_h, s_{h+N})`.
    pub count: u64,
    /// `P(to | from)`: `count` over all pairs leaving `from`.
    pub prob: f64,
    /// `W(from, to)`.
    pub weight: f64,
    /// Up to [`GraphConfig::supports_per_edge`] supporting pairs, each `s_h` then `s_{h+N}` as
    /// `(x, y, vx, vy)` (the dataset's f32 values), evenly spaced over the occurrences.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub support: Vec<[f32; 8]>,
}

/// Scene-dependent statistics of a graph. Margins are `None` where they are `+∞` (a scene with no
/// unsafe set) or undefined (a code with no members).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneAnnotation {
    /// The scene, as annotated.
    pub scene: Scene,
    /// Its hash.
    pub scene_hash: String,
    /// Per code: the worst safety margin over its member states.
    pub node_worst_member_margin: Vec<Option<f64>>,
    /// Per edge (same order as `edges`): the worst margin over every state of every supporting
    /// window `s_h, …, s_{h+N}`.
    pub edge_worst_support_margin: Vec<Option<f64>>,
}

/// The latent graph with its provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatentGraph {
    /// [`GRAPH_FORMAT`].
    pub format: String,
    /// Size `Z` of the codebook.
    pub num_codes: usize,
    /// Construction settings.
    pub config: GraphConfig,
    /// One entry per code, in code order.
    pub nodes: Vec<NodeStats>,
    /// Edges sorted by `(from, to)`.
    pub edges: Vec<Edge>,
    /// Dataset rows that start a pair inside their stretch, over all rows.
    pub frac_rows_covered: f64,
    /// Content hash of the dataset it was built from.
    pub dataset_hash: String,
    /// Hash of the discretisation (the VQ-VAE checkpoint).
    pub encoder_hash: String,
    /// Per scene name.
    pub annotations: BTreeMap<String, SceneAnnotation>,
    /// The code version that wrote it.
    pub code_version: String,
    /// SHA-256 of the file's JSON with this field empty.
    pub content_hash: String,
}

/// The hash of a scene: SHA-256 of its canonical JSON.
pub fn scene_hash(scene: &Scene) -> String {
    let json = serde_json::to_vec(scene).expect("scenes serialise");
    sha256_hex([json.as_slice()])
}

fn position(d: &Dataset, i: usize) -> [f64; 2] {
    [
        d.observations[4 * i] as f64,
        d.observations[4 * i + 1] as f64,
    ]
}

impl LatentGraph {
    /// Refuses a VQ-VAE of content hash `vq_hash` that this graph was not built with: the
    /// codes it assigns would name other nodes.
    ///
    /// # Errors
    /// [`GraphError::Mismatch`] naming both hashes and the fix.
    pub fn check_encoder(&self, vq_hash: &str) -> Result<(), GraphError> {
        if self.encoder_hash == vq_hash {
            return Ok(());
        }
        Err(GraphError::Mismatch(format!(
            "the graph was built with VQ-VAE {} but the VQ-VAE is {vq_hash}; rebuild the graph \
             with `g2sd graph build` or pass the matching checkpoint",
            self.encoder_hash
        )))
    }

    /// Builds the graph from a dataset, the code of every row, and the prototype of every code.
    ///
    /// # Errors
    /// [`GraphError::Mismatch`] if the number of codes or prototypes does not fit the dataset, a
    /// code is out of range, or the horizon is zero.
    pub fn build(
        data: &Dataset,
        codes: &[u32],
        prototypes: &[[f64; 4]],
        config: GraphConfig,
        encoder_hash: &str,
    ) -> Result<Self, GraphError> {
        let z = prototypes.len();
        if codes.len() != data.len() {
            return Err(GraphError::Mismatch(format!(
                "{} codes for {} dataset rows; encode the same dataset the graph is built from",
                codes.len(),
                data.len()
            )));
        }
        if let Some(bad) = codes.iter().find(|&&c| c as usize >= z) {
            return Err(GraphError::Mismatch(format!(
                "code {bad} is outside the codebook of {z} entries"
            )));
        }
        if config.horizon == 0 {
            return Err(GraphError::Mismatch(
                "the edge horizon N must be at least 1".into(),
            ));
        }
        let mut nodes: Vec<NodeStats> = prototypes
            .iter()
            .enumerate()
            .map(|(code, p)| NodeStats {
                code: code as u32,
                count: 0,
                prototype: *p,
                mean: [0.0; 4],
                bbox_min: [f64::INFINITY; 2],
                bbox_max: [f64::NEG_INFINITY; 2],
            })
            .collect();
        for (i, &c) in codes.iter().enumerate() {
            let node = &mut nodes[c as usize];
            node.count += 1;
            let o = data.observation(i);
            for (m, v) in node.mean.iter_mut().zip(o) {
                *m += f64::from(v);
            }
            for (k, v) in o.iter().take(2).enumerate() {
                node.bbox_min[k] = node.bbox_min[k].min(f64::from(*v));
                node.bbox_max[k] = node.bbox_max[k].max(f64::from(*v));
            }
        }
        for node in &mut nodes {
            if node.count == 0 {
                node.mean = node.prototype;
                node.bbox_min = [node.prototype[0], node.prototype[1]];
                node.bbox_max = node.bbox_min;
            } else {
                node.mean = node.mean.map(|m| m / node.count as f64);
            }
        }
        let mut counts: BTreeMap<(u32, u32), u64> = BTreeMap::new();
        let mut covered = 0usize;
        for stretch in data.segments() {
            for h in stretch.start..stretch.end.saturating_sub(config.horizon) {
                *counts
                    .entry((codes[h], codes[h + config.horizon]))
                    .or_default() += 1;
                covered += 1;
            }
        }
        let support = collect_supports(data, codes, &counts, config);
        let mut out_total = vec![0u64; z];
        for (&(from, _), &c) in &counts {
            out_total[from as usize] += c;
        }
        let edges = counts
            .into_iter()
            .zip(support)
            .map(|(((from, to), count), support)| {
                let prob = count as f64 / out_total[from as usize] as f64;
                Edge {
                    from,
                    to,
                    count,
                    prob,
                    weight: edge_weight(&config, &nodes[from as usize], &nodes[to as usize], prob),
                    support,
                }
            })
            .collect();
        Ok(Self {
            format: GRAPH_FORMAT.into(),
            num_codes: z,
            config,
            nodes,
            edges,
            frac_rows_covered: covered as f64 / data.len().max(1) as f64,
            dataset_hash: data.meta.content_hash.clone(),
            encoder_hash: encoder_hash.into(),
            annotations: BTreeMap::new(),
            code_version: crate::io::code_version(),
            content_hash: String::new(),
        })
    }

    /// Computes and stores the scene-dependent statistics for `scene`.
    ///
    /// # Errors
    /// [`GraphError::Mismatch`] if `data` is not the dataset the graph was built from.
    pub fn annotate(
        &mut self,
        data: &Dataset,
        codes: &[u32],
        scene: &Scene,
    ) -> Result<(), GraphError> {
        if data.meta.content_hash != self.dataset_hash || codes.len() != data.len() {
            return Err(GraphError::Mismatch(format!(
                "dataset {} is not the one this graph was built from ({})",
                data.meta.content_hash, self.dataset_hash
            )));
        }
        let margins: Vec<f64> = (0..data.len())
            .map(|i| scene.margin(position(data, i)))
            .collect();
        let mut node_worst = vec![f64::INFINITY; self.num_codes];
        for (&c, &m) in codes.iter().zip(&margins) {
            node_worst[c as usize] = node_worst[c as usize].min(m);
        }
        let index: BTreeMap<(u32, u32), usize> = self
            .edges
            .iter()
            .enumerate()
            .map(|(i, e)| ((e.from, e.to), i))
            .collect();
        let mut edge_worst = vec![f64::INFINITY; self.edges.len()];
        let n = self.config.horizon;
        for stretch in data.segments() {
            let window_min = sliding_min(&margins[stretch.clone()], n + 1);
            for (offset, w) in window_min.iter().enumerate() {
                let h = stretch.start + offset;
                if let Some(&e) = index.get(&(codes[h], codes[h + n])) {
                    edge_worst[e] = edge_worst[e].min(*w);
                }
            }
        }
        let finite = |v: f64| v.is_finite().then_some(v);
        self.annotations.insert(
            scene.name.clone(),
            SceneAnnotation {
                scene: scene.clone(),
                scene_hash: scene_hash(scene),
                node_worst_member_margin: node_worst.into_iter().map(finite).collect(),
                edge_worst_support_margin: edge_worst.into_iter().map(finite).collect(),
            },
        );
        Ok(())
    }

    /// Codes with at least one member ("valid nodes").
    pub fn valid_nodes(&self) -> usize {
        self.nodes.iter().filter(|n| n.count > 0).count()
    }

    /// Mean out-degree over valid nodes.
    pub fn mean_out_degree(&self) -> f64 {
        self.edges.len() as f64 / self.valid_nodes().max(1) as f64
    }

    /// The hash of the graph's content (its JSON with `content_hash` empty).
    pub fn compute_hash(&self) -> String {
        let mut copy = self.clone();
        copy.content_hash.clear();
        let json = serde_json::to_vec(&copy).expect("graphs serialise");
        sha256_hex([json.as_slice()])
    }

    /// Writes the graph as JSON, atomically, with its content hash filled in.
    ///
    /// # Errors
    /// [`GraphError::Io`].
    pub fn save(&mut self, path: &Path) -> Result<(), GraphError> {
        self.content_hash = self.compute_hash();
        let json = serde_json::to_vec_pretty(self).expect("graphs serialise");
        write_atomic(path, &json).map_err(|e| GraphError::Io {
            path: path.display().to_string(),
            source: e,
        })
    }

    /// Reads a graph and checks its format and content hash.
    ///
    /// # Errors
    /// [`GraphError::Io`] or [`GraphError::Format`] (not a graph, truncated, or modified).
    pub fn load(path: &Path) -> Result<Self, GraphError> {
        let shown = path.display().to_string();
        let text = std::fs::read(path).map_err(|e| GraphError::Io {
            path: shown.clone(),
            source: e,
        })?;
        let graph: LatentGraph = serde_json::from_slice(&text).map_err(|e| GraphError::Format {
            path: shown.clone(),
            message: format!("not a readable g2sd graph ({e}); rebuild it with `g2sd graph build`"),
        })?;
        if graph.format != GRAPH_FORMAT {
            return Err(GraphError::Format {
                path: shown,
                message: format!("format {:?}, expected {GRAPH_FORMAT:?}", graph.format),
            });
        }
        let hash = graph.compute_hash();
        if hash != graph.content_hash {
            return Err(GraphError::Format {
                path: shown,
                message: format!(
                    "content hash {hash} differs from the recorded {}: the file was modified",
                    graph.content_hash
                ),
            });
        }
        Ok(graph)
    }
}

/// The stored supports of every edge, in the order of `counts`: the occurrences numbered
/// `⌊(i + ½)·count / K⌋`, `i < K`, in dataset order (all of them when `count ≤ K`).
fn collect_supports(
    data: &Dataset,
    codes: &[u32],
    counts: &BTreeMap<(u32, u32), u64>,
    config: GraphConfig,
) -> Vec<Vec<[f32; 8]>> {
    let k = config.supports_per_edge as u64;
    let mut out: Vec<Vec<[f32; 8]>> = vec![Vec::new(); counts.len()];
    if k == 0 {
        return out;
    }
    let index: BTreeMap<(u32, u32), usize> =
        counts.keys().enumerate().map(|(i, &e)| (e, i)).collect();
    let totals: Vec<u64> = counts.values().copied().collect();
    let mut seen = vec![0u64; counts.len()];
    let wanted = |total: u64, i: u64| -> u64 {
        if total <= k {
            i
        } else {
            ((2 * i + 1) * total) / (2 * k)
        }
    };
    for stretch in data.segments() {
        for h in stretch.start..stretch.end.saturating_sub(config.horizon) {
            let e = index[&(codes[h], codes[h + config.horizon])];
            let kept = out[e].len() as u64;
            if kept < k.min(totals[e]) && seen[e] == wanted(totals[e], kept) {
                let (a, b) = (data.observation(h), data.observation(h + config.horizon));
                let mut pair = [0f32; 8];
                pair[..4].copy_from_slice(&a[..4]);
                pair[4..].copy_from_slice(&b[..4]);
                out[e].push(pair);
            }
            seen[e] += 1;
        }
    }
    out
}

/// The paper's edge weight from two nodes' prototypes and the transition probability.
pub fn edge_weight(config: &GraphConfig, from: &NodeStats, to: &NodeStats, prob: f64) -> f64 {
    let (a, b) = (from.prototype, to.prototype);
    config.lambda_dist * (a[0] - b[0]).hypot(a[1] - b[1]) + config.lambda_prob * (-prob.ln())
}

/// `out[i] = min(v[i..i + w])` for every full window, by a monotone deque.
fn sliding_min(v: &[f64], w: usize) -> Vec<f64> {
    if v.len() < w {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(v.len() + 1 - w);
    let mut deque = std::collections::VecDeque::new();
    for (i, &x) in v.iter().enumerate() {
        while deque.back().is_some_and(|&j: &usize| v[j] >= x) {
            deque.pop_back();
        }
        deque.push_back(i);
        if deque.front().is_some_and(|&j| j + w <= i) {
            deque.pop_front();
        }
        if i + 1 >= w {
            out.push(v[*deque.front().expect("non-empty")]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sliding_min_matches_brute_force() {
        let v: Vec<f64> = (0..50).map(|i| ((i * 37) % 11) as f64 - 5.0).collect();
        for w in 1..8 {
            let brute: Vec<f64> = v
                .windows(w)
                .map(|s| s.iter().copied().fold(f64::INFINITY, f64::min))
                .collect();
            assert_eq!(sliding_min(&v, w), brute);
        }
    }
}
