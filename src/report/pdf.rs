//! A small PDF typesetter for [`Document`]s: A4 pages, one embedded font (DejaVu Sans, a
//! Unicode CID font with a `ToUnicode` map so text can be searched and extracted), wrapped
//! paragraphs, tables that break across pages with their header repeated, and raster figures.
//! Pure Rust, no system fonts, no TeX.

use pdf_writer::types::{CidFontType, FontFlags, SystemInfo, UnicodeCmap};
use pdf_writer::{Content, Filter, Finish, Name, Pdf, Rect, Ref, Str};
use ttf_parser::Face;

use super::ReportError;
use super::doc::{Block, Document, RgbImage, Table};

/// DejaVu Sans, the same file the scene renderer embeds.
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

const PAGE_W: f32 = 595.0;
const PAGE_H: f32 = 842.0;
const MARGIN: f32 = 50.0;
const BODY: f32 = 10.0;
const CELL: f32 = 8.0;
const CELL_PAD: f32 = 3.0;

/// What was written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdfSummary {
    /// Number of pages.
    pub pages: usize,
}

/// Font metrics and the glyphs used so far.
struct Font<'a> {
    face: Face<'a>,
    units: f32,
    used: std::collections::BTreeMap<u16, char>,
}

impl<'a> Font<'a> {
    fn new() -> Result<Self, ReportError> {
        let face =
            Face::parse(FONT, 0).map_err(|e| ReportError::Render(format!("embedded font: {e}")))?;
        let units = f32::from(face.units_per_em());
        Ok(Self {
            face,
            units,
            used: Default::default(),
        })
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

    fn width(&self, text: &str, size: f32) -> f32 {
        text.chars()
            .map(|c| self.advance(self.glyph(c)))
            .sum::<f32>()
            * size
    }

    /// The glyph string of `text` (2-byte glyph ids, Identity-H), recording the glyphs used.
    fn encode(&mut self, text: &str) -> Vec<u8> {
        let mut out = Vec::with_capacity(2 * text.len());
        for c in text.chars() {
            let g = self.glyph(c);
            self.used.entry(g).or_insert(c);
            out.extend_from_slice(&g.to_be_bytes());
        }
        out
    }

    /// Greedy line breaking at spaces; words longer than the width are split by character.
    fn wrap(&self, text: &str, size: f32, width: f32) -> Vec<String> {
        let mut lines = Vec::new();
        for paragraph in text.split('\n') {
            let mut line = String::new();
            for word in paragraph.split(' ') {
                let candidate = if line.is_empty() {
                    word.to_string()
                } else {
                    format!("{line} {word}")
                };
                if self.width(&candidate, size) <= width || line.is_empty() {
                    line = candidate;
                } else {
                    lines.push(std::mem::take(&mut line));
                    line = word.to_string();
                }
                while self.width(&line, size) > width && line.chars().count() > 1 {
                    let mut head = String::new();
                    for c in line.chars() {
                        if self.width(&format!("{head}{c}"), size) > width && !head.is_empty() {
                            break;
                        }
                        head.push(c);
                    }
                    line = line[head.len()..].to_string();
                    lines.push(head);
                }
            }
            lines.push(line);
        }
        lines
    }
}

/// One drawing operation on a page, in points from the bottom-left corner.
enum Op {
    Text {
        x: f32,
        y: f32,
        size: f32,
        grey: f32,
        glyphs: Vec<u8>,
    },
    Fill {
        rect: [f32; 4],
        grey: f32,
    },
    Line {
        from: [f32; 2],
        to: [f32; 2],
    },
    Image {
        index: usize,
        rect: [f32; 4],
    },
}

/// Lays blocks out on pages.
struct Layout<'f, 'a> {
    font: &'f mut Font<'a>,
    pages: Vec<Vec<Op>>,
    y: f32,
    images: Vec<&'f RgbImage>,
}

impl<'f, 'a> Layout<'f, 'a> {
    fn width() -> f32 {
        PAGE_W - 2.0 * MARGIN
    }

    fn new_page(&mut self) {
        self.pages.push(Vec::new());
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

    fn text(&mut self, x: f32, y: f32, size: f32, grey: f32, text: &str) {
        let glyphs = self.font.encode(text);
        self.op(Op::Text {
            x,
            y,
            size,
            grey,
            glyphs,
        });
    }

    fn lines(&mut self, text: &str, size: f32, indent: f32, before: f32, after: f32) {
        let leading = size * 1.35;
        let lines = self.font.wrap(text, size, Self::width() - indent);
        self.y -= before;
        for (i, line) in lines.iter().enumerate() {
            self.ensure(leading);
            self.y -= leading;
            let x = MARGIN + indent;
            if indent > 0.0 && i == 0 {
                self.text(MARGIN + indent - 9.0, self.y, size, 0.0, "•");
            }
            self.text(x, self.y, size, 0.0, line);
        }
        self.y -= after;
    }

    fn heading(&mut self, level: u8, text: &str) {
        let size = match level {
            1 => 18.0,
            2 => 14.0,
            _ => 11.5,
        };
        self.ensure(3.0 * size);
        self.lines(text, size, 0.0, size * 0.6, size * 0.3);
        if level <= 2 {
            let y = self.y + 2.0;
            self.op(Op::Line {
                from: [MARGIN, y],
                to: [PAGE_W - MARGIN, y],
            });
            self.y -= 4.0;
        }
    }

    fn table(&mut self, t: &Table) {
        let total: f32 = t.widths.iter().sum();
        let widths: Vec<f32> = t.widths.iter().map(|w| w / total * Self::width()).collect();
        let leading = CELL * 1.3;
        let layout_row = |font: &Font<'_>, cells: &[String]| -> (Vec<Vec<String>>, f32) {
            let wrapped: Vec<Vec<String>> = cells
                .iter()
                .zip(&widths)
                .map(|(c, w)| font.wrap(c, CELL, w - 2.0 * CELL_PAD))
                .collect();
            let n = wrapped.iter().map(Vec::len).max().unwrap_or(1);
            (wrapped, n as f32 * leading + 2.0 * CELL_PAD)
        };
        let header = layout_row(self.font, &t.header);
        self.y -= 4.0;
        self.ensure(header.1 + leading * 2.0);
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

    fn draw_row(&mut self, cells: &[Vec<String>], height: f32, widths: &[f32], header: bool) {
        let top = self.y;
        if header {
            self.op(Op::Fill {
                rect: [MARGIN, top - height, Self::width(), height],
                grey: 0.88,
            });
        }
        let mut x = MARGIN;
        for (lines, w) in cells.iter().zip(widths) {
            let mut y = top - CELL_PAD;
            for line in lines {
                y -= CELL * 1.3;
                self.text(x + CELL_PAD, y + 2.0, CELL, 0.0, line);
            }
            x += w;
        }
        self.op(Op::Line {
            from: [MARGIN, top - height],
            to: [PAGE_W - MARGIN, top - height],
        });
        if header {
            self.op(Op::Line {
                from: [MARGIN, top],
                to: [PAGE_W - MARGIN, top],
            });
        }
        self.y = top - height;
    }

    fn figure(&mut self, image: &'f RgbImage, caption: &str) {
        let max_h = PAGE_H - 2.0 * MARGIN - 80.0;
        let mut w = Self::width();
        let mut h = w * image.height as f32 / image.width as f32;
        if h > max_h {
            w *= max_h / h;
            h = max_h;
        }
        let caption_lines = self.font.wrap(caption, 8.5, Self::width()).len() as f32;
        self.ensure(h + caption_lines * 11.5 + 12.0);
        self.y -= h + 6.0;
        let index = self.images.len();
        self.images.push(image);
        self.op(Op::Image {
            index,
            rect: [MARGIN + (Self::width() - w) / 2.0, self.y, w, h],
        });
        self.lines(caption, 8.5, 0.0, 2.0, 8.0);
    }

    fn footer(&mut self) {
        let n = self.pages.len();
        for i in 0..n {
            let text = format!("g2sd report, page {} of {n}", i + 1);
            let x = PAGE_W - MARGIN - self.font.width(&text, 8.0);
            let glyphs = self.font.encode(&text);
            self.pages[i].push(Op::Text {
                x,
                y: MARGIN - 24.0,
                size: 8.0,
                grey: 0.4,
                glyphs,
            });
        }
    }
}

/// Typesets `doc` and returns the PDF bytes and a summary.
///
/// # Errors
/// [`ReportError::Render`] if the embedded font cannot be read.
pub fn render_pdf(doc: &Document, title: &str) -> Result<(Vec<u8>, PdfSummary), ReportError> {
    let mut font = Font::new()?;
    let mut layout = Layout {
        font: &mut font,
        pages: Vec::new(),
        y: 0.0,
        images: Vec::new(),
    };
    layout.new_page();
    for block in &doc.blocks {
        match block {
            Block::Heading(level, text) => layout.heading(*level, text),
            Block::Paragraph(text) => layout.lines(text, BODY, 0.0, 2.0, 5.0),
            Block::Bullet(text) => layout.lines(text, BODY, 14.0, 0.0, 2.0),
            Block::Table(t) => layout.table(t),
            Block::Figure { image, caption, .. } => layout.figure(image, caption),
            Block::PageBreak => {
                if !layout.pages.last().is_some_and(Vec::is_empty) {
                    layout.new_page();
                }
            }
        }
    }
    layout.footer();
    let pages = std::mem::take(&mut layout.pages);
    let images: Vec<RgbImage> = layout.images.iter().map(|i| (*i).clone()).collect();
    let bytes = write(&mut font, &pages, &images, title);
    Ok((bytes, PdfSummary { pages: pages.len() }))
}

fn write(font: &mut Font<'_>, pages: &[Vec<Op>], images: &[RgbImage], title: &str) -> Vec<u8> {
    let mut pdf = Pdf::new();
    let mut next = 1;
    let mut alloc = || {
        let r = Ref::new(next);
        next += 1;
        r
    };
    let (catalog, tree, info) = (alloc(), alloc(), alloc());
    let (type0, cid, descriptor, file, cmap) = (alloc(), alloc(), alloc(), alloc(), alloc());
    let image_ids: Vec<Ref> = images.iter().map(|_| alloc()).collect();
    let page_ids: Vec<(Ref, Ref)> = pages.iter().map(|_| (alloc(), alloc())).collect();
    pdf.catalog(catalog).pages(tree);
    pdf.pages(tree)
        .kids(page_ids.iter().map(|p| p.0))
        .count(page_ids.len() as i32);
    pdf.document_info(info)
        .title(pdf_writer::TextStr(title))
        .producer(pdf_writer::TextStr("g2sd report"));
    for ((page, content), ops) in page_ids.iter().zip(pages) {
        let mut p = pdf.page(*page);
        p.media_box(Rect::new(0.0, 0.0, PAGE_W, PAGE_H))
            .parent(tree)
            .contents(*content);
        let mut res = p.resources();
        res.fonts().pair(Name(b"F1"), type0);
        let mut xo = res.x_objects();
        for (i, id) in image_ids.iter().enumerate() {
            xo.pair(Name(format!("Im{i}").as_bytes()), *id);
        }
        xo.finish();
        res.finish();
        p.finish();
        let stream = content_stream(ops);
        pdf.stream(*content, &stream).filter(Filter::FlateDecode);
    }
    for (image, id) in images.iter().zip(&image_ids) {
        let data = miniz_oxide::deflate::compress_to_vec_zlib(&image.pixels, 6);
        let mut x = pdf.image_xobject(*id, &data);
        x.width(image.width as i32)
            .height(image.height as i32)
            .color_space_name(Name(b"DeviceRGB"))
            .bits_per_component(8);
        x.filter(Filter::FlateDecode);
    }
    write_font(&mut pdf, font, [type0, cid, descriptor, file, cmap]);
    pdf.finish()
}

fn content_stream(ops: &[Op]) -> Vec<u8> {
    let mut c = Content::new();
    for op in ops {
        match op {
            Op::Text {
                x,
                y,
                size,
                grey,
                glyphs,
            } => {
                c.set_fill_rgb(*grey, *grey, *grey);
                c.begin_text();
                c.set_font(Name(b"F1"), *size);
                c.set_text_matrix([1.0, 0.0, 0.0, 1.0, *x, *y]);
                c.show(Str(glyphs));
                c.end_text();
            }
            Op::Fill { rect, grey } => {
                c.set_fill_rgb(*grey, *grey, *grey);
                c.rect(rect[0], rect[1], rect[2], rect[3]);
                c.fill_nonzero();
            }
            Op::Line { from, to } => {
                c.set_stroke_rgb(0.3, 0.3, 0.3);
                c.set_line_width(0.5);
                c.move_to(from[0], from[1]);
                c.line_to(to[0], to[1]);
                c.stroke();
            }
            Op::Image { index, rect } => {
                c.save_state();
                c.transform([rect[2], 0.0, 0.0, rect[3], rect[0], rect[1]]);
                c.x_object(Name(format!("Im{index}").as_bytes()));
                c.restore_state();
            }
        }
    }
    miniz_oxide::deflate::compress_to_vec_zlib(&c.finish(), 6)
}

fn write_font(pdf: &mut Pdf, font: &Font<'_>, [type0, cid, descriptor, file, cmap]: [Ref; 5]) {
    let name = Name(b"DejaVuSans");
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
        widths.consecutive(g, [font.advance(g) * 1000.0]);
    }
    widths.finish();
    c.finish();
    let face = &font.face;
    let scale = |v: i16| f32::from(v) / font.units * 1000.0;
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
    let data = miniz_oxide::deflate::compress_to_vec_zlib(FONT, 6);
    pdf.stream(file, &data)
        .filter(Filter::FlateDecode)
        .pair(Name(b"Length1"), FONT.len() as i32);
    let mut map = UnicodeCmap::new(Name(b"Custom"), info);
    for (&g, &ch) in &font.used {
        map.pair(g, ch);
    }
    pdf.cmap(cmap, &map.finish());
}
