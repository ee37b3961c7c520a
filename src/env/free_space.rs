//! Which episodes can be solved at all: the connected components of the ball's free space.
//!
//! A scene's unsafe sets can cut its maze apart. In `paper-transposed`, the disc at (1.5, 6.5)
//! leaves the corridor beside it (column 6, between the wall at y = 5.3 and the disc) narrower
//! than the ball, so cell (1, 6) is a pocket that no collision-free, safe path leaves. The
//! episode generator only checks each point's own clearance (`eval::CLEARANCE`), so an episode
//! may start in such a pocket and end outside it. No planner can succeed there without touching
//! a wall or the unsafe set, and the right answer is "no safe route".
//!
//! [`FreeSpace`] labels a grid of step `h` over the maze: a grid point is free when the ball
//! centred there touches neither a wall box (distance above the ball's radius) nor an unsafe set
//! (safety margin above 0), and free points are joined to their four neighbours. Two positions
//! are **connected** when their nearest free grid points share a label. This is independent of
//! every planner and of the latent graph: it uses only the scene's geometry. At step `h`, a
//! passage whose free width is below `h` may be missed, so "not connected" means: no path keeps
//! the ball more than about one grid step away from every wall and unsafe set.

use super::Scene;

/// Grid step of the feasibility labels in `eval` (world units): a tenth of the ball's radius.
pub const FEASIBILITY_STEP: f64 = 0.01;

/// The connected components of a scene's free space on a grid.
#[derive(Debug, Clone)]
pub struct FreeSpace {
    step: f64,
    origin: [f64; 2],
    rows: usize,
    cols: usize,
    /// Component of each grid point, row-major; 0 where the ball would touch something.
    label: Vec<u32>,
    components: usize,
}

impl FreeSpace {
    /// Labels `scene`'s free space on a grid of `step` (positive and finite; panics otherwise)
    /// covering the maze's extent.
    pub fn new(scene: &Scene, step: f64) -> Self {
        assert!(step.is_finite() && step > 0.0, "grid step {step}");
        let layout = scene.layout();
        let (lo, hi) = layout.extent();
        let rows = ((hi[0] - lo[0]) / step).floor() as usize + 1;
        let cols = ((hi[1] - lo[1]) / step).floor() as usize + 1;
        let mut free = vec![false; rows * cols];
        for i in 0..rows {
            for j in 0..cols {
                let p = [lo[0] + i as f64 * step, lo[1] + j as f64 * step];
                free[i * cols + j] =
                    layout.wall_distance(p) > scene.ball_radius && scene.margin(p) > 0.0;
            }
        }
        let mut label = vec![0u32; rows * cols];
        let mut components = 0usize;
        let mut stack = Vec::new();
        for seed in 0..rows * cols {
            if !free[seed] || label[seed] != 0 {
                continue;
            }
            components += 1;
            let k = components as u32;
            label[seed] = k;
            stack.push(seed);
            while let Some(c) = stack.pop() {
                let (i, j) = (c / cols, c % cols);
                let mut visit = |n: usize| {
                    if free[n] && label[n] == 0 {
                        label[n] = k;
                        stack.push(n);
                    }
                };
                if i > 0 {
                    visit(c - cols);
                }
                if i + 1 < rows {
                    visit(c + cols);
                }
                if j > 0 {
                    visit(c - 1);
                }
                if j + 1 < cols {
                    visit(c + 1);
                }
            }
        }
        Self {
            step,
            origin: lo,
            rows,
            cols,
            label,
            components,
        }
    }

    /// Number of connected components of the free space.
    pub fn components(&self) -> usize {
        self.components
    }

    /// Grid step.
    pub fn step(&self) -> f64 {
        self.step
    }

    /// The component of position `p`: that of the nearest free grid point within one step of
    /// the nearest grid point (`None` when there is none, e.g. inside a wall).
    pub fn component(&self, p: [f64; 2]) -> Option<u32> {
        let fi = (p[0] - self.origin[0]) / self.step;
        let fj = (p[1] - self.origin[1]) / self.step;
        if !(fi.is_finite() && fj.is_finite()) {
            return None;
        }
        let (ci, cj) = (fi.round() as i64, fj.round() as i64);
        let mut best: Option<(f64, u32)> = None;
        for di in -1..=1 {
            for dj in -1..=1 {
                let (i, j) = (ci + di, cj + dj);
                if i < 0 || j < 0 || i as usize >= self.rows || j as usize >= self.cols {
                    continue;
                }
                let k = self.label[i as usize * self.cols + j as usize];
                if k == 0 {
                    continue;
                }
                let d = (i as f64 - fi).hypot(j as f64 - fj);
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, k));
                }
            }
        }
        best.map(|(_, k)| k)
    }

    /// Whether a collision-free, safe path joins `a` and `b` (at the grid's resolution).
    pub fn connects(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        match (self.component(a), self.component(b)) {
            (Some(x), Some(y)) => x == y,
            _ => false,
        }
    }
}
