//! The file helpers of the `rl` checkpoints: safetensors of `f32` tensors with string metadata, the
//! project's checkpoint hash over both ([`crate::io::checkpoint_hash`]), atomic writes.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};

use super::RlError;
use crate::io::NamedF32;
use crate::nn::{ParamSpec, ParamStore};

pub(crate) fn fail(path: &Path, message: impl Into<String>) -> RlError {
    RlError::File {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// Writes tensors and metadata atomically, adding the content hash and code version; returns the
/// hash.
pub(crate) fn write_file(
    path: &Path,
    meta: HashMap<String, String>,
    tensors: &NamedF32,
) -> Result<String, RlError> {
    crate::io::write_checkpoint(path, meta, tensors).map_err(|e| fail(path, e))
}

/// Reads a file written by [`write_file`], checking its format and content hash; `remake` says
/// how to make the file again.
pub(crate) fn read_file(
    path: &Path,
    format: &str,
    remake: &str,
) -> Result<(HashMap<String, String>, NamedF32), RlError> {
    crate::io::read_checkpoint(path, format, remake).map_err(|e| fail(path, e))
}

/// A metadata entry parsed as JSON.
pub(crate) fn meta_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    meta: &HashMap<String, String>,
    key: &str,
) -> Result<T, RlError> {
    crate::io::meta_json(meta, key).map_err(|e| fail(path, e))
}

/// Named flat copies of a store's values, each name prefixed by `prefix`.
pub(crate) fn named(store: &ParamStore, prefix: &str) -> Result<NamedF32, RlError> {
    store
        .names()
        .iter()
        .zip(store.vars())
        .map(|(n, v)| {
            Ok((
                format!("{prefix}{n}"),
                v.dims().to_vec(),
                v.as_tensor().flatten_all()?.to_vec1::<f32>()?,
            ))
        })
        .collect()
}

/// Takes the tensors whose names start with `prefix` out of `tensors`, prefix removed.
pub(crate) fn take_prefixed(tensors: &mut NamedF32, prefix: &str) -> NamedF32 {
    let (mine, rest): (NamedF32, NamedF32) = std::mem::take(tensors)
        .into_iter()
        .partition(|(n, _, _)| n.starts_with(prefix));
    *tensors = rest;
    mine.into_iter()
        .map(|(n, s, v)| (n[prefix.len()..].to_string(), s, v))
        .collect()
}

/// A parameter store holding exactly `specs`, from named flat tensors.
pub(crate) fn store_from(
    path: &Path,
    specs: &[ParamSpec],
    tensors: NamedF32,
) -> Result<ParamStore, RlError> {
    let map = tensors
        .into_iter()
        .map(|(n, shape, v)| Ok((n, Tensor::from_vec(v, shape.as_slice(), &Device::Cpu)?)))
        .collect::<Result<HashMap<_, _>, RlError>>()?;
    ParamStore::from_map(specs, map).map_err(|e| fail(path, e.to_string()))
}
