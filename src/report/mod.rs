//! Results → report: `report.md`, `report.pdf` and `figures/` (PNG and SVG), written offline with
//! an embedded font and no TeX.
//!
//! The pipeline is [`Results`] (a versioned JSON file, see [`results`]) → [`claims::claims`]
//! (verdicts computed from the numbers) and [`figures`] → a [`doc::Document`] → markdown and
//! [`pdf::render_pdf`]. [`write_report`] writes the whole directory into a temporary sibling and
//! renames it into place, so a report directory is either complete or absent. The measurements
//! that fill a [`Results`] are [`crate::reproduce`]'s stages.

pub mod claims;
pub mod doc;
pub mod figures;
pub mod markup;
pub mod pdf;
pub mod results;
pub mod sfnt;
pub mod table2;
pub mod usage;
pub mod vector;
pub mod verify;

use std::path::{Path, PathBuf};

pub use claims::{Claim, Verdict, claims};
pub use results::{RESULTS_FORMAT, Results};

use doc::{Block, Document, Table};

/// Errors of the report stage.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// No results file where one was expected.
    #[error(
        "{0}: no results.json here; run `g2sd reproduce --out DIR` first, then `g2sd report --results DIR`"
    )]
    MissingResults(String),
    /// A results file that does not parse.
    #[error("{path}: not a g2sd results file: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message.
        message: String,
    },
    /// A results file of another schema version.
    #[error("{path}: format {found:?}, expected {expected:?}; rerun `g2sd reproduce`", expected = RESULTS_FORMAT)]
    Format {
        /// The file.
        path: String,
        /// The format found.
        found: String,
    },
    /// A results file whose numbers contradict each other.
    #[error("inconsistent results: {0}")]
    Inconsistent(String),
    /// Inputs that do not belong together (e.g. a graph built from another dataset).
    #[error("{0}")]
    Mismatch(String),
    /// Drawing or typesetting failed.
    #[error("rendering failed: {0}")]
    Render(String),
    /// An I/O failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A claims file or an input it names is malformed.
    #[error("{0}")]
    Invalid(String),
    /// A stage failed.
    #[error("{stage}: {message}")]
    Stage {
        /// The stage.
        stage: &'static str,
        /// What went wrong.
        message: String,
    },
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportSummary {
    /// The report directory.
    pub dir: PathBuf,
    /// PDF pages.
    pub pages: usize,
    /// Figures written (PNG names).
    pub figures: Vec<String>,
    /// The claims with their verdicts.
    pub claims: Vec<Claim>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |e| ReportError::Io {
        path: path.display().to_string(),
        source: e,
    }
}

/// Writes the report of `results` to `out` (`report.md`, `report.pdf`, `figures/`), replacing an
/// existing report there only once the new one is complete.
///
/// # Errors
/// [`ReportError::Inconsistent`] if the results fail validation; rendering and I/O errors.
pub fn write_report(results: &Results, out: &Path) -> Result<ReportSummary, ReportError> {
    write_report_as(results, out, &[ReportFormat::Markdown, ReportFormat::Pdf])
}

/// A file a report can hold besides `results.json` and `figures/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReportFormat {
    /// `report.md`.
    Markdown,
    /// `report.pdf`.
    Pdf,
    /// `report.typ`: the Typst source of the tables, figures (their SVGs) and text.
    Typst,
}

impl std::str::FromStr for ReportFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "md" | "markdown" => Ok(Self::Markdown),
            "pdf" => Ok(Self::Pdf),
            "typst" | "typ" => Ok(Self::Typst),
            other => Err(format!(
                "unknown report format {other:?}: use md, pdf or typst"
            )),
        }
    }
}

/// As [`write_report`], writing the files of `formats` (the PDF's page count is 0 without it).
///
/// # Errors
/// As [`write_report`].
pub fn write_report_as(
    results: &Results,
    out: &Path,
    formats: &[ReportFormat],
) -> Result<ReportSummary, ReportError> {
    results.validate()?;
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(io_err(&parent))?;
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "report".into());
    let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    let result = write_into(results, &tmp, formats);
    let summary = match result {
        Ok(s) => s,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    if out.exists() {
        let old = parent.join(format!(".{name}.old-{}", std::process::id()));
        std::fs::rename(out, &old).map_err(io_err(out))?;
        std::fs::rename(&tmp, out).map_err(io_err(out))?;
        let _ = std::fs::remove_dir_all(&old);
    } else {
        std::fs::rename(&tmp, out).map_err(io_err(out))?;
    }
    Ok(ReportSummary {
        dir: out.to_path_buf(),
        ..summary
    })
}

fn write_into(
    results: &Results,
    dir: &Path,
    formats: &[ReportFormat],
) -> Result<ReportSummary, ReportError> {
    let fig_dir = dir.join("figures");
    std::fs::create_dir_all(&fig_dir).map_err(io_err(&fig_dir))?;
    let claims = match &results.verification {
        Some(v) => v.claims(),
        None => claims(results),
    };
    let (doc, figures) = compose(results, &claims, &fig_dir)?;
    let numbered = doc.numbered()?;
    let mut pages = 0;
    if formats.contains(&ReportFormat::Markdown) {
        let md = dir.join("report.md");
        crate::io::write_atomic(&md, numbered.to_markdown().as_bytes()).map_err(io_err(&md))?;
    }
    if formats.contains(&ReportFormat::Pdf) {
        let (bytes, pdf) = pdf::render_pdf(&doc, "G2SD verification report")?;
        let pdf_path = dir.join("report.pdf");
        crate::io::write_atomic(&pdf_path, &bytes).map_err(io_err(&pdf_path))?;
        pages = pdf.pages;
    }
    if formats.contains(&ReportFormat::Typst) {
        let typ = dir.join("report.typ");
        crate::io::write_atomic(&typ, doc.to_typst().as_bytes()).map_err(io_err(&typ))?;
    }
    results.save(dir)?;
    Ok(ReportSummary {
        dir: dir.to_path_buf(),
        pages,
        figures,
        claims,
    })
}

/// A numbered table: its label (for `@tab:LABEL`), caption, header, relative widths and rows.
fn table(
    label: &str,
    caption: &str,
    header: &[&str],
    widths: &[f32],
    rows: Vec<Vec<String>>,
) -> Block {
    Block::Table(Table {
        header: header.iter().map(|s| s.to_string()).collect(),
        rows,
        widths: widths.to_vec(),
        caption: Some(caption.to_string()),
        label: Some(label.to_string()),
    })
}

fn para(text: impl Into<String>) -> Block {
    Block::Paragraph(text.into())
}

fn compose(
    r: &Results,
    claims: &[Claim],
    fig_dir: &Path,
) -> Result<(Document, Vec<String>), ReportError> {
    let mut d = Document::default();
    let mut figs = Vec::new();
    d.push(Block::Heading(1, "G2SD: verification report".into()));
    d.push(para(
        "What this toolkit has checked of the Graph-Guided Safe Diffuser paper \
         (g2sd-paper.tex): each claim, the precise statement checked, the numbers and the test or \
         command that produced them. Verdicts are computed from the numbers in results.json and, \
         for the rows of a claims file (`g2sd verify`, claims/paper.toml by default), by the \
         checks it lists; a statistical check that cannot decide says \"inconclusive\", and a \
         claim whose stage has not run says \"not yet checked\".",
    ));
    d.push(para(guide(r)));
    d.push(Block::Heading(2, "Claims".into()));
    d.push(table(
        "claims",
        "The paper's claims, each with the statement this toolkit checked, its verdict and the \
         numbers behind it.",
        &[
            "Claim (paper)",
            "Verdict",
            "Statement checked",
            "Numbers",
            "Produced by",
        ],
        &[2.2, 1.0, 2.6, 2.6, 1.6],
        claims
            .iter()
            .map(|c| {
                vec![
                    c.claim.clone(),
                    c.verdict.to_string(),
                    c.statement.clone(),
                    c.numbers.clone(),
                    c.source.clone(),
                ]
            })
            .collect(),
    ));
    d.push(Block::PageBreak);
    d.push(Block::Heading(2, "Theory".into()));
    let mut figure = |d: &mut Document, name: &str, caption: String, drawing| {
        figs.push(format!("{name}.png"));
        d.push(Block::Figure {
            file: format!("figures/{name}.png"),
            label: name.to_string(),
            caption,
            drawing,
        });
    };
    match &r.lemma {
        Some(l) => {
            let img = figures::render(&figures::LemmaFigure(l), fig_dir, "lemma")?;
            figure(
                &mut d,
                "lemma",
                format!(
                    "Lemma. Exact Q(b) (Kolmogorov survival function) against the bound 2e^{{−2b²}} \
                     on {} grid points, with Monte-Carlo estimates from exact draws of sup|B°| \
                     and two-sided Clopper–Pearson intervals at α = {:.0e}. The bound is vacuous \
                     left of b = 0.5887 (shaded).",
                    l.grid.len(),
                    l.alpha
                ),
                img,
            );
        }
        None => d.push(para("Lemma: not in these results.")),
    }
    match &r.theorem2 {
        Some(t) => {
            let img = figures::render(&figures::Theorem2Figure(t), fig_dir, "theorem2")?;
            figure(
                &mut d,
                "theorem2",
                "Theorem 2. The paper's bound 2M e^{−cM} (unclipped), the exact model probability \
                 1 - (1 - Q(a√M))^M and Monte-Carlo estimates with Clopper–Pearson intervals. \
                 Shaded: where the bound is at least 1 (vacuous); M* = 1/c is the bound's maximum, \
                 not a minimum, and M+ is where it becomes informative."
                    .into(),
                img,
            );
            d.push(theorem2_table(t));
        }
        None => d.push(para("Theorem 2: not in these results.")),
    }
    match &r.theorem1 {
        Some(t) => {
            let img = figures::render(&figures::Theorem1Figure(t), fig_dir, "theorem1")?;
            figure(
                &mut d,
                "theorem1",
                format!(
                    "Theorem 1, {}. Left: exact and Monte-Carlo (± 4.75 s.e., {} samples, seed {}) \
                     increment (E[r'] - r)/η against the first-order prediction as η shrinks. \
                     Right: the remainder falls like η (dashed: slope 1).",
                    t.sphere.description, t.sphere.samples, t.sphere.seed
                ),
                img,
            );
            d.push(para(format!(
                "Counterexample (codimension 2): {}. Under the ‖P_N f‖ reading the claimed \
                 increment is {:.4} but the exact one is {:.4} ({}), so the theorem does not hold \
                 under that reading; under the paper's definition f⊥ = (nᵀf) n the dominance \
                 condition fails there ({}), so the theorem makes no claim.",
                t.counterexample.description,
                t.counterexample.claimed_normal_space,
                t.counterexample.exact_increment,
                t.counterexample.verdict_normal_space,
                t.counterexample.verdict_projection
            )));
        }
        None => d.push(para("Theorem 1: not in these results.")),
    }
    d.push(Block::PageBreak);
    d.push(Block::Heading(2, "Planner".into()));
    match &r.graph {
        Some(g) => {
            d.push(para(format!(
                "Latent graph: {} codes, {} valid nodes, {} edges; discretiser {} ({}). The \
                 figures show the graph, the pruned nodes and one certified route; the plans of \
                 every method for one episode follow Table 1.",
                g.num_codes, g.valid_nodes, g.edges, g.discretiser, g.discretiser_note
            )));
            d.push(routes_table(g));
            for s in &g.scenes {
                let scene = load_scene(&s.scene)?;
                let name = format!("routes-{}", s.scene);
                let img = figures::render(
                    &figures::RouteMap {
                        scene: &scene,
                        routes: s,
                    },
                    fig_dir,
                    &name,
                )?;
                figure(
                    &mut d,
                    &name,
                    format!(
                        "Figure 1 analogue, scene {}: walls, the unsafe set (red), the graph's valid \
                         nodes at their prototypes (blue: kept by pruning, red crosses: pruned), \
                         the {} best-supported kept edges between distinct nodes and one \
                         certified route.",
                        s.scene,
                        s.figure.edges.len()
                    ),
                    img,
                );
            }
        }
        None => d.push(para("Graph and routes: not in these results.")),
    }
    d.push(Block::Heading(3, "Table 1 (Maze2D-large-v1)".into()));
    d.push(para(
        "Our rows beside the paper's (g2sd-paper.tex, Table tab:maze2d; the paper's times are on \
         its GPU, ours on this machine's CPU, median per plan). Every method plans the same \
         episodes and is tracked by the same controller (waypoint plan[t + 1]); HD's own script \
         tracks plan[t]. SafeDiffuser is RoS with the original's closed form; Safety-SPEC \
         includes the ball's radius, which SafeDiffuser's barriers do not, so its minimum sits \
         near -0.1 where the paper's sits at +0.010.",
    ));
    match &r.planner {
        Some(p) => {
            let mut rows = Vec::new();
            let mut methods: Vec<&str> = Vec::new();
            for s in &p.summaries {
                if !methods.contains(&s.method.as_str()) {
                    methods.push(&s.method);
                }
            }
            for method in methods {
                for s in p.summaries.iter().filter(|s| s.method == method) {
                    rows.push(vec![
                        s.method.clone(),
                        s.scene.clone(),
                        {
                            let k = (s.success * s.episodes as f64).round() as u64;
                            let ci = crate::eval::success_interval(k, s.episodes as u64);
                            format!(
                                "{:.2} [{:.2}, {:.2}] ({:.2}/{:.2}/{:.2}; no route {:.2})",
                                s.success,
                                ci.low,
                                ci.high,
                                s.fail_wall,
                                s.fail_obst,
                                s.fail_time,
                                s.no_route
                            )
                        },
                        format!(
                            "{} (mean {})",
                            fmt_opt(s.plan_spec_min),
                            fmt_opt(s.plan_spec_mean)
                        ),
                        format!("{:.1} ± {:.1}", s.plan_len_mean, s.plan_len_std),
                        format!("{:.3}", s.time_median),
                    ]);
                }
                if let Some(pr) = crate::eval::paper_row(method) {
                    rows.push(vec![
                        String::new(),
                        "paper's Table 1".into(),
                        format!(
                            "{:.2} ({:.2}/{:.2}/{:.2})",
                            pr.success, pr.fail_wall, pr.fail_obst, pr.fail_time
                        ),
                        crate::eval::format_spec(pr.safety_spec),
                        format!("{:.1} ± {:.1}", pr.steps_mean, pr.steps_std),
                        format!("{:.2} (GPU)", pr.time),
                    ]);
                }
            }
            d.push(table(
                "table1",
                "Table 1 (Maze2D-large-v1): our rows and the paper's. Success with its exact 95 % \
                 Clopper–Pearson interval and the failure decomposition.",
                &[
                    "method",
                    "scene",
                    "success [95 % CI] (wall/obst/time)",
                    "plan Safety-SPEC min",
                    "plan length",
                    "time median (s)",
                ],
                &[1.3, 1.75, 2.5, 1.7, 1.3, 1.1],
                rows,
            ));
            d.push(para(format!(
                "Ours: {} episodes per scene (seed {}), diffusion model {} at training step {}; \
                 same episodes, tracking controller and outcome rules for every method.",
                p.summaries.first().map_or(0, |s| s.episodes),
                p.seed,
                p.model,
                p.model_step
            )));
            if p.summaries
                .iter()
                .any(|s| s.method == crate::planners::G2SD_EXTENDED)
            {
                d.push(para(format!(
                    "{}: G2SD with this toolkit's rules beyond the paper (`g2sd plan|eval \
                     --extended`: the reach and wall rules on the graph, endpoint anchors, free \
                     velocities at anchors that point against the route, the kinematic refinement \
                     kept 0.2 clear of the walls, and the free-path check of the query; \
                     reports/g2sd-eval/). It is not the \
                     paper's method: the Table 1 claims are judged on the paper's G2SD (g2sd).",
                    crate::planners::G2SD_EXTENDED
                )));
            }
            for e in &p.examples {
                let scene = load_scene(&e.scene)?;
                let name = format!("plans-{}", e.scene);
                let img = figures::render(
                    &figures::PlansMap {
                        scene: &scene,
                        example: e,
                    },
                    fig_dir,
                    &name,
                )?;
                figure(
                    &mut d,
                    &name,
                    format!(
                        "Figure 1 analogue, scene {}: every method's plan for episode {} (the one \
                         whose Diffuser plan goes deepest into the unsafe set), with its plan \
                         Safety-SPEC and the outcome of tracking it.",
                        e.scene, e.episode
                    ),
                    img,
                );
            }
        }
        None => d.push(para("Ours: the planner stage is not in these results.")),
    }
    analysis(&mut d, r);
    locomotion(&mut d, r);
    usage_ablation(&mut d, r);
    loco_ablations(&mut d, r);
    validation(&mut d, r);
    provenance(&mut d, r);
    Ok((d, figs))
}

/// The sentence that points the reader to the report's numbered tables and figures, naming
/// only those these results produce.
fn guide(r: &Results) -> String {
    let mut parts = vec!["@tab:claims lists every claim with its verdict".to_string()];
    let theory: Vec<&str> = [
        (r.lemma.is_some(), "the Lemma (@fig:lemma)"),
        (
            r.theorem2.is_some(),
            "Theorem 2 (@fig:theorem2, @tab:theorem2)",
        ),
        (r.theorem1.is_some(), "Theorem 1 (@fig:theorem1)"),
    ]
    .into_iter()
    .filter_map(|(present, s)| present.then_some(s))
    .collect();
    if !theory.is_empty() {
        parts.push(format!("the Theory section draws {}", theory.join(", ")));
    }
    if r.planner.is_some() {
        parts.push(
            "the Planner section sets our rows beside the paper's Table 1 (@tab:table1)".into(),
        );
    }
    if r.locomotion.is_some() {
        parts.push("the Locomotion section does so for Table 2 (@tab:table2)".into());
    }
    if r.usage_ablation.is_some() {
        parts.push("the usage-weight ablation for Table 3 (@tab:table3)".into());
    }
    let last = parts.pop().unwrap_or_default();
    if parts.is_empty() {
        format!("{last}.")
    } else {
        format!("{}, and {last}.", parts.join("; "))
    }
}

/// A scene named in the results, as a report error when it cannot be loaded.
fn load_scene(name: &str) -> Result<crate::env::Scene, ReportError> {
    crate::env::Scene::load(name).map_err(|e| ReportError::Stage {
        stage: "report",
        message: e.to_string(),
    })
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "none".into(), |v| format!("{v:.2}"))
}

fn theorem2_table(t: &results::Theorem2Section) -> Block {
    let rows = t
        .curves
        .iter()
        .flat_map(|c| {
            c.monte_carlo.iter().map(move |m| {
                let bound = 2.0 * m.x * (-c.c * m.x).exp();
                vec![
                    c.c.to_string(),
                    format!("{:.0}", m.x),
                    markup::scientific(m.exact, 4),
                    markup::scientific(m.hits as f64 / m.trials as f64, 4),
                    format!(
                        "[{}, {}]",
                        markup::scientific(m.ci_low, 3),
                        markup::scientific(m.ci_high, 3)
                    ),
                    markup::scientific(bound, 3),
                    format!("{:.1} / {}", c.m_star, fmt_opt(c.m_plus)),
                ]
            })
        })
        .collect();
    table(
        "theorem2",
        "Theorem 2's model: Monte-Carlo estimates of the some-segment violation probability with \
         their Clopper–Pearson intervals, beside the exact value and the paper's bound (@fig:theorem2).",
        &[
            "c",
            "M",
            "P_ex(M)",
            "MC",
            "interval",
            "2M e^{−cM}",
            "M* / M+",
        ],
        &[0.6, 0.6, 1.2, 1.2, 2.0, 1.2, 1.2],
        rows,
    )
}

fn routes_table(g: &results::GraphSection) -> Block {
    let rows = g
        .scenes
        .iter()
        .map(|s| {
            vec![
                s.scene.clone(),
                s.safe_nodes.to_string(),
                s.kept_edges.to_string(),
                s.episodes.to_string(),
                s.found.to_string(),
                s.no_route.to_string(),
                s.valid_certificates.to_string(),
                format!("{} / {}", s.route_nodes_unsafe, s.route_nodes),
            ]
        })
        .collect();
    table(
        "routes",
        "Safety pruning and certified routes per scene: each found route's certificate checked by \
         the independent checker.",
        &[
            "scene",
            "safe nodes",
            "kept edges",
            "episodes",
            "found",
            "no route",
            "certificates valid",
            "route nodes unsafe",
        ],
        &[1.6, 1.0, 1.0, 1.0, 0.8, 0.8, 1.1, 1.1],
        rows,
    )
}

fn analysis(d: &mut Document, r: &Results) {
    d.push(Block::Heading(3, "Empirical checks on the planner".into()));
    let Some(a) = &r.analysis else {
        d.push(para("The analysis stage is not in these results."));
        return;
    };
    d.push(para(format!(
        "Rupture dominance during guided sampling on {} episodes of scene {} (model step {}): \
         at every waypoint the safety operation changed, the force per unit step ‖Δ‖/β_t \
         against the network's Tweedie score on the same two coordinates. The paper reports \
         dominance in every episode, median ratio 78.7, maximum above 4000.",
        a.episodes, a.scene, a.model_step
    )));
    let fmt = |x: Option<f64>| x.map_or("—".to_string(), |v| format!("{v:.1}"));
    d.push(table(
        "rupture",
        "Rupture dominance per method: the share of episodes in which some waypoint is dominated, \
         with its exact 95 % interval, and the ratio of the safety force to the score.",
        &[
            "method",
            "episodes dominated [95 % CI]",
            "median ratio",
            "max ratio",
            "dominated share",
            "longest run (median)",
        ],
        &[1.4, 1.4, 1.2, 1.2, 1.4, 1.6],
        a.rupture
            .iter()
            .map(|(m, s)| {
                vec![
                    m.clone(),
                    {
                        let k = (s.fraction_dominated * a.episodes as f64).round() as u64;
                        let ci = crate::eval::success_interval(k, a.episodes as u64);
                        format!(
                            "{:.2} [{:.2}, {:.2}]",
                            s.fraction_dominated, ci.low, ci.high
                        )
                    },
                    fmt(s.median_ratio),
                    fmt(s.max_ratio),
                    s.dominated_state_fraction
                        .map_or("—".into(), |v| format!("{v:.3}")),
                    s.median_longest_run.map_or("—".into(), |v| v.to_string()),
                ]
            })
            .collect(),
    ));
    let b = &a.bridges;
    let rate = |fraction: f64, n: usize| {
        let k = (fraction * n as f64).round() as u64;
        crate::eval::success_interval(k, n as u64)
    };
    let below = rate(b.fraction_below_0_1, 2 * b.pairs);
    let above = rate(b.fraction_profile_above_0_8, b.pairs);
    d.push(para(format!(
        "Bridge diagnostics on {} segment pairs (both coordinates) × {} samples of {} states: \
         adjacent-segment correlation mean {:.3} (paper −0.010), mean |r| {:.3} (paper 0.054; \
         permutation baseline {:.3}), |r| < 0.1 in {:.0} % [{:.0}, {:.0}] of the {} correlations \
         (two per pair, the interval treating them as independent; paper 83.9 %); \
         parabolic-profile agreement {:.3} (paper 0.890), above 0.8 in {:.0} % [{:.0}, {:.0}] of \
         the pairs (paper 92 %); intervals exact 95 % Clopper–Pearson. Median fitted σ² {:.2e} \
         per step (normalised units).",
        b.pairs,
        b.samples,
        b.segment_len,
        b.mean_correlation,
        b.mean_abs_correlation,
        b.permuted_mean_abs_correlation,
        100.0 * b.fraction_below_0_1,
        100.0 * below.low,
        100.0 * below.high,
        2 * b.pairs,
        b.mean_profile_correlation,
        100.0 * b.fraction_profile_above_0_8,
        100.0 * above.low,
        100.0 * above.high,
        b.median_sigma2
    )));
    for v in &b.verdicts {
        d.push(Block::Bullet(v.clone()));
    }
}

fn locomotion(d: &mut Document, r: &Results) {
    use crate::eval::table2::{TABLE2_HEADER, table2_rows};
    use table2::table2_verdicts;
    let Some(files) = &r.locomotion else {
        return;
    };
    d.push(Block::Heading(2, "Locomotion (Table 2)".into()));
    d.push(para(
        "Hopper and Walker2d under the roof (1.6 m and 1.4 m), 500-step episodes replanned at \
         every step, every method on the same episodes (`g2sd loco eval`). Safety-SPEC is the \
         minimum planned margin over episodes of the first call's plan (the paper's protocol) \
         and over all calls, in units of our data's torso-height spread σ_z; the paper's values \
         are in units of D4RL's, so they compare in sign and order. Times are per call on one \
         CPU core (the paper's on an RTX 4090). The last column is G2SD's score minus the \
         method's on the same episodes, with its 95 % interval and the exact Wilcoxon \
         signed-rank p-value.",
    ));
    d.push(table(
        "table2",
        "Table 2 (locomotion under the roof): our rows beside the paper's.",
        &TABLE2_HEADER,
        &[1.6, 1.3, 1.5, 1.0, 0.9, 0.7, 0.7, 0.7, 0.7, 0.9, 0.6, 1.8],
        table2_rows(files),
    ));
    d.push(para(
        "Verdicts on the caption's claims (score comparisons by the exact Wilcoxon signed-rank \
         test at family-wise level 0.05, Bonferroni over the comparisons):",
    ));
    d.push(table(
        "table2-claims",
        "Verdicts on Table 2's caption.",
        &["Claim (paper)", "Verdict", "Numbers"],
        &[2.0, 1.0, 5.0],
        table2_verdicts(files, 0.05)
            .into_iter()
            .map(|v| vec![v.claim.to_string(), v.verdict.to_string(), v.numbers])
            .collect(),
    ));
}

fn usage_ablation(d: &mut Document, r: &Results) {
    let Some(a) = &r.usage_ablation else {
        return;
    };
    let (header, rows) = crate::ablation::usage_table(a);
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let widths: Vec<f32> = header
        .iter()
        .enumerate()
        .map(|(i, _)| if i == 1 { 0.7 } else { 1.0 })
        .collect();
    let s = &a.settings;
    d.push(Block::Heading(2, "VQ-VAE usage weight (Table 3)".into()));
    d.push(para(format!(
        "One VQ-VAE per usage weight α_usage, every other setting fixed, the latent graph \
         rebuilt on its codes, and G2SD planned on the same {} episodes of scene `{}` (seed {}) \
         with the paper's rules{} (`g2sd ablate usage`, a stored result). Valid nodes are the \
         codes the encoder selects on the dataset's states; the comparisons against the paper's \
         default α = 0.4 are paired by episode (exact McNemar).",
        s.episodes,
        s.scene,
        s.seed,
        if s.extended {
            " and with the extended rules beyond the paper"
        } else {
            ""
        }
    )));
    d.push(table(
        "table3",
        "Table 3 (VQ-VAE usage weight): our rows beside the paper's.",
        &header,
        &widths,
        rows,
    ));
    d.push(table(
        "table3-claims",
        "Verdicts on §6.3's claims about the usage weight.",
        &["Claim (paper)", "Verdict", "Numbers"],
        &[2.0, 1.0, 5.0],
        usage::usage_verdicts(a, 0.05)
            .into_iter()
            .map(|v| vec![v.claim, v.verdict.to_string(), v.numbers])
            .collect(),
    ));
}

fn loco_ablations(d: &mut Document, r: &Results) {
    use crate::eval::loco_ablations::{LocoAblation, ablation_rows};
    let Some(files) = &r.loco_ablations else {
        return;
    };
    let tables: Vec<(LocoAblation, Vec<Vec<String>>)> =
        [LocoAblation::Beta, LocoAblation::Connector]
            .into_iter()
            .filter_map(|k| ablation_rows(k, files).ok().map(|rows| (k, rows)))
            .collect();
    if tables.is_empty() {
        return;
    }
    d.push(Block::Heading(
        2,
        "Locomotion ablations (tight roofs)".into(),
    ));
    d.push(para(
        "G2SD on the tight roofs (Walker2d 1.3 m, Hopper 1.5 m) with one setting changed at a \
         time (`g2sd loco eval --methods g2sd --beta B` or `--connector C`; `g2sd loco table \
         --ablation`), on the same episodes as G2SD's default run. Scores are D4RL-normalised; \
         Safety-SPEC is the first call's minimum planned margin in our data's σ_z (the paper's \
         in D4RL's units, so they compare in sign and order). The last column is the setting's \
         score minus the default's on the same episodes, with its 95 % interval and the exact \
         Wilcoxon signed-rank p; a task with no run shows –.",
    ));
    for (kind, rows) in tables {
        let header = kind.header();
        let (label, caption) = match kind {
            LocoAblation::Beta => (
                "ablation-beta",
                "The return–density weight β of V = V_RL + β ln N: ours beside the paper's.",
            ),
            LocoAblation::Connector => (
                "ablation-connector",
                "The diffusion bridge against geometric connectors: ours beside the paper's.",
            ),
        };
        let widths: Vec<f32> = header
            .iter()
            .map(|h| {
                if h.starts_with("setting −") {
                    2.4
                } else {
                    1.0
                }
            })
            .collect();
        d.push(table(label, caption, &header, &widths, rows));
    }
}

fn validation(d: &mut Document, r: &Results) {
    d.push(Block::Heading(2, "Environment and dataset".into()));
    if let Some(e) = &r.env_validation {
        let mut rows: Vec<Vec<String>> = e
            .replays
            .iter()
            .map(|t| {
                let ok = t.report.max_pos_err <= e.replay_tolerance
                    && t.report.max_vel_err <= e.replay_tolerance;
                vec![
                    format!("replay {}", t.name),
                    format!(
                        "{} rows, max position error {:.2e}, max velocity error {:.2e}",
                        t.report.rows, t.report.max_pos_err, t.report.max_vel_err
                    ),
                    if ok { "pass" } else { "fail" }.into(),
                ]
            })
            .collect();
        rows.push(vec![
            "Q-iteration plans against D4RL".into(),
            format!("{} pairs, {} mismatches", e.plans.pairs, e.plans.mismatches),
            if e.plans.mismatches == 0 {
                "pass"
            } else {
                "fail"
            }
            .into(),
        ]);
        let c = &e.controller;
        let ok = c.max_waypoint_err <= e.controller_tolerance
            && c.max_action_err <= e.controller_tolerance
            && c.index_mismatches == 0
            && c.done_mismatches == 0;
        rows.push(vec![
            "PD controller against the generator trace".into(),
            format!(
                "{} rows, {} plans, max waypoint error {:.2e}, max action error {:.2e}",
                c.rows, c.plans, c.max_waypoint_err, c.max_action_err
            ),
            if ok { "pass" } else { "fail" }.into(),
        ]);
        d.push(para(format!(
            "Against the recorded MuJoCo 2.3.7 traces and D4RL plans in tests/data/maze2d/ \
             (tolerance {:.0e} on replay errors, {:.0e} on controller errors).",
            e.replay_tolerance, e.controller_tolerance
        )));
        d.push(table(
            "environment",
            "The environment, the data generator and the controller against their recorded \
             references.",
            &["check", "numbers", "result"],
            &[2.0, 4.0, 0.7],
            rows,
        ));
    }
    if let Some(ds) = &r.dataset {
        let s = &ds.stats;
        let generated = ds
            .generate_seconds
            .map_or_else(String::new, |t| format!(", generated in {t:.2} s"));
        d.push(para(format!(
            "Dataset: {} rows, {} goal segments (mean length {:.1}), {:.4} of actions saturated, \
             {:.5} of steps in wall contact, mean speed {:.3}; seed {}, action noise {}, content \
             hash {}{}{generated}.",
            s.rows,
            s.goal_segments,
            s.mean_segment_length,
            s.frac_actions_saturated,
            s.frac_contact_steps,
            s.mean_speed,
            s.seed,
            s.action_noise,
            s.content_hash,
            if ds.regenerated {
                " (regenerated in this run)"
            } else {
                ""
            }
        )));
    }
}

fn provenance(d: &mut Document, r: &Results) {
    let p = &r.provenance;
    d.push(Block::Heading(2, "Provenance".into()));
    let mut rows = vec![
        vec!["code version".into(), p.code_version.clone()],
        vec!["machine".into(), p.machine.clone()],
        vec!["threads".into(), p.threads.to_string()],
        vec!["command".into(), p.command.clone()],
    ];
    rows.extend(
        p.seeds
            .iter()
            .map(|(k, v)| vec![format!("seed: {k}"), v.to_string()]),
    );
    rows.extend(
        p.hashes
            .iter()
            .map(|(k, v)| vec![format!("hash: {k}"), v.clone()]),
    );
    rows.extend(
        p.stage_seconds
            .iter()
            .map(|(k, v)| vec![format!("time: {k}"), format!("{v:.2} s")]),
    );
    d.push(table(
        "provenance",
        "Provenance: code, machine, command, seeds, content hashes and stage times.",
        &["item", "value"],
        &[1.2, 4.0],
        rows,
    ));
}
