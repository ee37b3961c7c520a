//! Per-dimension limits normaliser: `x ↦ 2(x − min)/(max − min) − 1`.

use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;

/// Minimum and maximum of each state dimension over a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LimitsNormalizer {
    /// Per-dimension minimum.
    pub mins: [f64; 4],
    /// Per-dimension maximum.
    pub maxs: [f64; 4],
}

impl LimitsNormalizer {
    /// Fits the limits of the dataset's observations. A constant dimension gets a unit range so
    /// that normalising never divides by zero.
    pub fn fit(data: &Dataset) -> Self {
        let mut mins = [f64::INFINITY; 4];
        let mut maxs = [f64::NEG_INFINITY; 4];
        for o in data.observations.chunks_exact(4) {
            for k in 0..4 {
                mins[k] = mins[k].min(f64::from(o[k]));
                maxs[k] = maxs[k].max(f64::from(o[k]));
            }
        }
        for (hi, &lo) in maxs.iter_mut().zip(&mins) {
            // Also catches NaN or infinite limits (an empty dataset): they compare as not greater.
            if (*hi).partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
                *hi = lo + 1.0;
            }
        }
        Self { mins, maxs }
    }

    /// Maps a state into `[−1, 1]⁴` (for states inside the limits).
    pub fn normalize(&self, s: [f64; 4]) -> [f64; 4] {
        std::array::from_fn(|k| 2.0 * (s[k] - self.mins[k]) / (self.maxs[k] - self.mins[k]) - 1.0)
    }

    /// The inverse of [`LimitsNormalizer::normalize`].
    pub fn unnormalize(&self, z: [f64; 4]) -> [f64; 4] {
        std::array::from_fn(|k| (z[k] + 1.0) / 2.0 * (self.maxs[k] - self.mins[k]) + self.mins[k])
    }
}
