//! SafeDiffuser's invariance filters (baselines spec §3.3–3.4): at every denoising step, each
//! waypoint's position increment is replaced by the solution of a small QP that keeps the
//! linearised, robust barrier condition of every unsafe set.
//!
//! With `z` the waypoint's normalised position in the step **input** `x_t`, `ū` the sampler's
//! increment `z(x_{t−1}) − z(x_t)`, and per set `i` the robust barrier `h̃_i = h_i(z) − 0.01`:
//!
//! - **RoS** (robust-safe, the default): `min ½‖u − ū‖²` subject to `∇h_i(z)·u + h̃_i ≥ 0`;
//! - **ReS** (relaxed-safe): decision `(u, r)`, `min ½‖u − ū‖² + ½‖r‖²` subject to
//!   `∇h_i(z)·u + h̃_i − w(t)·r_i ≥ 0`, with `w(t) = 100` for `t ≥ 10` and 0 after, so the
//!   constraints are nearly free early and hard for the last ten steps.
//!
//! The new position is `z + u*`; the other columns are the sampler's. Both are QPs of the form
//! `min ½‖x − x̄‖²` s.t. `G x ≤ b` ([`ProjectionQp`]), solved either exactly by the closed form of
//! the original code (KKT case analysis, at most two constraints: [`QpSolver::ClosedForm`]) or by
//! clarabel's interior-point method, which takes any number of constraints
//! ([`QpSolver::Clarabel`]). Where the reference increment already satisfies every constraint it is
//! the optimum, and both solvers return it without further work. Clarabel's status is never
//! ignored: reduced accuracy is counted, infeasibility or an iteration limit aborts the plan with
//! the step and waypoint named.

use serde::{Deserialize, Serialize};

use super::barrier::NormalizedBarrier;
use super::safety::{SafetyFilter, SafetyStats, Waypoints};
use crate::diffusion::{DiffusionError, StepHook, StepView};
pub use crate::qp::{CLARABEL_TOLERANCE, ProjectionQp, QpFailure, QpSolution, QpSolver};

/// The robust term subtracted from every barrier ("robust term 09/25" of the original).
pub const ROBUST_MARGIN: f64 = 0.01;
/// ReS's relaxation weight while `t ≥ RELAX_UNTIL`.
pub const RELAX_WEIGHT: f64 = 100.0;
/// ReS relaxes the constraints for `t ≥ RELAX_UNTIL` and enforces them below.
pub const RELAX_UNTIL: usize = 10;

/// Which SafeDiffuser variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Invariance {
    /// RoS, the robust-safe diffuser (the original's default, `invariance_cf`).
    Robust,
    /// ReS, the relaxed-safe diffuser (`invariance_relax_cf`).
    Relaxed,
}

/// The waypoint QP of a SafeDiffuser variant at position `z` with reference increment `ū`, for
/// the given barriers and step `t`.
pub fn waypoint_qp(
    barriers: &[NormalizedBarrier],
    variant: Invariance,
    t: usize,
    z: [f64; 2],
    reference: [f64; 2],
) -> ProjectionQp {
    let m = barriers.len();
    let relax = match variant {
        Invariance::Robust => None,
        Invariance::Relaxed => Some(if t >= RELAX_UNTIL { RELAX_WEIGHT } else { 0.0 }),
    };
    let n = 2 + relax.map_or(0, |_| m);
    let mut x_ref = vec![0.0; n];
    x_ref[..2].copy_from_slice(&reference);
    let mut rows = Vec::with_capacity(m);
    let mut bounds = Vec::with_capacity(m);
    for (i, b) in barriers.iter().enumerate() {
        let grad = b.gradient(z);
        // ∇h·u + h̃ − w r ≥ 0  ⇔  (−∇h)·u + w r ≤ h̃.
        let mut row = vec![0.0; n];
        row[0] = -grad[0];
        row[1] = -grad[1];
        if let Some(w) = relax {
            row[2 + i] = w;
        }
        rows.push(row);
        bounds.push(b.value(z) - ROBUST_MARGIN);
    }
    ProjectionQp {
        reference: x_ref,
        rows,
        bounds,
    }
}

/// The SafeDiffuser safety operation (RoS or ReS) with a chosen QP solver.
#[derive(Debug, Clone)]
pub struct InvarianceFilter {
    barriers: Vec<NormalizedBarrier>,
    variant: Invariance,
    solver: QpSolver,
    action_dim: usize,
    stats: SafetyStats,
}

impl InvarianceFilter {
    /// The filter for `barriers`.
    ///
    /// # Errors
    /// [`QpFailure::Unsupported`] when the closed form is asked for more than two sets.
    pub fn new(
        barriers: &[NormalizedBarrier],
        variant: Invariance,
        solver: QpSolver,
        action_dim: usize,
    ) -> Result<Self, QpFailure> {
        if solver == QpSolver::ClosedForm && barriers.len() > 2 {
            return Err(QpFailure::Unsupported(format!(
                "SafeDiffuser's closed form handles at most two unsafe sets and the scene has {}; \
                 use the clarabel solver (method safediffuser-qp)",
                barriers.len()
            )));
        }
        Ok(Self {
            barriers: barriers.to_vec(),
            variant,
            solver,
            action_dim,
            stats: SafetyStats::default(),
        })
    }
}

impl StepHook for InvarianceFilter {
    fn on_step(
        &mut self,
        view: &StepView<'_>,
    ) -> Result<Option<candle_core::Tensor>, DiffusionError> {
        self.stats.steps += 1;
        if self.barriers.is_empty() {
            return Ok(None);
        }
        let input = Waypoints::read(view.x_t, self.action_dim)?;
        let mut out = Waypoints::read(view.proposal, self.action_dim)?;
        for k in 0..input.len() {
            self.stats.checked += 1;
            self.stats.qps += 1;
            let z = input.position(k);
            let p = out.position(k);
            let qp = waypoint_qp(
                &self.barriers,
                self.variant,
                view.t,
                z,
                [p[0] - z[0], p[1] - z[1]],
            );
            let sol = qp.solve(self.solver).map_err(|e| {
                DiffusionError::Hook(format!(
                    "SafeDiffuser QP at denoising step {}, waypoint {k} (normalised position \
                     {z:?}): {e}",
                    view.t
                ))
            })?;
            self.stats.solver_calls += u64::from(sol.solver_called);
            self.stats.reduced_accuracy += u64::from(sol.reduced_accuracy);
            if sol.solver_called {
                self.stats.active += u64::from(sol.active);
                out.set_position(k, [z[0] + sol.x[0], z[1] + sol.x[1]]);
                self.stats.modified += 1;
            }
        }
        out.into_replacement()
    }
}

impl SafetyFilter for InvarianceFilter {
    fn stats(&self) -> SafetyStats {
        self.stats
    }

    fn reset(&mut self) {
        self.stats = SafetyStats::default();
    }
}
