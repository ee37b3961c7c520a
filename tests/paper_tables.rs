//! The paper's locomotion tables in `eval::paper` against a verbatim copy of their LaTeX rows
//! (`tests/data/paper/locomotion-tables.tex`, specification test T23), with a one-digit edit of
//! the copy as the must-fail control.

use g2sd::eval::{PAPER_BETA_ABLATION, PAPER_CONNECTOR_ABLATION, PAPER_TABLE2, paper_table2_row};

const COPY: &str = include_str!("data/paper/locomotion-tables.tex");

/// The numbers of a block's data cells, in reading order; `skip_first` drops each row's first
/// cell (a method or connector name, which may hold digits).
fn numbers(block: &str, skip_first: bool) -> Vec<f64> {
    let mut out = Vec::new();
    for line in block.lines().filter(|l| !l.starts_with('%')) {
        let mut cells: Vec<&str> = line.split('&').collect();
        if skip_first {
            // Table 2's rows start with "& Method & …"; the connector rows with "Name & …".
            let k = usize::from(line.trim_start().starts_with('&')) + 1;
            if cells.len() <= k {
                continue;
            }
            cells.drain(..k);
        }
        for cell in cells {
            let clean = cell
                .replace("\\textbf{", " ")
                .replace("$\\pm$", " ")
                .replace("\\(", " ")
                .replace("\\)", " ")
                .replace(['}', '\\'], " ");
            out.extend(
                clean
                    .split_whitespace()
                    .filter_map(|t| t.parse::<f64>().ok()),
            );
        }
    }
    out
}

/// The copy's three blocks.
fn blocks(copy: &str) -> [String; 3] {
    let mut parts = copy.split("% tab:").skip(1).map(str::to_string);
    [0, 1, 2].map(|_| parts.next().expect("three tables in the copy"))
}

fn constants() -> [Vec<f64>; 3] {
    let t2 = PAPER_TABLE2
        .iter()
        .flat_map(|r| [r.score_mean, r.score_std, r.safety_spec, r.time])
        .collect();
    let beta = PAPER_BETA_ABLATION
        .iter()
        .flat_map(|r| {
            [
                r.setting.parse().unwrap(),
                r.walker_score,
                r.walker_safety,
                r.hopper_score,
                r.hopper_safety,
            ]
        })
        .collect();
    let conn = PAPER_CONNECTOR_ABLATION
        .iter()
        .flat_map(|r| {
            [
                r.walker_score,
                r.walker_safety,
                r.hopper_score,
                r.hopper_safety,
                r.time.unwrap(),
            ]
        })
        .collect();
    [t2, beta, conn]
}

fn matches(copy: &str) -> bool {
    let [t2, beta, conn] = blocks(copy);
    let parsed = [
        numbers(&t2, true),
        numbers(&beta, false),
        numbers(&conn, true),
    ];
    parsed == constants()
}

#[test]
fn locomotion_tables_match_the_papers_digits() {
    let [t2, beta, conn] = blocks(COPY);
    assert_eq!(numbers(&t2, true).len(), 48);
    assert_eq!(numbers(&beta, false).len(), 15);
    assert_eq!(numbers(&conn, true).len(), 25);
    assert!(matches(COPY));
    // The rows are in the paper's order, and the method names map as the evaluation names them.
    let names: Vec<&str> = PAPER_TABLE2.iter().map(|r| r.paper_method).collect();
    let in_copy: Vec<&str> = t2
        .lines()
        .filter(|l| l.starts_with("& "))
        .map(|l| l.split('&').nth(1).unwrap().trim())
        .collect();
    for (n, c) in names.iter().zip(&in_copy) {
        assert!(c.contains(n), "{n} against {c}");
    }
    assert_eq!(
        paper_table2_row("Hopper-v4", "g2sd").unwrap().safety_spec,
        0.715
    );
    assert!(paper_table2_row("Hopper-v4", "safediffuser-c").is_none());
    // Control: a one-digit edit of the copy is detected, in each table.
    for (from, to) in [
        ("0.349", "0.348"),
        ("0.2660", "0.2661"),
        ("0.3801", "0.3807"),
    ] {
        assert!(COPY.contains(from));
        assert!(
            !matches(&COPY.replacen(from, to, 1)),
            "{from} → {to} went unnoticed"
        );
    }
}

mod table2 {
    use g2sd::eval::table2::table2_markdown;
    use g2sd::locomotion::records::{CallRecord, EpisodeRecord, PlanMargins, summarise};
    use g2sd::locomotion::results::{LOCO_EVAL_FORMAT, LocoEvalFile, MethodRun, paired_scores};
    use g2sd::report::claims::Verdict;
    use g2sd::report::table2::table2_verdicts;

    fn episode(i: usize, score: f64) -> EpisodeRecord {
        EpisodeRecord {
            episode: i,
            episode_return: score * 3234.3,
            score,
            length: 500,
            terminated: false,
            executed_min_margin: 0.2,
            steps_above_roof: 0,
            clamped_fraction: 0.0,
            calls: vec![CallRecord {
                step: 0,
                seconds: 0.05,
                plan_len: 32,
                margins: PlanMargins {
                    spec_m: 0.1,
                    spec_n: 0.7,
                    spec_c: 0.6,
                    phi: 0.1,
                },
                fallback: false,
                safety: None,
                g2sd: None,
            }],
            first_plan: Vec::new(),
            executed_qpos: Vec::new(),
            first_plan_actions: Vec::new(),
            first_plan_residual: None,
        }
    }

    fn run(method: &str, scores: &[f64]) -> MethodRun {
        timed_run(method, scores, 0.7, 0.05)
    }

    /// A run whose first calls have Safety-SPEC `spec` and take `seconds`.
    fn timed_run(method: &str, scores: &[f64], spec: f64, seconds: f64) -> MethodRun {
        let episodes: Vec<EpisodeRecord> = scores
            .iter()
            .enumerate()
            .map(|(i, &s)| {
                let mut e = episode(i, s);
                e.calls[0].margins.spec_n = spec;
                e.calls[0].seconds = seconds;
                e
            })
            .collect();
        MethodRun {
            method: method.into(),
            summary: summarise(&episodes),
            episodes,
            models: Vec::new(),
            guide: None,
        }
    }

    fn file(runs: Vec<MethodRun>) -> LocoEvalFile {
        task_file("Hopper-v4", runs)
    }

    fn task_file(env: &str, runs: Vec<MethodRun>) -> LocoEvalFile {
        LocoEvalFile {
            format: LOCO_EVAL_FORMAT.into(),
            scene: "hopper-roof".into(),
            roof: 1.6,
            env: env.into(),
            seed: 0,
            max_steps: 500,
            horizon: 32,
            model: "m".into(),
            model_hash: "h".into(),
            value: None,
            guide: None,
            solver: None,
            sigma_z: 0.14,
            machine: "test".into(),
            code_version: "test".into(),
            runs,
        }
    }

    /// Methods run by separate commands join into one file per task, scene, seed and length, in
    /// Table 2's order, and are paired with G2SD there; a method twice, or a Diffuser-family run
    /// on another denoiser, is refused; another seed stays apart (controls).
    #[test]
    fn result_files_of_one_setting_combine_and_others_do_not() {
        use g2sd::locomotion::results::{ModelRef, combine};
        let scores = [0.2, 0.3, 0.4, 0.5, 0.6, 0.7];
        let mut shd = run("shd", &scores);
        shd.models = vec![ModelRef {
            role: "high".into(),
            path: "h.safetensors".into(),
            content_hash: "x".into(),
        }];
        let main = file(vec![run("g2sd", &scores), run("diffuser", &scores)]);
        let mut other_denoiser = file(vec![shd.clone()]);
        other_denoiser.model_hash = "another".into();
        let joined = combine(vec![main.clone(), other_denoiser.clone()]).unwrap();
        assert_eq!(joined.len(), 1);
        let names: Vec<&str> = joined[0].runs.iter().map(|r| r.method.as_str()).collect();
        assert_eq!(names, ["diffuser", "shd", "g2sd"]);
        let table = table2_markdown(&joined);
        let shd_row = table.lines().find(|l| l.contains("| SHD |")).unwrap();
        assert!(
            shd_row.contains("p = "),
            "SHD is paired with G2SD: {shd_row}"
        );

        let twice = combine(vec![main.clone(), file(vec![run("diffuser", &scores)])]);
        assert!(twice.unwrap_err().contains("twice"));
        let mut foreign = file(vec![run("truncated", &scores)]);
        foreign.model_hash = "another".into();
        let e = combine(vec![main.clone(), foreign]).unwrap_err();
        assert!(e.contains("another denoiser"), "{e}");
        let mut seed1 = other_denoiser;
        seed1.seed = 1;
        assert_eq!(combine(vec![main, seed1]).unwrap().len(), 2);
    }

    #[test]
    fn paired_scores_match_episodes_by_index() {
        let a = run("diffuser", &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]);
        let b = run("g2sd", &[0.3, 0.4, 0.5, 0.6, 0.7, 0.8]);
        let p = paired_scores(&a, &b).unwrap();
        assert_eq!((p.episodes, p.higher, p.lower), (6, 6, 0));
        assert!((p.mean_difference - 0.2).abs() < 1e-12);
        // Six positive differences, all tied: the exact two-sided p is 2/64.
        assert!((p.wilcoxon_p - 2.0 / 64.0).abs() < 1e-12);
        // Control: episodes matched by position after a reordering would pair other episodes;
        // matching by index does not care about the order.
        let mut shuffled = b.clone();
        shuffled.episodes.reverse();
        assert_eq!(paired_scores(&a, &shuffled), Some(p));
        let none = run("g2sd", &[]);
        assert!(paired_scores(&a, &none).is_none());
    }

    #[test]
    fn table2_puts_the_paper_beside_ours_and_result_files_round_trip() {
        let f = file(vec![
            run("diffuser", &[0.1, 0.2, 0.3]),
            run("safediffuser-c", &[0.2, 0.2, 0.2]),
            run("g2sd", &[0.3, 0.4, 0.5]),
        ]);
        let md = table2_markdown(std::slice::from_ref(&f));
        let diffuser = md.lines().find(|l| l.contains("| Diffuser |")).unwrap();
        assert!(diffuser.contains("0.444 ± 0.058"), "{diffuser}");
        assert!(diffuser.contains("-1.597") && diffuser.contains("| 0.52 |"));
        assert!(diffuser.contains("+0.200"), "{diffuser}");
        // A method the paper does not report has dashes in its columns.
        let c = md.lines().find(|l| l.contains("C-spec")).unwrap();
        assert!(c.contains("| – |"), "{c}");
        let dir = std::env::temp_dir().join(format!("g2sd-table2-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("eval.json");
        std::fs::write(&path, serde_json::to_string(&f).unwrap()).unwrap();
        assert_eq!(LocoEvalFile::load(&path).unwrap(), f);
        // Control: a file of another format is refused by name.
        let other = dir.join("other.json");
        std::fs::write(&other, r#"{"format": "g2sd-eval/1"}"#).unwrap();
        let err = LocoEvalFile::load(&other).unwrap_err();
        assert!(err.contains("not a `loco eval` result file"), "{err}");
    }

    fn verdicts(files: &[LocoEvalFile]) -> (Verdict, Verdict) {
        let v = table2_verdicts(files, 0.05);
        (v[0].verdict, v[1].verdict)
    }

    #[test]
    fn table2_verdicts_follow_the_data() {
        let low: Vec<f64> = (0..10).map(|i| 0.30 + 0.01 * f64::from(i)).collect();
        let high: Vec<f64> = low.iter().map(|s| s + 0.1 + 0.001 * s).collect();
        let task = |env: &str, g2sd_spec: f64, g2sd_seconds: f64| {
            task_file(
                env,
                vec![
                    timed_run("diffuser", &low, -1.0, 0.02),
                    timed_run("truncated", &low, 0.0, 0.06),
                    timed_run("g2sd", &high, g2sd_spec, g2sd_seconds),
                ],
            )
        };
        let both = [task("Hopper-v4", 0.7, 0.05), task("Walker2d-v4", 1.2, 0.05)];
        assert_eq!(verdicts(&both), (Verdict::Holds, Verdict::Holds));
        // One task only: the paper's claim covers two.
        assert_eq!(
            verdicts(&both[..1]),
            (Verdict::Inconclusive, Verdict::Inconclusive)
        );
        // Controls: a baseline with the larger Safety-SPEC, or G2SD slower than Truncated.
        let unsafe_g2sd = [task("Hopper-v4", -0.5, 0.05), both[1].clone()];
        assert_eq!(verdicts(&unsafe_g2sd).0, Verdict::DoesNotHold);
        let slow = [task("Hopper-v4", 0.7, 0.08), both[1].clone()];
        assert_eq!(verdicts(&slow), (Verdict::Holds, Verdict::DoesNotHold));
        // Three episodes cannot decide at this level (the smallest exact p is 0.25).
        let few = |env: &str| {
            task_file(
                env,
                vec![
                    timed_run("diffuser", &low[..3], -1.0, 0.1),
                    timed_run("g2sd", &high[..3], 0.7, 0.05),
                ],
            )
        };
        assert_eq!(
            verdicts(&[few("Hopper-v4"), few("Walker2d-v4")]).0,
            Verdict::Inconclusive
        );
        // Without G2SD nothing is checked.
        let none = [task_file("Hopper-v4", vec![run("diffuser", &low)])];
        assert_eq!(
            verdicts(&none),
            (Verdict::NotYetChecked, Verdict::NotYetChecked)
        );
    }
}

#[test]
fn loco_table_renders_committed_records_and_refuses_other_files() {
    let bin = env!("CARGO_BIN_EXE_g2sd");
    let out = std::process::Command::new(bin)
        .args([
            "loco",
            "table",
            "--results",
            "reports/locomotion/table2-hopper-roof-10.json.gz",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        text.lines()
            .filter(|l| l.contains("| Hopper-v4 (hopper-roof, 10) |"))
            .count(),
        6
    );
    assert!(text.contains("| G2SD achieves the best Safety-SPEC and Score"));
    // SHD's run, made apart, joins the same table and is paired with G2SD there.
    let out = std::process::Command::new(bin)
        .args([
            "loco",
            "table",
            "--results",
            "reports/locomotion/table2-hopper-roof-10.json.gz,\
             reports/locomotion/table2-hopper-roof-10-shd.json.gz",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("| Hopper-v4 (hopper-roof, 10) |"))
        .collect();
    assert_eq!(rows.len(), 7, "{text}");
    assert!(
        rows[5].contains("| SHD |") && rows[5].contains("p = "),
        "{}",
        rows[5]
    );
    // Control: a file of another kind exits 2 and names the fix.
    let out = std::process::Command::new(bin)
        .args(["loco", "table", "--results", "claims/paper.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("claims/paper.toml") && err.contains("loco eval"),
        "{err}"
    );
}
