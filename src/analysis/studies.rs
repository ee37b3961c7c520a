//! The four analyses of `g2sd analyze` as whole studies: each takes its models and settings,
//! runs every measurement of [`super::rupture`], [`super::bridges`], [`super::segments`] and
//! [`super::manifold`] on a fixed, seeded set of queries, and returns one serialisable record
//! (the `g2sd-rupture/1`, `g2sd-bridges/1`, `g2sd-segments/1` and `g2sd-manifold/1` files)
//! with its markdown table. The command line and the `reproduce` pipeline call these, so a
//! result file and a report section made from the same settings hold the same numbers.
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::{
    BridgeReport, EpisodeRupture, IterateDistances, ManifoldStats, NormalProxy, RuptureSummary,
    SegmentRow, WindowBank, bridge_report, expert_reference, manifold_stats, measure_rupture,
    sample_anchored_plans, sample_segment_pairs, segment_row,
};
use crate::dataset::Dataset;
use crate::diffusion::{DiffusionError, DiffusionModel, Split, WindowSampler};
use crate::env::{EnvError, Scene};
use crate::eval::{EpisodeError, for_each_plan, make_episodes};
use crate::graph::LatentGraph;
use crate::planners::{DIFFUSER_HORIZON, DiffuserPlanner, PlanError, Planner, SafetyMethod};

/// Why a study could not run.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A setting out of range or a scene the study cannot use, with the fix.
    #[error("{0}")]
    Input(String),
    /// Loading or sampling the diffusion model, or drawing training windows.
    #[error(transparent)]
    Diffusion(#[from] DiffusionError),
    /// A planner failed.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// A planner failed on an episode.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// The scene's geometry (expert references).
    #[error(transparent)]
    Env(#[from] EnvError),
}

impl From<candle_core::Error> for StudyError {
    fn from(e: candle_core::Error) -> Self {
        Self::Diffusion(e.into())
    }
}

fn input(message: impl Into<String>) -> StudyError {
    StudyError::Input(message.into())
}

/// Formats an optional value with `digits` decimals, `—` when absent.
fn cell(x: Option<f64>, digits: usize) -> String {
    x.map_or("—".to_string(), |v| format!("{v:.digits$}"))
}

// ---------------------------------------------------------------------------------------------
// Rupture dominance (Theorem 1 inside guided sampling)

/// Settings of [`rupture_study`].
#[derive(Debug, Clone, PartialEq)]
pub struct RuptureConfig {
    /// The guided methods (their names, as [`SafetyMethod::from_name`] reads them).
    pub methods: Vec<String>,
    /// Episodes of the evaluation's set.
    pub episodes: usize,
    /// Seed of the episode set and of the proxy's window sample.
    pub seed: u64,
    /// Plan horizon.
    pub horizon: usize,
    /// The normal-direction proxy's window length L (0: no proxy).
    pub proxy_window: usize,
    /// Training windows in the proxy's bank.
    pub proxy_bank: usize,
}

impl RuptureConfig {
    /// The paper's setting: Truncated, CG and SafeDiffuser at Diffuser's horizon, a proxy of
    /// 4 096 windows of 8 states.
    #[must_use]
    pub fn paper(episodes: usize, seed: u64) -> Self {
        Self {
            methods: ["truncated", "cg", "safediffuser"]
                .map(String::from)
                .to_vec(),
            episodes,
            seed,
            horizon: DIFFUSER_HORIZON,
            proxy_window: 8,
            proxy_bank: 4096,
        }
    }
}

/// One guided method's dominance measurement.
#[derive(Debug, Clone, Serialize)]
pub struct MethodRupture {
    /// The method's name.
    pub method: String,
    /// Pooled over the episodes.
    pub summary: RuptureSummary,
    /// Per episode.
    pub episodes: Vec<EpisodeRupture>,
}

/// The paper's rupture figures (appendix F).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PaperRupture {
    /// Share of episodes with a dominated state.
    pub fraction_dominated: f64,
    /// Median force-to-score ratio.
    pub median_ratio: f64,
    /// The largest ratio exceeds this.
    pub max_ratio_above: f64,
}

/// The `g2sd-rupture/1` record.
#[derive(Debug, Clone, Serialize)]
pub struct RuptureStudy {
    /// `g2sd-rupture/1`.
    pub format: &'static str,
    /// The scene's name.
    pub scene: String,
    /// Seed of the episode set.
    pub seed: u64,
    /// Plan horizon.
    pub horizon: usize,
    /// What the ratio is.
    pub definition: &'static str,
    /// The paper's figures.
    pub paper: PaperRupture,
    /// Per method, in the order asked.
    pub methods: Vec<MethodRupture>,
}

/// Measures rupture dominance for each guided method of `config` on the evaluation episodes
/// of `scene`, with the normal-direction proxy drawn from `data` (none without data or with
/// `proxy_window` 0).
///
/// # Errors
/// No episodes, a scene without an unsafe set, a method that is not a guided one, or model and
/// planner errors.
pub fn rupture_study(
    model: &std::path::Path,
    scene: &Scene,
    config: &RuptureConfig,
    data: Option<&Dataset>,
) -> Result<RuptureStudy, StudyError> {
    if config.episodes == 0 {
        return Err(input("--episodes must be at least 1"));
    }
    if scene.unsafe_sets.is_empty() {
        return Err(input(format!(
            "scene {:?} has no unsafe set, so no safety operation is ever active; use paper, \
             paper-transposed or safediffuser",
            scene.name
        )));
    }
    let methods = config
        .methods
        .iter()
        .map(|name| {
            SafetyMethod::from_name(name)
                .filter(|m| *m != SafetyMethod::None)
                .map(|m| (name.clone(), m))
                .ok_or_else(|| {
                    input(format!(
                        "{name:?} is not a guided method; use truncated, cg or a safediffuser \
                         variant"
                    ))
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let episodes = make_episodes(scene, config.episodes, config.seed);
    let proxy = match data {
        Some(data) if config.proxy_window > 0 => Some(NormalProxy::from_data(
            data,
            &DiffusionModel::load(model)?,
            config.proxy_window,
            config.proxy_bank,
            &mut ChaCha8Rng::seed_from_u64(config.seed),
        )?),
        _ => None,
    };
    let mut rows = Vec::with_capacity(methods.len());
    for (name, method) in methods {
        let mut planner =
            DiffuserPlanner::new(DiffusionModel::load(model)?, scene, method, config.horizon)?;
        let (per_episode, summary) = measure_rupture(&mut planner, &episodes, proxy.as_ref())?;
        rows.push(MethodRupture {
            method: name,
            summary,
            episodes: per_episode,
        });
    }
    Ok(RuptureStudy {
        format: "g2sd-rupture/1",
        scene: scene.name.clone(),
        seed: config.seed,
        horizon: config.horizon,
        definition: "ratio = ||Δ|| / (β_t ||ŝ||) at every waypoint whose normalised position the \
                     safety operation changed at denoising step t; ŝ is the Tweedie score of the \
                     network's x̂₀ on the same two coordinates",
        paper: PaperRupture {
            fraction_dominated: 1.0,
            median_ratio: 78.7,
            max_ratio_above: 4000.0,
        },
        methods: rows,
    })
}

impl RuptureStudy {
    /// The dominance table beside the paper's row, and the proxy's table when measured.
    #[must_use]
    pub fn markdown(&self) -> String {
        let mut s = String::from(
            "| method | episodes with a dominated state | median ratio | max ratio | dominated \
             share of active states | median longest dominated run (steps) |\n\
             |---|---|---|---|---|---|\n",
        );
        for m in &self.methods {
            let r = &m.summary;
            s += &format!(
                "| {} | {:.2} | {} | {} | {} | {} |\n",
                m.method,
                r.fraction_dominated,
                cell(r.median_ratio, 1),
                cell(r.max_ratio, 1),
                cell(r.dominated_state_fraction, 3),
                r.median_longest_run.map_or("—".into(), |v| v.to_string())
            );
        }
        s += "| paper | 1.00 | 78.7 | > 4000 | — | — |\n";
        if self.methods.iter().any(|m| m.summary.proxy.is_some()) {
            s += "\nNormal-direction proxy (nearest training window, n̂ = (u − √ᾱ b*)/d̂):\n\n\
                  | method | steps | states | n̂·f > 0 | n̂·(f + ŝ) > 0 | median n̂·f / (−n̂·ŝ) | \
                  median d̂ |\n|---|---|---|---|---|---|---|\n";
            for m in &self.methods {
                let Some(p) = &m.summary.proxy else { continue };
                for (label, st) in [
                    ("all".to_string(), &p.all),
                    (format!("t < {}", p.low_noise_below), &p.low_noise),
                ] {
                    s += &format!(
                        "| {} | {label} | {} | {:.3} | {:.3} | {} | {} |\n",
                        m.method,
                        st.states,
                        st.force_outward,
                        st.net_outward,
                        cell(st.median_normal_ratio, 3),
                        cell(st.median_distance, 3)
                    );
                }
            }
        }
        s
    }
}

// ---------------------------------------------------------------------------------------------
// Bridge diagnostics (Theorem 2's assumptions on G2SD's segments)

/// Settings of [`bridges_study`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BridgesConfig {
    /// Pairs of consecutive graph edges `u → v → w`.
    pub pairs: usize,
    /// Samples of each segment.
    pub samples: usize,
    /// States per segment.
    pub segment_len: usize,
    /// Parametric-bootstrap sets per pair for the variance-profile test.
    pub bootstrap: usize,
    /// Seed of the pair choice, the sampler and the tests.
    pub seed: u64,
}

/// The paper's bridge figures (appendix F), keys in the order of the stored files.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PaperBridges {
    /// Share of pairs with `|r| < 0.1`.
    pub fraction_below_0_1: f64,
    /// Share of pairs with profile agreement above 0.8.
    pub fraction_profile_above_0_8: f64,
    /// Mean `|r|`.
    pub mean_abs_correlation: f64,
    /// Mean adjacent-segment correlation.
    pub mean_correlation: f64,
    /// Mean parabolic-profile agreement.
    pub mean_profile_correlation: f64,
}

/// The paper's bridge figures.
pub const PAPER_BRIDGES: PaperBridges = PaperBridges {
    fraction_below_0_1: 0.839,
    fraction_profile_above_0_8: 0.92,
    mean_abs_correlation: 0.054,
    mean_correlation: -0.010,
    mean_profile_correlation: 0.890,
};

/// The `g2sd-bridges/1` record.
#[derive(Debug, Clone, Serialize)]
pub struct BridgesStudy {
    /// `g2sd-bridges/1`.
    pub format: &'static str,
    /// Seed of the study.
    pub seed: u64,
    /// Optimiser steps behind the diffusion model.
    pub model_step: usize,
    /// The paper's figures.
    pub paper: PaperBridges,
    /// The node triples `u, v, w` drawn.
    pub triples: Vec<[u32; 3]>,
    /// The diagnostics and verdicts.
    pub report: BridgeReport,
}

/// Samples `config.pairs` consecutive edge pairs of `graph` with `model` and tests the
/// segments against the Brownian-bridge assumptions.
///
/// # Errors
/// A graph without such pairs, a segment length the network cannot take, or sampler errors.
pub fn bridges_study(
    graph: &LatentGraph,
    model: &DiffusionModel,
    config: &BridgesConfig,
) -> Result<BridgesStudy, StudyError> {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let (triples, pairs) = sample_segment_pairs(
        graph,
        model,
        config.pairs,
        config.samples,
        config.segment_len,
        &mut rng,
    )?;
    let report = bridge_report(&pairs, config.bootstrap, &mut rng);
    Ok(BridgesStudy {
        format: "g2sd-bridges/1",
        seed: config.seed,
        model_step: model.step,
        paper: PAPER_BRIDGES,
        triples,
        report,
    })
}

impl BridgesStudy {
    /// The pooled figures beside the paper's, then the verdicts as a list.
    #[must_use]
    pub fn markdown(&self) -> String {
        let r = &self.report;
        let mut s = format!(
            "{} segment pairs × {} samples × {} states (both coordinates)\n",
            r.pairs, r.samples, r.segment_len
        );
        s += &format!(
            "adjacent-segment r: mean {:.3} (paper −0.010), mean |r| {:.3} (paper 0.054; \
             permuted {:.3}), |r| < 0.1: {:.1} % (paper 83.9 %)\n",
            r.mean_correlation,
            r.mean_abs_correlation,
            r.permuted_mean_abs_correlation,
            100.0 * r.fraction_below_0_1
        );
        s += &format!(
            "parabolic profile agreement: mean {:.3} (paper 0.890), above 0.8: {:.0} % (paper \
             92 %)\n",
            r.mean_profile_correlation,
            100.0 * r.fraction_profile_above_0_8
        );
        for v in &r.verdicts {
            s += &format!("- {v}\n");
        }
        s
    }
}

// ---------------------------------------------------------------------------------------------
// Theorem 2 on the planner

/// Settings of [`segments_study`].
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentsConfig {
    /// Queries (the evaluation's episodes on the `free` scene).
    pub queries: usize,
    /// Plans per query and segment length.
    pub samples: usize,
    /// Segment lengths N (states).
    pub lens: Vec<usize>,
    /// Tube half-width δ (world units, per coordinate).
    pub delta: f64,
    /// Seed of the queries and the sampler.
    pub seed: u64,
}

/// States of every plan of [`segments_study`] (M = 256 / N segments).
pub const SEGMENT_STUDY_STATES: usize = 256;

/// The `g2sd-segments/1` record (keys in the order of the stored files).
#[derive(Debug, Clone, Serialize)]
pub struct SegmentsStudy {
    /// Tube half-width δ.
    pub delta: f64,
    /// `g2sd-segments/1`.
    pub format: &'static str,
    /// Optimiser steps behind the diffusion model.
    pub model_step: usize,
    /// One row per segment length.
    pub rows: Vec<SegmentRow>,
    /// Seed of the study.
    pub seed: u64,
    /// States per plan.
    pub states: usize,
}

/// Plans anchored at expert references on the `free` scene for each segment length and
/// compares their tube-violation frequency with the bound and the model probability.
///
/// # Errors
/// No queries, samples or lengths, a δ that is not positive, or sampler errors.
pub fn segments_study(
    model: &DiffusionModel,
    config: &SegmentsConfig,
) -> Result<SegmentsStudy, StudyError> {
    if config.queries == 0 || config.samples == 0 || config.lens.is_empty() {
        return Err(input(
            "need --queries ≥ 1, --samples ≥ 1 and at least one --lens value",
        ));
    }
    if !(config.delta.is_finite() && config.delta > 0.0) {
        return Err(input(format!(
            "--delta must be positive, got {}",
            config.delta
        )));
    }
    let scene = Scene::load("free")?;
    let layout = scene.layout();
    let episodes = make_episodes(&scene, config.queries, config.seed);
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let references = episodes
        .iter()
        .map(|e| expert_reference(&layout, e.start, e.goal, SEGMENT_STUDY_STATES, &mut rng))
        .collect::<Result<Vec<_>, _>>()?;
    let mut rows = Vec::with_capacity(config.lens.len());
    for &n in &config.lens {
        let mut plans = Vec::new();
        for r in &references {
            plans.extend(sample_anchored_plans(
                model,
                r,
                n,
                config.samples,
                &mut rng,
            )?);
        }
        rows.push(segment_row(&plans, config.delta));
    }
    Ok(SegmentsStudy {
        delta: config.delta,
        format: "g2sd-segments/1",
        model_step: model.step,
        rows,
        seed: config.seed,
        states: SEGMENT_STUDY_STATES,
    })
}

impl SegmentsStudy {
    /// One table row per segment length.
    #[must_use]
    pub fn markdown(&self) -> String {
        let mut s = String::from(
            "| N | M | H | plans | violations | frequency (95 % CI) | fitted σ (x, y) | model \
             P_ex | bound | vacuous |\n|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for r in &self.rows {
            s += &format!(
                "| {} | {} | {} | {} | {} | {:.3} ({:.3}–{:.3}) | {:.3}, {:.3} | {:.3e} | \
                 {:.3e} | {} |\n",
                r.segment_len,
                r.segments,
                r.horizon,
                r.plans,
                r.violations,
                r.frequency,
                r.interval.0,
                r.interval.1,
                r.sigma[0],
                r.sigma[1],
                r.model_probability,
                r.bound,
                r.vacuous
            );
        }
        s
    }
}

// ---------------------------------------------------------------------------------------------
// Distance of plans to the data manifold

/// Settings of [`manifold_study`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ManifoldConfig {
    /// Episodes of the evaluation's set.
    pub episodes: usize,
    /// Seed of the episodes and the window sample.
    pub seed: u64,
    /// Window length L.
    pub window: usize,
    /// Training windows in the reference sample.
    pub bank: usize,
}

/// Held-out dataset stretches of Diffuser's horizon measured as if they were plans.
const HELD_OUT_PLANS: usize = 50;

/// The intermediate iterates' distances, per method that exposes its sampler.
#[derive(Debug, Clone, Serialize)]
pub struct IterateSection {
    /// What the distance is.
    pub definition: &'static str,
    /// Per method: `(step, median distance)` from the last step down to 0.
    pub methods: Vec<(String, Vec<(usize, f64)>)>,
}

/// The `g2sd-manifold/1` record (keys in the order of the stored files).
#[derive(Debug, Clone, Serialize)]
pub struct ManifoldStudy {
    /// Training windows in the reference sample.
    pub bank: usize,
    /// `g2sd-manifold/1`.
    pub format: &'static str,
    /// The intermediate iterates.
    pub iterates: IterateSection,
    /// Optimiser steps behind the diffusion model.
    pub model_step: usize,
    /// `("held-out data", …)` first, then one row per method.
    pub rows: Vec<(String, ManifoldStats)>,
    /// The scene's name.
    pub scene: String,
    /// Seed of the study.
    pub seed: u64,
    /// Window length L.
    pub window: usize,
}

/// The denoising steps whose iterates are measured: T − 1, then halving down to 0.
#[must_use]
pub fn iterate_steps(n_steps: usize) -> Vec<usize> {
    let mut steps = vec![n_steps - 1];
    let mut t = n_steps / 2;
    while t > 0 {
        steps.push(t - 1);
        t /= 2;
    }
    steps.push(0);
    steps.dedup();
    steps
}

/// Measures each planner's plans on the evaluation episodes of `scene` (and held-out data
/// stretches as the baseline) against a bank of `data`'s training windows normalised as
/// `model` normalises: kinematic residual, nearest-window distance, and for planners that
/// expose their sampler the distance of the intermediate iterates.
///
/// # Errors
/// Settings out of range, too few windows, or planner errors.
pub fn manifold_study(
    data: &Dataset,
    model: &DiffusionModel,
    scene: &Scene,
    planners: Vec<(String, Box<dyn Planner>)>,
    config: &ManifoldConfig,
) -> Result<ManifoldStudy, StudyError> {
    if config.episodes == 0 || config.window < 2 || config.bank == 0 {
        return Err(input("need --episodes ≥ 1, --window ≥ 2 and --bank ≥ 1"));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let bank = WindowBank::sample(
        data,
        model.normalizer,
        Split::Train,
        config.window,
        config.bank,
        &mut rng,
    )?;
    let held = WindowSampler::new(data, Split::HeldOut, 1)?;
    let starts = held.starts(DIFFUSER_HORIZON, HELD_OUT_PLANS, &mut rng)?;
    let data_plans: Vec<Vec<[f64; 4]>> = starts
        .iter()
        .map(|&s| {
            (s..s + DIFFUSER_HORIZON)
                .map(|i| {
                    let o = &data.observations[4 * i..4 * i + 4];
                    [o[0], o[1], o[2], o[3]].map(f64::from)
                })
                .collect()
        })
        .collect();
    let mut rows = vec![(
        "held-out data".to_string(),
        manifold_stats(&data_plans, &bank),
    )];
    let episodes = make_episodes(scene, config.episodes, config.seed);
    let abar_prev = model.schedule()?.alphas_cumprod_prev().to_vec();
    let steps = iterate_steps(abar_prev.len());
    let mut iterates = Vec::new();
    for (name, mut planner) in planners {
        let mut plans = Vec::new();
        let mut observer =
            IterateDistances::new(&bank, &abar_prev, &steps, crate::diffusion::ACTION_DIM);
        let mut observed = false;
        for_each_plan(
            planner.as_mut(),
            &episodes,
            |p, query, rng| p.plan_observed(query, rng, &mut observer),
            |_, planned| {
                if let Some((p, seen)) = planned {
                    plans.push(p.states);
                    observed |= seen;
                }
            },
        )?;
        if observed {
            iterates.push((name.clone(), observer.medians()));
        }
        rows.push((name, manifold_stats(&plans, &bank)));
    }
    Ok(ManifoldStudy {
        bank: config.bank,
        format: "g2sd-manifold/1",
        iterates: IterateSection {
            definition: "median RMS-per-state distance of every non-overlapping window of the \
                         iterate x_{t-1} (after the safety operation, before inpainting) to the \
                         nearest bank window scaled by sqrt(alpha_bar_{t-1}), normalised units",
            methods: iterates,
        },
        model_step: model.step,
        rows,
        scene: scene.name.clone(),
        seed: config.seed,
        window: config.window,
    })
}

impl ManifoldStudy {
    /// The per-method table, then the iterates' table when measured.
    #[must_use]
    pub fn markdown(&self) -> String {
        let mut s = String::from(
            "| plans from | plans | kinematic residual mean (max) | nearest-window distance \
             median (mean, p90) |\n|---|---|---|---|\n",
        );
        for (name, r) in &self.rows {
            s += &format!(
                "| {name} | {} | {:.4} ({:.3}) | {:.4} ({:.4}, {:.4}) |\n",
                r.plans,
                r.kinematic_residual_mean,
                r.kinematic_residual_max,
                r.window_distance_median,
                r.window_distance_mean,
                r.window_distance_p90
            );
        }
        if let Some((_, first)) = self.iterates.methods.first() {
            let header: Vec<String> = first.iter().map(|(t, _)| format!("t = {t}")).collect();
            s += &format!(
                "\nIntermediate iterates, median distance to the scaled data windows:\n\n| \
                 method | {} |\n|---|{}\n",
                header.join(" | "),
                "---|".repeat(header.len())
            );
            for (name, m) in &self.iterates.methods {
                let cells: Vec<String> = m.iter().map(|(_, d)| format!("{d:.3}")).collect();
                s += &format!("| {name} | {} |\n", cells.join(" | "));
            }
        }
        s
    }
}
