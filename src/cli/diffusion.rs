//! `g2sd train diffusion` and `g2sd diffusion check`: train the trajectory denoiser with periodic,
//! resumable checkpoints, and check a trained one on held-out data and on its own samples.
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use g2sd::dataset::Dataset;
use g2sd::diffusion::training::{HorizonLoss, held_out_loss};
use g2sd::diffusion::windows::{ACTION_DIM, OBS_DIM, TRANSITION_DIM};
use g2sd::diffusion::{Conditions, DiffusionModel, Segmentation, Split, WindowSampler};
use g2sd::env::{Layout, LayoutName};

use super::args::emit;

/// Ball radius of Maze2D: a waypoint closer than this to a wall box puts the ball inside it.
const BALL_RADIUS: f64 = 0.1;
/// Simulator time step: the data satisfy `p_{t+1} = p_t + DT·v_{t+1}` outside contacts.
const DT: f64 = 0.01;

/// Diffusion-model commands.
#[derive(Debug, Subcommand)]
pub enum DiffusionCmd {
    /// Check a trained model: held-out loss, and the kinematics, wall contacts and endpoints of
    /// conditioned samples at N = 32 and H = 384 against the data's own.
    Check(CheckArgs),
}

/// Arguments of `diffusion check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// Model file.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Dataset (safetensors); its held-out stretches supply the windows.
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Samples per horizon.
    #[arg(long, default_value_t = 4)]
    samples: usize,
    /// Held-out windows per horizon for the loss.
    #[arg(long, default_value_t = 256)]
    eval_windows: usize,
    /// Seed of windows, diffusion steps and noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Segmentation whose held-out paths supply the windows (goal-stretch or d4rl-target)
    /// [default: the model's own]; give the same one to compare two models on the same windows.
    #[arg(long, value_parser = parse_segmentation)]
    segmentation: Option<Segmentation>,
    /// Evaluation-style queries at H = 384: start and goal at rest at positions drawn as the
    /// benchmark draws them (free cells of `--scene`, a quarter per distance band), unlike the
    /// held-out windows, whose endpoints are real moving states (0: none).
    #[arg(long, default_value_t = 8)]
    queries: usize,
    /// Scene of the evaluation-style queries.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
}

fn parse_segmentation(text: &str) -> Result<Segmentation, String> {
    [Segmentation::GoalStretch, Segmentation::D4rlTarget]
        .into_iter()
        .find(|s| s.name() == text)
        .ok_or_else(|| format!("unknown segmentation {text:?}; choose goal-stretch or d4rl-target"))
}

/// Kinematic and geometric statistics of a set of trajectories (world units).
#[derive(Debug, Serialize)]
struct TrajStats {
    /// Mean over steps of ‖p_{t+1} − p_t − DT·v_{t+1}‖.
    kinematic_residual_mean: f64,
    /// Largest such residual.
    kinematic_residual_max: f64,
    /// Median over trajectories of each one's largest residual.
    kinematic_residual_max_median: f64,
    /// Fraction of trajectories whose largest residual is at the first step, out of the pinned
    /// start (a jump from the inpainted condition).
    largest_residual_at_start: f64,
    /// Fraction of trajectories whose largest residual is at the last step, into the pinned goal.
    largest_residual_at_goal: f64,
    /// Fraction of waypoints within the ball radius of a wall (or inside one).
    wall_fraction: f64,
    /// Fraction of trajectories whose interior waypoints all keep the ball in free space.
    interior_free_fraction: f64,
    /// Largest distance between a trajectory's first or last position and its condition.
    endpoint_error_max: f64,
}

#[derive(Debug, Serialize)]
struct HorizonCheck {
    horizon: usize,
    samples: usize,
    seconds: f64,
    model: TrajStats,
    data: TrajStats,
}

/// How well the network recovers held-out windows from one noise level.
#[derive(Debug, Serialize)]
struct StepError {
    horizon: usize,
    t: usize,
    /// RMS over windows, steps and both coordinates of the predicted minus the true position
    /// (world units), with the endpoint states pinned.
    position_rmse: f64,
}

#[derive(Debug, Serialize)]
struct CheckReport {
    model: String,
    preset: String,
    /// The segmentation whose held-out paths supplied the windows.
    segmentation: &'static str,
    step: usize,
    held_out_loss: Vec<HorizonLoss>,
    denoising_error: Vec<StepError>,
    samples: Vec<HorizonCheck>,
    /// Samples at H = 384 for evaluation-style queries (no data to compare with).
    queries: Option<QueryCheck>,
}

/// Samples for evaluation-style queries: start and goal at rest.
#[derive(Debug, Serialize)]
struct QueryCheck {
    scene: String,
    horizon: usize,
    queries: usize,
    seconds: f64,
    model: TrajStats,
}

/// Position error of `x̂₀ = net(x_t, t)` on `n` held-out windows of horizon `h`.
#[allow(clippy::too_many_arguments)]
fn denoising_error(
    model: &DiffusionModel,
    net: &g2sd::nn::TemporalUnet,
    schedule: &g2sd::diffusion::Schedule,
    data: &Dataset,
    held_out: &WindowSampler,
    h: usize,
    t: usize,
    n: usize,
    seed: u64,
) -> anyhow::Result<StepError> {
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
fn states(model: &DiffusionModel, x: &candle_core::Tensor) -> anyhow::Result<Vec<Vec<[f64; 4]>>> {
    let (b, h, w) = x.dims3()?;
    anyhow::ensure!(w == TRANSITION_DIM, "trajectory width {w}");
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

/// Runs a diffusion-model command.
pub fn run(cmd: DiffusionCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        DiffusionCmd::Check(a) => check(a),
    }
}

fn check(a: CheckArgs) -> anyhow::Result<ExitCode> {
    let model = DiffusionModel::load(&a.model)?;
    let data = Dataset::load(&a.dataset)?;
    if model.dataset_hash != data.meta.content_hash {
        eprintln!(
            "warning: the model was trained on dataset {}, not on {} ({})",
            model.dataset_hash,
            a.dataset.display(),
            data.meta.content_hash
        );
    }
    let layout_name: LayoutName =
        serde_json::from_value(serde_json::Value::String(data.meta.layout.clone()))
            .with_context(|| format!("dataset layout {:?}", data.meta.layout))?;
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
    let segmentation = a.segmentation.unwrap_or(model.preset.segmentation);
    let held_out = WindowSampler::segmented(&data, Split::HeldOut, divisor, segmentation)?;
    horizons.retain(|&h| held_out.count(h) > 0);
    let losses = held_out_loss(
        &net,
        &schedule,
        model.preset.prediction(),
        &data,
        &model.normalizer,
        segmentation,
        divisor,
        &horizons,
        a.eval_windows,
        a.seed,
    )?;
    let mut errors = Vec::new();
    for h in [32usize, 384] {
        if horizons.contains(&h) {
            for t in [0usize, 8, 32, 128] {
                if t < schedule.n_steps() {
                    errors.push(denoising_error(
                        &model, &net, &schedule, &data, &held_out, h, t, 16, a.seed,
                    )?);
                }
            }
        }
    }
    let sampler = model.sampler()?;
    let mut checks = Vec::new();
    for h in [32usize, 384] {
        if !horizons.contains(&h) || a.samples == 0 {
            continue;
        }
        let started = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
        rng.set_stream((1u64 << 49) + h as u64);
        let starts = held_out.starts(h, a.samples, &mut rng)?;
        let real = WindowSampler::windows(&data, &model.normalizer, &starts, h)?;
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
        let sampled = states(&model, &x)?;
        checks.push(HorizonCheck {
            horizon: h,
            samples: a.samples,
            seconds: started.elapsed().as_secs_f64(),
            model: stats(&layout, &sampled, &ends),
            data: stats(&layout, &real_states, &ends),
        });
    }
    let queries = if a.queries > 0 && 384 % divisor == 0 {
        let scene = g2sd::env::Scene::load(&a.scene)?;
        if scene.layout().name() != layout.name() {
            bail!(
                "scene {:?} is on another layout than the dataset; pick a scene of the {} layout",
                a.scene,
                data.meta.layout
            );
        }
        let h = 384;
        let started = Instant::now();
        let episodes = g2sd::eval::make_episodes(&scene, a.queries, a.seed);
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
        let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
        rng.set_stream((1u64 << 50) + h as u64);
        let x = sampler.sample(&net, &conditions, &mut rng, None)?;
        let sampled = states(&model, &x)?;
        Some(QueryCheck {
            scene: a.scene.clone(),
            horizon: h,
            queries: episodes.len(),
            seconds: started.elapsed().as_secs_f64(),
            model: stats(&layout, &sampled, &ends),
        })
    } else {
        None
    };
    let report = CheckReport {
        model: a.model.display().to_string(),
        preset: model.preset.name.clone(),
        segmentation: segmentation.name(),
        step: model.step,
        held_out_loss: losses,
        denoising_error: errors,
        samples: checks,
        queries,
    };
    emit(a.json, &report, || {
        let mut lines = vec![format!(
            "{} (preset {}, step {})",
            report.model, report.preset, report.step
        )];
        for l in &report.held_out_loss {
            lines.push(format!(
                "held-out loss H={:3}: {:.5} ({} windows)",
                l.horizon, l.loss, l.windows
            ));
        }
        for e in &report.denoising_error {
            lines.push(format!(
                "denoising H={:3} t={:3}: position RMSE {:.4}",
                e.horizon, e.t, e.position_rmse
            ));
        }
        for c in &report.samples {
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
        if let Some(q) = &report.queries {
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
    })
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
