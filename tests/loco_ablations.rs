//! The β and connector ablation tables (locomotion specification §8) from `loco eval` result
//! files: rows per setting beside the paper's, paired differences against G2SD's default run
//! recomputed from the records, and refusals (a file off the tight roofs, no ablation run). The
//! committed Hopper records stand in for tight-roof runs, with scores shifted by known amounts.

use g2sd::eval::loco_ablations::{LocoAblation, ablation_markdown, ablation_rows};
use g2sd::locomotion::results::{LocoEvalFile, MethodRun, combine};

fn hopper() -> LocoEvalFile {
    LocoEvalFile::load(std::path::Path::new(
        "reports/locomotion/table2-hopper-roof-10.json.gz",
    ))
    .unwrap()
    .without_traces()
}

/// The committed G2SD run renamed and with every episode's score raised by `shift`.
fn variant(file: &LocoEvalFile, name: &str, shift: f64) -> MethodRun {
    let mut r = file.run("g2sd").unwrap().clone();
    r.method = name.into();
    for e in &mut r.episodes {
        e.score += shift;
    }
    r.summary = g2sd::locomotion::records::summarise(&r.episodes);
    r
}

/// The Hopper file as if on the tight roof, with only G2SD's run and the given variants.
fn tight(variants: &[(&str, f64)]) -> LocoEvalFile {
    let mut f = hopper();
    f.scene = "hopper-roof-tight".into();
    f.roof = 1.5;
    let base = f.run("g2sd").unwrap().clone();
    let mut runs = vec![base];
    for (name, shift) in variants {
        runs.push(variant(&f, name, *shift));
    }
    f.runs = runs;
    f
}

#[test]
fn the_beta_table_sets_each_setting_beside_the_paper_with_its_paired_difference() {
    let f = tight(&[("g2sd-beta0", -0.05), ("g2sd-beta50", 0.1)]);
    let files = combine(vec![f.clone()]).unwrap();
    let rows = ablation_rows(LocoAblation::Beta, &files).unwrap();
    // Three settings, each our row then the paper's.
    assert_eq!(rows.len(), 6);
    assert_eq!(rows[2][0], "0.1");
    assert_eq!(rows[1][1], "paper");
    assert_eq!(rows[5][4], "0.4626", "the paper's Hopper score at β = 50");
    // No Walker2d file: its cells say so.
    assert_eq!(rows[0][2], "–");
    // Our Hopper score and the paired difference against the default (β = 0.1) run.
    let g = f.run("g2sd").unwrap().summary.score_mean;
    assert!(
        rows[4][4].starts_with(&format!("{:.3}", g + 0.1)),
        "{}",
        rows[4][4]
    );
    assert!(rows[4][6].contains("Hopper: +0.100"), "{}", rows[4][6]);
    assert!(rows[0][6].contains("Hopper: -0.050"), "{}", rows[0][6]);
    assert_eq!(rows[2][6], "–", "the default is not compared with itself");
    // Ten equal positive differences: the exact Wilcoxon p is 2/2^10.
    assert!(rows[4][6].contains("p = 1.95e-3"), "{}", rows[4][6]);
    let md = ablation_markdown(LocoAblation::Beta, &files).unwrap();
    assert_eq!(md.lines().count(), 2 + 6);
}

#[test]
fn the_connector_table_has_times_and_refuses_what_is_not_an_ablation() {
    let f = tight(&[("g2sd-linear", -0.3)]);
    let rows = ablation_rows(LocoAblation::Connector, std::slice::from_ref(&f)).unwrap();
    assert_eq!(rows.len(), 10);
    assert_eq!(LocoAblation::Connector.header().len(), rows[0].len());
    assert!(rows[2][6].starts_with("Hopper "), "{}", rows[2][6]);
    assert_eq!(rows[3][6], "0.002", "the paper's linear connector time");
    // Control: the same file has no β run.
    let err = ablation_rows(LocoAblation::Beta, std::slice::from_ref(&f)).unwrap_err();
    assert!(err.contains("no run of the beta ablation"), "{err}");
    // Control: the Table 2 roof is not the ablations' roof.
    let mut off = f.clone();
    off.roof = 1.6;
    off.scene = "hopper-roof".into();
    let err = ablation_rows(LocoAblation::Connector, &[off]).unwrap_err();
    assert!(err.contains("hopper-roof-tight"), "{err}");
    assert!(
        LocoAblation::parse("gamma")
            .unwrap_err()
            .contains("beta or connector")
    );
}
