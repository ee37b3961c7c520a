//! The file helpers of the `rl` checkpoints: safetensors of `f32` tensors with string metadata, a
//! content hash over both, atomic writes.
//!
//! The content hash is SHA-256 over every metadata entry but the hash itself and the code version
//! (sorted by key) and every tensor (sorted by name, with its shape), so a changed weight or
//! setting is detected on load while a rebuilt program leaves the hash of identical files alone.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Device, Tensor};

use super::RlError;
use crate::io::{NamedF32, sha256_hex, write_atomic};
use crate::nn::{ParamSpec, ParamStore};

pub(crate) fn fail(path: &Path, message: impl Into<String>) -> RlError {
    RlError::File {
        path: path.display().to_string(),
        message: message.into(),
    }
}

fn content_hash(meta: &HashMap<String, String>, tensors: &NamedF32) -> String {
    let sorted: BTreeMap<&String, &String> = meta
        .iter()
        .filter(|(k, _)| k.as_str() != "content_hash" && k.as_str() != "code_version")
        .collect();
    let head = serde_json::to_vec(&sorted).expect("string maps serialise");
    let mut order: Vec<&(String, Vec<usize>, Vec<f32>)> = tensors.iter().collect();
    order.sort_by(|a, b| a.0.cmp(&b.0));
    let bytes: Vec<Vec<u8>> = order
        .iter()
        .map(|(n, shape, v)| {
            let mut b = n.as_bytes().to_vec();
            b.extend(shape.iter().flat_map(|&d| (d as u64).to_le_bytes()));
            b.extend(v.iter().flat_map(|x| x.to_le_bytes()));
            b
        })
        .collect();
    sha256_hex(std::iter::once(head.as_slice()).chain(bytes.iter().map(Vec::as_slice)))
}

/// Writes tensors and metadata atomically, adding the content hash and code version; returns the
/// hash.
pub(crate) fn write_file(
    path: &Path,
    mut meta: HashMap<String, String>,
    tensors: &NamedF32,
) -> Result<String, RlError> {
    let hash = content_hash(&meta, tensors);
    meta.insert("content_hash".into(), hash.clone());
    meta.insert("code_version".into(), crate::io::code_version());
    let bytes = crate::io::f32_safetensors(tensors, meta).map_err(|e| fail(path, e))?;
    write_atomic(path, &bytes).map_err(|e| fail(path, format!("cannot write: {e}")))?;
    Ok(hash)
}

/// Reads a file written by [`write_file`], checking its format and content hash; `remake` says
/// how to make the file again.
pub(crate) fn read_file(
    path: &Path,
    format: &str,
    remake: &str,
) -> Result<(HashMap<String, String>, NamedF32), RlError> {
    let bytes = std::fs::read(path).map_err(|e| fail(path, format!("cannot read: {e}")))?;
    let (meta, tensors) =
        crate::io::read_f32_safetensors(&bytes, format, remake).map_err(|e| fail(path, e))?;
    let hash = content_hash(&meta, &tensors);
    if meta.get("content_hash") != Some(&hash) {
        return Err(fail(
            path,
            format!(
                "content hash {hash} does not match the recorded {:?}: the file was modified; {remake}",
                meta.get("content_hash")
            ),
        ));
    }
    Ok((meta, tensors))
}

/// A metadata entry parsed as JSON.
pub(crate) fn meta_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    meta: &HashMap<String, String>,
    key: &str,
) -> Result<T, RlError> {
    let text = meta
        .get(key)
        .ok_or_else(|| fail(path, format!("metadata {key:?} is missing")))?;
    serde_json::from_str(text).map_err(|e| fail(path, format!("metadata {key:?}: {e}")))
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
