//! A training run of the locomotion denoiser, resumable bit for bit.
//!
//! **Generators**, as for the Maze2D denoiser ([`crate::diffusion::training::step_rng`]): the
//! initial weights come from `ChaCha8(seed)`, stream 0; optimiser step `s` draws, from
//! `ChaCha8(seed)` on stream `s + 1` and in this order, the horizon (uniform over the preset's
//! list), the window starts, the end-condition flags ([`LocoWindows::sample`]), then the
//! trainer's diffusion steps and noise per micro-batch. No generator state crosses a step.
//!
//! **Data**: windows of the training split only (every episode before the held-out last 5 %).

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::model::{fail, json, meta_json, named_values, read, store_from};
use super::windows::micro_batches;
use super::{
    GaussianNormalizer, LOCO_STATE_FORMAT, LocoDiffusionModel, LocoDiffusionPreset, LocoWindows,
};
use crate::dataset::LocomotionDataset;
use crate::diffusion::checkpoint::{split_state, state_tensors};
use crate::diffusion::training::{TrainingEvent, step_rng};
use crate::diffusion::{
    CurvePoint, Denoiser, DiffusionError, LossWeighting, Prediction, Schedule, Split, Trainer,
    diffusion_loss, first_action_weights,
};
use crate::nn::{Adam, Ema};

/// A locomotion training run in progress.
pub struct LocoTrainingRun<'a> {
    data: &'a LocomotionDataset,
    preset: LocoDiffusionPreset,
    normalizer: GaussianNormalizer,
    windows: LocoWindows,
    trainer: Trainer,
    curve: Vec<CurvePoint>,
    interval_sum: f64,
    interval_steps: usize,
}

/// Checks that `data` is a dataset of the preset's task.
fn check_task(
    data: &LocomotionDataset,
    preset: &LocoDiffusionPreset,
) -> Result<(), DiffusionError> {
    let task = preset.task()?;
    if data.meta.env != task.env || data.obs_dim != task.obs_dim || data.act_dim != task.act_dim {
        return Err(DiffusionError::Config(format!(
            "the preset {:?} is for {} but the dataset holds {} ({} observations, {} actions); \
             pass a {} dataset or the other task's preset",
            preset.name, task.env, data.meta.env, data.obs_dim, data.act_dim, task.env
        )));
    }
    Ok(())
}

impl<'a> LocoTrainingRun<'a> {
    /// A fresh run: normaliser fitted on `data`, weights initialised from the preset's seed.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for an invalid preset, a dataset of another task, or a horizon
    /// with no training window.
    pub fn new(
        data: &'a LocomotionDataset,
        preset: LocoDiffusionPreset,
    ) -> Result<Self, DiffusionError> {
        preset.validate()?;
        check_task(data, &preset)?;
        let windows =
            LocoWindows::new(data, Split::Train, preset.pad_episodes)?.with_jump(preset.jump)?;
        for hb in &preset.horizons {
            if windows.count(hb.horizon) == 0 {
                return Err(DiffusionError::Config(format!(
                    "no training episode holds a window of {} rows; use a shorter horizon",
                    windows.span(hb.horizon)
                )));
            }
        }
        let mut init = ChaCha8Rng::seed_from_u64(preset.seed);
        let trainer = Trainer::new(
            &preset.unet()?,
            Schedule::cosine(preset.n_diffusion_steps)?,
            preset.train_config(),
            &mut init,
        )?;
        Ok(Self {
            data,
            normalizer: GaussianNormalizer::fit(data),
            windows,
            trainer,
            preset,
            curve: Vec::new(),
            interval_sum: 0.0,
            interval_steps: 0,
        })
    }

    /// Resumes from a state file written by [`LocoTrainingRun::save_state`].
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] for a missing, truncated, foreign or modified file, or one
    /// trained on another dataset.
    pub fn resume(data: &'a LocomotionDataset, path: &Path) -> Result<Self, DiffusionError> {
        let (meta, tensors) = read(path, LOCO_STATE_FORMAT, "start afresh without --resume")?;
        let preset: LocoDiffusionPreset = meta_json(path, &meta, "preset")?;
        preset
            .validate()
            .map_err(|e| fail(path, format!("recorded preset: {e}")))?;
        check_task(data, &preset).map_err(|e| fail(path, e.to_string()))?;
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
        let unet = preset.unet()?;
        let [params, ema, m, v] = split_state(path, tensors)?;
        let params = store_from(path, &unet, params)?;
        let ordered = |group| -> Result<Vec<Vec<f32>>, DiffusionError> {
            let store = store_from(path, &unet, group)?;
            Ok(named_values(&store)?.into_iter().map(|t| t.2).collect())
        };
        let (ema, m, v) = (ordered(ema)?, ordered(m)?, ordered(v)?);
        let step: usize = meta_json(path, &meta, "step")?;
        let adam_step: u64 = meta_json(path, &meta, "adam_step")?;
        let config = preset.train_config();
        let mut trainer = Trainer::from_params(
            &unet,
            Schedule::cosine(preset.n_diffusion_steps)?,
            config.clone(),
            params,
        )?;
        trainer.restore(
            step,
            Adam::from_state(config.lr, adam_step, m, v)?,
            Ema::new(config.ema_decay, config.ema_every, config.ema_start, &ema),
        )?;
        let (interval_sum, interval_steps) = meta_json(path, &meta, "interval")?;
        Ok(Self {
            data,
            normalizer: meta_json(path, &meta, "normalizer")?,
            windows: LocoWindows::new(data, Split::Train, preset.pad_episodes)?
                .with_jump(preset.jump)?,
            trainer,
            curve: meta_json(path, &meta, "curve")?,
            preset,
            interval_sum,
            interval_steps,
        })
    }

    /// The preset.
    pub fn preset(&self) -> &LocoDiffusionPreset {
        &self.preset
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
    pub fn normalizer(&self) -> &GaussianNormalizer {
        &self.normalizer
    }

    /// The training curve so far.
    pub fn curve(&self) -> &[CurvePoint] {
        &self.curve
    }

    /// One optimiser step; returns its loss and the horizon drawn.
    ///
    /// # Errors
    /// Errors of the window sampler or the network.
    pub fn step(&mut self) -> Result<(f32, usize), DiffusionError> {
        let mut rng = step_rng(self.preset.seed, self.trainer.steps());
        let p = &self.preset;
        let hb = p.horizons[rng.random_range(0..p.horizons.len())];
        let (x0, end) = self.windows.sample(
            self.data,
            &self.normalizer,
            hb.horizon,
            hb.batch,
            p.p_end,
            &mut rng,
        )?;
        let act_dim = p.jump * self.normalizer.act_dim();
        let weights = (p.first_action_weight != 1.0)
            .then(|| first_action_weights(hb.horizon, x0.dim(2)?, act_dim, p.first_action_weight))
            .transpose()?;
        let micro = micro_batches(&x0, &end, act_dim, p.micro_batches, weights.as_ref())?;
        let lr = p.lr_at(self.trainer.steps());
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

    /// The model: the EMA weights with the run's record.
    ///
    /// # Errors
    /// Candle allocation errors.
    pub fn model(&self) -> Result<LocoDiffusionModel, DiffusionError> {
        Ok(LocoDiffusionModel {
            preset: self.preset.clone(),
            normalizer: self.normalizer.clone(),
            params: self.trainer.ema_params()?,
            step: self.trainer.steps(),
            dataset_hash: self.data.meta.content_hash.clone(),
            curve: self.curve.clone(),
        })
    }

    /// Writes the full training state atomically; returns its content hash.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] if writing fails.
    pub fn save_state(&self, path: &Path) -> Result<String, DiffusionError> {
        let model = self.model()?;
        let mut meta = model.meta(LOCO_STATE_FORMAT);
        meta.insert("adam_step".into(), self.trainer.adam().steps().to_string());
        meta.insert(
            "interval".into(),
            json(&(self.interval_sum, self.interval_steps)),
        );
        let params = named_values(self.trainer.params())?;
        let (m, v) = self.trainer.adam().moments();
        let tensors = state_tensors(&params, self.trainer.ema().values(), m, v);
        crate::io::write_checkpoint(path, meta, &tensors).map_err(|e| fail(path, e))
    }

    /// Trains to step `target`, writing the model to `out` and the state to `state` at every
    /// checkpoint (by step count and by wall time) and at the end; reports progress to
    /// `on_event`. Interrupted and resumed from `state`, the run continues bit for bit.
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
    ) -> Result<LocoTrainSummary, DiffusionError> {
        let start_step = self.steps();
        if start_step > target {
            return Err(DiffusionError::Config(format!(
                "the training state is at step {start_step}, beyond the requested {target} steps"
            )));
        }
        let started = std::time::Instant::now();
        let mut last_save = std::time::Instant::now();
        let mut model_hash = String::new();
        let save = |run: &LocoTrainingRun<'_>| -> Result<String, DiffusionError> {
            run.save_state(state)?;
            run.model()?.save(out)
        };
        while self.steps() < target {
            self.step()?;
            let s = self.steps();
            on_event(TrainingEvent::Step { step: s });
            if s % self.preset.curve_every == 0
                && let Some(p) = self.curve.last()
            {
                let rate = (s - start_step) as f64 / started.elapsed().as_secs_f64();
                on_event(TrainingEvent::Curve {
                    step: s,
                    loss: p.loss,
                    steps_per_second: rate,
                });
            }
            let by_time = self.preset.checkpoint_seconds > 0.0
                && last_save.elapsed().as_secs_f64() >= self.preset.checkpoint_seconds;
            if s % self.preset.checkpoint_every == 0 || by_time || s == target {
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
        Ok(LocoTrainSummary {
            preset: self.preset.name.clone(),
            env: self.preset.env.clone(),
            steps: self.steps(),
            steps_this_run: done,
            seconds,
            steps_per_second: done as f64 / seconds.max(1e-9),
            last_curve_point: self.curve.last().copied(),
            model: out.display().to_string(),
            model_hash,
            state: state.display().to_string(),
        })
    }
}

/// What [`LocoTrainingRun::train_to`] did.
#[derive(Debug, Clone, Serialize)]
pub struct LocoTrainSummary {
    /// The preset's name.
    pub preset: String,
    /// The task.
    pub env: String,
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

/// The shape of the windows a loss is measured on: rows and actions per row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowShape {
    /// Rows `H`.
    pub horizon: usize,
    /// Actions per row (1: Diffuser's rows; SHD's high level: 4).
    pub jump: usize,
}

/// The unweighted `x̂₀` denoising loss of `model` on `windows` held-out windows of `shape` (rows
/// and actions per row, see [`super::windows`]) with start-only conditions (`p_end = 0`) and,
/// separately, start-and-end conditions (`p_end = 1`), at most 8192 tokens per pass. Windows, steps and noise come from
/// `ChaCha8(seed)` on a stream per horizon, so two models compared with the same arguments see
/// the same draws. Returns `(start_only, both_ends)`.
///
/// # Errors
/// [`DiffusionError::Config`] when the held-out split has no window of that shape; network
/// errors.
pub fn held_out_loss(
    model: &dyn Denoiser,
    schedule: &Schedule,
    data: &LocomotionDataset,
    normalizer: &GaussianNormalizer,
    shape: WindowShape,
    windows: usize,
    seed: u64,
) -> Result<(f64, f64), DiffusionError> {
    let (h, jump) = (shape.horizon, shape.jump);
    let sampler = LocoWindows::new(data, Split::HeldOut, false)?.with_jump(jump)?;
    let per_pass = (8192 / h.max(1)).max(1);
    let mut out = [0f64; 2];
    for (slot, p_end) in [0.0, 1.0].into_iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream((1u64 << 48) + h as u64);
        let (mut done, mut sum) = (0, 0f64);
        while done < windows {
            let n = per_pass.min(windows - done);
            let (x0, end) = sampler.sample(data, normalizer, h, n, p_end, &mut rng)?;
            let batch = micro_batches(&x0, &end, jump * normalizer.act_dim(), 1, None)?
                .pop()
                .expect("one batch");
            let loss = diffusion_loss(
                model,
                schedule,
                Prediction::Sample,
                LossWeighting::Uniform,
                &batch,
                &mut rng,
            )?;
            sum += f64::from(loss.to_scalar::<f32>()?) * n as f64;
            done += n;
        }
        out[slot] = sum / windows.max(1) as f64;
    }
    Ok((out[0], out[1]))
}
