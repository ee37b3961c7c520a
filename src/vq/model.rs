//! The VQ-VAE network, its losses, encoding and decoding, and its checkpoint.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{D, DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{LimitsNormalizer, VqError};
use crate::io::{sha256_hex, write_atomic};
use crate::nn::{ParamInit, ParamSpec, ParamStore};

/// Value of the `format` metadata key of a checkpoint.
pub const VQ_FORMAT: &str = "g2sd-vqvae/1";

/// Architecture and training settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VqVaeConfig {
    /// Width of the hidden layers (128).
    pub hidden: usize,
    /// Latent and code dimension (16).
    pub latent_dim: usize,
    /// Codebook size `Z` (256).
    pub codebook_size: usize,
    /// `α_commit` (0.25).
    pub commitment: f64,
    /// `α_usage` (0.4).
    pub usage_weight: f64,
    /// Temperature τ of the soft assignment in the usage loss (0.2, this project's choice).
    pub usage_temperature: f64,
    /// Adam learning rate (1e-4).
    pub lr: f64,
    /// Batch size (256).
    pub batch_size: usize,
    /// Epochs (paper: 50).
    pub epochs: usize,
    /// States drawn (without replacement) per epoch; the dataset size if smaller.
    pub states_per_epoch: usize,
    /// Seed of the initialisation and the shuffling.
    pub seed: u64,
    /// Factor applied to the two normalised velocity coordinates before encoding, so that the
    /// codes partition positions more finely than velocities (1 = the paper's plain limits
    /// normaliser; this project's shipped model uses a smaller value, see `src/vq/mod.rs`). The
    /// decoder reconstructs the scaled features, so the reconstruction loss weighs velocity
    /// errors by its square. Omitted from files when 1, so older checkpoints keep their hashes.
    #[serde(default = "unit_scale", skip_serializing_if = "is_unit_scale")]
    pub velocity_scale: f64,
    /// Width of the encoder's input and the decoder's output (4 for Maze2D's states; the
    /// observation width for locomotion). Omitted from files when 4, so Maze2D checkpoints keep
    /// their hashes.
    #[serde(default = "four", skip_serializing_if = "is_four")]
    pub input_dim: usize,
    /// A step schedule of the learning rate: `(epoch, lr)` pairs, each rate used from its epoch
    /// (1-based) on (empty: `lr` throughout). The locomotion VQ-VAE's: 5e-4 from epoch 60, 1e-4
    /// from epoch 90.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lr_steps: Vec<(usize, f64)>,
}

fn four() -> usize {
    4
}

fn is_four(v: &usize) -> bool {
    *v == 4
}

fn unit_scale() -> f64 {
    1.0
}

fn is_unit_scale(v: &f64) -> bool {
    *v == 1.0
}

impl Default for VqVaeConfig {
    fn default() -> Self {
        Self {
            hidden: 128,
            latent_dim: 16,
            codebook_size: 256,
            commitment: 0.25,
            usage_weight: 0.4,
            usage_temperature: 0.2,
            lr: 1e-4,
            batch_size: 256,
            epochs: 50,
            states_per_epoch: 1_000_000,
            seed: 0,
            velocity_scale: 1.0,
            input_dim: 4,
            lr_steps: Vec::new(),
        }
    }
}

impl VqVaeConfig {
    /// The settings of the TOML file at `path` (such as `models/vqvae.toml`), not yet validated.
    ///
    /// # Errors
    /// [`VqError::Format`] for a file that cannot be read or is not a VQ-VAE config.
    pub fn read(path: &Path) -> Result<Self, VqError> {
        let format = |message: String| VqError::Format {
            path: path.display().to_string(),
            message,
        };
        let text =
            std::fs::read_to_string(path).map_err(|e| format(format!("cannot read: {e}")))?;
        toml::from_str(&text).map_err(|e| format(format!("not a VQ-VAE config: {e}")))
    }

    /// The learning rate of epoch `epoch` (1-based) under [`VqVaeConfig::lr_steps`].
    pub fn lr_at(&self, epoch: usize) -> f64 {
        self.lr_steps
            .iter()
            .filter(|(from, _)| *from <= epoch)
            .max_by_key(|(from, _)| *from)
            .map_or(self.lr, |&(_, lr)| lr)
    }

    /// Checks every setting.
    ///
    /// # Errors
    /// [`VqError::Config`] naming the first impossible value.
    pub fn validate(&self) -> Result<(), VqError> {
        let positive = [
            ("hidden", self.hidden),
            ("latent_dim", self.latent_dim),
            ("codebook_size", self.codebook_size),
            ("batch_size", self.batch_size),
            ("states_per_epoch", self.states_per_epoch),
            ("input_dim", self.input_dim),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(VqError::Config(format!("{name} must be at least 1")));
        }
        let reals = [
            ("commitment", self.commitment, false),
            ("usage_weight", self.usage_weight, false),
            ("usage_temperature", self.usage_temperature, true),
            ("lr", self.lr, true),
            ("velocity_scale", self.velocity_scale, true),
        ];
        for (name, v, strict) in reals {
            if !(v.is_finite() && (v > 0.0 || (!strict && v == 0.0))) {
                return Err(VqError::Config(format!(
                    "{name} = {v} must be a {} finite number",
                    if strict { "positive" } else { "non-negative" }
                )));
            }
        }
        if let Some((epoch, lr)) = self
            .lr_steps
            .iter()
            .find(|(e, lr)| *e == 0 || !(lr.is_finite() && *lr > 0.0))
        {
            return Err(VqError::Config(format!(
                "lr_steps entry ({epoch}, {lr}): epochs count from 1 and rates must be positive"
            )));
        }
        Ok(())
    }

    /// Parameter names, shapes and initialisations (PyTorch's `nn.Linear` defaults; the codebook
    /// `U(−1/Z, 1/Z)` as in the original VQ-VAE).
    pub fn specs(&self) -> Vec<ParamSpec> {
        let (h, l, z) = (self.hidden, self.latent_dim, self.codebook_size);
        let mut specs = Vec::new();
        let mut linear = |prefix: &str, fan_in: usize, fan_out: usize| {
            let bound = 1.0 / (fan_in as f64).sqrt();
            specs.push(ParamSpec {
                name: format!("{prefix}.weight"),
                shape: vec![fan_out, fan_in],
                init: ParamInit::Uniform { bound },
            });
            specs.push(ParamSpec {
                name: format!("{prefix}.bias"),
                shape: vec![fan_out],
                init: ParamInit::Uniform { bound },
            });
        };
        linear("encoder.0", self.input_dim, h);
        linear("encoder.2", h, h);
        linear("encoder.4", h, l);
        linear("decoder.0", l, h);
        linear("decoder.2", h, h);
        linear("decoder.4", h, self.input_dim);
        specs.push(ParamSpec {
            name: "codebook.weight".into(),
            shape: vec![z, l],
            init: ParamInit::Uniform {
                bound: 1.0 / z as f64,
            },
        });
        specs
    }
}

/// The four loss terms and their weighted total for one batch.
#[derive(Debug, Clone)]
pub struct Losses {
    /// Weighted total (a scalar tensor carrying the graph when built from tracked weights).
    pub total: Tensor,
    /// `L_recon`.
    pub recon: f32,
    /// `L_codebook`.
    pub codebook: f32,
    /// `L_commit`.
    pub commit: f32,
    /// `L_usage`.
    pub usage: f32,
}

/// A VQ-VAE with its normaliser.
pub struct VqVae {
    /// Settings.
    pub config: VqVaeConfig,
    /// The state normaliser.
    pub normalizer: LimitsNormalizer,
    /// Parameters.
    pub params: ParamStore,
    /// Content hash of the dataset it was trained on.
    pub dataset_hash: String,
}

/// A parameter's name, shape and flat values.
type NamedValues = (String, Vec<usize>, Vec<f32>);

impl VqVae {
    /// A freshly initialised network.
    ///
    /// # Errors
    /// [`VqError::Config`] for invalid settings.
    pub fn new(
        config: VqVaeConfig,
        normalizer: LimitsNormalizer,
        dataset_hash: &str,
        rng: &mut impl rand::Rng,
    ) -> Result<Self, VqError> {
        config.validate()?;
        let params = ParamStore::init(&config.specs(), rng)?;
        Ok(Self {
            config,
            normalizer,
            params,
            dataset_hash: dataset_hash.into(),
        })
    }

    /// The network alone (encoder, codebook, decoder), without the normaliser.
    pub fn net(&self) -> VqNet<'_> {
        VqNet {
            config: &self.config,
            params: &self.params,
        }
    }

    /// The encoder's input features of a state: the normalised state with its velocity
    /// coordinates multiplied by `velocity_scale`.
    pub fn features(&self, s: [f64; 4]) -> [f64; 4] {
        let mut z = self.normalizer.normalize(s);
        z[2] *= self.config.velocity_scale;
        z[3] *= self.config.velocity_scale;
        z
    }

    /// The inverse of [`VqVae::features`].
    pub fn state_of_features(&self, mut z: [f64; 4]) -> [f64; 4] {
        z[2] /= self.config.velocity_scale;
        z[3] /= self.config.velocity_scale;
        self.normalizer.unnormalize(z)
    }

    /// Encoder input features of states as a `(B, 4)` tensor.
    pub fn input(&self, states: &[[f64; 4]]) -> Result<Tensor, VqError> {
        let flat: Vec<f32> = states
            .iter()
            .flat_map(|s| self.features(*s).map(|v| v as f32))
            .collect();
        Ok(Tensor::from_vec(flat, (states.len(), 4), &Device::Cpu)?)
    }

    /// The four losses on a batch of encoder features ([`VqVae::input`]), on the tracked weights.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn losses(&self, x: &Tensor) -> Result<Losses, VqError> {
        self.net().losses(x)
    }

    /// The code of every state (nearest code vector to the encoder output), in batches.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn encode(&self, states: &[[f64; 4]]) -> Result<Vec<u32>, VqError> {
        let mut out = Vec::with_capacity(states.len());
        for chunk in states.chunks(ENCODE_CHUNK) {
            out.extend(self.net().encode(&self.input(chunk)?)?);
        }
        Ok(out)
    }

    /// The decoded prototype `D(e_z)` of every code, in state units.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn prototypes(&self) -> Result<Vec<[f64; 4]>, VqError> {
        let decoded = self.net().decoded_codebook()?;
        Ok(decoded
            .into_iter()
            .map(|r| self.state_of_features([r[0], r[1], r[2], r[3]]))
            .collect())
    }

    fn named_values(&self) -> Result<Vec<NamedValues>, VqError> {
        self.params
            .names()
            .iter()
            .zip(self.params.vars())
            .map(|(n, v)| {
                Ok((
                    n.clone(),
                    v.dims().to_vec(),
                    v.as_tensor().flatten_all()?.to_vec1::<f32>()?,
                ))
            })
            .collect()
    }

    /// SHA-256 over the settings, the normaliser and every parameter.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn content_hash(&self) -> Result<String, VqError> {
        let values = self.named_values()?;
        let head = serde_json::to_vec(&(&self.config, &self.normalizer)).expect("serialises");
        let bytes: Vec<Vec<u8>> = values
            .iter()
            .map(|(n, _, v)| {
                let mut b = n.as_bytes().to_vec();
                b.extend(v.iter().flat_map(|x| x.to_le_bytes()));
                b
            })
            .collect();
        Ok(sha256_hex(
            std::iter::once(head.as_slice()).chain(bytes.iter().map(Vec::as_slice)),
        ))
    }

    /// Writes the checkpoint atomically: parameters plus metadata (format, settings, normaliser,
    /// dataset hash, content hash, code version, and `extra` such as the training curve).
    ///
    /// # Errors
    /// [`VqError::Format`] if serialisation or writing fails.
    pub fn save(&self, path: &Path, extra: &[(&str, String)]) -> Result<String, VqError> {
        let shown = path.display().to_string();
        let fail = |message: String| VqError::Format {
            path: shown.clone(),
            message,
        };
        let values = self.named_values()?;
        let hash = self.content_hash()?;
        let mut meta: HashMap<String, String> = HashMap::new();
        meta.insert("format".into(), VQ_FORMAT.into());
        meta.insert(
            "config".into(),
            serde_json::to_string(&self.config).expect("serialises"),
        );
        meta.insert(
            "normalizer".into(),
            serde_json::to_string(&self.normalizer).expect("serialises"),
        );
        meta.insert("dataset_hash".into(), self.dataset_hash.clone());
        meta.insert("content_hash".into(), hash.clone());
        meta.insert("code_version".into(), crate::io::code_version());
        for (k, v) in extra {
            meta.insert((*k).into(), v.clone());
        }
        let out = crate::io::f32_safetensors(&values, meta).map_err(fail)?;
        write_atomic(path, &out).map_err(|e| fail(e.to_string()))?;
        Ok(hash)
    }

    /// Reads a checkpoint, checking its format, parameters and content hash.
    ///
    /// # Errors
    /// [`VqError::Format`] for a missing, truncated, foreign or modified file.
    pub fn load(path: &Path) -> Result<(Self, HashMap<String, String>), VqError> {
        let shown = path.display().to_string();
        let fail = |message: String| VqError::Format {
            path: shown.clone(),
            message,
        };
        let bytes = std::fs::read(path).map_err(|e| fail(e.to_string()))?;
        let (meta, named) =
            crate::io::read_f32_safetensors(&bytes, VQ_FORMAT, "retrain with `g2sd train vqvae`")
                .map_err(fail)?;
        let parse = |key: &str| {
            meta.get(key)
                .ok_or_else(|| fail(format!("metadata {key:?} is missing")))
        };
        let config: VqVaeConfig = serde_json::from_str(parse("config")?)
            .map_err(|e| fail(format!("metadata \"config\": {e}")))?;
        let normalizer: LimitsNormalizer = serde_json::from_str(parse("normalizer")?)
            .map_err(|e| fail(format!("metadata \"normalizer\": {e}")))?;
        let mut tensors = HashMap::new();
        for (name, shape, data) in named {
            tensors.insert(name, Tensor::from_vec(data, shape, &Device::Cpu)?);
        }
        let params = ParamStore::from_map(&config.specs(), tensors)?;
        let model = Self {
            config,
            normalizer,
            params,
            dataset_hash: parse("dataset_hash")?.clone(),
        };
        let hash = model.content_hash()?;
        if Some(&hash) != meta.get("content_hash") {
            return Err(fail(format!(
                "content hash {hash} does not match the recorded {:?}: the file was modified",
                meta.get("content_hash")
            )));
        }
        Ok((model, meta))
    }
}

/// Rows encoded per pass.
pub const ENCODE_CHUNK: usize = 65_536;

/// The VQ-VAE's network (encoder, codebook and decoder) over its parameters, on encoder
/// features of any width [`VqVaeConfig::input_dim`].
pub struct VqNet<'a> {
    /// Settings.
    pub config: &'a VqVaeConfig,
    /// Parameters.
    pub params: &'a ParamStore,
}

impl VqNet<'_> {
    fn tensor(&self, name: &str, tracked: bool) -> Tensor {
        let var = self.params.get(name).expect("every spec has a parameter");
        if tracked {
            var.as_tensor().clone()
        } else {
            var.as_tensor().detach()
        }
    }

    fn layers(&self, net: &str, tracked: bool) -> Vec<(Tensor, Tensor)> {
        [0, 2, 4]
            .iter()
            .map(|i| {
                (
                    self.tensor(&format!("{net}.{i}.weight"), tracked),
                    self.tensor(&format!("{net}.{i}.bias"), tracked),
                )
            })
            .collect()
    }

    /// Squared distances `(B, Z)` between encoder outputs and code vectors.
    fn distances(ze: &Tensor, codebook: &Tensor) -> candle_core::Result<Tensor> {
        let a = ze.sqr()?.sum_keepdim(1)?;
        let b = codebook.sqr()?.sum(1)?.unsqueeze(0)?;
        let cross = ze.matmul(&codebook.t()?)?;
        a.broadcast_add(&b)?.sub(&(cross * 2.0)?)
    }

    /// The four losses on a batch of encoder features (`(B, input_dim)`), on the tracked weights.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn losses(&self, x: &Tensor) -> Result<Losses, VqError> {
        let c = self.config;
        let ze = crate::nn::mlp::forward(x, &self.layers("encoder", true))?;
        let codebook = self.tensor("codebook.weight", true);
        let dist = Self::distances(&ze, &codebook)?;
        let codes = dist.detach().argmin(D::Minus1)?;
        let zq = codebook.index_select(&codes, 0)?;
        let codebook_loss = zq.sub(&ze.detach())?.sqr()?.mean_all()?;
        let commit = ze.sub(&zq.detach())?.sqr()?.mean_all()?;
        let straight_through = ze.add(&zq.sub(&ze)?.detach())?;
        let recon = crate::nn::mlp::forward(&straight_through, &self.layers("decoder", true))?
            .sub(x)?
            .sqr()?
            .mean_all()?;
        let logits = (dist.neg()? / c.usage_temperature)?;
        let shift = logits.max_keepdim(1)?.detach();
        let e = logits.broadcast_sub(&shift)?.exp()?;
        let p = e.broadcast_div(&e.sum_keepdim(1)?)?;
        let qbar = p.mean(0)?;
        let usage = qbar
            .mul(&(qbar.clamp(1e-30f32, 1.0f32)? * c.codebook_size as f64)?.log()?)?
            .sum_all()?;
        let total = recon
            .add(&codebook_loss)?
            .add(&(commit.clone() * c.commitment)?)?
            .add(&(usage.clone() * c.usage_weight)?)?;
        let scalar = |t: &Tensor| t.to_scalar::<f32>();
        Ok(Losses {
            recon: scalar(&recon)?,
            codebook: scalar(&codebook_loss)?,
            commit: scalar(&commit)?,
            usage: scalar(&usage)?,
            total,
        })
    }

    /// The nearest code of each row of encoder features `x` `(B, input_dim)`.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn encode(&self, x: &Tensor) -> Result<Vec<u32>, VqError> {
        Ok(self.encode_with_distances(x)?.0)
    }

    /// The nearest code of each row of `x` and the squared distances `(B, Z)` of its encoder
    /// output to every code vector.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn encode_with_distances(&self, x: &Tensor) -> Result<(Vec<u32>, Tensor), VqError> {
        let ze = crate::nn::mlp::forward(x, &self.layers("encoder", false))?;
        let dist = Self::distances(&ze, &self.tensor("codebook.weight", false))?;
        let codes = dist.argmin(D::Minus1)?.to_vec1::<u32>()?;
        Ok((codes, dist))
    }

    /// The decoder's output for every code vector, in feature units, `Z` rows of
    /// `input_dim` values.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn decoded_codebook(&self) -> Result<Vec<Vec<f64>>, VqError> {
        Ok(crate::nn::mlp::forward(
            &self.tensor("codebook.weight", false),
            &self.layers("decoder", false),
        )?
        .to_dtype(DType::F64)?
        .to_vec2::<f64>()?)
    }
}
