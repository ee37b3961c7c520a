//! Checkpoints of the trajectory denoiser, in two files:
//!
//! - the **model** ([`MODEL_FORMAT`], what ships as `models/diffusion.safetensors`): the EMA weights
//!   under their PyTorch state-dict names, and metadata with the preset, the normaliser, the dataset
//!   hash, the step reached, the training curve, a content hash and the code version;
//! - the **training state** ([`STATE_FORMAT`], kept under `runs/`): the trainable weights, the EMA
//!   weights and both Adam moments (tensors prefixed `param/`, `ema/`, `adam_m/`, `adam_v/`), the
//!   step counter, the running loss of the unfinished curve interval, and the same metadata. The
//!   generator needs no state: every step re-derives its own from `(seed, step)`.
//!
//! Both are written atomically ([`crate::io::write_atomic`]). The content hash is SHA-256 over
//! every metadata entry but the hash itself and the code version (sorted by key) and every tensor
//! (by name), so a changed weight or setting is detected on load, while rebuilding the program
//! does not change the hash of identical weights.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{DiffusionError, DiffusionPreset, Sampler, Schedule, TrajectoryNormalizer};
use crate::nn::{ConvKernels, ParamStore, TemporalUnet, UnetConfig};

/// Value of the `format` metadata key of a shipped model.
pub const MODEL_FORMAT: &str = "g2sd-diffusion-model-v1";
/// Value of the `format` metadata key of a training-state file.
pub const STATE_FORMAT: &str = "g2sd-diffusion-state-v1";

/// One point of the training curve: the mean loss of the `curve_every` steps ending at `step`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Steps taken at the end of the interval.
    pub step: usize,
    /// Mean training loss over the interval.
    pub loss: f64,
}

/// Named flat tensors: `(name, shape, values)`.
pub(crate) type Named = crate::io::NamedF32;

pub(crate) fn fail(path: &Path, message: impl Into<String>) -> DiffusionError {
    DiffusionError::Checkpoint {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// Writes tensors and metadata atomically, adding the content hash and code version; returns the
/// hash.
pub(crate) fn write_file(
    path: &Path,
    meta: HashMap<String, String>,
    tensors: &Named,
) -> Result<String, DiffusionError> {
    crate::io::write_checkpoint(path, meta, tensors).map_err(|e| fail(path, e))
}

/// Reads a file written by [`write_file`], checking its format and content hash.
pub(crate) fn read_file(
    path: &Path,
    format: &str,
    retrain: &str,
) -> Result<(HashMap<String, String>, Named), DiffusionError> {
    crate::io::read_checkpoint(path, format, retrain).map_err(|e| fail(path, e))
}

/// A metadata entry parsed as JSON.
pub(crate) fn meta_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    meta: &HashMap<String, String>,
    key: &str,
) -> Result<T, DiffusionError> {
    crate::io::meta_json(meta, key).map_err(|e| fail(path, e))
}

/// Builds a parameter store for `unet` from named flat tensors (names without prefix).
pub(crate) fn store_from(
    path: &Path,
    unet: &UnetConfig,
    tensors: Vec<(String, Vec<usize>, Vec<f32>)>,
) -> Result<ParamStore, DiffusionError> {
    let map = tensors
        .into_iter()
        .map(|(n, shape, v)| Ok((n, Tensor::from_vec(v, shape.as_slice(), &Device::Cpu)?)))
        .collect::<Result<HashMap<_, _>, DiffusionError>>()?;
    ParamStore::from_map(&unet.param_specs(), map).map_err(|e| fail(path, e.to_string()))
}

/// Named flat copies of a parameter store's values.
pub(crate) fn named_values(params: &ParamStore) -> Result<Named, DiffusionError> {
    params
        .names()
        .iter()
        .zip(params.vars())
        .map(|(n, v)| {
            Ok((
                n.clone(),
                v.dims().to_vec(),
                v.as_tensor().flatten_all()?.to_vec1::<f32>()?,
            ))
        })
        .collect()
}

/// Prefixes of the four tensor groups of a training state: weights, weight average, and Adam's
/// two moments.
const STATE_PREFIXES: [&str; 4] = ["param/", "ema/", "adam_m/", "adam_v/"];

/// The tensors of a training state: per parameter, in order, its weights, average and moments
/// under the prefixes `param/`, `ema/`, `adam_m/`, `adam_v/`.
pub(crate) fn state_tensors(
    params: &Named,
    ema: &[Vec<f32>],
    adam_m: &[Vec<f32>],
    adam_v: &[Vec<f32>],
) -> Named {
    let mut tensors: Named = Vec::with_capacity(4 * params.len());
    for (k, (name, shape, values)) in params.iter().enumerate() {
        let groups = [values, &ema[k], &adam_m[k], &adam_v[k]];
        for (prefix, v) in STATE_PREFIXES.iter().zip(groups) {
            tensors.push((format!("{prefix}{name}"), shape.clone(), v.clone()));
        }
    }
    tensors
}

/// The four groups of a training state's tensors, names without their prefixes.
pub(crate) fn split_state(path: &Path, tensors: Named) -> Result<[Named; 4], DiffusionError> {
    let mut groups: [Named; 4] = Default::default();
    for (name, shape, v) in tensors {
        let Some(k) = STATE_PREFIXES.iter().position(|p| name.starts_with(p)) else {
            return Err(fail(path, format!("unexpected tensor {name:?}")));
        };
        groups[k].push((name[STATE_PREFIXES[k].len()..].to_string(), shape, v));
    }
    Ok(groups)
}

/// The shipped denoiser: EMA weights, the preset they were trained with, the normaliser, and the
/// training record.
pub struct DiffusionModel {
    /// The training preset (network shape, schedule length, horizons).
    pub preset: DiffusionPreset,
    /// The normaliser fitted on the training dataset.
    pub normalizer: TrajectoryNormalizer,
    /// The averaged weights.
    pub params: ParamStore,
    /// Optimiser steps behind the weights.
    pub step: usize,
    /// Content hash of the dataset trained on.
    pub dataset_hash: String,
    /// The training curve up to `step`.
    pub curve: Vec<CurvePoint>,
}

impl DiffusionModel {
    /// Common metadata of the model and state files.
    pub(crate) fn meta(&self, format: &str) -> HashMap<String, String> {
        let mut meta = HashMap::new();
        meta.insert("format".into(), format.into());
        meta.insert(
            "preset".into(),
            serde_json::to_string(&self.preset).expect("serialises"),
        );
        meta.insert(
            "unet".into(),
            serde_json::to_string(&(
                &self.preset.dim,
                &self.preset.dim_mults,
                self.preset.n_diffusion_steps,
            ))
            .expect("serialises"),
        );
        meta.insert(
            "normalizer".into(),
            serde_json::to_string(&self.normalizer).expect("serialises"),
        );
        meta.insert("dataset_hash".into(), self.dataset_hash.clone());
        meta.insert("step".into(), self.step.to_string());
        meta.insert(
            "curve".into(),
            serde_json::to_string(&self.curve).expect("serialises"),
        );
        meta
    }

    /// Reads the metadata shared by both files and the preset's network shape.
    pub(crate) fn from_meta(
        path: &Path,
        meta: &HashMap<String, String>,
        params: ParamStore,
    ) -> Result<Self, DiffusionError> {
        Ok(Self {
            preset: meta_json(path, meta, "preset")?,
            normalizer: meta_json(path, meta, "normalizer")?,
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
        write_file(path, self.meta(MODEL_FORMAT), &named_values(&self.params)?)
    }

    /// Reads a model file, checking its format, parameters and content hash.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] for a missing, truncated, foreign or modified file.
    pub fn load(path: &Path) -> Result<Self, DiffusionError> {
        let retrain = "retrain with `g2sd train diffusion`";
        let (meta, tensors) = read_file(path, MODEL_FORMAT, retrain)?;
        let preset: DiffusionPreset = meta_json(path, &meta, "preset")?;
        preset
            .validate()
            .map_err(|e| fail(path, format!("recorded preset: {e}")))?;
        let params = store_from(path, &preset.unet(), tensors)?;
        Self::from_meta(path, &meta, params)
    }

    /// The content hash the model's file has (or would have once saved).
    ///
    /// # Errors
    /// Candle errors reading the weights.
    pub fn content_hash(&self) -> Result<String, DiffusionError> {
        Ok(crate::io::checkpoint_hash(
            &self.meta(MODEL_FORMAT),
            &named_values(&self.params)?,
        ))
    }

    /// The U-Net configuration.
    pub fn unet(&self) -> UnetConfig {
        self.preset.unet()
    }

    /// A frozen network with these weights, its convolution kernels chosen by the `G2SD_CONV`
    /// environment variable (`winograd`, the default, `winograd-all` or `im2col`; see
    /// [`ConvKernels`]).
    ///
    /// # Errors
    /// An unknown `G2SD_CONV` value; network construction errors (none for a loaded model).
    pub fn network(&self) -> Result<TemporalUnet, DiffusionError> {
        self.network_with(ConvKernels::from_env(ConvKernels::Winograd)?)
    }

    /// A frozen network with these weights and the given convolution kernels.
    ///
    /// # Errors
    /// Network construction errors (none for a loaded model).
    pub fn network_with(&self, kernels: ConvKernels) -> Result<TemporalUnet, DiffusionError> {
        Ok(TemporalUnet::with_kernels(
            &self.unet(),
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

    /// Diffuser's sampler for this model (`x̂₀` clamped; from a noise prediction for a model
    /// trained with `predict_epsilon`).
    ///
    /// # Errors
    /// As [`DiffusionModel::schedule`].
    pub fn sampler(&self) -> Result<Sampler, DiffusionError> {
        let mut s = Sampler::new(self.schedule()?);
        s.prediction = self.preset.prediction();
        Ok(s)
    }
}
