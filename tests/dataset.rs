//! The dataset generator against the statistics of a faithful D4RL generator run on MuJoCo 2.3.7
//! (200k rows, noise 0.5: 826 segments, mean length 242, 31.9 % of action components at ±1, 0.1 %
//! of steps in wall contact, mean speed 3.45, max |v| 5.2263), and the file format's error paths.
//!
//! Tolerances. The ranges below were set from the spread of six independent 200k-row runs of this
//! generator (seeds 11–16: segment length sd ≈ 5, saturated fraction sd ≈ 0.001, contact fraction
//! sd ≈ 1.4e-4, mean speed sd ≈ 0.005) and each lies at least 4 sd from the mean on both sides,
//! so a correct generator with a different seed fails one of them with probability well under
//! 1e-3 (Gaussian approximation, five bounds). They also contain the MuJoCo run's values.

use g2sd::dataset::{Dataset, DatasetStats, GeneratorConfig, generate};
use g2sd::env::physics::MAX_SPEED;

fn run(noise: f64) -> Dataset {
    let config = GeneratorConfig {
        steps: 200_000,
        seed: 2024,
        action_noise: noise,
        ..GeneratorConfig::default()
    };
    generate(&config, |_| {}).unwrap()
}

fn within_d4rl_ranges(s: &DatasetStats) -> Result<(), String> {
    let checks = [
        ("mean segment length", s.mean_segment_length, 210.0, 265.0),
        ("saturated actions", s.frac_actions_saturated, 0.31, 0.33),
        ("contact steps", s.frac_contact_steps, 4e-4, 1.8e-3),
        ("mean speed", s.mean_speed, 3.40, 3.50),
        // Steady speed under |u| ≤ 1 is 5α + β = 5.2262556483 (spec §2A); f32 storage rounds down.
        ("max |v|", s.max_abs_velocity, 5.2, 5.2262557),
    ];
    for (what, value, lo, hi) in checks {
        if !(lo..=hi).contains(&value) {
            return Err(format!("{what} = {value} outside [{lo}, {hi}]"));
        }
    }
    Ok(())
}

#[test]
fn noisy_generator_matches_d4rl_statistics() {
    let d = run(0.5);
    let s = DatasetStats::of(&d);
    within_d4rl_ranges(&s).unwrap();
    assert_eq!(s.timed_out_segments, 0, "{s:?}");
    assert_eq!(
        s.repeated_observations, s.goal_segments,
        "stale quirk: one repeat per switch"
    );
    assert!(s.max_abs_velocity > MAX_SPEED);
}

#[test]
fn noise_free_generator_is_rejected_by_the_same_ranges() {
    // Must-fail control: without action noise far more actions saturate and no wall is touched.
    let s = DatasetStats::of(&run(0.0));
    let err = within_d4rl_ranges(&s).unwrap_err();
    assert!(err.starts_with("saturated actions"), "{err}");
}

#[test]
fn files_round_trip_and_damage_is_reported() {
    let config = GeneratorConfig {
        steps: 5_000,
        seed: 1,
        ..GeneratorConfig::default()
    };
    let d = generate(&config, |_| {}).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.safetensors");
    d.save(&path).unwrap();
    assert_eq!(Dataset::load(&path).unwrap(), d);

    let bytes = std::fs::read(&path).unwrap();
    let truncated = dir.path().join("t.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let err = Dataset::load(&truncated).unwrap_err().to_string();
    assert!(
        err.contains("truncated") || err.contains("damaged"),
        "{err}"
    );

    let mut flipped = bytes.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 1;
    let tampered = dir.path().join("x.safetensors");
    std::fs::write(&tampered, &flipped).unwrap();
    let err = Dataset::load(&tampered).unwrap_err().to_string();
    assert!(err.contains("content hash"), "{err}");

    let err = Dataset::load(&dir.path().join("missing.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing.safetensors"), "{err}");
}
