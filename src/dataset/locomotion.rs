//! The locomotion dataset file: transitions of Hopper or Walker2d collected by one or more
//! policies (the medium-expert data of the paper's §6.2), as safetensors with D4RL's key names
//! and a metadata block.
//!
//! Rows are `observations`, `next_observations`, `actions`, `rewards`, `terminals` (the step
//! ended in an unhealthy state: its successor has value zero), `timeouts` (the episode was cut
//! without a terminal state: by the 1000-step limit, or by the end of a policy's share of the
//! data), `infos/qpos` and `infos/qvel` (the simulator state of the row's observation, in
//! `f64`) and `infos/policy` (the index of the policy that acted). A row is never both terminal
//! and a timeout: an unhealthy state on the 1000th step is terminal. Observations, actions and
//! rewards are `f32`.

use std::collections::HashMap;
use std::path::Path;

use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};

use super::DatasetError;
use crate::io::{sha256_hex, write_atomic};

/// Value of the `format` metadata key.
pub const LOCOMOTION_FORMAT: &str = "g2sd-locomotion-dataset/1";

/// One policy's share of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyShare {
    /// A label, the policy file's stem (`medium`, `expert`).
    pub label: String,
    /// The policy file's content hash.
    pub policy_hash: String,
    /// Environment steps of training behind the policy.
    pub policy_step: usize,
    /// Rows collected with it.
    pub rows: usize,
    /// Episodes that ended by termination or the time limit (not cut by the end of the share).
    pub complete_episodes: usize,
    /// Mean return of those episodes (none without a complete episode).
    pub mean_return: Option<f64>,
    /// Mean normalised score of those episodes.
    pub mean_score: Option<f64>,
    /// 95 % Student-t interval of that mean (zero width for a single episode).
    pub score_interval: Option<(f64, f64)>,
}

/// What produced a locomotion dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocomotionMeta {
    /// gymnasium's id of the task (`Hopper-v4`, `Walker2d-v4`).
    pub env: String,
    /// Seed of the reset and action-noise streams.
    pub seed: u64,
    /// Standard deviation of the Gaussian noise added to the policies' actions.
    pub action_noise: f64,
    /// The policies, in row order.
    pub policies: Vec<PolicyShare>,
    /// The code version that wrote the file.
    pub code_version: String,
    /// SHA-256 of the tensor contents.
    pub content_hash: String,
}

/// A locomotion dataset in memory, row-major flat arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct LocomotionDataset {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Width of qpos and of qvel.
    pub nq: usize,
    /// `N × obs_dim`.
    pub observations: Vec<f32>,
    /// `N × obs_dim`, the observation after the row's step.
    pub next_observations: Vec<f32>,
    /// `N × act_dim`, as passed to the environment.
    pub actions: Vec<f32>,
    /// `N` rewards.
    pub rewards: Vec<f32>,
    /// `N` terminal flags.
    pub terminals: Vec<bool>,
    /// `N` timeout flags.
    pub timeouts: Vec<bool>,
    /// `N × nq` simulator positions of the row's observation.
    pub qpos: Vec<f64>,
    /// `N × nq` simulator velocities (unclipped).
    pub qvel: Vec<f64>,
    /// `N` policy indices into `meta.policies`.
    pub policy: Vec<u8>,
    /// Provenance.
    pub meta: LocomotionMeta,
}

fn le<T: Copy, const W: usize>(v: &[T], f: impl Fn(T) -> [u8; W]) -> Vec<u8> {
    v.iter().flat_map(|&x| f(x)).collect()
}

impl LocomotionDataset {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the dataset has no rows.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Checks that every array has `len()` rows of its width and that no row is both terminal and
    /// a timeout.
    ///
    /// # Errors
    /// A message naming the first inconsistent array.
    pub fn check(&self) -> Result<(), String> {
        let n = self.len();
        let widths = [
            ("observations", self.observations.len(), self.obs_dim),
            (
                "next_observations",
                self.next_observations.len(),
                self.obs_dim,
            ),
            ("actions", self.actions.len(), self.act_dim),
            ("terminals", self.terminals.len(), 1),
            ("timeouts", self.timeouts.len(), 1),
            ("infos/qpos", self.qpos.len(), self.nq),
            ("infos/qvel", self.qvel.len(), self.nq),
            ("infos/policy", self.policy.len(), 1),
        ];
        if let Some((name, len, w)) = widths.iter().find(|(_, len, w)| *len != n * w) {
            return Err(format!("{name} has {len} values, expected {n} rows × {w}"));
        }
        if let Some(i) = (0..n).find(|&i| self.terminals[i] && self.timeouts[i]) {
            return Err(format!("row {i} is both terminal and a timeout"));
        }
        if let Some(&p) = self
            .policy
            .iter()
            .find(|&&p| usize::from(p) >= self.meta.policies.len())
        {
            return Err(format!(
                "policy index {p} but the metadata lists {} policies",
                self.meta.policies.len()
            ));
        }
        Ok(())
    }

    /// Observation of row `i`.
    pub fn observation(&self, i: usize) -> &[f32] {
        &self.observations[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    fn tensor_bytes(&self) -> Vec<(&'static str, Dtype, Vec<usize>, Vec<u8>)> {
        let n = self.len();
        let (o, a, q) = (self.obs_dim, self.act_dim, self.nq);
        let f32s = |v: &[f32]| le(v, f32::to_le_bytes);
        let f64s = |v: &[f64]| le(v, f64::to_le_bytes);
        let bools = |v: &[bool]| v.iter().map(|&b| u8::from(b)).collect::<Vec<u8>>();
        vec![
            (
                "observations",
                Dtype::F32,
                vec![n, o],
                f32s(&self.observations),
            ),
            (
                "next_observations",
                Dtype::F32,
                vec![n, o],
                f32s(&self.next_observations),
            ),
            ("actions", Dtype::F32, vec![n, a], f32s(&self.actions)),
            ("rewards", Dtype::F32, vec![n], f32s(&self.rewards)),
            ("terminals", Dtype::BOOL, vec![n], bools(&self.terminals)),
            ("timeouts", Dtype::BOOL, vec![n], bools(&self.timeouts)),
            ("infos/qpos", Dtype::F64, vec![n, q], f64s(&self.qpos)),
            ("infos/qvel", Dtype::F64, vec![n, q], f64s(&self.qvel)),
            ("infos/policy", Dtype::U8, vec![n], self.policy.clone()),
        ]
    }

    /// The content hash over every tensor, in a fixed order, with its shape.
    pub fn compute_hash(&self) -> String {
        let parts: Vec<Vec<u8>> = self
            .tensor_bytes()
            .into_iter()
            .map(|(name, _, shape, bytes)| {
                let mut b = name.as_bytes().to_vec();
                b.extend(shape.iter().flat_map(|&d| (d as u64).to_le_bytes()));
                b.extend(bytes);
                b
            })
            .collect();
        sha256_hex(parts.iter().map(Vec::as_slice))
    }

    /// Sets the code version and content hash, checks the arrays, and writes the file
    /// atomically.
    ///
    /// # Errors
    /// [`DatasetError::Format`] for inconsistent arrays, [`DatasetError::Io`] if writing fails.
    pub fn save(&mut self, path: &Path) -> Result<(), DatasetError> {
        let shown = path.display().to_string();
        let fail = |message: String| DatasetError::Format {
            path: shown.clone(),
            message,
        };
        self.check().map_err(&fail)?;
        self.meta.code_version = crate::io::code_version();
        self.meta.content_hash = self.compute_hash();
        let tensors = self.tensor_bytes();
        let views = tensors
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                TensorView::new(*dtype, shape.clone(), bytes).map(|v| (name.to_string(), v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| fail(format!("cannot build tensors: {e}")))?;
        let meta = HashMap::from([
            ("format".to_string(), LOCOMOTION_FORMAT.to_string()),
            (
                "g2sd".to_string(),
                serde_json::to_string(&self.meta).expect("metadata serialises"),
            ),
            ("obs_dim".to_string(), self.obs_dim.to_string()),
            ("act_dim".to_string(), self.act_dim.to_string()),
            ("nq".to_string(), self.nq.to_string()),
        ]);
        let bytes = safetensors::serialize(views, Some(meta))
            .map_err(|e| fail(format!("cannot serialise: {e}")))?;
        write_atomic(path, &bytes).map_err(|e| DatasetError::Io {
            path: shown.clone(),
            source: e,
        })
    }

    /// Reads a dataset and checks its metadata, shapes and content hash.
    ///
    /// # Errors
    /// [`DatasetError::Format`] for a truncated or foreign file, missing or misshapen tensors, or
    /// a content hash that does not match the metadata.
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        let shown = path.display().to_string();
        let fail = |message: String| DatasetError::Format {
            path: shown.clone(),
            message,
        };
        let remake = "make it again with `g2sd dataset locomotion`";
        let bytes = std::fs::read(path).map_err(|e| fail(format!("cannot read: {e}")))?;
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| {
            fail(format!(
                "not a readable safetensors file ({e}); it may be truncated: {remake}"
            ))
        })?;
        let info = header.metadata().clone().unwrap_or_default();
        if info.get("format").map(String::as_str) != Some(LOCOMOTION_FORMAT) {
            return Err(fail(format!(
                "metadata format is {:?}, expected {LOCOMOTION_FORMAT:?}: this is not a g2sd locomotion dataset",
                info.get("format")
            )));
        }
        let number = |key: &str| -> Result<usize, DatasetError> {
            info.get(key)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| fail(format!("metadata {key:?} is missing or not a number")))
        };
        let (obs_dim, act_dim, nq) = (number("obs_dim")?, number("act_dim")?, number("nq")?);
        let meta: LocomotionMeta = info
            .get("g2sd")
            .and_then(|m| serde_json::from_str(m).ok())
            .ok_or_else(|| fail("metadata block `g2sd` is missing or malformed".into()))?;
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| fail(format!("damaged tensor data ({e}); {remake}")))?;
        let rows = st
            .tensor("rewards")
            .map_err(|_| fail("tensor \"rewards\" is missing".into()))?
            .shape()
            .first()
            .copied()
            .unwrap_or(0);
        let get = |name: &str, dtype: Dtype, width: usize| -> Result<Vec<u8>, DatasetError> {
            let view = st
                .tensor(name)
                .map_err(|_| fail(format!("tensor {name:?} is missing")))?;
            let shape = view.shape();
            let ok_shape =
                shape.first() == Some(&rows) && shape.iter().skip(1).product::<usize>() == width;
            if view.dtype() != dtype || !ok_shape {
                return Err(fail(format!(
                    "tensor {name:?} is {:?} {shape:?}, expected {dtype:?} with {rows} rows × {width}",
                    view.dtype()
                )));
            }
            Ok(view.data().to_vec())
        };
        let f32s = |b: Vec<u8>| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect()
        };
        let f64s = |b: Vec<u8>| -> Vec<f64> {
            b.chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()
        };
        let bools = |b: Vec<u8>| -> Vec<bool> { b.into_iter().map(|x| x != 0).collect() };
        let data = Self {
            obs_dim,
            act_dim,
            nq,
            observations: f32s(get("observations", Dtype::F32, obs_dim)?),
            next_observations: f32s(get("next_observations", Dtype::F32, obs_dim)?),
            actions: f32s(get("actions", Dtype::F32, act_dim)?),
            rewards: f32s(get("rewards", Dtype::F32, 1)?),
            terminals: bools(get("terminals", Dtype::BOOL, 1)?),
            timeouts: bools(get("timeouts", Dtype::BOOL, 1)?),
            qpos: f64s(get("infos/qpos", Dtype::F64, nq)?),
            qvel: f64s(get("infos/qvel", Dtype::F64, nq)?),
            policy: get("infos/policy", Dtype::U8, 1)?,
            meta,
        };
        let hash = data.compute_hash();
        if hash != data.meta.content_hash {
            return Err(fail(format!(
                "content hash {hash} does not match the recorded {}: the file was modified or damaged; {remake}",
                data.meta.content_hash
            )));
        }
        data.check().map_err(&fail)?;
        Ok(data)
    }
}
