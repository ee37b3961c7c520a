//! Subsetting of a TrueType (`sfnt`) font for embedding: the outlines of the glyphs a document
//! uses (and the components of those that are composites) are kept, every other glyph is left
//! empty, and the tables a PDF viewer does not read for a CID-keyed TrueType font (`cmap`, `name`,
//! `post`, the layout tables) are dropped. Glyph ids are kept, so text already encoded with the
//! full font's ids, its widths and its `ToUnicode` map stay valid.
//!
//! The tables kept are those the PDF reference requires of an embedded TrueType program for a
//! CIDFontType2 font (`head`, `hhea`, `loca`, `maxp`, `cvt `, `prep`, `glyf`, `hmtx`, `fpgm`) and
//! `OS/2`. `loca` is rewritten in its long form; `head`'s checksum adjustment is recomputed.

use std::collections::BTreeSet;

/// Why a font could not be subset.
#[derive(Debug, thiserror::Error)]
pub enum SubsetError {
    /// The font's bytes do not hold what their tables claim.
    #[error("malformed font: {0}")]
    Malformed(String),
}

/// The tables kept, in the required ascending tag order.
const KEPT: [&[u8; 4]; 10] = [
    b"OS/2", b"cvt ", b"fpgm", b"glyf", b"head", b"hhea", b"hmtx", b"loca", b"maxp", b"prep",
];

/// `glyf` composite flags (OpenType `glyf` table).
const ARG_1_AND_2_ARE_WORDS: u16 = 0x0001;
const WE_HAVE_A_SCALE: u16 = 0x0008;
const MORE_COMPONENTS: u16 = 0x0020;
const WE_HAVE_AN_X_AND_Y_SCALE: u16 = 0x0040;
const WE_HAVE_A_TWO_BY_TWO: u16 = 0x0080;

fn bad(what: impl Into<String>) -> SubsetError {
    SubsetError::Malformed(what.into())
}

fn u16_at(data: &[u8], at: usize) -> Result<u16, SubsetError> {
    data.get(at..at + 2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .ok_or_else(|| bad(format!("read past the end at byte {at}")))
}

fn u32_at(data: &[u8], at: usize) -> Result<u32, SubsetError> {
    data.get(at..at + 4)
        .map(|b| u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
        .ok_or_else(|| bad(format!("read past the end at byte {at}")))
}

/// A table's tag and body.
type TableEntry<'a> = ([u8; 4], &'a [u8]);

/// The tables of a single-font file, by tag.
fn tables(font: &[u8]) -> Result<Vec<TableEntry<'_>>, SubsetError> {
    let n = usize::from(u16_at(font, 4)?);
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let rec = 12 + 16 * i;
        let tag: [u8; 4] = font
            .get(rec..rec + 4)
            .ok_or_else(|| bad("truncated table directory"))?
            .try_into()
            .map_err(|_| bad("table tag"))?;
        let offset = u32_at(font, rec + 8)? as usize;
        let length = u32_at(font, rec + 12)? as usize;
        let body = font
            .get(offset..offset + length)
            .ok_or_else(|| bad(format!("table {} runs past the file", tag_name(&tag))))?;
        out.push((tag, body));
    }
    Ok(out)
}

fn tag_name(tag: &[u8; 4]) -> String {
    String::from_utf8_lossy(tag).into_owned()
}

fn table<'a>(all: &[TableEntry<'a>], tag: &[u8; 4]) -> Result<&'a [u8], SubsetError> {
    all.iter()
        .find(|(t, _)| t == tag)
        .map(|(_, b)| *b)
        .ok_or_else(|| bad(format!("no {} table", tag_name(tag))))
}

/// The byte range of each glyph in `glyf`, from `loca`.
fn glyph_ranges(
    loca: &[u8],
    long: bool,
    glyphs: usize,
) -> Result<Vec<(usize, usize)>, SubsetError> {
    let offset = |i: usize| -> Result<usize, SubsetError> {
        Ok(if long {
            u32_at(loca, 4 * i)? as usize
        } else {
            2 * usize::from(u16_at(loca, 2 * i)?)
        })
    };
    (0..glyphs)
        .map(|g| Ok((offset(g)?, offset(g + 1)?)))
        .collect()
}

/// The glyphs a composite glyph's record refers to.
fn components(record: &[u8]) -> Result<Vec<u16>, SubsetError> {
    let mut out = Vec::new();
    if record.len() < 10 || (u16_at(record, 0)? as i16) >= 0 {
        return Ok(out);
    }
    let mut at = 10;
    loop {
        let flags = u16_at(record, at)?;
        out.push(u16_at(record, at + 2)?);
        at += 4;
        at += if flags & ARG_1_AND_2_ARE_WORDS != 0 {
            4
        } else {
            2
        };
        if flags & WE_HAVE_A_SCALE != 0 {
            at += 2;
        } else if flags & WE_HAVE_AN_X_AND_Y_SCALE != 0 {
            at += 4;
        } else if flags & WE_HAVE_A_TWO_BY_TWO != 0 {
            at += 8;
        }
        if flags & MORE_COMPONENTS == 0 {
            return Ok(out);
        }
    }
}

fn checksum(bytes: &[u8]) -> u32 {
    bytes.chunks(4).fold(0u32, |sum, c| {
        let mut w = [0u8; 4];
        w[..c.len()].copy_from_slice(c);
        sum.wrapping_add(u32::from_be_bytes(w))
    })
}

/// The font `font` with only the outlines of `used` (glyph 0, `.notdef`, is always kept) and of
/// the components of composite glyphs among them; glyph ids unchanged.
///
/// # Errors
/// [`SubsetError::Malformed`] when a required table is missing or a table or glyph runs past the
/// data.
pub fn subset(font: &[u8], used: &BTreeSet<u16>) -> Result<Vec<u8>, SubsetError> {
    let all = tables(font)?;
    let head = table(&all, b"head")?;
    let maxp = table(&all, b"maxp")?;
    let glyf = table(&all, b"glyf")?;
    let loca = table(&all, b"loca")?;
    let glyphs = usize::from(u16_at(maxp, 4)?);
    let long = u16_at(head, 50)? == 1;
    let ranges = glyph_ranges(loca, long, glyphs)?;
    let record = |g: u16| -> Result<&[u8], SubsetError> {
        let (a, b) = *ranges
            .get(usize::from(g))
            .ok_or_else(|| bad(format!("glyph {g} beyond the font's {glyphs}")))?;
        glyf.get(a..b)
            .ok_or_else(|| bad(format!("glyph {g} runs past glyf")))
    };
    // Close the set under composite references.
    let mut keep: BTreeSet<u16> = used
        .iter()
        .copied()
        .filter(|&g| usize::from(g) < glyphs)
        .collect();
    keep.insert(0);
    let mut todo: Vec<u16> = keep.iter().copied().collect();
    while let Some(g) = todo.pop() {
        for c in components(record(g)?)? {
            if usize::from(c) < glyphs && keep.insert(c) {
                todo.push(c);
            }
        }
    }
    let mut new_glyf = Vec::new();
    let mut new_loca = Vec::with_capacity(4 * (glyphs + 1));
    for g in 0..glyphs {
        new_loca.extend_from_slice(&(new_glyf.len() as u32).to_be_bytes());
        if keep.contains(&(g as u16)) {
            new_glyf.extend_from_slice(record(g as u16)?);
            while new_glyf.len() % 4 != 0 {
                new_glyf.push(0);
            }
        }
    }
    new_loca.extend_from_slice(&(new_glyf.len() as u32).to_be_bytes());
    let mut new_head = head.to_vec();
    if new_head.len() < 54 {
        return Err(bad("head table shorter than 54 bytes"));
    }
    new_head[8..12].copy_from_slice(&[0; 4]);
    new_head[50..52].copy_from_slice(&1u16.to_be_bytes());

    let mut out_tables: Vec<(&[u8; 4], Vec<u8>)> = Vec::new();
    for tag in KEPT {
        let body = match tag {
            b"glyf" => new_glyf.clone(),
            b"loca" => new_loca.clone(),
            b"head" => new_head.clone(),
            _ => match all.iter().find(|(t, _)| t == tag) {
                Some((_, b)) => b.to_vec(),
                None => continue,
            },
        };
        out_tables.push((tag, body));
    }
    let n = out_tables.len();
    let mut pow = 1usize;
    let mut log = 0u16;
    while pow * 2 <= n {
        pow *= 2;
        log += 1;
    }
    let mut out = Vec::new();
    out.extend_from_slice(&0x0001_0000u32.to_be_bytes());
    out.extend_from_slice(&(n as u16).to_be_bytes());
    out.extend_from_slice(&((pow * 16) as u16).to_be_bytes());
    out.extend_from_slice(&log.to_be_bytes());
    out.extend_from_slice(&((n * 16 - pow * 16) as u16).to_be_bytes());
    let mut offset = 12 + 16 * n;
    let mut head_at = 0;
    for (tag, body) in &out_tables {
        out.extend_from_slice(*tag);
        out.extend_from_slice(&checksum(body).to_be_bytes());
        out.extend_from_slice(&(offset as u32).to_be_bytes());
        out.extend_from_slice(&(body.len() as u32).to_be_bytes());
        if *tag == b"head" {
            head_at = offset;
        }
        offset += body.len().div_ceil(4) * 4;
    }
    for (_, body) in &out_tables {
        out.extend_from_slice(body);
        while out.len() % 4 != 0 {
            out.push(0);
        }
    }
    let adjustment = 0xB1B0_AFBAu32.wrapping_sub(checksum(&out));
    out[head_at + 8..head_at + 12].copy_from_slice(&adjustment.to_be_bytes());
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

    /// The outline of glyph `g` as a list of drawing commands.
    fn outline(face: &ttf_parser::Face<'_>, g: u16) -> Option<Vec<String>> {
        struct Rec(Vec<String>);
        impl ttf_parser::OutlineBuilder for Rec {
            fn move_to(&mut self, x: f32, y: f32) {
                self.0.push(format!("M{x},{y}"));
            }
            fn line_to(&mut self, x: f32, y: f32) {
                self.0.push(format!("L{x},{y}"));
            }
            fn quad_to(&mut self, a: f32, b: f32, x: f32, y: f32) {
                self.0.push(format!("Q{a},{b},{x},{y}"));
            }
            fn curve_to(&mut self, a: f32, b: f32, c: f32, d: f32, x: f32, y: f32) {
                self.0.push(format!("C{a},{b},{c},{d},{x},{y}"));
            }
            fn close(&mut self) {
                self.0.push("Z".into());
            }
        }
        let mut r = Rec(Vec::new());
        face.outline_glyph(ttf_parser::GlyphId(g), &mut r)
            .map(|_| r.0)
    }

    #[test]
    fn the_subset_keeps_used_outlines_and_ids_and_drops_the_rest() {
        let full = ttf_parser::Face::parse(FONT, 0).unwrap();
        let gid = |c: char| full.glyph_index(c).unwrap().0;
        // 'é' is a composite of 'e' and the acute accent in DejaVu Sans; neither is used alone.
        let used: BTreeSet<u16> = "Qb≤√é²".chars().map(gid).collect();
        let bytes = subset(FONT, &used).unwrap();
        // The glyph data is exactly the kept glyphs' records, byte for byte, each padded to
        // four bytes; every glyph but `.notdef`, the used ones and their components is empty.
        let records = |font: &[u8]| -> Vec<Vec<u8>> {
            let all = tables(font).unwrap();
            let long = u16_at(table(&all, b"head").unwrap(), 50).unwrap() == 1;
            let n = usize::from(u16_at(table(&all, b"maxp").unwrap(), 4).unwrap());
            let glyf = table(&all, b"glyf").unwrap();
            glyph_ranges(table(&all, b"loca").unwrap(), long, n)
                .unwrap()
                .into_iter()
                .map(|(a, b)| glyf[a..b].to_vec())
                .collect()
        };
        let (whole, kept) = (records(FONT), records(&bytes));
        let mut allowed: BTreeSet<u16> = used.clone();
        allowed.insert(0);
        for &g in &used {
            allowed.extend(components(&whole[usize::from(g)]).unwrap());
        }
        let mut glyf_len = 0;
        for (g, r) in kept.iter().enumerate() {
            if r.is_empty() {
                continue;
            }
            assert!(allowed.contains(&(g as u16)), "glyph {g} kept but not used");
            assert_eq!(&r[..whole[g].len()], &whole[g][..], "glyph {g}'s record");
            glyf_len += whole[g].len().div_ceil(4) * 4;
        }
        let all = tables(&bytes).unwrap();
        assert_eq!(table(&all, b"glyf").unwrap().len(), glyf_len);
        assert!(used.iter().all(|&g| !kept[usize::from(g)].is_empty()));
        // The file's checksum adjustment makes the whole sum the magic number.
        assert_eq!(checksum(&bytes), 0xB1B0_AFBA);
        let sub = ttf_parser::Face::parse(&bytes, 0).unwrap();
        assert_eq!(sub.number_of_glyphs(), full.number_of_glyphs());
        for &g in &used {
            assert_eq!(outline(&sub, g), outline(&full, g), "glyph {g}");
            assert!(outline(&sub, g).is_some());
            assert_eq!(
                sub.glyph_hor_advance(ttf_parser::GlyphId(g)),
                full.glyph_hor_advance(ttf_parser::GlyphId(g))
            );
        }
        let e = gid('é');
        let record = {
            let all = tables(FONT).unwrap();
            let head = table(&all, b"head").unwrap();
            let long = u16_at(head, 50).unwrap() == 1;
            let ranges = glyph_ranges(
                table(&all, b"loca").unwrap(),
                long,
                usize::from(full.number_of_glyphs()),
            )
            .unwrap();
            let (a, b) = ranges[usize::from(e)];
            table(&all, b"glyf").unwrap()[a..b].to_vec()
        };
        let parts = components(&record).unwrap();
        assert!(!parts.is_empty(), "é is a composite here");
        for p in parts {
            assert!(outline(&sub, p).is_some(), "component {p} kept");
        }
        // Control: an unused glyph has an outline in the full font and none in the subset.
        let z = gid('Ж');
        assert!(outline(&full, z).is_some() && outline(&sub, z).is_none());
        // A truncated font is refused with a message, not a panic.
        assert!(matches!(
            subset(&FONT[..FONT.len() / 2], &used),
            Err(SubsetError::Malformed(_))
        ));
    }
}
