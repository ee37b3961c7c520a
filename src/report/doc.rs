//! The report as a sequence of blocks, rendered to markdown here and to PDF by [`super::pdf`].

/// A table: a header row and body rows, with relative column widths.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Column titles.
    pub header: Vec<String>,
    /// Body rows, each as long as the header.
    pub rows: Vec<Vec<String>>,
    /// Relative column widths (any positive scale).
    pub widths: Vec<f32>,
}

/// An RGB image, 8 bits per channel, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `3 · width · height` bytes.
    pub pixels: Vec<u8>,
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
    /// A figure: its file (relative to the report directory), caption and pixels.
    Figure {
        /// Path of the PNG relative to the report, e.g. `figures/lemma.png`.
        file: String,
        /// Caption.
        caption: String,
        /// The image embedded in the PDF.
        image: RgbImage,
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

impl Document {
    /// Appends a block.
    pub fn push(&mut self, block: Block) {
        self.blocks.push(block);
    }

    /// The markdown rendering (GitHub-flavoured: pipe tables, images by relative path).
    pub fn to_markdown(&self) -> String {
        let mut out = String::new();
        for block in &self.blocks {
            match block {
                Block::Heading(level, text) => {
                    out.push_str(&"#".repeat(usize::from(*level).clamp(1, 6)));
                    out.push(' ');
                    out.push_str(text);
                    out.push_str("\n\n");
                }
                Block::Paragraph(text) => {
                    out.push_str(text);
                    out.push_str("\n\n");
                }
                Block::Bullet(text) => {
                    out.push_str("- ");
                    out.push_str(text);
                    out.push('\n');
                }
                Block::Table(t) => {
                    let line = |cells: &[String]| {
                        let cells: Vec<String> = cells.iter().map(|c| escape_cell(c)).collect();
                        format!("| {} |\n", cells.join(" | "))
                    };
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
                        "![{}]({file})\n\n*{caption}*\n\n",
                        escape_cell(caption)
                    ));
                }
                Block::PageBreak => out.push('\n'),
            }
        }
        out
    }
}
