//! File helpers shared by every stage: atomic writes and content hashes.

use std::io::Write;
use std::path::Path;

use sha2::{Digest, Sha256};

/// Writes `bytes` to `path` atomically: into a temporary file beside it, flushed to disk, then
/// renamed over `path`. A crash or error leaves either the old file or the new one, never a part.
///
/// # Errors
/// Any I/O error; the temporary file is removed on failure.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Lower-case hex SHA-256 of a sequence of byte slices, each prefixed by its length so that
/// different splits of the same bytes hash differently.
pub fn sha256_hex<'a>(parts: impl IntoIterator<Item = &'a [u8]>) -> String {
    let mut hasher = Sha256::new();
    for part in parts {
        hasher.update((part.len() as u64).to_le_bytes());
        hasher.update(part);
    }
    hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The code version recorded in every file g2sd writes: the package version and, when built
/// from a git checkout, the commit.
pub fn code_version() -> String {
    match option_env!("G2SD_GIT_COMMIT") {
        Some(commit) if !commit.is_empty() => {
            format!("{} ({commit})", env!("CARGO_PKG_VERSION"))
        }
        _ => env!("CARGO_PKG_VERSION").to_string(),
    }
}

/// Named flat `f32` tensors: `(name, shape, values)`, the content of every g2sd checkpoint.
pub type NamedF32 = Vec<(String, Vec<usize>, Vec<f32>)>;

/// Serialises named `f32` tensors and string metadata into safetensors bytes.
///
/// # Errors
/// A message when a shape does not match its values.
pub fn f32_safetensors(
    tensors: &NamedF32,
    meta: std::collections::HashMap<String, String>,
) -> Result<Vec<u8>, String> {
    use safetensors::{Dtype, tensor::TensorView};
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((n, shape, _), b)| {
            TensorView::new(Dtype::F32, shape.clone(), b).map(|v| (n.clone(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
    safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
}

/// Parses safetensors bytes holding only `f32` tensors, checking that the metadata's `format` is
/// `format`; returns the metadata and the tensors in file order. `retrain` ends the messages about
/// truncated files (how to make the file again).
///
/// # Errors
/// A message for a truncated or damaged file, another format, or a non-`f32` tensor.
pub fn read_f32_safetensors(
    bytes: &[u8],
    format: &str,
    retrain: &str,
) -> Result<(std::collections::HashMap<String, String>, NamedF32), String> {
    use safetensors::{Dtype, SafeTensors};
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| {
        format!("not a readable safetensors file ({e}); it may be truncated: {retrain}")
    })?;
    let meta = header.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(format) {
        return Err(format!(
            "metadata format is {:?}, expected {format:?}: not this kind of g2sd file",
            meta.get("format")
        ));
    }
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| format!("damaged tensor data ({e}); it may be truncated: {retrain}"))?;
    let mut tensors = Vec::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(format!(
                "tensor {name:?} is {:?}, expected F32",
                view.dtype()
            ));
        }
        let data: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        tensors.push((name, view.shape().to_vec(), data));
    }
    Ok((meta, tensors))
}

/// The content hash of a checkpoint: SHA-256 over every metadata entry but `content_hash` and
/// `code_version` (sorted by key) and every tensor (sorted by name, with its shape), so a changed
/// weight or setting is detected on load while a rebuilt program leaves identical files' hashes
/// alone.
pub fn checkpoint_hash(
    meta: &std::collections::HashMap<String, String>,
    tensors: &NamedF32,
) -> String {
    let sorted: std::collections::BTreeMap<&String, &String> = meta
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

/// Writes tensors and metadata atomically as safetensors, adding the [`checkpoint_hash`] and the
/// code version; returns the hash.
///
/// # Errors
/// A message when serialising or writing fails.
pub fn write_checkpoint(
    path: &Path,
    mut meta: std::collections::HashMap<String, String>,
    tensors: &NamedF32,
) -> Result<String, String> {
    let hash = checkpoint_hash(&meta, tensors);
    meta.insert("content_hash".into(), hash.clone());
    meta.insert("code_version".into(), code_version());
    let out = f32_safetensors(tensors, meta)?;
    write_atomic(path, &out).map_err(|e| format!("cannot write: {e}"))?;
    Ok(hash)
}

/// Reads a file written by [`write_checkpoint`], checking its format and content hash; `remake`
/// ends the messages (how to make the file again).
///
/// # Errors
/// A message for an unreadable, truncated, foreign or modified file.
pub fn read_checkpoint(
    path: &Path,
    format: &str,
    remake: &str,
) -> Result<(std::collections::HashMap<String, String>, NamedF32), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    let (meta, tensors) = read_f32_safetensors(&bytes, format, remake)?;
    let hash = checkpoint_hash(&meta, &tensors);
    if meta.get("content_hash") != Some(&hash) {
        return Err(format!(
            "content hash {hash} does not match the recorded {:?}: the file was modified; {remake}",
            meta.get("content_hash")
        ));
    }
    Ok((meta, tensors))
}

/// A checkpoint metadata entry parsed as JSON.
///
/// # Errors
/// A message naming a missing or unparsable entry.
pub fn meta_json<T: serde::de::DeserializeOwned>(
    meta: &std::collections::HashMap<String, String>,
    key: &str,
) -> Result<T, String> {
    let text = meta
        .get(key)
        .ok_or_else(|| format!("metadata {key:?} is missing"))?;
    serde_json::from_str(text).map_err(|e| format!("metadata {key:?}: {e}"))
}

/// The processor's name from `/proc/cpuinfo`, or `unknown`: recorded with every benchmark and
/// report so figures name the machine that produced them.
pub fn machine_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_the_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_atomic(&p, b"first version, long").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        let leftovers = std::fs::read_dir(dir.path()).unwrap().count();
        assert_eq!(leftovers, 1);
    }

    #[test]
    fn hash_depends_on_the_split() {
        assert_ne!(
            sha256_hex([&b"ab"[..], b"c"]),
            sha256_hex([&b"a"[..], b"bc"])
        );
        assert_eq!(sha256_hex([&b"x"[..]]).len(), 64);
    }
}
