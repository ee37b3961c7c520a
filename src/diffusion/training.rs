//! A training run of the trajectory denoiser on a dataset: preset, normaliser, window sampler,
//! trainer and curve, with checkpoints that resume bit for bit.
//!
//! **Generators.** The initial weights come from `ChaCha8(seed)`, stream 0. Optimiser step `s`
//! (0-based) uses its own generator `ChaCha8(seed)`, stream `s + 1` ([`step_rng`]), from which it
//! draws, in order: the horizon (uniform over the preset's list), the window starts, then the
//! trainer's diffusion steps and noise. No generator state crosses a step, so a run resumed from a
//! checkpoint at step `s` continues exactly as the uninterrupted run would.
//!
//! **Data.** Windows come from the training split only ([`Split::Train`]: every stretch of the
//! preset's [`Segmentation`] before the held-out last 5 %), see [`crate::diffusion::windows`].

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::{
    Named, fail, meta_json, named_values, read_file, split_state, state_tensors, store_from,
    write_file,
};
use super::trainer::first_action_weights;
use super::windows::Segmentation;
use super::{
    Batch, Conditions, CurvePoint, Denoiser, DiffusionError, DiffusionModel, DiffusionPreset,
    LossWeighting, Prediction, STATE_FORMAT, Schedule, Split, Trainer, TrajectoryNormalizer,
    WindowSampler, diffusion_loss,
};
use crate::dataset::Dataset;
use crate::nn::{Adam, Ema};

/// Parameter names of the U-Net's output convolution (Diffuser's `final_conv.1`).
const HEAD_PREFIX: &str = "final_conv.1.";

/// The generator of optimiser step `step`: `ChaCha8(seed)` on stream `step + 1`.
pub fn step_rng(seed: u64, step: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(step as u64 + 1);
    rng
}

/// A training run in progress.
pub struct TrainingRun<'a> {
    data: &'a Dataset,
    preset: DiffusionPreset,
    normalizer: TrajectoryNormalizer,
    windows: WindowSampler,
    trainer: Trainer,
    curve: Vec<CurvePoint>,
    interval_sum: f64,
    interval_steps: usize,
}

fn split_batch(
    batch: Batch,
    parts: usize,
    action_dim: usize,
) -> Result<Vec<Batch>, DiffusionError> {
    if parts <= 1 {
        return Ok(vec![batch]);
    }
    let n = batch.x0.dim(0)?;
    let size = n.div_ceil(parts);
    let mut out = Vec::with_capacity(parts);
    let mut start = 0;
    while start < n {
        let len = size.min(n - start);
        let x0 = batch.x0.narrow(0, start, len)?;
        let conditions = Conditions::endpoints(&x0, action_dim)?;
        out.push(Batch {
            x0,
            conditions,
            weights: batch.weights.clone(),
        });
        start += len;
    }
    Ok(out)
}

impl<'a> TrainingRun<'a> {
    /// A fresh run: normaliser fitted on `data`, weights initialised from the preset's seed.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for an invalid preset, or a horizon with no training window.
    pub fn new(data: &'a Dataset, preset: DiffusionPreset) -> Result<Self, DiffusionError> {
        preset.validate()?;
        let unet = preset.unet();
        // The preset's validation checked every horizon against the network; the sampler only
        // needs windows of each span to exist.
        let windows = WindowSampler::segmented(data, Split::Train, 1, preset.segmentation)?;
        for hb in &preset.horizons {
            windows.check_horizon(preset.span(hb.horizon))?;
        }
        let mut init = ChaCha8Rng::seed_from_u64(preset.seed);
        let trainer = Trainer::new(
            &unet,
            Schedule::cosine(preset.n_diffusion_steps)?,
            preset.train_config(),
            &mut init,
        )?;
        Ok(Self {
            data,
            normalizer: TrajectoryNormalizer::fit(data),
            windows,
            trainer,
            preset,
            curve: Vec::new(),
            interval_sum: 0.0,
            interval_steps: 0,
        })
    }

    /// A fresh run whose weights (and weight average) start from `source`'s, with a fresh
    /// optimiser state: a warm start. The preset records `source`'s content hash in
    /// [`DiffusionPreset::init_from`], so the model and state files say where they began, and
    /// `--resume` continues such a run bit for bit as any other.
    ///
    /// The network (width, multipliers, schedule length, resampling kernels, state-only or not)
    /// and the normaliser fitted on `data` must be `source`'s. When `source` predicts `x̂₀` and
    /// the run predicts `v`, the output convolution is negated: as `ᾱ_t → 0`, `v → −x₀`, so the
    /// negated `x̂₀` head already gives the run's target at high noise; the low-noise end is what
    /// the run then learns. Any other change of target copies the weights unchanged.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] naming the first field that differs; as [`TrainingRun::new`].
    pub fn warm_start(
        data: &'a Dataset,
        preset: DiffusionPreset,
        source: &DiffusionModel,
    ) -> Result<Self, DiffusionError> {
        let mut preset = preset;
        preset.init_from = Some(source.content_hash()?);
        let mut run = Self::new(data, preset)?;
        let (ours, theirs) = (&run.preset, &source.preset);
        let fields: [(&str, String, String); 6] = [
            ("dim", ours.dim.to_string(), theirs.dim.to_string()),
            (
                "dim_mults",
                format!("{:?}", ours.dim_mults),
                format!("{:?}", theirs.dim_mults),
            ),
            (
                "n_diffusion_steps",
                ours.n_diffusion_steps.to_string(),
                theirs.n_diffusion_steps.to_string(),
            ),
            (
                "states_only",
                ours.states_only.to_string(),
                theirs.states_only.to_string(),
            ),
            (
                "down_kernels",
                format!("{:?}", ours.unet().down_kernels),
                format!("{:?}", theirs.unet().down_kernels),
            ),
            (
                "up_kernels",
                format!("{:?}", ours.unet().up_kernels),
                format!("{:?}", theirs.unet().up_kernels),
            ),
        ];
        for (field, a, b) in fields {
            if a != b {
                return Err(DiffusionError::Config(format!(
                    "cannot warm-start: the preset's {field} is {a} but the source model's is {b}; \
                     use a preset with the source's network or start afresh"
                )));
            }
        }
        if run.normalizer != source.normalizer {
            return Err(DiffusionError::Config(format!(
                "cannot warm-start: the normaliser fitted on this dataset ({:?}) is not the source \
                 model's ({:?}); pass the dataset the source was trained on",
                run.normalizer, source.normalizer
            )));
        }
        // At high noise a velocity or preconditioned output tends to −x₀ (times a positive
        // scale), an x̂₀ network's output to x₀: their heads differ in sign.
        let negate_head = theirs.prediction() == Prediction::Sample
            && matches!(
                ours.prediction(),
                Prediction::Velocity | Prediction::Preconditioned { .. }
            );
        let specs = ours.unet().param_specs();
        let mut tensors = std::collections::HashMap::new();
        for (name, var) in source.params.names().iter().zip(source.params.vars()) {
            // A deep copy: the source's tensors are variables, and a variable built from one
            // would share its storage, so that training this run would rewrite the source.
            let t = var.as_tensor().copy()?;
            let t = if negate_head && name.starts_with(HEAD_PREFIX) {
                t.neg()?
            } else {
                t
            };
            tensors.insert(name.clone(), t);
        }
        let params = crate::nn::ParamStore::from_map(&specs, tensors)?;
        run.trainer = Trainer::from_params(
            &ours.unet(),
            Schedule::cosine(ours.n_diffusion_steps)?,
            ours.train_config(),
            params,
        )?;
        Ok(run)
    }

    /// Resumes from a training-state file written by [`TrainingRun::save_state`]; the dataset must
    /// be the one it was trained on.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] for a missing, truncated, foreign or modified file, or one
    /// trained on another dataset.
    pub fn resume(data: &'a Dataset, path: &Path) -> Result<Self, DiffusionError> {
        let retrain = "start afresh without --resume";
        let (meta, tensors) = read_file(path, STATE_FORMAT, retrain)?;
        let preset: DiffusionPreset = meta_json(path, &meta, "preset")?;
        preset
            .validate()
            .map_err(|e| fail(path, format!("recorded preset: {e}")))?;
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
        let unet = preset.unet();
        let [params, ema, m, v] = split_state(path, tensors)?;
        let params = store_from(path, &unet, params)?;
        let ordered = |group: Named| -> Result<Vec<Vec<f32>>, DiffusionError> {
            let store = store_from(path, &unet, group)?;
            Ok(named_values(&store)?.into_iter().map(|t| t.2).collect())
        };
        let (ema, m, v) = (ordered(ema)?, ordered(m)?, ordered(v)?);
        let step: usize = meta_json(path, &meta, "step")?;
        let adam_step: u64 = meta_json(path, &meta, "adam_step")?;
        let mut trainer = Trainer::from_params(
            &unet,
            Schedule::cosine(preset.n_diffusion_steps)?,
            preset.train_config(),
            params,
        )?;
        let config = preset.train_config();
        trainer.restore(
            step,
            Adam::from_state(config.lr, adam_step, m, v)?,
            Ema::new(config.ema_decay, config.ema_every, config.ema_start, &ema),
        )?;
        let windows = WindowSampler::segmented(data, Split::Train, 1, preset.segmentation)?;
        let (interval_sum, interval_steps): (f64, usize) = meta_json(path, &meta, "interval")?;
        Ok(Self {
            data,
            normalizer: meta_json(path, &meta, "normalizer")?,
            windows,
            trainer,
            curve: meta_json(path, &meta, "curve")?,
            preset,
            interval_sum,
            interval_steps,
        })
    }

    /// The preset.
    pub fn preset(&self) -> &DiffusionPreset {
        &self.preset
    }

    /// Sets or replaces the learning-rate decay of a run, e.g. to anneal a resumed one. The
    /// decay must not begin before the current step, so the run stays the one a fresh run with
    /// the amended preset would make, bit for bit.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for a decay that starts before the current step, one that
    /// replaces a decay already under way, or an invalid one.
    pub fn set_lr_decay(&mut self, decay: super::LrDecay) -> Result<(), DiffusionError> {
        let step = self.trainer.steps();
        if decay.start < step {
            return Err(DiffusionError::Config(format!(
                "the decay starts at step {} but the run is at step {step}; start it at {step} or later",
                decay.start
            )));
        }
        if let Some(old) = self.preset.lr_decay {
            if old.start < step && old != decay {
                return Err(DiffusionError::Config(format!(
                    "the run is already decaying its learning rate ({}:{}:{}); it cannot be changed mid-way",
                    old.start, old.end, old.final_lr
                )));
            }
        }
        let mut preset = self.preset.clone();
        preset.lr_decay = Some(decay);
        preset.validate()?;
        self.preset = preset;
        Ok(())
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> usize {
        self.trainer.steps()
    }

    /// The trainer.
    pub fn trainer(&self) -> &Trainer {
        &self.trainer
    }

    /// The normaliser.
    pub fn normalizer(&self) -> &TrajectoryNormalizer {
        &self.normalizer
    }

    /// The training curve so far.
    pub fn curve(&self) -> &[CurvePoint] {
        &self.curve
    }

    /// One optimiser step (see the module docs for the draws); returns the step's loss and the
    /// horizon used.
    ///
    /// # Errors
    /// Errors of the sampler or the network.
    pub fn step(&mut self) -> Result<(f32, usize), DiffusionError> {
        let mut rng = step_rng(self.preset.seed, self.trainer.steps());
        let hb = self.preset.horizons[rng.random_range(0..self.preset.horizons.len())];
        let p = &self.preset;
        let starts = self
            .windows
            .starts(p.span(hb.horizon), hb.batch, &mut rng)?;
        let x0 = WindowSampler::strided_windows(
            self.data,
            &self.normalizer,
            &starts,
            hb.horizon,
            p.jump,
            p.states_only,
        )?;
        let conditions = Conditions::endpoints(&x0, p.action_dim())?;
        let weights = (p.first_action_weight != 1.0)
            .then(|| {
                first_action_weights(
                    hb.horizon,
                    x0.dim(2)?,
                    p.action_dim(),
                    p.first_action_weight,
                )
            })
            .transpose()?;
        let batch = Batch {
            x0,
            conditions,
            weights,
        };
        let micro = split_batch(batch, self.preset.micro_batches, self.preset.action_dim())?;
        let lr = self.preset.lr_at(self.trainer.steps());
        self.trainer.set_lr(lr)?;
        let loss = self.trainer.step(&micro, &mut rng)?;
        self.interval_sum += f64::from(loss);
        self.interval_steps += 1;
        if self.trainer.steps() % self.preset.curve_every == 0 {
            self.curve.push(CurvePoint {
                step: self.trainer.steps(),
                loss: self.interval_sum / self.interval_steps as f64,
            });
            self.interval_sum = 0.0;
            self.interval_steps = 0;
        }
        Ok((loss, hb.horizon))
    }

    /// The shipped model: the EMA weights with the run's record.
    ///
    /// # Errors
    /// Candle allocation errors.
    pub fn model(&self) -> Result<DiffusionModel, DiffusionError> {
        Ok(DiffusionModel {
            preset: self.preset.clone(),
            normalizer: self.normalizer,
            params: self.trainer.ema_params()?,
            step: self.trainer.steps(),
            dataset_hash: self.data.meta.content_hash.clone(),
            curve: self.curve.clone(),
        })
    }

    /// Writes the shipped model (EMA weights) atomically; returns its content hash.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] if writing fails.
    pub fn save_model(&self, path: &Path) -> Result<String, DiffusionError> {
        self.model()?.save(path)
    }

    /// Writes the full training state atomically; returns its content hash.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] if writing fails.
    pub fn save_state(&self, path: &Path) -> Result<String, DiffusionError> {
        let model = self.model()?;
        let mut meta = model.meta(STATE_FORMAT);
        meta.insert("adam_step".into(), self.trainer.adam().steps().to_string());
        meta.insert(
            "interval".into(),
            serde_json::to_string(&(self.interval_sum, self.interval_steps)).expect("serialises"),
        );
        let params = named_values(self.trainer.params())?;
        let (m, v) = self.trainer.adam().moments();
        let tensors = state_tensors(&params, self.trainer.ema().values(), m, v);
        write_file(path, meta, &tensors)
    }
}

/// Held-out loss at one horizon.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HorizonLoss {
    /// Window length.
    pub horizon: usize,
    /// Windows evaluated.
    pub windows: usize,
    /// Mean denoising loss (normalised units, Diffuser's weighting).
    pub loss: f64,
}

/// The denoising loss of `model` (for its `prediction` target, unweighted whatever the training
/// weighting, so that models trained with and without Min-SNR compare) on `windows` held-out
/// windows of each horizon, at most 8192 tokens per forward pass. Windows, diffusion steps and
/// noise come from `ChaCha8(seed)` on a stream per horizon, so two models compared with the same
/// arguments see the same windows, steps and noise.
///
/// # Errors
/// [`DiffusionError::Config`] when the held-out split has no window of a horizon; network errors.
#[allow(clippy::too_many_arguments)]
pub fn held_out_loss(
    model: &dyn Denoiser,
    schedule: &Schedule,
    prediction: Prediction,
    data: &Dataset,
    normalizer: &TrajectoryNormalizer,
    segmentation: Segmentation,
    divisor: usize,
    horizons: &[usize],
    windows: usize,
    seed: u64,
) -> Result<Vec<HorizonLoss>, DiffusionError> {
    let sampler = WindowSampler::segmented(data, Split::HeldOut, divisor, segmentation)?;
    let max_tokens = 8192;
    horizons
        .iter()
        .map(|&h| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream((1u64 << 48) + h as u64);
            let per_pass = (max_tokens / h).max(1);
            let mut done = 0;
            let mut sum = 0f64;
            while done < windows {
                let n = per_pass.min(windows - done);
                let batch = sampler.sample(data, normalizer, h, n, &mut rng)?;
                let loss = diffusion_loss(
                    model,
                    schedule,
                    prediction,
                    LossWeighting::Uniform,
                    &batch,
                    &mut rng,
                )?;
                sum += f64::from(loss.to_scalar::<f32>()?) * n as f64;
                done += n;
            }
            Ok(HorizonLoss {
                horizon: h,
                windows,
                loss: sum / windows.max(1) as f64,
            })
        })
        .collect()
}

/// What [`TrainingRun::train_to`] reports while it runs, for a progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrainingEvent {
    /// One optimiser step was taken; the run is now at `step`.
    Step {
        /// The step reached.
        step: usize,
    },
    /// A new point of the loss curve (every `curve_every` steps).
    Curve {
        /// The step reached.
        step: usize,
        /// The curve's loss.
        loss: f64,
        /// Steps per second since the call began.
        steps_per_second: f64,
    },
    /// The model and the state were written.
    Saved {
        /// The step they hold.
        step: usize,
    },
}

/// What [`TrainingRun::train_to`] did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// The preset's name.
    pub preset: String,
    /// The step reached.
    pub steps: usize,
    /// Steps taken by this call.
    pub steps_this_run: usize,
    /// Wall-clock seconds of this call.
    pub seconds: f64,
    /// `steps_this_run / seconds`.
    pub steps_per_second: f64,
    /// The last point of the loss curve.
    pub last_curve_point: Option<CurvePoint>,
    /// The model file written.
    pub model: String,
    /// Its content hash.
    pub model_hash: String,
    /// The state file written.
    pub state: String,
}

impl TrainingRun<'_> {
    /// Trains to step `target`, writing the model to `out` and the full state to `state` at
    /// every checkpoint (every `checkpoint_every` steps, every `checkpoint_seconds` of wall
    /// time) and at the end, and reporting each step, curve point and save to `on_event`.
    /// Interrupted and resumed from `state`, the run continues bit for bit.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] when the run is already beyond `target`; training and file
    /// errors.
    pub fn train_to(
        &mut self,
        target: usize,
        out: &Path,
        state: &Path,
        mut on_event: impl FnMut(TrainingEvent),
    ) -> Result<TrainSummary, DiffusionError> {
        let start_step = self.steps();
        if start_step > target {
            return Err(DiffusionError::Config(format!(
                "the training state is at step {start_step}, beyond the requested {target} steps"
            )));
        }
        let preset = self.preset().clone();
        let started = std::time::Instant::now();
        let mut last_save = std::time::Instant::now();
        let mut model_hash = String::new();
        let save = |run: &TrainingRun<'_>| -> Result<String, DiffusionError> {
            run.save_state(state)?;
            run.save_model(out)
        };
        while self.steps() < target {
            self.step()?;
            let s = self.steps();
            on_event(TrainingEvent::Step { step: s });
            if s % preset.curve_every == 0
                && let Some(p) = self.curve().last()
            {
                let rate = (s - start_step) as f64 / started.elapsed().as_secs_f64();
                on_event(TrainingEvent::Curve {
                    step: s,
                    loss: p.loss,
                    steps_per_second: rate,
                });
            }
            let by_time = preset.checkpoint_seconds > 0.0
                && last_save.elapsed().as_secs_f64() >= preset.checkpoint_seconds;
            if s % preset.checkpoint_every == 0 || by_time || s == target {
                model_hash = save(self)?;
                last_save = std::time::Instant::now();
                on_event(TrainingEvent::Saved { step: s });
            }
        }
        if model_hash.is_empty() {
            model_hash = save(self)?;
        }
        let seconds = started.elapsed().as_secs_f64();
        let done = self.steps() - start_step;
        Ok(TrainSummary {
            preset: preset.name.clone(),
            steps: self.steps(),
            steps_this_run: done,
            seconds,
            steps_per_second: done as f64 / seconds.max(1e-9),
            last_curve_point: self.curve().last().copied(),
            model: out.display().to_string(),
            model_hash,
            state: state.display().to_string(),
        })
    }
}
