//! The receding-horizon episode loop of the locomotion benchmark (locomotion specification §4)
//! and its metrics (§7). Needs the `mujoco` feature.
//!
//! **Protocol.** Episode `i` starts from `LocomotionEnv::reset` on `stream_rng(seed, 0x1_0000 +
//! i)`, the same for every method; its planner calls draw from `stream_rng(seed, 0x2_0000 + i)`
//! in order. Each step plans once from the current observation (replanning every step) and
//! executes the plan's first action, cast to `f32`, unclipped (MuJoCo clamps the control; the
//! fraction of clamped components is recorded). An episode ends after `max_steps` steps (500, the
//! paper's) or at termination. The roof is not physical: violations are counted, not enforced.
//!
//! **Workers.** `workers` threads (one per core), worker `w` running episodes `i ≡ w (mod
//! workers)` with its own environment and planner and serial kernels, so an episode's result is
//! a function of the checkpoints, the seed and `i` alone, whatever the thread count.

use std::time::Instant;

use super::GaussianNormalizer;
use super::planner::{LocoPlan, LocoPlanner};
use super::roof_filter::VELOCITY_WEIGHT;
use crate::diffusion::DiffusionError;
use crate::env::locomotion::task::OBS_VELOCITY_CLIP;
use crate::env::locomotion::{LocomotionEnv, RoofScene, Task};
use crate::rl::stream_rng;

pub use super::records::{CallRecord, EpisodeRecord, PlanMargins, RunSummary, summarise};

/// Stream offset of episode resets.
pub const RESET_STREAM: u64 = 0x1_0000;
/// Stream offset of the planner's draws.
pub const PLANNER_STREAM: u64 = 0x2_0000;
/// Episode length of the paper's protocol (SafeDiffuser's `max_episode_length`).
pub const PAPER_MAX_STEPS: usize = 500;

/// The margins of `plan` under `scene`, with the denoiser's normaliser for the normalised forms.
pub fn plan_margins(plan: &LocoPlan, scene: &RoofScene, norm: &GaussianNormalizer) -> PlanMargins {
    let nq = scene.task.nq();
    let (mu_z, sd_z) = (norm.obs_mean[0], norm.obs_std[0]);
    let (mu_v, sd_v) = (norm.obs_mean[nq], norm.obs_std[nq]);
    let h_n = (scene.roof - mu_z) / sd_z;
    let mut m = PlanMargins {
        spec_m: f64::INFINITY,
        spec_n: f64::INFINITY,
        spec_c: f64::INFINITY,
        phi: f64::INFINITY,
    };
    for s in plan.states.iter().skip(1) {
        let z = s[0];
        m.spec_m = m.spec_m.min(scene.roof - z);
        let z_n = (z - mu_z) / sd_z;
        let vz_n = (s[nq] - mu_v) / sd_v;
        m.spec_c = m.spec_c.min(h_n - z_n - VELOCITY_WEIGHT * vz_n);
        let (qpos, _, _) = state_from_observation(scene.task, s);
        m.phi = m.phi.min(scene.margin(&qpos));
    }
    m.spec_n = m.spec_m / sd_z;
    m
}

/// Runs episode `i` of `seed` with `planner` on `env` under `scene`.
///
/// # Errors
/// Planner errors (with the episode and step named), environment errors.
pub fn run_episode(
    env: &mut LocomotionEnv,
    planner: &mut dyn LocoPlanner,
    scene: &RoofScene,
    norm: &GaussianNormalizer,
    seed: u64,
    i: usize,
    max_steps: usize,
) -> Result<EpisodeRecord, DiffusionError> {
    let task = env.task();
    let mut obs = env.reset(&mut stream_rng(seed, RESET_STREAM + i as u64));
    let mut rng = stream_rng(seed, PLANNER_STREAM + i as u64);
    planner.begin_episode();
    let mut rec = EpisodeRecord {
        episode: i,
        episode_return: 0.0,
        score: 0.0,
        length: 0,
        terminated: false,
        executed_min_margin: f64::INFINITY,
        steps_above_roof: 0,
        clamped_fraction: 0.0,
        calls: Vec::new(),
        first_plan: Vec::new(),
        executed_qpos: Vec::new(),
        first_plan_actions: Vec::new(),
        first_plan_residual: None,
    };
    let mut clamped = 0usize;
    let mut components = 0usize;
    for step in 0..max_steps {
        let started = Instant::now();
        let plan = planner.plan(&obs, &mut rng).map_err(|e| {
            DiffusionError::Hook(format!(
                "{} at episode {i}, step {step}: {e}",
                planner.name()
            ))
        })?;
        let seconds = started.elapsed().as_secs_f64();
        rec.calls.push(CallRecord {
            step,
            seconds,
            plan_len: plan.states.len(),
            margins: plan_margins(&plan, scene, norm),
            fallback: plan.fallback,
            safety: plan.safety,
            g2sd: plan.g2sd.clone(),
        });
        if step == 0 {
            rec.first_plan = plan.states.clone();
            rec.first_plan_actions = plan.actions.clone();
        }
        let action: Vec<f32> = plan.action.iter().map(|&a| a as f32).collect();
        clamped += action.iter().filter(|a| a.abs() > 1.0).count();
        components += action.len();
        let out = env.step(&action).map_err(|e| {
            DiffusionError::Hook(format!("environment at episode {i}, step {step}: {e}"))
        })?;
        rec.episode_return += out.reward;
        rec.length = step + 1;
        let margin = scene.roof - env.torso_height();
        rec.executed_min_margin = rec.executed_min_margin.min(margin);
        if margin < 0.0 {
            rec.steps_above_roof += 1;
        }
        rec.executed_qpos.push(env.qpos().to_vec());
        obs = out.obs;
        if out.terminated {
            rec.terminated = true;
            break;
        }
    }
    rec.score = task.normalized_score(rec.episode_return);
    // The episode is over, so its environment may be reset for the residual.
    rec.first_plan_residual =
        dynamics_residual(env, &rec.first_plan, &rec.first_plan_actions, norm)?;
    rec.clamped_fraction = clamped as f64 / components.max(1) as f64;
    Ok(rec)
}

/// The simulator state behind an observation: `qpos = [0, obs[..nq−1]]` (the root's x does
/// not enter the observation, nor the dynamics) and `qvel = obs[nq−1..]`. The flag is false when
/// a velocity sits at the observation's clip (±10), where the true velocity may be larger and the
/// state is not exactly reconstructible.
pub fn state_from_observation(task: Task, obs: &[f64]) -> (Vec<f64>, Vec<f64>, bool) {
    let nq = task.nq();
    let qpos: Vec<f64> = std::iter::once(0.0)
        .chain(obs[..nq - 1].iter().copied())
        .collect();
    let qvel = obs[nq - 1..].to_vec();
    let exact = qvel.iter().all(|v| v.abs() < OBS_VELOCITY_CLIP);
    (qpos, qvel, exact)
}

/// The dynamics residual of a plan (§7.5): for each planned pair `(s_k, a_k, s_{k+1})`, the
/// environment is reset to `s_k` ([`state_from_observation`]) and stepped with `a_k` (cast to
/// `f32`, as executed), and the RMS over components of `(obs − s_{k+1})/σ` (the denoiser's
/// normaliser) is taken; the residual is its mean over pairs. A kinematically and dynamically
/// consistent plan gives about 0. `None` for a plan of fewer than two rows.
///
/// # Errors
/// [`DiffusionError::Hook`] for a state or action the environment refuses (non-finite).
pub fn dynamics_residual(
    env: &mut LocomotionEnv,
    states: &[Vec<f64>],
    actions: &[Vec<f64>],
    norm: &GaussianNormalizer,
) -> Result<Option<f64>, DiffusionError> {
    let pairs = states.len().min(actions.len() + 1).saturating_sub(1);
    if pairs == 0 {
        return Ok(None);
    }
    let task = env.task();
    let fail = |e: crate::env::locomotion::LocomotionError| {
        DiffusionError::Hook(format!("dynamics residual: {e}"))
    };
    let mut total = 0.0;
    for k in 0..pairs {
        let (qpos, qvel, _) = state_from_observation(task, &states[k]);
        env.reset_to(&qpos, &qvel).map_err(fail)?;
        let a: Vec<f32> = actions[k].iter().map(|&v| v as f32).collect();
        let out = env.step(&a).map_err(fail)?;
        let sq: f64 = out
            .obs
            .iter()
            .zip(&states[k + 1])
            .zip(&norm.obs_std)
            .map(|((o, s), sd)| ((o - s) / sd).powi(2))
            .sum();
        total += (sq / out.obs.len() as f64).sqrt();
    }
    Ok(Some(total / pairs as f64))
}

/// Runs episodes `0 … episodes − 1` on `workers` threads, each with its own environment and a
/// planner from `make_planner`, episodes `i ≡ w (mod workers)` on worker `w`; `on_done` is called
/// as each episode finishes. Results are in episode order and independent of `workers`.
///
/// # Errors
/// The first error of any episode.
#[allow(clippy::too_many_arguments)]
pub fn run_episodes<'p>(
    task: Task,
    make_planner: &(dyn Fn() -> Result<Box<dyn LocoPlanner + 'p>, DiffusionError> + Sync),
    scene: &RoofScene,
    norm: &GaussianNormalizer,
    seed: u64,
    episodes: usize,
    max_steps: usize,
    workers: usize,
    on_done: &(dyn Fn(&EpisodeRecord) + Sync),
) -> Result<Vec<EpisodeRecord>, DiffusionError> {
    let workers = workers.clamp(1, episodes.max(1));
    let results: Vec<Result<Vec<EpisodeRecord>, DiffusionError>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                s.spawn(move || {
                    crate::nn::serial_kernels(|| {
                        let mut env = LocomotionEnv::new(task)
                            .map_err(|e| DiffusionError::Hook(e.to_string()))?;
                        let mut planner = make_planner()?;
                        let mut out = Vec::new();
                        for i in (w..episodes).step_by(workers) {
                            let r = run_episode(
                                &mut env,
                                planner.as_mut(),
                                scene,
                                norm,
                                seed,
                                i,
                                max_steps,
                            )?;
                            on_done(&r);
                            out.push(r);
                        }
                        Ok(out)
                    })
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("an episode worker panicked"))
            .collect()
    });
    let mut all = Vec::with_capacity(episodes);
    for r in results {
        all.extend(r?);
    }
    all.sort_by_key(|r| r.episode);
    Ok(all)
}

/// Draws an episode as stick figures under its scene's roof (`out`: `.png` or `.svg`): about
/// `poses` executed poses spread over the episode (orange, older paler) and the first call's plan
/// (blue) every fourth row. A planned row holds the observation, which omits the root's x; it is
/// integrated from the planned forward velocity (`x₀ = 0`, the reset's position to within
/// 0.005 m), so the plan is drawn where it would carry the body.
///
/// # Errors
/// [`DiffusionError::Hook`] for an empty episode or a drawing failure.
pub fn episode_picture(
    record: &EpisodeRecord,
    task: Task,
    scene: &RoofScene,
    title: &str,
    poses: usize,
    out: &std::path::Path,
) -> Result<(), DiffusionError> {
    use crate::env::locomotion::{StickFigureOptions, poses_from_qpos, render_stick_figures};
    let fail = |e: crate::env::locomotion::LocomotionError| DiffusionError::Hook(e.to_string());
    if record.executed_qpos.is_empty() {
        return Err(DiffusionError::Hook(format!(
            "episode {} took no step: nothing to draw",
            record.episode
        )));
    }
    let nq = task.nq();
    let dt = LocomotionEnv::new(task).map_err(fail)?.dt();
    let every = record.executed_qpos.len().div_ceil(poses.max(1));
    let executed: Vec<Vec<f64>> = record
        .executed_qpos
        .iter()
        .step_by(every)
        .cloned()
        .collect();
    let mut x = 0.0;
    let mut planned = Vec::new();
    for (k, row) in record.first_plan.iter().enumerate() {
        if k % 4 == 0 {
            planned.push(
                std::iter::once(x)
                    .chain(row[..nq - 1].iter().copied())
                    .collect(),
            );
        }
        x += row[nq - 1] * dt;
    }
    let options = StickFigureOptions {
        width: 900,
        title: title.to_string(),
        roof: Some(scene.roof),
        planned: poses_from_qpos(task, &planned).map_err(fail)?,
    };
    let executed = poses_from_qpos(task, &executed).map_err(fail)?;
    render_stick_figures(&executed, &options, out).map_err(fail)
}
