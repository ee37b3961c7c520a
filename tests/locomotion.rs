//! Hopper-v4 and Walker2d-v4 on MuJoCo 3.17.0 against gymnasium 1.4's recorded traces, every
//! termination rule, the roof margin, and reset determinism. Needs the `mujoco` feature
//! (`scripts/setup-mujoco`, then `cargo test --features mujoco --test locomotion`).
#![cfg(feature = "mujoco")]

use std::path::PathBuf;
use std::process::Command;

use g2sd::env::locomotion::{
    LocomotionEnv, LocomotionError, Pose, RoofScene, StickFigureOptions, Task, Unhealthy,
    control_cost, poses_from_qpos, render_stick_figures, replay, replay_table,
};
use g2sd::env::trace::Table;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/locomotion")
        .join(name)
}

const TRACES: [(&str, Task); 2] = [
    ("hopper_v4_seed0.csv", Task::Hopper),
    ("walker2d_v4_seed0.csv", Task::Walker2d),
];

// The traces were recorded with the same MuJoCo build on the same instruction set, so the replay
// is expected to be bit-identical; 1e-12 leaves room only for a different libm.
const REPLAY_TOL: f64 = 1e-12;

#[test]
fn replay_matches_gymnasium_traces() {
    for (file, task) in TRACES {
        let r = replay(&data(file)).unwrap();
        assert_eq!(r.task, task.id());
        assert_eq!(r.rows, 1000);
        assert!(r.max_diff() <= REPLAY_TOL, "{file}: {r:?}");
        assert_eq!(r.terminated_mismatches, 0, "{file}: {r:?}");
        // Random actions topple both robots early; the trace keeps stepping after termination.
        assert!(r.terminated_rows > 900, "{file}: {r:?}");
    }
}

/// Must-fail control of the replay: the same trace with one action moved by one f32 ulp in the
/// first row no longer replays within the tolerance.
#[test]
fn replay_detects_a_one_ulp_action_change() {
    let path = data("hopper_v4_seed0.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let table = Table::parse("hopper", &text).unwrap();
    let a = table.get(0, "act_0") as f32;
    let moved = f32::from_bits(a.to_bits() + 1);
    let original = format!(",{},", table.get(0, "act_0"));
    assert_eq!(text.matches(&original).count(), 1, "the action is unique");
    let perturbed = text.replacen(&original, &format!(",{},", f64::from(moved)), 1);
    let r = replay_table(&Table::parse("hopper", &perturbed).unwrap(), "hopper").unwrap();
    assert!(r.max_diff() > REPLAY_TOL, "{r:?}");
}

/// The control cost is gymnasium's f32 arithmetic: exact on every row, while the same formula
/// in f64 misses recorded rewards by more than the replay tolerance (the control).
#[test]
fn control_cost_is_computed_in_f32() {
    for (file, task) in TRACES {
        let table = Table::read(&data(file)).unwrap();
        let (mut f32_err, mut f64_err) = (0.0f64, 0.0f64);
        for row in 0..table.len() {
            let action: Vec<f32> = (0..task.nu())
                .map(|i| table.get(row, &format!("act_{i}")) as f32)
                .collect();
            let xv = (table.get(row, "qpos_0") - table.get(row, "qpos0_0")) / (0.002 * 4.0);
            let recorded = table.get(row, "reward");
            let cost64: f64 = 1e-3 * action.iter().map(|&a| f64::from(a).powi(2)).sum::<f64>();
            f32_err = f32_err.max((xv + 1.0 - f64::from(control_cost(&action)) - recorded).abs());
            f64_err = f64_err.max((xv + 1.0 - cost64 - recorded).abs());
        }
        assert_eq!(f32_err, 0.0, "{file}");
        assert!(f64_err > 1e-10, "{file}: {f64_err}");
    }
}

fn healthy_pose(task: Task) -> (Vec<f64>, Vec<f64>) {
    let mut q = vec![0.0; task.nq()];
    q[1] = 1.25;
    (q, vec![0.0; task.nq()])
}

/// `unhealthy` for `qpos[i] = v` (or `qvel[i]` when `vel`), the rest at the healthy start pose.
fn with(task: Task, vel: bool, i: usize, v: f64) -> Option<Unhealthy> {
    let (mut q, mut qd) = healthy_pose(task);
    if vel {
        qd[i] = v
    } else {
        q[i] = v
    }
    task.unhealthy(&q, &qd)
}

#[test]
fn hopper_health_rules() {
    let t = Task::Hopper;
    assert_eq!(with(t, false, 1, 1.25), None);
    // Height: open interval (0.7, ∞); the bound itself is unhealthy.
    assert!(matches!(
        with(t, false, 1, 0.7),
        Some(Unhealthy::Height { .. })
    ));
    assert_eq!(with(t, false, 1, 0.7 + 1e-9), None);
    // Height is not part of the state-range rule, so a very high torso is healthy.
    assert_eq!(with(t, false, 1, 150.0), None);
    // Angle: open interval (−0.2, 0.2).
    assert!(matches!(
        with(t, false, 2, 0.2),
        Some(Unhealthy::Angle { .. })
    ));
    assert!(matches!(
        with(t, false, 2, -0.2),
        Some(Unhealthy::Angle { .. })
    ));
    assert_eq!(with(t, false, 2, 0.199), None);
    // State range: qpos[2..] and every (unclipped) qvel in (−100, 100); x is exempt.
    assert_eq!(with(t, false, 0, 1e6), None);
    assert_eq!(
        with(t, false, 4, -100.0),
        Some(Unhealthy::State {
            index: 4,
            value: -100.0
        })
    );
    assert_eq!(
        with(t, true, 0, 100.0),
        Some(Unhealthy::State {
            index: 6,
            value: 100.0
        })
    );
    assert_eq!(with(t, true, 5, 99.9), None);
}

#[test]
fn walker2d_health_rules() {
    let t = Task::Walker2d;
    assert_eq!(with(t, false, 1, 1.25), None);
    // Height: open interval (0.8, 2.0).
    assert!(matches!(
        with(t, false, 1, 0.8),
        Some(Unhealthy::Height { .. })
    ));
    assert!(matches!(
        with(t, false, 1, 2.0),
        Some(Unhealthy::Height { .. })
    ));
    assert_eq!(with(t, false, 1, 1.999), None);
    // Angle: open interval (−1, 1).
    assert!(matches!(
        with(t, false, 2, 1.0),
        Some(Unhealthy::Angle { .. })
    ));
    assert!(matches!(
        with(t, false, 2, -1.0),
        Some(Unhealthy::Angle { .. })
    ));
    assert_eq!(with(t, false, 2, 0.99), None);
    // No state-range rule for Walker2d.
    assert_eq!(with(t, true, 3, 1e4), None);
    assert_eq!(with(t, false, 5, -500.0), None);
}

#[test]
fn stepping_reports_termination_and_truncation() {
    for task in Task::ALL {
        let mut env = LocomotionEnv::new(task).unwrap();
        // A torso below the healthy height terminates on the next step.
        let (mut q, qd) = healthy_pose(task);
        q[1] = 0.5;
        env.reset_to(&q, &qd).unwrap();
        let out = env.step(&vec![0.0; task.nu()]).unwrap();
        assert!(out.terminated && !out.truncated);
        assert!(matches!(out.unhealthy, Some(Unhealthy::Height { .. })));
        // The time limit: truncated exactly at the 1000th step after a reset, stepping through
        // termination as gymnasium allows.
        env.reset_seeded(3);
        for k in 1..=1000 {
            let out = env.step(&vec![0.1; task.nu()]).unwrap();
            assert_eq!(out.truncated, k == 1000, "step {k}");
        }
        assert_eq!(env.steps(), 1000);
        assert!((env.time() - 1000.0 * env.dt()).abs() < 1e-9);
    }
}

#[test]
fn observation_and_reward_follow_gymnasium() {
    let mut env = LocomotionEnv::new(Task::Walker2d).unwrap();
    let (q, mut qd) = healthy_pose(Task::Walker2d);
    qd[4] = 25.0;
    qd[5] = -12.0;
    let obs = env.reset_to(&q, &qd).unwrap();
    assert_eq!(obs.len(), 17);
    assert_eq!(obs[0], 1.25, "obs starts at qpos[1]");
    assert_eq!(
        (obs[8 + 4], obs[8 + 5]),
        (10.0, -10.0),
        "velocities clipped to ±10"
    );
    let x0 = env.qpos()[0];
    let out = env.step(&[0.5, -0.5, 0.25, 0.0, 1.0, -1.0]).unwrap();
    let expected = (env.qpos()[0] - x0) / 0.008 + 1.0 - f64::from(1e-3f32 * 2.5625f32);
    assert_eq!(out.reward, expected);
    assert_eq!(env.dt(), 0.008);
}

#[test]
fn reset_is_deterministic_by_seed() {
    for task in Task::ALL {
        let mut a = LocomotionEnv::new(task).unwrap();
        let mut b = LocomotionEnv::new(task).unwrap();
        let first = a.reset_seeded(7);
        let (qpos, qvel) = (a.qpos().to_vec(), a.qvel().to_vec());
        a.step(&vec![0.3; task.nu()]).unwrap();
        assert_eq!(
            a.reset_seeded(7),
            first,
            "same seed, same bits, after a step"
        );
        assert_eq!(b.reset_seeded(7), first, "same seed, another env");
        assert_eq!(a.steps(), 0);
        assert_ne!(b.reset_seeded(8), first);
        // Noise of at most 0.005 around qpos0 = (0, 1.25, 0, ...) and zero velocity.
        let init = a.init_qpos().to_vec();
        assert_eq!(init[1], 1.25);
        for (v, base) in qpos
            .iter()
            .zip(&init)
            .chain(qvel.iter().zip(&vec![0.0; task.nq()]))
        {
            assert!((v - base).abs() <= 0.005, "{v} vs {base}");
            assert_ne!(v, base);
        }
    }
}

#[test]
fn roof_scenes_and_margin() {
    let cases = [
        ("hopper-roof", Task::Hopper, 1.6),
        ("walker2d-roof", Task::Walker2d, 1.4),
        ("hopper-roof-tight", Task::Hopper, 1.5),
        ("walker2d-roof-tight", Task::Walker2d, 1.3),
    ];
    for (name, task, roof) in cases {
        let scene = RoofScene::load(name).unwrap();
        assert_eq!((scene.task, scene.roof), (task, roof));
        let mut env = LocomotionEnv::new(task).unwrap();
        env.reset_seeded(1);
        for _ in 0..20 {
            env.step(&vec![0.7; task.nu()]).unwrap();
        }
        // φ = h_r − torso height, and the torso height qpos[1] is the torso body's world z
        // (after `mj_forward`: a step leaves xpos at the start of its last substep).
        let (q, qd) = (env.qpos().to_vec(), env.qvel().to_vec());
        env.set_state(&q, &qd).unwrap();
        let torso_z = env
            .body_positions()
            .into_iter()
            .find(|(n, _)| n == "torso")
            .unwrap()
            .1[2];
        // xpos is 1.25 + (qpos[1] − ref) with ref = 1.25: equal up to one rounding near 1.25.
        assert!(
            (torso_z - env.qpos()[1]).abs() < 1e-15,
            "{torso_z} vs {}",
            env.qpos()[1]
        );
        assert_eq!(scene.margin(env.qpos()), roof - env.qpos()[1]);
        let mut high = env.qpos().to_vec();
        high[1] = roof + 0.01;
        assert!(scene.margin(&high) < 0.0, "above the roof is unsafe");
    }
}

#[test]
fn pose_bounds_tighten_the_margin() {
    let scene = RoofScene::parse(
        "name = \"bent\"\ndescription = \"test\"\ntask = \"hopper\"\nroof = 1.6\n\
         [[pose_bound]]\nqpos = 2\nlower = -0.1\nupper = 0.1\n",
    )
    .unwrap();
    let mut q = vec![0.0, 1.25, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(scene.margin(&q), 0.1);
    q[2] = 0.15;
    assert!((scene.margin(&q) + 0.05).abs() < 1e-15);
    q[2] = 0.0;
    q[1] = 1.55;
    assert!((scene.margin(&q) - 0.05).abs() < 1e-15);
}

#[test]
fn the_worst_member_margin_is_the_least_margin_over_members_and_prunes_what_the_prototype_hides() {
    use g2sd::graph::PrunePolicy;
    use g2sd::locomotion::LocoNode;
    use g2sd::locomotion::graph::node_safe_by;
    use rand::{Rng, SeedableRng};
    let scene = RoofScene::parse(
        "name = \"bent\"\ndescription = \"test\"\ntask = \"hopper\"\nroof = 1.6\n\
         [[pose_bound]]\nqpos = 2\nlower = -0.1\nupper = 0.1\n\
         [[pose_bound]]\nqpos = 4\nlower = -0.5\n",
    )
    .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for _ in 0..200 {
        let members: Vec<Vec<f64>> = (0..rng.random_range(1..6))
            .map(|_| {
                (0..6)
                    .map(|k| {
                        if k == 1 {
                            rng.random_range(1.0..1.8)
                        } else {
                            rng.random_range(-0.6..0.6)
                        }
                    })
                    .collect()
            })
            .collect();
        let lo: Vec<f64> = (0..6)
            .map(|k| members.iter().map(|m| m[k]).fold(f64::INFINITY, f64::min))
            .collect();
        let hi: Vec<f64> = (0..6)
            .map(|k| {
                members
                    .iter()
                    .map(|m| m[k])
                    .fold(f64::NEG_INFINITY, f64::max)
            })
            .collect();
        // Oracle: the margin of every member, one by one.
        let least = members
            .iter()
            .map(|m| scene.margin(m))
            .fold(f64::INFINITY, f64::min);
        assert_eq!(scene.worst_margin(&lo, &hi), least);
    }
    // A node whose prototype stands clear but one member pokes through the roof.
    let obs = |z: f64| {
        let mut o = vec![0.0; 11];
        o[0] = z;
        o
    };
    let node = LocoNode {
        code: 0,
        count: 2,
        prototype: obs(1.3),
        member_mean: obs(1.4),
        member_min: obs(1.2),
        member_max: obs(1.65),
        v_rl: 0.0,
    };
    let hopper = RoofScene::load("hopper-roof").unwrap();
    assert!(node_safe_by(&node, &hopper, 0.0, PrunePolicy::Prototype));
    assert!(!node_safe_by(&node, &hopper, 0.0, PrunePolicy::Members));
    // Control: with every member under the roof the two rules agree.
    let low = LocoNode {
        member_max: obs(1.5),
        ..node
    };
    assert!(node_safe_by(&low, &hopper, 0.0, PrunePolicy::Members));
}

#[test]
fn bad_scenes_are_refused() {
    let bad = [
        ("task = \"hopper\"\nroof = -1.0", "positive height"),
        (
            "task = \"hopper\"\nroof = 1.6\n[[pose_bound]]\nqpos = 6\nupper = 1.0",
            "out of range",
        ),
        (
            "task = \"hopper\"\nroof = 1.6\n[[pose_bound]]\nqpos = 2\nlower = 0.2\nupper = 0.1",
            "not below",
        ),
        (
            "task = \"hopper\"\nroof = 1.6\n[[pose_bound]]\nqpos = 2",
            "finite lower or upper",
        ),
        ("task = \"ant\"\nroof = 1.6", "unknown variant"),
        (
            "task = \"hopper\"\nroof = 1.6\nceiling = 2",
            "unknown field",
        ),
    ];
    for (body, needle) in bad {
        let text = format!("name = \"x\"\ndescription = \"y\"\n{body}\n");
        let err = RoofScene::parse(&text).unwrap_err().to_string();
        assert!(err.contains(needle), "{needle:?} not in {err:?}");
    }
    let err = RoofScene::load("moon-roof").unwrap_err().to_string();
    assert!(err.contains("hopper-roof, walker2d-roof"), "{err}");
}

#[test]
fn bad_actions_and_states_are_errors() {
    let mut env = LocomotionEnv::new(Task::Hopper).unwrap();
    let e = env.step(&[0.0, f32::NAN, 0.0]).unwrap_err();
    assert!(matches!(e, LocomotionError::NonFinite(_)), "{e}");
    let e = env.step(&[0.0; 6]).unwrap_err();
    assert_eq!(e.to_string(), "action has 6 components, Hopper-v4 needs 3");
    let e = env.reset_to(&[0.0; 6], &[0.0; 5]).unwrap_err();
    assert_eq!(e.to_string(), "qvel has 5 components, Hopper-v4 needs 6");
    let e = env.set_state(&[0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0], &[0.0; 6]);
    assert!(matches!(e, Err(LocomotionError::NonFinite(_))));
}

#[test]
fn bad_traces_are_errors() {
    let header: String = g2sd::env::locomotion::trace_columns(Task::Hopper).join(",");
    let row = |act: &str| {
        let mut v = vec!["0"; 41];
        v[2] = "1.25";
        v[13] = act;
        v.join(",")
    };
    let parse = |text: &str| replay_table(&Table::parse("t.csv", text).unwrap(), "t.csv");
    let e = parse(&format!("{header}\n{}\n", row("0.1"))).unwrap_err();
    assert!(
        e.to_string().contains("act_0 = 0.1 is not an f32 value"),
        "{e}"
    );
    let e = parse(&format!("{header}\n{}\n", row("nan"))).unwrap_err();
    assert!(e.to_string().contains("row 0: act_0 is not finite"), "{e}");
    let e = parse(&format!(
        "{}\n{}\n",
        header.replace(",reward", ",rew"),
        row("0")
    ))
    .unwrap_err();
    assert!(e.to_string().contains("missing column(s) reward"), "{e}");
    let short = "step,qpos0_0,qpos0_1,obs_0\n0,0,1.25,0\n";
    let e = parse(short).unwrap_err();
    assert!(e.to_string().contains("2 qpos0_* columns"), "{e}");
}

#[test]
fn d4rl_normalisation() {
    assert_eq!(Task::Hopper.normalized_score(-20.272305), 0.0);
    assert_eq!(Task::Hopper.normalized_score(3234.3), 1.0);
    assert_eq!(Task::Walker2d.normalized_score(1.629008), 0.0);
    assert!((Task::Walker2d.normalized_score(4592.3) - 1.0).abs() < 1e-15);
}

#[test]
fn stick_figures_render() {
    let dir = tempfile::tempdir().unwrap();
    let table = Table::read(&data("walker2d_v4_seed0.csv")).unwrap();
    let qpos: Vec<Vec<f64>> = [0, 10, 20]
        .iter()
        .map(|&r| (0..9).map(|i| table.get(r, &format!("qpos_{i}"))).collect())
        .collect();
    let poses = poses_from_qpos(Task::Walker2d, &qpos).unwrap();
    // torso, thigh, leg and foot on each side: seven capsules and seven bodies.
    assert!(
        poses
            .iter()
            .all(|p: &Pose| p.limbs.len() == 7 && p.bodies.len() == 7)
    );
    let mut options = StickFigureOptions {
        width: 640,
        title: "walker2d".into(),
        roof: Some(1.4),
        planned: Vec::new(),
    };
    for name in ["w.png", "w.svg"] {
        let out = dir.path().join(name);
        render_stick_figures(&poses, &options, &out).unwrap();
        assert!(std::fs::metadata(&out).unwrap().len() > 1000);
    }
    // A plan overlay adds one blue path per planned limb to the vector picture.
    let blue = |svg: &str| svg.matches("#2850C8").count();
    let plain = std::fs::read_to_string(dir.path().join("w.svg")).unwrap();
    options.planned = poses[..2].to_vec();
    render_stick_figures(&poses, &options, &dir.path().join("w.svg")).unwrap();
    let overlaid = std::fs::read_to_string(dir.path().join("w.svg")).unwrap();
    assert_eq!(blue(&plain), 0);
    assert!(blue(&overlaid) >= 14, "{} blue elements", blue(&overlaid));
    let e = render_stick_figures(&poses, &options, &dir.path().join("w.gif")).unwrap_err();
    assert!(e.to_string().contains("use a .png or .svg"), "{e}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        2,
        "no partial file left"
    );
}

#[test]
fn cli_replay_and_render() {
    let bin = env!("CARGO_BIN_EXE_g2sd");
    let trace = data("hopper_v4_seed0.csv");
    let out = Command::new(bin)
        .args(["env", "replay", trace.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["task"], "Hopper-v4");
    assert!(v["max_obs_diff"].as_f64().unwrap() <= REPLAY_TOL);
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("hopper.png");
    let out = Command::new(bin)
        .args(["env", "render", "--scene", "hopper-roof", "--trajectory"])
        .arg(&trace)
        .args(["--frames", "5", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(png.is_file());
    let out = Command::new(bin)
        .args([
            "env",
            "render",
            "--scene",
            "hopper-roof",
            "--qpos",
            "0,1.25,0",
        ])
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("qpos has 3 components, Hopper-v4 needs 6"),
        "{err}"
    );
}

#[test]
fn cli_scenes_lists_the_roof_scenes() {
    let out = Command::new(env!("CARGO_BIN_EXE_g2sd"))
        .args(["env", "scenes", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let roofs: Vec<(String, f64)> = v["roof_scenes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["name"].as_str().unwrap().to_string(),
                r["roof"].as_f64().unwrap(),
            )
        })
        .collect();
    for (name, roof) in [
        ("hopper-roof", 1.6),
        ("walker2d-roof", 1.4),
        ("hopper-roof-tight", 1.5),
        ("walker2d-roof-tight", 1.3),
    ] {
        assert!(
            roofs.contains(&(name.to_string(), roof)),
            "{name}: {roofs:?}"
        );
    }
    assert!(v["scenes"].as_array().unwrap().len() >= 4);
}

/// Specification check 12 on the shipped graphs and the real roof scenes: the pruning rule
/// agrees on every node with the rule written out from gymnasium's constants (margin
/// `h_r − z ≥ 0`, `healthy_z_range`, `healthy_angle_range`, Hopper's `healthy_state_range` on
/// `state_vector()[2:]`), and every route of the pruned table runs through safe nodes only.
/// Control: without pruning, routes run through the nodes the rule excludes.
#[test]
fn shipped_graphs_route_only_through_nodes_safe_under_the_real_roofs() {
    use g2sd::locomotion::graph::node_safe;
    use g2sd::locomotion::{CostWeights, LocoGraph, LocoNode, LocoVqVae, RouteTable};
    // Observations are qpos[1..] then qvel: obs[0] is the torso height, obs[1] its pitch.
    let oracle = |task: &str, roof: f64, p: &[f64]| {
        let open = |x: f64, lo: f64, hi: f64| lo < x && x < hi;
        let healthy = if task == "hopper" {
            open(p[0], 0.7, f64::INFINITY)
                && open(p[1], -0.2, 0.2)
                && p[1..].iter().all(|&v| open(v, -100.0, 100.0))
        } else {
            open(p[0], 0.8, 2.0) && open(p[1], -1.0, 1.0)
        };
        roof - p[0] >= 0.0 && healthy
    };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut pruned_somewhere = 0;
    for (task, env, scene) in [
        ("hopper", "Hopper-v4", "hopper-roof"),
        ("hopper", "Hopper-v4", "hopper-roof-tight"),
        ("walker2d", "Walker2d-v4", "walker2d-roof"),
        ("walker2d", "Walker2d-v4", "walker2d-roof-tight"),
    ] {
        let vq =
            LocoVqVae::load(&root.join(format!("models/loco/{task}-vqvae.safetensors"))).unwrap();
        let graph = LocoGraph::load(
            &root.join(format!("models/loco/{task}-graph.json")),
            &vq.content_hash().unwrap(),
            env,
        )
        .unwrap();
        let scene = RoofScene::load(scene).unwrap();
        let excluded: Vec<u32> = graph
            .nodes
            .iter()
            .filter(|n| !oracle(task, scene.roof, &n.prototype))
            .map(|n| n.code)
            .collect();
        for n in &graph.nodes {
            assert_eq!(
                node_safe(n, &scene, 0.0),
                !excluded.contains(&n.code),
                "{}: node {} (prototype {:?})",
                scene.name,
                n.code,
                &n.prototype[..2]
            );
        }
        let safe = |n: &LocoNode| node_safe(n, &scene, 0.0);
        let table = RouteTable::new(&graph, &safe, CostWeights::default());
        let routes: Vec<_> = table.routes.values().flatten().collect();
        assert!(!routes.is_empty(), "{}: no route at all", scene.name);
        for r in &routes {
            assert!(
                r.codes.iter().all(|c| !excluded.contains(c)),
                "{}: route {:?} through an excluded node",
                scene.name,
                r.codes
            );
        }
        if !excluded.is_empty() {
            pruned_somewhere += 1;
            let open = RouteTable::new(&graph, &|_| true, CostWeights::default());
            assert!(
                open.routes
                    .values()
                    .flatten()
                    .any(|r| r.codes.iter().any(|c| excluded.contains(c))),
                "{}: the control routes around every excluded node",
                scene.name
            );
        }
    }
    // The control bites on at least one of the four scenes (Walker2d under 1.3 m has prototypes
    // above the roof).
    assert!(pruned_somewhere >= 1);
}
