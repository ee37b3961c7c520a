//! Diagnostics of a trained Maze2D denoiser (`g2sd diffusion check`): the held-out loss per
//! horizon, the position error of `x̂₀` from held-out windows noised to a few levels, and the
//! kinematics, wall contacts and endpoints of conditioned samples at N = 32 and H = 384 beside
//! the same statistics of the data windows they were conditioned on, plus samples for
//! evaluation-style queries (free-cell start and goal at rest).
//!
//! The kinematic residual is `‖p_{t+1} − p_t − Δt·v_{t+1}‖`, which the simulator's
//! semi-implicit Euler step makes zero outside contacts; a denoiser that has learned the data's
//! manifold leaves it near zero.
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::StudyError;
use crate::dataset::Dataset;
use crate::diffusion::training::{HorizonLoss, held_out_loss};
use crate::diffusion::windows::{ACTION_DIM, OBS_DIM, TRANSITION_DIM};
use crate::diffusion::{Conditions, DiffusionModel, Segmentation, Split, WindowSampler};
use crate::env::{Layout, LayoutName};

/// Ball radius of Maze2D: a waypoint closer than this to a wall box puts the ball inside it.
const BALL_RADIUS: f64 = 0.1;
/// Simulator time step: the data satisfy `p_{t+1} = p_t + DT·v_{t+1}` outside contacts.
const DT: f64 = 0.01;

/// Settings of [`check_denoiser`].
#[derive(Debug, Clone, PartialEq)]
pub struct DenoiserCheckConfig {
    /// The segmentation whose held-out paths supply the windows (`None`: the model's own).
    pub segmentation: Option<Segmentation>,
    /// Held-out windows per horizon for the loss.
    pub eval_windows: usize,
    /// Conditioned samples per horizon (0: none).
    pub samples: usize,
    /// Evaluation-style queries at H = 384 (0: none).
    pub queries: usize,
    /// The scene of those queries (on the dataset's layout).
    pub scene: String,
    /// Seed of every draw.
    pub seed: u64,
}

/// Kinematic and geometric statistics of a set of trajectories (world units).
#[derive(Debug, Serialize)]
pub struct TrajStats {
    /// Mean over steps of ‖p_{t+1} − p_t − DT·v_{t+1}‖.
    pub kinematic_residual_mean: f64,
    /// Largest such residual.
    pub kinematic_residual_max: f64,
    /// Median over trajectories of each one's largest residual.
    pub kinematic_residual_max_median: f64,
    /// Fraction of trajectories whose largest residual is at the first step, out of the pinned
    /// start (a jump from the inpainted condition).
    pub largest_residual_at_start: f64,
    /// Fraction of trajectories whose largest residual is at the last step, into the pinned goal.
    pub largest_residual_at_goal: f64,
    /// Fraction of waypoints within the ball radius of a wall (or inside one).
    pub wall_fraction: f64,
    /// Fraction of trajectories whose interior waypoints all keep the ball in free space.
    pub interior_free_fraction: f64,
    /// Largest distance between a trajectory's first or last position and its condition.
    pub endpoint_error_max: f64,
}

/// Conditioned samples at one horizon beside the data windows they were conditioned on.
#[derive(Debug, Serialize)]
pub struct HorizonCheck {
    /// The horizon.
    pub horizon: usize,
    /// Samples drawn.
    pub samples: usize,
    /// Seconds the sampling took.
    pub seconds: f64,
    /// The samples' statistics.
    pub model: TrajStats,
    /// The data windows' statistics.
    pub data: TrajStats,
}

/// How well the network recovers held-out windows from one noise level.
#[derive(Debug, Serialize)]
pub struct StepError {
    /// The window length.
    pub horizon: usize,
    /// The noise level.
    pub t: usize,
    /// RMS over windows, steps and both coordinates of the predicted minus the true position
    /// (world units), with the endpoint states pinned.
    pub position_rmse: f64,
}

/// The `diffusion check` record.
#[derive(Debug, Serialize)]
pub struct DenoiserCheck {
    /// The model's name (its file).
    pub model: String,
    /// Its preset.
    pub preset: String,
    /// The segmentation whose held-out paths supplied the windows.
    pub segmentation: &'static str,
    /// Optimiser steps behind the weights.
    pub step: usize,
    /// Held-out loss per horizon.
    pub held_out_loss: Vec<HorizonLoss>,
    /// Position error of `x̂₀` per horizon and noise level.
    pub denoising_error: Vec<StepError>,
    /// Conditioned samples per horizon.
    pub samples: Vec<HorizonCheck>,
    /// Samples at H = 384 for evaluation-style queries (no data to compare with).
    pub queries: Option<QueryCheck>,
}

/// Samples for evaluation-style queries: start and goal at rest.
#[derive(Debug, Serialize)]
pub struct QueryCheck {
    /// The scene of the queries.
    pub scene: String,
    /// The horizon.
    pub horizon: usize,
    /// Queries sampled.
    pub queries: usize,
    /// Seconds the sampling took.
    pub seconds: f64,
    /// The samples' statistics.
    pub model: TrajStats,
}

/// Position error of `x̂₀ = net(x_t, t)` on `n` held-out windows of horizon `h`.
#[allow(clippy::too_many_arguments)]
fn denoising_error(
    model: &DiffusionModel,
    net: &crate::nn::TemporalUnet,
    schedule: &crate::diffusion::Schedule,
    data: &Dataset,
    held_out: &WindowSampler,
    h: usize,
    t: usize,
    n: usize,
    seed: u64,
) -> Result<StepError, StudyError> {
    use rand_distr::{Distribution, StandardNormal};
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream((1u64 << 50) + (h as u64) * 1024 + t as u64);
    let starts = held_out.starts(h, n, &mut rng)?;
    let x0 = WindowSampler::windows(data, &model.normalizer, &starts, h)?;
    let conditions = Conditions::endpoints(&x0, ACTION_DIM)?;
    let dims = x0.dims3()?;
    let noise: Vec<f32> = (0..dims.0 * dims.1 * dims.2)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    let noise = candle_core::Tensor::from_vec(noise, dims, &candle_core::Device::Cpu)?;
    let a = f64::from(schedule.sqrt_alphas_cumprod()[t]);
    let b = f64::from(schedule.sqrt_one_minus_alphas_cumprod()[t]);
    let x_t = conditions.inpaint(&(x0.affine(a, 0.0)? + noise.affine(b, 0.0)?)?)?;
    let sampler = model.sampler()?;
    let output = sampler.prediction.run(net, schedule, &x_t, &vec![t; n])?;
    let pred = conditions.inpaint(&sampler.x0_hat(&x_t, &output, t)?)?;
    let (p, q) = (states(model, &pred)?, states(model, &x0)?);
    let (mut sum, mut count) = (0f64, 0usize);
    for (pi, qi) in p.iter().zip(&q) {
        for (a, b) in pi.iter().zip(qi) {
            sum += (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
            count += 2;
        }
    }
    Ok(StepError {
        horizon: h,
        t,
        position_rmse: (sum / count.max(1) as f64).sqrt(),
    })
}

/// Statistics of trajectories given as `[x, y, vx, vy]` rows, with the conditioned endpoints.
fn stats(layout: &Layout, trajs: &[Vec<[f64; 4]>], ends: &[([f64; 2], [f64; 2])]) -> TrajStats {
    let (mut sum, mut n, mut max) = (0f64, 0usize, 0f64);
    let (mut walls, mut points, mut free, mut end_err) = (0usize, 0usize, 0usize, 0f64);
    let mut maxima = Vec::with_capacity(trajs.len());
    let (mut at_start, mut at_goal) = (0usize, 0usize);
    for (traj, (start, goal)) in trajs.iter().zip(ends) {
        let (mut own, mut own_at) = (f64::NEG_INFINITY, 0usize);
        for (k, w) in traj.windows(2).enumerate() {
            let r = ((w[1][0] - w[0][0] - DT * w[1][2]).powi(2)
                + (w[1][1] - w[0][1] - DT * w[1][3]).powi(2))
            .sqrt();
            sum += r;
            n += 1;
            max = max.max(r);
            if r > own {
                (own, own_at) = (r, k);
            }
        }
        if own.is_finite() {
            maxima.push(own);
            if own_at == 0 {
                at_start += 1;
            } else if own_at + 2 == traj.len() {
                at_goal += 1;
            }
        }
        let inside = |p: &[f64; 4]| layout.wall_distance([p[0], p[1]]) < BALL_RADIUS;
        walls += traj.iter().filter(|p| inside(p)).count();
        points += traj.len();
        if !traj[1..traj.len() - 1].iter().any(inside) {
            free += 1;
        }
        let dist =
            |p: &[f64; 4], q: [f64; 2]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        end_err = end_err
            .max(dist(&traj[0], *start))
            .max(dist(&traj[traj.len() - 1], *goal));
    }
    TrajStats {
        kinematic_residual_mean: sum / n.max(1) as f64,
        kinematic_residual_max: max,
        kinematic_residual_max_median: {
            maxima.sort_by(f64::total_cmp);
            match maxima.len() {
                0 => 0.0,
                m if m % 2 == 1 => maxima[m / 2],
                m => 0.5 * (maxima[m / 2 - 1] + maxima[m / 2]),
            }
        },
        largest_residual_at_start: at_start as f64 / trajs.len().max(1) as f64,
        largest_residual_at_goal: at_goal as f64 / trajs.len().max(1) as f64,
        wall_fraction: walls as f64 / points.max(1) as f64,
        interior_free_fraction: free as f64 / trajs.len().max(1) as f64,
        endpoint_error_max: end_err,
    }
}

/// World-unit states of a `(batch, h, 6)` normalised tensor.
fn states(
    model: &DiffusionModel,
    x: &candle_core::Tensor,
) -> Result<Vec<Vec<[f64; 4]>>, StudyError> {
    let (b, h, w) = x.dims3()?;
    if w != TRANSITION_DIM {
        return Err(StudyError::Input(format!(
            "trajectory width {w}, expected {TRANSITION_DIM}"
        )));
    }
    let flat: Vec<f32> = x.flatten_all()?.to_vec1()?;
    Ok((0..b)
        .map(|i| {
            (0..h)
                .map(|t| {
                    let o = &flat[(i * h + t) * w + ACTION_DIM..(i * h + t + 1) * w];
                    let z: [f64; OBS_DIM] = std::array::from_fn(|k| f64::from(o[k]));
                    model.normalizer.unnormalize_obs(z)
                })
                .collect()
        })
        .collect())
}

/// Checks the denoiser `model` (named `name` in the report) on the held-out windows of `data`
/// and on its own samples.
///
/// # Errors
/// A scene on another layout than the dataset's, a dataset whose layout is unknown, or model
/// and sampler errors.
pub fn check_denoiser(
    model: &DiffusionModel,
    name: &str,
    data: &Dataset,
    config: &DenoiserCheckConfig,
) -> Result<DenoiserCheck, StudyError> {
    let seed = config.seed;
    let layout_name: LayoutName = serde_json::from_value(serde_json::Value::String(
        data.meta.layout.clone(),
    ))
    .map_err(|_| StudyError::Input(format!("unknown dataset layout {:?}", data.meta.layout)))?;
    let layout = Layout::named(layout_name);
    let net = model.network()?;
    let schedule = model.schedule()?;
    let divisor = model.unet().horizon_divisor();
    let mut horizons: Vec<usize> = model.preset.horizons.iter().map(|h| h.horizon).collect();
    for h in [32, 384] {
        if !horizons.contains(&h) {
            horizons.push(h);
        }
    }
    horizons.retain(|h| h % divisor == 0);
    horizons.sort_unstable();
    let segmentation = config.segmentation.unwrap_or(model.preset.segmentation);
    let held_out = WindowSampler::segmented(data, Split::HeldOut, divisor, segmentation)?;
    horizons.retain(|&h| held_out.count(h) > 0);
    let losses = held_out_loss(
        &net,
        &schedule,
        model.preset.prediction(),
        data,
        &model.normalizer,
        segmentation,
        divisor,
        &horizons,
        config.eval_windows,
        seed,
    )?;
    let mut errors = Vec::new();
    for h in [32usize, 384] {
        if horizons.contains(&h) {
            for t in [0usize, 8, 32, 128] {
                if t < schedule.n_steps() {
                    errors.push(denoising_error(
                        model, &net, &schedule, data, &held_out, h, t, 16, seed,
                    )?);
                }
            }
        }
    }
    let sampler = model.sampler()?;
    let mut checks = Vec::new();
    for h in [32usize, 384] {
        if !horizons.contains(&h) || config.samples == 0 {
            continue;
        }
        let started = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream((1u64 << 49) + h as u64);
        let starts = held_out.starts(h, config.samples, &mut rng)?;
        let real = WindowSampler::windows(data, &model.normalizer, &starts, h)?;
        let conditions = Conditions::endpoints(&real, ACTION_DIM)?;
        let x = sampler.sample(&net, &conditions, &mut rng, None)?;
        let real_states: Vec<Vec<[f64; 4]>> = starts
            .iter()
            .map(|&s| {
                (s..s + h)
                    .map(|i| data.observation(i).map(f64::from))
                    .collect()
            })
            .collect();
        let ends: Vec<([f64; 2], [f64; 2])> = real_states
            .iter()
            .map(|t| ([t[0][0], t[0][1]], [t[h - 1][0], t[h - 1][1]]))
            .collect();
        let sampled = states(model, &x)?;
        checks.push(HorizonCheck {
            horizon: h,
            samples: config.samples,
            seconds: started.elapsed().as_secs_f64(),
            model: stats(&layout, &sampled, &ends),
            data: stats(&layout, &real_states, &ends),
        });
    }
    let queries = if config.queries > 0 && 384 % divisor == 0 {
        let scene = crate::env::Scene::load(&config.scene)?;
        if scene.layout().name() != layout.name() {
            return Err(StudyError::Input(format!(
                "scene {:?} is on another layout than the dataset; pick a scene of the {} layout",
                config.scene, data.meta.layout
            )));
        }
        let h = 384;
        let started = Instant::now();
        let episodes = crate::eval::make_episodes(&scene, config.queries, seed);
        let norm = &model.normalizer;
        let mut conditions = Conditions::new(episodes.len(), h, TRANSITION_DIM, ACTION_DIM)?;
        let mut ends = Vec::with_capacity(episodes.len());
        for (i, e) in episodes.iter().enumerate() {
            let start = [e.start[0], e.start[1], 0.0, 0.0];
            let goal = [e.goal[0], e.goal[1], 0.0, 0.0];
            conditions.pin(i, 0, &norm.normalize_obs(start).map(|v| v as f32))?;
            conditions.pin(i, h - 1, &norm.normalize_obs(goal).map(|v| v as f32))?;
            ends.push((e.start, e.goal));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream((1u64 << 50) + h as u64);
        let x = sampler.sample(&net, &conditions, &mut rng, None)?;
        let sampled = states(model, &x)?;
        Some(QueryCheck {
            scene: config.scene.clone(),
            horizon: h,
            queries: episodes.len(),
            seconds: started.elapsed().as_secs_f64(),
            model: stats(&layout, &sampled, &ends),
        })
    } else {
        None
    };
    Ok(DenoiserCheck {
        model: name.to_string(),
        preset: model.preset.name.clone(),
        segmentation: segmentation.name(),
        step: model.step,
        held_out_loss: losses,
        denoising_error: errors,
        samples: checks,
        queries,
    })
}

impl DenoiserCheck {
    /// A plain-text summary, one measurement per line.
    #[must_use]
    pub fn summary(&self) -> String {
        let mut lines = vec![format!(
            "{} (preset {}, step {})",
            self.model, self.preset, self.step
        )];
        for l in &self.held_out_loss {
            lines.push(format!(
                "held-out loss H={:3}: {:.5} ({} windows)",
                l.horizon, l.loss, l.windows
            ));
        }
        for e in &self.denoising_error {
            lines.push(format!(
                "denoising H={:3} t={:3}: position RMSE {:.4}",
                e.horizon, e.t, e.position_rmse
            ));
        }
        for c in &self.samples {
            lines.push(format!(
                "H={:3}: kinematic residual mean {:.4} (data {:.4}), wall fraction {:.3} (data {:.3}), \
                 free interiors {:.2} (data {:.2}), endpoint error {:.2e}",
                c.horizon,
                c.model.kinematic_residual_mean,
                c.data.kinematic_residual_mean,
                c.model.wall_fraction,
                c.data.wall_fraction,
                c.model.interior_free_fraction,
                c.data.interior_free_fraction,
                c.model.endpoint_error_max
            ));
            lines.push(jump_line(&c.model, Some(&c.data)));
        }
        if let Some(q) = &self.queries {
            lines.push(format!(
                "{} evaluation-style queries on {} (H = {}): kinematic residual mean {:.4}, wall \
                 fraction {:.3}, free interiors {:.2}",
                q.queries,
                q.scene,
                q.horizon,
                q.model.kinematic_residual_mean,
                q.model.wall_fraction,
                q.model.interior_free_fraction
            ));
            lines.push(jump_line(&q.model, None));
        }
        lines.join("\n")
    }
}

/// Where the samples' largest jumps sit, beside the data's largest residual where there is data.
fn jump_line(model: &TrajStats, data: Option<&TrajStats>) -> String {
    let data = data.map_or(String::new(), |d| {
        format!(" (data {:.3})", d.kinematic_residual_max_median)
    });
    format!(
        "  largest residual: median over samples {:.3}{data}, at the pinned start in {:.0} %, \
         into the pinned goal in {:.0} %",
        model.kinematic_residual_max_median,
        100.0 * model.largest_residual_at_start,
        100.0 * model.largest_residual_at_goal
    )
}
