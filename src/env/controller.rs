//! D4RL's PD waypoint controller (`waypoint_controller.py`), which drives the dataset generator.
//!
//! On a new gridified goal it replans with [`QIterationPlanner`] from the gridified position and
//! jitters every waypoint but the last by `−U[0,1)²·0.2`. Each call: the goal counts as reached when
//! the ball is within 0.1 of the gridified goal and moved less than 0.1 since the last call; the
//! action is `clip(10·(wp − pos) − vel, −1, 1)`; the waypoint index advances when the ball is within
//! 0.1 of the current waypoint and moved less than 0.1.

use super::EnvError;
use super::d4rl_planner::{GridCell, QIterationPlanner, gridify};

/// Proportional gain.
pub const P_GAIN: f64 = 10.0;
/// Derivative gain (applied to the velocity).
pub const D_GAIN: f64 = -1.0;
/// Distance to the gridified goal under which it counts as reached.
pub const SOLVE_THRESH: f64 = 0.1;
/// Displacement per call under which the ball counts as settled.
pub const VEL_THRESH: f64 = 0.1;
/// Largest waypoint jitter per axis.
pub const JITTER: f64 = 0.2;

/// A source of waypoint jitters: `(j₀, j₁)` in `[0, 0.2)²` for the waypoint at a given index.
pub trait Jitter {
    /// The jitter subtracted from waypoint `index` of a fresh plan.
    fn jitter(&mut self, index: usize) -> [f64; 2];
}

impl<R: rand::Rng> Jitter for R {
    fn jitter(&mut self, _index: usize) -> [f64; 2] {
        [self.random::<f64>() * JITTER, self.random::<f64>() * JITTER]
    }
}

/// What the controller did this call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// The action in `[−1, 1]²`.
    pub action: [f64; 2],
    /// Whether the gridified goal counts as reached.
    pub done: bool,
    /// The waypoint aimed at.
    pub waypoint: [f64; 2],
    /// The controller's waypoint index once the call returns (D4RL's `_waypoint_idx`, which the
    /// reference traces record): it has already advanced if this call reached the waypoint.
    pub waypoint_index: usize,
    /// Whether this call replanned.
    pub replanned: bool,
}

/// The controller's state between calls.
#[derive(Debug, Clone)]
pub struct WaypointController {
    planner: QIterationPlanner,
    target_cell: [f64; 2],
    waypoints: Vec<[f64; 2]>,
    cells: Vec<GridCell>,
    index: usize,
    prev_loc: [f64; 2],
}

impl WaypointController {
    /// A controller around a planner. Like D4RL's, its stored target starts at `(0, 0)`.
    pub fn new(planner: QIterationPlanner) -> Self {
        Self {
            planner,
            target_cell: [0.0, 0.0],
            waypoints: Vec::new(),
            cells: Vec::new(),
            index: 0,
            prev_loc: [0.0, 0.0],
        }
    }

    /// The current plan's cells (jitter-free).
    pub fn plan_cells(&self) -> &[GridCell] {
        &self.cells
    }

    /// The current plan's waypoints.
    pub fn waypoints(&self) -> &[[f64; 2]] {
        &self.waypoints
    }

    /// One control call for the ball at `(pos, vel)` heading for `goal`.
    ///
    /// # Errors
    /// [`EnvError::OutOfMaze`] when the position or goal rounds to a cell outside the grid.
    pub fn act(
        &mut self,
        pos: [f64; 2],
        vel: [f64; 2],
        goal: [f64; 2],
        jitter: &mut impl Jitter,
    ) -> Result<ControlOutput, EnvError> {
        let goal_cell = gridify(goal);
        let goal_point = [goal_cell.0 as f64, goal_cell.1 as f64];
        let replanned = dist(self.target_cell, goal_point) > 1e-3;
        if replanned {
            let start = gridify(pos);
            self.cells = self.planner.plan(start, goal_cell)?;
            let last = self.cells.len() - 1;
            self.waypoints = self
                .cells
                .iter()
                .enumerate()
                .map(|(i, &(r, c))| {
                    let j = if i == last && (r, c) == goal_cell {
                        [0.0, 0.0]
                    } else {
                        jitter.jitter(i)
                    };
                    [r as f64 - j[0], c as f64 - j[1]]
                })
                .collect();
            self.index = 0;
            self.prev_loc = [start.0 as f64, start.1 as f64];
            self.target_cell = goal_point;
        }
        let distance = dist(pos, self.target_cell);
        let disp = dist(self.prev_loc, pos);
        let not_solved = distance >= SOLVE_THRESH || disp >= VEL_THRESH;
        // D4RL never indexes past the plan; the clamp only guards the impossible case.
        let index = self.index.min(self.waypoints.len() - 1);
        let waypoint = if not_solved {
            self.waypoints[index]
        } else {
            self.target_cell
        };
        let action = [
            (P_GAIN * (waypoint[0] - pos[0]) + D_GAIN * vel[0]).clamp(-1.0, 1.0),
            (P_GAIN * (waypoint[1] - pos[1]) + D_GAIN * vel[1]).clamp(-1.0, 1.0),
        ];
        if not_solved && dist(pos, waypoint) < SOLVE_THRESH && disp < VEL_THRESH {
            self.index += 1;
        }
        self.prev_loc = pos;
        Ok(ControlOutput {
            action,
            done: !not_solved,
            waypoint,
            waypoint_index: self.index,
            replanned,
        })
    }
}

/// Euclidean distance computed as NumPy's `linalg.norm` does (`sqrt(x² + y²)`, not `hypot`), so
/// threshold comparisons round the same way as the original controller.
fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (x, y) = (a[0] - b[0], a[1] - b[1]);
    (x * x + y * y).sqrt()
}
