//! The latent transition graph of G2SD (paper §4.1–4.2, appendices A and C).
//!
//! Nodes are the codes of a state discretisation (the VQ-VAE's codebook indices). A directed edge
//! `(zᵢ, zⱼ)` exists when the dataset holds a pair `(s_h, s_{h+N})` inside one continuous stretch
//! with `E(s_h) = zᵢ` and `E(s_{h+N}) = zⱼ`; the pair counts give `P(zⱼ | zᵢ)`. The edge weight is
//! `W = λ_dist·‖pos(D(zᵢ)) − pos(D(zⱼ))‖ + λ_prob·(−ln P(zⱼ | zᵢ))` with `D` the decoder's
//! prototype. Stretches are the dataset's goal segments (rows up to and including each `timeouts`
//! row), so no pair spans the stale observation D4RL writes after a goal switch.
//!
//! Scene-dependent statistics (the worst safety margin of each node's member states, and of the
//! dataset windows supporting each edge) are computed per scene by [`LatentGraph::annotate`] and
//! stored in the graph file, so pruning and routing need no dataset.

mod build;
pub mod prune;
pub mod route;
pub mod view;

pub use build::{
    DEFAULT_SUPPORTS_PER_EDGE, Edge, GRAPH_FORMAT, GraphConfig, LatentGraph, NodeStats,
    SceneAnnotation, scene_hash,
};
pub use prune::{PruneConfig, PrunePolicy, SafeGraph};
pub use route::{NoRoute, Route, RouteQuery, dijkstra, yen_k_shortest};
pub use view::{EdgeSelection, EdgeView, GraphView, NodeView};

/// Errors of the graph stage.
#[derive(Debug, thiserror::Error)]
pub enum GraphError {
    /// An I/O failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A file that is not a g2sd graph, or does not match its inputs.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// Inputs that do not fit together.
    #[error("{0}")]
    Mismatch(String),
    /// A scene the graph has no statistics for.
    #[error(
        "the graph has no statistics for scene {0:?}; run `g2sd graph annotate` with that scene"
    )]
    SceneNotAnnotated(String),
    /// The environment refused a query.
    #[error(transparent)]
    Env(#[from] crate::env::EnvError),
}
