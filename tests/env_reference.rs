//! The environment against its independent oracles: traces recorded from real MuJoCo 2.3.7 and
//! D4RL's own planner paths (see `tests/data/maze2d/README.md`).

use std::path::PathBuf;

use g2sd::env::trace::{self, RecordedJitter, Table};
use g2sd::env::{ContactModel, Layout, LayoutName, Physics};

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/maze2d")
        .join(name)
}

const TRACES: [&str; 4] = [
    "maze2d_ref_free_const_mj2.3.7.csv",
    "maze2d_ref_wall_push_mj2.3.7.csv",
    "maze2d_ref_random_pc_mj2.3.7.csv",
    "maze2d_ref_controller_mj2.3.7.csv",
];

#[test]
fn every_recorded_step_matches_mujoco() {
    let physics = Physics::new(&Layout::named(LayoutName::Large));
    let mut contact_rows = 0;
    for name in TRACES {
        let table = Table::read(&data(name)).unwrap();
        let r = trace::replay(&table, &physics).unwrap();
        // The spec's acceptance level is 1e-9; a pure re-expression reaches ~1e-13.
        assert!(r.max_pos_err <= 1e-9, "{name}: {r:?}");
        assert!(r.max_vel_err <= 1e-9, "{name}: {r:?}");
        assert_eq!(r.contact_count_mismatches, 0, "{name}: {r:?}");
        assert_eq!(r.rows, table.len());
        contact_rows += r.contact_rows;
    }
    // The traces exercise contacts: 47 rows of wall push and 1623 of random driving.
    assert_eq!(contact_rows, 47 + 1623);
}

#[test]
fn modern_contact_constants_are_rejected_by_the_same_traces() {
    // Must-fail control: MuJoCo 3.x contact constants change contact steps by ~1e-3, so the
    // replay check has the power to tell engine versions apart.
    let table = Table::read(&data("maze2d_ref_random_pc_mj2.3.7.csv")).unwrap();
    for model in [ContactModel::MUJOCO_3_0, ContactModel::MUJOCO_3_5] {
        let physics = Physics::with_model(&Layout::named(LayoutName::Large), model);
        let r = trace::replay(&table, &physics).unwrap();
        assert!(r.max_vel_err > 1e-4, "{model:?}: {r:?}");
    }
}

#[test]
fn q_iteration_reproduces_all_d4rl_plans() {
    let check = trace::check_plans(
        &data("maze2d_large_qiter_paths.csv"),
        &Layout::named(LayoutName::Large),
    )
    .unwrap();
    assert_eq!(check.pairs, 4968);
    assert_eq!(check.mismatches, 0);
}

#[test]
fn controller_reproduces_recorded_waypoints_and_actions() {
    let table = Table::read(&data("maze2d_ref_controller_mj2.3.7.csv")).unwrap();
    let mut jitter =
        RecordedJitter::read(&data("maze2d_ref_controller_plans_mj2.3.7.json")).unwrap();
    let c =
        trace::check_controller(&table, &Layout::named(LayoutName::Large), &mut jitter).unwrap();
    assert_eq!(c.rows, 6000);
    assert_eq!(c.plans, 20);
    // Same arithmetic as the original up to operation order: a few ulps.
    assert!(c.max_waypoint_err < 1e-12, "{c:?}");
    assert!(c.max_action_err < 1e-12, "{c:?}");
    assert_eq!(c.index_mismatches, 0, "{c:?}");
    assert_eq!(c.done_mismatches, 0, "{c:?}");
}

#[test]
fn traces_with_missing_columns_are_named() {
    let table = Table::parse("t.csv", "t,qpos_x,qpos_y\n0,1,1\n").unwrap();
    let physics = Physics::new(&Layout::named(LayoutName::Large));
    let err = trace::replay(&table, &physics).unwrap_err().to_string();
    assert!(
        err.starts_with("t.csv: missing column(s) qvel_x, qvel_y, act_x"),
        "{err}"
    );
    let err = Table::parse("t.csv", "a,b\n1,x\n").unwrap_err().to_string();
    assert_eq!(err, "t.csv: line 2, column b: \"x\" is not a number");
}
