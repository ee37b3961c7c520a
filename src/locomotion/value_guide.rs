//! The value guide of Diffuser's guided sampling for locomotion (locomotion specification §2.3):
//! a [`ValueNet`] regressing the discounted return from a window's first row, trained on noised
//! windows, then frozen and used through its input gradient ([`crate::diffusion::guide`]).
//!
//! **Targets** (Diffuser's `ValueDataset`): `G_s = Σ_{k ≥ 0} γ^k r_{s+k}` to the end of the
//! episode, not cut at the horizon; the last reward of an episode that ended by termination
//! carries `termination_penalty` (−100); a timeout gets no bootstrap. The network regresses
//! `(G − mean)/std` of the training rows' targets, and [`ValueNet`] maps its output back to
//! return units.
//!
//! **Inputs**: the window's `x_t = √ᾱ_t·x₀ + √(1 − ᾱ_t)·ε` at `t ~ U{0 … T−1}`, with the first
//! state (and, for a bridge guide, the last) inpainted. Loss: mean squared error.
//!
//! **Generators**: initial weights from `ChaCha8(seed)` stream 0; step `s` draws from
//! `ChaCha8(seed)` stream `s + 1` the horizon, the window starts, then per item the step `t`, then
//! the noise in row-major order. Runs resume bit for bit.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::model::{fail, json, meta_json, named_values, read};
use super::windows::micro_batches;
use super::{GaussianNormalizer, LocoWindows, TaskDims};
use crate::dataset::LocomotionDataset;
use crate::diffusion::checkpoint::{split_state, state_tensors};
use crate::diffusion::training::step_rng;
use crate::diffusion::{CurvePoint, DiffusionError, HorizonBatch, LrDecay, Schedule, Split};
use crate::nn::{Adam, Ema, ParamStore, ValueConfig, ValueNet};

/// Value of the `format` metadata key of a value-guide model.
pub const VALUE_GUIDE_FORMAT: &str = "g2sd-loco-value-guide/1";
/// Value of the `format` metadata key of a value-guide training state.
pub const VALUE_GUIDE_STATE_FORMAT: &str = "g2sd-loco-value-guide-state/1";

/// Everything that defines a value guide's training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValueGuidePreset {
    /// Preset name.
    pub name: String,
    /// The task, by gymnasium id.
    pub env: String,
    /// Base width (32).
    pub dim: usize,
    /// Channel multipliers (recommended `[1, 2, 4]`).
    pub dim_mults: Vec<usize>,
    /// Diffusion steps `T`; must equal the denoiser's.
    pub n_diffusion_steps: usize,
    /// Horizons drawn from, one per step; all must leave the same final length.
    pub horizons: Vec<HorizonBatch>,
    /// Discount γ (0.99).
    pub gamma: f64,
    /// Added to the last reward of a terminated episode (Diffuser: −100).
    pub termination_penalty: f64,
    /// Also pin the last state (a bridge guide, Hierarchical Diffuser's low level).
    #[serde(default)]
    pub condition_end: bool,
    /// Actions per row, as the denoiser it guides (SHD's high level: 4; default 1).
    #[serde(
        default = "super::preset::one",
        skip_serializing_if = "super::preset::is_one"
    )]
    pub jump: usize,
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
    /// Step from which the EMA averages (2000).
    pub ema_start: usize,
    /// Seed.
    pub seed: u64,
    /// Write checkpoints every this many steps (and at the end).
    pub checkpoint_every: usize,
    /// Also write checkpoints every this many seconds (0: never by time).
    pub checkpoint_seconds: f64,
    /// Record the mean training loss every this many steps.
    pub curve_every: usize,
}

/// Names of the built-in value-guide presets.
pub const VALUE_GUIDE_PRESET_NAMES: [&str; 7] = [
    "value-smoke",
    "value-hopper",
    "value-walker2d",
    "value-shd-hl-hopper",
    "value-shd-ll-hopper",
    "value-shd-hl-walker2d",
    "value-shd-ll-walker2d",
];

impl ValueGuidePreset {
    /// A built-in preset by name.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] listing the names for an unknown one.
    pub fn named(name: &str) -> Result<Self, DiffusionError> {
        let text = match name {
            "value-smoke" => include_str!("../../models/loco/value-smoke.toml"),
            "value-hopper" => include_str!("../../models/loco/value-hopper.toml"),
            "value-walker2d" => include_str!("../../models/loco/value-walker2d.toml"),
            "value-shd-hl-hopper" => include_str!("../../models/loco/value-shd-hl-hopper.toml"),
            "value-shd-ll-hopper" => include_str!("../../models/loco/value-shd-ll-hopper.toml"),
            "value-shd-hl-walker2d" => {
                include_str!("../../models/loco/value-shd-hl-walker2d.toml")
            }
            "value-shd-ll-walker2d" => {
                include_str!("../../models/loco/value-shd-ll-walker2d.toml")
            }
            _ => {
                return Err(DiffusionError::Config(format!(
                    "unknown value-guide preset {name:?}; choose one of \
                     {VALUE_GUIDE_PRESET_NAMES:?} or pass a TOML file"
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
        let p: Self = toml::from_str(text)
            .map_err(|e| DiffusionError::Config(format!("not a value-guide preset: {e}")))?;
        p.validate()?;
        Ok(p)
    }

    /// The network shape.
    ///
    /// # Errors
    /// As [`TaskDims::of`].
    pub fn network(&self) -> Result<ValueConfig, DiffusionError> {
        let task = TaskDims::of(&self.env)?;
        Ok(ValueConfig {
            transition_dim: self.jump * task.act_dim + task.obs_dim,
            dim: self.dim,
            dim_mults: self.dim_mults.clone(),
        })
    }

    /// The first horizon, whose head every horizon shares.
    pub fn head_horizon(&self) -> usize {
        self.horizons.first().map_or(0, |h| h.horizon)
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
        let net = self.network()?;
        net.validate()?;
        if self.horizons.is_empty() {
            return bad("horizons must list at least one horizon".into());
        }
        for hb in &self.horizons {
            if hb.horizon < 2 || hb.batch == 0 {
                return bad(format!(
                    "horizon {} with batch {}: both must be positive (horizon ≥ 2)",
                    hb.horizon, hb.batch
                ));
            }
            if !net.same_head(hb.horizon, self.head_horizon()) {
                return bad(format!(
                    "horizon {} leaves length {} after the downsamplers, horizon {} leaves {}; \
                     one value head serves only horizons of one final length",
                    hb.horizon,
                    net.final_len(hb.horizon),
                    self.head_horizon(),
                    net.final_len(self.head_horizon())
                ));
            }
        }
        if self.n_diffusion_steps == 0 {
            return bad("n_diffusion_steps must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad(format!("gamma {} must lie in [0, 1]", self.gamma));
        }
        if !self.termination_penalty.is_finite() {
            return bad("termination_penalty must be finite".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0 && (0.0..=1.0).contains(&self.ema_decay)) {
            return bad(format!(
                "lr {} must be positive and ema_decay {} in [0, 1]",
                self.lr, self.ema_decay
            ));
        }
        if let Some(d) = self.lr_decay {
            d.validate()?;
        }
        if self.checkpoint_every == 0 || self.curve_every == 0 {
            return bad("checkpoint_every and curve_every must be at least 1".into());
        }
        if self.checkpoint_seconds.is_nan() || self.checkpoint_seconds < 0.0 {
            return bad("checkpoint_seconds must be non-negative".into());
        }
        Ok(())
    }
}

/// The discounted return to the episode's end of every row: `G_t = r_t + γ·G_{t+1}` inside an
/// episode, the recursion ending at its last row, whose reward carries `termination_penalty`
/// when the episode ended by termination.
pub fn returns_to_go(data: &LocomotionDataset, gamma: f64, termination_penalty: f64) -> Vec<f64> {
    let mut out = vec![0f64; data.len()];
    for ep in super::episodes(data) {
        let last = ep.end - 1;
        let mut g = 0f64;
        for t in ep.rev() {
            let mut r = f64::from(data.rewards[t]);
            if t == last && data.terminals[t] {
                r += termination_penalty;
            }
            g = r + gamma * g;
            out[t] = g;
        }
    }
    out
}

/// Mean and population standard deviation (1 when zero) of `values`.
fn standardisation(values: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = values.clone().count().max(1) as f64;
    let mean = values.clone().sum::<f64>() / n;
    let var = values.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    let std = var.sqrt();
    (
        mean,
        if std > 0.0 && std.is_finite() {
            std
        } else {
            1.0
        },
    )
}

/// A trained value guide.
pub struct ValueGuideModel {
    /// The training preset.
    pub preset: ValueGuidePreset,
    /// The normaliser of the trajectories it reads (the denoiser's: both are fitted on the
    /// same dataset).
    pub normalizer: GaussianNormalizer,
    /// Mean and standard deviation of the training targets, in return units.
    pub target: (f64, f64),
    /// The averaged weights.
    pub params: ParamStore,
    /// Optimiser steps behind the weights.
    pub step: usize,
    /// Content hash of the dataset trained on.
    pub dataset_hash: String,
    /// The training curve.
    pub curve: Vec<CurvePoint>,
}

impl ValueGuideModel {
    fn meta(&self, format: &str) -> HashMap<String, String> {
        let mut meta = HashMap::new();
        meta.insert("format".into(), format.into());
        meta.insert("preset".into(), json(&self.preset));
        meta.insert("env".into(), self.preset.env.clone());
        meta.insert("normalizer".into(), json(&self.normalizer));
        meta.insert("target".into(), json(&self.target));
        meta.insert("dataset_hash".into(), self.dataset_hash.clone());
        meta.insert("step".into(), self.step.to_string());
        meta.insert("curve".into(), json(&self.curve));
        meta
    }

    fn from_parts(
        path: &Path,
        meta: &HashMap<String, String>,
        tensors: crate::io::NamedF32,
    ) -> Result<Self, DiffusionError> {
        let preset: ValueGuidePreset = meta_json(path, meta, "preset")?;
        preset
            .validate()
            .map_err(|e| fail(path, format!("recorded preset: {e}")))?;
        let specs = preset.network()?.param_specs(preset.head_horizon());
        let map = tensors
            .into_iter()
            .map(|(n, shape, v)| Ok((n, Tensor::from_vec(v, shape.as_slice(), &Device::Cpu)?)))
            .collect::<Result<HashMap<_, _>, DiffusionError>>()?;
        let params = ParamStore::from_map(&specs, map).map_err(|e| fail(path, e.to_string()))?;
        Ok(Self {
            preset,
            normalizer: meta_json(path, meta, "normalizer")?,
            target: meta_json(path, meta, "target")?,
            params,
            step: meta_json(path, meta, "step")?,
            dataset_hash: meta
                .get("dataset_hash")
                .cloned()
                .ok_or_else(|| fail(path, "metadata \"dataset_hash\" is missing"))?,
            curve: meta_json(path, meta, "curve")?,
        })
    }

    /// Writes the model file atomically; returns its content hash.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] if writing fails.
    pub fn save(&self, path: &Path) -> Result<String, DiffusionError> {
        crate::io::write_checkpoint(
            path,
            self.meta(VALUE_GUIDE_FORMAT),
            &named_values(&self.params)?,
        )
        .map_err(|e| fail(path, e))
    }

    /// Reads a model file, checking format, parameters and content hash.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] for a missing, truncated, foreign or modified file.
    pub fn load(path: &Path) -> Result<Self, DiffusionError> {
        let (meta, tensors) = read(
            path,
            VALUE_GUIDE_FORMAT,
            "retrain with `g2sd train value-guide`",
        )?;
        Self::from_parts(path, &meta, tensors)
    }

    /// The content hash of the model's file.
    ///
    /// # Errors
    /// Candle errors reading the weights.
    pub fn content_hash(&self) -> Result<String, DiffusionError> {
        Ok(crate::io::checkpoint_hash(
            &self.meta(VALUE_GUIDE_FORMAT),
            &named_values(&self.params)?,
        ))
    }

    /// The frozen network, in return units.
    ///
    /// # Errors
    /// Network construction errors (none for a loaded model).
    pub fn network(&self) -> Result<ValueNet, DiffusionError> {
        Ok(ValueNet::new(
            &self.preset.network()?,
            &self.params.detached(),
            self.preset.head_horizon(),
            self.target,
        )?)
    }
}

/// A value-guide training run in progress.
pub struct ValueGuideRun<'a> {
    data: &'a LocomotionDataset,
    preset: ValueGuidePreset,
    normalizer: GaussianNormalizer,
    windows: LocoWindows,
    returns: Vec<f64>,
    target: (f64, f64),
    schedule: Schedule,
    params: ParamStore,
    adam: Adam,
    ema: Ema,
    step: usize,
    curve: Vec<CurvePoint>,
    interval: (f64, usize),
}

fn flat(params: &ParamStore) -> Result<Vec<Vec<f32>>, DiffusionError> {
    Ok(named_values(params)?.into_iter().map(|t| t.2).collect())
}

impl<'a> ValueGuideRun<'a> {
    /// A fresh run on `data`: normaliser fitted on it, weights from the preset's seed.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for an invalid preset or a dataset of another task.
    pub fn new(
        data: &'a LocomotionDataset,
        preset: ValueGuidePreset,
    ) -> Result<Self, DiffusionError> {
        preset.validate()?;
        let task = TaskDims::of(&preset.env)?;
        if data.meta.env != task.env {
            return Err(DiffusionError::Config(format!(
                "the preset {:?} is for {} but the dataset holds {}; pass a {} dataset",
                preset.name, task.env, data.meta.env, task.env
            )));
        }
        let windows = LocoWindows::new(data, Split::Train, false)?.with_jump(preset.jump)?;
        let returns = returns_to_go(data, preset.gamma, preset.termination_penalty);
        let target = standardisation(
            windows
                .episodes()
                .iter()
                .flat_map(|r| r.clone())
                .map(|i| returns[i]),
        );
        let mut init = ChaCha8Rng::seed_from_u64(preset.seed);
        let specs = preset.network()?.param_specs(preset.head_horizon());
        let params = ParamStore::init(&specs, &mut init)?;
        let sizes: Vec<usize> = params.vars().iter().map(|v| v.elem_count()).collect();
        let values = flat(&params)?;
        Ok(Self {
            data,
            normalizer: GaussianNormalizer::fit(data),
            windows,
            returns,
            target,
            schedule: Schedule::cosine(preset.n_diffusion_steps)?,
            adam: Adam::new(preset.lr, &sizes),
            ema: Ema::new(
                preset.ema_decay,
                preset.ema_every,
                preset.ema_start,
                &values,
            ),
            params,
            preset,
            step: 0,
            curve: Vec::new(),
            interval: (0.0, 0),
        })
    }

    /// Resumes from a state file written by [`ValueGuideRun::save_state`].
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] for a bad file or one trained on another dataset.
    pub fn resume(data: &'a LocomotionDataset, path: &Path) -> Result<Self, DiffusionError> {
        let (meta, tensors) = read(
            path,
            VALUE_GUIDE_STATE_FORMAT,
            "start afresh without --resume",
        )?;
        let preset: ValueGuidePreset = meta_json(path, &meta, "preset")?;
        let dataset_hash = meta.get("dataset_hash").cloned().unwrap_or_default();
        if dataset_hash != data.meta.content_hash {
            return Err(fail(
                path,
                format!(
                    "trained on dataset {dataset_hash:?}, not on this one ({:?}); pass the \
                     original dataset or start afresh",
                    data.meta.content_hash
                ),
            ));
        }
        let mut run = Self::new(data, preset).map_err(|e| fail(path, e.to_string()))?;
        let groups = split_state(path, tensors)?;
        let specs = run.preset.network()?.param_specs(run.preset.head_horizon());
        let store = |group: crate::io::NamedF32| -> Result<ParamStore, DiffusionError> {
            let map = group
                .into_iter()
                .map(|(n, shape, v)| Ok((n, Tensor::from_vec(v, shape.as_slice(), &Device::Cpu)?)))
                .collect::<Result<HashMap<_, _>, DiffusionError>>()?;
            ParamStore::from_map(&specs, map).map_err(|e| fail(path, e.to_string()))
        };
        let [params, ema, m, v] = groups;
        run.params = store(params)?;
        let (ema, m, v) = (flat(&store(ema)?)?, flat(&store(m)?)?, flat(&store(v)?)?);
        let adam_step: u64 = meta_json(path, &meta, "adam_step")?;
        run.adam = Adam::from_state(run.preset.lr, adam_step, m, v)?;
        run.ema = Ema::new(
            run.preset.ema_decay,
            run.preset.ema_every,
            run.preset.ema_start,
            &ema,
        );
        run.step = meta_json(path, &meta, "step")?;
        run.curve = meta_json(path, &meta, "curve")?;
        run.interval = meta_json(path, &meta, "interval")?;
        let recorded: (f64, f64) = meta_json(path, &meta, "target")?;
        if recorded != run.target {
            return Err(fail(
                path,
                "the recorded target scale differs from this dataset's",
            ));
        }
        Ok(run)
    }

    /// The preset.
    pub fn preset(&self) -> &ValueGuidePreset {
        &self.preset
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.params.num_params()
    }

    /// A batch of noised windows and standardised targets from `rng`: windows of `h` rows at
    /// `n` starts, steps `t`, and the inputs `x_t` with the conditions inpainted.
    fn batch<R: Rng + ?Sized>(
        &self,
        sampler: &LocoWindows,
        h: usize,
        n: usize,
        rng: &mut R,
    ) -> Result<(Tensor, Vec<usize>, Tensor), DiffusionError> {
        let starts = sampler.starts(h, n, rng)?;
        let x0 = sampler.windows(self.data, &self.normalizer, &starts, h)?;
        let t: Vec<usize> = (0..n)
            .map(|_| rng.random_range(0..self.schedule.n_steps()))
            .collect();
        let noise = crate::diffusion::sampler_gaussian(rng, x0.dims3()?)?;
        let a = crate::diffusion::per_step_column(&t, |s| {
            f64::from(self.schedule.sqrt_alphas_cumprod()[s])
        })?;
        let b = crate::diffusion::per_step_column(&t, |s| {
            f64::from(self.schedule.sqrt_one_minus_alphas_cumprod()[s])
        })?;
        let x_t = (x0.broadcast_mul(&a)? + noise.broadcast_mul(&b)?)?;
        let end = vec![self.preset.condition_end; n];
        let act_cols = self.preset.jump * self.normalizer.act_dim();
        let conditions = micro_batches(&x0, &end, act_cols, 1, None)?
            .pop()
            .expect("one batch")
            .conditions;
        let x_t = conditions.inpaint(&x_t)?;
        let (mean, std) = self.target;
        let y: Vec<f32> = starts
            .iter()
            .map(|&s| ((self.returns[s] - mean) / std) as f32)
            .collect();
        Ok((x_t, t, Tensor::from_vec(y, (n, 1), &Device::Cpu)?))
    }

    /// One optimiser step; returns its loss (standardised units).
    ///
    /// # Errors
    /// Errors of the sampler or the network.
    pub fn step(&mut self) -> Result<f32, DiffusionError> {
        let mut rng = step_rng(self.preset.seed, self.step);
        let hb = self.preset.horizons[rng.random_range(0..self.preset.horizons.len())];
        let (x_t, t, y) = self.batch(&self.windows, hb.horizon, hb.batch, &mut rng)?;
        let net = ValueNet::new(
            &self.preset.network()?,
            &self.params.tracked(),
            self.preset.head_horizon(),
            (0.0, 1.0),
        )?;
        let loss = (net.forward_raw(&x_t, &t)? - y)?.sqr()?.mean_all()?;
        let value = loss.to_scalar::<f32>()?;
        let grads = loss.backward()?;
        let vars = self.params.vars();
        let flat_grads = vars
            .iter()
            .map(|v| match grads.get(v.as_tensor()) {
                Some(g) => Ok(g.flatten_all()?.to_vec1::<f32>()?),
                None => Ok(vec![0.0; v.elem_count()]),
            })
            .collect::<Result<Vec<_>, DiffusionError>>()?;
        self.adam.lr = LrDecay::rate(self.preset.lr_decay, self.preset.lr, self.step);
        self.adam.step_vars(vars, &flat_grads)?;
        self.ema.after_step(self.step, &flat(&self.params)?)?;
        self.step += 1;
        self.interval.0 += f64::from(value);
        self.interval.1 += 1;
        if self.step % self.preset.curve_every == 0 {
            self.curve.push(CurvePoint {
                step: self.step,
                loss: self.interval.0 / self.interval.1 as f64,
            });
            self.interval = (0.0, 0);
        }
        Ok(value)
    }

    /// The model: EMA weights with the run's record.
    ///
    /// # Errors
    /// Candle allocation errors.
    pub fn model(&self) -> Result<ValueGuideModel, DiffusionError> {
        let specs = self
            .preset
            .network()?
            .param_specs(self.preset.head_horizon());
        let map = specs
            .iter()
            .zip(self.ema.values())
            .map(|(spec, v)| {
                Ok((
                    spec.name.clone(),
                    Tensor::from_vec(v.clone(), spec.shape.as_slice(), &Device::Cpu)?,
                ))
            })
            .collect::<Result<HashMap<_, _>, DiffusionError>>()?;
        Ok(ValueGuideModel {
            preset: self.preset.clone(),
            normalizer: self.normalizer.clone(),
            target: self.target,
            params: ParamStore::from_map(&specs, map)?,
            step: self.step,
            dataset_hash: self.data.meta.content_hash.clone(),
            curve: self.curve.clone(),
        })
    }

    /// Writes the full training state atomically.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] if writing fails.
    pub fn save_state(&self, path: &Path) -> Result<String, DiffusionError> {
        let model = self.model()?;
        let mut meta = model.meta(VALUE_GUIDE_STATE_FORMAT);
        meta.insert("adam_step".into(), self.adam.steps().to_string());
        meta.insert("interval".into(), json(&self.interval));
        let params = named_values(&self.params)?;
        let (m, v) = self.adam.moments();
        let tensors = state_tensors(&params, self.ema.values(), m, v);
        crate::io::write_checkpoint(path, meta, &tensors).map_err(|e| fail(path, e))
    }

    /// Trains to step `target`, writing model and state at every checkpoint and at the end;
    /// `on_step(step, curve_loss)` is called after each step (with the new curve point's loss
    /// when one was recorded).
    ///
    /// # Errors
    /// [`DiffusionError::Config`] when already beyond `target`; training and file errors.
    pub fn train_to(
        &mut self,
        target: usize,
        out: &Path,
        state: &Path,
        mut on_step: impl FnMut(usize, Option<f64>),
    ) -> Result<String, DiffusionError> {
        if self.step > target {
            return Err(DiffusionError::Config(format!(
                "the training state is at step {}, beyond the requested {target} steps",
                self.step
            )));
        }
        let mut last_save = std::time::Instant::now();
        let mut hash = String::new();
        while self.step < target {
            self.step()?;
            let s = self.step;
            let point = (s % self.preset.curve_every == 0)
                .then(|| self.curve.last().map(|p| p.loss))
                .flatten();
            on_step(s, point);
            let by_time = self.preset.checkpoint_seconds > 0.0
                && last_save.elapsed().as_secs_f64() >= self.preset.checkpoint_seconds;
            if s % self.preset.checkpoint_every == 0 || by_time || s == target {
                self.save_state(state)?;
                hash = self.model()?.save(out)?;
                last_save = std::time::Instant::now();
            }
        }
        if hash.is_empty() {
            self.save_state(state)?;
            hash = self.model()?.save(out)?;
        }
        Ok(hash)
    }

    /// Held-out fit of `model` at step `t`: `(mse, r²)` in return units over `windows` windows
    /// of horizon `h` from the held-out episodes, drawn from `ChaCha8(seed)`. With `shuffle`,
    /// the targets are paired with the windows in reverse order (a control whose R² should be
    /// about 0 or below).
    ///
    /// # Errors
    /// [`DiffusionError::Config`] when the held-out split has no window of `h` rows.
    pub fn held_out_fit(
        &self,
        model: &ValueNet,
        h: usize,
        t: usize,
        windows: usize,
        seed: u64,
        shuffle: bool,
    ) -> Result<(f64, f64), DiffusionError> {
        let held =
            LocoWindows::new(self.data, Split::HeldOut, false)?.with_jump(self.preset.jump)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let starts = held.starts(h, windows, &mut rng)?;
        let x0 = held.windows(self.data, &self.normalizer, &starts, h)?;
        let x_t = if t == 0 {
            x0.clone()
        } else {
            let noise = crate::diffusion::sampler_gaussian(&mut rng, x0.dims3()?)?;
            let a = f64::from(self.schedule.sqrt_alphas_cumprod()[t]);
            let b = f64::from(self.schedule.sqrt_one_minus_alphas_cumprod()[t]);
            (x0.affine(a, 0.0)? + noise.affine(b, 0.0)?)?
        };
        let pred = model.forward(&x_t, &vec![t; windows])?;
        let mut truth: Vec<f64> = starts.iter().map(|&s| self.returns[s]).collect();
        if shuffle {
            truth.reverse();
        }
        let mean = truth.iter().sum::<f64>() / truth.len().max(1) as f64;
        let sse: f64 = pred.iter().zip(&truth).map(|(p, y)| (p - y).powi(2)).sum();
        let sst: f64 = truth.iter().map(|y| (y - mean).powi(2)).sum();
        let n = truth.len().max(1) as f64;
        Ok((sse / n, 1.0 - sse / sst.max(f64::MIN_POSITIVE)))
    }
}
