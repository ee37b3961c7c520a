//! Hopper and Walker2d, the paper's locomotion benchmark (§6.2, appendix B.1), on MuJoCo 3.17.0
//! through the `mujoco-rs` crate. Compiled only with the `mujoco` cargo feature.
//!
//! # What this module reproduces
//!
//! The `Hopper-v4` and `Walker2d-v4` environments of gymnasium 1.x, step for step:
//!
//! - the MJCF models shipped with gymnasium 1.4.0 (`assets/`, MIT licence), RK4 with a 0.002 s
//!   timestep, four substeps per action (dt = 0.008 s), `mj_rnePostConstraint` after the substeps;
//! - observation `qpos[1..] ++ clip(qvel, −10, 10)` (11 values for Hopper, 17 for Walker2d);
//! - reward `Δx/dt + 1 − 0.001·Σaᵢ²`, the control cost in f32 as gymnasium computes it for its
//!   f32 actions (see [`control_cost`]);
//! - termination when unhealthy ([`Unhealthy`]), truncation after 1000 steps, and reset noise
//!   uniform in ±0.005 on every qpos and qvel component, drawn from a seeded ChaCha8 stream;
//! - D4RL's score normalisation ([`Task::normalized_score`]).
//!
//! The reference traces in `tests/data/locomotion/` (gymnasium 1.4 on MuJoCo 3.17.0) replay with
//! differences ≤ 1e-12 in every recorded quantity ([`replay()`]; in fact 0).
//!
//! # Where it departs from gymnasium
//!
//! Only in the random stream: resets draw their noise from ChaCha8 (the project's generator), not
//! NumPy's PCG64, so a seed gives the same distribution as gymnasium but not the same numbers.
//!
//! # Safety constraints
//!
//! [`RoofScene`]s hold the paper's roof limits (h_r = 1.4 for Walker2d, 1.6 for Hopper; 1.3 and
//! 1.5 in its ablations) with margin φ = h_r − torso height, optionally with bounds on the pose.

pub mod env;
pub mod render;
pub mod replay;
pub mod scene;
pub mod task;

pub use env::{LocomotionEnv, StepOutcome};
pub use render::{Pose, StickFigureOptions, poses_from_qpos, render_stick_figures};
pub use replay::{LocomotionReplay, replay, replay_table, trace_columns};
pub use scene::{BUILTIN_ROOF_SCENES, PoseBound, RoofScene};
pub use task::{Task, Unhealthy, control_cost};

use super::EnvError;

/// Errors of the locomotion environments: bad input, and a model MuJoCo refuses.
#[derive(Debug, thiserror::Error)]
pub enum LocomotionError {
    /// MuJoCo could not compile a model.
    #[error("MuJoCo could not load the {task} model: {message}")]
    Model {
        /// The task whose model failed.
        task: &'static str,
        /// MuJoCo's message.
        message: String,
    },
    /// A vector of the wrong length (an action, a qpos, a qvel).
    #[error("{what} has {got} components, {task} needs {expected}")]
    Shape {
        /// What was passed.
        what: &'static str,
        /// The task.
        task: &'static str,
        /// The length the task needs.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// NaN or infinity in an action or state.
    #[error("{0} is not finite; every action and state component must be a finite number")]
    NonFinite(String),
    /// A task name that is not Hopper or Walker2d.
    #[error("unknown locomotion task {0:?}; use hopper or walker2d")]
    UnknownTask(String),
    /// A scene file that is malformed or has impossible values.
    #[error("invalid locomotion scene: {0}")]
    Scene(String),
    /// A scene name that is not shipped.
    #[error(
        "unknown locomotion scene {name:?}; shipped scenes are {known}, or pass a path ending in .toml"
    )]
    UnknownScene {
        /// The name given.
        name: String,
        /// The shipped names.
        known: String,
    },
    /// A trace file that does not have the expected shape.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// Reading a trace failed (I/O or CSV shape).
    #[error(transparent)]
    Table(#[from] EnvError),
    /// An I/O failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Rendering failed.
    #[error("rendering failed: {0}")]
    Render(String),
}
