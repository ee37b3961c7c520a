//! Off-policy reinforcement learning for the locomotion benchmark: TD3 agents that produce the
//! "medium" and "expert" policies behind the medium-expert datasets, and the state-value estimate
//! `V_RL(s)` fitted on those datasets (the locomotion edge cost of the paper's appendix A).
//!
//! # What this module implements
//!
//! - [`Td3`]: Twin Delayed DDPG (Fujimoto, van Hoof & Meger, *Addressing Function Approximation
//!   Error in Actor-Critic Methods*, ICML 2018) with the settings of the paper's reference code:
//!   twin critics and the smaller of their targets, target-policy smoothing noise `N(0, 0.2)`
//!   clipped to ±0.5, actor and target updates every second critic update, Polyak averaging with
//!   τ = 0.005, γ = 0.99, exploration noise `N(0, 0.1)`, 256-256 ReLU networks, Adam at 3e-4,
//!   batches of 256, 25 000 uniformly random steps before learning, a replay buffer of 10⁶
//!   transitions. A time-limit truncation is not a terminal state: its target bootstraps.
//! - [`Trainer`]: the environment loop of the reference code (one update per environment step),
//!   with an evaluation every `eval_every` steps whose mean return and D4RL-normalised score form
//!   the training curve, and a resumable training state ([`TrainingState`]).
//! - [`Policy`]: the trained actor as a safetensors file with its provenance and curve.
//! - [`fit_value`]: a state-value network regressed on a dataset's discounted returns.
//!
//! TD3 is used rather than SAC because its policy is deterministic, so a saved policy has one
//! action per state and its evaluation needs no sampling, and because it has no temperature to
//! tune; the medium-expert data's diversity comes from explicit action noise at collection time.
//!
//! # Where it departs from the reference code
//!
//! Randomness: every draw comes from ChaCha8 streams derived from one seed ([`streams`]), never
//! from candle's generator, so the same seed gives the same bits. Networks are initialised with
//! PyTorch's default distributions ([`crate::nn::ParamStore`]) but from these streams.
//!
//! The environment side is the [`Environment`] trait; Hopper and Walker2d implement it with the
//! `mujoco` cargo feature (`LocomotionTask`), while the algorithm builds and is tested without
//! MuJoCo.

#[cfg(feature = "mujoco")]
mod collect;
mod file;
#[cfg(feature = "mujoco")]
mod locomotion;
mod policy;
mod replay;
mod stats;
mod td3;
mod train;
mod value;

pub use crate::nn::Mlp;
#[cfg(feature = "mujoco")]
pub use collect::{CollectConfig, collect_medium_expert};
#[cfg(feature = "mujoco")]
pub use locomotion::LocomotionTask;
pub use policy::{POLICY_FORMAT, Policy};
pub use replay::{Batch, ReplayBuffer};
pub use stats::{EvalSummary, mean_interval, student_t_quantile};
pub use td3::{Td3, Td3Config, UpdateReport};
pub use train::{
    CurvePoint, RunEvent, RunFiles, RunSchedule, STATE_FORMAT, StepReport, Trainer, TrainingState,
    beside, evaluate, run_to,
};
pub use value::{
    VALUE_FORMAT, ValueConfig, ValueFit, ValueFunction, discounted_returns, fit_value,
};

use rand_chacha::ChaCha8Rng;

/// The ChaCha8 streams of one seed, one per purpose: every random draw of training, evaluation
/// and data collection comes from one of them.
pub mod streams {
    /// Network initialisation (actor, then critics).
    pub const INIT: u64 = 0;
    /// Environment resets during training.
    pub const RESET: u64 = 1;
    /// Random start actions and exploration noise.
    pub const EXPLORATION: u64 = 2;
    /// Replay-buffer minibatch indices.
    pub const SAMPLING: u64 = 3;
    /// Target-policy smoothing noise.
    pub const SMOOTHING: u64 = 4;
    /// Evaluation resets: every evaluation of a run starts from the same states.
    pub const EVALUATION: u64 = 5;
    /// Resets of dataset collection.
    pub const COLLECT_RESET: u64 = 6;
    /// Action noise of dataset collection.
    pub const COLLECT_NOISE: u64 = 7;
    /// Value-fit initialisation.
    pub const VALUE_INIT: u64 = 8;
    /// Value-fit minibatches.
    pub const VALUE_SAMPLING: u64 = 9;
}

/// The generator of `seed` on `stream`.
pub fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    use rand::SeedableRng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// One environment step as the agents see it.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvStep {
    /// The observation after the step.
    pub obs: Vec<f64>,
    /// The reward of the step.
    pub reward: f64,
    /// The new state is terminal (its value is zero).
    pub terminated: bool,
    /// The episode was cut by a time limit (the new state is not terminal).
    pub truncated: bool,
}

/// A continuous-control task with actions in `[−1, 1]^act_dim`.
pub trait Environment {
    /// A name recorded in checkpoints (gymnasium's id for Hopper and Walker2d).
    fn name(&self) -> String;
    /// Observation dimension.
    fn obs_dim(&self) -> usize;
    /// Action dimension; every component lies in `[−1, 1]`.
    fn act_dim(&self) -> usize;
    /// Starts an episode from the task's reset distribution; returns the first observation.
    fn reset(&mut self, rng: &mut ChaCha8Rng) -> Vec<f64>;
    /// Takes one step.
    ///
    /// # Errors
    /// [`RlError::Env`] when the environment refuses the action.
    fn step(&mut self, action: &[f32]) -> Result<EnvStep, RlError>;
    /// The task's normalised score of an episode return (D4RL's for Hopper and Walker2d).
    fn normalized_score(&self, episode_return: f64) -> f64;
}

/// Errors of the `rl` module.
#[derive(Debug, thiserror::Error)]
pub enum RlError {
    /// A setting out of range.
    #[error("invalid setting: {0}")]
    Config(String),
    /// Inputs whose shapes do not fit together.
    #[error("{0}")]
    Shape(String),
    /// The environment refused an action or state.
    #[error("environment: {0}")]
    Env(String),
    /// A file that cannot be written or read: missing, truncated, foreign or modified.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A network error.
    #[error(transparent)]
    Nn(#[from] crate::nn::NnError),
    /// A tensor error.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
