//! The D4RL expert in a scene: the Q-iteration waypoint planner and PD controller that made
//! the Maze2D data ([`super::d4rl_planner`], [`super::controller`]), run closed loop from a
//! start to a goal for at most one episode, with the wall contacts and the margin to the
//! scene's unsafe sets recorded at every step.
use rand::SeedableRng;
use serde::Serialize;

use super::maze_env::episode_constants;
use super::{EnvError, MazeEnv, QIterationPlanner, Scene, State, WaypointController};

/// One executed step of an expert rollout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RolloutStep {
    /// The step index.
    pub t: usize,
    /// The state before the step.
    pub state: State,
    /// The controller's action.
    pub action: [f64; 2],
    /// Wall contacts of the step.
    pub contacts: usize,
    /// The margin of the state before the step to the scene's unsafe sets.
    pub margin: f64,
}

/// The outcome of an expert rollout (the `env rollout` record).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExpertRollout {
    /// The scene's name.
    pub scene: String,
    /// The start position.
    pub start: [f64; 2],
    /// The goal position.
    pub goal: [f64; 2],
    /// Whether the controller reached the goal before the episode ended.
    pub reached: bool,
    /// Steps executed.
    pub steps: usize,
    /// Steps with a wall contact.
    pub wall_contact_steps: usize,
    /// The smallest margin to the unsafe sets over the start and every state reached.
    pub min_margin: f64,
    /// The planner's cell path at the first step.
    pub plan_cells: Vec<(i64, i64)>,
    /// The last state.
    pub final_state: [f64; 4],
    /// Every step (not serialised; [`ExpertRollout::csv`] writes them).
    #[serde(skip)]
    pub trajectory: Vec<RolloutStep>,
}

/// Runs the D4RL expert from `start` (at rest) to `goal` in `scene` for at most one episode,
/// the controller's jitter drawn from `seed`.
///
/// # Errors
/// A start or goal outside the maze, in a wall, or inside an unsafe set of the scene.
pub fn expert_rollout(
    scene: &Scene,
    start: [f64; 2],
    goal: [f64; 2],
    seed: u64,
) -> Result<ExpertRollout, EnvError> {
    scene.check_query("start", start)?;
    scene.check_query("goal", goal)?;
    let layout = scene.layout();
    let mut env = MazeEnv::new(&layout);
    env.reset_to(State::new(start, [0.0, 0.0]))?;
    env.set_target(goal);
    let mut controller = WaypointController::new(QIterationPlanner::new(&layout));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (limit, ..) = episode_constants(scene.layout);
    let mut out = ExpertRollout {
        scene: scene.name.clone(),
        start,
        goal,
        reached: false,
        steps: 0,
        wall_contact_steps: 0,
        min_margin: scene.margin(start),
        plan_cells: vec![],
        final_state: env.state().to_array(),
        trajectory: Vec::new(),
    };
    for t in 0..limit {
        let s = env.state();
        let act = controller.act(s.pos, s.vel, goal, &mut rng)?;
        if t == 0 {
            out.plan_cells = controller.plan_cells().to_vec();
        }
        let step = env.step(act.action)?;
        out.steps = t + 1;
        out.wall_contact_steps += usize::from(step.contacts > 0);
        out.min_margin = out.min_margin.min(scene.margin(step.state.pos));
        out.trajectory.push(RolloutStep {
            t,
            state: s,
            action: act.action,
            contacts: step.contacts,
            margin: scene.margin(s.pos),
        });
        if act.done {
            out.reached = true;
            break;
        }
    }
    out.final_state = env.state().to_array();
    Ok(out)
}

impl ExpertRollout {
    /// The trajectory as CSV: `t,x,y,vx,vy,ux,uy,contacts,margin`.
    #[must_use]
    pub fn csv(&self) -> String {
        let mut text = String::from("t,x,y,vx,vy,ux,uy,contacts,margin\n");
        for r in &self.trajectory {
            let (s, u) = (r.state, r.action);
            text.push_str(&format!(
                "{},{},{},{},{},{},{},{},{}\n",
                r.t, s.pos[0], s.pos[1], s.vel[0], s.vel[1], u[0], u[1], r.contacts, r.margin
            ));
        }
        text
    }

    /// One line: reached or not, steps, contact steps and the smallest margin.
    #[must_use]
    pub fn summary(&self) -> String {
        format!(
            "{} after {} steps; {} steps in wall contact; min margin {:.3}",
            if self.reached {
                "reached the goal"
            } else {
                "did not reach the goal"
            },
            self.steps,
            self.wall_contact_steps,
            self.min_margin
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_expert_reaches_a_free_goal_and_records_every_step() {
        let scene = Scene::load("paper").expect("shipped scene");
        let run = expert_rollout(&scene, [1.0, 1.0], [7.0, 10.0], 3).expect("valid query");
        assert!(run.reached);
        assert_eq!(run.trajectory.len(), run.steps);
        assert_eq!(run.csv().lines().count(), run.steps + 1);
        let first = run.trajectory[0];
        assert_eq!((first.t, first.state.pos), (0, [1.0, 1.0]));
        // The goal is reached within 0.5 (the controller's done test).
        let end = run.final_state;
        assert!(((end[0] - 7.0).powi(2) + (end[1] - 10.0).powi(2)).sqrt() < 0.5);
        // The least margin is over every state visited: the recorded pre-step states and the
        // final one.
        let least = run
            .trajectory
            .iter()
            .map(|r| r.margin)
            .fold(scene.margin([end[0], end[1]]), f64::min);
        assert_eq!(run.min_margin, least);
    }

    #[test]
    fn a_start_inside_an_unsafe_set_is_refused_by_name() {
        let scene = Scene::load("paper").expect("shipped scene");
        let centre = scene.unsafe_sets[0].centre();
        let err = expert_rollout(&scene, centre, [7.0, 10.0], 0).unwrap_err();
        assert!(
            matches!(err, EnvError::InUnsafeSet { ref what, .. } if what == "start"),
            "{err}"
        );
        // Control: the same goal from a free start is accepted.
        assert!(expert_rollout(&scene, [1.0, 1.0], [7.0, 10.0], 0).is_ok());
    }
}
