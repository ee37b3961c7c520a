//! The state-value estimate `V_RL(s)` of a locomotion dataset: a ReLU network regressed on the
//! dataset's discounted returns, the value term of the paper's locomotion edge cost (appendix A).
//!
//! # The targets
//!
//! For each row `t` of an episode, `G_t = r_t + γ·G_{t+1}`, where the recursion ends at the
//! episode's last row `T`: `G_T = r_T` when `T` is terminal (the successor has value zero), and
//! `G_T = r_T + γ·V̂(s′_T)` when the episode was cut (a timeout or the end of the data), with `V̂`
//! the previous round's network (zero in the first round). So round 1 fits truncated Monte-Carlo
//! returns, and every further round bootstraps the cut tails with the last fit; [`ValueConfig`]'s
//! `rounds` sets how many. This is Monte-Carlo regression, not offline RL: `V_RL` is the value of
//! the data's own behaviour (the mixture of medium and expert policies).
//!
//! # The fit
//!
//! Observations are standardised with the training rows' mean and standard deviation, targets
//! with those of the first round's returns (both stored with the network). Adam on the mean
//! squared error of minibatches drawn uniformly with replacement; the last `holdout` fraction of
//! rows (in row order; their targets are computed on the whole data) is held out and reported as
//! mean squared error and R², in return units.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::file::{fail, meta_json, named, read_file, store_from, take_prefixed, write_file};
use super::policy::json;
use super::td3::gradients;
use super::{RlError, stream_rng, streams};
use crate::dataset::LocomotionDataset;
use crate::nn::Adam;
use crate::nn::ParamStore;
use crate::nn::mlp::{Mlp, forward};

/// Value of the `format` metadata key of a value-function file.
pub const VALUE_FORMAT: &str = "g2sd-rl-value/1";

const REMAKE: &str = "fit it again with `g2sd rl value`";

/// Settings of the value fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueConfig {
    /// Hidden widths (256, 256).
    pub hidden: Vec<usize>,
    /// Discount γ (0.99).
    pub gamma: f64,
    /// Adam learning rate (3e-4).
    pub lr: f64,
    /// Minibatch size (256).
    pub batch_size: usize,
    /// Adam steps per round.
    pub steps: usize,
    /// Rounds: 1 fits truncated returns, each further round bootstraps cut tails with the last fit.
    pub rounds: usize,
    /// Fraction of rows held out at the end of the data (0.05).
    pub holdout: f64,
    /// Seed of the initialisation and minibatch streams.
    pub seed: u64,
}

impl Default for ValueConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            gamma: 0.99,
            lr: 3e-4,
            batch_size: 256,
            steps: 50_000,
            rounds: 2,
            holdout: 0.05,
            seed: 0,
        }
    }
}

impl ValueConfig {
    /// Checks every setting.
    ///
    /// # Errors
    /// [`RlError::Config`] naming the first impossible value.
    pub fn validate(&self) -> Result<(), RlError> {
        let bad = |m: &str| Err(RlError::Config(m.to_string()));
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("value hidden widths must be one or more positive numbers");
        }
        if self.batch_size == 0 || self.steps == 0 || self.rounds == 0 {
            return bad("value batch_size, steps and rounds must be at least 1");
        }
        if !(self.gamma.is_finite() && (0.0..1.0).contains(&self.gamma)) {
            return bad("value gamma must lie in [0, 1)");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("value lr must be positive");
        }
        if !(self.holdout.is_finite() && (0.0..0.5).contains(&self.holdout)) {
            return bad("value holdout must lie in [0, 0.5)");
        }
        Ok(())
    }
}

/// `G_t` of every row (see the module docs): episodes end at terminal and timeout rows and at the
/// last row; `tail(t)` is the value of the successor of a cut row `t`.
///
/// ```
/// use g2sd::rl::discounted_returns;
/// let g = discounted_returns(&[1.0, 1.0, 2.0], &[false, true, false], &[false; 3], 0.5, |_| 4.0);
/// assert_eq!(g, vec![1.5, 1.0, 2.0 + 0.5 * 4.0]);
/// ```
pub fn discounted_returns(
    rewards: &[f32],
    terminals: &[bool],
    timeouts: &[bool],
    gamma: f64,
    tail: impl Fn(usize) -> f64,
) -> Vec<f64> {
    let n = rewards.len();
    let mut out = vec![0.0; n];
    let mut next = 0.0;
    for t in (0..n).rev() {
        let r = f64::from(rewards[t]);
        out[t] = if terminals[t] {
            r
        } else if timeouts[t] || t + 1 == n {
            r + gamma * tail(t)
        } else {
            r + gamma * next
        };
        next = out[t];
    }
    out
}

/// The fitted value network with its normalisers and provenance.
pub struct ValueFunction {
    /// Settings of the fit.
    pub config: ValueConfig,
    /// Observation width.
    pub obs_dim: usize,
    /// Observation means of the training rows.
    pub obs_mean: Vec<f32>,
    /// Observation standard deviations (at least 1e-6).
    pub obs_std: Vec<f32>,
    /// Mean and standard deviation of the first round's targets.
    pub target_scale: (f64, f64),
    /// The network's weights (`value.*`).
    pub params: ParamStore,
    /// The dataset's content hash.
    pub dataset_hash: String,
    /// The fit's report.
    pub fit: ValueFit,
}

/// How well the fit did, per round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueFit {
    /// Rows used for training.
    pub train_rows: usize,
    /// Rows held out.
    pub holdout_rows: usize,
    /// Per round: mean squared error on the training rows at the end, in return units².
    pub train_mse: Vec<f64>,
    /// Per round: mean squared error on the held-out rows, in return units².
    pub holdout_mse: Vec<f64>,
    /// Per round: `1 − MSE/Var(G)` on the held-out rows (none without held-out rows or when
    /// their returns do not vary).
    pub holdout_r2: Vec<Option<f64>>,
}

fn net(obs_dim: usize, hidden: &[usize]) -> Mlp {
    Mlp::new("value", obs_dim, hidden, 1)
}

impl ValueFunction {
    /// `V(s)` of each row of a flat `N × obs_dim` array, in return units.
    ///
    /// # Errors
    /// [`RlError::Shape`] for a length that is not a multiple of `obs_dim`; tensor errors.
    pub fn predict(&self, obs: &[f32]) -> Result<Vec<f64>, RlError> {
        if obs.len() % self.obs_dim != 0 {
            return Err(RlError::Shape(format!(
                "{} observation values are not rows of {}",
                obs.len(),
                self.obs_dim
            )));
        }
        let layers = net(self.obs_dim, &self.config.hidden).weights(&self.params, false)?;
        let (mu, sd) = self.target_scale;
        let mut out = Vec::with_capacity(obs.len() / self.obs_dim);
        for chunk in obs.chunks(65_536 * self.obs_dim) {
            let x = self.standardise(chunk)?;
            let y = forward(&x, &layers)?.flatten_all()?.to_vec1::<f32>()?;
            out.extend(y.into_iter().map(|v| mu + sd * f64::from(v)));
        }
        Ok(out)
    }

    fn standardise(&self, rows: &[f32]) -> Result<Tensor, RlError> {
        let data: Vec<f32> = rows
            .chunks_exact(self.obs_dim)
            .flat_map(|r| {
                r.iter()
                    .zip(&self.obs_mean)
                    .zip(&self.obs_std)
                    .map(|((x, m), s)| (x - m) / s)
            })
            .collect();
        let n = data.len() / self.obs_dim;
        Ok(Tensor::from_vec(data, (n, self.obs_dim), &Device::Cpu)?)
    }

    /// Writes the value function atomically; returns its content hash.
    ///
    /// # Errors
    /// [`RlError::File`] if writing fails.
    pub fn save(&self, path: &Path) -> Result<String, RlError> {
        let mut tensors = named(&self.params, "")?;
        tensors.push((
            "normalizer/obs_mean".into(),
            vec![self.obs_dim],
            self.obs_mean.clone(),
        ));
        tensors.push((
            "normalizer/obs_std".into(),
            vec![self.obs_dim],
            self.obs_std.clone(),
        ));
        let meta = HashMap::from([
            ("format".to_string(), VALUE_FORMAT.to_string()),
            ("config".to_string(), json(&self.config)),
            ("obs_dim".to_string(), self.obs_dim.to_string()),
            ("target_scale".to_string(), json(&self.target_scale)),
            ("dataset_hash".to_string(), self.dataset_hash.clone()),
            ("fit".to_string(), json(&self.fit)),
        ]);
        write_file(path, meta, &tensors)
    }

    /// Reads a value-function file, checking its format, parameters and content hash.
    ///
    /// # Errors
    /// [`RlError::File`] for a missing, truncated, foreign or modified file.
    pub fn load(path: &Path) -> Result<Self, RlError> {
        let (meta, mut tensors) = read_file(path, VALUE_FORMAT, REMAKE)?;
        let config: ValueConfig = meta_json(path, &meta, "config")?;
        config
            .validate()
            .map_err(|e| fail(path, format!("recorded settings: {e}")))?;
        let obs_dim: usize = meta_json(path, &meta, "obs_dim")?;
        let mut norm = take_prefixed(&mut tensors, "normalizer/");
        norm.sort_by(|a, b| a.0.cmp(&b.0));
        let (obs_mean, obs_std) = match norm.as_slice() {
            [(m, _, mean), (s, _, std)]
                if m == "obs_mean"
                    && s == "obs_std"
                    && mean.len() == obs_dim
                    && std.len() == obs_dim =>
            {
                (mean.clone(), std.clone())
            }
            _ => {
                return Err(fail(
                    path,
                    "the observation normaliser is missing or misshapen",
                ));
            }
        };
        let params = store_from(path, &net(obs_dim, &config.hidden).specs(), tensors)?;
        Ok(Self {
            config,
            obs_dim,
            obs_mean,
            obs_std,
            target_scale: meta_json(path, &meta, "target_scale")?,
            params,
            dataset_hash: meta
                .get("dataset_hash")
                .cloned()
                .ok_or_else(|| fail(path, "metadata \"dataset_hash\" is missing"))?,
            fit: meta_json(path, &meta, "fit")?,
        })
    }
}

fn mean_std(rows: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let n = (rows.len() / width).max(1) as f64;
    let mut mean = vec![0f64; width];
    for r in rows.chunks_exact(width) {
        for (m, x) in mean.iter_mut().zip(r) {
            *m += f64::from(*x);
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0f64; width];
    for r in rows.chunks_exact(width) {
        for ((v, x), m) in var.iter_mut().zip(r).zip(&mean) {
            *v += (f64::from(*x) - m).powi(2);
        }
    }
    let std = var
        .iter()
        .map(|v| ((v / n).sqrt().max(1e-6)) as f32)
        .collect();
    (mean.iter().map(|&m| m as f32).collect(), std)
}

fn mse(pred: &[f64], target: &[f64]) -> f64 {
    pred.iter()
        .zip(target)
        .map(|(p, t)| (p - t).powi(2))
        .sum::<f64>()
        / pred.len().max(1) as f64
}

/// Fits `V_RL` on a dataset. `progress(round, step)` is called after every Adam step.
///
/// # Errors
/// [`RlError::Config`] for invalid settings or a dataset with too few rows; tensor errors.
pub fn fit_value(
    data: &LocomotionDataset,
    config: &ValueConfig,
    mut progress: impl FnMut(usize, usize),
) -> Result<ValueFunction, RlError> {
    config.validate()?;
    data.check().map_err(RlError::Shape)?;
    let n = data.len();
    let holdout_rows = (n as f64 * config.holdout).floor() as usize;
    let train_rows = n - holdout_rows;
    if train_rows < 2 {
        return Err(RlError::Config(format!(
            "the dataset has {n} rows; a value fit needs at least 2 training rows"
        )));
    }
    let d = data.obs_dim;
    let (obs_mean, obs_std) = mean_std(&data.observations[..train_rows * d], d);
    let mut targets = discounted_returns(
        &data.rewards,
        &data.terminals,
        &data.timeouts,
        config.gamma,
        |_| 0.0,
    );
    let (tm, ts) = {
        let m = targets[..train_rows].iter().sum::<f64>() / train_rows as f64;
        let v = targets[..train_rows]
            .iter()
            .map(|g| (g - m).powi(2))
            .sum::<f64>()
            / train_rows as f64;
        (m, v.sqrt().max(1e-6))
    };
    let shape = net(d, &config.hidden);
    let params = ParamStore::init(
        &shape.specs(),
        &mut stream_rng(config.seed, streams::VALUE_INIT),
    )?;
    let mut vf = ValueFunction {
        config: config.clone(),
        obs_dim: d,
        obs_mean,
        obs_std,
        target_scale: (tm, ts),
        params,
        dataset_hash: data.meta.content_hash.clone(),
        fit: ValueFit {
            train_rows,
            holdout_rows,
            train_mse: Vec::new(),
            holdout_mse: Vec::new(),
            holdout_r2: Vec::new(),
        },
    };
    let x_all = vf.standardise(&data.observations)?;
    let sizes: Vec<usize> = vf.params.vars().iter().map(|v| v.elem_count()).collect();
    let mut adam = Adam::new(config.lr, &sizes);
    let mut rng = stream_rng(config.seed, streams::VALUE_SAMPLING);
    for round in 0..config.rounds {
        if round > 0 {
            let cut: Vec<usize> = (0..n)
                .filter(|&t| !data.terminals[t] && (data.timeouts[t] || t + 1 == n))
                .collect();
            let next: Vec<f32> = cut
                .iter()
                .flat_map(|&t| data.next_observations[t * d..(t + 1) * d].iter().copied())
                .collect();
            let tails: HashMap<usize, f64> = cut.into_iter().zip(vf.predict(&next)?).collect();
            targets = discounted_returns(
                &data.rewards,
                &data.terminals,
                &data.timeouts,
                config.gamma,
                |t| tails[&t],
            );
        }
        let scaled: Vec<f32> = targets.iter().map(|g| ((g - tm) / ts) as f32).collect();
        for step in 0..config.steps {
            let idx: Vec<u32> = (0..config.batch_size)
                .map(|_| rng.random_range(0..train_rows) as u32)
                .collect();
            let idx_t = Tensor::from_vec(idx.clone(), idx.len(), &Device::Cpu)?;
            let x = x_all.index_select(&idx_t, 0)?;
            let y: Vec<f32> = idx.iter().map(|&i| scaled[i as usize]).collect();
            let y = Tensor::from_vec(y, (idx.len(), 1), &Device::Cpu)?;
            let pred = forward(&x, &shape.weights(&vf.params, true)?)?;
            let loss = pred.sub(&y)?.sqr()?.mean_all()?;
            let grads = gradients(&loss.backward()?, &vf.params)?;
            adam.step_vars(vf.params.vars(), &grads)?;
            progress(round + 1, step + 1);
        }
        let pred = vf.predict(&data.observations)?;
        let (train, held) = (train_rows, &targets[train_rows..]);
        vf.fit
            .train_mse
            .push(mse(&pred[..train], &targets[..train]));
        let held_mse = mse(&pred[train..], held);
        let mean = held.iter().sum::<f64>() / held.len().max(1) as f64;
        let var = mse(&vec![mean; held.len()], held);
        vf.fit.holdout_mse.push(held_mse);
        vf.fit
            .holdout_r2
            .push((!held.is_empty() && var > 0.0).then(|| 1.0 - held_mse / var));
    }
    Ok(vf)
}
