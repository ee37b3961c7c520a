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

use serde::{Deserialize, Serialize};

use super::GaussianNormalizer;
use super::planner::{LocoPlan, LocoPlanner};
use crate::diffusion::DiffusionError;
use crate::env::locomotion::{LocomotionEnv, RoofScene, Task};
use crate::rl::stream_rng;

/// Stream offset of episode resets.
pub const RESET_STREAM: u64 = 0x1_0000;
/// Stream offset of the planner's draws.
pub const PLANNER_STREAM: u64 = 0x2_0000;
/// Episode length of the paper's protocol (SafeDiffuser's `max_episode_length`).
pub const PAPER_MAX_STEPS: usize = 500;

/// Margins of one plan's planned states (rows 1 … end; row 0 is the conditioned observation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanMargins {
    /// `min (h_r − z)` in metres.
    pub spec_m: f64,
    /// `spec_m / σ_z`, the paper's unit.
    pub spec_n: f64,
    /// SafeDiffuser's C-spec `min (h_n − z_n − 0.1·vz_n)`, normalised.
    pub spec_c: f64,
    /// The scene's full margin φ (roof and pose bounds), in metres.
    pub phi: f64,
}

/// The margins of `plan` under `scene`, with the denoiser's normaliser for the normalised forms.
pub fn plan_margins(
    plan: &LocoPlan,
    scene: &RoofScene,
    norm: &GaussianNormalizer,
    nq: usize,
) -> PlanMargins {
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
        m.spec_c = m.spec_c.min(h_n - z_n - 0.1 * vz_n);
        let qpos: Vec<f64> = std::iter::once(0.0)
            .chain(s[..nq - 1].iter().copied())
            .collect();
        m.phi = m.phi.min(scene.margin(&qpos));
    }
    m.spec_n = m.spec_m / sd_z;
    m
}

/// What one planning call recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CallRecord {
    /// Environment step of the call.
    pub step: usize,
    /// Wall time of the call, seconds.
    pub seconds: f64,
    /// Rows of the plan.
    pub plan_len: usize,
    /// Margins of its planned states.
    pub margins: PlanMargins,
    /// Whether the call fell back.
    pub fallback: bool,
}

/// One episode under one planner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Episode index.
    pub episode: usize,
    /// Sum of rewards.
    pub episode_return: f64,
    /// D4RL-normalised score of the return.
    pub score: f64,
    /// Steps taken.
    pub length: usize,
    /// Whether it ended by termination (an unhealthy state).
    pub terminated: bool,
    /// The minimum executed roof margin `h_r − qpos[1]` over the states after each step, metres.
    pub executed_min_margin: f64,
    /// Steps whose resulting torso height was above the roof.
    pub steps_above_roof: usize,
    /// Fraction of executed action components outside `[−1, 1]` (clamped by MuJoCo).
    pub clamped_fraction: f64,
    /// Per-call records.
    pub calls: Vec<CallRecord>,
    /// The first call's planned observations (the paper's plotted plan).
    pub first_plan: Vec<Vec<f64>>,
    /// The executed qpos after each step (for pictures).
    pub executed_qpos: Vec<Vec<f64>>,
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
    let nq = task.nq();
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
            margins: plan_margins(&plan, scene, norm, nq),
            fallback: plan.fallback,
        });
        if step == 0 {
            rec.first_plan = plan.states.clone();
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
    rec.clamped_fraction = clamped as f64 / components.max(1) as f64;
    Ok(rec)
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

/// The aggregate metrics of one (method, scene) run (§7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Episodes.
    pub episodes: usize,
    /// Mean score.
    pub score_mean: f64,
    /// Population standard deviation of the scores (SafeDiffuser's `np.std`).
    pub score_std: f64,
    /// 95 % Student-t interval of the mean score.
    pub score_interval: (f64, f64),
    /// Mean episode length.
    pub mean_length: f64,
    /// Episodes ended by termination.
    pub terminated: usize,
    /// The paper's Safety-SPEC: the minimum over episodes of the first call's `spec_n`.
    pub spec_first: f64,
    /// The minimum `spec_n` over every call.
    pub spec_all: f64,
    /// The minimum C-spec over every call (normalised).
    pub spec_c_all: f64,
    /// Fraction of calls whose plan rises above the roof (`spec_m < 0`).
    pub calls_above_roof: f64,
    /// Fraction of episodes whose executed torso rose above the roof.
    pub episodes_violating: f64,
    /// The minimum executed margin, metres.
    pub executed_min_margin: f64,
    /// Mean time of each episode's first call (the paper's protocol), seconds.
    pub first_call_seconds: f64,
    /// Median time over all calls, seconds.
    pub median_call_seconds: f64,
    /// Calls that fell back.
    pub fallback_calls: usize,
    /// Calls in all.
    pub calls: usize,
}

/// Aggregates episode records.
pub fn summarise(records: &[EpisodeRecord]) -> RunSummary {
    let scores: Vec<f64> = records.iter().map(|r| r.score).collect();
    let n = scores.len().max(1) as f64;
    let mean = scores.iter().sum::<f64>() / n;
    let std = (scores.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / n).sqrt();
    let (_, interval) = if scores.len() > 1 {
        crate::rl::mean_interval(&scores)
    } else {
        (mean, (mean, mean))
    };
    let calls: Vec<&CallRecord> = records.iter().flat_map(|r| &r.calls).collect();
    let min = |it: &mut dyn Iterator<Item = f64>| it.fold(f64::INFINITY, f64::min);
    let mut times: Vec<f64> = calls.iter().map(|c| c.seconds).collect();
    times.sort_by(f64::total_cmp);
    let median = if times.is_empty() {
        f64::NAN
    } else if times.len() % 2 == 1 {
        times[times.len() / 2]
    } else {
        0.5 * (times[times.len() / 2 - 1] + times[times.len() / 2])
    };
    RunSummary {
        episodes: records.len(),
        score_mean: mean,
        score_std: std,
        score_interval: interval,
        mean_length: records.iter().map(|r| r.length as f64).sum::<f64>() / n,
        terminated: records.iter().filter(|r| r.terminated).count(),
        spec_first: min(&mut records
            .iter()
            .filter_map(|r| r.calls.first())
            .map(|c| c.margins.spec_n)),
        spec_all: min(&mut calls.iter().map(|c| c.margins.spec_n)),
        spec_c_all: min(&mut calls.iter().map(|c| c.margins.spec_c)),
        calls_above_roof: calls.iter().filter(|c| c.margins.spec_m < 0.0).count() as f64
            / calls.len().max(1) as f64,
        episodes_violating: records.iter().filter(|r| r.steps_above_roof > 0).count() as f64 / n,
        executed_min_margin: min(&mut records.iter().map(|r| r.executed_min_margin)),
        first_call_seconds: records
            .iter()
            .filter_map(|r| r.calls.first())
            .map(|c| c.seconds)
            .sum::<f64>()
            / n,
        median_call_seconds: median,
        fallback_calls: calls.iter().filter(|c| c.fallback).count(),
        calls: calls.len(),
    }
}
