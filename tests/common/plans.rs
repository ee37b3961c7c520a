//! Plans shared by the planner and refinement tests: the D4RL controller's own trajectory, and a
//! one-segment plan around a list of states.

use g2sd::env::{Layout, LayoutName, MazeEnv, QIterationPlanner, State, WaypointController};
use g2sd::planners::{AnchorGrounding, PhaseTimings, Plan};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A one-segment plan through `states`, anchored at its first and last state.
pub fn plan_of(states: Vec<[f64; 4]>) -> Plan {
    Plan {
        segment_starts: vec![0],
        anchors: vec![states[0], *states.last().unwrap()],
        states,
        route: None,
        timings: PhaseTimings::default(),
        safety: None,
        grounding: AnchorGrounding::None,
        refinement: None,
        endpoint_anchors: Default::default(),
        free_velocity_anchors: Vec::new(),
        skipped_anchors: Vec::new(),
    }
}

/// The positions and velocities the D4RL controller actually drives from `start` to `goal`: a
/// dynamically feasible plan.
pub fn expert_plan(start: [f64; 2], goal: [f64; 2]) -> Vec<[f64; 4]> {
    let layout = Layout::named(LayoutName::Large);
    let mut env = MazeEnv::new(&layout);
    env.reset_to(State::new(start, [0.0, 0.0])).unwrap();
    let mut ctrl = WaypointController::new(QIterationPlanner::new(&layout));
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut states = vec![env.state().to_array()];
    for _ in 0..800 {
        let s = env.state();
        let out = ctrl.act(s.pos, s.vel, goal, &mut rng).unwrap();
        states.push(env.step(out.action).unwrap().state.to_array());
        if out.done {
            break;
        }
    }
    states
}
