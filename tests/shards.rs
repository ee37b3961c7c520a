//! Scale-out: `mc … --shard K/N --out F` on disjoint block ranges and `g2sd merge` give the
//! one-process result bit for bit, and shards of different runs, or an incomplete set, are
//! refused with exit 2.

use std::process::Command;

fn g2sd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_g2sd"))
        .args(args)
        .output()
        .expect("the g2sd binary runs")
}

/// `mc segments` at a = `a`, M = 4 with `samples` paths.
fn segments_run(a: &'static str, samples: &'static str) -> Vec<&'static str> {
    vec![
        "mc",
        "segments",
        "--a",
        a,
        "--segments",
        "4",
        "--samples",
        samples,
    ]
}

fn shards(dir: &std::path::Path, base: &[&str], n: usize) -> Vec<String> {
    (0..n)
        .map(|k| {
            let out = dir.join(format!("{}-{k}.json", base[1]));
            let path = out.to_str().unwrap().to_string();
            let shard = format!("{k}/{n}");
            let mut args = base.to_vec();
            args.extend(["--shard", &shard, "--out", &path]);
            let o = g2sd(&args);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            path
        })
        .collect()
}

#[test]
fn merged_shards_equal_the_one_process_run() {
    let dir = tempfile::tempdir().unwrap();
    for (base, n) in [
        (segments_run("0.6", "120000"), 3),
        (
            vec![
                "mc",
                "bridge-tail",
                "--b",
                "1.2",
                "--method",
                "grid-corrected",
                "--samples",
                "70000",
            ],
            2,
        ),
        (
            vec![
                "mc",
                "bridge-tail",
                "--b",
                "0.9",
                "--samples",
                "50000",
                "--seed",
                "7",
            ],
            4,
        ),
    ] {
        let files = shards(dir.path(), &base, n);
        let mut merge = vec!["merge", "--json"];
        merge.extend(files.iter().rev().map(String::as_str));
        let merged = g2sd(&merge);
        assert!(
            merged.status.success(),
            "{}",
            String::from_utf8_lossy(&merged.stderr)
        );
        let mut whole = base.clone();
        whole.push("--json");
        let one = g2sd(&whole);
        assert_eq!(merged.stdout, one.stdout, "{base:?}");
    }
}

#[test]
fn incomplete_or_foreign_shards_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let a = shards(dir.path(), &segments_run("0.6", "60000"), 2);
    let out = g2sd(&["merge", &a[0]]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("each exactly once"));
    let other = dir.path().join("other");
    std::fs::create_dir(&other).unwrap();
    let b = shards(&other, &segments_run("0.7", "60000"), 2);
    let out = g2sd(&["merge", &a[0], &b[1]]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("different runs"));
    let out = g2sd(&[
        "mc",
        "segments",
        "--a",
        "0.6",
        "--segments",
        "4",
        "--shard",
        "2/2",
        "--out",
        "x.json",
    ]);
    assert_eq!(out.status.code(), Some(2));
}

/// A stored 100-episode `eval` file cut into three shards (as `eval --shard K/3` writes them)
/// merges back into the same file: episodes, rows and the summaries recomputed from the rows;
/// certificate tallies add. A missing shard or a shard of another run is refused.
#[test]
fn eval_shards_merge_into_the_one_process_file() {
    use serde_json::{Value, json};
    let root = env!("CARGO_MANIFEST_DIR");
    let source = format!("{root}/reports/g2sd-eval/extended/seed10/paper.json");
    let mut whole: Value = serde_json::from_str(&std::fs::read_to_string(source).unwrap()).unwrap();
    let n = whole["episodes"].as_array().unwrap().len();
    // Known tallies per shard instead of the stored whole-run tally.
    let tallies = [
        json!({"checked": 30, "valid": 29, "failed_claims": {"walls": 1}, "failed": [[7, "walls"]]}),
        json!({"checked": 33, "valid": 33, "failed_claims": {}, "failed": []}),
        json!({"checked": 34, "valid": 32, "failed_claims": {"walls": 1, "safety": 1}, "failed": [[70, "safety"], [80, "walls"]]}),
    ];
    let dir = tempfile::tempdir().unwrap();
    let mut paths = Vec::new();
    for (k, tally) in tallies.iter().enumerate() {
        let (lo, hi) = (k * n / 3, (k + 1) * n / 3);
        let mut s = whole.clone();
        s["shard"] = json!({"shard": {"index": k, "count": 3}, "episodes_total": n});
        s["episodes"] = json!(whole["episodes"].as_array().unwrap()[lo..hi]);
        let infeasible: Vec<Value> = whole["feasibility"]["infeasible"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|i| (lo..hi).contains(&(i.as_u64().unwrap() as usize)))
            .cloned()
            .collect();
        s["feasibility"]["infeasible"] = json!(infeasible);
        for r in s["results"].as_array_mut().unwrap() {
            let rows = r["rows"].as_array().unwrap()[lo..hi].to_vec();
            r["rows"] = json!(rows);
            r["certificates"] = tally.clone();
        }
        let p = dir.path().join(format!("s{k}.json"));
        std::fs::write(&p, s.to_string()).unwrap();
        paths.push(p.to_str().unwrap().to_string());
    }
    let merged = dir.path().join("merged.json");
    let out = g2sd(&[
        "merge",
        &paths[2],
        &paths[0],
        &paths[1],
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: Value = serde_json::from_str(&std::fs::read_to_string(&merged).unwrap()).unwrap();
    for r in whole["results"].as_array_mut().unwrap() {
        r["certificates"] = json!({
            "checked": 97, "valid": 94, "failed_claims": {"safety": 1, "walls": 2},
            "failed": [[7, "walls"], [70, "safety"], [80, "walls"]]
        });
    }
    assert_eq!(got, whole);
    let out = g2sd(&[
        "merge",
        &paths[0],
        &paths[1],
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("each exactly once"));
}
