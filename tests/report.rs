//! `g2sd report`: a report from small synthetic results parses as PDF with the expected pages
//! and table values; missing or inconsistent results directories are refused; a graph built from
//! another dataset is refused.

use std::path::Path;

use g2sd::report::results::{Provenance, Results};
use g2sd::report::{ReportError, ReportFormat, Verdict, write_report, write_report_as};
use g2sd::reproduce::stages::{self, TheoryConfig};

/// Small theory sections (seconds, not minutes) with fixed seeds.
fn synthetic() -> Results {
    let config = TheoryConfig {
        lemma_samples: 20_000,
        segment_samples: 5_000,
        rupture_samples: 20_000,
        max_segments: 120,
        alpha: 1e-6,
        seed: 7,
    };
    let mut r = Results::new(Provenance {
        code_version: "test".into(),
        machine: "test machine".into(),
        threads: 1,
        command: "synthetic".into(),
        seeds: vec![("theory".into(), 7)],
        hashes: vec![],
        stage_seconds: vec![("lemma".into(), 0.5)],
    });
    r.lemma = Some(stages::lemma_stage(&config).unwrap());
    r.theorem2 = Some(stages::theorem2_stage(&config).unwrap());
    r.theorem1 = Some(stages::theorem1_stage(&config).unwrap());
    r
}

fn page_text(doc: &lopdf::Document) -> Vec<String> {
    let pages: Vec<u32> = doc.get_pages().keys().copied().collect();
    pages
        .iter()
        .map(|&p| doc.extract_text(&[p]).unwrap())
        .collect()
}

#[test]
fn report_pdf_parses_with_expected_pages_and_values() {
    let results = synthetic();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("reports/synthetic");
    let summary = write_report(&results, &out).unwrap();
    for f in [
        "report.md",
        "report.pdf",
        "results.json",
        "figures/lemma.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(out.join("figures/theorem2.svg").is_file());
    // No temporary directory is left beside the report.
    let siblings: Vec<_> = std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(siblings.len(), 1, "{siblings:?}");

    let doc = lopdf::Document::load(out.join("report.pdf")).unwrap();
    let pages = doc.get_pages().len();
    assert_eq!(pages, summary.pages);
    // Claims (2 pages), theory figures (3 pages), planner section and provenance (1 page).
    assert!((5..=8).contains(&pages), "{pages} pages");
    let text = page_text(&doc);
    assert!(
        text.last()
            .unwrap()
            .contains(&format!("page {pages} of {pages}")),
        "footer: {}",
        text.last().unwrap()
    );
    // Wrapped cells put line breaks inside phrases: compare with whitespace collapsed.
    let all = text
        .join(" ")
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    // Values from the claims table, computed from the results.
    let cp = &results.lemma.as_ref().unwrap().monte_carlo;
    assert!(all.contains(&format!(
        "{} of {} Monte-Carlo intervals",
        cp.len(),
        cp.len()
    )));
    assert!(all.contains("holds as corrected"));
    assert!(all.contains("Refuted"));
    assert!(all.contains("not yet checked"));
    let c = &results.theorem2.as_ref().unwrap().curves[0];
    assert!(all.contains(&format!(
        "vacuous on [{:.2}, {:.1}]",
        c.m_minus.unwrap(),
        c.m_plus.unwrap()
    )));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| Claim (paper) | Verdict |"));
    assert!(
        md.contains("![Figure 1. Lemma."),
        "markdown links the figures"
    );

    let verdicts: Vec<Verdict> = summary.claims.iter().map(|c| c.verdict).collect();
    assert_eq!(verdicts[0], Verdict::Holds, "Lemma bound");
    assert_eq!(verdicts[2], Verdict::Holds, "Theorem 2 chain");
    assert_eq!(verdicts[3], Verdict::HoldsAsCorrected, "Theorem 2 shape");

    // Rewriting replaces the report whole.
    let again = write_report(&results, &out).unwrap();
    assert_eq!(again.pages, pages);
}

#[test]
fn a_broken_bound_is_reported_as_not_holding() {
    let mut results = synthetic();
    let lemma = results.lemma.as_mut().unwrap();
    lemma.grid[30].upper = lemma.grid[30].q * 0.5;
    let claims = g2sd::report::claims(&results);
    assert_eq!(claims[0].verdict, Verdict::DoesNotHold);
}

fn load_err(dir: &Path) -> String {
    Results::load(dir).unwrap_err().to_string()
}

#[test]
fn missing_or_inconsistent_results_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing");
    assert_eq!(
        load_err(&missing),
        format!(
            "{}: no results.json here; run `g2sd reproduce --out DIR` first, then `g2sd report --results DIR`",
            missing.display()
        )
    );
    std::fs::write(
        dir.path().join("results.json"),
        "{\"format\": \"g2sd-results/0\"}",
    )
    .unwrap();
    assert!(
        load_err(dir.path()).contains("format \"g2sd-results/0\", expected \"g2sd-results/1\"")
    );

    let mut results = synthetic();
    let mc = &mut results.lemma.as_mut().unwrap().monte_carlo[0];
    mc.hits = mc.trials + 1;
    results.save(dir.path()).unwrap();
    let err = Results::load(dir.path()).unwrap_err();
    assert!(matches!(err, ReportError::Inconsistent(_)), "{err}");
    assert!(err.to_string().contains("hits in"), "{err}");
    let out = dir.path().join("report");
    assert!(write_report(&results, &out).is_err());
    assert!(!out.exists(), "no half-written report");
}

#[test]
fn a_graph_from_another_dataset_is_refused() {
    use g2sd::dataset::{GeneratorConfig, generate};
    let data = generate(
        &GeneratorConfig {
            steps: 5_000,
            seed: 3,
            ..GeneratorConfig::default()
        },
        |_| {},
    )
    .unwrap();
    let scene = g2sd::env::Scene::load("paper").unwrap();
    let graph = stages::cell_graph(&data, std::slice::from_ref(&scene)).unwrap();
    stages::check_graph_inputs(&graph, &data.meta.content_hash, "cells").unwrap();
    let err = stages::check_graph_inputs(&graph, "0123", "cells").unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "the graph was built from dataset {} but the dataset is 0123; rebuild it with `g2sd graph build` or pass the matching dataset",
            data.meta.content_hash
        )
    );
    let err = stages::check_graph_inputs(&graph, &data.meta.content_hash, "abc").unwrap_err();
    assert!(
        err.to_string()
            .contains("built with VQ-VAE cells but the VQ-VAE is abc")
    );
}

/// A summary of `n` episodes for `method` with the given success rate and Safety-SPEC minimum.
fn summary(method: &str, scene: &str, success: f64, spec_min: f64) -> g2sd::eval::Summary {
    g2sd::eval::Summary {
        method: method.into(),
        scene: scene.into(),
        episodes: 10,
        success,
        fail_wall: 1.0 - success,
        fail_obst: 0.0,
        fail_time: 0.0,
        no_route: 0.0,
        plan_spec_min: Some(spec_min),
        plan_spec_mean: Some(spec_min + 1.0),
        exec_spec_min: Some(spec_min),
        exec_spec_mean: Some(spec_min + 1.0),
        plan_spec_positive: 1.0,
        plan_len_mean: 384.0,
        plan_len_std: 0.0,
        time_median: 1.0,
        time_mean: 1.0,
        phase_means: Default::default(),
        safety_total: None,
        geometry: None,
    }
}

#[test]
fn the_planner_and_analysis_sections_compute_their_verdicts_and_draw_the_plans() {
    use g2sd::analysis::{RuptureSummary, SegmentPair, bridge_report};
    use g2sd::report::results::{AnalysisSection, ExamplePlans, PlannerSection};
    use rand::SeedableRng;
    let mut r = synthetic();
    let line: Vec<[f64; 2]> = (0..50).map(|i| [1.0 + 0.1 * i as f64, 1.0]).collect();
    r.planner = Some(PlannerSection {
        model: "synthetic".into(),
        model_step: 1,
        seed: 0,
        // G2SD better on success, worse on Safety-SPEC than SafeDiffuser: the ranking fails.
        summaries: vec![
            summary("g2sd", "paper", 0.5, -0.2),
            summary("safediffuser", "paper", 0.1, -0.1),
        ],
        examples: vec![ExamplePlans {
            scene: "paper".into(),
            episode: 0,
            start: [1.0, 1.0],
            goal: [5.9, 1.0],
            plans: vec![
                (
                    "g2sd".into(),
                    line.clone(),
                    0.3,
                    g2sd::eval::Outcome::Success,
                ),
                (
                    "safediffuser".into(),
                    line,
                    0.2,
                    g2sd::eval::Outcome::FailWall,
                ),
            ],
        }],
    });
    // Exact bridges on both sides of the anchor.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let scale = g2sd_monte_carlo::bridge::BridgeScale::new(0.1, 31.0).unwrap();
    let pairs: Vec<SegmentPair> = (0..4)
        .map(|k| SegmentPair {
            left: (0..20).map(|_| scale.grid_path(&mut rng, 31)).collect(),
            right: (0..20).map(|_| scale.grid_path(&mut rng, 31)).collect(),
            sample_set: k,
        })
        .collect();
    let rupture = RuptureSummary {
        episodes: 3,
        episodes_active: 3,
        fraction_dominated: 1.0,
        median_ratio: Some(2.0),
        max_ratio: Some(50.0),
        dominated_state_fraction: Some(0.6),
        median_longest_run: Some(10),
        proxy: None,
    };
    r.analysis = Some(AnalysisSection {
        model_step: 1,
        scene: "paper".into(),
        episodes: 3,
        rupture: vec![("safediffuser".into(), rupture)],
        bridges: bridge_report(&pairs, 19, &mut rng),
    });
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("planner");
    let summary = write_report(&r, &out).unwrap();
    assert!(out.join("figures/plans-paper.png").is_file());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("paper's Table 1"),
        "the paper's row beside ours"
    );
    assert!(md.contains("Empirical checks on the planner"));
    let verdict = |prefix: &str| {
        summary
            .claims
            .iter()
            .find(|c| c.claim.contains(prefix))
            .unwrap_or_else(|| panic!("{prefix}"))
            .verdict
    };
    assert_eq!(
        verdict("best Safety-SPEC and success rate"),
        Verdict::DoesNotHold
    );
    assert_eq!(verdict("safety force"), Verdict::Holds);
    assert_eq!(verdict("G2SD success rate 0.98"), Verdict::DoesNotHold);
    // The same ranking with G2SD ahead on both columns holds.
    if let Some(p) = r.planner.as_mut() {
        p.summaries[0].plan_spec_min = Some(-0.05);
    }
    let ranked = g2sd::report::claims(&r)
        .into_iter()
        .find(|c| c.claim.contains("best Safety-SPEC"))
        .unwrap();
    assert_eq!(ranked.verdict, Verdict::Holds, "{}", ranked.numbers);
}

#[test]
fn the_report_has_a_table2_section_with_verdicts_when_given_locomotion_results() {
    // The committed Hopper records (10 episodes, every method), stripped as `g2sd report
    // --loco-results` stores them.
    let file = g2sd::locomotion::results::LocoEvalFile::load(std::path::Path::new(
        "reports/locomotion/table2-hopper-roof-10.json.gz",
    ))
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let stripped = file.without_traces();
    assert!(
        stripped
            .runs
            .iter()
            .all(|r| r.episodes.iter().all(|e| e.calls.is_empty()))
    );
    let mut results = synthetic();
    let out = dir.path().join("report");
    write_report(&results, &out).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    // Control: no locomotion results, no section.
    assert!(!md.contains("Locomotion (Table 2)"));
    results.locomotion = Some(vec![stripped]);
    write_report(&results, &out).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Locomotion (Table 2)"));
    assert!(
        md.contains("0.444 ± 0.058"),
        "the paper's Diffuser row beside ours"
    );
    // The verdicts computed from the records: Safety-SPEC in the paper's protocol is lower for
    // G2SD than for the baselines on these runs.
    let row = md
        .lines()
        .find(|l| l.contains("best Safety-SPEC and Score"))
        .unwrap();
    assert!(row.contains("does not hold"), "{row}");
    // The stored results round-trip with the section.
    let again = g2sd::report::Results::load(&out).unwrap();
    assert_eq!(again.locomotion, results.locomotion);
}

/// Whether the glyph of `c` (by the full font's character map; a subset has none) has an
/// outline in `face`.
fn has_outline(face: &ttf_parser::Face<'_>, whole: &ttf_parser::Face<'_>, c: char) -> bool {
    struct Sink;
    impl ttf_parser::OutlineBuilder for Sink {
        fn move_to(&mut self, _: f32, _: f32) {}
        fn line_to(&mut self, _: f32, _: f32) {}
        fn quad_to(&mut self, _: f32, _: f32, _: f32, _: f32) {}
        fn curve_to(&mut self, _: f32, _: f32, _: f32, _: f32, _: f32, _: f32) {}
        fn close(&mut self) {}
    }
    whole
        .glyph_index(c)
        .and_then(|g| face.outline_glyph(g, &mut Sink))
        .is_some()
}

/// Whether `text` (Typst source) closes every bracket it opens, outside string literals.
fn typst_balanced(text: &str) -> bool {
    let mut stack = Vec::new();
    let mut in_string = false;
    let mut escaped = false;
    for c in text.chars() {
        if in_string {
            match (escaped, c) {
                (true, _) => escaped = false,
                (false, '\\') => escaped = true,
                (false, '"') => in_string = false,
                _ => {}
            }
            continue;
        }
        match c {
            '"' => in_string = true,
            '(' | '[' | '{' => stack.push(c),
            ')' | ']' | '}' => {
                let open = match c {
                    ')' => '(',
                    ']' => '[',
                    _ => '{',
                };
                if stack.pop() != Some(open) {
                    return false;
                }
            }
            _ => {}
        }
    }
    stack.is_empty() && !in_string
}

#[test]
fn the_pdf_is_typeset_with_vector_figures_a_subset_font_numbering_and_bookmarks() {
    let results = synthetic();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("typeset");
    let formats = [
        ReportFormat::Markdown,
        ReportFormat::Pdf,
        ReportFormat::Typst,
    ];
    let summary = write_report_as(&results, &out, &formats).unwrap();
    let bytes = std::fs::read(out.join("report.pdf")).unwrap();
    assert!(bytes.len() < 500_000, "{} bytes", bytes.len());
    let doc = lopdf::Document::load_mem(&bytes).unwrap();
    assert_eq!(doc.get_pages().len(), summary.pages);

    // No raster images: figures are paths and text.
    let mut images = 0;
    let mut font_program = None;
    let mut base_fonts = Vec::new();
    for obj in doc.objects.values() {
        if let Ok(stream) = obj.as_stream() {
            if stream.dict.get(b"Subtype").and_then(|s| s.as_name()).ok() == Some(b"Image") {
                images += 1;
            }
        }
        if let Ok(dict) = obj.as_dict() {
            if let Ok(file) = dict.get(b"FontFile2").and_then(|f| f.as_reference()) {
                font_program = Some(file);
            }
            if let Ok(name) = dict.get(b"BaseFont").and_then(|n| n.as_name()) {
                base_fonts.push(String::from_utf8_lossy(name).into_owned());
            }
        }
    }
    assert_eq!(images, 0, "the PDF embeds bitmaps");
    // The font is a subset, tagged as one (six capitals and `+`).
    for name in &base_fonts {
        let (tag, rest) = name.split_once('+').expect("a subset tag");
        assert!(
            tag.len() == 6 && tag.chars().all(|c| c.is_ascii_uppercase()),
            "{name}"
        );
        assert_eq!(rest, "DejaVuSans");
    }
    let program = doc
        .get_object(font_program.expect("an embedded TrueType program"))
        .unwrap()
        .as_stream()
        .unwrap()
        .decompressed_content()
        .unwrap();
    let full = std::fs::read("assets/fonts/DejaVuSans.ttf").unwrap();
    assert!(
        program.len() * 8 < full.len(),
        "subset {} of {} bytes",
        program.len(),
        full.len()
    );
    let subset = ttf_parser::Face::parse(&program, 0).unwrap();
    let whole = ttf_parser::Face::parse(&full, 0).unwrap();
    let text = page_text(&doc).join(" ");
    for c in text.chars().filter(|c| !c.is_whitespace()) {
        assert!(
            has_outline(&subset, &whole, c),
            "{c:?} is printed but has no outline"
        );
    }
    // Control: a glyph the report never prints is in the full font and not in the subset.
    assert!(!text.contains('Ж'));
    assert!(has_outline(&whole, &whole, 'Ж') && !has_outline(&subset, &whole, 'Ж'));

    // The figure pages draw paths: many path-painting operators.
    let figure_page = page_text(&doc)
        .iter()
        .position(|t| t.contains("Figure 1."))
        .expect("a numbered figure caption");
    let page_id = doc.get_pages()[&(figure_page as u32 + 1)];
    let ops = doc.get_and_decode_page_content(page_id).unwrap().operations;
    let paths = ops
        .iter()
        .filter(|o| matches!(o.operator.as_str(), "l" | "c"))
        .count();
    assert!(paths > 200, "{paths} path segments on the figure page");

    // Mathematics set, references resolved, tables numbered, a contents list.
    for literal in ["^{", "_{", "@fig:", "@tab:"] {
        assert!(!text.contains(literal), "literal {literal} in the PDF text");
    }
    let collapsed = text.split_whitespace().collect::<Vec<_>>().join(" ");
    for wanted in [
        "Contents",
        "Table 1. The paper's claims",
        "Figure 2. Theorem 2.",
    ] {
        assert!(collapsed.contains(wanted), "{wanted:?} missing");
    }
    // Bookmarks: one per section heading, and the contents entries link to them.
    let catalog = doc.catalog().unwrap();
    let outlines = doc
        .get_object(catalog.get(b"Outlines").unwrap().as_reference().unwrap())
        .unwrap()
        .as_dict()
        .unwrap();
    let count = outlines.get(b"Count").unwrap().as_i64().unwrap();
    let headings = ["Claims", "Theory", "Planner", "Provenance"];
    assert!(count >= headings.len() as i64, "{count} bookmarks");
    let first_page = doc.get_pages()[&1];
    let annots = doc
        .get_dictionary(first_page)
        .unwrap()
        .get(b"Annots")
        .unwrap()
        .as_array()
        .unwrap()
        .len();
    assert!(annots >= headings.len(), "{annots} links in the contents");

    // Markdown carries the same numbering and renders the scripts.
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("*Table 1. The paper's claims"));
    assert!(md.contains("<sup>−2b²</sup>"));
    assert!(!md.contains("@fig:") && !md.contains("^{"));
    // Typst: labelled figures and tables, references, balanced brackets.
    let typ = std::fs::read_to_string(out.join("report.typ")).unwrap();
    assert!(typ.contains("<fig:lemma>") && typ.contains("<tab:claims>"));
    assert!(typ.contains("@fig:lemma") && typ.contains("image(\"figures/lemma.svg\""));
    assert!(typst_balanced(&typ));
    assert!(
        !typst_balanced("#figure(table([a]) <x>"),
        "control: an unclosed bracket"
    );
}
