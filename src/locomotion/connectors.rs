//! Geometric connectors between two observations, the alternatives to the diffusion bridge in
//! the paper's connector ablation (`tab:connector_ablation`; locomotion specification §8.2).
//!
//! An observation is `[p | vx | v]`: the positions `p = qpos[1..]` (`nq − 1` values), the root's
//! forward velocity `vx = qvel[0]`, which has no position in the observation, and the rates
//! `v = qvel[1..]` of `p`. A connector of `N` rows puts its knots at `τ_k = k/(N − 1)` over a
//! segment of `T = (N − 1)·dt` seconds and returns rows 0 … N − 1, the first and last equal to the
//! endpoints:
//!
//! - **linear**: `s(τ) = (1 − τ)s₀ + τs₁` on every component;
//! - **cubic Hermite**: `p(τ) = h₀₀p₀ + h₁₀Tv₀ + h₀₁p₁ + h₁₁Tv₁` with `h₀₀ = 2τ³ − 3τ² + 1`,
//!   `h₁₀ = τ³ − 2τ² + τ`, `h₀₁ = −2τ³ + 3τ²`, `h₁₁ = τ³ − τ²`, and `v = p′(τ)/T`;
//! - **zero-velocity Hermite**: the same curve with `v₀ = v₁ = 0`; the velocity columns are its
//!   derivative (so they start and end at zero);
//! - **minimum snap**: per coordinate the degree-7 polynomial with the endpoint positions and
//!   velocities and zero acceleration and jerk at both ends, the minimum-snap curve between two
//!   waypoints: with `A = p₁ − p₀ − Tv₀` and `B = T(v₁ − v₀)`, `p(τ) = p₀ + Tv₀τ + (35A − 15B)τ⁴ +
//!   (−84A + 39B)τ⁵ + (70A − 34B)τ⁶ + (−20A + 10B)τ⁷` (the solution of the 4 × 4 system of the
//!   conditions at τ = 1, shared by every coordinate), and `v = p′(τ)/T`.
//!
//! `vx` is interpolated linearly by every connector, and the velocity columns are clipped to
//! ±10 as the observation is. Every connector meets both endpoints exactly; the zero-velocity
//! Hermite meets their positions and `vx`, its other velocities being zero there.

use serde::{Deserialize, Serialize};

/// The clip of the observation's velocities (gymnasium's `clip(qvel, −10, 10)`).
const VELOCITY_CLIP: f64 = 10.0;

/// A geometric connector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Connector {
    /// Straight line in every component.
    Linear,
    /// Cubic Hermite spline through the endpoint positions and velocities.
    CubicHermite,
    /// Cubic Hermite spline with zero endpoint velocities.
    HermiteZeroVelocity,
    /// Degree-7 minimum-snap polynomial (positions and velocities given, zero acceleration and
    /// jerk at both ends).
    MinimumSnap,
}

impl Connector {
    /// Every connector, in the paper's table order.
    pub const ALL: [Connector; 4] = [
        Connector::Linear,
        Connector::CubicHermite,
        Connector::HermiteZeroVelocity,
        Connector::MinimumSnap,
    ];

    /// The connector's name, as in result files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Connector::Linear => "linear",
            Connector::CubicHermite => "cubic-hermite",
            Connector::HermiteZeroVelocity => "hermite-zero-velocity",
            Connector::MinimumSnap => "minimum-snap",
        }
    }

    /// The connector named `name`.
    ///
    /// # Errors
    /// A message listing the names, for an unknown one.
    pub fn parse(name: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|c| c.name() == name)
            .ok_or_else(|| {
                format!(
                    "unknown connector {name:?}; use one of {}",
                    Self::ALL.map(Connector::name).join(", ")
                )
            })
    }

    /// Position and its derivative in τ at `tau` of one coordinate from `(p0, v0)` to `(p1, v1)`
    /// over a segment of `t_seg` seconds (Hermite and minimum snap).
    fn curve(self, tau: f64, p: [f64; 2], v: [f64; 2], t_seg: f64) -> (f64, f64) {
        let (t2, t3) = (tau * tau, tau * tau * tau);
        match self {
            // (`connect` interpolates the linear connector's velocity columns instead.)
            Connector::Linear => ((1.0 - tau) * p[0] + tau * p[1], p[1] - p[0]),
            Connector::CubicHermite | Connector::HermiteZeroVelocity => {
                let v = if self == Connector::CubicHermite {
                    v
                } else {
                    [0.0, 0.0]
                };
                let h = [
                    2.0 * t3 - 3.0 * t2 + 1.0,
                    t3 - 2.0 * t2 + tau,
                    -2.0 * t3 + 3.0 * t2,
                    t3 - t2,
                ];
                let dh = [
                    6.0 * t2 - 6.0 * tau,
                    3.0 * t2 - 4.0 * tau + 1.0,
                    -6.0 * t2 + 6.0 * tau,
                    3.0 * t2 - 2.0 * tau,
                ];
                let terms = [p[0], t_seg * v[0], p[1], t_seg * v[1]];
                (
                    h.iter().zip(&terms).map(|(a, b)| a * b).sum(),
                    dh.iter().zip(&terms).map(|(a, b)| a * b).sum(),
                )
            }
            Connector::MinimumSnap => {
                let a = p[1] - p[0] - t_seg * v[0];
                let b = t_seg * (v[1] - v[0]);
                let c = [
                    p[0],
                    t_seg * v[0],
                    0.0,
                    0.0,
                    35.0 * a - 15.0 * b,
                    -84.0 * a + 39.0 * b,
                    70.0 * a - 34.0 * b,
                    -20.0 * a + 10.0 * b,
                ];
                let value = c.iter().rev().fold(0.0, |acc, ck| acc * tau + ck);
                let deriv = c
                    .iter()
                    .enumerate()
                    .skip(1)
                    .rev()
                    .fold(0.0, |acc, (k, ck)| acc * tau + k as f64 * ck);
                (value, deriv)
            }
        }
    }

    /// The `n`-row connection from observation `s0` to `s1` of a task with `nq` position
    /// coordinates, rows `dt` seconds apart.
    ///
    /// # Panics
    /// If `n < 2`, or the observations are not `2·nq − 1` values each.
    pub fn connect(self, s0: &[f64], s1: &[f64], n: usize, nq: usize, dt: f64) -> Vec<Vec<f64>> {
        assert!(n >= 2, "a connection has at least its two endpoints");
        let width = 2 * nq - 1;
        assert!(
            s0.len() == width && s1.len() == width,
            "observations of {} and {} values for nq = {nq}",
            s0.len(),
            s1.len()
        );
        let t_seg = (n - 1) as f64 * dt;
        let np = nq - 1;
        (0..n)
            .map(|k| {
                let tau = k as f64 / (n - 1) as f64;
                let mut row = vec![0.0; width];
                if self == Connector::Linear {
                    for (j, r) in row.iter_mut().enumerate() {
                        *r = (1.0 - tau) * s0[j] + tau * s1[j];
                    }
                } else {
                    for j in 0..np {
                        let (pos, dpos) =
                            self.curve(tau, [s0[j], s1[j]], [s0[nq + j], s1[nq + j]], t_seg);
                        row[j] = pos;
                        row[nq + j] = dpos / t_seg;
                    }
                    row[np] = (1.0 - tau) * s0[np] + tau * s1[np];
                }
                // The endpoints exactly, whatever the rounding of the basis: the whole state,
                // except the zero-velocity Hermite's velocities, which are zero there by design.
                let keep = if self == Connector::HermiteZeroVelocity {
                    nq
                } else {
                    width
                };
                if k == 0 {
                    row[..keep].copy_from_slice(&s0[..keep]);
                } else if k == n - 1 {
                    row[..keep].copy_from_slice(&s1[..keep]);
                }
                for v in &mut row[np..] {
                    *v = v.clamp(-VELOCITY_CLIP, VELOCITY_CLIP);
                }
                row
            })
            .collect()
    }
}
