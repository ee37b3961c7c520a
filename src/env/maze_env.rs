//! `maze2d-*-v1` episode semantics: reset distribution, fixed goal, sparse reward, time limit and
//! D4RL's normalised score.

use rand::Rng;
use rand_distr::StandardNormal;

use super::EnvError;
use super::layout::{Layout, LayoutName};
use super::physics::{Physics, State, is_free_position};

/// Reset and goal noise: `U(−0.1, 0.1)` per axis around the cell's integer point.
pub const CELL_NOISE: f64 = 0.1;
/// Reset velocity noise: `N(0, 1)·0.1` per axis.
pub const VELOCITY_NOISE: f64 = 0.1;
/// Sparse reward: 1 when the post-step position is within this distance of the goal.
pub const REWARD_RADIUS: f64 = 0.5;

/// Per layout: episode length and the `(ref_min, ref_max)` returns of D4RL's score normalisation
/// (D4RL `pointmaze/__init__.py` and `infos.py`, the sparse v1 datasets).
pub fn episode_constants(layout: LayoutName) -> (usize, f64, f64) {
    match layout {
        LayoutName::Large => (800, 6.7, 273.99),
        LayoutName::Medium => (600, 13.13, 277.39),
        LayoutName::Umaze => (300, 23.85, 161.86),
    }
}

/// D4RL's normalised score `(R − ref_min)/(ref_max − ref_min)` (papers report it ×100).
pub fn normalized_score(layout: LayoutName, episode_return: f64) -> f64 {
    let (_, lo, hi) = episode_constants(layout);
    (episode_return - lo) / (hi - lo)
}

/// One environment transition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvStep {
    /// The observation after the step.
    pub state: State,
    /// Sparse reward of the post-step position.
    pub reward: f64,
    /// Ball–wall contacts detected in this step.
    pub contacts: usize,
    /// Whether the time limit has been reached.
    pub truncated: bool,
}

/// The environment: physics, the fixed evaluation goal and the episode clock.
#[derive(Debug, Clone)]
pub struct MazeEnv {
    layout: Layout,
    physics: Physics,
    target: [f64; 2],
    state: State,
    t: usize,
    max_steps: usize,
}

impl MazeEnv {
    /// `maze2d-<layout>-v1`: goal at the layout's `'G'` cell, exactly, with no noise.
    pub fn new(layout: &Layout) -> Self {
        let goal = layout.goal_cell().unwrap_or((1, 1));
        let max_steps = layout.name().map_or(800, |name| episode_constants(name).0);
        Self {
            layout: layout.clone(),
            physics: Physics::new(layout),
            target: [goal.0 as f64, goal.1 as f64],
            state: State::default(),
            t: 0,
            max_steps,
        }
    }

    /// The physics in use.
    pub fn physics(&self) -> &Physics {
        &self.physics
    }

    /// The layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The current goal.
    pub fn target(&self) -> [f64; 2] {
        self.target
    }

    /// The current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Steps taken since the last reset.
    pub fn elapsed(&self) -> usize {
        self.t
    }

    /// D4RL's reset: a uniformly chosen reset cell plus `U(−0.1, 0.1)²`, velocity `N(0, 0.1²)²`.
    pub fn reset(&mut self, rng: &mut impl Rng) -> State {
        let cells = self.layout.reset_cells();
        let (r, c) = cells[rng.random_range(0..cells.len())];
        let pos = [
            r as f64 + rng.random_range(-CELL_NOISE..CELL_NOISE),
            c as f64 + rng.random_range(-CELL_NOISE..CELL_NOISE),
        ];
        let vel = [
            rng.sample::<f64, _>(StandardNormal) * VELOCITY_NOISE,
            rng.sample::<f64, _>(StandardNormal) * VELOCITY_NOISE,
        ];
        self.state = State::new(pos, vel);
        self.t = 0;
        self.state
    }

    /// Starts an episode from a given state.
    ///
    /// # Errors
    /// [`EnvError::NonFinite`] for NaN or infinite components; [`EnvError::OutOfMaze`] or
    /// [`EnvError::InWall`] when the ball would not fit there.
    pub fn reset_to(&mut self, state: State) -> Result<State, EnvError> {
        check_position(&self.layout, "start", state.pos)?;
        if !state.is_finite() {
            return Err(EnvError::NonFinite(format!(
                "start state {:?}",
                state.to_array()
            )));
        }
        self.state = state;
        self.t = 0;
        Ok(state)
    }

    /// D4RL's `set_target`: a uniformly chosen reset cell plus `U(−0.1, 0.1)²`.
    pub fn set_random_target(&mut self, rng: &mut impl Rng) -> [f64; 2] {
        let cells = self.layout.reset_cells();
        let (r, c) = cells[rng.random_range(0..cells.len())];
        self.target = [
            r as f64 + rng.random_range(-CELL_NOISE..CELL_NOISE),
            c as f64 + rng.random_range(-CELL_NOISE..CELL_NOISE),
        ];
        self.target
    }

    /// Sets the goal.
    pub fn set_target(&mut self, target: [f64; 2]) {
        self.target = target;
    }

    /// One step under `action` (clipped to `[−1, 1]²`).
    ///
    /// # Errors
    /// [`EnvError::NonFinite`] if an action component is NaN or infinite.
    pub fn step(&mut self, action: [f64; 2]) -> Result<EnvStep, EnvError> {
        if !action.iter().all(|a| a.is_finite()) {
            return Err(EnvError::NonFinite(format!("action {action:?}")));
        }
        let step = self.physics.step(self.state, action);
        self.state = step.state;
        self.t += 1;
        let d = (self.state.pos[0] - self.target[0]).hypot(self.state.pos[1] - self.target[1]);
        Ok(EnvStep {
            state: self.state,
            reward: f64::from(u8::from(d <= REWARD_RADIUS)),
            contacts: step.contacts,
            truncated: self.t >= self.max_steps,
        })
    }
}

/// Checks that a point lies in the maze with room for the ball.
///
/// # Errors
/// [`EnvError::NonFinite`], [`EnvError::OutOfMaze`] or [`EnvError::InWall`], naming `what`.
pub fn check_position(layout: &Layout, what: &str, pos: [f64; 2]) -> Result<(), EnvError> {
    if !pos.iter().all(|x| x.is_finite()) {
        return Err(EnvError::NonFinite(format!("{what} position {pos:?}")));
    }
    if layout.cell_at(pos).is_none() {
        let (lo, hi) = layout.extent();
        return Err(EnvError::OutOfMaze(format!(
            "{what} {pos:?} lies outside the maze's extent [{}, {}] × [{}, {}]",
            lo[0], hi[0], lo[1], hi[1]
        )));
    }
    if !is_free_position(layout, pos) {
        return Err(EnvError::InWall {
            what: what.to_string(),
            pos,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn resets_land_in_free_cells() {
        let layout = Layout::named(LayoutName::Large);
        let mut env = MazeEnv::new(&layout);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..1000 {
            let s = env.reset(&mut rng);
            assert!(is_free_position(&layout, s.pos), "{s:?}");
        }
        assert_eq!(env.target(), [7.0, 9.0]);
    }

    #[test]
    fn bad_starts_are_refused() {
        let mut env = MazeEnv::new(&Layout::named(LayoutName::Large));
        let e = env.reset_to(State::new([0.0, 0.0], [0.0; 2])).unwrap_err();
        assert!(e.to_string().contains("inside a wall"), "{e}");
        let e = env.reset_to(State::new([40.0, 1.0], [0.0; 2])).unwrap_err();
        assert!(e.to_string().contains("outside the maze"), "{e}");
        let e = env
            .reset_to(State::new([1.0, 1.0], [f64::NAN, 0.0]))
            .unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
        assert!(env.step([f64::NAN, 0.0]).is_err());
    }

    #[test]
    fn score_normalisation_matches_d4rl_constants() {
        assert!((normalized_score(LayoutName::Large, 273.99) - 1.0).abs() < 1e-15);
        assert_eq!(normalized_score(LayoutName::Large, 6.7), 0.0);
    }
}
