//! Training the VQ-VAE: seeded initialisation, per-epoch shuffles, Adam, per-epoch losses and the
//! number of codes in use.

use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use candle_core::{Device, Tensor};

use super::model::{ENCODE_CHUNK, VqNet};
use super::{LimitsNormalizer, VqError, VqVae, VqVaeConfig};
use crate::dataset::Dataset;
use crate::nn::Adam;

/// Mean losses of one epoch and the codes in use after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochLog {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Mean `L_recon`.
    pub recon: f64,
    /// Mean `L_codebook`.
    pub codebook: f64,
    /// Mean `L_commit`.
    pub commit: f64,
    /// Mean `L_usage`.
    pub usage: f64,
    /// Mean weighted total.
    pub total: f64,
    /// Codes assigned to at least one state of the evaluation sample ("valid nodes").
    pub valid_codes: usize,
    /// Wall-clock seconds of the epoch.
    pub seconds: f64,
}

/// The training curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// One entry per epoch.
    pub epochs: Vec<EpochLog>,
    /// Rows of the evaluation sample used for `valid_codes`.
    pub eval_states: usize,
}

/// Every observation of the dataset as `f64` states.
pub fn dataset_states(data: &Dataset) -> Vec<[f64; 4]> {
    data.observations
        .chunks_exact(4)
        .map(|o| [o[0], o[1], o[2], o[3]].map(f64::from))
        .collect()
}

/// Codes assigned to at least one row of `features` (`input_dim` values per row).
fn used_codes(net: &VqNet<'_>, features: &[f32]) -> Result<usize, VqError> {
    let d = net.config.input_dim;
    let mut used = vec![false; net.config.codebook_size];
    for chunk in features.chunks(ENCODE_CHUNK * d) {
        let x = Tensor::from_slice(chunk, (chunk.len() / d, d), &Device::Cpu)?;
        for c in net.encode(&x)? {
            used[c as usize] = true;
        }
    }
    Ok(used.iter().filter(|&&u| u).count())
}

/// Trains a VQ-VAE on the dataset's observations. `progress(epoch, batch, batches)` is called
/// after every batch.
///
/// # Errors
/// [`VqError::Config`] for invalid settings or an empty dataset; tensor errors.
pub fn train(
    data: &Dataset,
    config: &VqVaeConfig,
    progress: impl FnMut(usize, usize, usize),
) -> Result<(VqVae, TrainReport), VqError> {
    config.validate()?;
    if data.is_empty() {
        return Err(VqError::Config("the dataset has no rows".into()));
    }
    let states = dataset_states(data);
    let normalizer = LimitsNormalizer::fit(data);
    let mut init_rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut shuffle_rng = ChaCha8Rng::seed_from_u64(config.seed);
    shuffle_rng.set_stream(1);
    let model = VqVae::new(
        config.clone(),
        normalizer,
        &data.meta.content_hash,
        &mut init_rng,
    )?;
    let features: Vec<f32> = states
        .iter()
        .flat_map(|s| model.features(*s).map(|v| v as f32))
        .collect();
    let report = fit(&model.net(), &features, &mut shuffle_rng, progress)?;
    Ok((model, report))
}

/// The training loop on precomputed encoder features (`input_dim` values per row): each epoch
/// shuffles the rows with `shuffle_rng`, takes the first `states_per_epoch` in batches, and
/// applies Adam at the epoch's rate ([`VqVaeConfig::lr_at`]); after each epoch it counts the
/// codes in use on an evenly spaced sample of at most 100 000 rows.
///
/// # Errors
/// [`VqError::Config`] for features whose length is not a multiple of the width; tensor errors.
pub fn fit(
    net: &VqNet<'_>,
    features: &[f32],
    shuffle_rng: &mut ChaCha8Rng,
    mut progress: impl FnMut(usize, usize, usize),
) -> Result<TrainReport, VqError> {
    let config = net.config;
    let d = config.input_dim;
    if features.is_empty() || features.len() % d != 0 {
        return Err(VqError::Config(format!(
            "{} feature values do not form rows of {d}",
            features.len()
        )));
    }
    let n = features.len() / d;
    let sizes: Vec<usize> = net.params.vars().iter().map(|v| v.elem_count()).collect();
    let mut adam = Adam::new(config.lr, &sizes);
    let eval_n = n.min(100_000);
    let eval: Vec<f32> = (0..eval_n)
        .flat_map(|k| {
            let i = k * n / eval_n;
            features[i * d..(i + 1) * d].iter().copied()
        })
        .collect();
    let per_epoch = config.states_per_epoch.min(n);
    let batches = per_epoch.div_ceil(config.batch_size);
    let mut order: Vec<usize> = (0..n).collect();
    let mut report = TrainReport {
        epochs: Vec::new(),
        eval_states: eval_n,
    };
    for epoch in 1..=config.epochs {
        let start = Instant::now();
        adam.lr = config.lr_at(epoch);
        order.shuffle(shuffle_rng);
        let mut sums = [0f64; 5];
        for (b, chunk) in order[..per_epoch].chunks(config.batch_size).enumerate() {
            let flat: Vec<f32> = chunk
                .iter()
                .flat_map(|&i| features[i * d..(i + 1) * d].iter().copied())
                .collect();
            let x = Tensor::from_vec(flat, (chunk.len(), d), &Device::Cpu)?;
            let losses = net.losses(&x)?;
            let store = losses.total.backward()?;
            let vars = net.params.vars();
            let grads = vars
                .iter()
                .map(|v| match store.get(v.as_tensor()) {
                    Some(g) => Ok(g.flatten_all()?.to_vec1::<f32>()?),
                    None => Ok(vec![0.0; v.elem_count()]),
                })
                .collect::<Result<Vec<_>, VqError>>()?;
            adam.step_vars(vars, &grads)?;
            let total = losses.total.to_scalar::<f32>()?;
            for (s, v) in sums.iter_mut().zip([
                losses.recon,
                losses.codebook,
                losses.commit,
                losses.usage,
                total,
            ]) {
                *s += f64::from(v);
            }
            progress(epoch, b + 1, batches);
        }
        let nb = batches as f64;
        report.epochs.push(EpochLog {
            epoch,
            recon: sums[0] / nb,
            codebook: sums[1] / nb,
            commit: sums[2] / nb,
            usage: sums[3] / nb,
            total: sums[4] / nb,
            valid_codes: used_codes(net, &eval)?,
            seconds: start.elapsed().as_secs_f64(),
        });
    }
    Ok(report)
}
