//! The reverse (DDPM) sampler: `p_sample_loop` of Diffuser, batched with per-item conditions, with a
//! hook on every step.
//!
//! `x_T ~ N(0, I)`, inpainted; then for `t = T−1 … 0`: `x̂₀ = clamp(model(x_t, t), −1, 1)` (or
//! recovered from a noise prediction), the proposal `x_{t−1} = c1_t·x̂₀ + c2_t·x_t + 1[t > 0]·σ̃_t·z`,
//! which a [`StepHook`] may replace, then inpainting. The noise `z` is drawn from the caller's
//! generator as `f32` standard normals in row-major order, one tensor per step with `t > 0`.

use candle_core::{Device, Tensor};
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use super::{Conditions, DiffusionError, Schedule};
use crate::nn::TemporalUnet;

/// What the network predicts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Prediction {
    /// The clean trajectory `x̂₀` (Diffuser's Maze2D setting, `predict_epsilon = False`).
    Sample,
    /// The noise `ε̂`, from which `x̂₀ = √(1/ᾱ_t)·x_t − √(1/ᾱ_t − 1)·ε̂`.
    Noise,
    /// The velocity `v̂` of Salimans & Ho (2022), `v = √ᾱ_t·ε − √(1 − ᾱ_t)·x₀`, from which
    /// `x̂₀ = √ᾱ_t·x_t − √(1 − ᾱ_t)·v̂`.
    Velocity,
    /// The preconditioned output `F̂` of Karras et al. (2022, EDM, table 1), written for the
    /// variance-preserving chain. With `σ² = (1 − ᾱ_t)/ᾱ_t`, `x' = x_t/√ᾱ_t = x₀ + σ·ε` and the
    /// data scale `σ_d`: the network sees `c_in·x'` with `c_in = 1/√(σ² + σ_d²)`, and
    /// `x̂₀ = c_skip·x' − c_out·F̂` with `c_skip = σ_d²/(σ² + σ_d²)` and
    /// `c_out = σ·σ_d/√(σ² + σ_d²)`; the loss on `F̂` is unweighted (EDM's `λ = 1/c_out²` in
    /// `x̂₀` terms). The sign of `F̂` is EDM's negated, so that `σ_d = 1` is exactly
    /// [`Prediction::Velocity`] (`c_in·x' = x_t`, `c_skip·x' = √ᾱ_t·x_t`, `c_out = √(1 − ᾱ_t)`)
    /// and a velocity network warm-starts it. The noise level still enters the network as the
    /// step `t`, not EDM's `¼·ln σ`.
    Preconditioned {
        /// The data scale `σ_d` (root mean square of the normalised training rows).
        sigma_data: f64,
    },
}

impl Prediction {
    /// `(c_in·√ᾱ_t⁻¹, c_skip·√ᾱ_t⁻¹, c_out)` of [`Prediction::Preconditioned`] at step `t`, as
    /// factors of `x_t` (network input, skip) and of `F̂`: `1/√D`, `σ_d²·√ᾱ/D` and
    /// `σ_d·√(1 − ᾱ)/√D` with `D = 1 − ᾱ + ᾱ·σ_d²`, from the schedule's `√ᾱ_t` and `√(1 − ᾱ_t)`.
    fn preconditioning(schedule: &Schedule, sigma_data: f64, t: usize) -> (f64, f64, f64) {
        let signal = f64::from(schedule.sqrt_alphas_cumprod()[t]);
        let spread = f64::from(schedule.sqrt_one_minus_alphas_cumprod()[t]);
        let s2 = sigma_data * sigma_data;
        let d = spread * spread + signal * signal * s2;
        (
            1.0 / d.sqrt(),
            s2 * signal / d,
            sigma_data * spread / d.sqrt(),
        )
    }

    /// The factor applied to `x_t` at step `t` before it enters the network (1 except under
    /// [`Prediction::Preconditioned`]).
    pub fn input_scale(self, schedule: &Schedule, t: usize) -> f64 {
        match self {
            Prediction::Preconditioned { sigma_data } => {
                Self::preconditioning(schedule, sigma_data, t).0
            }
            _ => 1.0,
        }
    }

    /// The factor of `x_t` in `x̂₀` under [`Prediction::Preconditioned`] (`c_skip/√ᾱ_t`; 0 for
    /// the other predictions, which do not use it).
    pub fn skip_scale(self, schedule: &Schedule, t: usize) -> f64 {
        match self {
            Prediction::Preconditioned { sigma_data } => {
                Self::preconditioning(schedule, sigma_data, t).1
            }
            _ => 0.0,
        }
    }

    /// The factor of the network output in `x̂₀` under [`Prediction::Preconditioned`]
    /// (`c_out`; 1 for the other predictions, which do not use it).
    pub fn output_scale(self, schedule: &Schedule, t: usize) -> f64 {
        match self {
            Prediction::Preconditioned { sigma_data } => {
                Self::preconditioning(schedule, sigma_data, t).2
            }
            _ => 1.0,
        }
    }

    /// `x_t` scaled per item by [`Prediction::input_scale`] (returned as is when every factor
    /// is 1).
    ///
    /// # Errors
    /// [`DiffusionError::Candle`] on a tensor failure, [`DiffusionError::Shape`] when `t` does
    /// not have one step per item.
    pub fn network_input(
        self,
        schedule: &Schedule,
        x_t: &Tensor,
        t: &[usize],
    ) -> Result<Tensor, DiffusionError> {
        if !matches!(self, Prediction::Preconditioned { .. }) {
            return Ok(x_t.clone());
        }
        if t.len() != x_t.dim(0)? {
            return Err(DiffusionError::Shape(format!(
                "{} steps for a batch of {}",
                t.len(),
                x_t.dim(0)?
            )));
        }
        let scales = per_step(t, x_t.device(), |s| self.input_scale(schedule, s))?;
        Ok(x_t.broadcast_mul(&scales)?)
    }

    /// The network's output for `x_t` at steps `t` (one per item), the input scaled as this
    /// prediction requires.
    ///
    /// # Errors
    /// Errors of the network or of [`Prediction::network_input`].
    pub fn run(
        self,
        denoiser: &dyn Denoiser,
        schedule: &Schedule,
        x_t: &Tensor,
        t: &[usize],
    ) -> Result<Tensor, DiffusionError> {
        denoiser.predict(&self.network_input(schedule, x_t, t)?, t)
    }

    /// The unclamped `x̂₀` that a network `output` of this kind means for `x_t` at step `t`.
    ///
    /// # Errors
    /// [`DiffusionError::Candle`] on a tensor failure.
    pub fn x0(
        self,
        schedule: &Schedule,
        x_t: &Tensor,
        output: &Tensor,
        t: usize,
    ) -> Result<Tensor, DiffusionError> {
        Ok(match self {
            Prediction::Sample => output.clone(),
            Prediction::Noise => {
                let a = f64::from(schedule.sqrt_recip_alphas_cumprod()[t]);
                let b = f64::from(schedule.sqrt_recipm1_alphas_cumprod()[t]);
                (x_t.affine(a, 0.0)? - output.affine(b, 0.0)?)?
            }
            Prediction::Velocity => {
                let a = f64::from(schedule.sqrt_alphas_cumprod()[t]);
                let b = f64::from(schedule.sqrt_one_minus_alphas_cumprod()[t]);
                (x_t.affine(a, 0.0)? - output.affine(b, 0.0)?)?
            }
            Prediction::Preconditioned { sigma_data } => {
                let (_, skip, out) = Self::preconditioning(schedule, sigma_data, t);
                (x_t.affine(skip, 0.0)? - output.affine(out, 0.0)?)?
            }
        })
    }
}

/// A network that maps a noisy batch and its steps to a prediction of the same shape.
pub trait Denoiser {
    /// Prediction for `x_t` of shape `(batch, horizon, transition)` at steps `t` (one per item).
    ///
    /// # Errors
    /// Whatever the network rejects (shapes, horizon).
    fn predict(&self, x_t: &Tensor, t: &[usize]) -> Result<Tensor, DiffusionError>;
}

impl Denoiser for TemporalUnet {
    fn predict(&self, x_t: &Tensor, t: &[usize]) -> Result<Tensor, DiffusionError> {
        Ok(self.forward(x_t, t)?)
    }
}

/// A denoiser that cuts every batch into `shards` contiguous parts, runs them in parallel on the
/// current rayon pool (one thread per part, the kernels inside serial) and joins the outputs:
/// data parallelism for sampling, where a batch of a few short trajectories is too small to
/// split inside each kernel. Part sizes are `⌈batch / shards⌉` (the last part smaller).
///
/// The network's output for an item depends slightly, in the last bits, on how many items share
/// its matrix products, so a sharded batch is not bit-identical to the whole one. It is
/// bit-identical for a given shard count on any number of threads: the parts are fixed by the
/// batch size and the shard count alone, and one thread runs them one after another.
pub struct Sharded<'a> {
    inner: &'a (dyn Denoiser + Sync),
    shards: usize,
}

impl<'a> Sharded<'a> {
    /// Wraps `inner`; `shards` of 0 or 1 leaves batches whole.
    pub fn new(inner: &'a (dyn Denoiser + Sync), shards: usize) -> Self {
        Self { inner, shards }
    }
}

impl Denoiser for Sharded<'_> {
    fn predict(&self, x_t: &Tensor, t: &[usize]) -> Result<Tensor, DiffusionError> {
        let batch = x_t.dim(0)?;
        let shards = self.shards.clamp(1, batch.max(1));
        if shards == 1 {
            return self.inner.predict(x_t, t);
        }
        if t.len() != batch {
            return Err(DiffusionError::Shape(format!(
                "{} steps for a batch of {batch}",
                t.len()
            )));
        }
        let size = batch.div_ceil(shards);
        let starts: Vec<usize> = (0..batch).step_by(size).collect();
        let parts = starts
            .par_iter()
            .with_max_len(1)
            .map(|&start| {
                let len = size.min(batch - start);
                crate::nn::serial_kernels(|| {
                    self.inner
                        .predict(&x_t.narrow(0, start, len)?, &t[start..start + len])
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Tensor::cat(&parts, 0)?)
    }
}

/// What a hook sees at one reverse step.
pub struct StepView<'a> {
    /// The step index `t` (from `T−1` down to 0).
    pub t: usize,
    /// The iterate at the start of the step, before any guidance move (SafeDiffuser's `x_t`
    /// clone); the same tensor as `x_t` without guidance.
    pub x_in: &'a Tensor,
    /// The iterate the network denoised, already inpainted: `x_in` after the guidance moves.
    pub x_t: &'a Tensor,
    /// The proposed `x_{t−1}`, before inpainting.
    pub proposal: &'a Tensor,
    /// The (clamped) clean-trajectory estimate `x̂₀` behind the proposal.
    pub x0_hat: &'a Tensor,
    /// The schedule, for the step's coefficients.
    pub schedule: &'a Schedule,
}

impl StepView<'_> {
    /// The score implied by `x̂₀` (Tweedie): `∇ log p_t(x_t) ≈ −(x_t − √ᾱ_t·x̂₀)/(1 − ᾱ_t)`.
    ///
    /// # Errors
    /// [`DiffusionError::Candle`] on a tensor failure.
    pub fn score(&self) -> Result<Tensor, DiffusionError> {
        let ab = f64::from(self.schedule.alphas_cumprod()[self.t]);
        let centred = (self.x_t - self.x0_hat.affine(ab.sqrt(), 0.0)?)?;
        Ok(centred.affine(-1.0 / (1.0 - ab), 0.0)?)
    }

    /// The noise estimate implied by `x̂₀`: `ε̂ = (x_t − √ᾱ_t·x̂₀)/√(1 − ᾱ_t)`.
    ///
    /// # Errors
    /// [`DiffusionError::Candle`] on a tensor failure.
    pub fn noise(&self) -> Result<Tensor, DiffusionError> {
        let ab = f64::from(self.schedule.alphas_cumprod()[self.t]);
        let centred = (self.x_t - self.x0_hat.affine(ab.sqrt(), 0.0)?)?;
        Ok(centred.affine(1.0 / (1.0 - ab).sqrt(), 0.0)?)
    }
}

/// Called at every reverse step; may replace the proposal (a safety filter, a projection, a
/// recorder that returns `None`).
pub trait StepHook {
    /// Returns `Some(x)` to use `x` instead of the proposal (it is inpainted afterwards), or `None`
    /// to keep the proposal. `x` must have the proposal's shape.
    ///
    /// # Errors
    /// Any error aborts sampling and is returned to the caller.
    fn on_step(&mut self, view: &StepView<'_>) -> Result<Option<Tensor>, DiffusionError>;
}

/// Standard normal `f32` noise of the given shape, drawn in row-major order.
/// A `(batch, 1, 1)` column of `f(t_i)` in `f32`, one per item's step, to broadcast over each
/// item's window.
pub(crate) fn per_step(
    t: &[usize],
    device: &Device,
    f: impl Fn(usize) -> f64,
) -> Result<Tensor, DiffusionError> {
    let values: Vec<f32> = t.iter().map(|&s| f(s) as f32).collect();
    Ok(Tensor::from_vec(values, (t.len(), 1, 1), device)?)
}

pub(crate) fn gaussian<R: Rng + ?Sized>(
    rng: &mut R,
    dims: (usize, usize, usize),
) -> Result<Tensor, DiffusionError> {
    let n = dims.0 * dims.1 * dims.2;
    let data: Vec<f32> = (0..n).map(|_| rng.sample(StandardNormal)).collect();
    Ok(Tensor::from_vec(data, dims, &Device::Cpu)?)
}

/// The reverse sampler: a schedule, what the network predicts, and whether `x̂₀` is clamped.
#[derive(Clone, Debug)]
pub struct Sampler {
    /// The noise schedule the network was trained with.
    pub schedule: Schedule,
    /// What the network predicts.
    pub prediction: Prediction,
    /// Clamp `x̂₀` to `[−1, 1]` (Diffuser: `clip_denoised = True`).
    pub clip_denoised: bool,
}

impl Sampler {
    /// Diffuser's Maze2D sampler: `x̂₀`-prediction with clamping.
    pub fn new(schedule: Schedule) -> Self {
        Self {
            schedule,
            prediction: Prediction::Sample,
            clip_denoised: true,
        }
    }

    /// `x̂₀` from the network output at step `t`, clamped if configured.
    ///
    /// # Errors
    /// [`DiffusionError::Candle`] on a tensor failure.
    pub fn x0_hat(
        &self,
        x_t: &Tensor,
        output: &Tensor,
        t: usize,
    ) -> Result<Tensor, DiffusionError> {
        let x0 = self.prediction.x0(&self.schedule, x_t, output, t)?;
        Ok(if self.clip_denoised {
            x0.clamp(-1f32, 1f32)?
        } else {
            x0
        })
    }

    /// Posterior mean `μ̃_t = c1_t·x̂₀ + c2_t·x_t`.
    ///
    /// # Errors
    /// [`DiffusionError::Candle`] on a tensor failure.
    pub fn posterior_mean(
        &self,
        x0_hat: &Tensor,
        x_t: &Tensor,
        t: usize,
    ) -> Result<Tensor, DiffusionError> {
        let c1 = f64::from(self.schedule.posterior_mean_coef1()[t]);
        let c2 = f64::from(self.schedule.posterior_mean_coef2()[t]);
        Ok((x0_hat.affine(c1, 0.0)? + x_t.affine(c2, 0.0)?)?)
    }

    /// Draws a batch of trajectories under `conditions` (which fix the batch shape). The denoiser
    /// should be frozen (built from detached parameters) so that no autograd graph is recorded.
    ///
    /// # Errors
    /// Errors of the denoiser or the hook, or a hook replacement of the wrong shape.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        denoiser: &dyn Denoiser,
        conditions: &Conditions,
        rng: &mut R,
        hook: Option<&mut dyn StepHook>,
    ) -> Result<Tensor, DiffusionError> {
        self.sample_guided(denoiser, conditions, rng, hook, None)
    }

    /// [`Sampler::sample`] with optional value guidance ([`super::guide`]): before each step
    /// the iterate `x_in` is moved along the guide's gradient, and the network denoises the moved
    /// iterate. The hook sees both (`x_in` and `x_t`). Without guidance, or with a zero scale,
    /// the result is [`Sampler::sample`]'s, bit for bit.
    ///
    /// # Errors
    /// As [`Sampler::sample`], and errors of the guide.
    pub fn sample_guided<R: Rng + ?Sized>(
        &self,
        denoiser: &dyn Denoiser,
        conditions: &Conditions,
        rng: &mut R,
        mut hook: Option<&mut dyn StepHook>,
        guidance: Option<&super::guide::Guidance<'_>>,
    ) -> Result<Tensor, DiffusionError> {
        let dims = conditions.dims();
        let mut x = conditions.inpaint(&gaussian(rng, dims)?)?;
        for t in (0..self.schedule.n_steps()).rev() {
            let x_in = x.clone();
            if let Some(g) = guidance {
                x = g.apply(&self.schedule, conditions, &x, t)?;
            }
            let output = self
                .prediction
                .run(denoiser, &self.schedule, &x, &vec![t; dims.0])?
                .detach();
            let x0_hat = self.x0_hat(&x, &output, t)?;
            let mean = self.posterior_mean(&x0_hat, &x, t)?;
            let proposal = if t > 0 {
                let scale = f64::from(self.schedule.reverse_noise_scale(t));
                (mean + gaussian(rng, dims)?.affine(scale, 0.0)?)?
            } else {
                mean
            };
            let replacement = match hook.as_deref_mut() {
                Some(h) => h.on_step(&StepView {
                    t,
                    x_in: &x_in,
                    x_t: &x,
                    proposal: &proposal,
                    x0_hat: &x0_hat,
                    schedule: &self.schedule,
                })?,
                None => None,
            };
            let next = match replacement {
                Some(r) if r.dims() != proposal.dims() => {
                    return Err(DiffusionError::Shape(format!(
                        "hook replaced a {:?} proposal with a {:?} tensor at step {t}",
                        proposal.dims(),
                        r.dims()
                    )));
                }
                Some(r) => r,
                None => proposal,
            };
            x = conditions.inpaint(&next)?;
        }
        Ok(x)
    }
}

/// `f32` standard normals of shape `dims`, in row-major order from `rng`: the sampler's and the
/// trainer's noise draw, for other trainers of the project.
///
/// # Errors
/// Candle allocation errors.
pub fn sampler_gaussian<R: Rng + ?Sized>(
    rng: &mut R,
    dims: (usize, usize, usize),
) -> Result<Tensor, DiffusionError> {
    gaussian(rng, dims)
}

/// A `(batch, 1, 1)` column with `f(t_i)` per item, in `f32`, for per-item coefficients.
///
/// # Errors
/// Candle allocation errors.
pub fn per_step_column(t: &[usize], f: impl Fn(usize) -> f64) -> Result<Tensor, DiffusionError> {
    per_step(t, &Device::Cpu, f)
}
