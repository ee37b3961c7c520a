//! Denoisers specialised by noise level: one network for the high-noise steps `t ≥ K`, another
//! for the low-noise steps `t < K`, in the manner of the expert denoisers of eDiff-I (Balaji et al.,
//! 2022, "eDiff-I: Text-to-Image Diffusion Models with an Ensemble of Expert Denoisers", §4).
//!
//! Why it matters here: the last reverse step of the sampler returns `x̂₀` itself, so the accuracy
//! of the network at the smallest noise levels sets the step-to-step smoothness of every plan. An
//! `x̂₀`-predicting network must learn the identity there; a noise-predicting one gets it for free,
//! since `x̂₀ = √(1/ᾱ_t)·x_t − √(1/ᾱ_t − 1)·ε̂` and the second coefficient vanishes as `t → 0`, but
//! it is the worse of the two at high noise. [`NoiseLevelExperts`] uses each where it is better.
//! Both experts' outputs are turned into `x̂₀` here, so the composite is an `x̂₀`-predictor
//! ([`Prediction::Sample`]) to the sampler, which then clamps as usual.

use candle_core::Tensor;

use super::{Denoiser, DiffusionError, DiffusionModel, Prediction, Schedule};
use crate::nn::TemporalUnet;

/// One expert: a frozen network and what it predicts.
struct Expert {
    network: TemporalUnet,
    prediction: Prediction,
}

impl Expert {
    fn from_model(model: &DiffusionModel) -> Result<Self, DiffusionError> {
        Ok(Self {
            network: model.network()?,
            prediction: model.preset.prediction(),
        })
    }

    /// `x̂₀` (unclamped) for items that all sit at step `t`.
    fn x0_hat(
        &self,
        schedule: &Schedule,
        x_t: &Tensor,
        t: usize,
    ) -> Result<Tensor, DiffusionError> {
        let out = self
            .prediction
            .run(&self.network, schedule, x_t, &vec![t; x_t.dim(0)?])?
            .detach();
        self.prediction.x0(schedule, x_t, &out, t)
    }
}

/// A high-noise expert for `t ≥ below` and a low-noise expert for `t < below`, presented to the
/// sampler as one `x̂₀`-predicting denoiser.
pub struct NoiseLevelExperts {
    high: Expert,
    low: Expert,
    below: usize,
    schedule: Schedule,
}

impl NoiseLevelExperts {
    /// Combines two models trained on the same dataset with the same schedule and normaliser;
    /// `low` serves the steps `t < below`.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] naming what does not match (dataset, schedule length,
    /// normaliser, state layout) or a switch step outside `1..T`.
    pub fn new(
        high: &DiffusionModel,
        low: &DiffusionModel,
        below: usize,
    ) -> Result<Self, DiffusionError> {
        let bad = |s: String| Err(DiffusionError::Config(s));
        if high.dataset_hash != low.dataset_hash {
            return bad(format!(
                "the low-noise expert was trained on dataset {} but the main model on {}; train both on one dataset",
                short(&low.dataset_hash),
                short(&high.dataset_hash)
            ));
        }
        let steps = high.preset.n_diffusion_steps;
        if low.preset.n_diffusion_steps != steps {
            return bad(format!(
                "the low-noise expert has {} diffusion steps but the main model {steps}; they must share one schedule",
                low.preset.n_diffusion_steps
            ));
        }
        if low.normalizer != high.normalizer {
            return bad(
                "the two models were fitted with different normalisers; train both on one dataset with one normaliser".into(),
            );
        }
        if low.preset.states_only != high.preset.states_only || low.preset.jump != high.preset.jump
        {
            return bad(
                "the two models differ in their trajectory layout (states_only or jump)".into(),
            );
        }
        if below == 0 || below >= steps {
            return bad(format!(
                "the switch step must lie in 1..{steps} (the low-noise expert serves t < switch), got {below}"
            ));
        }
        Ok(Self {
            high: Expert::from_model(high)?,
            low: Expert::from_model(low)?,
            below,
            schedule: high.schedule()?,
        })
    }

    /// The sampler for the composite: `x̂₀`-prediction clamped to `[−1, 1]`, on the shared
    /// schedule.
    pub fn sampler(&self) -> super::Sampler {
        super::Sampler::new(self.schedule.clone())
    }

    /// The switch step: the low-noise expert serves `t < below`.
    pub fn below(&self) -> usize {
        self.below
    }

    fn expert(&self, t: usize) -> &Expert {
        if t < self.below {
            &self.low
        } else {
            &self.high
        }
    }
}

/// The first 12 characters of a hash, for messages (whatever the metadata holds).
fn short(hash: &str) -> String {
    hash.chars().take(12).collect()
}

impl Denoiser for NoiseLevelExperts {
    fn predict(&self, x_t: &Tensor, t: &[usize]) -> Result<Tensor, DiffusionError> {
        let batch = x_t.dim(0)?;
        if t.len() != batch {
            return Err(DiffusionError::Shape(format!(
                "{} steps for a batch of {batch}",
                t.len()
            )));
        }
        if let Some(&bad) = t.iter().find(|&&s| s >= self.schedule.n_steps()) {
            return Err(DiffusionError::Shape(format!(
                "step {bad} outside the schedule's 0..{}",
                self.schedule.n_steps()
            )));
        }
        // Runs of items at one step go through their expert together; the sampler gives a whole
        // batch one step, so this is a single call there.
        let mut parts = Vec::new();
        let mut start = 0;
        while start < batch {
            let step = t[start];
            let len = t[start..].iter().take_while(|&&s| s == step).count();
            let part = x_t.narrow(0, start, len)?;
            parts.push(self.expert(step).x0_hat(&self.schedule, &part, step)?);
            start += len;
        }
        Ok(if parts.len() == 1 {
            parts.pop().expect("one part")
        } else {
            Tensor::cat(&parts, 0)?
        })
    }
}
