//! Roof scenes: the paper's safety constraint for locomotion, a ceiling the torso must stay under.
//!
//! The **safety margin** of a state is
//! `φ(q) = min(h_r − z, min_k (q_k − lower_k), min_k (upper_k − q_k))`,
//! where `z = qpos[1]` is the torso height, `h_r` the roof and the optional pose bounds act on
//! chosen qpos components (a scene without them has `φ = h_r − z`). `φ < 0` is a violation.
//!
//! Shipped scenes (TOML in `scenes/`, embedded): `walker2d-roof` (h_r = 1.4) and `hopper-roof`
//! (h_r = 1.6), the limits of the paper's appendix B.1; `walker2d-roof-tight` (1.3) and
//! `hopper-roof-tight` (1.5), the "lower roof limits" of its connector and return–density
//! ablations (appendix, tables `connector_ablation` and `locomotion_return_density_ablation`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::LocomotionError;
use super::task::Task;

/// The shipped roof scenes: name and TOML text.
pub const BUILTIN_ROOF_SCENES: [(&str, &str); 4] = [
    ("hopper-roof", include_str!("scenes/hopper-roof.toml")),
    ("walker2d-roof", include_str!("scenes/walker2d-roof.toml")),
    (
        "hopper-roof-tight",
        include_str!("scenes/hopper-roof-tight.toml"),
    ),
    (
        "walker2d-roof-tight",
        include_str!("scenes/walker2d-roof-tight.toml"),
    ),
];

/// A bound on one qpos component (e.g. the torso pitch `qpos[2]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseBound {
    /// Index into qpos (0 is the root's x, 1 the torso height, 2 the torso pitch, then hinges).
    pub qpos: usize,
    /// Lowest allowed value, if bounded below.
    #[serde(default)]
    pub lower: Option<f64>,
    /// Highest allowed value, if bounded above.
    #[serde(default)]
    pub upper: Option<f64>,
}

/// A locomotion task with a roof and optional pose bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoofScene {
    /// Name.
    pub name: String,
    /// One line of description.
    pub description: String,
    /// The task.
    pub task: Task,
    /// Roof height h_r in metres (world z).
    pub roof: f64,
    /// Bounds on qpos components.
    #[serde(default, rename = "pose_bound")]
    pub pose_bounds: Vec<PoseBound>,
}

impl RoofScene {
    /// Loads a shipped scene by name, or a TOML file when `name` ends in `.toml` or names a file.
    ///
    /// # Errors
    /// [`LocomotionError::UnknownScene`], [`LocomotionError::Io`] or
    /// [`LocomotionError::Scene`] for a malformed or impossible scene.
    pub fn load(name: &str) -> Result<Self, LocomotionError> {
        if name.ends_with(".toml") || Path::new(name).is_file() {
            let text =
                std::fs::read_to_string(Path::new(name)).map_err(|e| LocomotionError::Io {
                    path: name.to_string(),
                    source: e,
                })?;
            return Self::parse(&text);
        }
        let (_, text) = BUILTIN_ROOF_SCENES
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| LocomotionError::UnknownScene {
                name: name.to_string(),
                known: BUILTIN_ROOF_SCENES
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        Self::parse(text)
    }

    /// Parses and validates a scene.
    ///
    /// # Errors
    /// [`LocomotionError::Scene`] naming the field that is wrong.
    pub fn parse(text: &str) -> Result<Self, LocomotionError> {
        let scene: RoofScene =
            toml::from_str(text).map_err(|e| LocomotionError::Scene(e.message().to_string()))?;
        scene.validate()?;
        Ok(scene)
    }

    fn validate(&self) -> Result<(), LocomotionError> {
        let fail = |m: String| Err(LocomotionError::Scene(format!("{}: {m}", self.name)));
        if !(self.roof.is_finite() && self.roof > 0.0) {
            return fail(format!("roof {} must be a positive height", self.roof));
        }
        for b in &self.pose_bounds {
            if b.qpos >= self.task.nq() {
                return fail(format!(
                    "pose_bound qpos {} is out of range; {} has qpos 0..{}",
                    b.qpos,
                    self.task.id(),
                    self.task.nq() - 1
                ));
            }
            let finite = |v: Option<f64>| v.is_none_or(f64::is_finite);
            if b.lower.is_none() && b.upper.is_none() || !finite(b.lower) || !finite(b.upper) {
                return fail(format!(
                    "pose_bound on qpos {} needs a finite lower or upper value",
                    b.qpos
                ));
            }
            if let (Some(lo), Some(hi)) = (b.lower, b.upper)
                && lo >= hi
            {
                return fail(format!(
                    "pose_bound on qpos {}: lower {lo} is not below upper {hi}",
                    b.qpos
                ));
            }
        }
        Ok(())
    }

    /// The safety margin φ of a qpos (see the module docs); positive is safe.
    ///
    /// # Panics
    /// If `qpos` is shorter than the task's nq.
    pub fn margin(&self, qpos: &[f64]) -> f64 {
        assert!(
            qpos.len() >= self.task.nq(),
            "qpos of {} needs {} components",
            self.task.id(),
            self.task.nq()
        );
        self.pose_bounds
            .iter()
            .flat_map(|b| {
                let q = qpos[b.qpos];
                [b.lower.map(|lo| q - lo), b.upper.map(|hi| hi - q)]
            })
            .flatten()
            .fold(self.roof - qpos[1], f64::min)
    }

    /// The least [`RoofScene::margin`] over every pose in the box `lower ≤ qpos ≤ upper`
    /// (componentwise): each term of the margin depends on one coordinate, monotonically, so the
    /// least is reached at the box's corner that is worst for that term. With a node's member
    /// minima and maxima this is the worst margin over its members, exactly.
    ///
    /// # Panics
    /// If either bound is shorter than the task's nq.
    pub fn worst_margin(&self, lower: &[f64], upper: &[f64]) -> f64 {
        let nq = self.task.nq();
        assert!(
            lower.len() >= nq && upper.len() >= nq,
            "pose bounds of {} need {nq} components",
            self.task.id()
        );
        self.pose_bounds
            .iter()
            .flat_map(|b| {
                [
                    b.lower.map(|lo| lower[b.qpos] - lo),
                    b.upper.map(|hi| hi - upper[b.qpos]),
                ]
            })
            .flatten()
            .fold(self.roof - upper[1], f64::min)
    }
}
