//! Diffuser's `GaussianNormalizer` for locomotion trajectories: `x ↦ (x − mean)/std` per
//! dimension, fitted separately on every observation and every action row of a dataset (Diffuser
//! fits it on the unpadded rows of the whole buffer; `numpy.std` is the population standard
//! deviation, so is this one). Nothing is clamped.
//!
//! A trajectory row is `[a | s]`, actions first, as in Diffuser.

use serde::{Deserialize, Serialize};

use crate::dataset::LocomotionDataset;

/// Per-dimension mean and standard deviation of observations and actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GaussianNormalizer {
    /// Mean of each observation component.
    pub obs_mean: Vec<f64>,
    /// Population standard deviation of each observation component (1 for a constant one).
    pub obs_std: Vec<f64>,
    /// Mean of each action component.
    pub act_mean: Vec<f64>,
    /// Population standard deviation of each action component (1 for a constant one).
    pub act_std: Vec<f64>,
}

/// Mean and population standard deviation of each column of row-major `flat` with `width`
/// columns, accumulated in `f64` in two passes; a constant (or empty) column gets std 1.
fn moments(flat: &[f32], width: usize) -> (Vec<f64>, Vec<f64>) {
    let rows = flat.len() / width.max(1);
    let mut mean = vec![0f64; width];
    for row in flat.chunks_exact(width) {
        for (m, &v) in mean.iter_mut().zip(row) {
            *m += f64::from(v);
        }
    }
    let n = rows.max(1) as f64;
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0f64; width];
    for row in flat.chunks_exact(width) {
        for ((s, &v), m) in var.iter_mut().zip(row).zip(&mean) {
            let d = f64::from(v) - m;
            *s += d * d;
        }
    }
    let std = var
        .into_iter()
        .map(|s| {
            let sd = (s / n).sqrt();
            if sd > 0.0 && sd.is_finite() { sd } else { 1.0 }
        })
        .collect();
    (mean, std)
}

impl GaussianNormalizer {
    /// Fits the moments of every observation and action row of `data`.
    pub fn fit(data: &LocomotionDataset) -> Self {
        let (obs_mean, obs_std) = moments(&data.observations, data.obs_dim);
        let (act_mean, act_std) = moments(&data.actions, data.act_dim);
        Self {
            obs_mean,
            obs_std,
            act_mean,
            act_std,
        }
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_mean.len()
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.act_mean.len()
    }

    /// Width of a trajectory row, `act_dim + obs_dim`.
    pub fn transition_dim(&self) -> usize {
        self.act_dim() + self.obs_dim()
    }

    /// `(s − mean)/std` per component. `s` must have [`GaussianNormalizer::obs_dim`] values.
    pub fn normalize_obs(&self, s: &[f64]) -> Vec<f64> {
        debug_assert_eq!(s.len(), self.obs_dim());
        s.iter()
            .zip(self.obs_mean.iter().zip(&self.obs_std))
            .map(|(&x, (m, sd))| (x - m) / sd)
            .collect()
    }

    /// The inverse of [`GaussianNormalizer::normalize_obs`].
    pub fn unnormalize_obs(&self, z: &[f64]) -> Vec<f64> {
        z.iter()
            .zip(self.obs_mean.iter().zip(&self.obs_std))
            .map(|(&x, (m, sd))| x * sd + m)
            .collect()
    }

    /// `(a − mean)/std` per component.
    pub fn normalize_action(&self, a: &[f64]) -> Vec<f64> {
        a.iter()
            .zip(self.act_mean.iter().zip(&self.act_std))
            .map(|(&x, (m, sd))| (x - m) / sd)
            .collect()
    }

    /// The inverse of [`GaussianNormalizer::normalize_action`].
    pub fn unnormalize_action(&self, z: &[f64]) -> Vec<f64> {
        z.iter()
            .zip(self.act_mean.iter().zip(&self.act_std))
            .map(|(&x, (m, sd))| x * sd + m)
            .collect()
    }

    /// The normalised trajectory row `[a | s]` of dataset row `i`, in `f32`.
    pub fn row(&self, data: &LocomotionDataset, i: usize) -> Vec<f32> {
        let obs: Vec<f64> = data.observation(i).iter().map(|&v| f64::from(v)).collect();
        let mut row = self.action_row(data, i);
        row.extend(self.normalize_obs(&obs).into_iter().map(|v| v as f32));
        row
    }

    /// The normalised action of dataset row `i`, in `f32` (the first columns of [`Self::row`]).
    pub fn action_row(&self, data: &LocomotionDataset, i: usize) -> Vec<f32> {
        let a = data.act_dim;
        let act: Vec<f64> = data.actions[i * a..(i + 1) * a]
            .iter()
            .map(|&v| f64::from(v))
            .collect();
        self.normalize_action(&act)
            .into_iter()
            .map(|v| v as f32)
            .collect()
    }

    /// The normalised row of a padding step past an episode's end (Diffuser pads with zero
    /// observations and actions): `−mean/std` per component.
    pub fn padding_row(&self) -> Vec<f32> {
        let zeros_a = vec![0.0; self.act_dim()];
        let zeros_o = vec![0.0; self.obs_dim()];
        self.normalize_action(&zeros_a)
            .into_iter()
            .chain(self.normalize_obs(&zeros_o))
            .map(|v| v as f32)
            .collect()
    }

    /// Checks that the normaliser fits a dataset of widths `(obs_dim, act_dim)`.
    ///
    /// # Errors
    /// A message naming both widths.
    pub fn check_widths(&self, obs_dim: usize, act_dim: usize) -> Result<(), String> {
        if self.obs_dim() != obs_dim || self.act_dim() != act_dim {
            return Err(format!(
                "the normaliser has {} observation and {} action components, the data {obs_dim} \
                 and {act_dim}",
                self.obs_dim(),
                self.act_dim()
            ));
        }
        Ok(())
    }
}
