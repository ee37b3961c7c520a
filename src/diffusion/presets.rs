//! Training presets of the trajectory denoiser: `smoke` (seconds, for tests), `default` (what
//! ships, sized for two CPU cores) and `paper` (Diffuser's network and step count, for a long run).
//! Each is defined once, as the TOML file `models/diffusion-<preset>.toml`, which the binary
//! compiles in (`include_str!`): the built-in preset is the file.
//!
//! **Mixed horizons.** One checkpoint serves both G2SD's segments (`N = 32`) and Diffuser's long
//! plans (`H = 384`): every optimiser step draws one entry of [`DiffusionPreset::horizons`]
//! uniformly from the step's generator and trains on a batch of that horizon. The U-Net is
//! fully convolutional, so the same weights apply at any horizon divisible by its divisor; what
//! changes with the horizon is the receptive field the network must learn to use and the range of
//! displacements between the pinned endpoints. Batch sizes are chosen so that every entry has
//! about the same number of tokens (`horizon × batch`): the cost of a step, which is linear in the
//! token count, then does not depend on the draw, and each horizon gets the same share of compute
//! and of gradient signal per step. The intermediate horizons (64, 128) cover the segment lengths
//! between the two that are used and make the long-range behaviour learnt at 384 consistent with
//! the short one.

use serde::{Deserialize, Serialize};

use super::{DiffusionError, LossWeighting, Prediction, TrainConfig};
use crate::nn::UnetConfig;

use super::windows::{ACTION_DIM, Segmentation, TRANSITION_DIM};

/// One horizon of the mixture and the batch size used with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct HorizonBatch {
    /// Window length.
    pub horizon: usize,
    /// Windows per optimiser step.
    pub batch: usize,
}

/// Everything that defines a training run (stored in every checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffusionPreset {
    /// Preset name.
    pub name: String,
    /// U-Net base width (Diffuser: 32).
    pub dim: usize,
    /// U-Net channel multipliers (Diffuser Maze2D: `[1, 4, 8]`).
    pub dim_mults: Vec<usize>,
    /// Diffusion steps `T` of the cosine schedule (Diffuser: 256).
    pub n_diffusion_steps: usize,
    /// The horizons drawn from, one per optimiser step, uniformly.
    pub horizons: Vec<HorizonBatch>,
    /// Micro-batches per step (gradient accumulation; each batch is split into this many parts).
    pub micro_batches: usize,
    /// Optimiser steps of a full run.
    pub steps: usize,
    /// Adam learning rate (2e−4).
    pub lr: f64,
    /// EMA decay (0.995).
    pub ema_decay: f64,
    /// EMA update period in steps (10).
    pub ema_every: usize,
    /// Step from which the EMA averages instead of copying (2000).
    pub ema_start: usize,
    /// Seed of the initialisation and of every step's generator.
    pub seed: u64,
    /// Write checkpoints every this many steps (and at the end).
    pub checkpoint_every: usize,
    /// Also write checkpoints when this many seconds of training have passed since the last one
    /// (0: never by time). Affects only when files are written, never the trained weights.
    pub checkpoint_seconds: f64,
    /// Record the mean training loss every this many steps.
    pub curve_every: usize,
    /// Keep every `jump`-th state of a window of `(horizon − 1)·jump + 1` dataset rows
    /// (Hierarchical Diffuser's high level: 15; 1 for every other model).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub jump: usize,
    /// Model states only, without actions (Hierarchical Diffuser's high level).
    #[serde(default, skip_serializing_if = "is_false")]
    pub states_only: bool,
    /// Loss weight of the first step's action (Hierarchical Diffuser's low level: 10; 1 means
    /// unweighted, Diffuser's setting).
    #[serde(default = "unit", skip_serializing_if = "is_unit")]
    pub first_action_weight: f64,
    /// Downsampler kernels, one per level but the last (default: 3 each).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub down_kernels: Option<Vec<usize>>,
    /// Upsampler kernels in the order applied (default: 4 each).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up_kernels: Option<Vec<usize>>,
    /// Train the network to predict the noise `ε` instead of `x₀` (Diffuser's `predict_epsilon`;
    /// its Maze2D configs use `False`, the default here). With `ε`-prediction the recovered
    /// `x̂₀ = √(1/ᾱ_t)·x_t − √(1/ᾱ_t − 1)·ε̂` tends to `x_t` at small noise, so a network that is
    /// still inaccurate there cannot add more error than the remaining noise to the final sample.
    #[serde(default, skip_serializing_if = "is_false")]
    pub predict_epsilon: bool,
    /// Train the network to predict the velocity `v = √ᾱ_t·ε − √(1 − ᾱ_t)·x₀` (Salimans & Ho,
    /// 2022), from which `x̂₀ = √ᾱ_t·x_t − √(1 − ᾱ_t)·v̂`. A departure from Diffuser's Maze2D
    /// setting: `x̂₀` tends to `x_t` at small noise as under `ε`-prediction, while at large noise
    /// the target tends to `−x₀`, so the global shape is learnt as under `x̂₀`-prediction.
    #[serde(default, skip_serializing_if = "is_false")]
    pub predict_velocity: bool,
    /// Train the preconditioned output of Karras et al. (2022) with this data scale `σ_d`
    /// ([`Prediction::Preconditioned`]; `σ_d = 1` is `v`-prediction). Exclusive with
    /// `predict_epsilon` and `predict_velocity`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub edm_sigma_data: Option<f64>,
    /// Weight the loss by Min-SNR-γ (Hang et al., 2023) with this cap ([`LossWeighting::MinSnr`];
    /// none: every item weight 1, as Diffuser).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_snr_gamma: Option<f64>,
    /// How the dataset is cut into the paths that windows lie in (default `goal-stretch`, the
    /// project's first models; `d4rl-target` is Diffuser's `maze2d_set_terminals`).
    #[serde(default, skip_serializing_if = "is_goal_stretch")]
    pub segmentation: Segmentation,
    /// The content hash of the model whose weights started the run (`--init-from`; none for a
    /// run from the seed's initialisation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<String>,
    /// An optional linear decay of the learning rate (none: `lr` throughout, as Diffuser).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_decay: Option<LrDecay>,
}

/// A linear learning-rate decay: `lr` up to step `start`, falling linearly to `final_lr` at step
/// `end`, and `final_lr` after. Annealing the step size lets the weights settle below the noise
/// floor that a constant rate leaves, which matters for the precision of `x̂₀` at small noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LrDecay {
    /// Last step at the full rate.
    pub start: usize,
    /// First step at the final rate.
    pub end: usize,
    /// The final rate.
    pub final_lr: f64,
}

impl LrDecay {
    /// The learning rate at `step` of a run at rate `lr` with an optional decay.
    pub fn rate(decay: Option<Self>, lr: f64, step: usize) -> f64 {
        match decay {
            None => lr,
            Some(d) if step <= d.start => lr,
            Some(d) if step >= d.end => d.final_lr,
            Some(d) => {
                let f = (step - d.start) as f64 / (d.end - d.start) as f64;
                lr + f * (d.final_lr - lr)
            }
        }
    }

    /// Checks that the decay ends after it starts and at a positive rate.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] naming the problem.
    pub fn validate(&self) -> Result<(), DiffusionError> {
        if self.end <= self.start {
            return Err(DiffusionError::Config(format!(
                "lr_decay ends at step {} but starts at {}; the end must come later",
                self.end, self.start
            )));
        }
        if !(self.final_lr.is_finite() && self.final_lr > 0.0) {
            return Err(DiffusionError::Config(format!(
                "lr_decay final_lr {} must be positive",
                self.final_lr
            )));
        }
        Ok(())
    }

    /// Parses `START:END:FINAL_LR`, e.g. `133000:143000:2e-5`.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for another shape or unparsable numbers.
    pub fn parse(text: &str) -> Result<Self, DiffusionError> {
        let bad = || {
            DiffusionError::Config(format!(
                "learning-rate decay {text:?}: expected START:END:FINAL_LR, e.g. 133000:143000:2e-5"
            ))
        };
        let parts: Vec<&str> = text.split(':').map(str::trim).collect();
        let [start, end, final_lr] = parts.as_slice() else {
            return Err(bad());
        };
        Ok(Self {
            start: start.parse().map_err(|_| bad())?,
            end: end.parse().map_err(|_| bad())?,
            final_lr: final_lr.parse().map_err(|_| bad())?,
        })
    }
}

fn one() -> usize {
    1
}

fn is_one(v: &usize) -> bool {
    *v == 1
}

fn is_false(v: &bool) -> bool {
    !*v
}

fn is_goal_stretch(s: &Segmentation) -> bool {
    *s == Segmentation::GoalStretch
}

fn unit() -> f64 {
    1.0
}

fn is_unit(v: &f64) -> bool {
    *v == 1.0
}

/// Names of the built-in presets.
pub const PRESET_NAMES: [&str; 7] = [
    "smoke",
    "default",
    "paper",
    "hd-high",
    "hd-high-d4rl",
    "hd-low",
    "diffuser-h384",
];

impl DiffusionPreset {
    /// A built-in preset, parsed from its file `models/diffusion-<name>.toml`, which is compiled
    /// into the binary: one definition of each preset, the file a user reads and edits.
    fn builtin(name: &str, text: &str) -> Self {
        Self::from_toml(text).unwrap_or_else(|e| {
            panic!("the built-in preset file models/diffusion-{name}.toml does not parse: {e}")
        })
    }

    /// `hd-high`: Hierarchical Diffuser's high level (baselines spec §4.1) on the shipped network
    /// size: 26 subgoal states 15 steps apart (a 376-row window), states only, T = 256, down
    /// kernels (4, 3) and up kernels (3, 4) (the corrected pair; the published (3, 3) returns 25
    /// states), batch 64 (the original's 32 × 2).
    pub fn hd_high() -> Self {
        Self::builtin(
            "hd-high",
            include_str!("../../models/diffusion-hd-high.toml"),
        )
    }

    /// `hd-high-d4rl`: `hd-high` on windows cut by Diffuser's `maze2d_set_terminals`
    /// (`d4rl-target`), its rate annealed to 10⁻⁵ over the last 3 000 of 12 000 steps; meant to be
    /// warm-started from an `hd-high` model (HD's shipped high level is that chain).
    pub fn hd_high_d4rl() -> Self {
        Self::builtin(
            "hd-high-d4rl",
            include_str!("../../models/diffusion-hd-high-d4rl.toml"),
        )
    }

    /// `hd-low`: Hierarchical Diffuser's low level (§4.3) on the shipped network size: windows of
    /// 16 steps with actions, T = 128, first-action loss weight 10, kernels (4, 4) both ways,
    /// batch 64.
    pub fn hd_low() -> Self {
        Self::builtin("hd-low", include_str!("../../models/diffusion-hd-low.toml"))
    }

    /// `smoke`: a tiny network (dim 8, mults (1, 2)), 16 diffusion steps, horizons {8, 32} with
    /// 64 tokens per step; a few hundred steps train in seconds.
    pub fn smoke() -> Self {
        Self::builtin("smoke", include_str!("../../models/diffusion-smoke.toml"))
    }

    /// `default`: what ships; sized to train on two CPU cores in about 75 minutes (see the
    /// project's benchmarks for the measured step rate).
    pub fn default_preset() -> Self {
        Self::builtin(
            "default",
            include_str!("../../models/diffusion-default.toml"),
        )
    }

    /// `paper`: Diffuser's Maze2D network (dim 32, mults (1, 4, 8)), T = 256, 2·10⁶ steps of
    /// 24 576 tokens (Diffuser's 2 × 32 windows of 384), mixed over {32, 64, 128, 384}.
    pub fn paper() -> Self {
        Self::builtin("paper", include_str!("../../models/diffusion-paper.toml"))
    }

    /// `diffuser-h384`: the Diffuser-family model of the baselines (Diffuser, Truncated, CG,
    /// SafeDiffuser): the shipped network size, windows of H = 384 only, cut by Diffuser's
    /// `maze2d_set_terminals` (`d4rl-target`), batch 8, and `v`-prediction (a departure from
    /// Diffuser's `x̂₀`-prediction, chosen because `x̂₀`-prediction leaves the lowest noise level
    /// worse denoised than the identity; see the model card). Meant to be warm-started from the
    /// `default` model with `--init-from`.
    pub fn diffuser_h384() -> Self {
        Self::builtin(
            "diffuser-h384",
            include_str!("../../models/diffusion-diffuser-h384.toml"),
        )
    }

    /// A built-in preset by name.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] listing the names for an unknown one.
    pub fn named(name: &str) -> Result<Self, DiffusionError> {
        match name {
            "smoke" => Ok(Self::smoke()),
            "default" => Ok(Self::default_preset()),
            "paper" => Ok(Self::paper()),
            "hd-high" => Ok(Self::hd_high()),
            "hd-high-d4rl" => Ok(Self::hd_high_d4rl()),
            "hd-low" => Ok(Self::hd_low()),
            "diffuser-h384" => Ok(Self::diffuser_h384()),
            _ => Err(DiffusionError::Config(format!(
                "unknown preset {name:?}; choose one of {PRESET_NAMES:?} or pass a TOML file"
            ))),
        }
    }

    /// Parses a preset from TOML (the format of `models/diffusion-<preset>.toml`).
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for malformed TOML or invalid values.
    pub fn from_toml(text: &str) -> Result<Self, DiffusionError> {
        let p: Self = toml::from_str(text)
            .map_err(|e| DiffusionError::Config(format!("not a diffusion preset: {e}")))?;
        p.validate()?;
        Ok(p)
    }

    /// The preset as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a preset serialises")
    }

    /// The U-Net of the preset.
    pub fn unet(&self) -> UnetConfig {
        let transition = if self.states_only {
            TRANSITION_DIM - ACTION_DIM
        } else {
            TRANSITION_DIM
        };
        let mut unet = UnetConfig::diffuser(transition, self.dim, &self.dim_mults);
        if let Some(k) = &self.down_kernels {
            unet.down_kernels = k.clone();
        }
        if let Some(k) = &self.up_kernels {
            unet.up_kernels = k.clone();
        }
        unet
    }

    /// Action features per trajectory step (0 for a states-only model).
    pub fn action_dim(&self) -> usize {
        if self.states_only { 0 } else { ACTION_DIM }
    }

    /// Dataset rows a window of `horizon` states spans.
    pub fn span(&self, horizon: usize) -> usize {
        (horizon.max(1) - 1) * self.jump + 1
    }

    /// What the network predicts under this preset.
    pub fn prediction(&self) -> Prediction {
        if let Some(sigma_data) = self.edm_sigma_data {
            Prediction::Preconditioned { sigma_data }
        } else if self.predict_epsilon {
            Prediction::Noise
        } else if self.predict_velocity {
            Prediction::Velocity
        } else {
            Prediction::Sample
        }
    }

    /// The trainer options of the preset (`x̂₀`-prediction, as Diffuser on Maze2D, unless
    /// `predict_epsilon`).
    pub fn train_config(&self) -> TrainConfig {
        TrainConfig {
            lr: self.lr,
            ema_decay: self.ema_decay,
            ema_every: self.ema_every,
            ema_start: self.ema_start,
            prediction: self.prediction(),
            weighting: match self.min_snr_gamma {
                Some(gamma) => LossWeighting::MinSnr { gamma },
                None => LossWeighting::Uniform,
            },
        }
    }

    /// The learning rate of the update that takes the run from `step` to `step + 1`.
    pub fn lr_at(&self, step: usize) -> f64 {
        LrDecay::rate(self.lr_decay, self.lr, step)
    }

    /// Checks the values.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] naming the first bad value.
    pub fn validate(&self) -> Result<(), DiffusionError> {
        let bad = |s: String| Err(DiffusionError::Config(s));
        let unet = self.unet();
        unet.validate()?;
        if self.jump == 0 {
            return bad("jump must be at least 1".into());
        }
        if let Some(sd) = self.edm_sigma_data {
            if !(sd.is_finite() && sd > 0.0) {
                return bad(format!("edm_sigma_data {sd} must be positive"));
            }
            if self.predict_epsilon || self.predict_velocity {
                return bad(
                    "edm_sigma_data excludes predict_epsilon and predict_velocity; set one of the three"
                        .into(),
                );
            }
        }
        if let Some(g) = self.min_snr_gamma {
            if !(g.is_finite() && g > 0.0) {
                return bad(format!("min_snr_gamma {g} must be positive"));
            }
        }
        if self.predict_epsilon && self.predict_velocity {
            return bad(
                "predict_epsilon and predict_velocity are exclusive; set at most one".into(),
            );
        }
        if !(self.first_action_weight.is_finite() && self.first_action_weight > 0.0) {
            return bad(format!(
                "first_action_weight {} must be positive",
                self.first_action_weight
            ));
        }
        if self.states_only && self.first_action_weight != 1.0 {
            return bad("a states-only model has no action to weight".into());
        }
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
        if self.micro_batches == 0 || self.checkpoint_every == 0 || self.curve_every == 0 {
            return bad(
                "micro_batches, checkpoint_every and curve_every must be at least 1".into(),
            );
        }
        if let Some(d) = self.lr_decay {
            d.validate()?;
        }
        if self.checkpoint_seconds.is_nan() || self.checkpoint_seconds < 0.0 {
            return bad("checkpoint_seconds must be non-negative".into());
        }
        Ok(())
    }
}
