//! G2SD's edge-bridge cache as a file (locomotion specification §5.3; `g2sd loco cache build`).
//!
//! An edge's cached bridge `B(z_a → z_b)` is a pure function of the denoiser, the graph (its
//! grounded states and codebook size), the grounding, the value guide and its settings, the
//! bridge length `N`, the planner seed and the edge (it is drawn from the edge's own stream). An
//! [`EdgeCache`] stores such bridges under that [`CacheKey`], so a planner given the file starts
//! with them instead of filling them lazily during its first episodes; the bits are the same
//! either way. The roof scene and the pruning are not part of the key: they decide only which
//! edges a route uses, and an edge the file lacks is filled lazily as without a cache.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{Grounding, GuideSettings, LocoGraph, LocoRoute, RouteTable};
use crate::diffusion::DiffusionError;

/// The `format` metadata of an edge-cache file.
pub const EDGE_CACHE_FORMAT: &str = "g2sd-loco-edge-cache/1";

/// Everything an edge bridge depends on besides the edge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheKey {
    /// The task (`Hopper-v4`, `Walker2d-v4`).
    pub env: String,
    /// The denoiser's content hash.
    pub model_hash: String,
    /// The graph's content hash ([`LocoGraph::content_hash`]).
    pub graph_hash: String,
    /// The value guide's content hash, when the bridges are guided.
    pub guide_hash: Option<String>,
    /// The guidance settings, when the bridges are guided.
    pub guide: Option<GuideSettings>,
    /// The state a subgoal code stands for.
    pub grounding: Grounding,
    /// Rows per bridge (the graph's `N`).
    pub segment: usize,
    /// The planner seed the edge streams derive from.
    pub seed: u64,
}

impl CacheKey {
    /// The first field in which `self` (a file's key) differs from `want` (the planner's), as a
    /// one-line message naming the fix, or `None` when they agree.
    pub fn mismatch(&self, want: &CacheKey) -> Option<String> {
        let field = |name: &str, got: String, wanted: String| {
            Some(format!(
                "the edge cache was built for {name} {got}, this planner has {wanted}; rebuild it \
                 with `g2sd loco cache build` and this planner's files and options"
            ))
        };
        if self.env != want.env {
            return field("task", self.env.clone(), want.env.clone());
        }
        if self.model_hash != want.model_hash {
            return field("denoiser", short(&self.model_hash), short(&want.model_hash));
        }
        if self.graph_hash != want.graph_hash {
            return field("graph", short(&self.graph_hash), short(&want.graph_hash));
        }
        if self.guide_hash != want.guide_hash {
            let show = |h: &Option<String>| h.as_deref().map_or("no value guide".into(), short);
            return field(
                "value guide",
                show(&self.guide_hash),
                show(&want.guide_hash),
            );
        }
        if self.guide != want.guide {
            return field(
                "guidance",
                format!("{:?}", self.guide),
                format!("{:?}", want.guide),
            );
        }
        if self.grounding != want.grounding {
            return field(
                "grounding",
                format!("{:?}", self.grounding),
                format!("{:?}", want.grounding),
            );
        }
        if self.segment != want.segment {
            return field(
                "bridges of",
                format!("{} rows", self.segment),
                format!("{} rows", want.segment),
            );
        }
        if self.seed != want.seed {
            return field("seed", self.seed.to_string(), want.seed.to_string());
        }
        None
    }
}

fn short(hash: &str) -> String {
    format!("{}…", &hash[..hash.len().min(8)])
}

/// Which edges `g2sd loco cache build` fills.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EdgeSet {
    /// Every edge of every route of the route table (all a planner under that scene and pruning
    /// can ask for, recovery tails included).
    Routes,
    /// Every edge of the graph but its self-loops, which no route takes (a cache for any scene).
    All,
}

impl EdgeSet {
    /// Parses `routes` or `all`.
    ///
    /// # Errors
    /// A message naming the accepted values.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "routes" => Ok(Self::Routes),
            "all" => Ok(Self::All),
            other => Err(format!("unknown edge set {other:?}; use routes or all")),
        }
    }

    /// The edges, sorted and without repeats.
    pub fn edges(self, graph: &LocoGraph, table: &RouteTable) -> Vec<(u32, u32)> {
        let mut edges: Vec<(u32, u32)> = match self {
            Self::All => graph
                .edges
                .iter()
                .filter(|e| e.from != e.to)
                .map(|e| (e.from, e.to))
                .collect(),
            Self::Routes => table
                .routes
                .values()
                .flatten()
                .flat_map(|r: &LocoRoute| r.codes.windows(2).map(|w| (w[0], w[1])))
                .collect(),
        };
        edges.sort_unstable();
        edges.dedup();
        edges
    }
}

/// Cached edge bridges (normalised rows, shape `(1, N, A + O)`) under their key.
#[derive(Debug, Clone)]
pub struct EdgeCache {
    /// What the bridges depend on.
    pub key: CacheKey,
    /// The bridges by edge.
    pub bridges: BTreeMap<(u32, u32), Tensor>,
    /// The code version that wrote the file (empty for a cache not read from a file). A cache
    /// from another version gives the same bits as lazy filling only if the sampler's arithmetic
    /// did not change in between.
    pub code_version: String,
    /// The file's content hash (empty for a cache not read from a file).
    pub content_hash: String,
}

impl EdgeCache {
    /// Writes the cache atomically as safetensors (one tensor per edge, named `a-b`); returns
    /// the file's content hash.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] when a tensor cannot be read or the file written.
    pub fn save(&self, path: &Path) -> Result<String, DiffusionError> {
        let mut tensors = Vec::with_capacity(self.bridges.len());
        for (&(a, b), t) in &self.bridges {
            let values = t.flatten_all()?.to_vec1::<f32>()?;
            tensors.push((format!("{a}-{b}"), t.dims().to_vec(), values));
        }
        let key = serde_json::to_string(&self.key).map_err(|e| ckpt(path, e))?;
        let meta = HashMap::from([
            ("format".to_string(), EDGE_CACHE_FORMAT.to_string()),
            ("key".to_string(), key),
        ]);
        crate::io::write_checkpoint(path, meta, &tensors).map_err(|e| ckpt(path, e))
    }

    /// Reads a cache written by [`EdgeCache::save`].
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] for an unreadable, truncated, modified or foreign file, or
    /// a tensor whose name is not an edge or whose shape is not one bridge of the key's length.
    pub fn load(path: &Path) -> Result<Self, DiffusionError> {
        let remake = "rebuild it with `g2sd loco cache build`";
        let (meta, tensors) = crate::io::read_checkpoint(path, EDGE_CACHE_FORMAT, remake)
            .map_err(|e| ckpt(path, e))?;
        let key: CacheKey = crate::io::meta_json(&meta, "key").map_err(|e| ckpt(path, e))?;
        let mut bridges = BTreeMap::new();
        for (name, shape, values) in tensors {
            let edge = name
                .split_once('-')
                .and_then(|(a, b)| Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?)));
            let Some(edge) = edge else {
                return Err(ckpt(path, format!("tensor {name:?} is not an edge `a-b`")));
            };
            if shape.len() != 3 || shape[0] != 1 || shape[1] != key.segment {
                return Err(ckpt(
                    path,
                    format!(
                        "edge {name} has shape {shape:?}, not one bridge of {} rows",
                        key.segment
                    ),
                ));
            }
            bridges.insert(edge, Tensor::from_vec(values, shape, &Device::Cpu)?);
        }
        Ok(Self {
            key,
            bridges,
            code_version: meta.get("code_version").cloned().unwrap_or_default(),
            content_hash: meta.get("content_hash").cloned().unwrap_or_default(),
        })
    }
}

fn ckpt(path: &Path, e: impl std::fmt::Display) -> DiffusionError {
    DiffusionError::Checkpoint {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}
