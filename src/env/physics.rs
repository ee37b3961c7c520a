//! Maze2D physics without MuJoCo: a ball of radius 0.1 on two slide joints, driven by two motors,
//! colliding with wall boxes through MuJoCo's soft-contact model.
//!
//! One step from `(q, v)` with action `u` (every quantity 2-D, in qpos):
//! 1. `u ← clip(u, −1, 1)`, `v ← clip(v, −5, 5)`;
//! 2. contacts are detected at the pre-step `q` (sphere against each wall box, within the margin);
//! 3. the smooth force is `f = g·u − b·v` (gear 100, joint damping 1);
//! 4. the contact normal forces `λ ≥ 0` solve a small linear complementarity problem built from
//!    MuJoCo's soft-constraint quantities (impedance, reference acceleration, regulariser);
//! 5. `v' = v + h·(f + Σ λᵢnᵢ)/(m + h·b)`, MuJoCo's Euler step with implicit joint damping;
//! 6. `q' = q + h·v'`.
//!
//! The contact constants default to those of MuJoCo 2.x, the engine behind the D4RL data:
//! diagonal approximation `D = 2/(3m)` and contact margin 0.002. MuJoCo 3.0–3.4 uses `D = 1/m`, and
//! 3.5 onwards also sums geom margins (0.004); both are available as [`ContactModel`] presets. The
//! implementation is validated step by step against traces recorded from MuJoCo 2.3.7.

use serde::{Deserialize, Serialize};

use super::layout::{Cell, Layout, WALL_HALF_SIZE};

/// Time step (s).
pub const DT: f64 = 0.01;
/// Ball mass, `4/3·π·0.1³·1000` as MuJoCo computes it (kg).
pub const MASS: f64 = 4.188790204786391;
/// Joint damping on both slide joints.
pub const DAMPING: f64 = 1.0;
/// Actuator gear: joint force = 100·u.
pub const GEAR: f64 = 100.0;
/// Radius of the ball.
pub const BALL_RADIUS: f64 = 0.1;
/// Velocity clip applied before every step.
pub const MAX_SPEED: f64 = 5.0;
/// MuJoCo's default `solimp` width (0.001), used in the impedance.
const IMP_WIDTH: f64 = 0.001;
/// MuJoCo's default `solimp` lower and upper impedance.
const IMP_MIN: f64 = 0.9;
const IMP_MAX: f64 = 0.95;
/// `solref` time constant 0.02, damping ratio 1: stiffness and damping of the reference.
const REF_K: f64 = 1.0 / (IMP_MAX * IMP_MAX * 0.02 * 0.02);
const REF_B: f64 = 2.0 / (IMP_MAX * 0.02);
/// Contacts beyond this many at one step are not expected (the ball touches at most three boxes).
pub const MAX_CONTACTS: usize = 6;

/// The engine-dependent contact parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactModel {
    /// The diagonal approximation `D` used in the constraint regulariser `R = (1 − imp)/imp · D`.
    pub diag_approx: f64,
    /// Contact margin μ: a contact exists when the surface gap is at most μ.
    pub margin: f64,
}

impl ContactModel {
    /// MuJoCo ≤ 2.x (the D4RL data and the reference traces): `D = 2/(3m)`, μ = 0.002.
    pub const MUJOCO_2: ContactModel = ContactModel {
        diag_approx: 2.0 / (3.0 * MASS),
        margin: 0.002,
    };
    /// MuJoCo 3.0–3.4: `D = 1/m`, μ = 0.002.
    pub const MUJOCO_3_0: ContactModel = ContactModel {
        diag_approx: 1.0 / MASS,
        margin: 0.002,
    };
    /// MuJoCo ≥ 3.5: `D = 1/m`, μ = 0.004 (geom margins summed).
    pub const MUJOCO_3_5: ContactModel = ContactModel {
        diag_approx: 1.0 / MASS,
        margin: 0.004,
    };

    /// The model named `mujoco2`, `mujoco3.0` or `mujoco3.5`.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "mujoco2" => Some(Self::MUJOCO_2),
            "mujoco3.0" => Some(Self::MUJOCO_3_0),
            "mujoco3.5" => Some(Self::MUJOCO_3_5),
            _ => None,
        }
    }
}

impl Default for ContactModel {
    fn default() -> Self {
        Self::MUJOCO_2
    }
}

/// Position and velocity in qpos.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct State {
    /// `(qpos_x, qpos_y)`.
    pub pos: [f64; 2],
    /// `(qvel_x, qvel_y)`.
    pub vel: [f64; 2],
}

impl State {
    /// A state from position and velocity.
    pub const fn new(pos: [f64; 2], vel: [f64; 2]) -> Self {
        Self { pos, vel }
    }

    /// Whether all four components are finite.
    pub fn is_finite(&self) -> bool {
        self.pos.iter().chain(&self.vel).all(|x| x.is_finite())
    }

    /// The D4RL observation `(x, y, vx, vy)`.
    pub fn to_array(self) -> [f64; 4] {
        [self.pos[0], self.pos[1], self.vel[0], self.vel[1]]
    }

    /// The inverse of [`State::to_array`].
    pub fn from_array(a: [f64; 4]) -> Self {
        Self::new([a[0], a[1]], [a[2], a[3]])
    }
}

/// The result of one physics step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// State after the step.
    pub state: State,
    /// Number of ball–wall contacts detected at the pre-step position (gap within the margin).
    pub contacts: usize,
    /// How many of those carried a positive normal force.
    pub active_contacts: usize,
}

/// One detected contact: the normal (from the box to the ball) and the surface gap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Unit normal pointing from the box to the ball.
    pub normal: [f64; 2],
    /// Distance between the ball's surface and the box (negative when penetrating).
    pub dist: f64,
}

/// The physics of one layout: wall boxes indexed by cell, and the contact model.
#[derive(Debug, Clone)]
pub struct Physics {
    rows: usize,
    cols: usize,
    /// Row-major per cell: whether the cell is free, and the centres of the wall boxes in its
    /// 3 × 3 neighbourhood (the only boxes a ball centred in that cell can touch).
    free: Vec<bool>,
    neighbours: Vec<Vec<[f64; 2]>>,
    model: ContactModel,
    /// A ball whose centre is at least this far inside a free cell's square touches nothing.
    clear: f64,
}

impl Physics {
    /// The physics of a layout with the MuJoCo 2.x contact model.
    pub fn new(layout: &Layout) -> Self {
        Self::with_model(layout, ContactModel::default())
    }

    /// The physics of a layout with a chosen contact model.
    pub fn with_model(layout: &Layout, model: ContactModel) -> Self {
        let (rows, cols) = (layout.rows(), layout.cols());
        let mut free = Vec::with_capacity(rows * cols);
        let mut neighbours = Vec::with_capacity(rows * cols);
        for r in 0..rows as i64 {
            for c in 0..cols as i64 {
                free.push(!layout.is_wall(r, c));
                let near = layout
                    .walls()
                    .iter()
                    .filter(|w| {
                        (w.cell.0 as i64 - r).abs() <= 1 && (w.cell.1 as i64 - c).abs() <= 1
                    })
                    .map(|w| w.centre)
                    .collect();
                neighbours.push(near);
            }
        }
        // Slightly wider than radius + margin so that rounding never hides a contact.
        let clear = BALL_RADIUS + model.margin + 1e-9;
        Self {
            rows,
            cols,
            free,
            neighbours,
            model,
            clear,
        }
    }

    /// The contact model in use.
    pub fn model(&self) -> ContactModel {
        self.model
    }

    /// Contacts between the ball at `pos` and the wall boxes near it, in row-major box order.
    /// Positions outside the grid have no contacts (the maze border is all walls, so a physical
    /// trajectory never gets there).
    pub fn contacts(&self, pos: [f64; 2], out: &mut [Contact; MAX_CONTACTS]) -> usize {
        let (fr, fc) = (pos[0] + 0.7, pos[1] + 0.7);
        let (r, c) = (fr.floor(), fc.floor());
        if !(r >= 0.0 && c >= 0.0 && r < self.rows as f64 && c < self.cols as f64) {
            return 0;
        }
        let idx = r as usize * self.cols + c as usize;
        let (ur, uc) = (fr - r, fc - c);
        let lo = self.clear;
        let hi = 1.0 - self.clear;
        if self.free[idx] && ur > lo && ur < hi && uc > lo && uc < hi {
            return 0;
        }
        let mut n = 0;
        for centre in &self.neighbours[idx] {
            if let Some(contact) = self.sphere_box(pos, *centre) {
                if n < MAX_CONTACTS {
                    out[n] = contact;
                    n += 1;
                }
            }
        }
        n
    }

    /// MuJoCo's sphere–box test for one box.
    fn sphere_box(&self, pos: [f64; 2], centre: [f64; 2]) -> Option<Contact> {
        let d = [pos[0] - centre[0], pos[1] - centre[1]];
        let p = [
            d[0].clamp(-WALL_HALF_SIZE, WALL_HALF_SIZE),
            d[1].clamp(-WALL_HALF_SIZE, WALL_HALF_SIZE),
        ];
        let delta = [p[0] - d[0], p[1] - d[1]];
        let rho = delta[0].hypot(delta[1]);
        if rho == 0.0 {
            // Centre inside the box: push out through the nearest face. This needs a penetration
            // deeper than the radius and does not occur in physical trajectories.
            let depth = [WALL_HALF_SIZE - d[0].abs(), WALL_HALF_SIZE - d[1].abs()];
            let axis = usize::from(depth[1] < depth[0]);
            let mut normal = [0.0; 2];
            normal[axis] = if d[axis] >= 0.0 { 1.0 } else { -1.0 };
            return Some(Contact {
                normal,
                dist: -depth[axis] - BALL_RADIUS,
            });
        }
        let dist = rho - BALL_RADIUS;
        (dist <= self.model.margin).then(|| Contact {
            normal: [-delta[0] / rho, -delta[1] / rho],
            dist,
        })
    }

    /// One environment step. Action and velocity are clipped first, as D4RL's `MazeEnv` does.
    pub fn step(&self, state: State, action: [f64; 2]) -> Step {
        let u = [action[0].clamp(-1.0, 1.0), action[1].clamp(-1.0, 1.0)];
        let v = [
            state.vel[0].clamp(-MAX_SPEED, MAX_SPEED),
            state.vel[1].clamp(-MAX_SPEED, MAX_SPEED),
        ];
        let mut force = [GEAR * u[0] - DAMPING * v[0], GEAR * u[1] - DAMPING * v[1]];
        let mut contacts = [Contact {
            normal: [0.0; 2],
            dist: 0.0,
        }; MAX_CONTACTS];
        let n = self.contacts(state.pos, &mut contacts);
        let mut active = 0;
        if n > 0 {
            let lambda = self.contact_forces(&contacts[..n], v, force);
            for (c, l) in contacts[..n].iter().zip(&lambda) {
                force[0] += l * c.normal[0];
                force[1] += l * c.normal[1];
                active += usize::from(*l > 0.0);
            }
        }
        let scale = DT / (MASS + DT * DAMPING);
        let vel = [v[0] + scale * force[0], v[1] + scale * force[1]];
        let pos = [state.pos[0] + DT * vel[0], state.pos[1] + DT * vel[1]];
        Step {
            state: State { pos, vel },
            contacts: n,
            active_contacts: active,
        }
    }

    /// The contact normal forces: the unique solution of the LCP
    /// `λ ≥ 0, w = (A + R)λ + (J a₀ − a_ref) ≥ 0, λᵀw = 0` with `A = J M⁻¹ Jᵀ`, `a₀ = f/m`.
    /// `A + R` is positive definite, so enumerating active sets finds it; the set with the smallest
    /// complementarity violation is taken, which is robust to rounding at degenerate points.
    fn contact_forces(&self, contacts: &[Contact], v: [f64; 2], force: [f64; 2]) -> Vec<f64> {
        let n = contacts.len();
        let mut a = vec![0.0; n * n];
        let mut b = vec![0.0; n];
        for (i, ci) in contacts.iter().enumerate() {
            let r = ci.dist - self.model.margin;
            let imp = impedance(r);
            let jv = ci.normal[0] * v[0] + ci.normal[1] * v[1];
            let aref = -REF_B * jv - REF_K * imp * r;
            let ja0 = (ci.normal[0] * force[0] + ci.normal[1] * force[1]) / MASS;
            b[i] = ja0 - aref;
            for (j, cj) in contacts.iter().enumerate() {
                a[i * n + j] = (ci.normal[0] * cj.normal[0] + ci.normal[1] * cj.normal[1]) / MASS;
            }
            a[i * n + i] += (1.0 - imp) / imp * self.model.diag_approx;
        }
        solve_lcp(&a, &b)
    }
}

/// MuJoCo's impedance for the default `solimp = (0.9, 0.95, 0.001, 0.5, 2)`.
fn impedance(r: f64) -> f64 {
    let x = r.abs() / IMP_WIDTH;
    if x >= 1.0 {
        IMP_MAX
    } else if x == 0.0 {
        IMP_MIN
    } else if x <= 0.5 {
        IMP_MIN + (IMP_MAX - IMP_MIN) * (2.0 * x * x)
    } else {
        IMP_MIN + (IMP_MAX - IMP_MIN) * (1.0 - 2.0 * (1.0 - x) * (1.0 - x))
    }
}

/// Solves the LCP `λ ≥ 0, w = Mλ + q ≥ 0, λᵀw = 0` for a small positive-definite `M` (row-major)
/// by enumerating active sets.
pub fn solve_lcp(m: &[f64], q: &[f64]) -> Vec<f64> {
    let n = q.len();
    let mut best = vec![0.0; n];
    let mut best_violation = f64::INFINITY;
    for mask in 0u32..(1 << n) {
        let active: Vec<usize> = (0..n).filter(|i| mask & (1 << i) != 0).collect();
        let k = active.len();
        let mut sub = vec![0.0; k * k];
        let mut rhs = vec![0.0; k];
        for (ii, &i) in active.iter().enumerate() {
            rhs[ii] = -q[i];
            for (jj, &j) in active.iter().enumerate() {
                sub[ii * k + jj] = m[i * n + j];
            }
        }
        let Some(sol) = solve_dense(&mut sub, &mut rhs) else {
            continue;
        };
        let mut lambda = vec![0.0; n];
        for (ii, &i) in active.iter().enumerate() {
            lambda[i] = sol[ii];
        }
        let mut violation: f64 = 0.0;
        for i in 0..n {
            let w: f64 = q[i] + (0..n).map(|j| m[i * n + j] * lambda[j]).sum::<f64>();
            let negative_part = if mask & (1 << i) != 0 { -lambda[i] } else { -w };
            violation = violation.max(negative_part);
        }
        if violation < best_violation {
            best_violation = violation;
            best = lambda;
            if violation <= 0.0 {
                break;
            }
        }
    }
    best.iter().map(|l| l.max(0.0)).collect()
}

/// Solves the row-major `n × n` system `a·x = b` by Gaussian elimination with partial pivoting
/// (`a` and `b` are overwritten); `None` if singular. Shared by the Maze2D contact solver and the
/// locomotion shooting step.
pub(crate) fn solve_dense(a: &mut [f64], b: &mut [f64]) -> Option<Vec<f64>> {
    let n = b.len();
    for col in 0..n {
        let pivot =
            (col..n).max_by(|&i, &j| a[i * n + col].abs().total_cmp(&a[j * n + col].abs()))?;
        if a[pivot * n + col] == 0.0 {
            return None;
        }
        if pivot != col {
            for k in 0..n {
                a.swap(col * n + k, pivot * n + k);
            }
            b.swap(col, pivot);
        }
        for row in col + 1..n {
            let f = a[row * n + col] / a[col * n + col];
            for k in col..n {
                a[row * n + k] -= f * a[col * n + k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for row in (0..n).rev() {
        let s: f64 = (row + 1..n).map(|k| a[row * n + k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row * n + row];
    }
    Some(x)
}

/// Whether a free cell of `layout` contains `pos` with the ball clear of every wall: a valid
/// place to start an episode.
pub fn is_free_position(layout: &Layout, pos: [f64; 2]) -> bool {
    matches!(layout.cell_at(pos), Some((r, c)) if layout.cell(r, c) != Cell::Wall)
        && layout.wall_distance(pos) > BALL_RADIUS
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::layout::LayoutName;

    #[test]
    fn free_space_is_a_damped_double_integrator() {
        let physics = Physics::new(&Layout::named(LayoutName::Large));
        let s = physics.step(State::new([1.0, 1.0], [0.0, 0.0]), [1.0, 0.5]);
        // Constants from the spec: α = m/(m+h), β = g·h/(m+h); tolerance is a few ulps.
        let beta = 0.23816384035097887;
        assert!((s.state.vel[0] - beta).abs() < 1e-15);
        assert!((s.state.vel[1] - 0.5 * beta).abs() < 1e-15);
        assert_eq!(s.contacts, 0);
    }

    #[test]
    fn lcp_matches_hand_solution() {
        // M = [[2, 1], [1, 2]], q = [-1, 1]: λ = (0.5, 0), w = (0, 1.5).
        let l = solve_lcp(&[2.0, 1.0, 1.0, 2.0], &[-1.0, 1.0]);
        assert!((l[0] - 0.5).abs() < 1e-15 && l[1] == 0.0, "{l:?}");
    }

    #[test]
    fn impedance_is_continuous_at_its_knots() {
        let eps = 1e-12;
        assert!((impedance(0.0005 - eps) - impedance(0.0005 + eps)).abs() < 1e-9);
        assert!((impedance(0.001 - eps) - IMP_MAX).abs() < 1e-9);
        assert!((impedance(1e-300) - IMP_MIN).abs() < 1e-12);
    }
}
