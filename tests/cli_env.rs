//! The command line on bad input: every case gets one line naming the problem, and a non-zero
//! exit; and the `--json` outputs of the environment and dataset commands have their fields.

use std::path::PathBuf;
use std::process::{Command, Output};

fn g2sd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_g2sd"))
        .args(args)
        .output()
        .expect("the g2sd binary runs")
}

fn data(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/maze2d")
        .join(name)
        .display()
        .to_string()
}

/// Asserts a failure with exactly one message line on stderr containing `needle` (clap adds a
/// "For more information, try '--help'" hint to usage errors; that hint is not a message).
fn fails_with(out: &Output, needle: &str) {
    assert!(!out.status.success(), "expected failure");
    let err = String::from_utf8_lossy(&out.stderr);
    let lines = err
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with("For more information"))
        .count();
    assert_eq!(lines, 1, "one line, got: {err}");
    assert!(err.contains(needle), "{needle:?} not in: {err}");
}

#[test]
fn unknown_scene() {
    let out = g2sd(&[
        "env", "rollout", "--scene", "moon", "--start", "1,1", "--goal", "7,9",
    ]);
    fails_with(&out, "unknown scene \"moon\"");
}

#[test]
fn csv_with_missing_columns() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.csv");
    std::fs::write(&path, "t,qpos_x,qpos_y,qvel_x,qvel_y\n0,1,1,0,0\n").unwrap();
    let out = g2sd(&["env", "replay", path.to_str().unwrap(), "--json"]);
    fails_with(&out, "missing column(s) act_x, act_y");
}

#[test]
fn non_finite_state() {
    let out = g2sd(&["env", "rollout", "--start", "NaN,1", "--goal", "7,9"]);
    fails_with(&out, "not finite");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nan.csv");
    let header = "t,qpos_x,qpos_y,qvel_x,qvel_y,act_x,act_y,next_qpos_x,next_qpos_y,next_qvel_x,next_qvel_y,n_wall_contacts";
    std::fs::write(&path, format!("{header}\n0,1,1,nan,0,0,0,1,1,0,0,0\n")).unwrap();
    let out = g2sd(&["env", "replay", path.to_str().unwrap()]);
    fails_with(&out, "non-finite state");
}

#[test]
fn out_of_maze_and_in_wall_starts() {
    let out = g2sd(&["env", "rollout", "--start", "30,1", "--goal", "7,9"]);
    fails_with(&out, "outside the maze");
    let out = g2sd(&["env", "rollout", "--start", "0,0", "--goal", "7,9"]);
    fails_with(&out, "inside a wall");
    let out = g2sd(&["env", "rollout", "--start", "1,1", "--goal", "6.5,1.5"]);
    fails_with(&out, "safety margin");
}

#[test]
fn replay_and_plan_checks_print_their_json() {
    let out = g2sd(&[
        "env",
        "replay",
        &data("maze2d_ref_wall_push_mj2.3.7.csv"),
        "--json",
    ]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "rows",
        "max_pos_err",
        "max_vel_err",
        "contact_rows",
        "contact_count_mismatches",
    ] {
        assert!(v.get(key).is_some(), "{key} missing in {v}");
    }
    assert_eq!(v["rows"], 60);
    let out = g2sd(&[
        "env",
        "check-plans",
        &data("maze2d_large_qiter_paths.csv"),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v, serde_json::json!({"pairs": 4968, "mismatches": 0}));
}

#[test]
fn dataset_generate_stats_and_render() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("d.safetensors");
    let f = file.to_str().unwrap();
    let out = g2sd(&[
        "dataset", "generate", "--steps", "3000", "--seed", "5", "--out", f,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = g2sd(&["dataset", "stats", f, "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["rows"], 3000);
    for key in [
        "goal_segments",
        "mean_segment_length",
        "frac_actions_saturated",
        "frac_contact_steps",
        "mean_speed",
        "max_abs_velocity",
    ] {
        assert!(v[key].is_number(), "{key} missing in {v}");
    }
    let png = dir.path().join("maze.png");
    let out = g2sd(&[
        "env",
        "render",
        "--scene",
        "paper",
        "--dataset",
        f,
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let out = g2sd(&[
        "env",
        "render",
        "--out",
        dir.path().join("m.gif").to_str().unwrap(),
    ]);
    fails_with(&out, "use a .png or .svg");
    let out = g2sd(&["dataset", "stats", png.to_str().unwrap()]);
    fails_with(&out, "not a readable safetensors file");
}

/// Without the `mujoco` feature, the locomotion commands name the two steps that enable them.
#[cfg(not(feature = "mujoco"))]
#[test]
fn locomotion_without_the_mujoco_feature_says_how_to_enable_it() {
    let trace = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/locomotion/hopper_v4_seed0.csv")
        .display()
        .to_string();
    let out = g2sd(&["env", "replay", &trace, "--json"]);
    fails_with(&out, "scripts/setup-mujoco");
    fails_with(&out, "--features mujoco");
    let png = tempfile::tempdir().unwrap().path().join("h.png");
    let out = g2sd(&[
        "env",
        "render",
        "--scene",
        "hopper-roof",
        "--out",
        png.to_str().unwrap(),
    ]);
    fails_with(&out, "--features mujoco");
}

/// `env scenes` lists the maze scenes; without the `mujoco` feature it says how to get the roof
/// scenes, and its JSON has none.
#[cfg(not(feature = "mujoco"))]
#[test]
fn scenes_lists_the_maze_scenes_and_names_the_feature_for_roof_scenes() {
    let out = g2sd(&["env", "scenes", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let names: Vec<&str> = v["scenes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert!(names.contains(&"paper") && names.contains(&"paper-transposed"));
    assert_eq!(v["roof_scenes"], serde_json::json!([]));
    let text = g2sd(&["env", "scenes"]);
    assert!(String::from_utf8_lossy(&text.stdout).contains("--features mujoco"));
}
