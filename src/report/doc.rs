//! The report as a sequence of blocks, rendered to markdown here and to PDF by [`super::pdf`].
//!
//! Text may carry the inline markup of [`super::markup`] and references `@fig:LABEL` and
//! `@tab:LABEL`; [`Document::numbered`] numbers the labelled figures and captioned tables in
//! order and replaces each reference by `Figure n` or `Table n`.

use super::ReportError;
use super::markup;
use super::vector::Drawing;

/// A table: a header row and body rows, with relative column widths.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Column titles.
    pub header: Vec<String>,
    /// Body rows, each as long as the header.
    pub rows: Vec<Vec<String>>,
    /// Relative column widths (any positive scale).
    pub widths: Vec<f32>,
    /// The caption, set above the table; a captioned table is numbered.
    pub caption: Option<String>,
    /// The label that `@tab:LABEL` refers to.
    pub label: Option<String>,
}

/// One block of the report.
#[derive(Debug, Clone, PartialEq)]
pub enum Block {
    /// A heading of level 1 (title), 2 or 3.
    Heading(u8, String),
    /// A paragraph of plain text.
    Paragraph(String),
    /// A bulleted list item.
    Bullet(String),
    /// A table.
    Table(Table),
    /// A figure: its file (relative to the report directory), label, caption and drawing.
    Figure {
        /// Path of the PNG relative to the report, e.g. `figures/lemma.png` (an SVG lies beside).
        file: String,
        /// The label that `@fig:LABEL` refers to.
        label: String,
        /// Caption.
        caption: String,
        /// The figure as vector shapes, set in the PDF.
        drawing: Drawing,
    },
    /// Start a new page (PDF only).
    PageBreak,
}

/// The report's content.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Document {
    /// The blocks in order.
    pub blocks: Vec<Block>,
}

fn escape_cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// A piece of text around references: plain text, or the key of a reference (`fig:LABEL` or
/// `tab:LABEL`, a label being ASCII letters, digits and `-`).
enum Piece<'a> {
    Text(&'a str),
    Reference(&'a str),
}

/// `text` cut at its `@fig:…` / `@tab:…` references, in order.
fn pieces(text: &str) -> Vec<Piece<'_>> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(at) = ["@fig:", "@tab:"].iter().filter_map(|k| rest.find(k)).min() {
        out.push(Piece::Text(&rest[..at]));
        let tail = &rest[at + 5..];
        let len = tail
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
            .unwrap_or(tail.len());
        out.push(Piece::Reference(&rest[at + 1..at + 5 + len]));
        rest = &tail[len..];
    }
    out.push(Piece::Text(rest));
    out
}

/// Replaces every `@fig:LABEL` / `@tab:LABEL` in `text` by its name in `names`; the unknown key
/// is the error.
fn resolve(
    text: &str,
    names: &std::collections::BTreeMap<String, String>,
) -> Result<String, String> {
    let mut out = String::with_capacity(text.len());
    for piece in pieces(text) {
        match piece {
            Piece::Text(t) => out.push_str(t),
            Piece::Reference(key) => match names.get(key) {
                Some(name) => out.push_str(name),
                None => return Err(key.to_string()),
            },
        }
    }
    Ok(out)
}

impl Document {
    /// Appends a block.
    pub fn push(&mut self, block: Block) {
        self.blocks.push(block);
    }

    /// The document with its labelled figures and captioned tables numbered in order (captions
    /// start `Figure n.` / `Table n.`) and every reference replaced by that name.
    ///
    /// # Errors
    /// [`ReportError::Inconsistent`] for a reference to a label no figure or table carries, or a
    /// label used twice.
    pub fn numbered(&self) -> Result<Document, ReportError> {
        let mut names = std::collections::BTreeMap::new();
        let (mut figures, mut tables) = (0, 0);
        let mut add = |key: String, name: String| {
            if names.insert(key.clone(), name).is_some() {
                Err(ReportError::Inconsistent(format!(
                    "the report labels two items `{key}`"
                )))
            } else {
                Ok(())
            }
        };
        for b in &self.blocks {
            match b {
                Block::Figure { label, .. } => {
                    figures += 1;
                    add(format!("fig:{label}"), format!("Figure {figures}"))?;
                }
                Block::Table(t) if t.caption.is_some() => {
                    tables += 1;
                    if let Some(label) = &t.label {
                        add(format!("tab:{label}"), format!("Table {tables}"))?;
                    }
                }
                _ => {}
            }
        }
        let fix = |text: &str| {
            resolve(text, &names).map_err(|key| {
                ReportError::Inconsistent(format!(
                    "the report refers to `@{key}`, which no figure or table carries"
                ))
            })
        };
        let (mut figures, mut tables) = (0, 0);
        let mut out = Document::default();
        for b in &self.blocks {
            out.push(match b {
                Block::Heading(l, t) => Block::Heading(*l, fix(t)?),
                Block::Paragraph(t) => Block::Paragraph(fix(t)?),
                Block::Bullet(t) => Block::Bullet(fix(t)?),
                Block::Table(t) => {
                    let caption = match &t.caption {
                        Some(c) => {
                            tables += 1;
                            Some(format!("Table {tables}. {}", fix(c)?))
                        }
                        None => None,
                    };
                    let cells = |row: &[String]| row.iter().map(|c| fix(c)).collect();
                    Block::Table(Table {
                        header: cells(&t.header)?,
                        rows: t.rows.iter().map(|r| cells(r)).collect::<Result<_, _>>()?,
                        widths: t.widths.clone(),
                        caption,
                        label: t.label.clone(),
                    })
                }
                Block::Figure {
                    file,
                    label,
                    caption,
                    drawing,
                } => {
                    figures += 1;
                    Block::Figure {
                        file: file.clone(),
                        label: label.clone(),
                        caption: format!("Figure {figures}. {}", fix(caption)?),
                        drawing: drawing.clone(),
                    }
                }
                Block::PageBreak => Block::PageBreak,
            });
        }
        Ok(out)
    }

    /// The markdown rendering (GitHub-flavoured: pipe tables, images by relative path, scripts
    /// as `<sup>`/`<sub>`). Meant for a [`Document::numbered`] document.
    pub fn to_markdown(&self) -> String {
        let md = markup::to_markdown;
        let mut out = String::new();
        for (i, block) in self.blocks.iter().enumerate() {
            let next_is_bullet = matches!(self.blocks.get(i + 1), Some(Block::Bullet(_)));
            match block {
                Block::Heading(level, text) => {
                    out.push_str(&"#".repeat(usize::from(*level).clamp(1, 6)));
                    out.push(' ');
                    out.push_str(&md(text));
                    out.push_str("\n\n");
                }
                Block::Paragraph(text) => {
                    out.push_str(&md(text));
                    out.push_str("\n\n");
                }
                Block::Bullet(text) => {
                    out.push_str("- ");
                    out.push_str(&md(text));
                    out.push('\n');
                    if !next_is_bullet {
                        out.push('\n');
                    }
                }
                Block::Table(t) => {
                    let line = |cells: &[String]| {
                        let cells: Vec<String> =
                            cells.iter().map(|c| escape_cell(&md(c))).collect();
                        format!("| {} |\n", cells.join(" | "))
                    };
                    if let Some(c) = &t.caption {
                        out.push_str(&format!("*{}*\n", md(c)));
                    }
                    out.push('\n');
                    out.push_str(&line(&t.header));
                    out.push_str(&format!("|{}\n", "---|".repeat(t.header.len())));
                    for row in &t.rows {
                        out.push_str(&line(row));
                    }
                    out.push('\n');
                }
                Block::Figure { file, caption, .. } => {
                    out.push_str(&format!(
                        "![{}]({file})\n\n*{}*\n\n",
                        escape_cell(&markup::plain(caption)),
                        md(caption)
                    ));
                }
                Block::PageBreak => out.push('\n'),
            }
        }
        out
    }
}

/// `text` as Typst markup: every run a string literal (so no character of it is read as
/// markup), scripts as `#super`/`#sub`, code as `#raw`, and `@fig:`/`@tab:` references left as
/// Typst references to the labels [`Document::to_typst`] attaches.
fn typst_text(text: &str) -> String {
    let lit = |s: &str| {
        let mut out = String::from("\"");
        for c in s.chars() {
            match c {
                '\\' => out.push_str("\\\\"),
                '"' => out.push_str("\\\""),
                '\n' => out.push_str("\\n"),
                _ => out.push(c),
            }
        }
        out.push('"');
        out
    };
    let runs = |s: &str, out: &mut String| {
        for r in markup::runs(s) {
            let l = lit(&r.text);
            match r.script {
                markup::Script::Normal => out.push_str(&format!("#{l};")),
                markup::Script::Super => out.push_str(&format!("#super({l});")),
                markup::Script::Sub => out.push_str(&format!("#sub({l});")),
                markup::Script::Code => out.push_str(&format!("#raw({l});")),
            }
        }
    };
    let mut out = String::new();
    for piece in pieces(text) {
        match piece {
            Piece::Text(t) => runs(t, &mut out),
            Piece::Reference(key) => out.push_str(&format!("@{key}")),
        }
    }
    out
}

impl Document {
    /// The Typst source of the document (`report.typ`): headings, paragraphs, lists, every
    /// captioned table as a `#figure(table(…))` and every figure as a `#figure(image(…))` of its
    /// SVG, each with its label, so a paper can `#include` the file or copy single tables. Typst
    /// numbers them and resolves the references itself; meant for the document before
    /// [`Document::numbered`].
    pub fn to_typst(&self) -> String {
        let mut out = String::from(
            "// Generated by `g2sd report --format typst`; figures are the SVGs in figures/.\n\
             #set text(font: \"DejaVu Sans\", size: 10pt)\n#set heading(numbering: none)\n\n",
        );
        for block in &self.blocks {
            match block {
                Block::Heading(level, text) => {
                    out.push_str(&"=".repeat(usize::from(*level).clamp(1, 6)));
                    out.push(' ');
                    out.push_str(&typst_text(text));
                    out.push_str("\n\n");
                }
                Block::Paragraph(text) => out.push_str(&format!("{}\n\n", typst_text(text))),
                Block::Bullet(text) => out.push_str(&format!("- {}\n\n", typst_text(text))),
                Block::Table(t) => {
                    let columns: Vec<String> = t.widths.iter().map(|w| format!("{w}fr")).collect();
                    let cell = |c: &String| format!("[{}]", typst_text(c));
                    out.push_str(&format!(
                        "#figure(\n  table(\n    columns: ({}),\n    table.header({}),\n",
                        columns.join(", ") + if columns.len() == 1 { "," } else { "" },
                        t.header.iter().map(cell).collect::<Vec<_>>().join(", ")
                    ));
                    for row in &t.rows {
                        out.push_str(&format!(
                            "    {},\n",
                            row.iter().map(cell).collect::<Vec<_>>().join(", ")
                        ));
                    }
                    out.push_str("  ),\n");
                    if let Some(c) = &t.caption {
                        out.push_str(&format!("  caption: [{}],\n", typst_text(c)));
                    }
                    out.push(')');
                    if let Some(l) = &t.label {
                        out.push_str(&format!(" <tab:{l}>"));
                    }
                    out.push_str("\n\n");
                }
                Block::Figure {
                    file,
                    label,
                    caption,
                    ..
                } => {
                    let svg = file
                        .strip_suffix(".png")
                        .map_or_else(|| file.clone(), |stem| format!("{stem}.svg"));
                    out.push_str(&format!(
                        "#figure(\n  image(\"{svg}\", width: 100%),\n  caption: [{}],\n) <fig:{label}>\n\n",
                        typst_text(caption)
                    ));
                }
                Block::PageBreak => out.push_str("#pagebreak(weak: true)\n\n"),
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn captioned(label: &str) -> Block {
        Block::Table(Table {
            header: vec!["a".into()],
            rows: vec![vec!["see @fig:plot".into()]],
            widths: vec![1.0],
            caption: Some(format!("About {label}.")),
            label: Some(label.into()),
        })
    }

    fn figure(label: &str) -> Block {
        Block::Figure {
            file: format!("figures/{label}.png"),
            label: label.into(),
            caption: "A plot.".into(),
            drawing: Drawing::default(),
        }
    }

    #[test]
    fn numbering_resolves_references_and_refuses_unknown_or_repeated_labels() {
        let mut d = Document::default();
        d.push(Block::Paragraph(
            "@tab:first and @tab:second, then @fig:plot; mail@example stays.".into(),
        ));
        d.push(captioned("first"));
        d.push(figure("plot"));
        d.push(captioned("second"));
        let n = d.numbered().unwrap();
        assert_eq!(
            n.blocks[0],
            Block::Paragraph("Table 1 and Table 2, then Figure 1; mail@example stays.".into())
        );
        match &n.blocks[1] {
            Block::Table(t) => {
                assert_eq!(t.caption.as_deref(), Some("Table 1. About first."));
                assert_eq!(t.rows[0][0], "see Figure 1");
            }
            other => panic!("{other:?}"),
        }
        match &n.blocks[2] {
            Block::Figure { caption, .. } => assert_eq!(caption, "Figure 1. A plot."),
            other => panic!("{other:?}"),
        }
        let md = n.to_markdown();
        assert!(md.contains("*Table 2. About second.*"), "{md}");
        // A reference to nothing, and a label used twice, are refused with the label named.
        let mut bad = d.clone();
        bad.push(Block::Paragraph("as @fig:missing shows".into()));
        let e = bad.numbered().unwrap_err().to_string();
        assert!(e.contains("fig:missing"), "{e}");
        let mut twice = d.clone();
        twice.push(figure("plot"));
        assert!(
            twice
                .numbered()
                .unwrap_err()
                .to_string()
                .contains("fig:plot")
        );
        // Typst keeps the labels and references for Typst to number.
        let typ = d.to_typst();
        assert!(typ.contains("<tab:first>") && typ.contains("@fig:plot"));
        assert!(typ.contains("image(\"figures/plot.svg\""));
    }
}
