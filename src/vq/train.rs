//! Training the VQ-VAE: seeded initialisation, per-epoch shuffles, Adam, per-epoch losses and the
//! number of codes in use.

use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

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

fn used_codes(model: &VqVae, states: &[[f64; 4]]) -> Result<usize, VqError> {
    let mut used = vec![false; model.config.codebook_size];
    for c in model.encode(states)? {
        used[c as usize] = true;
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
    mut progress: impl FnMut(usize, usize, usize),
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
    let sizes: Vec<usize> = model.params.vars().iter().map(|v| v.elem_count()).collect();
    let mut adam = Adam::new(config.lr, &sizes);
    let eval_n = states.len().min(100_000);
    let eval: Vec<[f64; 4]> = (0..eval_n)
        .map(|k| states[k * states.len() / eval_n])
        .collect();
    let per_epoch = config.states_per_epoch.min(states.len());
    let batches = per_epoch.div_ceil(config.batch_size);
    let mut order: Vec<usize> = (0..states.len()).collect();
    let mut report = TrainReport {
        epochs: Vec::new(),
        eval_states: eval_n,
    };
    for epoch in 1..=config.epochs {
        let start = Instant::now();
        order.shuffle(&mut shuffle_rng);
        let mut sums = [0f64; 5];
        for (b, chunk) in order[..per_epoch].chunks(config.batch_size).enumerate() {
            let batch: Vec<[f64; 4]> = chunk.iter().map(|&i| states[i]).collect();
            let x = model.input(&batch)?;
            let losses = model.losses(&x)?;
            let store = losses.total.backward()?;
            let vars = model.params.vars();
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
        let n = batches as f64;
        report.epochs.push(EpochLog {
            epoch,
            recon: sums[0] / n,
            codebook: sums[1] / n,
            commit: sums[2] / n,
            usage: sums[3] / n,
            total: sums[4] / n,
            valid_codes: used_codes(&model, &eval)?,
            seconds: start.elapsed().as_secs_f64(),
        });
    }
    Ok((model, report))
}
