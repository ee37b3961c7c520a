//! Recorded MuJoCo traces and D4RL plans: reading them, and replaying them through this crate's
//! physics, planner and controller.
//!
//! Trace CSV columns: `t`, the pre-step state `qpos_x, qpos_y, qvel_x, qvel_y`, the action
//! `act_x, act_y`, the post-step state `next_qpos_x, next_qpos_y, next_qvel_x, next_qvel_y` and
//! `n_wall_contacts`. A replay steps once from every recorded pre-step state and compares.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::EnvError;
use super::controller::{Jitter, WaypointController};
use super::d4rl_planner::QIterationPlanner;
use super::layout::Layout;
use super::physics::{Physics, State};

/// A CSV file read into named numeric columns.
#[derive(Debug, Clone)]
pub struct Table {
    path: String,
    columns: HashMap<String, usize>,
    rows: Vec<Vec<f64>>,
}

impl Table {
    /// Reads a comma-separated file whose first line is a header. `True`/`False` read as 1/0.
    ///
    /// # Errors
    /// [`EnvError::Io`] or [`EnvError::Format`] naming the line and column that failed.
    pub fn read(path: &Path) -> Result<Self, EnvError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| EnvError::Io {
            path: shown.clone(),
            source: e,
        })?;
        Self::parse(&shown, &text)
    }

    /// Parses CSV text; `path` is only used in messages.
    ///
    /// # Errors
    /// [`EnvError::Format`] for an empty file, a ragged row or a non-numeric field.
    pub fn parse(path: &str, text: &str) -> Result<Self, EnvError> {
        let fail = |message: String| EnvError::Format {
            path: path.to_string(),
            message,
        };
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let header = lines.next().ok_or_else(|| fail("empty file".into()))?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let columns = names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.to_string(), i))
            .collect();
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate() {
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != names.len() {
                return Err(fail(format!(
                    "line {} has {} fields, the header has {}",
                    i + 2,
                    fields.len(),
                    names.len()
                )));
            }
            let row = fields
                .iter()
                .zip(&names)
                .map(|(f, name)| match f.trim() {
                    "True" | "true" => Ok(1.0),
                    "False" | "false" => Ok(0.0),
                    s => s.parse::<f64>().map_err(|_| {
                        fail(format!(
                            "line {}, column {name}: {s:?} is not a number",
                            i + 2
                        ))
                    }),
                })
                .collect::<Result<Vec<f64>, _>>()?;
            rows.push(row);
        }
        Ok(Self {
            path: path.to_string(),
            columns,
            rows,
        })
    }

    /// Number of data rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether there are no data rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Checks that every named column is present.
    ///
    /// # Errors
    /// [`EnvError::Format`] listing the missing columns.
    pub fn require(&self, names: &[&str]) -> Result<(), EnvError> {
        let missing: Vec<&str> = names
            .iter()
            .copied()
            .filter(|n| !self.columns.contains_key(*n))
            .collect();
        if missing.is_empty() {
            Ok(())
        } else {
            Err(EnvError::Format {
                path: self.path.clone(),
                message: format!("missing column(s) {}", missing.join(", ")),
            })
        }
    }

    /// The value of column `name` in row `row`. Panics if the column is absent; call
    /// [`Table::require`] first.
    pub fn get(&self, row: usize, name: &str) -> f64 {
        self.rows[row][self.columns[name]]
    }

    /// Whether a column exists.
    pub fn has(&self, name: &str) -> bool {
        self.columns.contains_key(name)
    }
}

/// Columns every physics trace has.
pub const TRACE_COLUMNS: [&str; 11] = [
    "qpos_x",
    "qpos_y",
    "qvel_x",
    "qvel_y",
    "act_x",
    "act_y",
    "next_qpos_x",
    "next_qpos_y",
    "next_qvel_x",
    "next_qvel_y",
    "n_wall_contacts",
];

/// The result of replaying a trace one step at a time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReplayReport {
    /// Rows replayed.
    pub rows: usize,
    /// Largest absolute position error over rows and axes.
    pub max_pos_err: f64,
    /// Largest absolute velocity error.
    pub max_vel_err: f64,
    /// Rows where the recording saw at least one wall contact.
    pub contact_rows: usize,
    /// Rows whose contact count differs from the recording's.
    pub contact_count_mismatches: usize,
}

fn state_at(t: &Table, row: usize, prefix: &str) -> State {
    let g = |n: &str| t.get(row, &format!("{prefix}{n}"));
    State::new([g("qpos_x"), g("qpos_y")], [g("qvel_x"), g("qvel_y")])
}

/// Replays every row of a trace from its recorded pre-step state.
///
/// # Errors
/// [`EnvError::Format`] if columns are missing or a state is not finite.
pub fn replay(table: &Table, physics: &Physics) -> Result<ReplayReport, EnvError> {
    table.require(&TRACE_COLUMNS)?;
    let mut report = ReplayReport {
        rows: table.len(),
        max_pos_err: 0.0,
        max_vel_err: 0.0,
        contact_rows: 0,
        contact_count_mismatches: 0,
    };
    for row in 0..table.len() {
        let pre = state_at(table, row, "");
        let action = [table.get(row, "act_x"), table.get(row, "act_y")];
        if !pre.is_finite() || !action.iter().all(|a| a.is_finite()) {
            return Err(EnvError::Format {
                path: table.path.clone(),
                message: format!("row {row}: non-finite state or action"),
            });
        }
        let expected = state_at(table, row, "next_");
        let step = physics.step(pre, action);
        for k in 0..2 {
            report.max_pos_err = report
                .max_pos_err
                .max((step.state.pos[k] - expected.pos[k]).abs());
            report.max_vel_err = report
                .max_vel_err
                .max((step.state.vel[k] - expected.vel[k]).abs());
        }
        let recorded = table.get(row, "n_wall_contacts") as usize;
        report.contact_rows += usize::from(recorded > 0);
        report.contact_count_mismatches += usize::from(recorded != step.contacts);
    }
    Ok(report)
}

/// The result of comparing the Q-iteration planner with recorded plans.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanCheck {
    /// Start/target pairs compared.
    pub pairs: usize,
    /// Pairs whose planned cell path differs.
    pub mismatches: usize,
}

/// Compares the planner with a CSV of `start_r, start_c, target_r, target_c, n, path` rows, where
/// `path` is `r:c;r:c;...`.
///
/// # Errors
/// [`EnvError::Io`] or [`EnvError::Format`] for unreadable or malformed files.
pub fn check_plans(path: &Path, layout: &Layout) -> Result<PlanCheck, EnvError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| EnvError::Io {
        path: shown.clone(),
        source: e,
    })?;
    let fail = |message: String| EnvError::Format {
        path: shown.clone(),
        message,
    };
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    if header.trim() != "start_r,start_c,target_r,target_c,n,path" {
        return Err(fail(format!(
            "header is {header:?}; expected start_r,start_c,target_r,target_c,n,path"
        )));
    }
    let mut planner = QIterationPlanner::new(layout);
    let mut check = PlanCheck {
        pairs: 0,
        mismatches: 0,
    };
    for (i, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let fields: Vec<&str> = line.splitn(6, ',').collect();
        let int = |k: usize| -> Result<i64, EnvError> {
            fields
                .get(k)
                .and_then(|f| f.trim().parse().ok())
                .ok_or_else(|| fail(format!("line {}: field {k} is not an integer", i + 2)))
        };
        let (start, target, n) = ((int(0)?, int(1)?), (int(2)?, int(3)?), int(4)?);
        let recorded: Vec<(i64, i64)> = fields
            .get(5)
            .unwrap_or(&"")
            .split(';')
            .filter(|s| !s.is_empty())
            .map(|cell| {
                let (r, c) = cell.split_once(':').unwrap_or(("x", "x"));
                match (r.parse(), c.parse()) {
                    (Ok(r), Ok(c)) => Ok((r, c)),
                    _ => Err(fail(format!("line {}: bad cell {cell:?}", i + 2))),
                }
            })
            .collect::<Result<_, _>>()?;
        if recorded.len() as i64 != n {
            return Err(fail(format!(
                "line {}: n = {n} but the path has {} cells",
                i + 2,
                recorded.len()
            )));
        }
        let planned = planner.plan(start, target)?;
        check.pairs += 1;
        check.mismatches += usize::from(planned != recorded);
    }
    Ok(check)
}

/// Jitters replayed from a recording, plan after plan.
#[derive(Debug, Clone)]
pub struct RecordedJitter {
    plans: Vec<Vec<[f64; 2]>>,
    next_plan: usize,
}

impl RecordedJitter {
    /// Jitters per plan, in the order the plans were made.
    pub fn new(plans: Vec<Vec<[f64; 2]>>) -> Self {
        Self {
            plans,
            next_plan: 0,
        }
    }

    /// Reads the `jitter` arrays of a plans JSON file (a list of objects with a `jitter` field).
    ///
    /// # Errors
    /// [`EnvError::Io`] or [`EnvError::Format`].
    pub fn read(path: &Path) -> Result<Self, EnvError> {
        #[derive(Deserialize)]
        struct Plan {
            jitter: Vec<[f64; 2]>,
        }
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| EnvError::Io {
            path: shown.clone(),
            source: e,
        })?;
        let plans: Vec<Plan> = serde_json::from_str(&text).map_err(|e| EnvError::Format {
            path: shown,
            message: format!("not a list of plans with jitter arrays: {e}"),
        })?;
        Ok(Self::new(plans.into_iter().map(|p| p.jitter).collect()))
    }
}

impl Jitter for RecordedJitter {
    fn jitter(&mut self, index: usize) -> [f64; 2] {
        if index == 0 {
            self.next_plan += 1;
        }
        self.plans
            .get(self.next_plan - 1)
            .and_then(|p| p.get(index))
            .copied()
            .unwrap_or([0.0, 0.0])
    }
}

/// The result of running the controller on a recorded generator trace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControllerCheck {
    /// Rows compared.
    pub rows: usize,
    /// Plans made.
    pub plans: usize,
    /// Largest absolute difference in the waypoint aimed at.
    pub max_waypoint_err: f64,
    /// Largest absolute difference in the PD action.
    pub max_action_err: f64,
    /// Rows whose waypoint index differs.
    pub index_mismatches: usize,
    /// Rows whose `done` flag differs.
    pub done_mismatches: usize,
}

/// Feeds the controller the observations and goals of a generator trace (columns `obs_*`,
/// `goal_*`), replaying the recorded jitters, and compares its waypoints, indices, `done` flags and
/// actions with the recorded `wp_*`, `wp_idx`, `done`, `pd_act_*`.
///
/// # Errors
/// [`EnvError::Format`] for missing columns.
pub fn check_controller(
    table: &Table,
    layout: &Layout,
    jitter: &mut RecordedJitter,
) -> Result<ControllerCheck, EnvError> {
    table.require(&[
        "obs_x", "obs_y", "obs_vx", "obs_vy", "goal_x", "goal_y", "wp_x", "wp_y", "wp_idx", "done",
        "pd_act_x", "pd_act_y",
    ])?;
    let mut controller = WaypointController::new(QIterationPlanner::new(layout));
    let mut check = ControllerCheck {
        rows: table.len(),
        plans: 0,
        max_waypoint_err: 0.0,
        max_action_err: 0.0,
        index_mismatches: 0,
        done_mismatches: 0,
    };
    for row in 0..table.len() {
        let g = |n: &str| table.get(row, n);
        let out = controller.act(
            [g("obs_x"), g("obs_y")],
            [g("obs_vx"), g("obs_vy")],
            [g("goal_x"), g("goal_y")],
            jitter,
        )?;
        check.plans += usize::from(out.replanned);
        for (k, axis) in ["x", "y"].iter().enumerate() {
            check.max_waypoint_err = check
                .max_waypoint_err
                .max((out.waypoint[k] - g(&format!("wp_{axis}"))).abs());
            check.max_action_err = check
                .max_action_err
                .max((out.action[k] - g(&format!("pd_act_{axis}"))).abs());
        }
        check.index_mismatches += usize::from(out.waypoint_index as f64 != g("wp_idx"));
        check.done_mismatches += usize::from(out.done != (g("done") != 0.0));
    }
    Ok(check)
}
