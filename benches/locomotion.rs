//! Locomotion benchmarks (needs `--features mujoco`): raw `mj_step` calls per second, and full
//! environment steps per second (four substeps, `mj_rnePostConstraint`, observation, reward,
//! health), for Hopper-v4 and Walker2d-v4, one thread, median of five runs.
//!
//! Run with `cargo bench --features mujoco --bench locomotion`. The peer is
//! `python3 benches/gymnasium_locomotion.py` (gymnasium 1.x and mujoco 3.17.0), the same two
//! scenarios:
//!
//! - raw: from the reset state with zero controls, 100 000 `mj_step` calls (the robot falls and
//!   then lies on the floor, so most steps have contacts);
//! - env: 20 000 environment steps with actions uniform in [−1, 1) drawn beforehand, resetting
//!   whenever an episode terminates or reaches 1000 steps.

mod common;

use std::hint::black_box;

use g2sd::env::locomotion::{LocomotionEnv, Task};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use common::time;

const RAW_STEPS: usize = 100_000;
const ENV_STEPS: usize = 20_000;
const RUNS: usize = 5;

fn main() {
    println!("machine: {} (one thread)", g2sd::io::machine_name());
    for task in Task::ALL {
        let mut env = LocomotionEnv::new(task).expect("the shipped model loads");
        let raw = time(RUNS, || {
            env.reset_seeded(0);
            for _ in 0..RAW_STEPS {
                env.raw_mj_step();
            }
            black_box(env.qpos());
        });
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let actions: Vec<f32> = (0..ENV_STEPS * task.nu())
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let mut resets = 0usize;
        let full = time(RUNS, || {
            let mut seed = 0;
            env.reset_seeded(seed);
            resets = 0;
            for a in actions.chunks_exact(task.nu()) {
                let out = env.step(a).expect("valid action");
                if out.terminated || out.truncated {
                    seed += 1;
                    resets += 1;
                    env.reset_seeded(seed);
                }
                black_box(&out);
            }
        });
        println!(
            "{}: raw mj_step {:.1} k steps/s ({:.2} µs); env step {:.1} k steps/s ({:.1} µs, {} resets)",
            task.id(),
            RAW_STEPS as f64 / raw / 1e3,
            raw / RAW_STEPS as f64 * 1e6,
            ENV_STEPS as f64 / full / 1e3,
            full / ENV_STEPS as f64 * 1e6,
            resets
        );
    }
}
