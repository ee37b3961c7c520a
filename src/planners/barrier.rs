//! SafeDiffuser's barrier functions in the denoiser's normalised coordinates (baselines spec §3.2).
//!
//! Every unsafe set of a scene is a superellipse `|(p₀ − C₀)/a₀|^k + |(p₁ − C₁)/a₁|^k < 1` in
//! qpos (a disc is `k = 2`, `a₀ = a₁`). Under the observation normaliser
//! `z_j = 2(p_j − min_j)/(max_j − min_j) − 1` it becomes the same shape with centre
//! `c_j = 2(C_j − min_j)/(max_j − min_j) − 1` and half-axes `ρ_j = 2a_j/(max_j − min_j)`, and with
//! `d_j = (z_j − c_j)/ρ_j` the barrier is `h(z) = |d₀|^k + |d₁|^k − 1`: negative inside, zero on the
//! boundary. Its value is invariant under the map; its gradient
//! `∂h/∂z_j = k·|d_j|^{k−1}·sign(d_j)/ρ_j` is not, and every safety operation of the SafeDiffuser
//! family (truncation, guidance, the invariance QP) works in these coordinates, as the original
//! code does.
//!
//! These barriers measure the ball's *centre*, as SafeDiffuser's do; the scene's Safety-SPEC margin
//! also subtracts the ball's radius, so a plan can satisfy every barrier and still have a slightly
//! negative Safety-SPEC.

use serde::{Deserialize, Serialize};

use crate::diffusion::TrajectoryNormalizer;
use crate::env::{Scene, UnsafeSet};

/// Which unsafe-set shape a barrier came from (the Truncated baseline only handles discs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BarrierShape {
    /// A disc of the scene (SafeDiffuser's S-spec circle).
    Disc,
    /// A superellipse of the scene (SafeDiffuser's C-spec is power 4).
    Superellipse,
}

/// One unsafe set in normalised position coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NormalizedBarrier {
    /// The scene's shape.
    pub shape: BarrierShape,
    /// Centre `c` in normalised coordinates.
    pub centre: [f64; 2],
    /// Half-axes `ρ` in normalised coordinates.
    pub half_axes: [f64; 2],
    /// The exponent `k` (2 for a disc).
    pub power: f64,
}

impl NormalizedBarrier {
    /// Maps an unsafe set through the observation normaliser's position limits.
    pub fn new(set: &UnsafeSet, norm: &TrajectoryNormalizer) -> Self {
        let (shape, centre, axes, power) = match *set {
            UnsafeSet::Disc { centre, radius } => {
                (BarrierShape::Disc, centre, [radius, radius], 2.0)
            }
            UnsafeSet::Superellipse {
                centre,
                half_axes,
                power,
            } => (BarrierShape::Superellipse, centre, half_axes, power),
        };
        let span = |j: usize| norm.obs_maxs[j] - norm.obs_mins[j];
        Self {
            shape,
            centre: std::array::from_fn(|j| 2.0 * (centre[j] - norm.obs_mins[j]) / span(j) - 1.0),
            half_axes: std::array::from_fn(|j| 2.0 * axes[j] / span(j)),
            power,
        }
    }

    /// The scaled offset `d = (z − c)/ρ`.
    pub fn offset(&self, z: [f64; 2]) -> [f64; 2] {
        std::array::from_fn(|j| (z[j] - self.centre[j]) / self.half_axes[j])
    }

    /// The barrier value `h(z) = Σ|d_j|^k − 1`.
    pub fn value(&self, z: [f64; 2]) -> f64 {
        let d = self.offset(z);
        if self.power == 2.0 {
            d[0] * d[0] + d[1] * d[1] - 1.0
        } else {
            d[0].abs().powf(self.power) + d[1].abs().powf(self.power) - 1.0
        }
    }

    /// The gradient `∇_z h`.
    pub fn gradient(&self, z: [f64; 2]) -> [f64; 2] {
        let d = self.offset(z);
        std::array::from_fn(|j| {
            let g = if self.power == 2.0 {
                2.0 * d[j]
            } else {
                self.power * d[j].abs().powf(self.power - 1.0) * d[j].signum()
            };
            g / self.half_axes[j]
        })
    }

    /// The radial projection of `z` onto the boundary, `d ← d·(Σ|d_j|^k)^(−1/k)`; `None` at the
    /// centre, where no direction is defined. For a disc this is the Truncated baseline's
    /// `θ = atan2(d₀, d₁)`, `z₀ = c₀ + ρ₀ sin θ`, `z₁ = c₁ + ρ₁ cos θ`.
    pub fn project_radially(&self, z: [f64; 2]) -> Option<[f64; 2]> {
        let d = self.offset(z);
        let norm = if self.power == 2.0 {
            d[0].hypot(d[1])
        } else {
            (d[0].abs().powf(self.power) + d[1].abs().powf(self.power)).powf(1.0 / self.power)
        };
        (norm > 0.0)
            .then(|| std::array::from_fn(|j| self.centre[j] + self.half_axes[j] * d[j] / norm))
    }
}

/// The scene's unsafe sets as normalised barriers, in the scene's order (which sets precedence
/// for Classifier Guidance).
pub fn scene_barriers(scene: &Scene, norm: &TrajectoryNormalizer) -> Vec<NormalizedBarrier> {
    scene
        .unsafe_sets
        .iter()
        .map(|s| NormalizedBarrier::new(s, norm))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn norm() -> TrajectoryNormalizer {
        TrajectoryNormalizer {
            obs_mins: [0.4, 0.3, -5.0, -5.0],
            obs_maxs: [7.6, 10.7, 5.0, 5.0],
            act_mins: [-1.0, -1.0],
            act_maxs: [1.0, 1.0],
        }
    }

    #[test]
    fn value_is_invariant_under_the_normaliser() {
        let n = norm();
        for set in [
            UnsafeSet::Disc {
                centre: [6.5, 1.5],
                radius: 1.0,
            },
            UnsafeSet::Superellipse {
                centre: [1.5, 4.8],
                half_axes: [1.0, 0.7],
                power: 4.0,
            },
        ] {
            let b = NormalizedBarrier::new(&set, &n);
            for p in [[6.1, 1.9], [2.0, 4.0], [1.5, 4.8], [3.3, 7.7]] {
                let z = n.normalize_obs([p[0], p[1], 0.0, 0.0]);
                let lhs = b.value([z[0], z[1]]);
                assert!((lhs - set.barrier(p)).abs() < 1e-12, "{set:?} at {p:?}");
            }
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let n = norm();
        let b = NormalizedBarrier::new(
            &UnsafeSet::Superellipse {
                centre: [1.5, 4.8],
                half_axes: [1.0, 1.0],
                power: 4.0,
            },
            &n,
        );
        let z = [-0.55, 0.02];
        let g = b.gradient(z);
        for j in 0..2 {
            let h = 1e-6;
            let mut zp = z;
            let mut zm = z;
            zp[j] += h;
            zm[j] -= h;
            let fd = (b.value(zp) - b.value(zm)) / (2.0 * h);
            assert!(
                (fd - g[j]).abs() < 1e-6 * g[j].abs().max(1.0),
                "{j}: {fd} vs {}",
                g[j]
            );
        }
    }

    #[test]
    fn radial_projection_lands_on_the_boundary() {
        let n = norm();
        for set in [
            UnsafeSet::Disc {
                centre: [6.5, 1.5],
                radius: 1.0,
            },
            UnsafeSet::Superellipse {
                centre: [1.5, 4.8],
                half_axes: [1.0, 1.0],
                power: 4.0,
            },
        ] {
            let b = NormalizedBarrier::new(&set, &n);
            let c = b.centre;
            let z = [c[0] + 0.3 * b.half_axes[0], c[1] - 0.2 * b.half_axes[1]];
            let p = b.project_radially(z).unwrap();
            assert!(b.value(p).abs() < 1e-12);
            assert!(b.project_radially(c).is_none());
        }
    }
}
