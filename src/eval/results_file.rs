//! The `g2sd-eval/1` results file of `g2sd eval --json`, read back: its table re-rendered from
//! one or several files of the same scene and episodes (`eval --render`, `merge`), one method's
//! rows for a paired comparison (`compare`), and the markdown `eval` prints for a run.

use std::path::{Path, PathBuf};

use serde_json::Value;

use super::benchmark::{Feasibility, MethodResults};
use super::table::{feasibility_note, table1_markdown};
use super::{EpisodeResult, Summary};

/// The format tag of a results file.
pub const EVAL_FORMAT: &str = "g2sd-eval/1";

/// Why a results file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ResultsFileError {
    /// The file cannot be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not JSON.
    #[error("parsing {path}: {source}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// A JSON file of another kind.
    #[error("{0} is not an `eval --json` results file")]
    NotEval(String),
    /// Two files of different scenes or episode sets.
    #[error(
        "{first} and {other} were run on different scenes or episode sets; merge only runs of \
         the same `--scene`, `--episodes` and `--seed`"
    )]
    Mixed {
        /// The first file.
        first: String,
        /// The one that differs.
        other: String,
    },
    /// No file given.
    #[error("--render needs at least one results file")]
    Empty,
    /// A method the file does not hold.
    #[error("{path} has no method {method:?}; it has {names:?}")]
    NoMethod {
        /// The file.
        path: String,
        /// The method asked for.
        method: String,
        /// The methods it holds.
        names: Vec<String>,
    },
    /// A file without results.
    #[error("{0} has no results")]
    NoResults(String),
    /// A summary or rows that do not parse.
    #[error("{what} in {path}: {source}")]
    Field {
        /// The file.
        path: String,
        /// Which field.
        what: String,
        /// The parser's error.
        source: serde_json::Error,
    },
}

/// Reads an `eval --json` results file as JSON, refusing any other file.
///
/// # Errors
/// [`ResultsFileError::Read`], [`ResultsFileError::Parse`] or [`ResultsFileError::NotEval`].
pub fn read_eval_file(path: &Path) -> Result<Value, ResultsFileError> {
    let name = || path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ResultsFileError::Read {
        path: name(),
        source,
    })?;
    let v: Value = serde_json::from_str(&text).map_err(|source| ResultsFileError::Parse {
        path: name(),
        source,
    })?;
    if v["format"] != EVAL_FORMAT {
        return Err(ResultsFileError::NotEval(name()));
    }
    Ok(v)
}

/// Table 1's markdown of the methods of `files`, in order, all of one scene and episode set.
///
/// # Errors
/// No files, unreadable files, files of different runs, or summaries that do not parse.
pub fn joined_table(files: &[PathBuf]) -> Result<String, ResultsFileError> {
    let mut summaries = Vec::new();
    let mut reference: Option<(Value, Value, &PathBuf)> = None;
    for f in files {
        let v = read_eval_file(f)?;
        let key = (v["scene"].clone(), v["episodes"].clone());
        match &reference {
            None => reference = Some((key.0, key.1, f)),
            Some((scene, episodes, first)) => {
                if *scene != key.0 || *episodes != key.1 {
                    return Err(ResultsFileError::Mixed {
                        first: first.display().to_string(),
                        other: f.display().to_string(),
                    });
                }
            }
        }
        for r in v["results"].as_array().into_iter().flatten() {
            let s: Summary = serde_json::from_value(r["summary"].clone()).map_err(|source| {
                ResultsFileError::Field {
                    path: f.display().to_string(),
                    what: "a summary".into(),
                    source,
                }
            })?;
            summaries.push(s);
        }
    }
    let Some((scene, episodes, _)) = reference else {
        return Err(ResultsFileError::Empty);
    };
    let refs: Vec<&Summary> = summaries.iter().collect();
    Ok(table1_markdown(
        &refs,
        scene["name"].as_str().unwrap_or("?"),
        episodes.as_array().map_or(0, Vec::len),
    ))
}

/// The name and rows of `method` in the results file at `path` (its first method when `None`).
///
/// # Errors
/// An unreadable file, a method it does not hold, no results, or rows that do not parse.
pub fn method_rows(
    path: &Path,
    method: Option<&str>,
) -> Result<(String, Vec<EpisodeResult>), ResultsFileError> {
    let v = read_eval_file(path)?;
    let results = v["results"].as_array().cloned().unwrap_or_default();
    let pick = match method {
        Some(m) => results
            .iter()
            .find(|r| r["summary"]["method"] == m)
            .ok_or_else(|| ResultsFileError::NoMethod {
                path: path.display().to_string(),
                method: m.to_string(),
                names: results
                    .iter()
                    .filter_map(|r| r["summary"]["method"].as_str().map(str::to_string))
                    .collect(),
            })?,
        None => results
            .first()
            .ok_or_else(|| ResultsFileError::NoResults(path.display().to_string()))?,
    };
    let name = pick["summary"]["method"]
        .as_str()
        .unwrap_or("?")
        .to_string();
    let rows =
        serde_json::from_value(pick["rows"].clone()).map_err(|source| ResultsFileError::Field {
            path: path.display().to_string(),
            what: format!("the rows of {name}"),
            source,
        })?;
    Ok((name, rows))
}

/// The markdown `g2sd eval` prints for a run: Table 1, the note on infeasible episodes, and,
/// when certificates were issued, their tally per method.
#[must_use]
pub fn run_markdown(
    all: &[MethodResults],
    scene: &str,
    episodes: usize,
    feasibility: &Feasibility,
) -> String {
    let summaries: Vec<&Summary> = all.iter().map(|m| &m.summary).collect();
    let mut md = table1_markdown(&summaries, scene, episodes);
    md.push_str(&feasibility_note(feasibility, all, episodes));
    if all.iter().any(|m| m.certificates.is_some()) {
        md.push_str(
            "\nPlan certificates, issued for every plan and checked by `g2sd certify`'s checker \
             (a plan that overlaps a wall or an unsafe set fails at `walls` or `safety`):\n\n\
             | method | valid | failed claims |\n|---|---|---|\n",
        );
        for m in all {
            if let Some(t) = &m.certificates {
                let failed: Vec<String> = t
                    .failed_claims
                    .iter()
                    .map(|(c, n)| format!("{c}: {n}"))
                    .collect();
                md.push_str(&format!(
                    "| {} | {} of {} | {} |\n",
                    m.summary.method,
                    t.valid,
                    t.checked,
                    if failed.is_empty() {
                        "none".to_string()
                    } else {
                        failed.join(", ")
                    }
                ));
            }
        }
    }
    md
}
