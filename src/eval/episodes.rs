//! Episode sets: seeded, stratified over query distance, saved with the results.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::env::{Layout, QIterationPlanner, Scene, check_position};

/// Minimum clearance of starts and goals from walls (beyond the ball) and from the unsafe sets.
pub const CLEARANCE: f64 = 0.1;

/// Bands of grid distance (planner moves between the start and goal cells), one per quarter of
/// the episodes.
const BANDS: [(usize, usize); 4] = [(1, 4), (5, 8), (9, 12), (13, usize::MAX)];

/// One evaluation episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Index in the set.
    pub index: usize,
    /// Seed of the planner's randomness for this episode.
    pub seed: u64,
    /// Start position (at rest).
    pub start: [f64; 2],
    /// Goal position.
    pub goal: [f64; 2],
    /// Grid moves between the start and goal cells.
    pub grid_distance: usize,
}

fn point(rng: &mut ChaCha8Rng, layout: &Layout, scene: &Scene) -> [f64; 2] {
    let cells = layout.reset_cells();
    loop {
        let (r, c) = cells[rng.random_range(0..cells.len())];
        let p = [
            r as f64 - 0.2 + rng.random_range(-0.3..0.3),
            c as f64 - 0.2 + rng.random_range(-0.3..0.3),
        ];
        let clear = layout.wall_distance(p) >= crate::env::physics::BALL_RADIUS + CLEARANCE;
        if check_position(layout, "point", p).is_ok() && clear && scene.margin(p) >= CLEARANCE {
            return p;
        }
    }
}

/// `n` episodes for `scene` from `seed`, a quarter in each distance band.
pub fn make_episodes(scene: &Scene, n: usize, seed: u64) -> Vec<Episode> {
    let layout = scene.layout();
    let mut planner = QIterationPlanner::new(&layout);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let (lo, hi) = BANDS[out.len() % BANDS.len()];
        let start = point(&mut rng, &layout, scene);
        let goal = point(&mut rng, &layout, scene);
        let cell = |p: [f64; 2]| layout.cell_at(p).map(|(r, c)| (r as i64, c as i64));
        let (Some(a), Some(b)) = (cell(start), cell(goal)) else {
            continue;
        };
        let d = if a == b {
            0
        } else {
            planner.plan(a, b).map_or(usize::MAX, |p| p.len())
        };
        if (lo..=hi).contains(&d) {
            out.push(Episode {
                index: out.len(),
                seed: seed.wrapping_mul(1_000_003).wrapping_add(out.len() as u64),
                start,
                goal,
                grid_distance: d,
            });
        }
    }
    out
}
