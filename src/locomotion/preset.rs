//! Training presets of the locomotion denoiser (locomotion specification §2.2): one network per
//! task on state–action rows `[a | s]`, `T = 20` cosine steps, `x̂₀`-prediction without clamping,
//! loss weight 10 on the first action, and the start-and-end conditioning mix `p_end`.
//!
//! Each built-in preset is the TOML file `models/loco/diffusion-<name>.toml`, compiled in.

use serde::{Deserialize, Serialize};

use crate::diffusion::{
    DiffusionError, HorizonBatch, LossWeighting, LrDecay, Prediction, TrainConfig,
};
use crate::nn::UnetConfig;

/// Widths of one locomotion task's data, by gymnasium id.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TaskDims {
    /// gymnasium's id (`Hopper-v4`, `Walker2d-v4`).
    pub env: &'static str,
    /// Observation width `O`.
    pub obs_dim: usize,
    /// Action width `A`.
    pub act_dim: usize,
    /// Width of qpos and of qvel, `nq`.
    pub nq: usize,
}

/// The two tasks' widths (gymnasium's `Hopper-v4` and `Walker2d-v4`).
pub const TASKS: [TaskDims; 2] = [
    TaskDims {
        env: "Hopper-v4",
        obs_dim: 11,
        act_dim: 3,
        nq: 6,
    },
    TaskDims {
        env: "Walker2d-v4",
        obs_dim: 17,
        act_dim: 6,
        nq: 9,
    },
];

impl TaskDims {
    /// The widths of a task by gymnasium id.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for an id that is not a locomotion task.
    pub fn of(env: &str) -> Result<Self, DiffusionError> {
        TASKS.iter().copied().find(|t| t.env == env).ok_or_else(|| {
            DiffusionError::Config(format!(
                "{env:?} is not a locomotion task; use Hopper-v4 or Walker2d-v4"
            ))
        })
    }

    /// Width of a trajectory row.
    pub fn transition_dim(&self) -> usize {
        self.act_dim + self.obs_dim
    }
}

/// Everything that defines a locomotion denoiser's training run (stored in every checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocoDiffusionPreset {
    /// Preset name.
    pub name: String,
    /// The task, by gymnasium id (`Hopper-v4`, `Walker2d-v4`).
    pub env: String,
    /// U-Net base width (32).
    pub dim: usize,
    /// U-Net channel multipliers (recommended `[1, 2, 4]`; Diffuser's locomotion `[1, 2, 4, 8]`).
    pub dim_mults: Vec<usize>,
    /// Kernels of the downsamplers (default Diffuser's 3 on every level; SHD's levels: 3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub down_kernels: Option<Vec<usize>>,
    /// Kernels of the upsamplers (default Diffuser's 4 on every level; SHD's levels: 3, so that
    /// the odd horizons 9 and 5 come back to their length).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up_kernels: Option<Vec<usize>>,
    /// Actions per row (SHD's high level: 4, rows `[a_{4k} … a_{4k+3} | s_{4k}]`; default 1,
    /// Diffuser's `[a_k | s_k]`). See [`super::windows`].
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub jump: usize,
    /// Diffusion steps `T` of the cosine schedule (Diffuser's locomotion: 20).
    pub n_diffusion_steps: usize,
    /// Horizons drawn from, one per optimiser step, uniformly.
    pub horizons: Vec<HorizonBatch>,
    /// Data-parallel micro-batches per step.
    pub micro_batches: usize,
    /// Optimiser steps of a full run.
    pub steps: usize,
    /// Adam learning rate (2e−4).
    pub lr: f64,
    /// Optional linear decay of the learning rate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_decay: Option<LrDecay>,
    /// EMA decay (0.995).
    pub ema_decay: f64,
    /// EMA update period in steps (10).
    pub ema_every: usize,
    /// Step from which the EMA averages instead of copying (2000).
    pub ema_start: usize,
    /// Seed of the initialisation and of every step's generator.
    pub seed: u64,
    /// Probability that a training window pins its last state as well as its first.
    pub p_end: f64,
    /// Loss weight of the first step's action (Diffuser's `action_weight`: 10).
    pub first_action_weight: f64,
    /// Let windows run past an episode's end into zero padding (Diffuser's `use_padding`).
    #[serde(default)]
    pub pad_episodes: bool,
    /// Write checkpoints every this many steps (and at the end).
    pub checkpoint_every: usize,
    /// Also write checkpoints every this many seconds (0: never by time).
    pub checkpoint_seconds: f64,
    /// Record the mean training loss every this many steps.
    pub curve_every: usize,
}

pub(crate) fn one() -> usize {
    1
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's `skip_serializing_if` passes a reference
pub(crate) fn is_one(v: &usize) -> bool {
    *v == 1
}

/// Names of the built-in presets.
pub const LOCO_PRESET_NAMES: [&str; 7] = [
    "loco-smoke",
    "loco-hopper",
    "loco-walker2d",
    "shd-hl-hopper",
    "shd-ll-hopper",
    "shd-hl-walker2d",
    "shd-ll-walker2d",
];

impl LocoDiffusionPreset {
    /// A built-in preset by name.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] listing the names for an unknown one.
    pub fn named(name: &str) -> Result<Self, DiffusionError> {
        let text = match name {
            "loco-smoke" => include_str!("../../models/loco/diffusion-smoke.toml"),
            "loco-hopper" => include_str!("../../models/loco/diffusion-hopper.toml"),
            "loco-walker2d" => include_str!("../../models/loco/diffusion-walker2d.toml"),
            "shd-hl-hopper" => include_str!("../../models/loco/shd-hl-hopper.toml"),
            "shd-ll-hopper" => include_str!("../../models/loco/shd-ll-hopper.toml"),
            "shd-hl-walker2d" => include_str!("../../models/loco/shd-hl-walker2d.toml"),
            "shd-ll-walker2d" => include_str!("../../models/loco/shd-ll-walker2d.toml"),
            _ => {
                return Err(DiffusionError::Config(format!(
                    "unknown locomotion preset {name:?}; choose one of {LOCO_PRESET_NAMES:?} or \
                     pass a TOML file"
                )));
            }
        };
        Self::from_toml(text)
    }

    /// Parses and validates a preset from TOML.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for malformed TOML or invalid values.
    pub fn from_toml(text: &str) -> Result<Self, DiffusionError> {
        let p: Self = toml::from_str(text).map_err(|e| {
            DiffusionError::Config(format!("not a locomotion diffusion preset: {e}"))
        })?;
        p.validate()?;
        Ok(p)
    }

    /// The preset as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a preset serialises")
    }

    /// The task's widths.
    ///
    /// # Errors
    /// As [`TaskDims::of`].
    pub fn task(&self) -> Result<TaskDims, DiffusionError> {
        TaskDims::of(&self.env)
    }

    /// The U-Net: Diffuser's temporal U-Net on rows of `jump` actions and one observation, with
    /// the preset's resampling kernels where it names them.
    ///
    /// # Errors
    /// As [`TaskDims::of`].
    pub fn unet(&self) -> Result<UnetConfig, DiffusionError> {
        let task = self.task()?;
        let unet = UnetConfig::diffuser(
            self.jump * task.act_dim + task.obs_dim,
            self.dim,
            &self.dim_mults,
        );
        let down = self
            .down_kernels
            .clone()
            .unwrap_or(unet.down_kernels.clone());
        let up = self.up_kernels.clone().unwrap_or(unet.up_kernels.clone());
        Ok(unet.with_resampling(&down, &up))
    }

    /// The trainer options: `x̂₀`-prediction, uniform weighting.
    pub fn train_config(&self) -> TrainConfig {
        TrainConfig {
            lr: self.lr,
            ema_decay: self.ema_decay,
            ema_every: self.ema_every,
            ema_start: self.ema_start,
            prediction: Prediction::Sample,
            weighting: LossWeighting::Uniform,
        }
    }

    /// The learning rate of the update from `step` to `step + 1`.
    pub fn lr_at(&self, step: usize) -> f64 {
        LrDecay::rate(self.lr_decay, self.lr, step)
    }

    /// Checks the values.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] naming the first bad value.
    pub fn validate(&self) -> Result<(), DiffusionError> {
        let bad = |s: String| Err(DiffusionError::Config(s));
        if self.jump == 0 {
            return bad("jump must be at least 1 (1: one action per row)".into());
        }
        let unet = self.unet()?;
        unet.validate()?;
        if self.n_diffusion_steps == 0 {
            return bad("n_diffusion_steps must be at least 1".into());
        }
        if self.horizons.is_empty() {
            return bad("horizons must list at least one horizon".into());
        }
        for hb in &self.horizons {
            if let Err(e) = unet.check_horizon(hb.horizon) {
                return bad(format!("horizon {}: {e}", hb.horizon));
            }
            if hb.batch < self.micro_batches.max(1) {
                return bad(format!(
                    "batch {} of horizon {} is smaller than micro_batches {}",
                    hb.batch, hb.horizon, self.micro_batches
                ));
            }
        }
        if !(0.0..=1.0).contains(&self.p_end) {
            return bad(format!("p_end {} must lie in [0, 1]", self.p_end));
        }
        if !(self.first_action_weight.is_finite() && self.first_action_weight > 0.0) {
            return bad(format!(
                "first_action_weight {} must be positive",
                self.first_action_weight
            ));
        }
        if self.micro_batches == 0 || self.checkpoint_every == 0 || self.curve_every == 0 {
            return bad(
                "micro_batches, checkpoint_every and curve_every must be at least 1".into(),
            );
        }
        if let Some(d) = self.lr_decay {
            d.validate()?;
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("lr {} must be positive", self.lr));
        }
        if self.checkpoint_seconds.is_nan() || self.checkpoint_seconds < 0.0 {
            return bad("checkpoint_seconds must be non-negative".into());
        }
        Ok(())
    }
}
