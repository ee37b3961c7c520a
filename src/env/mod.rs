//! The D4RL Maze2D environment without MuJoCo: layouts, physics, scenes (unsafe sets), the D4RL
//! waypoint planner and PD controller, and the episode semantics of `maze2d-large-v1`.
//!
//! Everything is in the **qpos frame**: a state is `(x, y, vx, vy)` with x the row direction and y
//! the column direction of the layout string, as D4RL observes it.

pub mod controller;
pub mod d4rl_planner;
pub mod free_space;
pub mod layout;
#[cfg(feature = "mujoco")]
pub mod locomotion;
pub mod maze_env;
pub mod physics;
pub mod render;
pub mod rollout;
pub mod scene;
pub mod trace;

pub use controller::{ControlOutput, Jitter, WaypointController};
pub use d4rl_planner::{GridCell, QIterationPlanner, gridify};
pub use free_space::{FEASIBILITY_STEP, FreeSpace};
pub use layout::{Cell, Layout, LayoutName, WallBox};
pub use maze_env::{MazeEnv, check_position, normalized_score};
pub use physics::{ContactModel, Physics, State, Step};
pub use rollout::{ExpertRollout, RolloutStep, expert_rollout};
pub use scene::{Scene, UnsafeSet};

/// Errors of the environment module: bad input, always with what was wrong and how to fix it.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A layout string that cannot be a maze.
    #[error("invalid layout: {0}")]
    Layout(String),
    /// A scene that is malformed or has impossible values.
    #[error("invalid scene: {0}")]
    Scene(String),
    /// A scene name that is not shipped.
    #[error("unknown scene {name:?}; shipped scenes are {known}, or pass a path ending in .toml")]
    UnknownScene {
        /// The name given.
        name: String,
        /// The shipped names.
        known: String,
    },
    /// A position outside the maze grid.
    #[error("outside the maze: {0}")]
    OutOfMaze(String),
    /// A position inside a wall or too close to one for the ball.
    #[error(
        "{what} {pos:?} is inside a wall or closer than the ball's radius to one; choose a point in a free cell"
    )]
    InWall {
        /// Which point ("start", "goal", ...).
        what: String,
        /// The point.
        pos: [f64; 2],
    },
    /// A point inside an unsafe set of the scene.
    #[error(
        "{what} {pos:?} has safety margin {margin:.4} < 0 in scene {scene:?}; choose a point outside its unsafe sets"
    )]
    InUnsafeSet {
        /// Which point.
        what: String,
        /// The point.
        pos: [f64; 2],
        /// Its margin.
        margin: f64,
        /// The scene's name.
        scene: String,
    },
    /// NaN or infinity where a finite number is needed.
    #[error("{0} is not finite; every state and action component must be a finite number")]
    NonFinite(String),
    /// A trace or plan file that does not have the expected shape.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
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
