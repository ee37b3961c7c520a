//! A small PDF typesetter for [`Document`]s: A4 pages; one font (DejaVu Sans as a CID font with
//! a `ToUnicode` map, so text can be searched and extracted, embedded as a subset of the glyphs
//! used, [`super::sfnt`]); the inline markup of [`super::markup`] (superscripts, subscripts,
//! code); wrapped paragraphs and bullets; captioned tables that break across pages with their
//! header repeated; figures as vector paths and text ([`super::vector`]); a table of contents
//! with links and the same entries as PDF bookmarks. Pure Rust, no system fonts, no TeX.

use std::collections::{BTreeMap, BTreeSet};

use pdf_writer::types::{
    ActionType, AnnotationType, CidFontType, FontFlags, PageMode, SystemInfo, UnicodeCmap,
};
use pdf_writer::{Content, Filter, Finish, Name, Pdf, Rect, Ref, Str, TextStr};
use ttf_parser::Face;

use super::ReportError;
use super::doc::{Block, Document, Table};
use super::markup::{self, Script};
use super::vector::{Drawing, Shape, TextMetrics};

/// DejaVu Sans, the same file the scene renderer embeds.
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

const PAGE_W: f32 = 595.0;
const PAGE_H: f32 = 842.0;
const MARGIN: f32 = 50.0;
const BODY: f32 = 10.0;
const CELL: f32 = 8.0;
const CELL_PAD: f32 = 3.0;
const CAPTION: f32 = 8.5;
const BLACK: [f32; 3] = [0.0, 0.0, 0.0];
const CODE: [f32; 3] = [0.1, 0.25, 0.55];
const LINK: [f32; 3] = [0.05, 0.2, 0.6];

/// What was written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdfSummary {
    /// Number of pages.
    pub pages: usize,
    /// Size of the embedded font program (the subset), in bytes before compression.
    pub font_bytes: usize,
}

/// The report font's metrics, for laying out text to be set in it (figures use them through
/// [`TextMetrics`]).
pub struct Metrics {
    face: Face<'static>,
    units: f32,
}

impl Metrics {
    /// The metrics of the embedded font.
    ///
    /// # Errors
    /// [`ReportError::Render`] if the embedded font cannot be read.
    pub fn new() -> Result<Self, ReportError> {
        let face =
            Face::parse(FONT, 0).map_err(|e| ReportError::Render(format!("embedded font: {e}")))?;
        let units = f32::from(face.units_per_em());
        Ok(Self { face, units })
    }

    fn glyph(&self, c: char) -> u16 {
        self.face
            .glyph_index(c)
            .or_else(|| self.face.glyph_index('?'))
            .map_or(0, |g| g.0)
    }

    fn advance(&self, gid: u16) -> f32 {
        f32::from(
            self.face
                .glyph_hor_advance(ttf_parser::GlyphId(gid))
                .unwrap_or(0),
        ) / self.units
    }

    fn char_em(&self, c: char) -> f32 {
        self.advance(self.glyph(c))
    }
}

impl TextMetrics for Metrics {
    fn advance_em(&self, text: &str) -> f32 {
        text.chars().map(|c| self.char_em(c)).sum()
    }

    fn extent_em(&self) -> (f32, f32) {
        (
            f32::from(self.face.ascender()) / self.units,
            f32::from(self.face.descender()) / self.units,
        )
    }
}

/// The font with the glyphs used so far.
struct Font {
    metrics: Metrics,
    used: BTreeMap<u16, char>,
}

impl Font {
    fn new() -> Result<Self, ReportError> {
        Ok(Self {
            metrics: Metrics::new()?,
            used: BTreeMap::new(),
        })
    }

    fn width(&self, text: &str, size: f32) -> f32 {
        self.metrics.advance_em(text) * size
    }

    /// The glyph string of `text` (2-byte glyph ids, Identity-H), recording the glyphs used.
    fn encode(&mut self, text: &str) -> Vec<u8> {
        let mut out = Vec::with_capacity(2 * text.len());
        for c in text.chars() {
            let g = self.metrics.glyph(c);
            self.used.entry(g).or_insert(c);
            out.extend_from_slice(&g.to_be_bytes());
        }
        out
    }
}

/// Size, rise and colour of a script at body size `size`.
fn setting(script: Script, size: f32) -> (f32, f32, [f32; 3]) {
    match script {
        Script::Normal => (size, 0.0, BLACK),
        Script::Super => (0.7 * size, 0.36 * size, BLACK),
        Script::Sub => (0.7 * size, -0.16 * size, BLACK),
        Script::Code => (0.95 * size, 0.0, CODE),
    }
}

/// A run of one setting placed on a line.
#[derive(Debug, Clone)]
struct Piece {
    dx: f32,
    text: String,
    size: f32,
    rise: f32,
    rgb: [f32; 3],
}

/// A wrapped line: its pieces and its width.
#[derive(Debug, Clone, Default)]
struct Line {
    pieces: Vec<Piece>,
    width: f32,
}

impl Font {
    /// Greedy line breaking of marked-up `text` at spaces (and at `\n`); words longer than the
    /// width are split by character.
    fn wrap(&self, text: &str, size: f32, width: f32) -> Vec<Line> {
        let w = |s: Script, c: char| {
            let (sz, _, _) = setting(s, size);
            self.metrics.char_em(c) * sz
        };
        let mut lines: Vec<Vec<(Script, char)>> = Vec::new();
        let mut line: Vec<(Script, char)> = Vec::new();
        let mut line_w = 0.0f32;
        let mut word: Vec<(Script, char)> = Vec::new();
        let mut word_w = 0.0f32;
        let flush_word = |line: &mut Vec<(Script, char)>,
                          line_w: &mut f32,
                          word: &mut Vec<(Script, char)>,
                          word_w: &mut f32,
                          lines: &mut Vec<Vec<(Script, char)>>| {
            if word.is_empty() {
                return;
            }
            let space = if line.is_empty() {
                0.0
            } else {
                w(Script::Normal, ' ')
            };
            if !line.is_empty() && *line_w + space + *word_w > width {
                lines.push(std::mem::take(line));
                *line_w = 0.0;
            } else if !line.is_empty() {
                line.push((Script::Normal, ' '));
                *line_w += space;
            }
            for &(s, c) in word.iter() {
                let cw = w(s, c);
                if *line_w + cw > width && !line.is_empty() {
                    lines.push(std::mem::take(line));
                    *line_w = 0.0;
                }
                line.push((s, c));
                *line_w += cw;
            }
            word.clear();
            *word_w = 0.0;
        };
        for run in markup::runs(text) {
            for c in run.text.chars() {
                let breakable = matches!(run.script, Script::Normal | Script::Code);
                if c == '\n' {
                    flush_word(&mut line, &mut line_w, &mut word, &mut word_w, &mut lines);
                    lines.push(std::mem::take(&mut line));
                    line_w = 0.0;
                } else if c == ' ' && breakable {
                    flush_word(&mut line, &mut line_w, &mut word, &mut word_w, &mut lines);
                } else {
                    word.push((run.script, c));
                    word_w += w(run.script, c);
                }
            }
        }
        flush_word(&mut line, &mut line_w, &mut word, &mut word_w, &mut lines);
        lines.push(line);
        lines
            .into_iter()
            .map(|chars| {
                let mut out = Line::default();
                for (s, c) in chars {
                    let (sz, rise, rgb) = setting(s, size);
                    let cw = self.metrics.char_em(c) * sz;
                    match out.pieces.last_mut() {
                        Some(p) if p.size == sz && p.rise == rise && p.rgb == rgb => p.text.push(c),
                        _ => out.pieces.push(Piece {
                            dx: out.width,
                            text: c.to_string(),
                            size: sz,
                            rise,
                            rgb,
                        }),
                    }
                    out.width += cw;
                }
                out
            })
            .collect()
    }
}

/// One drawing operation on a page, in points from the bottom-left corner.
enum Op {
    Text {
        /// Text matrix `[a, b, c, d, x, y]`.
        matrix: [f32; 6],
        size: f32,
        rgb: [f32; 3],
        alpha: f32,
        glyphs: Vec<u8>,
    },
    Path {
        points: Vec<[f32; 2]>,
        close: bool,
        fill: Option<[f32; 3]>,
        stroke: Option<([f32; 3], f32)>,
        alpha: f32,
    },
    Circle {
        centre: [f32; 2],
        radius: f32,
        fill: Option<[f32; 3]>,
        stroke: Option<([f32; 3], f32)>,
        alpha: f32,
    },
    /// Clip what follows to a rectangle until [`Op::Unclip`].
    Clip([f32; 4]),
    Unclip,
}

impl Op {
    fn alpha(&self) -> f32 {
        match self {
            Op::Text { alpha, .. } | Op::Path { alpha, .. } | Op::Circle { alpha, .. } => *alpha,
            Op::Clip(_) | Op::Unclip => 1.0,
        }
    }
}

/// A heading's place, for the contents and the bookmarks.
struct Mark {
    level: u8,
    title: String,
    page: usize,
    y: f32,
}

/// A reserved contents line: where it goes (the k-th line names the k-th heading of level 2
/// or 3).
struct Slot {
    page: usize,
    y: f32,
}

/// Lays blocks out on pages.
struct Layout<'f> {
    font: &'f mut Font,
    pages: Vec<Vec<Op>>,
    y: f32,
    marks: Vec<Mark>,
    slots: Vec<Slot>,
    /// Links per page: rectangle and target heading.
    links: Vec<Vec<([f32; 4], usize)>>,
}

fn rgb(p: [u8; 3]) -> [f32; 3] {
    p.map(|v| f32::from(v) / 255.0)
}

/// Plotters' quarter turns (clockwise on screen, `y` down) applied to a screen vector.
fn turn(k: u8, [x, y]: [f32; 2]) -> [f32; 2] {
    match k % 4 {
        0 => [x, y],
        1 => [-y, x],
        2 => [-x, -y],
        _ => [y, -x],
    }
}

impl<'f> Layout<'f> {
    /// An empty layout with its first page.
    fn new(font: &'f mut Font) -> Self {
        let mut layout = Self {
            font,
            pages: Vec::new(),
            y: 0.0,
            marks: Vec::new(),
            slots: Vec::new(),
            links: Vec::new(),
        };
        layout.new_page();
        layout
    }

    fn width() -> f32 {
        PAGE_W - 2.0 * MARGIN
    }

    fn new_page(&mut self) {
        self.pages.push(Vec::new());
        self.links.push(Vec::new());
        self.y = PAGE_H - MARGIN;
    }

    fn ensure(&mut self, height: f32) {
        if self.y - height < MARGIN + 20.0 {
            self.new_page();
        }
    }

    fn op(&mut self, op: Op) {
        self.pages.last_mut().expect("a page exists").push(op);
    }

    fn plain_text(&mut self, x: f32, y: f32, size: f32, rgb: [f32; 3], text: &str) {
        let glyphs = self.font.encode(text);
        self.op(Op::Text {
            matrix: [1.0, 0.0, 0.0, 1.0, x, y],
            size,
            rgb,
            alpha: 1.0,
            glyphs,
        });
    }

    fn set_line(&mut self, x: f32, y: f32, line: &Line) {
        for p in &line.pieces {
            let glyphs = self.font.encode(&p.text);
            self.op(Op::Text {
                matrix: [1.0, 0.0, 0.0, 1.0, x + p.dx, y + p.rise],
                size: p.size,
                rgb: p.rgb,
                alpha: 1.0,
                glyphs,
            });
        }
    }

    fn rule(&mut self, y: f32) {
        self.op(Op::Path {
            points: vec![[MARGIN, y], [PAGE_W - MARGIN, y]],
            close: false,
            fill: None,
            stroke: Some(([0.3; 3], 0.5)),
            alpha: 1.0,
        });
    }

    fn lines(&mut self, text: &str, size: f32, indent: f32, before: f32, after: f32) {
        let leading = size * 1.35;
        let lines = self.font.wrap(text, size, Self::width() - indent);
        self.y -= before;
        for (i, line) in lines.iter().enumerate() {
            self.ensure(leading);
            self.y -= leading;
            if indent > 0.0 && i == 0 {
                self.plain_text(MARGIN + indent - 9.0, self.y, size, BLACK, "•");
            }
            self.set_line(MARGIN + indent, self.y, line);
        }
        self.y -= after;
    }

    /// A heading, recorded for the contents and the bookmarks.
    fn heading(&mut self, level: u8, text: &str) {
        let top = self.set_heading(level, text);
        self.marks.push(Mark {
            level,
            title: markup::plain(text),
            page: self.pages.len() - 1,
            y: top.min(PAGE_H - MARGIN),
        });
    }

    /// Sets a heading's text (and its rule at levels 1 and 2); returns the height it starts at.
    fn set_heading(&mut self, level: u8, text: &str) -> f32 {
        let size = match level {
            1 => 18.0,
            2 => 14.0,
            _ => 11.5,
        };
        self.ensure(3.0 * size);
        let top = self.y;
        self.lines(text, size, 0.0, size * 0.6, size * 0.3);
        if level <= 2 {
            let y = self.y + 2.0;
            self.rule(y);
            self.y -= 4.0;
        }
        top
    }

    /// Reserves one contents line per heading of level 2 or 3 in `doc`; filled in by
    /// [`Layout::contents`] once the pages are known.
    fn reserve_contents(&mut self, doc: &Document) {
        let entries = doc
            .blocks
            .iter()
            .filter(|b| matches!(b, Block::Heading(2..=3, _)))
            .count();
        if entries < 2 {
            return;
        }
        // Not a heading of its own: the contents lists no entry for itself.
        self.set_heading(2, "Contents");
        let leading = BODY * 1.4;
        for _ in 0..entries {
            self.ensure(leading);
            self.y -= leading;
            self.slots.push(Slot {
                page: self.pages.len() - 1,
                y: self.y,
            });
        }
        self.y -= 8.0;
    }

    /// Sets the reserved contents lines: title, leaders, page number, and a link.
    fn contents(&mut self) {
        let slots = std::mem::take(&mut self.slots);
        let entries: Vec<usize> = (0..self.marks.len())
            .filter(|&i| (2..=3).contains(&self.marks[i].level))
            .collect();
        for (slot, &heading) in slots.iter().zip(&entries) {
            let mark = &self.marks[heading];
            let indent = if mark.level == 3 { 14.0 } else { 0.0 };
            let number = format!("{}", mark.page + 1);
            let title = mark.title.clone();
            let right = PAGE_W - MARGIN;
            let nw = self.font.width(&number, BODY);
            let tw = self.font.width(&title, BODY);
            let leader = self.font.width(" .", BODY);
            let from = MARGIN + indent + tw + 2.0;
            let to = right - nw - 4.0;
            let dots = if to > from {
                " .".repeat(((to - from) / leader) as usize)
            } else {
                String::new()
            };
            let from = to - self.font.width(&dots, BODY);
            let (page, y) = (slot.page, slot.y);
            let glyphs = self.font.encode(&title);
            let push = |layout: &mut Self, op: Op| layout.pages[page].push(op);
            push(
                self,
                Op::Text {
                    matrix: [1.0, 0.0, 0.0, 1.0, MARGIN + indent, y],
                    size: BODY,
                    rgb: LINK,
                    alpha: 1.0,
                    glyphs,
                },
            );
            if !dots.is_empty() {
                let glyphs = self.font.encode(&dots);
                push(
                    self,
                    Op::Text {
                        matrix: [1.0, 0.0, 0.0, 1.0, from, y],
                        size: BODY,
                        rgb: [0.55; 3],
                        alpha: 1.0,
                        glyphs,
                    },
                );
            }
            let glyphs = self.font.encode(&number);
            push(
                self,
                Op::Text {
                    matrix: [1.0, 0.0, 0.0, 1.0, right - nw, y],
                    size: BODY,
                    rgb: BLACK,
                    alpha: 1.0,
                    glyphs,
                },
            );
            self.links[page].push(([MARGIN + indent, y - 3.0, right, y + BODY], heading));
        }
    }

    fn caption(&mut self, text: &str, before: f32, after: f32) {
        let leading = CAPTION * 1.35;
        let lines = self.font.wrap(text, CAPTION, Self::width());
        self.y -= before;
        for line in &lines {
            self.y -= leading;
            self.set_line(MARGIN, self.y, line);
        }
        self.y -= after;
    }

    fn table(&mut self, t: &Table) {
        let total: f32 = t.widths.iter().sum();
        let widths: Vec<f32> = t.widths.iter().map(|w| w / total * Self::width()).collect();
        let leading = CELL * 1.3;
        let layout_row = |font: &Font, cells: &[String]| -> (Vec<Vec<Line>>, f32) {
            let wrapped: Vec<Vec<Line>> = cells
                .iter()
                .zip(&widths)
                .map(|(c, w)| font.wrap(c, CELL, w - 2.0 * CELL_PAD))
                .collect();
            let n = wrapped.iter().map(Vec::len).max().unwrap_or(1);
            (wrapped, n as f32 * leading + 2.0 * CELL_PAD)
        };
        let header = layout_row(self.font, &t.header);
        let caption_h = t.caption.as_ref().map_or(0.0, |c| {
            self.font.wrap(c, CAPTION, Self::width()).len() as f32 * CAPTION * 1.35 + 4.0
        });
        self.y -= 4.0;
        self.ensure(caption_h + header.1 + leading * 2.0);
        if let Some(c) = &t.caption {
            self.caption(c, 0.0, 4.0);
        }
        self.draw_row(&header.0, header.1, &widths, true);
        for row in &t.rows {
            let (cells, h) = layout_row(self.font, row);
            if self.y - h < MARGIN + 20.0 {
                self.new_page();
                self.draw_row(&header.0, header.1, &widths, true);
            }
            self.draw_row(&cells, h, &widths, false);
        }
        self.y -= 8.0;
    }

    fn draw_row(&mut self, cells: &[Vec<Line>], height: f32, widths: &[f32], header: bool) {
        let top = self.y;
        if header {
            let (x, y, w) = (MARGIN, top - height, Self::width());
            self.op(Op::Path {
                points: vec![[x, y], [x + w, y], [x + w, top], [x, top]],
                close: true,
                fill: Some([0.88; 3]),
                stroke: None,
                alpha: 1.0,
            });
        }
        let mut x = MARGIN;
        for (lines, w) in cells.iter().zip(widths) {
            let mut y = top - CELL_PAD;
            for line in lines {
                y -= CELL * 1.3;
                self.set_line(x + CELL_PAD, y + 2.0, line);
            }
            x += w;
        }
        self.rule(top - height);
        if header {
            self.rule(top);
        }
        self.y = top - height;
    }

    /// A figure: its shapes scaled to the text width (or the page height), clipped to its box,
    /// with its caption below.
    fn figure(&mut self, drawing: &Drawing, caption: &str) {
        let max_h = PAGE_H - 2.0 * MARGIN - 80.0;
        let (dw, dh) = (drawing.width.max(1) as f32, drawing.height.max(1) as f32);
        let mut scale = Self::width() / dw;
        if dh * scale > max_h {
            scale = max_h / dh;
        }
        let (w, h) = (dw * scale, dh * scale);
        let caption_lines = self.font.wrap(caption, CAPTION, Self::width()).len() as f32;
        self.ensure(h + caption_lines * CAPTION * 1.35 + 12.0);
        self.y -= h + 6.0;
        let x0 = MARGIN + (Self::width() - w) / 2.0;
        let y0 = self.y;
        let map = |[x, y]: [f32; 2]| [x0 + scale * x, y0 + scale * (dh - y)];
        self.op(Op::Clip([x0, y0, w, h]));
        let extent = self.font.metrics.extent_em();
        for shape in &drawing.shapes {
            let op = match shape {
                Shape::Stroke {
                    points,
                    paint,
                    width,
                } => Op::Path {
                    points: points.iter().map(|&p| map(p)).collect(),
                    close: false,
                    fill: None,
                    stroke: Some((rgb(paint.rgb), width * scale)),
                    alpha: paint.alpha,
                },
                Shape::Fill { points, paint } => Op::Path {
                    points: points.iter().map(|&p| map(p)).collect(),
                    close: true,
                    fill: Some(rgb(paint.rgb)),
                    stroke: None,
                    alpha: paint.alpha,
                },
                Shape::Circle {
                    centre,
                    radius,
                    paint,
                    fill,
                    width,
                } => Op::Circle {
                    centre: map(*centre),
                    radius: radius * scale,
                    fill: fill.then(|| rgb(paint.rgb)),
                    stroke: (!fill).then(|| (rgb(paint.rgb), width * scale)),
                    alpha: paint.alpha,
                },
                Shape::Text {
                    at,
                    em,
                    paint,
                    text,
                    anchor,
                    baseline,
                    quarter_turns,
                } => {
                    let size = em * scale;
                    let width = self.font.width(text, size);
                    let [dx, dy] = Shape::text_origin(*anchor, *baseline, width, size, extent);
                    let [ox, oy] = turn(*quarter_turns, [dx, dy]);
                    let [dsx, dsy] = turn(*quarter_turns, [1.0, 0.0]);
                    let [usx, usy] = turn(*quarter_turns, [0.0, -1.0]);
                    let [ax, ay] = map(*at);
                    Op::Text {
                        matrix: [dsx, -dsy, usx, -usy, ax + ox, ay - oy],
                        size,
                        rgb: rgb(paint.rgb),
                        alpha: paint.alpha,
                        glyphs: self.font.encode(text),
                    }
                }
            };
            self.op(op);
        }
        self.op(Op::Unclip);
        self.caption(caption, 2.0, 8.0);
    }

    fn footer(&mut self) {
        let n = self.pages.len();
        for i in 0..n {
            let text = format!("g2sd report, page {} of {n}", i + 1);
            let x = PAGE_W - MARGIN - self.font.width(&text, 8.0);
            let glyphs = self.font.encode(&text);
            self.pages[i].push(Op::Text {
                matrix: [1.0, 0.0, 0.0, 1.0, x, MARGIN - 24.0],
                size: 8.0,
                rgb: [0.4; 3],
                alpha: 1.0,
                glyphs,
            });
        }
    }
}

/// Typesets `doc` (numbered first, [`Document::numbered`]) and returns the PDF bytes and a
/// summary. The contents follow the first paragraph.
///
/// # Errors
/// [`ReportError::Render`] if the embedded font cannot be read or subset;
/// [`ReportError::Inconsistent`] for a reference to a missing label.
pub fn render_pdf(doc: &Document, title: &str) -> Result<(Vec<u8>, PdfSummary), ReportError> {
    let doc = doc.numbered()?;
    let mut font = Font::new()?;
    let mut layout = Layout::new(&mut font);
    let contents_after = doc
        .blocks
        .iter()
        .position(|b| matches!(b, Block::Paragraph(_)))
        .unwrap_or(0);
    for (i, block) in doc.blocks.iter().enumerate() {
        match block {
            Block::Heading(level, text) => layout.heading(*level, text),
            Block::Paragraph(text) => layout.lines(text, BODY, 0.0, 2.0, 5.0),
            Block::Bullet(text) => layout.lines(text, BODY, 14.0, 0.0, 2.0),
            Block::Table(t) => layout.table(t),
            Block::Figure {
                drawing, caption, ..
            } => layout.figure(drawing, caption),
            Block::PageBreak => {
                if !layout.pages.last().is_some_and(Vec::is_empty) {
                    layout.new_page();
                }
            }
        }
        if i == contents_after {
            layout.reserve_contents(&doc);
        }
    }
    layout.contents();
    layout.footer();
    let pages = std::mem::take(&mut layout.pages);
    let links = std::mem::take(&mut layout.links);
    let marks = std::mem::take(&mut layout.marks);
    let (bytes, font_bytes) = write(&mut font, &pages, &links, &marks, title)?;
    Ok((
        bytes,
        PdfSummary {
            pages: pages.len(),
            font_bytes,
        },
    ))
}

/// The graphics-state name of an opacity, quantised to percent.
fn alpha_key(alpha: f32) -> u8 {
    (alpha.clamp(0.0, 1.0) * 100.0).round() as u8
}

fn write(
    font: &mut Font,
    pages: &[Vec<Op>],
    links: &[Vec<([f32; 4], usize)>],
    marks: &[Mark],
    title: &str,
) -> Result<(Vec<u8>, usize), ReportError> {
    let mut pdf = Pdf::new();
    let mut next = 1;
    let mut alloc = || {
        let r = Ref::new(next);
        next += 1;
        r
    };
    let (catalog, tree, info) = (alloc(), alloc(), alloc());
    let (type0, cid, descriptor, file, cmap) = (alloc(), alloc(), alloc(), alloc(), alloc());
    let page_ids: Vec<(Ref, Ref)> = pages.iter().map(|_| (alloc(), alloc())).collect();
    // Opacities other than 1, and 1 itself to return to after them.
    let mut alphas: BTreeSet<u8> = pages
        .iter()
        .flatten()
        .map(|op| alpha_key(op.alpha()))
        .filter(|&a| a < 100)
        .collect();
    if !alphas.is_empty() {
        alphas.insert(100);
    }
    let alpha_ids: BTreeMap<u8, Ref> = alphas.iter().map(|&a| (a, alloc())).collect();
    let link_ids: Vec<Vec<Ref>> = links
        .iter()
        .map(|l| l.iter().map(|_| alloc()).collect())
        .collect();
    let outline_marks: Vec<usize> = (0..marks.len())
        .filter(|&i| (2..=3).contains(&marks[i].level))
        .collect();
    let outline = alloc();
    let item_ids: Vec<Ref> = outline_marks.iter().map(|_| alloc()).collect();

    let mut cat = pdf.catalog(catalog);
    cat.pages(tree);
    if !item_ids.is_empty() {
        cat.outlines(outline).page_mode(PageMode::UseOutlines);
    }
    cat.finish();
    pdf.pages(tree)
        .kids(page_ids.iter().map(|p| p.0))
        .count(page_ids.len() as i32);
    pdf.document_info(info)
        .title(TextStr(title))
        .producer(TextStr("g2sd report"));
    let heading_dest = |i: usize| -> (Ref, f32) {
        let m = &marks[i];
        (page_ids[m.page].0, m.y)
    };
    for (p, ((page, content), ops)) in page_ids.iter().zip(pages).enumerate() {
        let mut pg = pdf.page(*page);
        pg.media_box(Rect::new(0.0, 0.0, PAGE_W, PAGE_H))
            .parent(tree)
            .contents(*content);
        if !link_ids[p].is_empty() {
            pg.annotations(link_ids[p].iter().copied());
        }
        let mut res = pg.resources();
        res.fonts().pair(Name(b"F1"), type0);
        let mut gs = res.ext_g_states();
        for (a, id) in &alpha_ids {
            gs.pair(Name(format!("G{a}").as_bytes()), *id);
        }
        gs.finish();
        res.finish();
        pg.finish();
        let stream = content_stream(ops);
        pdf.stream(*content, &stream).filter(Filter::FlateDecode);
        for ((rect, target), id) in links[p].iter().zip(&link_ids[p]) {
            let (dest_page, y) = heading_dest(*target);
            let mut a = pdf.annotation(*id);
            a.subtype(AnnotationType::Link)
                .rect(Rect::new(rect[0], rect[1], rect[2], rect[3]))
                .border(0.0, 0.0, 0.0, None);
            a.action()
                .action_type(ActionType::GoTo)
                .destination()
                .page(dest_page)
                .xyz(MARGIN, y, None);
        }
    }
    for (a, id) in &alpha_ids {
        let v = f32::from(*a) / 100.0;
        pdf.ext_graphics(*id)
            .non_stroking_alpha(v)
            .stroking_alpha(v);
    }
    if !item_ids.is_empty() {
        write_outline(&mut pdf, outline, &item_ids, &outline_marks, marks, |i| {
            heading_dest(i)
        });
    }
    let font_bytes = write_font(&mut pdf, font, [type0, cid, descriptor, file, cmap])?;
    Ok((pdf.finish(), font_bytes))
}

/// The bookmarks: level-2 headings at the top, level-3 ones under the level-2 heading before.
fn write_outline(
    pdf: &mut Pdf,
    outline: Ref,
    ids: &[Ref],
    which: &[usize],
    marks: &[Mark],
    dest: impl Fn(usize) -> (Ref, f32),
) {
    // parent index (into `which`) of each item, None for top-level ones.
    let mut parent: Vec<Option<usize>> = Vec::with_capacity(which.len());
    let mut last_top: Option<usize> = None;
    for (k, &m) in which.iter().enumerate() {
        if marks[m].level == 2 || last_top.is_none() {
            parent.push(None);
            last_top = Some(k);
        } else {
            parent.push(last_top);
        }
    }
    let children =
        |p: Option<usize>| -> Vec<usize> { (0..which.len()).filter(|&k| parent[k] == p).collect() };
    let top = children(None);
    pdf.outline(outline)
        .first(ids[top[0]])
        .last(ids[*top.last().expect("non-empty")])
        .count(which.len() as i32);
    for (k, &m) in which.iter().enumerate() {
        let siblings = children(parent[k]);
        let pos = siblings.iter().position(|&s| s == k).expect("self");
        let kids = children(Some(k));
        let mut item = pdf.outline_item(ids[k]);
        item.title(TextStr(&marks[m].title))
            .parent(parent[k].map_or(outline, |p| ids[p]));
        if pos > 0 {
            item.prev(ids[siblings[pos - 1]]);
        }
        if pos + 1 < siblings.len() {
            item.next(ids[siblings[pos + 1]]);
        }
        if !kids.is_empty() {
            item.first(ids[kids[0]])
                .last(ids[*kids.last().expect("non-empty")])
                .count(kids.len() as i32);
        }
        let (page, y) = dest(m);
        item.dest().page(page).xyz(MARGIN, y, None);
    }
}

/// A cubic Bézier circle's control distance (4/3·tan(π/8)).
const KAPPA: f32 = 0.552_284_8;

fn content_stream(ops: &[Op]) -> Vec<u8> {
    let mut c = Content::new();
    let mut alpha = 100u8;
    let paint = |c: &mut Content, fill: &Option<[f32; 3]>, stroke: &Option<([f32; 3], f32)>| {
        if let Some(f) = fill {
            c.set_fill_rgb(f[0], f[1], f[2]);
        }
        if let Some((s, w)) = stroke {
            c.set_stroke_rgb(s[0], s[1], s[2]);
            c.set_line_width(*w);
        }
    };
    let finish = |c: &mut Content, fill: &Option<[f32; 3]>, stroke: &Option<_>| {
        match (fill.is_some(), stroke.is_some()) {
            (true, true) => c.fill_nonzero_and_stroke(),
            (true, false) => c.fill_nonzero(),
            (false, true) => c.stroke(),
            (false, false) => c.end_path(),
        };
    };
    for op in ops {
        let a = alpha_key(op.alpha());
        if a != alpha && !matches!(op, Op::Clip(_) | Op::Unclip) {
            c.set_parameters(Name(format!("G{a}").as_bytes()));
            alpha = a;
        }
        match op {
            Op::Text {
                matrix,
                size,
                rgb,
                glyphs,
                ..
            } => {
                c.set_fill_rgb(rgb[0], rgb[1], rgb[2]);
                c.begin_text();
                c.set_font(Name(b"F1"), *size);
                c.set_text_matrix(*matrix);
                c.show(Str(glyphs));
                c.end_text();
            }
            Op::Path {
                points,
                close,
                fill,
                stroke,
                ..
            } => {
                if points.is_empty() {
                    continue;
                }
                paint(&mut c, fill, stroke);
                c.move_to(points[0][0], points[0][1]);
                for p in &points[1..] {
                    c.line_to(p[0], p[1]);
                }
                if *close {
                    c.close_path();
                }
                finish(&mut c, fill, stroke);
            }
            Op::Circle {
                centre: [x, y],
                radius: r,
                fill,
                stroke,
                ..
            } => {
                paint(&mut c, fill, stroke);
                let k = KAPPA * r;
                c.move_to(x + r, *y);
                c.cubic_to(x + r, y + k, x + k, y + r, *x, y + r);
                c.cubic_to(x - k, y + r, x - r, y + k, x - r, *y);
                c.cubic_to(x - r, y - k, x - k, y - r, *x, y - r);
                c.cubic_to(x + k, y - r, x + r, y - k, x + r, *y);
                c.close_path();
                finish(&mut c, fill, stroke);
            }
            Op::Clip(r) => {
                c.save_state();
                c.rect(r[0], r[1], r[2], r[3]);
                c.clip_nonzero();
                c.end_path();
            }
            Op::Unclip => {
                c.restore_state();
                alpha = 100;
            }
        }
    }
    miniz_oxide::deflate::compress_to_vec_zlib(&c.finish(), 6)
}

/// Writes the font objects; returns the size of the embedded (subset) font program.
fn write_font(
    pdf: &mut Pdf,
    font: &Font,
    [type0, cid, descriptor, file, cmap]: [Ref; 5],
) -> Result<usize, ReportError> {
    // A subset font carries a six-letter tag before its name (PDF reference, 9.6.4), derived
    // here from the glyphs it holds.
    let used: BTreeSet<u16> = font.used.keys().copied().collect();
    let tag: String = {
        let mut h: u32 = 2_166_136_261;
        for g in &used {
            for b in g.to_be_bytes() {
                h = (h ^ u32::from(b)).wrapping_mul(16_777_619);
            }
        }
        (0..6)
            .map(|i| char::from(b'A' + ((h >> (5 * i)) % 26) as u8))
            .collect()
    };
    let base = format!("{tag}+DejaVuSans");
    let name = Name(base.as_bytes());
    let info = SystemInfo {
        registry: Str(b"Adobe"),
        ordering: Str(b"Identity"),
        supplement: 0,
    };
    pdf.type0_font(type0)
        .base_font(name)
        .encoding_predefined(Name(b"Identity-H"))
        .descendant_font(cid)
        .to_unicode(cmap);
    let mut c = pdf.cid_font(cid);
    c.subtype(CidFontType::Type2)
        .base_font(name)
        .system_info(info)
        .font_descriptor(descriptor)
        .cid_to_gid_map_predefined(Name(b"Identity"))
        .default_width(500.0);
    let mut widths = c.widths();
    for &g in font.used.keys() {
        widths.consecutive(g, [font.metrics.advance(g) * 1000.0]);
    }
    widths.finish();
    c.finish();
    let face = &font.metrics.face;
    let units = font.metrics.units;
    let scale = |v: i16| f32::from(v) / units * 1000.0;
    let bbox = face.global_bounding_box();
    pdf.font_descriptor(descriptor)
        .name(name)
        .flags(FontFlags::NON_SYMBOLIC)
        .bbox(Rect::new(
            scale(bbox.x_min),
            scale(bbox.y_min),
            scale(bbox.x_max),
            scale(bbox.y_max),
        ))
        .italic_angle(0.0)
        .ascent(scale(face.ascender()))
        .descent(scale(face.descender()))
        .cap_height(scale(face.capital_height().unwrap_or(face.ascender())))
        .stem_v(80.0)
        .font_file2(file);
    let program = super::sfnt::subset(FONT, &used)
        .map_err(|e| ReportError::Render(format!("subsetting the report font: {e}")))?;
    let data = miniz_oxide::deflate::compress_to_vec_zlib(&program, 6);
    pdf.stream(file, &data)
        .filter(Filter::FlateDecode)
        .pair(Name(b"Length1"), program.len() as i32);
    let mut map = UnicodeCmap::new(Name(b"Custom"), info);
    for (&g, &ch) in &font.used {
        map.pair(g, ch);
    }
    pdf.cmap(cmap, &map.finish());
    Ok(program.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::vector::{Anchor, Baseline, Paint};

    #[test]
    fn rotated_figure_text_runs_up_the_page_and_anchors_where_plotters_puts_it() {
        let mut font = Font::new().unwrap();
        let mut layout = Layout::new(&mut font);
        let text = |quarter_turns| Shape::Text {
            at: [100.0, 50.0],
            em: 20.0,
            paint: Paint {
                rgb: [0, 0, 0],
                alpha: 1.0,
            },
            text: "probability".into(),
            anchor: Anchor::Middle,
            baseline: Baseline::Top,
            quarter_turns,
        };
        let drawing = Drawing {
            width: 200,
            height: 100,
            shapes: vec![text(0), text(3)],
        };
        layout.figure(&drawing, "caption");
        let matrices: Vec<[f32; 6]> = layout.pages[0]
            .iter()
            .filter_map(|op| match op {
                Op::Text { matrix, size, .. }
                    if (*size - 20.0 * Layout::width() / 200.0).abs() < 1e-3 =>
                {
                    Some(*matrix)
                }
                _ => None,
            })
            .collect();
        assert_eq!(matrices.len(), 2);
        let [a, b, c, d, _, _] = matrices[0];
        assert_eq!([a, b, c, d], [1.0, 0.0, 0.0, 1.0]);
        // Plotters' Rotate270 (a y-axis label): the text direction is up the page, its up is left.
        let [a, b, c, d, _, _] = matrices[1];
        assert_eq!([a, b, c, d], [0.0, 1.0, -1.0, 0.0]);
        // Centred: the unrotated text's start lies half its width left of the anchor.
        let scale = Layout::width() / 200.0;
        let size = 20.0 * scale;
        let width = layout.font.width("probability", size);
        let anchor_x = MARGIN + 100.0 * scale;
        assert!((matrices[0][4] - (anchor_x - width / 2.0)).abs() < 1e-3);
        // Rotated, the start lies half the width below the anchor.
        let anchor_y = matrices[0][5] + layout.font.metrics.extent_em().0 * size;
        assert!((matrices[1][5] - (anchor_y - width / 2.0)).abs() < 1e-3);
    }
}
