//! Checkpoints of the locomotion denoiser, in the two files of the Maze2D denoiser but with their
//! own formats, so that a Maze2D model given to a locomotion planner (or the reverse) is refused
//! by name before any weight is read:
//!
//! - the **model** ([`LOCO_MODEL_FORMAT`]): EMA weights under their PyTorch state-dict names,
//!   the preset, the Gaussian normaliser, the dataset's content hash and task, the step and the
//!   training curve;
//! - the **training state** ([`LOCO_STATE_FORMAT`]): trainable weights, EMA weights and Adam
//!   moments, the step, and the unfinished curve interval.
//!
//! Both are written atomically with a content hash over metadata and tensors.

use std::collections::HashMap;
use std::path::Path;

use super::{GaussianNormalizer, LocoDiffusionPreset};
use crate::diffusion::{CurvePoint, DiffusionError, MODEL_FORMAT, STATE_FORMAT, Sampler, Schedule};
use crate::nn::{ConvKernels, ParamStore, TemporalUnet};

/// Value of the `format` metadata key of a locomotion denoiser.
pub const LOCO_MODEL_FORMAT: &str = "g2sd-loco-diffusion-model/1";
/// Value of the `format` metadata key of a locomotion training state.
pub const LOCO_STATE_FORMAT: &str = "g2sd-loco-diffusion-state/1";

pub(crate) use crate::diffusion::checkpoint::fail;

/// Reads a checkpoint of `format`, naming a Maze2D file as such.
pub(crate) fn read(
    path: &Path,
    format: &str,
    remake: &str,
) -> Result<(HashMap<String, String>, crate::io::NamedF32), DiffusionError> {
    crate::io::read_checkpoint(path, format, remake).map_err(|e| {
        let bytes = std::fs::read(path).unwrap_or_default();
        let maze = [MODEL_FORMAT, STATE_FORMAT]
            .iter()
            .any(|f| crate::io::read_f32_safetensors(&bytes, f, remake).is_ok());
        if maze {
            fail(
                path,
                "this is a Maze2D diffusion checkpoint; a locomotion planner needs a model from \
                 `g2sd train loco-diffusion` on a Hopper or Walker2d dataset",
            )
        } else {
            fail(path, e)
        }
    })
}

pub(crate) use crate::diffusion::checkpoint::{meta_json, named_values, store_from};

/// A trained locomotion denoiser: EMA weights, preset, normaliser and training record.
pub struct LocoDiffusionModel {
    /// The training preset.
    pub preset: LocoDiffusionPreset,
    /// The Gaussian normaliser fitted on the training dataset.
    pub normalizer: GaussianNormalizer,
    /// The averaged weights.
    pub params: ParamStore,
    /// Optimiser steps behind the weights.
    pub step: usize,
    /// Content hash of the dataset trained on.
    pub dataset_hash: String,
    /// The training curve up to `step`.
    pub curve: Vec<CurvePoint>,
}

impl LocoDiffusionModel {
    pub(crate) fn meta(&self, format: &str) -> HashMap<String, String> {
        let mut meta = HashMap::new();
        meta.insert("format".into(), format.into());
        meta.insert("preset".into(), json(&self.preset));
        meta.insert("env".into(), self.preset.env.clone());
        meta.insert("normalizer".into(), json(&self.normalizer));
        meta.insert("dataset_hash".into(), self.dataset_hash.clone());
        meta.insert("step".into(), self.step.to_string());
        meta.insert("curve".into(), json(&self.curve));
        meta
    }

    pub(crate) fn from_meta(
        path: &Path,
        meta: &HashMap<String, String>,
        params: ParamStore,
    ) -> Result<Self, DiffusionError> {
        let preset: LocoDiffusionPreset = meta_json(path, meta, "preset")?;
        let normalizer: GaussianNormalizer = meta_json(path, meta, "normalizer")?;
        let task = preset.task()?;
        normalizer
            .check_widths(task.obs_dim, task.act_dim)
            .map_err(|e| fail(path, e))?;
        Ok(Self {
            preset,
            normalizer,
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
            self.meta(LOCO_MODEL_FORMAT),
            &named_values(&self.params)?,
        )
        .map_err(|e| fail(path, e))
    }

    /// Reads a model file, checking its format, parameters and content hash.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] for a missing, truncated, foreign (Maze2D included) or
    /// modified file.
    pub fn load(path: &Path) -> Result<Self, DiffusionError> {
        let remake = "retrain with `g2sd train loco-diffusion`";
        let (meta, tensors) = read(path, LOCO_MODEL_FORMAT, remake)?;
        let preset: LocoDiffusionPreset = meta_json(path, &meta, "preset")?;
        preset
            .validate()
            .map_err(|e| fail(path, format!("recorded preset: {e}")))?;
        let params = store_from(path, &preset.unet()?, tensors)?;
        Self::from_meta(path, &meta, params)
    }

    /// The content hash the model's file has (or would have once saved).
    ///
    /// # Errors
    /// Candle errors reading the weights.
    pub fn content_hash(&self) -> Result<String, DiffusionError> {
        Ok(crate::io::checkpoint_hash(
            &self.meta(LOCO_MODEL_FORMAT),
            &named_values(&self.params)?,
        ))
    }

    /// A frozen network with these weights and the given convolution kernels.
    ///
    /// # Errors
    /// Network construction errors (none for a loaded model).
    pub fn network_with(&self, kernels: ConvKernels) -> Result<TemporalUnet, DiffusionError> {
        Ok(TemporalUnet::with_kernels(
            &self.preset.unet()?,
            &self.params.detached(),
            kernels,
        )?)
    }

    /// The cosine schedule the model was trained with.
    ///
    /// # Errors
    /// [`DiffusionError::NoSteps`] for a zero-step preset (rejected on load).
    pub fn schedule(&self) -> Result<Schedule, DiffusionError> {
        Schedule::cosine(self.preset.n_diffusion_steps)
    }

    /// The sampler of Diffuser's locomotion setting: `x̂₀`-prediction without clamping.
    ///
    /// # Errors
    /// As [`LocoDiffusionModel::schedule`].
    pub fn sampler(&self) -> Result<Sampler, DiffusionError> {
        let mut s = Sampler::new(self.schedule()?);
        s.clip_denoised = false;
        Ok(s)
    }
}

/// A value as a JSON string, for the metadata block.
pub(crate) fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("serialises")
}
