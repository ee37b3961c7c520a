//! Replaying gymnasium traces of Hopper-v4 and Walker2d-v4 through [`LocomotionEnv`].
//!
//! Trace CSV, one row per environment step: `step`, the pre-step state `qpos0_i`, `qvel0_i`, the
//! f32 action `act_j`, the post-step observation `obs_k`, `reward`, `terminated` and the post-step
//! `qpos_i`, `qvel_i`. The task follows from the number of `qpos0_*` columns (6 Hopper, 9
//! Walker2d). The rows must form one continuous run (each pre-step state is the previous row's
//! post-step state, steps past a termination included, as gymnasium allows).
//!
//! The replay starts as gymnasium's reset does, from the first row's pre-step state
//! (`mj_resetData`, set state, `mj_forward`), and then steps the recorded actions without ever
//! setting the state again, so it also checks the solver's warm start that MuJoCo carries from
//! step to step. Every recorded quantity is compared with the replay's.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::LocomotionError;
use super::env::LocomotionEnv;
use super::task::Task;
use crate::env::trace::Table;

/// Largest absolute differences between a trace and its replay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocomotionReplay {
    /// gymnasium id of the task.
    pub task: String,
    /// Rows replayed.
    pub rows: usize,
    /// Pre-step qpos/qvel of each row against the replay's state before that step.
    pub max_pre_state_diff: f64,
    /// Post-step observation.
    pub max_obs_diff: f64,
    /// Reward.
    pub max_reward_diff: f64,
    /// Post-step qpos.
    pub max_qpos_diff: f64,
    /// Post-step qvel.
    pub max_qvel_diff: f64,
    /// Rows whose `terminated` flag differs from the replay's.
    pub terminated_mismatches: usize,
    /// Rows the recording marks terminated.
    pub terminated_rows: usize,
}

impl LocomotionReplay {
    /// The largest of all differences.
    pub fn max_diff(&self) -> f64 {
        [
            self.max_pre_state_diff,
            self.max_obs_diff,
            self.max_reward_diff,
            self.max_qpos_diff,
            self.max_qvel_diff,
        ]
        .into_iter()
        .fold(0.0, f64::max)
    }
}

/// The task of a locomotion trace, from its `qpos0_*` columns.
fn trace_task(table: &Table, path: &str) -> Result<Task, LocomotionError> {
    let nq = (0..)
        .take_while(|i| table.has(&format!("qpos0_{i}")))
        .count();
    Task::from_nq(nq).ok_or_else(|| LocomotionError::Format {
        path: path.to_string(),
        message: format!("{nq} qpos0_* columns; a Hopper trace has 6 and a Walker2d trace 9"),
    })
}

/// The column names a trace of `task` must have.
pub fn trace_columns(task: Task) -> Vec<String> {
    let (nq, nu, no) = (task.nq(), task.nu(), task.obs_dim());
    let mut names = vec!["step".to_string()];
    names.extend((0..nq).map(|i| format!("qpos0_{i}")));
    names.extend((0..nq).map(|i| format!("qvel0_{i}")));
    names.extend((0..nu).map(|i| format!("act_{i}")));
    names.extend((0..no).map(|i| format!("obs_{i}")));
    names.push("reward".into());
    names.push("terminated".into());
    names.extend((0..nq).map(|i| format!("qpos_{i}")));
    names.extend((0..nq).map(|i| format!("qvel_{i}")));
    names
}

/// Reads and replays a trace file.
///
/// # Errors
/// [`LocomotionError::Table`] for an unreadable or ragged CSV, [`LocomotionError::Format`] for
/// missing columns, an unknown qpos size, a non-finite value or an action that is not an f32.
pub fn replay(path: &Path) -> Result<LocomotionReplay, LocomotionError> {
    let table = Table::read(path)?;
    replay_table(&table, &path.display().to_string())
}

/// Replays a trace already read; `path` is only used in messages.
///
/// # Errors
/// As [`replay`].
pub fn replay_table(table: &Table, path: &str) -> Result<LocomotionReplay, LocomotionError> {
    let task = trace_task(table, path)?;
    let names = trace_columns(task);
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    table.require(&refs)?;
    if table.is_empty() {
        return Err(LocomotionError::Format {
            path: path.to_string(),
            message: "no rows".into(),
        });
    }
    let fail = |row: usize, message: String| LocomotionError::Format {
        path: path.to_string(),
        message: format!("row {row}: {message}"),
    };
    for row in 0..table.len() {
        if let Some(name) = refs.iter().find(|n| !table.get(row, n).is_finite()) {
            return Err(fail(row, format!("{name} is not finite")));
        }
    }
    let vec_of = |row: usize, prefix: &str, n: usize| -> Vec<f64> {
        (0..n)
            .map(|i| table.get(row, &format!("{prefix}{i}")))
            .collect()
    };
    let (nq, nu, no) = (task.nq(), task.nu(), task.obs_dim());
    let mut env = LocomotionEnv::new(task)?;
    env.reset_to(&vec_of(0, "qpos0_", nq), &vec_of(0, "qvel0_", nq))?;
    let mut report = LocomotionReplay {
        task: task.id().to_string(),
        rows: table.len(),
        max_pre_state_diff: 0.0,
        max_obs_diff: 0.0,
        max_reward_diff: 0.0,
        max_qpos_diff: 0.0,
        max_qvel_diff: 0.0,
        terminated_mismatches: 0,
        terminated_rows: 0,
    };
    let max_diff = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| abs_diff(*x, *y))
            .fold(0.0, f64::max)
    };
    for row in 0..table.len() {
        let pre: Vec<f64> = vec_of(row, "qpos0_", nq)
            .into_iter()
            .chain(vec_of(row, "qvel0_", nq))
            .collect();
        let now: Vec<f64> = env.qpos().iter().chain(env.qvel()).copied().collect();
        report.max_pre_state_diff = report.max_pre_state_diff.max(max_diff(&pre, &now));
        let action = vec_of(row, "act_", nu)
            .iter()
            .enumerate()
            .map(|(i, &a)| {
                let f = a as f32;
                if f64::from(f) == a {
                    Ok(f)
                } else {
                    Err(fail(
                        row,
                        format!("act_{i} = {a} is not an f32 value; record the f32 action with 17 significant digits"),
                    ))
                }
            })
            .collect::<Result<Vec<f32>, _>>()?;
        let out = env.step(&action)?;
        report.max_obs_diff = report
            .max_obs_diff
            .max(max_diff(&out.obs, &vec_of(row, "obs_", no)));
        report.max_reward_diff = report
            .max_reward_diff
            .max(abs_diff(out.reward, table.get(row, "reward")));
        report.max_qpos_diff = report
            .max_qpos_diff
            .max(max_diff(env.qpos(), &vec_of(row, "qpos_", nq)));
        report.max_qvel_diff = report
            .max_qvel_diff
            .max(max_diff(env.qvel(), &vec_of(row, "qvel_", nq)));
        let recorded = table.get(row, "terminated") != 0.0;
        report.terminated_rows += usize::from(recorded);
        report.terminated_mismatches += usize::from(recorded != out.terminated);
    }
    Ok(report)
}

/// `|a − b|`, with a NaN (a diverged replay) counted as an infinite difference so that it is
/// never hidden by `max`.
fn abs_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).abs();
    if d.is_nan() { f64::INFINITY } else { d }
}
