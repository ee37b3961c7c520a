//! Training of the denoiser: Diffuser's loss with inpainted conditions, gradient accumulation, Adam
//! and the weight average.
//!
//! Loss for a batch of clean windows `x₀`: `t ~ U{0, …, T−1}` per item and `ε ~ N(0, I)` (drawn in
//! that order from the caller's generator), `x_t = √ᾱ_t·x₀ + √(1 − ᾱ_t)·ε`, inpainted; the network
//! output at `(x_t, t)` is inpainted too, and the loss is its mean squared difference from `x₀` (or
//! from `ε` under [`Prediction::Noise`], or from `v = √ᾱ_t·ε − √(1 − ᾱ_t)·x₀`, itself inpainted,
//! under [`Prediction::Velocity`]) over batch × horizon × transition, every weight 1 unless the
//! batch carries [`Batch::weights`] (the mean of the weighted squares, as Diffuser's `WeightedL2`). Pinned
//! state entries therefore contribute nothing in the `x̂₀` setting; the actions at those steps
//! still count.
//!
//! One [`Trainer::step`] takes several micro-batches, averages their gradients (each loss is divided
//! by the number of micro-batches, as in the original's `gradient_accumulate_every`), applies Adam,
//! then the EMA rule with the optimiser-step counter.

use candle_core::{Device, Tensor};
use rand::Rng;
use rayon::prelude::*;

use super::sampler::{gaussian, per_step};
use super::{Conditions, Denoiser, DiffusionError, Prediction, Schedule};
use crate::nn::{Adam, Ema};
use crate::nn::{ParamStore, TemporalUnet, UnetConfig};

/// Options of [`Trainer`], with Diffuser's Maze2D values as [`TrainConfig::default`].
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// Adam learning rate (2e−4).
    pub lr: f64,
    /// EMA decay (0.995).
    pub ema_decay: f64,
    /// EMA update period in optimiser steps (10).
    pub ema_every: usize,
    /// Optimiser step from which the EMA averages instead of copying (2000).
    pub ema_start: usize,
    /// What the network predicts (`x̂₀`).
    pub prediction: Prediction,
    /// How items at different noise levels are weighted (uniformly, as Diffuser).
    pub weighting: LossWeighting,
}

/// How the loss weights an item by its noise level.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum LossWeighting {
    /// Every item weight 1 on the prediction's own target (Diffuser).
    #[default]
    Uniform,
    /// Min-SNR-γ (Hang et al., 2023): an item at step `t` weighs `min(SNR_t, γ)` in `x̂₀`
    /// terms, `SNR_t = ᾱ_t/(1 − ᾱ_t)`. On the prediction's own target that is
    /// `min(SNR_t, γ)` under [`Prediction::Sample`], `min(SNR_t, γ)/SNR_t` under
    /// [`Prediction::Noise`], `min(SNR_t, γ)/(SNR_t + 1)` under [`Prediction::Velocity`], and
    /// `min(SNR_t, γ)·c_out²` under [`Prediction::Preconditioned`] (whose unweighted loss is
    /// `1/c_out²` in `x̂₀` terms). Relative to the unweighted `v` loss (`SNR_t + 1` in `x̂₀`
    /// terms), it moves weight from the lowest noise levels to the middle and high ones.
    MinSnr {
        /// The cap `γ` (5 in the paper).
        gamma: f64,
    },
}

impl LossWeighting {
    /// The weight of an item at step `t` on the target of `prediction`.
    pub fn weight(self, schedule: &Schedule, prediction: Prediction, t: usize) -> f64 {
        let LossWeighting::MinSnr { gamma } = self else {
            return 1.0;
        };
        let signal = f64::from(schedule.sqrt_alphas_cumprod()[t]).powi(2);
        let spread = f64::from(schedule.sqrt_one_minus_alphas_cumprod()[t]).powi(2);
        let snr = signal / spread;
        let capped = snr.min(gamma);
        match prediction {
            Prediction::Sample => capped,
            Prediction::Noise => capped / snr,
            Prediction::Velocity => capped / (snr + 1.0),
            Prediction::Preconditioned { .. } => {
                capped * prediction.output_scale(schedule, t).powi(2)
            }
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            lr: 2e-4,
            ema_decay: 0.995,
            ema_every: 10,
            ema_start: 2000,
            prediction: Prediction::Sample,
            weighting: LossWeighting::Uniform,
        }
    }
}

/// One micro-batch: clean windows `(batch, horizon, transition)` and their conditions.
pub struct Batch {
    /// Normalised windows, actions first.
    pub x0: Tensor,
    /// Inpainting conditions for those windows.
    pub conditions: Conditions,
    /// Per-entry loss weights broadcast over the batch, `(1, horizon, transition)`; `None` for
    /// every weight 1 (Diffuser). Hierarchical Diffuser's low level weights its first action.
    pub weights: Option<Tensor>,
}

impl Batch {
    /// A batch with every loss weight 1.
    pub fn new(x0: Tensor, conditions: Conditions) -> Self {
        Self {
            x0,
            conditions,
            weights: None,
        }
    }
}

/// Loss weights `(1, horizon, transition)` that are 1 except `weight` on the first step's
/// `action_dim` action entries (Diffuser's `action_weight`).
///
/// # Errors
/// Candle allocation errors.
pub fn first_action_weights(
    horizon: usize,
    transition: usize,
    action_dim: usize,
    weight: f64,
) -> Result<Tensor, DiffusionError> {
    let mut w = vec![1f32; horizon * transition];
    for v in w.iter_mut().take(action_dim.min(transition)) {
        *v = weight as f32;
    }
    Ok(Tensor::from_vec(w, (1, horizon, transition), &Device::Cpu)?)
}

/// The per-item coefficient `coef[t_i]` as a `(batch, 1, 1)` tensor.
fn per_item(coef: &[f32], t: &[usize]) -> Result<Tensor, DiffusionError> {
    per_step(t, &Device::Cpu, |i| f64::from(coef[i]))
}

/// The random draws of one batch's loss: a step index per item and the noise.
struct Draws {
    t: Vec<usize>,
    noise: Tensor,
}

impl Draws {
    /// `t ~ U{0, …, T−1}` per item, then `ε ~ N(0, I)`, in that order from `rng`.
    fn new<R: Rng + ?Sized>(
        schedule: &Schedule,
        dims: (usize, usize, usize),
        rng: &mut R,
    ) -> Result<Self, DiffusionError> {
        let t: Vec<usize> = (0..dims.0)
            .map(|_| rng.random_range(0..schedule.n_steps()))
            .collect();
        let noise = gaussian(rng, dims)?;
        Ok(Self { t, noise })
    }
}

/// Checks that a batch's windows and conditions agree; returns the batch dimensions.
fn batch_dims(batch: &Batch) -> Result<(usize, usize, usize), DiffusionError> {
    let dims = batch.conditions.dims();
    if batch.x0.dims() != [dims.0, dims.1, dims.2] {
        return Err(DiffusionError::Shape(format!(
            "windows {:?} do not match conditions for {dims:?}",
            batch.x0.dims()
        )));
    }
    Ok(dims)
}

/// Diffuser's denoising loss on one batch (see the module docs); a scalar tensor that records the
/// autograd graph of a trainable `model`.
///
/// # Errors
/// [`DiffusionError::Shape`] when `x0` and the conditions disagree; errors of the model.
pub fn diffusion_loss<R: Rng + ?Sized>(
    model: &dyn Denoiser,
    schedule: &Schedule,
    prediction: Prediction,
    weighting: LossWeighting,
    batch: &Batch,
    rng: &mut R,
) -> Result<Tensor, DiffusionError> {
    let draws = Draws::new(schedule, batch_dims(batch)?, rng)?;
    loss_with(model, schedule, prediction, weighting, batch, &draws)
}

/// The loss of [`diffusion_loss`] for given draws.
fn loss_with(
    model: &dyn Denoiser,
    schedule: &Schedule,
    prediction: Prediction,
    weighting: LossWeighting,
    batch: &Batch,
    draws: &Draws,
) -> Result<Tensor, DiffusionError> {
    let t = &draws.t;
    let signal = batch
        .x0
        .broadcast_mul(&per_item(schedule.sqrt_alphas_cumprod(), t)?)?;
    let spread = draws
        .noise
        .broadcast_mul(&per_item(schedule.sqrt_one_minus_alphas_cumprod(), t)?)?;
    let x_t = batch.conditions.inpaint(&(signal + spread)?)?;
    let output = batch
        .conditions
        .inpaint(&prediction.run(model, schedule, &x_t, t)?)?;
    let derived;
    let target = match prediction {
        Prediction::Sample => &batch.x0,
        Prediction::Noise => &draws.noise,
        Prediction::Velocity => {
            // v = √ᾱ·ε − √(1 − ᾱ)·x₀, with the conditions inpainted as into the output, so that
            // pinned entries contribute nothing (as under x̂₀-prediction).
            let a = per_item(schedule.sqrt_alphas_cumprod(), t)?;
            let b = per_item(schedule.sqrt_one_minus_alphas_cumprod(), t)?;
            let v = (draws.noise.broadcast_mul(&a)? - batch.x0.broadcast_mul(&b)?)?;
            derived = batch.conditions.inpaint(&v)?;
            &derived
        }
        Prediction::Preconditioned { .. } => {
            // F = (c_skip·x' − x₀)/c_out, per item, inpainted as the velocity target is.
            let skip = per_step(t, &Device::Cpu, |s| prediction.skip_scale(schedule, s))?;
            // 1/c_out is taken in f32, after rounding c_out.
            let out = per_step(t, &Device::Cpu, |s| {
                f64::from(1.0 / prediction.output_scale(schedule, s) as f32)
            })?;
            let f = (x_t.broadcast_mul(&skip)? - &batch.x0)?.broadcast_mul(&out)?;
            derived = batch.conditions.inpaint(&f)?;
            &derived
        }
    };
    let mut sq = (output - target)?.sqr()?;
    if weighting != LossWeighting::Uniform {
        let w = per_step(t, &Device::Cpu, |s| {
            weighting.weight(schedule, prediction, s)
        })?;
        sq = sq.broadcast_mul(&w)?;
    }
    Ok(match &batch.weights {
        Some(w) => sq.broadcast_mul(w)?.mean_all()?,
        None => sq.mean_all()?,
    })
}

/// Trains a [`TemporalUnet`]: parameters, Adam state, weight average and step counter.
pub struct Trainer {
    config: TrainConfig,
    unet: UnetConfig,
    schedule: Schedule,
    params: ParamStore,
    model: TemporalUnet,
    adam: Adam,
    ema: Ema,
    step: usize,
}

/// Flat copies of the variables' values.
fn flat_values(params: &ParamStore) -> Result<Vec<Vec<f32>>, DiffusionError> {
    params
        .vars()
        .iter()
        .map(|v| Ok(v.as_tensor().flatten_all()?.to_vec1::<f32>()?))
        .collect()
}

impl Trainer {
    /// A trainer for a freshly initialised network, its weights drawn from `rng`.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for a non-positive learning rate or a decay outside `[0, 1]`;
    /// network configuration errors.
    pub fn new<R: Rng + ?Sized>(
        unet: &UnetConfig,
        schedule: Schedule,
        config: TrainConfig,
        rng: &mut R,
    ) -> Result<Self, DiffusionError> {
        unet.validate()?;
        let params = ParamStore::init(&unet.param_specs(), rng)?;
        Self::from_params(unet, schedule, config, params)
    }

    /// A trainer starting from existing parameters (fresh optimiser state and average).
    ///
    /// # Errors
    /// As [`Trainer::new`], and [`DiffusionError::Nn`] when the parameters do not fit the network.
    pub fn from_params(
        unet: &UnetConfig,
        schedule: Schedule,
        config: TrainConfig,
        params: ParamStore,
    ) -> Result<Self, DiffusionError> {
        if config.lr.is_nan() || config.lr <= 0.0 || !(0.0..=1.0).contains(&config.ema_decay) {
            return Err(DiffusionError::Config(format!(
                "lr {} must be positive and ema_decay {} in [0, 1]",
                config.lr, config.ema_decay
            )));
        }
        let model = TemporalUnet::new(unet, &params.tracked())?;
        let sizes: Vec<usize> = params.vars().iter().map(|v| v.elem_count()).collect();
        let values = flat_values(&params)?;
        Ok(Self {
            adam: Adam::new(config.lr, &sizes),
            ema: Ema::new(
                config.ema_decay,
                config.ema_every,
                config.ema_start,
                &values,
            ),
            config,
            unet: unet.clone(),
            schedule,
            params,
            model,
            step: 0,
        })
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// Sets the learning rate of the following updates (a decay schedule's current value).
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for a rate that is not positive and finite.
    pub fn set_lr(&mut self, lr: f64) -> Result<(), DiffusionError> {
        if !(lr.is_finite() && lr > 0.0) {
            return Err(DiffusionError::Config(format!(
                "learning rate {lr} must be positive"
            )));
        }
        self.adam.lr = lr;
        Ok(())
    }

    /// The learning rate of the next update.
    pub fn lr(&self) -> f64 {
        self.adam.lr
    }

    /// The trainable parameters.
    pub fn params(&self) -> &ParamStore {
        &self.params
    }

    /// The schedule.
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// The training configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// The trainable network (its forward pass records gradients).
    pub fn model(&self) -> &TemporalUnet {
        &self.model
    }

    /// The loss of a batch under the current weights, without a gradient step.
    ///
    /// # Errors
    /// As [`diffusion_loss`].
    pub fn loss<R: Rng + ?Sized>(&self, batch: &Batch, rng: &mut R) -> Result<f32, DiffusionError> {
        let frozen = self.frozen_model()?;
        let loss = diffusion_loss(
            &frozen,
            &self.schedule,
            self.config.prediction,
            self.config.weighting,
            batch,
            rng,
        )?;
        Ok(loss.to_scalar::<f32>()?)
    }

    /// One optimiser step over the micro-batches (their gradients are averaged); returns the mean
    /// loss.
    ///
    /// The micro-batches' noise is drawn first, in micro-batch order, from `rng`. Their forward
    /// and backward passes then run in parallel on the current rayon pool, each on one thread
    /// (data parallelism: the kernels inside run serially), and their gradients are added in
    /// micro-batch order. The result is therefore the same, bit for bit, on any number of
    /// threads, and equal to running the micro-batches one after another. Programs that call
    /// this with several threads should set `CANDLE_NUM_THREADS=1` (the `g2sd` binary does):
    /// candle's own elementwise thread pool takes one caller at a time and would serialise the
    /// micro-batches.
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] for no micro-batch or mismatched shapes; errors of the network.
    pub fn step<R: Rng + ?Sized>(
        &mut self,
        micro_batches: &[Batch],
        rng: &mut R,
    ) -> Result<f32, DiffusionError> {
        if micro_batches.is_empty() {
            return Err(DiffusionError::Shape(
                "a training step needs at least one micro-batch".into(),
            ));
        }
        let draws = micro_batches
            .iter()
            .map(|b| Draws::new(&self.schedule, batch_dims(b)?, rng))
            .collect::<Result<Vec<_>, _>>()?;
        let scale = 1.0 / micro_batches.len() as f64;
        let vars = self.params.vars();
        let pass =
            |(batch, draws): (&Batch, &Draws)| -> Result<(f32, Vec<Vec<f32>>), DiffusionError> {
                let loss = loss_with(
                    &self.model,
                    &self.schedule,
                    self.config.prediction,
                    self.config.weighting,
                    batch,
                    draws,
                )?
                .affine(scale, 0.0)?;
                let value = loss.to_scalar::<f32>()?;
                let store = loss.backward()?;
                let grads = vars
                    .iter()
                    .map(|var| match store.get(var.as_tensor()) {
                        Some(g) => Ok(g.flatten_all()?.to_vec1::<f32>()?),
                        None => Ok(Vec::new()),
                    })
                    .collect::<Result<Vec<_>, DiffusionError>>()?;
                Ok((value, grads))
            };
        let passes: Vec<(f32, Vec<Vec<f32>>)> =
            if micro_batches.len() > 1 && rayon::current_num_threads() > 1 {
                micro_batches
                    .par_iter()
                    .zip(draws.par_iter())
                    .with_max_len(1)
                    .map(|item| crate::nn::serial_kernels(|| pass(item)))
                    .collect::<Result<_, _>>()?
            } else {
                micro_batches
                    .iter()
                    .zip(&draws)
                    .map(pass)
                    .collect::<Result<_, _>>()?
            };
        let mut grads: Vec<Vec<f32>> = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        let mut total = 0f64;
        for (value, pass_grads) in passes {
            total += f64::from(value);
            for (acc, g) in grads.iter_mut().zip(pass_grads) {
                for (a, b) in acc.iter_mut().zip(g) {
                    *a += b;
                }
            }
        }
        self.adam.step_vars(vars, &grads)?;
        self.ema
            .after_step(self.step, &flat_values(&self.params)?)?;
        self.step += 1;
        Ok(total as f32)
    }

    /// A frozen copy of the current weights (records no autograd graph).
    ///
    /// # Errors
    /// Network construction errors (none for a consistent trainer).
    pub fn frozen_model(&self) -> Result<TemporalUnet, DiffusionError> {
        Ok(TemporalUnet::new(&self.unet, &self.params.detached())?)
    }

    /// The weight average as a parameter store (for saving or planning).
    ///
    /// # Errors
    /// Candle allocation errors.
    pub fn ema_params(&self) -> Result<ParamStore, DiffusionError> {
        let specs = self.unet.param_specs();
        let tensors = specs
            .iter()
            .zip(self.ema.values())
            .map(|(spec, v)| {
                Ok((
                    spec.name.clone(),
                    Tensor::from_vec(v.clone(), spec.shape.as_slice(), &Device::Cpu)?,
                ))
            })
            .collect::<Result<std::collections::HashMap<_, _>, DiffusionError>>()?;
        Ok(ParamStore::from_map(&specs, tensors)?)
    }

    /// A frozen network with the averaged weights, the one used for planning.
    ///
    /// # Errors
    /// As [`Trainer::ema_params`].
    pub fn ema_model(&self) -> Result<TemporalUnet, DiffusionError> {
        Ok(TemporalUnet::new(
            &self.unet,
            &self.ema_params()?.detached(),
        )?)
    }

    /// The optimiser state (for checkpoints).
    pub fn adam(&self) -> &Adam {
        &self.adam
    }

    /// The weight average (for checkpoints).
    pub fn ema(&self) -> &Ema {
        &self.ema
    }

    /// Resumes from a checkpoint: replaces the optimiser state, the weight average and the step
    /// counter (the parameters come in through [`Trainer::from_params`]).
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] when the optimiser moments or the average do not match the
    /// parameter list.
    pub fn restore(&mut self, step: usize, adam: Adam, ema: Ema) -> Result<(), DiffusionError> {
        let sizes: Vec<usize> = self.params.vars().iter().map(|v| v.elem_count()).collect();
        let fits = |lists: &[Vec<f32>]| {
            lists.len() == sizes.len() && lists.iter().zip(&sizes).all(|(l, &n)| l.len() == n)
        };
        if !fits(adam.moments().0) || !fits(ema.values()) {
            return Err(DiffusionError::Shape(
                "resumed optimiser state or weight average does not match the network".into(),
            ));
        }
        self.adam = adam;
        self.ema = ema;
        self.step = step;
        Ok(())
    }
}
