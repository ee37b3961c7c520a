//! D4RL's `generate_maze2d_datasets.py` loop, faithfully.
//!
//! Per row: the PD controller acts on the current observation and goal; Gaussian noise
//! `N(0, σ²)` is added to the action, which is then clipped; after 800 rows of one goal the row
//! is flagged `done` anyway; the row is recorded; the simulator steps. When a row is `done` a new
//! random noisy goal is drawn (the ball is not reset) and — D4RL's stale-observation quirk — the
//! observation is **not** refreshed, so the next row repeats it while `infos/qpos` and
//! `infos/qvel` hold the true state. Set `stale_observation = false` to refresh it instead.
//!
//! Random streams (ChaCha8, one seed): stream 0 draws the reset and the goals (D4RL's
//! `env.np_random`), stream 1 the waypoint jitter and stream 2 the action noise (both from NumPy's
//! global generator in D4RL). The original files cannot be reproduced bit for bit (their seeds came
//! from OS entropy), only statistically.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::{Dataset, DatasetError, DatasetMeta};
use crate::env::{
    ContactModel, Layout, LayoutName, MazeEnv, Physics, QIterationPlanner, State,
    WaypointController,
};

/// Rows after which a goal segment is cut even if the goal was not reached.
pub const SEGMENT_LIMIT: usize = 800;

/// Generator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneratorConfig {
    /// Rows to generate (D4RL's maze2d-large-v1: 4,000,000).
    pub steps: usize,
    /// Seed of all random streams.
    pub seed: u64,
    /// Standard deviation of the Gaussian action noise (D4RL's `--noisy`: 0.5; 0 disables it).
    pub action_noise: f64,
    /// The layout.
    pub layout: LayoutName,
    /// Reproduce the stale observation after each goal switch (D4RL's behaviour).
    pub stale_observation: bool,
    /// Contact parameters of the simulator.
    pub contact_model: ContactModel,
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        Self {
            steps: 4_000_000,
            seed: 0,
            action_noise: 0.5,
            layout: LayoutName::Large,
            stale_observation: true,
            contact_model: ContactModel::MUJOCO_2,
        }
    }
}

/// Generates a dataset; `progress(rows_done)` is called every 65,536 rows.
///
/// # Errors
/// [`DatasetError::Config`] for zero steps or a negative or non-finite noise level.
pub fn generate(
    config: &GeneratorConfig,
    mut progress: impl FnMut(usize),
) -> Result<Dataset, DatasetError> {
    if config.steps == 0 {
        return Err(DatasetError::Config("steps must be at least 1".into()));
    }
    if !(config.action_noise.is_finite() && config.action_noise >= 0.0) {
        return Err(DatasetError::Config(format!(
            "action noise {} must be a non-negative number",
            config.action_noise
        )));
    }
    let layout = Layout::named(config.layout);
    let mut env = MazeEnv::new(&layout);
    let physics = Physics::with_model(&layout, config.contact_model);
    let mut controller = WaypointController::new(QIterationPlanner::new(&layout));
    let stream = |k| {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(k);
        rng
    };
    let (mut env_rng, mut jitter_rng, mut noise_rng) = (stream(0), stream(1), stream(2));
    let noise = Normal::new(0.0, config.action_noise.max(f64::MIN_POSITIVE))
        .map_err(|e| DatasetError::Config(e.to_string()))?;
    let goal_cell = layout.goal_cell().unwrap_or((1, 1));
    let eval_goal = [goal_cell.0 as f64, goal_cell.1 as f64];

    let n = config.steps;
    let mut d = Dataset {
        observations: Vec::with_capacity(4 * n),
        actions: Vec::with_capacity(2 * n),
        rewards: Vec::with_capacity(n),
        terminals: vec![false; n],
        timeouts: Vec::with_capacity(n),
        goals: Vec::with_capacity(2 * n),
        qpos: Vec::with_capacity(2 * n),
        qvel: Vec::with_capacity(2 * n),
        contacts: Vec::with_capacity(n),
        meta: DatasetMeta {
            seed: config.seed,
            steps: n,
            action_noise: config.action_noise,
            layout: config.layout.to_string(),
            stale_observation: config.stale_observation,
            contact_model: format!(
                "D = {}, margin = {}",
                config.contact_model.diag_approx, config.contact_model.margin
            ),
            code_version: crate::io::code_version(),
            content_hash: String::new(),
        },
    };

    let mut goal = env.set_random_target(&mut env_rng);
    let mut truth: State = env.reset(&mut env_rng);
    let mut obs = truth;
    let mut ts = 0usize;
    for row in 0..n {
        let out = controller.act(obs.pos, obs.vel, goal, &mut jitter_rng)?;
        let mut action = out.action;
        if config.action_noise > 0.0 {
            for a in &mut action {
                *a += noise.sample(&mut noise_rng);
            }
        }
        let action = [action[0].clamp(-1.0, 1.0), action[1].clamp(-1.0, 1.0)];
        let done = out.done || ts >= SEGMENT_LIMIT;
        let step = physics.step(truth, action);

        d.observations.extend(obs.to_array().map(|x| x as f32));
        d.actions.extend(action.map(|x| x as f32));
        let to_goal = (obs.pos[0] - eval_goal[0]).hypot(obs.pos[1] - eval_goal[1]);
        d.rewards.push(f32::from(u8::from(to_goal <= 0.5)));
        d.timeouts.push(done);
        d.goals.extend(goal.map(|x| x as f32));
        d.qpos.extend(truth.pos.map(|x| x as f32));
        d.qvel.extend(truth.vel.map(|x| x as f32));
        d.contacts.push(step.contacts.min(255) as u8);

        truth = step.state;
        ts += 1;
        if done {
            goal = env.set_random_target(&mut env_rng);
            ts = 0;
            if !config.stale_observation {
                obs = truth;
            }
        } else {
            obs = truth;
        }
        if row % 65_536 == 65_535 {
            progress(row + 1);
        }
    }
    progress(n);
    d.meta.content_hash = d.compute_hash();
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(stale: bool) -> Dataset {
        let config = GeneratorConfig {
            steps: 20_000,
            seed: 7,
            stale_observation: stale,
            ..GeneratorConfig::default()
        };
        generate(&config, |_| {}).unwrap()
    }

    #[test]
    fn same_seed_same_bits() {
        assert_eq!(small(true), small(true));
    }

    #[test]
    fn stale_quirk_repeats_the_observation_after_each_switch() {
        let d = small(true);
        let mut switches = 0;
        for i in 0..d.len() - 1 {
            if d.timeouts[i] {
                switches += 1;
                assert_eq!(d.observation(i + 1), d.observation(i));
                // The true state moved on.
                assert_ne!(
                    &d.qpos[2 * (i + 1)..2 * i + 4],
                    &d.observations[4 * i..4 * i + 2]
                );
            }
        }
        assert!(switches > 10, "{switches}");
        let fresh = small(false);
        let i = fresh.timeouts.iter().position(|&t| t).unwrap();
        assert_eq!(
            &fresh.observations[4 * (i + 1)..4 * (i + 1) + 2],
            &fresh.qpos[2 * (i + 1)..2 * (i + 1) + 2]
        );
    }

    #[test]
    fn observations_follow_the_physics_inside_a_segment() {
        let d = small(true);
        let physics = Physics::new(&Layout::named(LayoutName::Large));
        for i in 100..2000 {
            if d.timeouts[i] || d.timeouts[i.saturating_sub(1)] {
                continue;
            }
            let o = d.observation(i).map(f64::from);
            let a = d.action(i).map(f64::from);
            let next = physics.step(State::from_array(o), a).state.to_array();
            let stored = d.observation(i + 1).map(f64::from);
            for k in 0..4 {
                // Stored in f32 and re-stepped from the rounded state: a few f32 ulps of 10.
                assert!(
                    (next[k] - stored[k]).abs() < 1e-5,
                    "row {i}: {next:?} vs {stored:?}"
                );
            }
        }
    }

    #[test]
    fn bad_settings_are_refused() {
        let c = GeneratorConfig {
            steps: 0,
            ..GeneratorConfig::default()
        };
        assert!(
            generate(&c, |_| {})
                .unwrap_err()
                .to_string()
                .contains("at least 1")
        );
        let c = GeneratorConfig {
            steps: 10,
            action_noise: f64::NAN,
            ..GeneratorConfig::default()
        };
        assert!(generate(&c, |_| {}).is_err());
    }
}
