//! Merging the shards of one `eval` run (`g2sd eval --shard K/N --json F`, then `g2sd merge`):
//! the merged file is the one-process run's, episodes and rows in episode order, summaries
//! recomputed from the rows. The Monte-Carlo shards are the theory crate's
//! (`g2sd_monte_carlo::shards`).

use super::{EpisodeResult, summarize};

/// Why a set of `eval` files is not the shards of one run.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    /// A file without a `shard` block.
    #[error("{0}: not a sharded `eval --json` file (no `shard`); run eval with --shard K/N")]
    NotSharded(String),
    /// Two files of different runs.
    #[error(
        "{first} and {other} are shards of different eval runs (scene, seed, episodes, methods \
         or models differ); merge the shards of one run"
    )]
    DifferentRuns {
        /// The first file.
        first: String,
        /// The one that differs.
        other: String,
    },
    /// Shards missing or repeated, or episodes not each once.
    #[error("{0}")]
    ShardSet(String),
    /// A method's rows that do not parse.
    #[error("the rows of {method} in {file}: {message}")]
    Rows {
        /// The method.
        method: String,
        /// The file.
        file: String,
        /// The parser's message.
        message: String,
    },
}

/// Merges the `--json` files of the shards of one `eval` run into the one-process run's file:
/// episodes and rows in episode order, summaries recomputed from the rows, infeasible episodes
/// and certificate tallies combined. The planning times are those the shards measured.
///
/// # Errors
/// Files of different runs (scene, seed, episode count, methods, models) or an incomplete set.
pub fn merge_eval(files: &[(String, serde_json::Value)]) -> Result<serde_json::Value, MergeError> {
    let shard_of = |path: &str, v: &serde_json::Value| -> Result<(u64, u64, u64), MergeError> {
        let s = &v["shard"];
        match (
            s["shard"]["index"].as_u64(),
            s["shard"]["count"].as_u64(),
            s["episodes_total"].as_u64(),
        ) {
            (Some(i), Some(n), Some(t)) => Ok((i, n, t)),
            _ => Err(MergeError::NotSharded(path.to_string())),
        }
    };
    let (first_path, first) = &files[0];
    let (_, count, total) = shard_of(first_path, first)?;
    let key = |v: &serde_json::Value| {
        let mut k = v.clone();
        for f in ["shard", "episodes", "feasibility", "results"] {
            k.as_object_mut().map(|o| o.remove(f));
        }
        let methods: Vec<serde_json::Value> = v["results"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|r| r["summary"]["method"].clone())
            .collect();
        (k, methods)
    };
    let reference = key(first);
    let mut indices = Vec::new();
    for (path, v) in files {
        let (i, n, t) = shard_of(path, v)?;
        if n != count || t != total || key(v) != reference {
            return Err(MergeError::DifferentRuns {
                first: first_path.clone(),
                other: path.clone(),
            });
        }
        indices.push(i);
    }
    indices.sort_unstable();
    if indices != (0..count).collect::<Vec<_>>() {
        return Err(MergeError::ShardSet(format!(
            "shards {indices:?} given, but the run has shards 0..{count}: each exactly once"
        )));
    }
    let mut out = first.clone();
    let obj = out.as_object_mut().expect("an object");
    obj.remove("shard");
    let mut episodes: Vec<serde_json::Value> = files
        .iter()
        .flat_map(|(_, v)| v["episodes"].as_array().cloned().unwrap_or_default())
        .collect();
    episodes.sort_by_key(|e| e["index"].as_u64());
    if episodes.len() as u64 != total
        || episodes
            .iter()
            .enumerate()
            .any(|(i, e)| e["index"].as_u64() != Some(i as u64))
    {
        return Err(MergeError::ShardSet(format!(
            "the shards hold {} episodes, not episodes 0..{total} each once",
            episodes.len()
        )));
    }
    obj.insert("episodes".into(), serde_json::Value::Array(episodes));
    let mut infeasible: Vec<u64> = files
        .iter()
        .flat_map(|(_, v)| {
            v["feasibility"]["infeasible"]
                .as_array()
                .cloned()
                .unwrap_or_default()
        })
        .filter_map(|x| x.as_u64())
        .collect();
    infeasible.sort_unstable();
    obj["feasibility"]["infeasible"] = serde_json::json!(infeasible);
    let scene = first["scene"]["name"].as_str().unwrap_or("?").to_string();
    let methods = reference.1.len();
    let mut results = Vec::with_capacity(methods);
    for m in 0..methods {
        let name = first["results"][m]["summary"]["method"]
            .as_str()
            .unwrap_or("?")
            .to_string();
        let mut rows: Vec<EpisodeResult> = Vec::new();
        for (path, v) in files {
            let part: Vec<EpisodeResult> = serde_json::from_value(v["results"][m]["rows"].clone())
                .map_err(|e| MergeError::Rows {
                    method: name.clone(),
                    file: path.clone(),
                    message: e.to_string(),
                })?;
            rows.extend(part);
        }
        rows.sort_by_key(|r| r.episode.index);
        let mut r = serde_json::json!({
            "summary": summarize(&name, &scene, &rows),
            "rows": rows,
        });
        if first["results"][m].get("certificates").is_some() {
            let (mut checked, mut valid) = (0u64, 0u64);
            let mut claims = std::collections::BTreeMap::<String, u64>::new();
            let mut failed = Vec::new();
            for (_, v) in files {
                let c = &v["results"][m]["certificates"];
                checked += c["checked"].as_u64().unwrap_or(0);
                valid += c["valid"].as_u64().unwrap_or(0);
                for (k, n) in c["failed_claims"].as_object().into_iter().flatten() {
                    *claims.entry(k.clone()).or_default() += n.as_u64().unwrap_or(0);
                }
                failed.extend(c["failed"].as_array().cloned().unwrap_or_default());
            }
            failed.sort_by_key(|f| f[0].as_u64());
            r["certificates"] = serde_json::json!({
                "checked": checked, "valid": valid, "failed_claims": claims, "failed": failed
            });
        }
        results.push(r);
    }
    obj.insert("results".into(), serde_json::Value::Array(results));
    Ok(out)
}
