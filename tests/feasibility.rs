//! Episode feasibility (`eval::FreeSpace`): the free space of the ball, labelled by connected
//! component, against an independent flood fill and against the geometry of the scenes.

use g2sd::env::Scene;
use g2sd::eval::{FEASIBILITY_STEP, FreeSpace, make_episodes};

/// The infeasible episodes of the 100-episode sets of seeds 0 and 2–10 on `paper-transposed`,
/// found by a separate flood fill (written apart from this toolkit, 4-neighbour grid of step
/// 0.02 with the same free-point rule) over the stored episode files: one per set for seeds 0, 2,
/// 5, 6, 7 and 9, none for the others, and none on `paper`.
const TRANSPOSED_INFEASIBLE: [(u64, &[usize]); 10] = [
    (0, &[13]),
    (2, &[73]),
    (3, &[]),
    (4, &[]),
    (5, &[78]),
    (6, &[18]),
    (7, &[49]),
    (8, &[]),
    (9, &[21]),
    (10, &[]),
];

fn infeasible(scene: &Scene, free: &FreeSpace, seed: u64) -> Vec<usize> {
    make_episodes(scene, 100, seed)
        .iter()
        .filter(|e| !free.connects(e.start, e.goal))
        .map(|e| e.index)
        .collect()
}

#[test]
fn infeasible_episodes_match_an_independent_flood_fill() {
    let transposed = Scene::load("paper-transposed").unwrap();
    let free = FreeSpace::new(&transposed, FEASIBILITY_STEP);
    for (seed, expected) in TRANSPOSED_INFEASIBLE {
        assert_eq!(
            infeasible(&transposed, &free, seed),
            expected,
            "seed {seed}"
        );
    }
    let paper = Scene::load("paper").unwrap();
    let free = FreeSpace::new(&paper, FEASIBILITY_STEP);
    for (seed, _) in TRANSPOSED_INFEASIBLE {
        assert!(infeasible(&paper, &free, seed).is_empty(), "seed {seed}");
    }
}

/// The pocket of `paper-transposed`: beside the disc at (1.5, 6.5), the corridor of column 6
/// is narrower than the ball, so the free corner of cell (1, 6) is cut off. The controls: in the
/// maze without unsafe sets, and with the disc's radius at 0.8, the same points are connected;
/// and every reset cell of the free maze lies in one component.
#[test]
fn the_transposed_disc_cuts_off_a_pocket() {
    let pocket = [0.6, 5.5];
    let outside = [3.8, 5.8];
    let transposed = Scene::load("paper-transposed").unwrap();
    let free = FreeSpace::new(&transposed, FEASIBILITY_STEP);
    assert!(free.component(pocket).is_some() && free.component(outside).is_some());
    assert!(!free.connects(pocket, outside));
    assert!(free.components() >= 2);
    // Inside a wall or the disc there is no component.
    assert_eq!(free.component([0.0, 0.0]), None);
    assert_eq!(free.component([1.5, 6.5]), None);

    let open = Scene::load("free").unwrap();
    let all = FreeSpace::new(&open, FEASIBILITY_STEP);
    assert!(all.connects(pocket, outside));
    let layout = open.layout();
    let cells = layout.reset_cells();
    let centre = |(r, c): (usize, usize)| [r as f64 - 0.2, c as f64 - 0.2];
    for &cell in &cells {
        assert!(all.connects(centre(cells[0]), centre(cell)), "{cell:?}");
    }
    assert_eq!(all.components(), 1);

    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenes/paper-transposed.toml"
    ))
    .unwrap()
    .replace("radius = 1.0", "radius = 0.8");
    let smaller = Scene::from_toml(&text).unwrap();
    assert!(FreeSpace::new(&smaller, FEASIBILITY_STEP).connects(pocket, outside));
}
