//! D4RL's waypoint planner: tabular Q-iteration on the maze grid, then a greedy rollout.
//!
//! Grid states are cells `(row, col)`, wall cells included. Five moves, in this order:
//! NOOP `(0, 0)`, UP `(0, −1)`, DOWN `(0, +1)`, LEFT `(−1, 0)`, RIGHT `(+1, 0)`; a move into a wall
//! or off the grid stays put. The reward is 1 in the target cell, 0 elsewhere; starting from
//! `Q = 0`, 50 sweeps of `Q(s, a) = r(s) + 0.99·max_a' Q(next(s, a), a')`. The rollout takes the
//! first maximising action (ties: NOOP < UP < DOWN < LEFT < RIGHT) for at most 100 steps, stopping
//! at the target; each visited cell becomes a waypoint. `gridify` rounds with ties to even, like
//! Python's `round`. Checked against D4RL's own plans for all 108 × 46 start/target pairs.

use super::EnvError;
use super::layout::Layout;

/// The five grid moves `(Δrow, Δcol)` in D4RL's order.
pub const MOVES: [(i64, i64); 5] = [(0, 0), (0, -1), (0, 1), (-1, 0), (1, 0)];
/// Q-iteration sweeps.
pub const ITERATIONS: usize = 50;
/// Discount.
pub const DISCOUNT: f64 = 0.99;
/// Longest rollout.
pub const MAX_PLAN: usize = 100;

/// A grid cell, signed so that rounding a position can be represented before validation.
pub type GridCell = (i64, i64);

/// D4RL's `gridify`: the nearest integer point, ties to even.
pub fn gridify(pos: [f64; 2]) -> GridCell {
    (
        pos[0].round_ties_even() as i64,
        pos[1].round_ties_even() as i64,
    )
}

/// Q-iteration planner for one layout, caching the Q table of every target it has seen.
#[derive(Debug, Clone)]
pub struct QIterationPlanner {
    rows: usize,
    cols: usize,
    /// `next[s][a]`: the cell index reached from `s` by move `a`.
    next: Vec<[usize; 5]>,
    tables: Vec<Option<Vec<[f64; 5]>>>,
}

impl QIterationPlanner {
    /// A planner for `layout`.
    pub fn new(layout: &Layout) -> Self {
        let (rows, cols) = (layout.rows(), layout.cols());
        let next = (0..rows * cols)
            .map(|s| {
                let (r, c) = ((s / cols) as i64, (s % cols) as i64);
                MOVES.map(|(dr, dc)| {
                    let (nr, nc) = (r + dr, c + dc);
                    if layout.is_wall(nr, nc) {
                        s
                    } else {
                        nr as usize * cols + nc as usize
                    }
                })
            })
            .collect();
        Self {
            rows,
            cols,
            next,
            tables: vec![None; rows * cols],
        }
    }

    fn index(&self, cell: GridCell) -> Result<usize, EnvError> {
        let (r, c) = cell;
        if r < 0 || c < 0 || r as usize >= self.rows || c as usize >= self.cols {
            return Err(EnvError::OutOfMaze(format!(
                "cell ({r}, {c}) is outside the {} × {} grid",
                self.rows, self.cols
            )));
        }
        Ok(r as usize * self.cols + c as usize)
    }

    fn ensure_table(&mut self, target: usize) {
        if self.tables[target].is_none() {
            let n = self.rows * self.cols;
            let mut q = vec![[0.0f64; 5]; n];
            let mut v = vec![0.0f64; n];
            for _ in 0..ITERATIONS {
                for (vs, qs) in v.iter_mut().zip(&q) {
                    *vs = qs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                }
                for (s, qs) in q.iter_mut().enumerate() {
                    let reward = if s == target { 1.0 } else { 0.0 };
                    for (a, qa) in qs.iter_mut().enumerate() {
                        *qa = reward + DISCOUNT * v[self.next[s][a]];
                    }
                }
            }
            self.tables[target] = Some(q);
        }
    }

    /// The jitter-free plan: the cells visited by the greedy rollout from `start` to `target`,
    /// excluding `start` and ending at `target` unless 100 steps run out first (from an isolated
    /// wall cell every Q value is 0 and the plan is 100 copies of the start).
    ///
    /// # Errors
    /// [`EnvError::OutOfMaze`] if either cell lies outside the grid.
    pub fn plan(&mut self, start: GridCell, target: GridCell) -> Result<Vec<GridCell>, EnvError> {
        let (mut s, t) = (self.index(start)?, self.index(target)?);
        self.ensure_table(t);
        let cols = self.cols;
        let next = &self.next;
        let q = self.tables[t].as_deref().expect("ensured above");
        let mut cells = Vec::new();
        for _ in 0..MAX_PLAN {
            let qs = &q[s];
            let mut best = 0;
            for a in 1..5 {
                if qs[a] > qs[best] {
                    best = a;
                }
            }
            s = next[s][best];
            cells.push(((s / cols) as i64, (s % cols) as i64));
            if s == t {
                break;
            }
        }
        Ok(cells)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::layout::LayoutName;

    #[test]
    fn gridify_rounds_ties_to_even() {
        assert_eq!(gridify([0.5, 1.5]), (0, 2));
        assert_eq!(gridify([2.5, 3.4999]), (2, 3));
    }

    #[test]
    fn plan_to_self_is_one_step() {
        let mut p = QIterationPlanner::new(&Layout::named(LayoutName::Large));
        assert_eq!(p.plan((1, 1), (1, 1)).unwrap(), vec![(1, 1)]);
        assert_eq!(p.plan((0, 0), (1, 1)).unwrap(), vec![(0, 0); 100]);
        assert!(p.plan((9, 0), (1, 1)).is_err());
    }
}
