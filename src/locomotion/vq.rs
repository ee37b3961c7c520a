//! The locomotion VQ-VAE (locomotion specification §3.1): the project's VQ-VAE network on the
//! Gaussian-normalised observation (the denoiser's normaliser, stored with the model), codebook
//! `Z` = 256 (Hopper) or 512 (Walker2d), no usage loss, and the step schedule of the learning
//! rate (10⁻³, 5·10⁻⁴ from epoch 60, 10⁻⁴ from epoch 90, 120 epochs of 500 000 states).
//!
//! Its own file format, so a Maze2D VQ-VAE is not taken for a locomotion one.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::GaussianNormalizer;
use super::model::json;
use crate::dataset::LocomotionDataset;
use crate::nn::ParamStore;
use crate::vq::{ENCODE_CHUNK, TrainReport, VqError, VqNet, VqVaeConfig, fit};

/// Value of the `format` metadata key of a locomotion VQ-VAE.
pub const LOCO_VQ_FORMAT: &str = "g2sd-loco-vqvae/1";

/// A locomotion VQ-VAE with its normaliser.
pub struct LocoVqVae {
    /// Settings (`input_dim` the observation width).
    pub config: VqVaeConfig,
    /// The observation normaliser.
    pub normalizer: GaussianNormalizer,
    /// Parameters.
    pub params: ParamStore,
    /// The task, by gymnasium id.
    pub env: String,
    /// Content hash of the dataset it was trained on.
    pub dataset_hash: String,
}

fn fail(path: &Path, message: impl Into<String>) -> VqError {
    VqError::Format {
        path: path.display().to_string(),
        message: message.into(),
    }
}

impl LocoVqVae {
    /// The network.
    pub fn net(&self) -> VqNet<'_> {
        VqNet {
            config: &self.config,
            params: &self.params,
        }
    }

    /// Encoder features of observations: the normalised observation, `f32`, row-major.
    pub fn features(&self, observations: &[Vec<f64>]) -> Vec<f32> {
        observations
            .iter()
            .flat_map(|o| {
                self.normalizer
                    .normalize_obs(o)
                    .into_iter()
                    .map(|v| v as f32)
            })
            .collect()
    }

    /// The code of each observation and the squared distances of its encoder output to every
    /// code vector (row-major, `Z` per observation), for recovery's nearest-code rule.
    ///
    /// # Errors
    /// [`VqError::Config`] for an observation of another width; tensor errors.
    pub fn encode_with_distances(
        &self,
        observations: &[Vec<f64>],
    ) -> Result<(Vec<u32>, Vec<f32>), VqError> {
        let d = self.config.input_dim;
        if let Some(o) = observations.iter().find(|o| o.len() != d) {
            return Err(VqError::Config(format!(
                "an observation of {} values for a VQ-VAE of {d} ({})",
                o.len(),
                self.env
            )));
        }
        let features = self.features(observations);
        let mut codes = Vec::with_capacity(observations.len());
        let mut dists = Vec::with_capacity(observations.len() * self.config.codebook_size);
        for chunk in features.chunks(ENCODE_CHUNK * d) {
            let x = Tensor::from_slice(chunk, (chunk.len() / d, d), &Device::Cpu)?;
            let (c, dist) = self.net().encode_with_distances(&x)?;
            codes.extend(c);
            dists.extend(dist.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok((codes, dists))
    }

    /// The code of each observation.
    ///
    /// # Errors
    /// As [`LocoVqVae::encode_with_distances`].
    pub fn encode(&self, observations: &[Vec<f64>]) -> Result<Vec<u32>, VqError> {
        let d = self.config.input_dim;
        let features = self.features(observations);
        let mut codes = Vec::with_capacity(observations.len());
        for chunk in features.chunks(ENCODE_CHUNK * d) {
            let x = Tensor::from_slice(chunk, (chunk.len() / d, d), &Device::Cpu)?;
            codes.extend(self.net().encode(&x)?);
        }
        Ok(codes)
    }

    /// The decoded prototype `D(z)` of every code, in observation units.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn prototypes(&self) -> Result<Vec<Vec<f64>>, VqError> {
        Ok(self
            .net()
            .decoded_codebook()?
            .iter()
            .map(|r| self.normalizer.unnormalize_obs(r))
            .collect())
    }

    fn meta(&self) -> HashMap<String, String> {
        let mut meta = HashMap::new();
        meta.insert("format".into(), LOCO_VQ_FORMAT.into());
        meta.insert("config".into(), json(&self.config));
        meta.insert("normalizer".into(), json(&self.normalizer));
        meta.insert("env".into(), self.env.clone());
        meta.insert("dataset_hash".into(), self.dataset_hash.clone());
        meta
    }

    fn named(&self) -> Result<crate::io::NamedF32, VqError> {
        crate::diffusion::checkpoint::named_values(&self.params)
            .map_err(|e| VqError::Config(e.to_string()))
    }

    /// The content hash of the model's file.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn content_hash(&self) -> Result<String, VqError> {
        Ok(crate::io::checkpoint_hash(&self.meta(), &self.named()?))
    }

    /// Writes the model atomically with `extra` metadata (the training curve); returns its
    /// content hash.
    ///
    /// # Errors
    /// [`VqError::Format`] if writing fails.
    pub fn save(&self, path: &Path, extra: &[(&str, String)]) -> Result<String, VqError> {
        let mut meta = self.meta();
        for (k, v) in extra {
            meta.insert((*k).into(), v.clone());
        }
        crate::io::write_checkpoint(path, meta, &self.named()?).map_err(|e| fail(path, e))
    }

    /// Reads a model, checking format, parameters and content hash.
    ///
    /// # Errors
    /// [`VqError::Format`] for a missing, truncated, foreign (a Maze2D VQ-VAE included) or
    /// modified file.
    pub fn load(path: &Path) -> Result<Self, VqError> {
        let remake = "retrain with `g2sd train loco-vqvae`";
        let (meta, tensors) = crate::io::read_checkpoint(path, LOCO_VQ_FORMAT, remake).map_err(|e| {
            let bytes = std::fs::read(path).unwrap_or_default();
            if crate::io::read_f32_safetensors(&bytes, crate::vq::VQ_FORMAT, remake).is_ok() {
                fail(path, "this is a Maze2D VQ-VAE; a locomotion graph needs one from `g2sd train loco-vqvae`")
            } else {
                fail(path, e)
            }
        })?;
        let get = |k: &str| {
            crate::io::meta_json::<serde_json::Value>(&meta, k).map_err(|e| fail(path, e))
        };
        let config: VqVaeConfig =
            serde_json::from_value(get("config")?).map_err(|e| fail(path, e.to_string()))?;
        let normalizer: GaussianNormalizer =
            serde_json::from_value(get("normalizer")?).map_err(|e| fail(path, e.to_string()))?;
        let map = tensors
            .into_iter()
            .map(|(n, shape, v)| Ok((n, Tensor::from_vec(v, shape.as_slice(), &Device::Cpu)?)))
            .collect::<Result<HashMap<_, _>, VqError>>()?;
        let params = ParamStore::from_map(&config.specs(), map)?;
        Ok(Self {
            config,
            normalizer,
            params,
            env: meta.get("env").cloned().unwrap_or_default(),
            dataset_hash: meta.get("dataset_hash").cloned().unwrap_or_default(),
        })
    }
}

/// Trains a locomotion VQ-VAE on every observation of `data` under `normalizer` (the
/// denoiser's). Initial weights from `ChaCha8(seed)`, shuffles from its stream 1.
///
/// # Errors
/// [`VqError::Config`] for settings whose input width is not the data's; training errors.
pub fn train_loco_vq(
    data: &LocomotionDataset,
    normalizer: &GaussianNormalizer,
    config: &VqVaeConfig,
    progress: impl FnMut(usize, usize, usize),
) -> Result<(LocoVqVae, TrainReport), VqError> {
    config.validate()?;
    if config.input_dim != data.obs_dim {
        return Err(VqError::Config(format!(
            "input_dim {} but the dataset's observations have {} values; set input_dim = {}",
            config.input_dim, data.obs_dim, data.obs_dim
        )));
    }
    normalizer
        .check_widths(data.obs_dim, data.act_dim)
        .map_err(VqError::Config)?;
    let mut init = ChaCha8Rng::seed_from_u64(config.seed);
    let mut shuffle = ChaCha8Rng::seed_from_u64(config.seed);
    shuffle.set_stream(1);
    let params = ParamStore::init(&config.specs(), &mut init)?;
    let model = LocoVqVae {
        config: config.clone(),
        normalizer: normalizer.clone(),
        params,
        env: data.meta.env.clone(),
        dataset_hash: data.meta.content_hash.clone(),
    };
    let features: Vec<f32> = (0..data.len())
        .flat_map(|i| {
            let o: Vec<f64> = data.observation(i).iter().map(|&v| f64::from(v)).collect();
            normalizer.normalize_obs(&o).into_iter().map(|v| v as f32)
        })
        .collect();
    let report = fit(&model.net(), &features, &mut shuffle, progress)?;
    Ok((model, report))
}
