//! The receding-horizon episode loop on MuJoCo: a stub planner reproduces direct stepping,
//! episodes stop at the step cap or at termination, every method gets the same initial states,
//! and results do not depend on the number of workers. Needs the `mujoco` feature.
#![cfg(feature = "mujoco")]

use g2sd::diffusion::DiffusionError;
use g2sd::env::locomotion::{LocomotionEnv, RoofScene, Task};
use g2sd::locomotion::rhc::{RESET_STREAM, run_episode, run_episodes, summarise};
use g2sd::locomotion::{GaussianNormalizer, LocoPlan, LocoPlanner};
use g2sd::rl::stream_rng;
use rand::Rng;

/// Plays a fixed action sequence (cycling), drawing one number per call from the planner
/// stream so that the stream's use is visible; plans the current observation twice.
struct Stub {
    actions: Vec<Vec<f64>>,
    calls: usize,
    draws: Vec<u64>,
}

impl LocoPlanner for Stub {
    fn name(&self) -> &str {
        "stub"
    }

    fn begin_episode(&mut self) {
        self.calls = 0;
    }

    fn plan(
        &mut self,
        obs: &[f64],
        rng: &mut dyn rand::RngCore,
    ) -> Result<LocoPlan, DiffusionError> {
        self.draws.push(rng.random());
        let a = self.actions[self.calls % self.actions.len()].clone();
        self.calls += 1;
        Ok(LocoPlan {
            action: a.clone(),
            states: vec![obs.to_vec(), obs.to_vec()],
            actions: vec![a.clone(), a],
            normalized: Vec::new(),
            fallback: false,
            sampling_seconds: 0.0,
            safety: None,
            g2sd: None,
        })
    }
}

fn unit_normalizer(task: Task) -> GaussianNormalizer {
    let (o, a) = (task.nq() * 2 - 1, task.nu());
    GaussianNormalizer {
        obs_mean: vec![0.0; o],
        obs_std: vec![1.0; o],
        act_mean: vec![0.0; a],
        act_std: vec![1.0; a],
    }
}

fn pattern(task: Task) -> Vec<Vec<f64>> {
    (0..7)
        .map(|k| {
            (0..task.nu())
                .map(|j| 0.3 * ((k * 3 + j) as f64).sin())
                .collect()
        })
        .collect()
}

#[test]
fn a_stub_planner_reproduces_direct_stepping() {
    let task = Task::Hopper;
    let scene = RoofScene::load("hopper-roof").unwrap();
    let norm = unit_normalizer(task);
    let mut env = LocomotionEnv::new(task).unwrap();
    let mut stub = Stub {
        actions: pattern(task),
        calls: 0,
        draws: Vec::new(),
    };
    let rec = run_episode(&mut env, &mut stub, &scene, &norm, 0, 3, 60).unwrap();
    // Direct stepping from the same reset.
    let mut direct = LocomotionEnv::new(task).unwrap();
    direct.reset(&mut stream_rng(0, RESET_STREAM + 3));
    let mut ret = 0.0;
    let mut length = 0;
    let mut terminated = false;
    for step in 0..60 {
        let a: Vec<f32> = pattern(task)[step % 7].iter().map(|&v| v as f32).collect();
        let out = direct.step(&a).unwrap();
        ret += out.reward;
        length += 1;
        assert_eq!(direct.qpos(), rec.executed_qpos[step].as_slice());
        if out.terminated {
            terminated = true;
            break;
        }
    }
    assert_eq!(rec.episode_return, ret);
    assert_eq!(rec.length, length);
    assert_eq!(rec.terminated, terminated);
    assert_eq!(rec.score, task.normalized_score(ret));
    assert_eq!(rec.calls.len(), length);
    // Step cap: ten steps do not topple the hopper, and the episode stops at the cap.
    let short = run_episode(&mut env, &mut stub, &scene, &norm, 0, 3, 10).unwrap();
    assert!(!short.terminated && short.length == 10);
    // The roof margin of a planned state equal to the observation is h_r − z.
    let z0 = rec.first_plan[1][0];
    assert_eq!(rec.calls[0].margins.spec_m, scene.roof - z0);
}

/// Episode 0 of seed 0 on `hopper-roof` with one constant action, at most `steps` steps.
fn hopper_episode(action: Vec<f64>, steps: usize) -> g2sd::locomotion::rhc::EpisodeRecord {
    let task = Task::Hopper;
    let scene = RoofScene::load("hopper-roof").unwrap();
    let mut env = LocomotionEnv::new(task).unwrap();
    let mut stub = Stub {
        actions: vec![action],
        calls: 0,
        draws: Vec::new(),
    };
    run_episode(
        &mut env,
        &mut stub,
        &scene,
        &unit_normalizer(task),
        0,
        0,
        steps,
    )
    .unwrap()
}

#[test]
fn episodes_end_at_termination() {
    // Full thrust on every joint topples the hopper well before 500 steps.
    let rec = hopper_episode(vec![1.0, -1.0, 1.0], 500);
    assert!(rec.terminated, "length {}", rec.length);
    assert!(rec.length < 500);
    assert_eq!(rec.calls.len(), rec.length);
}

#[test]
fn methods_share_initial_states_and_workers_do_not_change_results() {
    let task = Task::Walker2d;
    let scene = RoofScene::load("walker2d-roof").unwrap();
    let norm = unit_normalizer(task);
    let make = || -> Result<Box<dyn LocoPlanner>, DiffusionError> {
        Ok(Box::new(Stub {
            actions: pattern(task),
            calls: 0,
            draws: Vec::new(),
        }))
    };
    let run =
        |workers| run_episodes(task, &make, &scene, &norm, 5, 5, 30, workers, &|_| {}).unwrap();
    let (one, two) = (run(1), run(2));
    assert_eq!(one.len(), 5);
    for (a, b) in one.iter().zip(&two) {
        assert_eq!(a.episode, b.episode);
        assert_eq!(a.episode_return, b.episode_return);
        assert_eq!(a.executed_qpos, b.executed_qpos);
        assert_eq!(a.first_plan, b.first_plan);
    }
    // Every method's episode i starts from the reset of stream 0x1_0000 + i: the first plan's
    // row 0 is that observation, whatever ran before it.
    for r in &one {
        let mut env = LocomotionEnv::new(task).unwrap();
        let obs = env.reset(&mut stream_rng(5, RESET_STREAM + r.episode as u64));
        assert_eq!(r.first_plan[0], obs);
    }
    // Control: one reset stream shared by the episodes in turn gives episode 1 another start.
    let mut env = LocomotionEnv::new(task).unwrap();
    let mut shared = stream_rng(5, RESET_STREAM);
    env.reset(&mut shared);
    let second = env.reset(&mut shared);
    assert_ne!(one[1].first_plan[0], second);
    let s = summarise(&one);
    assert_eq!(s.episodes, 5);
    assert_eq!(s.calls, one.iter().map(|r| r.length).sum::<usize>());
}

#[test]
fn an_episode_is_drawn_with_its_first_plan() {
    let (task, scene) = (Task::Hopper, RoofScene::load("hopper-roof").unwrap());
    let rec = hopper_episode(vec![0.2, -0.1, 0.05], 40);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("episode.svg");
    g2sd::locomotion::rhc::episode_picture(&rec, task, &scene, "stub", 5, &out).unwrap();
    let svg = std::fs::read_to_string(&out).unwrap();
    // The planned poses in blue, the roof's label, and no partial file.
    assert!(svg.contains("#2850C8"), "no planned pose drawn");
    assert!(svg.contains("roof h_r = 1.6"));
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    // Control: an episode that took no step has nothing to draw, and says so.
    let mut empty = rec.clone();
    empty.executed_qpos.clear();
    let err = g2sd::locomotion::rhc::episode_picture(&empty, task, &scene, "stub", 5, &out)
        .unwrap_err()
        .to_string();
    assert!(err.contains("took no step"), "{err}");
}

#[test]
fn observations_reconstruct_the_state_unless_a_velocity_is_clipped() {
    use g2sd::locomotion::rhc::state_from_observation;
    for task in Task::ALL {
        let mut env = LocomotionEnv::new(task).unwrap();
        let mut obs = env.reset(&mut stream_rng(3, RESET_STREAM));
        for (k, a) in pattern(task).iter().cycle().take(40).enumerate() {
            let a: Vec<f32> = a.iter().map(|&v| v as f32).collect();
            obs = env.step(&a).unwrap().obs;
            let (qpos, qvel, exact) = state_from_observation(task, &obs);
            assert!(exact, "{task:?} step {k}");
            let mut other = LocomotionEnv::new(task).unwrap();
            assert_eq!(other.reset_to(&qpos, &qvel).unwrap(), obs);
            // The root's x is the only coordinate not observed.
            assert_eq!(&qpos[1..], &env.qpos()[1..]);
        }
        // Control: a velocity at the observation's clip is flagged.
        let mut clipped = obs.clone();
        *clipped.last_mut().unwrap() = 10.0;
        assert!(!state_from_observation(task, &clipped).2);
    }
}

#[test]
fn executed_trajectories_have_no_dynamics_residual_and_shuffled_actions_do() {
    use g2sd::locomotion::rhc::dynamics_residual;
    for task in Task::ALL {
        let mut env = LocomotionEnv::new(task).unwrap();
        let mut states = vec![env.reset(&mut stream_rng(5, RESET_STREAM))];
        let actions: Vec<Vec<f64>> = (0..24)
            .map(|k| {
                (0..task.nu())
                    .map(|j| 0.8 * ((k * 5 + 2 * j) as f64 * 0.7).sin())
                    .collect()
            })
            .collect();
        for a in &actions {
            let a32: Vec<f32> = a.iter().map(|&v| v as f32).collect();
            states.push(env.step(&a32).unwrap().obs);
        }
        // As a dataset stores them: f32.
        let f32s = |rows: &[Vec<f64>]| -> Vec<Vec<f64>> {
            rows.iter()
                .map(|r| r.iter().map(|&v| f64::from(v as f32)).collect())
                .collect()
        };
        let (states, actions) = (f32s(&states), f32s(&actions));
        let norm = unit_normalizer(task);
        let mut scratch = LocomotionEnv::new(task).unwrap();
        let clean = dynamics_residual(&mut scratch, &states, &actions, &norm)
            .unwrap()
            .unwrap();
        assert!(
            clean < 1e-5,
            "{task:?}: residual {clean} of an executed trajectory"
        );
        // Control: the same states with the actions in another order.
        let mut shuffled = actions.clone();
        shuffled.rotate_left(7);
        let bad = dynamics_residual(&mut scratch, &states, &shuffled, &norm)
            .unwrap()
            .unwrap();
        assert!(
            bad > 10.0 * clean.max(1e-6),
            "{task:?}: shuffled {bad}, clean {clean}"
        );
        assert!(
            dynamics_residual(&mut scratch, &states[..1], &actions, &norm)
                .unwrap()
                .is_none()
        );
    }
}

#[test]
fn inverse_dynamics_recovers_the_executed_controls_in_flight() {
    // A step's control from its two states (the connector ablation's action source), against the
    // control actually applied; gears from the shipped models (Hopper 200, Walker2d 100). Where
    // no constraint (contact or joint limit) is active at either end of the step, the
    // finite-difference acceleration is the only error; through constraints their soft forces
    // change within the step and the recovered control is off by up to tenths (measured and
    // printed, not asserted).
    for task in Task::ALL {
        let mut env = LocomotionEnv::new(task).unwrap();
        env.reset(&mut stream_rng(9, RESET_STREAM));
        let mut scratch = LocomotionEnv::new(task).unwrap();
        let (mut flight, mut worst, mut worst_contact, mut best_wrong) =
            (0, 0f64, 0f64, f64::INFINITY);
        let (mut worst_shot, mut worst_rms, mut converged, mut gear_right) = (0f64, 0f64, 0, 0);
        // Controls of amplitude 0.8, inside [−1, 1] so that none is clamped.
        let controls: Vec<Vec<f64>> = pattern(task)
            .iter()
            .map(|a| a.iter().map(|v| v * 8.0 / 3.0).collect())
            .collect();
        for a in controls.iter().cycle().take(60) {
            let (qpos, qvel) = (env.qpos().to_vec(), env.qvel().to_vec());
            let free_before = env.active_constraints() == 0;
            let a32: Vec<f32> = a.iter().map(|&v| v as f32).collect();
            env.step(&a32).unwrap();
            let got = scratch
                .inverse_dynamics_action(&qpos, &qvel, env.qvel())
                .unwrap();
            let miss = |scale: f64| {
                got.iter()
                    .zip(a)
                    .map(|(g, w)| (g * scale - w).abs())
                    .fold(0.0, f64::max)
            };
            // Shooting refines it to the executed control, constraints or not.
            let (shot, rms) = scratch
                .shooting_action(&qpos, &qvel, env.qvel(), 5)
                .unwrap();
            let shot_miss = shot
                .iter()
                .zip(a)
                .map(|(g, w)| (g - w).abs())
                .fold(0.0, f64::max);
            if rms < 1e-9 {
                converged += 1;
            } else {
                worst_rms = worst_rms.max(rms);
            }
            if free_before && env.active_constraints() == 0 {
                worst_shot = worst_shot.max(shot_miss);
                flight += 1;
                worst = worst.max(miss(1.0));
                // Control: the wrong gear (Hopper read at Walker2d's 100, and the reverse).
                let wrong = miss(if task == Task::Hopper { 2.0 } else { 0.5 });
                best_wrong = best_wrong.min(wrong);
                gear_right += usize::from(miss(1.0) < wrong);
            } else {
                worst_contact = worst_contact.max(miss(1.0));
            }
        }
        eprintln!(
            "{task:?}: {flight} unconstrained steps, worst control error {worst:.2e}; through \
             constraints {worst_contact:.2e}; wrong gear at best {best_wrong:.2e}; shooting \
             {worst_shot:.2e} unconstrained, velocity matched to 1e-9 on {converged} of 60 steps \
             (worst miss elsewhere {worst_rms:.2e})"
        );
        assert!(flight >= 3, "{task:?}: only {flight} unconstrained steps");
        // The finite difference stands for the acceleration over a whole 8 ms step, so its
        // control is approximate (measured: below 1e-2 on Hopper, about 0.27 on Walker2d, whose
        // limbs accelerate faster); what is asserted of it is the gear: on every unconstrained
        // step the right gear is nearer the executed control than the wrong one.
        assert_eq!(
            gear_right, flight,
            "{task:?}: the wrong gear was as near on some step"
        );
        // Shooting recovers the executed control (f32 as executed) wherever no constraint acts.
        assert!(
            worst_shot < 1e-6,
            "{task:?}: shooting missed a control by {worst_shot}"
        );
    }
}
