//! Empirical checks of the paper's theory on the project's own models (paper appendix F and §5).
//!
//! - [`bridges`]: whether the denoiser's pinned segments behave like Brownian bridges.
//! - [`rupture`]: the manifold-rupture dominance condition of Theorem 1 measured inside guided
//!   sampling: the force a safety operation applies against the learned score at the same state.

pub mod bridges;
pub mod rupture;

pub use bridges::{
    BridgeReport, PairDiagnostics, SegmentPair, bridge_report, sample_segment_pairs,
};
pub use rupture::{
    EpisodeRupture, RuptureRecorder, RuptureSummary, StepForce, measure_rupture, summarize_rupture,
};
