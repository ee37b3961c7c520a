//! The locomotion baselines' roof operations (locomotion specification §6): Truncated,
//! Classifier Guidance and SafeDiffuser RoS, as SafeDiffuser's locomotion code runs them, at
//! every reverse step after the guided proposal and before inpainting.
//!
//! Everything is in the denoiser's Gaussian-normalised units. With `A` the action width and `nq`
//! the width of `qpos`, the torso height is column `A` of an `[a | s]` row (`z_n`) and its
//! velocity column `A + nq` (`vz_n`); the roof is `h_n = (h_r − μ_z)/σ_z`. `x_in` is the step's
//! input before guidance and `x_p` the guided proposal (so the guide's move is part of the
//! increment `ū = z_n(x_p) − z_n(x_in)`, as in SafeDiffuser's `p_sample_loop`).
//!
//! - **Truncated** (SafeDiffuser `Shield`, `Shield_hopper`): every `z_n(x_p) > h_n` becomes `h_n`.
//! - **Classifier Guidance** (`GD`, `GD_hopper`): with `b = h_n − z − 0.1·vz_n(x_in)`, where `z` is
//!   the proposal's height on Walker2d and the input's on Hopper, a waypoint with `b < 0` gets
//!   `z_n(x_p) = z_n(x_in) − 0.05` and `vz_n(x_p) = vz_n(x_in) − 0.5`: a fixed push, no gradient.
//! - **RoS, S-spec** (`invariance_cf`, `invariance_hopper_cf`): `min ½(u − ū)²` subject to
//!   `u ≤ k·(h_n − z_n(x_in))` (class-K gain `k` = 1, no robust margin) and
//!   `u ≥ −10 − z_n(x_in)`; the height becomes `z_n(x_in) + u*`. With `k = 1` this is
//!   `min(z_n(x_p), h_n)`, the Truncated result (specification finding 4).
//! - **RoS, C-spec** (`invariance_cpx_cf`): decision `(u_z, u_vz)`, `min ½‖u − ū‖²` subject to
//!   `u_z + 0.1·u_vz ≤ h_n − z_n − 0.1·vz_n` on `x_in` and the inactive lower bound
//!   `u_z + 0.1·u_vz ≥ −(z_n + 0.1·vz_n + 10)`: the projection onto a half-plane, which moves both
//!   columns. This is where SafeDiffuser and Truncated differ.
//!
//! The RoS QPs are the project's [`ProjectionQp`], solved in closed form or by clarabel (its
//! answer polished onto the active set it identifies, [`ProjectionQp::polish`], so that the two
//! agree to rounding); a QP is posed only where the increment violates a constraint (elsewhere
//! `ū` is the optimum). A height the QP puts at the roof is written as the largest `f32` not
//! above it (rounding toward feasibility). The
//! operations read and write two columns of a flat copy of the step tensor, never a tensor
//! operation per waypoint. Waypoints an operation leaves alone keep the proposal's bits.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::{GaussianNormalizer, TaskDims};
use crate::diffusion::{DiffusionError, StepHook, StepView};
use crate::diffusion::{SafetyFilter, SafetyStats};
use crate::qp::{ProjectionQp, QpSolver};

/// The weight of the vertical velocity in SafeDiffuser's complex ("C") roof spec
/// `z + 0.1·vz ≤ h`, and in Classifier Guidance's test.
pub const VELOCITY_WEIGHT: f64 = 0.1;
/// Classifier Guidance's push on the normalised height.
pub const CG_HEIGHT_PUSH: f64 = 0.05;
/// Classifier Guidance's push on the normalised vertical velocity.
pub const CG_VELOCITY_PUSH: f64 = 0.5;
/// RoS's lower bound on the new normalised height (`u ≥ −10 − z`), inactive in practice.
pub const ROS_FLOOR: f64 = -10.0;

/// Where the torso height and its velocity sit in a normalised `[a | s]` row, and the roof in the
/// same units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoofColumns {
    /// Width of a row, `A + O`.
    pub width: usize,
    /// Column of the normalised torso height, `A`.
    pub z: usize,
    /// Column of the normalised vertical velocity, `A + nq`.
    pub vz: usize,
    /// The roof `h_n = (h_r − μ_z)/σ_z`.
    pub h_n: f64,
    /// The largest `f32` height whose unnormalised value (the normaliser's own arithmetic) is not
    /// above the roof: what Truncated writes, so that a truncated plan never reads as above the
    /// roof by a rounding.
    pub h_n32: f32,
}

impl RoofColumns {
    /// The columns of `task` under normaliser `norm`, for roof height `roof` (metres).
    ///
    /// # Errors
    /// [`DiffusionError::Config`] when the normaliser is not the task's, or the roof is not
    /// finite.
    pub fn new(
        task: &TaskDims,
        norm: &GaussianNormalizer,
        roof: f64,
    ) -> Result<Self, DiffusionError> {
        norm.check_widths(task.obs_dim, task.act_dim)
            .map_err(|e| DiffusionError::Config(format!("{}: {e}", task.env)))?;
        if !roof.is_finite() {
            return Err(DiffusionError::Config(format!(
                "the roof height must be a finite number of metres, got {roof}"
            )));
        }
        let (mu, sd) = (norm.obs_mean[0], norm.obs_std[0]);
        let h_n = (roof - mu) / sd;
        let up = |h: f32| f64::from(h) * sd + mu;
        let mut h32 = h_n as f32;
        while up(h32) > roof {
            h32 = adjacent_f32(h32, false);
        }
        while up(adjacent_f32(h32, true)) <= roof {
            h32 = adjacent_f32(h32, true);
        }
        Ok(Self {
            width: task.transition_dim(),
            z: task.act_dim,
            vz: task.act_dim + task.nq,
            h_n,
            h_n32: h32,
        })
    }
}

/// The finite `f32` next to `x` upwards or downwards (`f32::next_up` / `next_down`, newer than
/// the crate's minimum Rust version).
fn adjacent_f32(x: f32, upwards: bool) -> f32 {
    if x == 0.0 {
        let tiny = f32::from_bits(1);
        return if upwards { tiny } else { -tiny };
    }
    let bits = x.to_bits();
    // Away from zero the magnitude's bits grow by one, towards zero they shrink by one.
    f32::from_bits(if (x > 0.0) == upwards {
        bits + 1
    } else {
        bits - 1
    })
}

/// Which height Classifier Guidance tests (SafeDiffuser's per-task code).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CgHeight {
    /// The proposal's height (Walker2d's `GD`); the velocity is still the input's.
    Proposal,
    /// The input's height (Hopper's `GD_hopper`).
    Input,
}

impl CgHeight {
    /// SafeDiffuser's choice for a task: the proposal on Walker2d, the input on Hopper.
    pub fn of(task: &TaskDims) -> Self {
        if task.env == "Walker2d-v4" {
            Self::Proposal
        } else {
            Self::Input
        }
    }
}

/// SafeDiffuser's roof specification.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RoofSpec {
    /// `z ≤ h` (the default "S" spec).
    Simple,
    /// `z + 0.1·vz ≤ h` (the "C" spec).
    Complex,
}

/// One of the baselines' roof operations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum RoofOp {
    /// Truncated: clamp the proposal's height at the roof.
    Truncated,
    /// Classifier Guidance: a fixed push down where the test fails.
    ClassifierGuidance {
        /// Which height the test reads.
        height: CgHeight,
    },
    /// SafeDiffuser's robust-safe invariance filter.
    SafeDiffuser {
        /// The S or C spec.
        spec: RoofSpec,
        /// Closed form or clarabel.
        solver: QpSolver,
        /// The class-K gain `k` of the barrier condition `u ≤ k·b` (SafeDiffuser: 1).
        gain: f64,
    },
}

impl RoofOp {
    /// SafeDiffuser RoS with the reference's gain 1.
    pub fn safediffuser(spec: RoofSpec, solver: QpSolver) -> Self {
        Self::SafeDiffuser {
            spec,
            solver,
            gain: 1.0,
        }
    }

    /// The method name of a planner using this operation, as in result files.
    pub fn method_name(&self) -> &'static str {
        match self {
            Self::Truncated => "truncated",
            Self::ClassifierGuidance { .. } => "cg",
            Self::SafeDiffuser {
                spec: RoofSpec::Simple,
                ..
            } => "safediffuser",
            Self::SafeDiffuser {
                spec: RoofSpec::Complex,
                ..
            } => "safediffuser-c",
        }
    }

    /// SafeDiffuser's QP for one waypoint with input `(z, vz)` and proposal `(z_p, vz_p)` (normalised),
    /// over the increment `u` of the height (S-spec) or of height and velocity (C-spec); `None`
    /// where the proposal's increment satisfies every constraint (it is then the optimum), and
    /// for the other operations.
    pub fn waypoint_qp(
        &self,
        cols: &RoofColumns,
        input: [f64; 2],
        proposal: [f64; 2],
    ) -> Option<ProjectionQp> {
        let Self::SafeDiffuser { spec, gain, .. } = *self else {
            return None;
        };
        let ([z, vz], [z_p, vz_p]) = (input, proposal);
        let qp = match spec {
            RoofSpec::Simple => ProjectionQp {
                reference: vec![z_p - z],
                rows: vec![vec![1.0], vec![-1.0]],
                bounds: vec![gain * (cols.h_n - z), z - ROS_FLOOR],
            },
            RoofSpec::Complex => {
                let c = z + VELOCITY_WEIGHT * vz;
                ProjectionQp {
                    reference: vec![z_p - z, vz_p - vz],
                    rows: vec![vec![1.0, VELOCITY_WEIGHT], vec![-1.0, -VELOCITY_WEIGHT]],
                    bounds: vec![gain * (cols.h_n - c), c - ROS_FLOOR],
                }
            }
        };
        if qp.reference_slacks().iter().all(|&q| q >= 0.0) {
            None
        } else {
            Some(qp)
        }
    }

    /// Applies the operation to one step: `x_in` and `proposal` are flat `[a | s]` rows of
    /// width `cols.width`; `proposal` is changed in place. Returns whether anything changed.
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] for slices that are not whole rows of equal length;
    /// [`DiffusionError::Hook`] for a QP without a solution, naming the waypoint.
    pub fn apply(
        &self,
        cols: &RoofColumns,
        x_in: &[f32],
        proposal: &mut [f32],
        stats: &mut SafetyStats,
    ) -> Result<bool, DiffusionError> {
        let w = cols.width;
        if x_in.len() != proposal.len() || proposal.len() % w != 0 || cols.vz >= w {
            return Err(DiffusionError::Shape(format!(
                "roof operation on {} and {} values with rows of {w} (velocity column {})",
                x_in.len(),
                proposal.len(),
                cols.vz
            )));
        }
        let rows = proposal.len() / w;
        stats.steps += 1;
        stats.checked += rows as u64;
        let h = cols.h_n;
        let mut changed = false;
        for r in 0..rows {
            let (iz, iv) = (r * w + cols.z, r * w + cols.vz);
            let (z_in, vz_in) = (f64::from(x_in[iz]), f64::from(x_in[iv]));
            let (z_p, vz_p) = (f64::from(proposal[iz]), f64::from(proposal[iv]));
            let modified = match *self {
                Self::Truncated => {
                    if proposal[iz] > cols.h_n32 {
                        proposal[iz] = cols.h_n32;
                        true
                    } else {
                        false
                    }
                }
                Self::ClassifierGuidance { height } => {
                    let z = match height {
                        CgHeight::Proposal => z_p,
                        CgHeight::Input => z_in,
                    };
                    if h - z - VELOCITY_WEIGHT * vz_in < 0.0 {
                        proposal[iz] = (z_in - CG_HEIGHT_PUSH) as f32;
                        proposal[iv] = (vz_in - CG_VELOCITY_PUSH) as f32;
                        true
                    } else {
                        false
                    }
                }
                Self::SafeDiffuser { spec, solver, .. } => {
                    stats.qps += 1;
                    match self.waypoint_qp(cols, [z_in, vz_in], [z_p, vz_p]) {
                        None => false,
                        Some(qp) => {
                            let sol = qp.solve(solver).map_err(|e| {
                                DiffusionError::Hook(format!(
                                    "SafeDiffuser's roof QP at waypoint {r}: {e}"
                                ))
                            })?;
                            stats.solver_calls += u64::from(sol.solver_called);
                            stats.active += u64::from(sol.active);
                            stats.reduced_accuracy += u64::from(sol.reduced_accuracy);
                            // Clarabel's interior-point answer, polished onto its active set.
                            let x = match solver {
                                QpSolver::Clarabel => qp.polish(&sol.x).unwrap_or(sol.x),
                                QpSolver::ClosedForm => sol.x,
                            };
                            let z_new = z_in + x[0];
                            proposal[iz] = z_new as f32;
                            // Rounding toward feasibility: a height the QP put at or below the
                            // roof is never written above it by the cast to f32.
                            if z_new <= h && proposal[iz] > cols.h_n32 {
                                proposal[iz] = cols.h_n32;
                            }
                            if spec == RoofSpec::Complex {
                                proposal[iv] = (vz_in + x[1]) as f32;
                            }
                            true
                        }
                    }
                }
            };
            if modified {
                stats.modified += 1;
                changed = true;
            }
        }
        Ok(changed)
    }
}

/// Every method of the locomotion benchmark, in Table 2's order (`loco eval --methods all`).
pub const LOCO_METHODS: [&str; 7] = [
    "diffuser",
    "truncated",
    "cg",
    "safediffuser",
    "safediffuser-c",
    "shd",
    "g2sd",
];

/// The roof operation of a Diffuser-family method on `task` (`None` for Diffuser itself and for
/// the methods that are not of the family): the inverse of [`RoofOp::method_name`].
pub fn roof_op(method: &str, task: &TaskDims, solver: QpSolver) -> Option<RoofOp> {
    match method {
        "truncated" => Some(RoofOp::Truncated),
        "cg" => Some(RoofOp::ClassifierGuidance {
            height: CgHeight::of(task),
        }),
        "safediffuser" => Some(RoofOp::safediffuser(RoofSpec::Simple, solver)),
        "safediffuser-c" => Some(RoofOp::safediffuser(RoofSpec::Complex, solver)),
        _ => None,
    }
}

/// A [`RoofOp`] as a sampler hook, with its counts.
#[derive(Debug, Clone)]
pub struct RoofFilter {
    op: RoofOp,
    cols: RoofColumns,
    stats: SafetyStats,
}

impl RoofFilter {
    /// The hook of `op` on rows laid out as `cols`.
    pub fn new(op: RoofOp, cols: RoofColumns) -> Self {
        Self {
            op,
            cols,
            stats: SafetyStats::default(),
        }
    }
}

impl StepHook for RoofFilter {
    fn on_step(&mut self, view: &StepView<'_>) -> Result<Option<Tensor>, DiffusionError> {
        let dims = view.proposal.dims3()?;
        let x_in: Vec<f32> = view.x_in.flatten_all()?.to_vec1()?;
        let mut p: Vec<f32> = view.proposal.flatten_all()?.to_vec1()?;
        if self.op.apply(&self.cols, &x_in, &mut p, &mut self.stats)? {
            Ok(Some(Tensor::from_vec(p, dims, view.proposal.device())?))
        } else {
            Ok(None)
        }
    }
}

impl SafetyFilter for RoofFilter {
    fn stats(&self) -> SafetyStats {
        self.stats
    }

    fn reset(&mut self) {
        self.stats = SafetyStats::default();
    }
}
