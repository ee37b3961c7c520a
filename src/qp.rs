//! Euclidean projection onto a polyhedron, `min ½‖x − x̄‖²` subject to `G x ≤ b`: the QP of
//! SafeDiffuser's invariance filters (Maze2D and locomotion), solved either exactly by the closed
//! form of SafeDiffuser's code (KKT case analysis, at most two constraints) or by clarabel's
//! interior-point method (any number of constraints), with active-set polishing of clarabel's
//! answer. Where the reference point already satisfies every constraint it is the optimum, and
//! both solvers return it without further work.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use serde::{Deserialize, Serialize};

/// Clarabel's duality-gap and feasibility tolerance for the projection QPs (its default is
/// 1e-8; 1e-13 proved beyond reach on degenerate instances).
pub const CLARABEL_TOLERANCE: f64 = 1e-10;
/// How the per-waypoint QP is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QpSolver {
    /// The original's exact closed form (at most two constraints).
    ClosedForm,
    /// Clarabel's interior-point method (any number of constraints).
    Clarabel,
}

/// `min ½‖x − x̄‖²` subject to `G x ≤ b`: the Euclidean projection of `x̄` onto a polyhedron.
#[derive(Debug, Clone, PartialEq)]
pub struct ProjectionQp {
    /// The point projected, `x̄`.
    pub reference: Vec<f64>,
    /// The constraint rows `g_i` of `G`.
    pub rows: Vec<Vec<f64>>,
    /// The bounds `b_i`.
    pub bounds: Vec<f64>,
}

/// A QP solution.
#[derive(Debug, Clone, PartialEq)]
pub struct QpSolution {
    /// The minimiser.
    pub x: Vec<f64>,
    /// Whether some constraint is active at the solution (a non-zero multiplier).
    pub active: bool,
    /// The solver accepted a solution of reduced accuracy.
    pub reduced_accuracy: bool,
    /// The numerical solver ran (false when the reference point was already feasible).
    pub solver_called: bool,
}

/// Why a QP has no usable solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpFailure {
    /// The constraints cannot all hold (for instance a zero gradient at a set's centre with a
    /// violated barrier: SafeDiffuser's "local trap").
    #[error("the QP is infeasible: {0}")]
    Infeasible(String),
    /// The solver stopped without a solution.
    #[error("the QP solver stopped with status {0}")]
    Solver(String),
    /// The problem is outside what the solver handles.
    #[error("{0}")]
    Unsupported(String),
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl ProjectionQp {
    /// The slacks `b_i − g_i·x̄` at the reference point (negative where it violates).
    pub fn reference_slacks(&self) -> Vec<f64> {
        self.rows
            .iter()
            .zip(&self.bounds)
            .map(|(g, b)| b - dot(g, &self.reference))
            .collect()
    }

    fn unchanged(&self) -> QpSolution {
        QpSolution {
            x: self.reference.clone(),
            active: false,
            reduced_accuracy: false,
            solver_called: false,
        }
    }

    fn step(&self, multipliers: &[f64]) -> QpSolution {
        let mut x = self.reference.clone();
        for (g, &l) in self.rows.iter().zip(multipliers) {
            for (xi, gi) in x.iter_mut().zip(g) {
                *xi += l * gi;
            }
        }
        QpSolution {
            x,
            active: multipliers.iter().any(|&l| l != 0.0),
            reduced_accuracy: false,
            solver_called: true,
        }
    }

    /// Solves with the selected solver, returning the reference point untouched when it is
    /// feasible.
    ///
    /// # Errors
    /// See [`ProjectionQp::solve_closed_form`] and [`ProjectionQp::solve_clarabel`].
    pub fn solve(&self, solver: QpSolver) -> Result<QpSolution, QpFailure> {
        if self.reference_slacks().iter().all(|&q| q >= 0.0) {
            return Ok(self.unchanged());
        }
        match solver {
            QpSolver::ClosedForm => self.solve_closed_form(),
            QpSolver::Clarabel => self.solve_clarabel(),
        }
    }

    /// The original code's closed form: with `q_i` the reference slacks, `G_ij = g_i·g_j`,
    /// `w_i = min(q_i, 0)`: if `G₁₂w₂ < G₂₂q₁`, only constraint 2 may be active
    /// (`λ = (0, w₂/G₂₂)`); else if `G₁₂w₁ < G₁₁q₂`, only constraint 1 (`λ = (w₁/G₁₁, 0)`); else both,
    /// `λ₁ = min(G₂₂q₁ − G₁₂q₂, 0)/det`, `λ₂ = min(G₁₁q₂ − G₁₂q₁, 0)/det`; then `x = x̄ + Σλ_i g_i`.
    /// One constraint is the first branch with `G₁₂ = 0`. A constraint with a zero row is
    /// dropped when it holds.
    ///
    /// # Errors
    /// [`QpFailure::Unsupported`] for more than two constraints; [`QpFailure::Infeasible`] for a
    /// violated constraint with a zero row, or two parallel active constraints that cannot both
    /// hold.
    pub fn solve_closed_form(&self) -> Result<QpSolution, QpFailure> {
        let q = self.reference_slacks();
        // Rows that are identically zero: the constraint is 0 ≤ b_i.
        let mut live = Vec::new();
        for (i, g) in self.rows.iter().enumerate() {
            if g.iter().all(|&v| v == 0.0) {
                if self.bounds[i] < 0.0 {
                    return Err(QpFailure::Infeasible(format!(
                        "constraint {i} has a zero gradient and bound {}",
                        self.bounds[i]
                    )));
                }
            } else {
                live.push(i);
            }
        }
        let mut lambda = vec![0.0; self.rows.len()];
        match live.as_slice() {
            [] => {}
            &[i] => {
                lambda[i] = q[i].min(0.0) / dot(&self.rows[i], &self.rows[i]);
            }
            &[i, j] => {
                let (g1, g2) = (&self.rows[i], &self.rows[j]);
                let (q1, q2) = (q[i], q[j]);
                let g11 = dot(g1, g1);
                let g12 = dot(g1, g2);
                let g22 = dot(g2, g2);
                let (w1, w2) = (q1.min(0.0), q2.min(0.0));
                if g12 * w2 < g22 * q1 {
                    lambda[j] = w2 / g22;
                } else if g12 * w1 < g11 * q2 {
                    lambda[i] = w1 / g11;
                } else {
                    let det = g11 * g22 - g12 * g12;
                    if det <= 1e-14 * g11 * g22 {
                        return Err(QpFailure::Infeasible(format!(
                            "constraints {i} and {j} are parallel and both active"
                        )));
                    }
                    lambda[i] = (g22 * q1 - g12 * q2).min(0.0) / det;
                    lambda[j] = (g11 * q2 - g12 * q1).min(0.0) / det;
                }
            }
            _ => {
                return Err(QpFailure::Unsupported(format!(
                    "the closed form handles at most two constraints, this QP has {}; use the \
                     clarabel solver",
                    live.len()
                )));
            }
        }
        Ok(self.step(&lambda))
    }

    /// Active-set polishing of an approximate solution `x` (an interior-point answer, as in
    /// OSQP's solution polishing): the constraints within `1e-6·(1 + |b_i|)` of equality at `x`
    /// are taken as active, the exact projection of `x̄` onto their intersection is computed,
    /// and it is returned when it meets the KKT conditions (non-negative multipliers, every
    /// constraint held up to rounding); `None` otherwise, or for more than two active
    /// constraints. Where it succeeds it is the optimum to rounding, whatever the solver's
    /// stopping tolerance.
    pub fn polish(&self, x: &[f64]) -> Option<Vec<f64>> {
        let active: Vec<usize> = (0..self.rows.len())
            .filter(|&i| {
                self.bounds[i] - dot(&self.rows[i], x) <= 1e-6 * (1.0 + self.bounds[i].abs())
            })
            .collect();
        let excess = |i: usize| dot(&self.rows[i], &self.reference) - self.bounds[i];
        let lambda: Vec<f64> = match active.as_slice() {
            [] => Vec::new(),
            &[i] => vec![excess(i) / dot(&self.rows[i], &self.rows[i])],
            &[i, j] => {
                let (g1, g2) = (&self.rows[i], &self.rows[j]);
                let (g11, g12, g22) = (dot(g1, g1), dot(g1, g2), dot(g2, g2));
                let det = g11 * g22 - g12 * g12;
                if det <= 1e-12 * g11 * g22 {
                    return None;
                }
                let (r1, r2) = (excess(i), excess(j));
                vec![(g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det]
            }
            _ => return None,
        };
        if lambda.iter().any(|&l| l < 0.0) {
            return None;
        }
        let mut out = self.reference.clone();
        for (&i, &l) in active.iter().zip(&lambda) {
            for (o, g) in out.iter_mut().zip(&self.rows[i]) {
                *o -= l * g;
            }
        }
        let held = (0..self.rows.len()).all(|i| {
            let scale = 1.0
                + self.bounds[i].abs()
                + dot(&self.rows[i], &self.rows[i]).sqrt() * dot(&out, &out).sqrt();
            dot(&self.rows[i], &out) - self.bounds[i] <= 1e-12 * scale
        });
        held.then_some(out)
    }

    /// Clarabel: `min ½xᵀIx − x̄ᵀx` s.t. `Gx + s = b`, `s ≥ 0` (rows scaled to unit norm), at
    /// duality-gap and feasibility tolerance [`CLARABEL_TOLERANCE`]. With `P = I` the objective
    /// is 1-strongly convex, so a solution at gap ε lies within √(2ε·(1 + |f*|)) of the optimum.
    ///
    /// Where clarabel cannot reach that tolerance (it stalls with `InsufficientProgress`, or
    /// stops `AlmostSolved`, on nearly antiparallel constraints and on instances without strict
    /// complementarity), the QP is solved once more at clarabel's default tolerance 1e-8 and the
    /// answer is flagged [`QpSolution::reduced_accuracy`]; the filters count such answers.
    ///
    /// # Errors
    /// [`QpFailure::Infeasible`] when clarabel certifies infeasibility, [`QpFailure::Solver`] for
    /// any other status but `Solved` and `AlmostSolved` at the default tolerance.
    pub fn solve_clarabel(&self) -> Result<QpSolution, QpFailure> {
        match self.clarabel_at(CLARABEL_TOLERANCE)? {
            (sol, SolverStatus::Solved) => Ok(sol),
            _ => {
                let (mut sol, status) = self.clarabel_at(1e-8)?;
                match status {
                    SolverStatus::Solved | SolverStatus::AlmostSolved => {
                        sol.reduced_accuracy = true;
                        Ok(sol)
                    }
                    other => Err(QpFailure::Solver(format!(
                        "clarabel stopped with {other:?} at tolerance {CLARABEL_TOLERANCE:e} and \
                         again at 1e-8"
                    ))),
                }
            }
        }
    }

    /// One clarabel solve at tolerance `tol`: the solution and clarabel's status when it is
    /// `Solved`, `AlmostSolved` or `InsufficientProgress` (a stall, whose iterate is returned for
    /// the caller to refine).
    fn clarabel_at(&self, tol: f64) -> Result<(QpSolution, SolverStatus), QpFailure> {
        let n = self.reference.len();
        let m = self.rows.len();
        let p = CscMatrix::identity(n);
        let q: Vec<f64> = self.reference.iter().map(|v| -v).collect();
        // Each row and its bound scaled to a unit row: the same feasible set, far better
        // conditioned (barrier gradients far from a set reach 1e3).
        let scales: Vec<f64> = self
            .rows
            .iter()
            .map(|g| {
                let norm = dot(g, g).sqrt();
                if norm > 0.0 { 1.0 / norm } else { 1.0 }
            })
            .collect();
        let bounds: Vec<f64> = self
            .bounds
            .iter()
            .zip(&scales)
            .map(|(b, s)| b * s)
            .collect();
        let mut colptr = vec![0usize];
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        for c in 0..n {
            for (r, g) in self.rows.iter().enumerate() {
                if g[c] != 0.0 {
                    rowval.push(r);
                    nzval.push(g[c] * scales[r]);
                }
            }
            colptr.push(rowval.len());
        }
        let a = CscMatrix::new(m, n, colptr, rowval, nzval);
        let cones = [SupportedConeT::NonnegativeConeT(m)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(tol)
            .tol_gap_rel(tol)
            .tol_feas(tol)
            .max_iter(100)
            .build()
            .map_err(|e| QpFailure::Solver(format!("settings: {e:?}")))?;
        let mut solver = DefaultSolver::new(&p, &q, &a, &bounds, &cones, settings)
            .map_err(|e| QpFailure::Solver(format!("setup: {e}")))?;
        solver.solve();
        let s = &solver.solution;
        let reduced_accuracy = match s.status {
            SolverStatus::Solved => false,
            SolverStatus::AlmostSolved | SolverStatus::InsufficientProgress => true,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                return Err(QpFailure::Infeasible(format!(
                    "clarabel certified infeasibility ({:?})",
                    s.status
                )));
            }
            other => return Err(QpFailure::Solver(format!("{other:?}"))),
        };
        let scale = 1.0 + bounds.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        Ok((
            QpSolution {
                x: s.x.clone(),
                active: s.z.iter().any(|&z| z > 1e-7 * scale),
                reduced_accuracy,
                solver_called: true,
            },
            s.status,
        ))
    }
}
