//! The dataset file: safetensors with D4RL's key names and a metadata block.

use std::collections::HashMap;
use std::path::Path;

use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};

use super::DatasetError;
use crate::io::{sha256_hex, write_atomic};

/// Value of the `format` metadata key.
pub const DATASET_FORMAT: &str = "g2sd-maze2d-dataset/1";

/// What produced a dataset, stored in the file's metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// Seed of the generator.
    pub seed: u64,
    /// Rows generated.
    pub steps: usize,
    /// Standard deviation of the Gaussian action noise.
    pub action_noise: f64,
    /// The layout (`large`, `medium`, `umaze`).
    pub layout: String,
    /// Whether D4RL's stale-observation quirk was reproduced.
    pub stale_observation: bool,
    /// The contact model, `D` and margin.
    pub contact_model: String,
    /// The code version that wrote the file.
    pub code_version: String,
    /// SHA-256 of the tensor contents: downstream files record it to detect a dataset swap.
    pub content_hash: String,
}

/// A dataset in memory, row-major flat arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// `N × 4` observations `(x, y, vx, vy)`.
    pub observations: Vec<f32>,
    /// `N × 2` actions.
    pub actions: Vec<f32>,
    /// `N` sparse rewards of the row's own observation.
    pub rewards: Vec<f32>,
    /// `N` terminal flags (always false for Maze2D).
    pub terminals: Vec<bool>,
    /// `N` goal-reached / time-limit flags (the controller's `done`).
    pub timeouts: Vec<bool>,
    /// `N × 2` the goal being chased.
    pub goals: Vec<f32>,
    /// `N × 2` true simulator positions.
    pub qpos: Vec<f32>,
    /// `N × 2` true simulator velocities.
    pub qvel: Vec<f32>,
    /// `N` wall contacts detected in the step taken from the row.
    pub contacts: Vec<u8>,
    /// Provenance.
    pub meta: DatasetMeta,
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn bool_bytes(v: &[bool]) -> Vec<u8> {
    v.iter().map(|&b| u8::from(b)).collect()
}

impl Dataset {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the dataset has no rows.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Observation of row `i`.
    pub fn observation(&self, i: usize) -> [f32; 4] {
        let o = &self.observations[4 * i..4 * i + 4];
        [o[0], o[1], o[2], o[3]]
    }

    /// Action of row `i`.
    pub fn action(&self, i: usize) -> [f32; 2] {
        [self.actions[2 * i], self.actions[2 * i + 1]]
    }

    /// Up to `n` observed positions, evenly spaced over the rows (for pictures).
    pub fn sample_positions(&self, n: usize) -> Vec<[f64; 2]> {
        let len = self.len();
        let n = n.min(len);
        (0..n)
            .map(|k| {
                let i = k * len / n.max(1);
                [
                    self.observations[4 * i] as f64,
                    self.observations[4 * i + 1] as f64,
                ]
            })
            .collect()
    }

    /// The goal segments: half-open row ranges, each ending at (and including) a `timeouts` row.
    /// Rows after the last flag form a final, unfinished segment.
    pub fn segments(&self) -> Vec<std::ops::Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for (i, &done) in self.timeouts.iter().enumerate() {
            if done {
                out.push(start..i + 1);
                start = i + 1;
            }
        }
        if start < self.len() {
            out.push(start..self.len());
        }
        out
    }

    /// The content hash over every tensor, in a fixed order.
    pub fn compute_hash(&self) -> String {
        let parts = self.tensor_bytes();
        sha256_hex(parts.iter().map(|(_, _, _, b)| b.as_slice()))
    }

    fn tensor_bytes(&self) -> Vec<(&'static str, Dtype, Vec<usize>, Vec<u8>)> {
        let n = self.len();
        vec![
            (
                "observations",
                Dtype::F32,
                vec![n, 4],
                f32_bytes(&self.observations),
            ),
            ("actions", Dtype::F32, vec![n, 2], f32_bytes(&self.actions)),
            ("rewards", Dtype::F32, vec![n], f32_bytes(&self.rewards)),
            (
                "terminals",
                Dtype::BOOL,
                vec![n],
                bool_bytes(&self.terminals),
            ),
            ("timeouts", Dtype::BOOL, vec![n], bool_bytes(&self.timeouts)),
            ("infos/goal", Dtype::F32, vec![n, 2], f32_bytes(&self.goals)),
            ("infos/qpos", Dtype::F32, vec![n, 2], f32_bytes(&self.qpos)),
            ("infos/qvel", Dtype::F32, vec![n, 2], f32_bytes(&self.qvel)),
            ("infos/contacts", Dtype::U8, vec![n], self.contacts.clone()),
        ]
    }

    /// Writes the dataset atomically.
    ///
    /// # Errors
    /// [`DatasetError::Io`] or a serialisation failure.
    pub fn save(&self, path: &Path) -> Result<(), DatasetError> {
        let shown = path.display().to_string();
        let tensors = self.tensor_bytes();
        let views = tensors
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                TensorView::new(*dtype, shape.clone(), bytes).map(|v| (name.to_string(), v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| DatasetError::Format {
                path: shown.clone(),
                message: format!("cannot build tensors: {e}"),
            })?;
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), DATASET_FORMAT.to_string());
        meta.insert(
            "g2sd".to_string(),
            serde_json::to_string(&self.meta).expect("metadata serialises"),
        );
        let bytes =
            safetensors::serialize(views, Some(meta)).map_err(|e| DatasetError::Format {
                path: shown.clone(),
                message: format!("cannot serialise: {e}"),
            })?;
        write_atomic(path, &bytes).map_err(|e| DatasetError::Io {
            path: shown,
            source: e,
        })
    }

    /// Reads a dataset and checks its metadata and content hash.
    ///
    /// # Errors
    /// [`DatasetError::Format`] for a truncated or foreign file, missing tensors, inconsistent
    /// lengths, or a content hash that does not match the metadata.
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        let shown = path.display().to_string();
        let fail = |message: String| DatasetError::Format {
            path: shown.clone(),
            message,
        };
        let bytes = std::fs::read(path).map_err(|e| DatasetError::Io {
            path: shown.clone(),
            source: e,
        })?;
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| {
            fail(format!(
                "not a readable safetensors file ({e}); it may be truncated: regenerate it with `g2sd dataset generate`"
            ))
        })?;
        let info = header.metadata().clone().unwrap_or_default();
        if info.get("format").map(String::as_str) != Some(DATASET_FORMAT) {
            return Err(fail(format!(
                "metadata format is {:?}, expected {DATASET_FORMAT:?}: this is not a g2sd Maze2D dataset",
                info.get("format")
            )));
        }
        let meta: DatasetMeta = info
            .get("g2sd")
            .and_then(|m| serde_json::from_str(m).ok())
            .ok_or_else(|| fail("metadata block `g2sd` is missing or malformed".into()))?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| {
            fail(format!(
                "damaged tensor data ({e}); regenerate it with `g2sd dataset generate`"
            ))
        })?;
        let get = |name: &str, dtype: Dtype, width: usize| -> Result<Vec<u8>, DatasetError> {
            let view = st
                .tensor(name)
                .map_err(|_| fail(format!("tensor {name:?} is missing")))?;
            let shape = view.shape();
            let ok_shape = shape.first() == Some(&meta.steps)
                && shape.iter().skip(1).product::<usize>() == width;
            if view.dtype() != dtype || !ok_shape {
                return Err(fail(format!(
                    "tensor {name:?} is {:?} {:?}, expected {dtype:?} with {} rows × {width}",
                    view.dtype(),
                    shape,
                    meta.steps
                )));
            }
            Ok(view.data().to_vec())
        };
        let f32s = |b: Vec<u8>| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        let bools = |b: Vec<u8>| -> Vec<bool> { b.into_iter().map(|x| x != 0).collect() };
        let data = Dataset {
            observations: f32s(get("observations", Dtype::F32, 4)?),
            actions: f32s(get("actions", Dtype::F32, 2)?),
            rewards: f32s(get("rewards", Dtype::F32, 1)?),
            terminals: bools(get("terminals", Dtype::BOOL, 1)?),
            timeouts: bools(get("timeouts", Dtype::BOOL, 1)?),
            goals: f32s(get("infos/goal", Dtype::F32, 2)?),
            qpos: f32s(get("infos/qpos", Dtype::F32, 2)?),
            qvel: f32s(get("infos/qvel", Dtype::F32, 2)?),
            contacts: get("infos/contacts", Dtype::U8, 1)?,
            meta,
        };
        let hash = data.compute_hash();
        if hash != data.meta.content_hash {
            return Err(fail(format!(
                "content hash {hash} does not match the recorded {}: the file was modified or damaged",
                data.meta.content_hash
            )));
        }
        Ok(data)
    }
}
