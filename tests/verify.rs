//! `g2sd verify`: the shipped claims file's verdicts, the exit codes a CI gates on, the
//! three-way decisions on a planner's counts, and the must-fail controls.

use std::path::Path;
use std::process::Command;

use g2sd::report::Verdict;
use g2sd::report::verify::{ClaimsFile, verify};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn g2sd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_g2sd"))
        .current_dir(ROOT)
        .args(args)
        .output()
        .expect("the g2sd binary runs")
}

fn parse(text: &str) -> ClaimsFile {
    let f: ClaimsFile = toml::from_str(text).unwrap();
    f.validate().unwrap();
    f
}

fn assert_all_as_expected(text: &str) {
    let v = verify(&parse(text), None, Path::new(".")).unwrap();
    for o in &v.outcomes {
        assert!(o.as_expected, "{o:?}");
    }
}

fn verdicts(text: &str, base: &Path) -> Vec<Verdict> {
    verify(&parse(text), None, base)
        .unwrap()
        .outcomes
        .iter()
        .map(|o| o.verdict)
        .collect()
}

/// The shipped claims file on the shipped models and the shipped `reproduce` run: every verdict
/// as expected, exit 0, and the JSON names every claim, including the planner-level Theorem 2
/// row with its computed verdict.
#[test]
fn shipped_claims_verify_with_exit_zero() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("verdicts.json");
    let out = g2sd(&[
        "verify",
        "claims/paper.toml",
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("verdicts as expected"), "{stdout}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    let outcomes = v["outcomes"].as_array().unwrap();
    let find = |id: &str| outcomes.iter().find(|o| o["id"] == id).unwrap().clone();
    let planner = find("theorem2-planner");
    assert_eq!(planner["verdict"], "does-not-hold");
    assert!(
        planner["numbers"].as_str().unwrap().contains("80/100"),
        "{planner}"
    );
    assert_eq!(find("theorem1-limit")["verdict"], "holds-as-corrected");
    assert_eq!(find("control-lemma-one-sided")["verdict"], "does-not-hold");
    assert_eq!(v["all_as_expected"], true);
}

/// A claims file asserting a deliberately wrong bound (the Lemma's constant lowered by 1 %, and
/// the one-sided bound) exits 1 and names both claims; the true claim beside them is ok.
#[test]
fn a_wrong_bound_exits_one_naming_the_claim() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("wrong.toml");
    std::fs::write(
        &path,
        r#"
format = "g2sd-claims/1"

[[claim]]
id = "true-lemma"
paper = "Lemma"
expect = "holds"
check = { kind = "lemma-bound", b = [1.0, 2.0] }

[[claim]]
id = "lemma-with-smaller-constant"
paper = "Lemma with 0.99 · 2e^{-2b^2}"
expect = "holds"
check = { kind = "lemma-bound", b = [1.0, 2.0, 3.0], scale = 0.99 }

[[claim]]
id = "one-sided-lemma"
paper = "Lemma with the one-sided bound"
expect = "holds"
seed = 3
check = { kind = "lemma-monte-carlo", b = [0.8], samples = 20000, form = "one-sided" }
"#,
    )
    .unwrap();
    let out = g2sd(&["verify", path.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains(
            "2 of 3 verdicts not as expected: lemma-with-smaller-constant, one-sided-lemma"
        ),
        "{stdout}"
    );
    assert!(
        stdout.contains("| true-lemma | holds | holds | ok |"),
        "{stdout}"
    );
}

/// Bad input exits 2 with a message naming the problem: a missing file, an unknown check kind,
/// a misspelt field, a duplicate id, a segments file of another format.
#[test]
fn bad_claims_files_exit_two_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("none.toml");
    let out = g2sd(&["verify", missing.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read the claims file"));
    let head = "format = \"g2sd-claims/1\"\n";
    let claim = |body: &str| {
        format!("{head}[[claim]]\nid = \"a\"\npaper = \"p\"\nexpect = \"holds\"\n{body}\n")
    };
    let other_format = dir.path().join("other.json");
    std::fs::write(&other_format, r#"{"format": "g2sd-results/1"}"#).unwrap();
    let cases = [
        (
            claim("check = { kind = \"lemma-sharpness\", b = [1.0] }"),
            "lemma-sharpness",
        ),
        (
            claim("check = { kind = \"lemma-bound\", bee = [1.0] }"),
            "bee",
        ),
        (
            claim("check = { kind = \"lemma-bound\", b = [-1.0] }"),
            "b must be finite and positive",
        ),
        (
            format!(
                "{}[[claim]]\nid = \"a\"\npaper = \"q\"\nexpect = \"holds\"\ncheck = {{ kind = \"lemma-bound\", b = [1.0] }}\n",
                claim("check = { kind = \"lemma-bound\", b = [1.0] }")
            ),
            "appears twice",
        ),
        (
            claim(&format!(
                "check = {{ kind = \"theorem2-planner\", segments = {:?} }}",
                other_format.to_str().unwrap()
            )),
            "not a segments file",
        ),
        (
            format!(
                "format = \"g2sd-claims/0\"\n{}",
                &claim("check = { kind = \"lemma-bound\", b = [1.0] }")[head.len()..]
            ),
            "expected \"g2sd-claims/1\"",
        ),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&p, text).unwrap();
        let out = g2sd(&["verify", p.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}\n{err}");
        assert!(err.contains(needle), "{needle:?} not in {err}");
    }
}

fn segments_file(dir: &Path, rows: &[(u64, u64, u64, f64)]) -> String {
    let rows: Vec<serde_json::Value> = rows
        .iter()
        .map(|&(m, plans, violations, bound)| {
            serde_json::json!({
                "segment_len": 256 / m as usize, "segments": m, "horizon": 252, "plans": plans,
                "violations": violations, "frequency": violations as f64 / plans as f64,
                "interval": [0.0, 1.0], "sigma": [0.05, 0.05], "model_probability": 0.1,
                "bound": bound, "vacuous": bound >= 1.0
            })
        })
        .collect();
    let text = serde_json::json!({
        "format": "g2sd-segments/1", "seed": 0, "delta": 0.5, "states": 256, "model_step": 1,
        "rows": rows
    });
    let path = dir.join("segments.json");
    std::fs::write(&path, text.to_string()).unwrap();
    path.to_str().unwrap().to_string()
}

fn planner_claims(segments: &str) -> String {
    format!(
        r#"format = "g2sd-claims/1"
[[claim]]
id = "planner"
paper = "p"
expect = "holds"
check = {{ kind = "theorem2-planner", segments = {segments:?} }}
[[claim]]
id = "falls"
paper = "p"
expect = "holds"
check = {{ kind = "violation-falls-with-m", segments = {segments:?} }}
"#
    )
}

/// The planner-level decisions three ways, on counts whose answer is known: far below the
/// bound and falling (holds), at the bound with a flat frequency (inconclusive), far above and
/// rising (does not hold). Each Clopper–Pearson interval is exact, so the verdicts follow from
/// the counts alone.
#[test]
fn planner_counts_are_decided_three_ways() {
    let dir = tempfile::tempdir().unwrap();
    let base = Path::new("/");
    let below = segments_file(
        dir.path(),
        &[(4, 1000, 300, 0.6), (8, 1000, 100, 0.5), (16, 1000, 5, 0.4)],
    );
    assert_eq!(
        verdicts(&planner_claims(&below), base),
        [Verdict::Holds, Verdict::Holds]
    );
    let at = segments_file(dir.path(), &[(4, 100, 40, 0.4), (8, 100, 41, 0.4)]);
    assert_eq!(
        verdicts(&planner_claims(&at), base),
        [Verdict::Inconclusive, Verdict::Inconclusive]
    );
    let above = segments_file(dir.path(), &[(4, 100, 10, 0.9), (8, 100, 90, 0.3)]);
    assert_eq!(
        verdicts(&planner_claims(&above), base),
        [Verdict::DoesNotHold, Verdict::DoesNotHold]
    );
    // A vacuous bound (≥ 1) holds trivially whatever the counts.
    let vacuous = segments_file(dir.path(), &[(32, 100, 100, 1.0), (64, 100, 100, 1.0)]);
    assert_eq!(verdicts(&planner_claims(&vacuous), base)[0], Verdict::Holds);
}

/// The Monte-Carlo checks of the Lemma and of Theorem 2's model: true bounds hold where they
/// are informative, the mutated ones (one-sided, scaled by 0.8) do not, and a threshold where
/// the bound is tight to 10⁻⁸ cannot be decided by any affordable sample (inconclusive, not a
/// guess).
#[test]
fn monte_carlo_checks_decide_true_and_mutated_bounds() {
    let text = r#"format = "g2sd-claims/1"
[[claim]]
id = "lemma"
paper = "p"
expect = "holds"
seed = 1
check = { kind = "lemma-monte-carlo", b = [0.6, 0.7], samples = 200000 }
[[claim]]
id = "lemma-tight"
paper = "p"
expect = "inconclusive"
seed = 2
check = { kind = "lemma-monte-carlo", b = [1.5], samples = 200000 }
[[claim]]
id = "lemma-one-sided"
paper = "p"
expect = "does-not-hold"
seed = 3
check = { kind = "lemma-monte-carlo", b = [0.8], samples = 20000, form = "one-sided" }
[[claim]]
id = "t2"
paper = "p"
expect = "holds"
seed = 4
check = { kind = "theorem2-monte-carlo", a = 0.6, segments = [2, 4], samples = 100000 }
[[claim]]
id = "t2-scaled"
paper = "p"
expect = "does-not-hold"
seed = 5
check = { kind = "theorem2-monte-carlo", a = 0.6, segments = [4], samples = 100000, scale = 0.8 }
"#;
    assert_all_as_expected(text);
}

/// Theorem 1 in the limit, through a claims file: the review's sphere point is confirmed (a
/// finite-η rule refuted it), the ‖P_N f‖ counterexample is refuted, and a point outside the
/// hypotheses alone is inconclusive, not "holds".
#[test]
fn theorem1_claims_are_judged_in_the_limit() {
    let text = r#"format = "g2sd-claims/1"
[[claim]]
id = "sphere"
paper = "p"
expect = "holds-as-corrected"
check = { kind = "theorem1-limit", points = [{ manifold = "sphere", point = [0.4001, 0.0, 0.0], force = [-3.0, 0.0, 0.0], eta = 1e-3, tube_radius = 0.6 }] }
[[claim]]
id = "misread"
paper = "p"
expect = "does-not-hold"
check = { kind = "theorem1-limit", reading = "normal-space", points = [{ manifold = "flat", k = 1, point = [0.0, 1.0, 0.0], force = [0.0, 0.1, 5.0], eta = 1e-3, tube_radius = 2.0 }] }
[[claim]]
id = "outside"
paper = "p"
expect = "inconclusive"
check = { kind = "theorem1-limit", points = [{ manifold = "flat", k = 1, point = [0.0, 1.0, 0.0], force = [0.0, 0.1, 5.0], eta = 1e-3, tube_radius = 2.0 }] }
"#;
    assert_all_as_expected(text);
}
