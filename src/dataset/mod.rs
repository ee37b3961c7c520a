//! The offline dataset: D4RL's `maze2d-*-v1` generator re-expressed in Rust, its file format
//! (safetensors with metadata), and summary statistics.
//!
//! The data is **one continuous trajectory**: the PD controller chases a random noisy goal, and
//! when it counts the goal as reached (or after 800 steps) a new goal is drawn without resetting
//! the ball. Rows are `observations` (x, y, vx, vy), `actions`, relabelled sparse `rewards`
//! (distance to the evaluation goal ≤ 0.5, from the same row's observation, as in the released
//! files), `terminals` (all false), `timeouts` (the controller's `done`), `infos/goal`,
//! `infos/qpos`, `infos/qvel` (the true simulator state) and `infos/contacts` (wall contacts of the
//! step taken from the row, an addition of this project). Every field is float32 except the flags.

mod file;
pub mod generator;
pub mod locomotion;
pub mod stats;

pub use file::{DATASET_FORMAT, Dataset, DatasetMeta};
pub use generator::{GeneratorConfig, generate};
pub use locomotion::{LOCOMOTION_FORMAT, LocomotionDataset, LocomotionMeta, PolicyShare};
pub use stats::DatasetStats;

/// Errors of the dataset stage.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// An I/O failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A file that is not a g2sd dataset, or is damaged.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// An impossible generator setting.
    #[error("invalid generator setting: {0}")]
    Config(String),
    /// The environment refused a state or action.
    #[error(transparent)]
    Env(#[from] crate::env::EnvError),
}
