//! Hopper and Walker2d as [`Environment`]s (feature `mujoco`).

use rand_chacha::ChaCha8Rng;

use super::{EnvStep, Environment, RlError};
use crate::env::locomotion::{LocomotionEnv, LocomotionError, Task};

/// A locomotion environment seen by the agents: gymnasium's observation, reward, termination and
/// 1000-step truncation, scored with D4RL's normalisation.
#[derive(Debug)]
pub struct LocomotionTask {
    env: LocomotionEnv,
}

impl LocomotionTask {
    /// The task's environment.
    ///
    /// # Errors
    /// [`LocomotionError::Model`] if MuJoCo refuses the model.
    pub fn new(task: Task) -> Result<Self, LocomotionError> {
        Ok(Self {
            env: LocomotionEnv::new(task)?,
        })
    }

    /// The underlying environment (for its simulator state).
    pub fn inner(&self) -> &LocomotionEnv {
        &self.env
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.env.task()
    }
}

impl Environment for LocomotionTask {
    fn name(&self) -> String {
        self.env.task().id().to_string()
    }

    fn obs_dim(&self) -> usize {
        self.env.task().obs_dim()
    }

    fn act_dim(&self) -> usize {
        self.env.task().nu()
    }

    fn reset(&mut self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        self.env.reset(rng)
    }

    fn step(&mut self, action: &[f32]) -> Result<EnvStep, RlError> {
        let out = self
            .env
            .step(action)
            .map_err(|e| RlError::Env(e.to_string()))?;
        Ok(EnvStep {
            obs: out.obs,
            reward: out.reward,
            terminated: out.terminated,
            truncated: out.truncated,
        })
    }

    fn normalized_score(&self, episode_return: f64) -> f64 {
        self.env.task().normalized_score(episode_return)
    }
}
