//! Empirical checks of the paper's theory on the project's own models (paper appendix F and §5).
//!
//! - [`rupture`]: the manifold-rupture dominance condition of Theorem 1 measured inside guided
//!   sampling: the force a safety operation applies against the learned score at the same state.

pub mod rupture;

pub use rupture::{EpisodeRupture, RuptureRecorder, RuptureSummary, StepForce, summarize_rupture};
