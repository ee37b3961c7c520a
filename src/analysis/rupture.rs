//! Rupture dominance in guided sampling (Theorem 1's condition `‖f_safe‖ > ‖s‖` at a state).
//!
//! Theorem 1 writes one sampling step as `τ' = τ + η(s(τ) + f_safe(τ)) + √η z`. A DDPM reverse
//! step has the same form with step size `η_t = β_t`: its mean is
//! `(x_t + β_t ŝ_t)/√α_t` with the learned score `ŝ_t = −(x_t − √ᾱ_t x̂₀)/(1 − ᾱ_t)` (Tweedie,
//! [`crate::diffusion::StepView::score`]) and its noise has variance `σ̃_t² ≈ β_t`. A safety
//! operation that moves a waypoint's position by `Δ` after the step therefore applies the force
//! `f_safe = Δ/β_t` per unit step. For every **constraint-active state** (a waypoint whose position
//! the operation changed at a step) this module records `‖f_safe‖`, `‖ŝ‖` restricted to the same
//! two position coordinates (normalised), and their ratio `‖Δ‖/(β_t‖ŝ‖)`: dominance is ratio > 1.
//!
//! What is and is not measurable on a learned model: the score is the network's estimate, not the
//! data distribution's; the manifold `M`, its normal `n` and the distance `d_M` are not known.
//! The norms the paper's condition compares are measured exactly (per waypoint, in position
//! coordinates, while the network's state is the whole trajectory tensor). The quantity the
//! corrected theorem needs, `n^⊤ f` against `−n^⊤ s` (theory spec §3.3.4), is estimated by a
//! **proxy** ([`NormalProxy`]): the window of `L` states around the waypoint in the proposal is
//! compared with a bank of training windows scaled by `√ᾱ_{t−1}` (the noiseless part of an
//! iterate at that level); the nearest one gives `d̂_M` and `n̂ = (u − √ᾱ b*)/d̂_M`, and the
//! record holds `n̂^⊤ f_safe` and `n̂^⊤ ŝ` on that window. The estimate is biased by the finite
//! bank and, at high noise, dominated by the noise itself (`d̂_M` grows like `√(4L(1 − ᾱ))`), so
//! it is reported separately for the low-noise steps `t < T/8`, where it means most.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::diffusion::windows::ACTION_DIM;
use crate::diffusion::{DiffusionError, StepHook, StepView};
use crate::planners::SafetyFilter;

/// One constraint-active state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepForce {
    /// Denoising step `t`.
    pub t: usize,
    /// Waypoint index (row-major over batch and horizon).
    pub waypoint: usize,
    /// `‖f_safe‖ = ‖Δ‖/β_t`.
    pub force: f64,
    /// `‖ŝ‖` on the same coordinates.
    pub score: f64,
    /// The proxy's `n̂^⊤ f_safe`, `n̂^⊤ ŝ` and `d̂_M` (when a [`NormalProxy`] was given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<NormalComponents>,
}

/// The proxy's normal components at one constraint-active state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NormalComponents {
    /// `n̂^⊤ f_safe` (positive: the safety force pushes away from the data).
    pub force: f64,
    /// `n̂^⊤ ŝ` (negative: the score pulls back towards the data).
    pub score: f64,
    /// `d̂_M`, the distance of the window to the nearest scaled bank window (normalised units).
    pub distance: f64,
}

impl NormalComponents {
    /// The net normal drift `n̂^⊤(f_safe + ŝ)` is outward: the proxy's dominance condition.
    pub fn outward(&self) -> bool {
        self.force + self.score > 0.0
    }
}

/// The nearest-neighbour estimate of the manifold normal at a waypoint (see the module notes).
#[derive(Debug, Clone)]
pub struct NormalProxy {
    bank: crate::analysis::WindowBank,
    sqrt_alpha_bar_prev: Vec<f64>,
}

impl NormalProxy {
    /// A proxy over `bank` (normalised training windows) for a schedule with these `ᾱ_{t−1}`.
    pub fn new(bank: crate::analysis::WindowBank, alphas_cumprod_prev: &[f32]) -> Self {
        Self {
            bank,
            sqrt_alpha_bar_prev: crate::analysis::manifold::sqrt_each(alphas_cumprod_prev),
        }
    }

    /// A proxy over `count` training windows of `len` states of `data`, normalised and scaled
    /// for `model`.
    ///
    /// # Errors
    /// A dataset without training windows of that length, or a bad schedule.
    pub fn from_data<R: rand::Rng + ?Sized>(
        data: &crate::dataset::Dataset,
        model: &crate::diffusion::DiffusionModel,
        len: usize,
        count: usize,
        rng: &mut R,
    ) -> Result<Self, DiffusionError> {
        let bank = crate::analysis::WindowBank::sample(
            data,
            model.normalizer,
            crate::diffusion::Split::Train,
            len,
            count,
            rng,
        )?;
        Ok(Self::new(bank, model.schedule()?.alphas_cumprod_prev()))
    }

    /// The normal components for the waypoint at `row` of a trajectory whose normalised
    /// observations are `obs` (`horizon × 4`, row-major), with score rows `score` (same layout),
    /// at step `t`, where the safety operation applied the force `force` (normalised position
    /// units per unit step) to that waypoint. `None` when the trajectory is shorter than the
    /// bank's windows or the window lies exactly on a scaled bank window.
    pub fn components(
        &self,
        obs: &[f64],
        score: &[f64],
        row: usize,
        t: usize,
        force: [f64; 2],
    ) -> Option<NormalComponents> {
        let len = self.bank.len();
        let horizon = obs.len() / 4;
        if horizon < len || row >= horizon {
            return None;
        }
        let start = row.saturating_sub(len / 2).min(horizon - len);
        let u = &obs[4 * start..4 * (start + len)];
        let c = self.sqrt_alpha_bar_prev[t];
        let (best, d2) = self.bank.nearest_scaled(u, c)?;
        let distance = d2.sqrt();
        if distance == 0.0 {
            return None;
        }
        let b = self.bank.window(best);
        let n: Vec<f64> = u
            .iter()
            .zip(b)
            .map(|(x, y)| (x - c * y) / distance)
            .collect();
        let k = 4 * (row - start);
        let normal_force = n[k] * force[0] + n[k + 1] * force[1];
        let normal_score = n
            .iter()
            .zip(&score[4 * start..4 * (start + len)])
            .map(|(a, s)| a * s)
            .sum();
        Some(NormalComponents {
            force: normal_force,
            score: normal_score,
            distance,
        })
    }
}

impl StepForce {
    /// `‖f_safe‖/‖ŝ‖` (∞ where the score vanishes).
    pub fn ratio(&self) -> f64 {
        if self.score > 0.0 {
            self.force / self.score
        } else {
            f64::INFINITY
        }
    }
}

/// Wraps a safety operation and records the force it applies against the score.
pub struct RuptureRecorder<'a> {
    inner: &'a mut dyn SafetyFilter,
    action_dim: usize,
    proxy: Option<&'a NormalProxy>,
    /// Every constraint-active state, in sampling order.
    pub records: Vec<StepForce>,
}

impl<'a> RuptureRecorder<'a> {
    /// Records `inner`, whose position columns start at `action_dim`.
    pub fn new(inner: &'a mut dyn SafetyFilter, action_dim: usize) -> Self {
        Self {
            inner,
            action_dim,
            proxy: None,
            records: Vec::new(),
        }
    }

    /// Also records the proxy's normal components at every active state.
    pub fn with_proxy(mut self, proxy: Option<&'a NormalProxy>) -> Self {
        self.proxy = proxy;
        self
    }
}

fn flat(x: &Tensor) -> Result<(Vec<f32>, usize), DiffusionError> {
    let d = x.dims3()?.2;
    Ok((x.flatten_all()?.to_vec1::<f32>()?, d))
}

impl StepHook for RuptureRecorder<'_> {
    fn on_step(&mut self, view: &StepView<'_>) -> Result<Option<Tensor>, DiffusionError> {
        let out = self.inner.on_step(view)?;
        let Some(new) = &out else {
            return Ok(out);
        };
        let (p, d) = flat(view.proposal)?;
        let (n, _) = flat(new)?;
        let (s, _) = flat(&view.score()?)?;
        let beta = f64::from(view.schedule.betas()[view.t]);
        let a = self.action_dim;
        let horizon = view.proposal.dims3()?.1;
        // Normalised observations and score of one batch item, `horizon × 4`.
        let rows = |v: &[f32], item: usize| -> Vec<f64> {
            (0..horizon)
                .flat_map(|h| {
                    let o = (item * horizon + h) * d + a;
                    v[o..o + 4].iter().map(|&x| f64::from(x))
                })
                .collect()
        };
        let mut item_rows: Option<(usize, Vec<f64>, Vec<f64>)> = None;
        for w in 0..p.len() / d {
            let o = w * d + a;
            let dx = f64::from(n[o]) - f64::from(p[o]);
            let dy = f64::from(n[o + 1]) - f64::from(p[o + 1]);
            if dx == 0.0 && dy == 0.0 {
                continue;
            }
            let normal = self.proxy.and_then(|proxy| {
                let item = w / horizon;
                if item_rows.as_ref().is_none_or(|(i, _, _)| *i != item) {
                    item_rows = Some((item, rows(&p, item), rows(&s, item)));
                }
                let (_, obs, score) = item_rows.as_ref().expect("set above");
                proxy.components(obs, score, w % horizon, view.t, [dx / beta, dy / beta])
            });
            self.records.push(StepForce {
                t: view.t,
                waypoint: w,
                force: dx.hypot(dy) / beta,
                score: f64::from(s[o]).hypot(f64::from(s[o + 1])),
                normal,
            });
        }
        Ok(out)
    }
}

/// One episode's rupture statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRupture {
    /// Constraint-active states.
    pub active: usize,
    /// Of which the force exceeds the score.
    pub dominated: usize,
    /// Median ratio over active states (`None` without any).
    pub median_ratio: Option<f64>,
    /// Largest ratio.
    pub max_ratio: Option<f64>,
    /// Longest run of consecutive denoising steps with at least one dominated state.
    pub longest_dominated_run: usize,
}

impl EpisodeRupture {
    /// Statistics of one sampling run's records.
    pub fn from_records(records: &[StepForce]) -> Self {
        let mut ratios: Vec<f64> = records.iter().map(StepForce::ratio).collect();
        ratios.sort_by(f64::total_cmp);
        let mut steps: Vec<usize> = records
            .iter()
            .filter(|r| r.ratio() > 1.0)
            .map(|r| r.t)
            .collect();
        steps.sort_unstable();
        steps.dedup();
        let (mut best, mut run) = (0usize, 0usize);
        for (i, &t) in steps.iter().enumerate() {
            run = if i > 0 && steps[i - 1] + 1 == t {
                run + 1
            } else {
                1
            };
            best = best.max(run);
        }
        Self {
            active: records.len(),
            dominated: records.iter().filter(|r| r.ratio() > 1.0).count(),
            median_ratio: ratios.get(ratios.len() / 2).copied(),
            max_ratio: ratios.last().copied(),
            longest_dominated_run: best,
        }
    }
}

/// Rupture statistics over episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RuptureSummary {
    /// Episodes.
    pub episodes: usize,
    /// Episodes with at least one constraint-active state.
    pub episodes_active: usize,
    /// Fraction of all episodes with at least one dominated state (the paper: every episode).
    pub fraction_dominated: f64,
    /// Median ratio over all active states (the paper: 78.7).
    pub median_ratio: Option<f64>,
    /// Largest ratio (the paper: above 4000).
    pub max_ratio: Option<f64>,
    /// Fraction of active states that are dominated.
    pub dominated_state_fraction: Option<f64>,
    /// Median over episodes with a dominated state of the longest dominated run (steps).
    pub median_longest_run: Option<usize>,
    /// The normal-direction proxy over all active states (when measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub proxy: Option<ProxySummary>,
}

/// The proxy's statistics over a set of active states.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProxyStats {
    /// Active states with a proxy estimate.
    pub states: usize,
    /// Fraction where the safety force points away from the data, `n̂^⊤ f > 0`.
    pub force_outward: f64,
    /// Fraction where the net drift does, `n̂^⊤(f + ŝ) > 0` (the corrected condition's sign).
    pub net_outward: f64,
    /// Median of `n̂^⊤ f / (−n̂^⊤ ŝ)` over states where the score pulls inward.
    pub median_normal_ratio: Option<f64>,
    /// Median `d̂_M`.
    pub median_distance: Option<f64>,
}

/// The proxy over all active states and over the low-noise steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProxySummary {
    /// Window length `L` of the bank.
    pub window: usize,
    /// Bank size.
    pub bank: usize,
    /// All active states.
    pub all: ProxyStats,
    /// The steps `t < low_noise_below`.
    pub low_noise: ProxyStats,
    /// The low-noise threshold (T/8).
    pub low_noise_below: usize,
}

fn proxy_stats<'a>(records: impl Iterator<Item = &'a StepForce>) -> ProxyStats {
    let normals: Vec<NormalComponents> = records.filter_map(|r| r.normal).collect();
    let n = normals.len();
    let frac = |f: &dyn Fn(&NormalComponents) -> bool| {
        if n == 0 {
            0.0
        } else {
            normals.iter().filter(|c| f(c)).count() as f64 / n as f64
        }
    };
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    };
    ProxyStats {
        states: n,
        force_outward: frac(&|c| c.force > 0.0),
        net_outward: frac(&|c| c.outward()),
        median_normal_ratio: median(
            normals
                .iter()
                .filter(|c| c.score < 0.0)
                .map(|c| c.force / -c.score)
                .collect(),
        ),
        median_distance: median(normals.iter().map(|c| c.distance).collect()),
    }
}

/// The proxy's summary of `records`, or `None` when none carries a proxy estimate.
pub fn summarize_proxy(
    records: &[StepForce],
    proxy: &NormalProxy,
    n_steps: usize,
) -> Option<ProxySummary> {
    if records.iter().all(|r| r.normal.is_none()) {
        return None;
    }
    let below = n_steps / 8;
    Some(ProxySummary {
        window: proxy.bank.len(),
        bank: proxy.bank.count(),
        all: proxy_stats(records.iter()),
        low_noise: proxy_stats(records.iter().filter(|r| r.t < below)),
        low_noise_below: below,
    })
}

/// Aggregates episodes; `all` holds every episode's records concatenated (for the pooled median).
pub fn summarize_rupture(per_episode: &[EpisodeRupture], all: &[StepForce]) -> RuptureSummary {
    let e = per_episode.len();
    let mut ratios: Vec<f64> = all.iter().map(StepForce::ratio).collect();
    ratios.sort_by(f64::total_cmp);
    let mut runs: Vec<usize> = per_episode
        .iter()
        .filter(|r| r.dominated > 0)
        .map(|r| r.longest_dominated_run)
        .collect();
    runs.sort_unstable();
    RuptureSummary {
        episodes: e,
        episodes_active: per_episode.iter().filter(|r| r.active > 0).count(),
        fraction_dominated: per_episode.iter().filter(|r| r.dominated > 0).count() as f64
            / e.max(1) as f64,
        median_ratio: ratios.get(ratios.len() / 2).copied(),
        max_ratio: ratios.last().copied(),
        dominated_state_fraction: (!all.is_empty())
            .then(|| all.iter().filter(|r| r.ratio() > 1.0).count() as f64 / all.len() as f64),
        median_longest_run: runs.get(runs.len() / 2).copied(),
        proxy: None,
    }
}

/// Plans like [`crate::planners::Planner::plan`] (the same plan for the same generator) and also
/// records, at every constraint-active state, the force of the safety operation against the
/// learned score, with the normal-direction proxy when one is given. Plain Diffuser records
/// nothing.
///
/// # Errors
/// As [`crate::planners::Planner::plan`].
pub fn record_forces(
    planner: &mut crate::planners::DiffuserPlanner,
    query: &crate::planners::Query,
    rng: &mut rand_chacha::ChaCha8Rng,
    proxy: Option<&NormalProxy>,
) -> Result<(crate::planners::Plan, Vec<StepForce>), crate::planners::PlanError> {
    planner.plan_wrapping_filter(query, rng, |filter, sample| {
        let mut recorder = RuptureRecorder::new(filter, ACTION_DIM).with_proxy(proxy);
        let plan = sample(&mut recorder)?;
        Ok((plan, std::mem::take(&mut recorder.records)))
    })
}

/// Plans every episode with a guided planner, recording its forces (and, with a proxy, their
/// normal components); per-episode statistics and the summary.
///
/// # Errors
/// Planner errors, with the episode named.
pub fn measure_rupture(
    planner: &mut crate::planners::DiffuserPlanner,
    episodes: &[crate::eval::Episode],
    proxy: Option<&NormalProxy>,
) -> Result<(Vec<EpisodeRupture>, RuptureSummary), crate::planners::PlanError> {
    let mut per_episode = Vec::with_capacity(episodes.len());
    let mut all = Vec::new();
    crate::eval::for_each_plan(
        planner,
        episodes,
        |p, query, rng| record_forces(p, query, rng, proxy),
        |_, planned| {
            // A Diffuser-family planner has no graph, so it never answers "no safe route".
            if let Some((_, records)) = planned {
                per_episode.push(EpisodeRupture::from_records(&records));
                all.extend(records);
            }
        },
    )
    .map_err(|e| *e.source)?;
    let mut summary = summarize_rupture(&per_episode, &all);
    if let Some(p) = proxy {
        summary.proxy = summarize_proxy(&all, p, planner.n_steps());
    }
    Ok((per_episode, summary))
}
