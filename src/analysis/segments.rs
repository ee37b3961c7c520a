//! Theorem 2 on the planner: how often a stitched plan leaves the δ-tube around the linear
//! interpolation of its anchors, as the number of segments `M` changes for the same queries.
//!
//! **Design.** For each query, the reference is the feasible trajectory that D4RL's planner and
//! controller drive from the start to the goal (padded with its final state to `M·N` states).
//! With `N` states per segment and `M = states/N` segments (here `M·N = 256`: `N` = 8, 16, 32, 64
//! gives `M` = 32, 16, 8, 4 and horizons `H = M(N − 1)` = 224, 240, 248, 252 steps), the anchors are
//! the reference states at every `N − 1` steps; all `M` segments are sampled in one batch with the
//! denoiser, each pinned at its two anchors (positions and velocities), as G2SD does. A plan
//! **violates** when some waypoint's position leaves `[line − δ, line + δ]` on some coordinate,
//! `line` being the segment's straight chord between its anchors.
//!
//! **Model.** Theorem 2 treats each segment coordinate as a Brownian bridge with diffusion
//! coefficient `σ²` per step over `Δt = N − 1`: a segment violates with probability
//! `Q(δ/(σ√Δt))` (Kolmogorov), a plan with `P_ex = 1 − Π_j (1 − Q(δ/(σ_j√Δt)))^M` over the two
//! coordinates `j`, and the paper bounds each coordinate by `min(1, 2M e^{−2Mδ²/(σ²H)})`. `σ_j` is
//! fitted from the samples' quadratic variation about the chord, pooled over every segment of that
//! `N` (the Brownian estimate; `crate::analysis::bridges` shows the shipped model's samples are
//! rougher than Brownian, so this σ overstates the wander). The measured frequency is over the grid
//! states only, a lower bound on the continuous-time event the model describes. Intervals are
//! Clopper–Pearson at 95 %.

use serde::{Deserialize, Serialize};

use g2sd_monte_carlo::bounds::SegmentModel;
use g2sd_monte_carlo::kolmogorov;
use g2sd_monte_carlo::stats::clopper_pearson;

/// One configuration's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SegmentRow {
    /// States per segment `N`.
    pub segment_len: usize,
    /// Segments `M`.
    pub segments: usize,
    /// Horizon `H = M(N − 1)` in steps.
    pub horizon: usize,
    /// Plans sampled.
    pub plans: u64,
    /// Plans that left the tube.
    pub violations: u64,
    /// Measured frequency.
    pub frequency: f64,
    /// 95 % Clopper–Pearson interval.
    pub interval: (f64, f64),
    /// Fitted σ per coordinate (world units per √step).
    pub sigma: [f64; 2],
    /// The exact model probability with the fitted σ.
    pub model_probability: f64,
    /// The paper's bound with the fitted σ, summed over the two coordinates and capped at 1.
    pub bound: f64,
    /// Whether the bound is vacuous (≥ 1) here.
    pub vacuous: bool,
}

/// One configuration's raw material: per plan, the segments as `M` lists of `N` positions.
pub type PlanSegments = Vec<Vec<[f64; 2]>>;

/// Measures the violation frequency of `plans` (each `M` segments of `N` positions) for tube
/// half-width `delta` and compares it with the Brownian model.
///
/// # Panics
/// For an empty list or segments of fewer than 3 states.
pub fn segment_row(plans: &[PlanSegments], delta: f64) -> SegmentRow {
    assert!(!plans.is_empty(), "no plan");
    let m = plans[0].len();
    let n = plans[0][0].len();
    assert!(n >= 3, "segments of at least 3 states");
    let steps = (n - 1) as f64;
    let mut violations = 0u64;
    let mut qv = [0.0f64; 2];
    let mut count = 0usize;
    for plan in plans {
        let mut out = false;
        for seg in plan {
            let (a, b) = (seg[0], seg[n - 1]);
            let dev: Vec<[f64; 2]> = seg
                .iter()
                .enumerate()
                .map(|(t, p)| {
                    let s = t as f64 / steps;
                    [
                        p[0] - (a[0] + s * (b[0] - a[0])),
                        p[1] - (a[1] + s * (b[1] - a[1])),
                    ]
                })
                .collect();
            out |= dev.iter().any(|d| d[0].abs() > delta || d[1].abs() > delta);
            for j in 0..2 {
                qv[j] += dev
                    .windows(2)
                    .map(|w| (w[1][j] - w[0][j]).powi(2))
                    .sum::<f64>();
            }
            count += 1;
        }
        violations += u64::from(out);
    }
    // E[QV] = σ²Δt(1 − 1/n) per segment, n = N − 1 steps.
    let sigma = qv.map(|q| (q / (count as f64 * steps * (1.0 - 1.0 / steps))).sqrt());
    let horizon = m * (n - 1);
    let segment_q = |s: f64| kolmogorov::sf(delta / (s * steps.sqrt()));
    let stay: f64 = sigma
        .iter()
        .map(|&s| (1.0 - segment_q(s)).powi(m as i32))
        .product();
    let bound: f64 = sigma
        .iter()
        .map(|&s| {
            SegmentModel::new(delta, s, horizon as f64).map_or(1.0, |model| model.bound(m as u64))
        })
        .sum::<f64>()
        .min(1.0);
    let trials = plans.len() as u64;
    let ci = clopper_pearson(violations, trials, 0.05).expect("valid counts");
    SegmentRow {
        segment_len: n,
        segments: m,
        horizon,
        plans: trials,
        violations,
        frequency: violations as f64 / trials as f64,
        interval: (ci.low, ci.high),
        sigma,
        model_probability: 1.0 - stay,
        bound,
        vacuous: bound >= 1.0,
    }
}

/// The feasible reference trajectory that D4RL's Q-iteration planner and PD controller drive from
/// `start` (at rest) to `goal` in the scene's layout, `len` states long: cut when longer, padded
/// with its final position at rest when the ball arrives earlier.
///
/// # Errors
/// [`crate::env::EnvError`] for a start or goal the environment rejects.
pub fn expert_reference(
    layout: &crate::env::Layout,
    start: [f64; 2],
    goal: [f64; 2],
    len: usize,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<Vec<[f64; 4]>, crate::env::EnvError> {
    use crate::env::{MazeEnv, QIterationPlanner, State, WaypointController};
    let mut env = MazeEnv::new(layout);
    env.reset_to(State::new(start, [0.0, 0.0]))?;
    let mut ctrl = WaypointController::new(QIterationPlanner::new(layout));
    let mut states = vec![env.state().to_array()];
    while states.len() < len {
        let s = env.state();
        let out = ctrl.act(s.pos, s.vel, goal, rng)?;
        if out.done {
            break;
        }
        states.push(env.step(out.action)?.state.to_array());
    }
    let last = *states.last().expect("non-empty");
    states.resize(len, [last[0], last[1], 0.0, 0.0]);
    Ok(states)
}

/// Samples `samples` plans of `states.len() / n` segments of `n` states, each segment pinned at
/// the reference states `n − 1` steps apart (all segments of all samples in one batch), and
/// returns their positions in qpos.
///
/// # Errors
/// A reference too short for one segment, a segment length the network cannot take, or sampler
/// errors.
pub fn sample_anchored_plans<R: rand::Rng + ?Sized>(
    model: &crate::diffusion::DiffusionModel,
    reference: &[[f64; 4]],
    n: usize,
    samples: usize,
    rng: &mut R,
) -> Result<Vec<PlanSegments>, crate::diffusion::DiffusionError> {
    use crate::diffusion::{Conditions, DiffusionError};
    model.unet().check_horizon(n)?;
    let m = reference.len() / n;
    if m == 0 || n < 3 || samples == 0 {
        return Err(DiffusionError::Config(format!(
            "a reference of {} states holds no segment of {n}",
            reference.len()
        )));
    }
    let norm = model.normalizer;
    let pin = |k: usize| norm.normalize_obs(reference[k * (n - 1)]).map(|v| v as f32);
    let mut c = Conditions::new(samples * m, n, 6, 2)?;
    for s in 0..samples {
        for k in 0..m {
            c.pin(s * m + k, 0, &pin(k))?;
            c.pin(s * m + k, n - 1, &pin(k + 1))?;
        }
    }
    let x = model
        .sampler()?
        .sample(&model.network()?, &c, rng, None)?
        .to_vec3::<f32>()?;
    Ok((0..samples)
        .map(|s| {
            (0..m)
                .map(|k| {
                    x[s * m + k]
                        .iter()
                        .map(|r| {
                            let w = norm.unnormalize_obs([r[2], r[3], r[4], r[5]].map(f64::from));
                            [w[0], w[1]]
                        })
                        .collect()
                })
                .collect()
        })
        .collect())
}
