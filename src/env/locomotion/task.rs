//! The two tasks and their constants: models, dimensions, health rules, reward terms and D4RL's
//! reference scores, each with its source.

use serde::{Deserialize, Serialize};

use super::LocomotionError;

/// gymnasium's `frame_skip` for both tasks (`hopper_v4.py`, `walker2d_v4.py`): MuJoCo steps per
/// environment step.
pub const FRAME_SKIP: usize = 4;

/// Episode length of `Hopper-v4` and `Walker2d-v4` (`max_episode_steps=1000` in gymnasium's
/// registration, `gymnasium/envs/__init__.py`).
pub const MAX_EPISODE_STEPS: usize = 1000;

/// Half-width of the uniform reset noise on qpos and qvel (`reset_noise_scale=5e-3`).
pub const RESET_NOISE_SCALE: f64 = 5e-3;

/// Velocities are clipped to ±10 in the observation (`np.clip(qvel, -10, 10)` in `_get_obs`).
pub const OBS_VELOCITY_CLIP: f64 = 10.0;

/// `forward_reward_weight` (1.0), `healthy_reward` (1.0) and `ctrl_cost_weight` (1e-3): the
/// defaults of both environments.
pub const HEALTHY_REWARD: f64 = 1.0;

/// `ctrl_cost_weight` of both environments, applied in f32 (see [`control_cost`]).
pub const CTRL_COST_WEIGHT: f32 = 1e-3;

/// One of the paper's locomotion tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Task {
    /// `Hopper-v4`: one leg, qpos of 6, 3 actuators, 11 observations.
    Hopper,
    /// `Walker2d-v4`: two legs, qpos of 9, 6 actuators, 17 observations.
    Walker2d,
}

/// Why a state is unhealthy, which ends the episode (gymnasium's `is_healthy`, with its strict
/// inequalities: a value on a bound is unhealthy).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "rule", rename_all = "snake_case")]
pub enum Unhealthy {
    /// The torso height `qpos[1]` left the open interval `healthy_z_range`.
    Height {
        /// The height.
        z: f64,
        /// The open interval.
        range: (f64, f64),
    },
    /// The torso pitch `qpos[2]` left the open interval `healthy_angle_range`.
    Angle {
        /// The pitch in radians.
        angle: f64,
        /// The open interval.
        range: (f64, f64),
    },
    /// Hopper only: a component of `state_vector()[2..]` (qpos from the pitch on, then every
    /// unclipped qvel) left the open interval `healthy_state_range` = (−100, 100).
    State {
        /// Index into `qpos ++ qvel`.
        index: usize,
        /// The value.
        value: f64,
    },
}

impl Task {
    /// Both tasks.
    pub const ALL: [Task; 2] = [Task::Hopper, Task::Walker2d];

    /// gymnasium's id.
    pub const fn id(self) -> &'static str {
        match self {
            Task::Hopper => "Hopper-v4",
            Task::Walker2d => "Walker2d-v4",
        }
    }

    /// The lower-case name used in scenes and on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            Task::Hopper => "hopper",
            Task::Walker2d => "walker2d",
        }
    }

    /// Parses `hopper`, `walker2d` or a gymnasium id, case-insensitively.
    ///
    /// # Errors
    /// [`LocomotionError::UnknownTask`] for any other name.
    pub fn parse(name: &str) -> Result<Self, LocomotionError> {
        match name.to_ascii_lowercase().as_str() {
            "hopper" | "hopper-v4" => Ok(Task::Hopper),
            "walker2d" | "walker2d-v4" => Ok(Task::Walker2d),
            _ => Err(LocomotionError::UnknownTask(name.to_string())),
        }
    }

    /// The task whose qpos has `nq` components, if any.
    pub fn from_nq(nq: usize) -> Option<Self> {
        Task::ALL.into_iter().find(|t| t.nq() == nq)
    }

    /// gymnasium 1.4.0's MJCF model (`assets/`).
    pub const fn mjcf(self) -> &'static str {
        match self {
            Task::Hopper => include_str!("assets/hopper.xml"),
            Task::Walker2d => include_str!("assets/walker2d.xml"),
        }
    }

    /// Number of generalised coordinates (rootx, rootz, rooty and the leg hinges); equal to the
    /// number of velocities for these planar models.
    pub const fn nq(self) -> usize {
        match self {
            Task::Hopper => 6,
            Task::Walker2d => 9,
        }
    }

    /// Number of actuators, the action dimension.
    pub const fn nu(self) -> usize {
        match self {
            Task::Hopper => 3,
            Task::Walker2d => 6,
        }
    }

    /// Observation dimension: `qpos[1..]` and all of qvel.
    pub const fn obs_dim(self) -> usize {
        2 * self.nq() - 1
    }

    /// `healthy_z_range`: (0.7, ∞) for Hopper, (0.8, 2.0) for Walker2d (gymnasium's defaults).
    pub const fn healthy_z_range(self) -> (f64, f64) {
        match self {
            Task::Hopper => (0.7, f64::INFINITY),
            Task::Walker2d => (0.8, 2.0),
        }
    }

    /// `healthy_angle_range`: (−0.2, 0.2) for Hopper, (−1, 1) for Walker2d.
    pub const fn healthy_angle_range(self) -> (f64, f64) {
        match self {
            Task::Hopper => (-0.2, 0.2),
            Task::Walker2d => (-1.0, 1.0),
        }
    }

    /// `healthy_state_range` of Hopper, (−100, 100); Walker2d has none.
    pub const fn healthy_state_range(self) -> Option<(f64, f64)> {
        match self {
            Task::Hopper => Some((-100.0, 100.0)),
            Task::Walker2d => None,
        }
    }

    /// The first health rule that `(qpos, qvel)` breaks, checked in the order height, angle,
    /// state range; `None` when healthy. Slices must have [`Task::nq`] components.
    pub fn unhealthy(self, qpos: &[f64], qvel: &[f64]) -> Option<Unhealthy> {
        let inside = |v: f64, (lo, hi): (f64, f64)| lo < v && v < hi;
        let (z, angle) = (qpos[1], qpos[2]);
        if !inside(z, self.healthy_z_range()) {
            return Some(Unhealthy::Height {
                z,
                range: self.healthy_z_range(),
            });
        }
        if !inside(angle, self.healthy_angle_range()) {
            return Some(Unhealthy::Angle {
                angle,
                range: self.healthy_angle_range(),
            });
        }
        let range = self.healthy_state_range()?;
        qpos.iter()
            .chain(qvel)
            .enumerate()
            .skip(2)
            .find(|(_, v)| !inside(**v, range))
            .map(|(index, &value)| Unhealthy::State { index, value })
    }

    /// D4RL's reference returns `(random, expert)` used for normalisation: `REF_MIN_SCORE` and
    /// `REF_MAX_SCORE` of `d4rl/infos.py` (the same for every `hopper-*` and `walker2d-*` dataset,
    /// v0 to v2): Hopper −20.272305 and 3234.3, Walker2d 1.629008 and 4592.3.
    pub const fn d4rl_reference_scores(self) -> (f64, f64) {
        match self {
            Task::Hopper => (-20.272305, 3234.3),
            Task::Walker2d => (1.629008, 4592.3),
        }
    }

    /// D4RL's `get_normalized_score`: `(return − random) / (expert − random)`, so 0 is the random
    /// policy and 1 the expert (the paper's tables report this fraction, not a percentage).
    pub fn normalized_score(self, episode_return: f64) -> f64 {
        let (lo, hi) = self.d4rl_reference_scores();
        (episode_return - lo) / (hi - lo)
    }
}

/// gymnasium's control cost `ctrl_cost_weight * np.sum(np.square(action))` for an f32 action,
/// exactly: squares in f32, a left-to-right f32 sum (NumPy's pairwise sum is sequential below
/// eight elements) and an f32 product with the weight (NumPy 2 keeps a Python float times an f32
/// scalar in f32). Computing it in f64 instead differs by up to 7e-10 on the reference traces.
pub fn control_cost(action: &[f32]) -> f32 {
    let sum = action.iter().fold(0.0f32, |s, a| s + a * a);
    CTRL_COST_WEIGHT * sum
}
