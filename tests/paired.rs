//! `g2sd compare` and the paired statistics behind it: the exact McNemar p-value against exact
//! integer arithmetic, the pairing of two runs by episode, and its refusals.

use std::process::Command;

use g2sd::eval::{EpisodeResult, Outcome, compare, mcnemar_exact, success_interval};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// `2·Σ_{j ≤ k} C(n, j) / 2ⁿ` in exact integer arithmetic (n ≤ 100).
fn exact_two_sided(g: u64, l: u64) -> f64 {
    let n = g + l;
    let k = g.min(l);
    let mut c: u128 = 1;
    let mut sum: u128 = 0;
    for j in 0..=k {
        if j > 0 {
            c = c * u128::from(n - j + 1) / u128::from(j);
        }
        sum += c;
    }
    (2.0 * sum as f64 / 2f64.powi(n as i32)).min(1.0)
}

#[test]
fn mcnemar_matches_exact_arithmetic() {
    // The splits quoted in the reports: 10 / 2 (p = 158/4096), 7 / 0 (2/128), 49 / 2.
    assert!((mcnemar_exact(10, 2) / (158.0 / 4096.0) - 1.0).abs() < 1e-12);
    assert!((mcnemar_exact(7, 0) / (2.0 / 128.0) - 1.0).abs() < 1e-12);
    assert!((mcnemar_exact(49, 2) / (2.0 * 1327.0 / 2f64.powi(51)) - 1.0).abs() < 1e-12);
    assert_eq!(mcnemar_exact(0, 0), 1.0);
    assert_eq!(mcnemar_exact(3, 3), 1.0);
    // Every split up to 90 discordant episodes, against the integer sum (relative 1e-12, a few
    // hundred roundings of the term-by-term sum).
    for g in 0..=45u64 {
        for l in 0..=45u64 {
            if g + l == 0 {
                continue;
            }
            let (p, q) = (mcnemar_exact(g, l), exact_two_sided(g, l));
            assert!((p / q - 1.0).abs() < 1e-12, "{g}/{l}: {p:e} vs {q:e}");
            assert_eq!(p, mcnemar_exact(l, g), "symmetric");
        }
    }
}

fn rows(file: &str, method: &str) -> Vec<EpisodeResult> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{ROOT}/{file}")).unwrap()).unwrap();
    let r = v["results"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["summary"]["method"] == method)
        .unwrap();
    serde_json::from_value(r["rows"].clone()).unwrap()
}

/// Flipping known episodes of a stored run gives exactly those gains and losses, the intervals
/// are the exact Clopper–Pearson ones of the counts, and runs on other episodes are refused.
#[test]
fn pairing_counts_the_flipped_episodes() {
    let a = rows("reports/g2sd-eval/paper.json", "g2sd");
    let mut b = a.clone();
    let (mut gained, mut lost) = (0, 0);
    for r in b.iter_mut() {
        match r.outcome {
            Outcome::Success if lost < 3 => {
                r.outcome = Outcome::FailWall;
                lost += 1;
            }
            Outcome::FailWall if gained < 9 => {
                r.outcome = Outcome::Success;
                gained += 1;
            }
            _ => {}
        }
    }
    let c = compare("a", &a, "b", &b).unwrap();
    assert_eq!((c.gained, c.lost), (9, 3));
    assert_eq!(c.b_successes, c.a_successes + 6);
    assert_eq!(c.p_value, mcnemar_exact(9, 3));
    assert_eq!(c.a_interval, success_interval(c.a_successes, c.episodes));
    assert!(c.a_interval.low < c.a_successes as f64 / 100.0);
    // Against itself: nothing discordant.
    let same = compare("a", &a, "a", &a).unwrap();
    assert_eq!((same.gained, same.lost, same.p_value), (0, 0, 1.0));
    // Another episode set (here: the rows shifted by one) is refused, naming the episode.
    let shifted: Vec<EpisodeResult> = a[1..].iter().chain(&a[..1]).cloned().collect();
    let e = compare("a", &a, "b", &shifted).unwrap_err();
    assert!(e.contains("episode 0 differs"), "{e}");
    assert!(compare("a", &a, "b", &a[1..]).unwrap_err().contains("99"));
}

#[test]
fn compare_command_pairs_two_methods_and_refuses_unknown_ones() {
    let g2sd = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_g2sd"))
            .current_dir(ROOT)
            .args(args)
            .output()
            .unwrap()
    };
    let file = "reports/baselines/paper.json";
    let out = g2sd(&[
        "compare",
        file,
        file,
        "--method-a",
        "diffuser",
        "--method-b",
        "cg",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (g, l) = (v["gained"].as_u64().unwrap(), v["lost"].as_u64().unwrap());
    assert_eq!(v["p_value"].as_f64().unwrap(), mcnemar_exact(g, l));
    let s = |k: &str| v[k].as_u64().unwrap() as i64;
    assert_eq!(s("b_successes") - s("a_successes"), g as i64 - l as i64);
    let out = g2sd(&["compare", file, file, "--method-b", "nonesuch"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no method \"nonesuch\"") && err.contains("truncated"),
        "{err}"
    );
}

/// Results files are read back only as `eval --json` files, and their tables joined only when
/// they share one scene and episode set.
#[test]
fn results_files_join_only_runs_of_one_episode_set() {
    use g2sd::eval::results_file::{ResultsFileError, joined_table, method_rows, read_eval_file};
    let file = |p: &str| std::path::PathBuf::from(format!("{ROOT}/{p}"));
    let paper = file("reports/g2sd-eval/paper.json");
    let md = joined_table(&[paper.clone(), paper.clone()]).unwrap();
    assert_eq!(md.matches("| g2sd | ours |").count(), 2, "{md}");
    // Control: a run on another scene is refused, both files named.
    let transposed = file("reports/g2sd-eval/paper-transposed.json");
    let err = joined_table(&[paper.clone(), transposed]).unwrap_err();
    assert!(
        matches!(err, ResultsFileError::Mixed { .. }) && err.to_string().contains("paper.json"),
        "{err}"
    );
    let err = read_eval_file(&file("reports/ablations/usage-weight.json")).unwrap_err();
    assert!(matches!(err, ResultsFileError::NotEval(_)), "{err}");
    assert!(matches!(joined_table(&[]), Err(ResultsFileError::Empty)));
    let (name, rows) = method_rows(&paper, None).unwrap();
    assert_eq!((name.as_str(), rows.len()), ("g2sd", 100));
}
