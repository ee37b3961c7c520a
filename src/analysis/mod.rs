//! Empirical checks of the paper's theory on the project's own models (paper appendix F and §5).
//!
//! - [`bridges`]: whether the denoiser's pinned segments behave like Brownian bridges.
//! - [`segments`]: Theorem 2's violation probability against the planner's, across `M`.
//! - [`manifold`]: kinematic residual and nearest-training-window distance of plans.
//! - [`rupture`]: the manifold-rupture dominance condition of Theorem 1 measured inside guided
//!   sampling: the force a safety operation applies against the learned score at the same state.
//! - [`denoiser`]: a trained Maze2D denoiser's held-out loss, denoising error and samples.
//! - [`studies`]: each of the four as a whole seeded study with its result record and table,
//!   shared by `g2sd analyze` and `g2sd reproduce`.

pub mod bridges;
pub mod denoiser;
pub mod manifold;
pub mod rupture;
pub mod segments;
pub mod studies;

pub use bridges::{
    BridgeReport, PairDiagnostics, SegmentPair, bridge_report, sample_segment_pairs,
};
pub use denoiser::{DenoiserCheck, DenoiserCheckConfig, check_denoiser};
pub use manifold::{
    IterateDistances, ManifoldStats, WindowBank, kinematic_residuals, manifold_stats,
};
pub use rupture::{
    EpisodeRupture, NormalComponents, NormalProxy, ProxyStats, ProxySummary, RuptureRecorder,
    RuptureSummary, StepForce, measure_rupture, record_forces, summarize_proxy, summarize_rupture,
};
pub use segments::{SegmentRow, expert_reference, sample_anchored_plans, segment_row};
pub use studies::{
    BridgesConfig, BridgesStudy, ManifoldConfig, ManifoldStudy, RuptureConfig, RuptureStudy,
    SegmentsConfig, SegmentsStudy, StudyError, bridges_study, manifold_study, rupture_study,
    segments_study,
};
