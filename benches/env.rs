//! Environment benchmarks: physics steps per second in free space and in contact, and the time to
//! generate the 4M-row dataset, each on one core, median of several runs.
//!
//! Run with `cargo bench --bench env`. Compare with MuJoCo's Python bindings with
//! `python3 benches/mujoco_maze2d.py` (skipped with a message when `mujoco` is not installed).

mod common;

use std::hint::black_box;

use g2sd::dataset::{GeneratorConfig, generate};
use g2sd::env::trace::Table;
use g2sd::env::{Layout, LayoutName, Physics, State};

use common::time;

fn main() {
    let physics = Physics::new(&Layout::named(LayoutName::Large));
    println!("machine: {} (one thread)", g2sd::io::machine_name());

    // Free space: the ball oscillates inside cell (3, 6) under a square-wave action, a chained
    // trajectory that never comes within the contact margin of a wall.
    let steps = 20_000_000usize;
    let free = time(5, || {
        let mut s = State::new([3.0, 6.0], [0.0, 0.0]);
        for i in 0..steps {
            let u = if (i / 10) % 2 == 0 { 0.25 } else { -0.25 };
            s = physics.step(s, [u, -u]).state;
        }
        black_box(s);
    });
    println!(
        "free-space step: {:.1} M steps/s ({:.1} ns/step)",
        steps as f64 / free / 1e6,
        free / steps as f64 * 1e9
    );

    // Contact-heavy: every pre-step state of the random-driving trace (41 % in contact), stepped
    // independently, repeated.
    let table = Table::read(std::path::Path::new(
        "tests/data/maze2d/maze2d_ref_random_pc_mj2.3.7.csv",
    ))
    .expect("run from the repository root");
    let rows: Vec<(State, [f64; 2])> = (0..table.len())
        .map(|i| {
            let g = |n: &str| table.get(i, n);
            (
                State::new([g("qpos_x"), g("qpos_y")], [g("qvel_x"), g("qvel_y")]),
                [g("act_x"), g("act_y")],
            )
        })
        .collect();
    let reps = 500;
    let contact = time(5, || {
        for _ in 0..reps {
            for (s, a) in &rows {
                black_box(physics.step(black_box(*s), *a));
            }
        }
    });
    let n = (reps * rows.len()) as f64;
    println!(
        "trace step (41% contact rows): {:.2} M steps/s ({:.0} ns/step)",
        n / contact / 1e6,
        contact / n * 1e9
    );

    let config = GeneratorConfig::default();
    let gen_time = time(3, || {
        black_box(generate(&config, |_| {}).expect("generation succeeds"));
    });
    println!(
        "dataset generation, {} rows with noise {}: {:.2} s ({:.1} M rows/s)",
        config.steps,
        config.action_noise,
        gen_time,
        config.steps as f64 / gen_time / 1e6
    );
}
