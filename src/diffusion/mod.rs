//! Denoising diffusion over trajectories, as in Diffuser's `GaussianDiffusion`: the cosine noise
//! schedule, the training loss with inpainted conditions, Adam with an exponential moving average
//! of the weights, and a batched reverse (DDPM) sampler with inpainting and per-step hooks.
//!
//! The forward process is `q(x_t | x₀) = N(√ᾱ_t·x₀, (1 − ᾱ_t)·I)` for `t = 0 … T−1`; the network
//! predicts `x̂₀` (Diffuser's Maze2D setting, clamped to `[−1, 1]`) or, optionally, the noise. One
//! reverse step draws `x_{t−1} ~ N(μ̃_t(x̂₀, x_t), σ̃²_t·I)` from the closed-form posterior
//! `q(x_{t−1} | x_t, x₀)` with `x̂₀` in place of `x₀`. Conditioning is pure inpainting: pinned state
//! entries are overwritten after every step.
//!
//! Departures from the original: every batch item may carry its own conditions (the original repeats
//! one set over the batch); noise and diffusion steps come from the caller's seeded generator, drawn
//! in a fixed order, so samples are reproducible bit for bit whatever the thread count; a
//! [`StepHook`] may inspect or replace each proposed `x_{t−1}` before inpainting (the place where
//! SafeDiffuser's safety operation sits). The ε-prediction loss inpaints the conditions into the
//! prediction as the original does, so pinned entries compare the condition with the noise there.

pub(crate) mod checkpoint;
mod conditions;
mod experts;
mod filter;
pub mod guide;
pub mod presets;
mod sampler;
mod schedule;
mod trainer;
pub mod training;
pub mod windows;

pub use checkpoint::{CurvePoint, DiffusionModel, MODEL_FORMAT, STATE_FORMAT};
pub use conditions::Conditions;
pub use experts::NoiseLevelExperts;
pub use filter::{SafetyFilter, SafetyStats};
pub use guide::{GradScale, Guidance, Guide};
pub use presets::{DiffusionPreset, HorizonBatch, LrDecay};
pub use sampler::{
    Denoiser, Prediction, Sampler, Sharded, StepHook, StepView, per_step_column, sampler_gaussian,
};
pub use schedule::{Schedule, cosine_alpha_bar_f64, cosine_betas_f64};
pub use trainer::{
    Batch, LossWeighting, TrainConfig, Trainer, diffusion_loss, first_action_weights,
};
pub use training::{TrainSummary, TrainingEvent, TrainingRun};
pub use windows::{ACTION_DIM, Segmentation, Split, TrajectoryNormalizer, WindowSampler};

use crate::nn::NnError;

/// Errors of the `diffusion` module.
#[derive(Debug, thiserror::Error)]
pub enum DiffusionError {
    /// The schedule needs at least one step.
    #[error("a diffusion schedule needs at least one step, got {0}")]
    NoSteps(usize),
    /// Tensors or conditions whose shapes do not fit together.
    #[error("{0}")]
    Shape(String),
    /// A condition outside the trajectory.
    #[error(
        "condition for item {item} at time {time}: {problem}; items are 0..{batch}, times 0..{horizon}"
    )]
    Condition {
        /// Batch item.
        item: usize,
        /// Time index.
        time: usize,
        /// What is wrong.
        problem: String,
        /// Batch size.
        batch: usize,
        /// Horizon.
        horizon: usize,
    },
    /// An option, a model pairing or a setting out of range (the message names it and the fix).
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A checkpoint that cannot be written or read: missing, truncated, foreign or modified.
    #[error("{path}: {message}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A sampler step hook (a safety operation) failed.
    #[error("{0}")]
    Hook(String),
    /// An error from the network.
    #[error(transparent)]
    Nn(#[from] NnError),
    /// An error from candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
