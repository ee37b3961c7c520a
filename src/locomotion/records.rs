//! The records of the locomotion episode loop (locomotion specification §§4.3, 7): what each
//! planning call and each episode recorded, and the aggregate metrics of a run. Plain data, so
//! that result files can be read, summarised and tabulated without MuJoCo; the loop that fills
//! them is [`super::rhc`] (feature `mujoco`).

use serde::{Deserialize, Serialize};

use crate::diffusion::SafetyStats;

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

/// How a G2SD call left an unsafe code (locomotion specification §3.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Recovery {
    /// Through the safe out-neighbour of the highest transition probability.
    Neighbour,
    /// Through the safe code nearest the observation in latent space (flagged: no safe
    /// out-neighbour).
    Nearest,
}

/// What one G2SD call did (specification §7: the route, `M`, recovery, cache hits and misses).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct G2sdCall {
    /// The observation's code.
    pub code: u32,
    /// The route's codes from its start (the code itself, or the recovery start) to its end;
    /// empty for a fallback call.
    pub route: Vec<u32>,
    /// How an unsafe code was left, if it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recovery: Option<Recovery>,
    /// Tail bridges taken from the cache in this call.
    pub cache_hits: usize,
    /// Tail bridges sampled and stored in this call.
    pub cache_misses: usize,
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
    /// The counts of the call's safety operation (Truncated, CG, SafeDiffuser), summed over its
    /// reverse steps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safety: Option<SafetyStats>,
    /// G2SD's route, recovery and cache use in the call (G2SD only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub g2sd: Option<G2sdCall>,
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
    /// The first call's planned actions, unnormalised (with [`EpisodeRecord::first_plan`], the
    /// plan whose dynamics residual is measured).
    #[serde(default)]
    pub first_plan_actions: Vec<Vec<f64>>,
    /// The first plan's dynamics residual (§7.5; `None` for a plan of one row, and in files
    /// written before it was measured).
    #[serde(default)]
    pub first_plan_residual: Option<f64>,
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
    /// The mean over episodes of the first plan's dynamics residual (§7.5), where measured.
    #[serde(default)]
    pub mean_first_plan_residual: Option<f64>,
    /// The safety operation's counts over every call, for methods that have one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safety: Option<SafetyStats>,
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
        mean_first_plan_residual: {
            let r: Vec<f64> = records
                .iter()
                .filter_map(|r| r.first_plan_residual)
                .collect();
            (!r.is_empty()).then(|| r.iter().sum::<f64>() / r.len() as f64)
        },
        safety: calls.iter().filter_map(|c| c.safety).reduce(|mut a, b| {
            a.add(&b);
            a
        }),
    }
}
