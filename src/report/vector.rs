//! Vector drawings: a plotters backend that records what a figure draws (strokes, fills, circles
//! and text with its anchor and rotation) instead of rasterising it, so the PDF can carry the
//! figure as paths and searchable text in the report's font.
//!
//! Coordinates are the figure's pixels, `y` down, as plotters gives them; the typesetter maps them
//! onto the page. Text is measured with the same font metrics as the PDF sets it with, so plotters
//! lays out labels and legends for the text that will actually be printed.

use std::convert::Infallible;

use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind,
    FontTransform,
};

/// An RGB colour with its opacity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Paint {
    /// Red, green, blue.
    pub rgb: [u8; 3],
    /// Opacity in `[0, 1]`.
    pub alpha: f32,
}

impl From<BackendColor> for Paint {
    fn from(c: BackendColor) -> Self {
        Self {
            rgb: [c.rgb.0, c.rgb.1, c.rgb.2],
            alpha: c.alpha.clamp(0.0, 1.0) as f32,
        }
    }
}

/// How a text's anchor point sits on the text, as plotters names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Anchor {
    /// The anchor is at the start (left) of the text.
    Start,
    /// The anchor is at the middle.
    Middle,
    /// The anchor is at the end (right).
    End,
}

/// Where the anchor sits vertically.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    /// The anchor is at the top of the text box.
    Top,
    /// The anchor is at its middle.
    Middle,
    /// The anchor is at its bottom.
    Bottom,
}

/// One recorded shape.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// An open polyline of the given width in pixels.
    Stroke {
        /// Vertices.
        points: Vec<[f32; 2]>,
        /// Colour.
        paint: Paint,
        /// Line width in pixels.
        width: f32,
    },
    /// A filled polygon (non-zero winding).
    Fill {
        /// Vertices.
        points: Vec<[f32; 2]>,
        /// Colour.
        paint: Paint,
    },
    /// A circle, filled or stroked.
    Circle {
        /// Centre.
        centre: [f32; 2],
        /// Radius in pixels.
        radius: f32,
        /// Colour.
        paint: Paint,
        /// Filled, or stroked with this width.
        fill: bool,
        /// Stroke width in pixels.
        width: f32,
    },
    /// A line of text.
    Text {
        /// The anchor point.
        at: [f32; 2],
        /// Em size in pixels.
        em: f32,
        /// Colour.
        paint: Paint,
        /// The text.
        text: String,
        /// Horizontal anchor.
        anchor: Anchor,
        /// Vertical anchor.
        baseline: Baseline,
        /// Clockwise rotation in quarter turns (0–3), as plotters' `FontTransform`.
        quarter_turns: u8,
    },
}

/// A recorded figure.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Drawing {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The shapes in drawing order.
    pub shapes: Vec<Shape>,
}

/// Horizontal advance and vertical extent of text, in ems of the report's font.
pub trait TextMetrics {
    /// Sum of the advances of `text`, in ems.
    fn advance_em(&self, text: &str) -> f32;
    /// Ascender and descender (negative), in ems.
    fn extent_em(&self) -> (f32, f32);
}

/// The em size of a plotters font size: plotters' fonts treat the size as 1.24 em (its
/// `ab_glyph`, `ttf` and SVG back ends all divide by 1.24), and so does this backend.
pub fn em_of(size: f64) -> f32 {
    (size / 1.24) as f32
}

/// A plotters backend recording into a [`Drawing`].
pub struct VectorBackend<'a, M: TextMetrics> {
    drawing: &'a mut Drawing,
    metrics: &'a M,
}

impl<'a, M: TextMetrics> VectorBackend<'a, M> {
    /// A backend of `width × height` pixels recording into `drawing` (its shapes are replaced).
    pub fn new(drawing: &'a mut Drawing, (width, height): (u32, u32), metrics: &'a M) -> Self {
        drawing.width = width;
        drawing.height = height;
        drawing.shapes.clear();
        Self { drawing, metrics }
    }
}

fn pt(c: BackendCoord) -> [f32; 2] {
    [c.0 as f32, c.1 as f32]
}

type Res = Result<(), DrawingErrorKind<Infallible>>;

impl<M: TextMetrics> DrawingBackend for VectorBackend<'_, M> {
    type ErrorType = Infallible;

    fn get_size(&self) -> (u32, u32) {
        (self.drawing.width, self.drawing.height)
    }

    fn ensure_prepared(&mut self) -> Res {
        Ok(())
    }

    fn present(&mut self) -> Res {
        Ok(())
    }

    fn draw_pixel(&mut self, point: BackendCoord, color: BackendColor) -> Res {
        if color.alpha > 0.0 {
            let [x, y] = pt(point);
            self.drawing.shapes.push(Shape::Fill {
                points: vec![[x, y], [x + 1.0, y], [x + 1.0, y + 1.0], [x, y + 1.0]],
                paint: color.into(),
            });
        }
        Ok(())
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Res {
        self.draw_path([from, to], style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Res {
        let paint: Paint = style.color().into();
        if paint.alpha == 0.0 {
            return Ok(());
        }
        let [x0, y0] = pt(upper_left);
        let [x1, y1] = pt(bottom_right);
        if fill {
            // Plotters' rectangles include their last pixel row and column.
            let (x1, y1) = (x1 + 1.0, y1 + 1.0);
            self.drawing.shapes.push(Shape::Fill {
                points: vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]],
                paint,
            });
        } else {
            self.drawing.shapes.push(Shape::Stroke {
                points: vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]],
                paint,
                width: style.stroke_width().max(1) as f32,
            });
        }
        Ok(())
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Res {
        let paint: Paint = style.color().into();
        let points: Vec<[f32; 2]> = path.into_iter().map(pt).collect();
        if paint.alpha == 0.0 || points.len() < 2 {
            return Ok(());
        }
        self.drawing.shapes.push(Shape::Stroke {
            points,
            paint,
            width: style.stroke_width().max(1) as f32,
        });
        Ok(())
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Res {
        let paint: Paint = style.color().into();
        if paint.alpha > 0.0 {
            self.drawing.shapes.push(Shape::Circle {
                centre: pt(center),
                radius: radius as f32,
                paint,
                fill,
                width: style.stroke_width().max(1) as f32,
            });
        }
        Ok(())
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Res {
        let paint: Paint = style.color().into();
        let points: Vec<[f32; 2]> = vert.into_iter().map(pt).collect();
        if paint.alpha > 0.0 && points.len() >= 3 {
            self.drawing.shapes.push(Shape::Fill { points, paint });
        }
        Ok(())
    }

    fn draw_text<T: BackendTextStyle>(&mut self, text: &str, style: &T, pos: BackendCoord) -> Res {
        let paint: Paint = style.color().into();
        if paint.alpha == 0.0 || text.is_empty() {
            return Ok(());
        }
        let a = style.anchor();
        self.drawing.shapes.push(Shape::Text {
            at: pt(pos),
            em: em_of(style.size()),
            paint,
            text: text.to_string(),
            anchor: match a.h_pos {
                HPos::Left => Anchor::Start,
                HPos::Center => Anchor::Middle,
                HPos::Right => Anchor::End,
            },
            baseline: match a.v_pos {
                VPos::Top => Baseline::Top,
                VPos::Center => Baseline::Middle,
                VPos::Bottom => Baseline::Bottom,
            },
            quarter_turns: match style.transform() {
                FontTransform::None => 0,
                FontTransform::Rotate90 => 1,
                FontTransform::Rotate180 => 2,
                FontTransform::Rotate270 => 3,
            },
        });
        Ok(())
    }

    fn estimate_text_size<T: BackendTextStyle>(
        &self,
        text: &str,
        style: &T,
    ) -> Result<(u32, u32), DrawingErrorKind<Infallible>> {
        let em = em_of(style.size());
        let (asc, desc) = self.metrics.extent_em();
        Ok((
            (self.metrics.advance_em(text) * em).ceil() as u32,
            ((asc - desc) * em).ceil() as u32,
        ))
    }
}

impl Shape {
    /// The offset from a text's anchor point to the start of its baseline, in the text's own
    /// frame (pixels along the text and down from it), for a text `width` pixels wide.
    pub fn text_origin(
        anchor: Anchor,
        baseline: Baseline,
        width: f32,
        em: f32,
        (asc, desc): (f32, f32),
    ) -> [f32; 2] {
        let dx = match anchor {
            Anchor::Start => 0.0,
            Anchor::Middle => -width / 2.0,
            Anchor::End => -width,
        };
        let dy = match baseline {
            Baseline::Top => asc * em,
            Baseline::Middle => (asc + desc) / 2.0 * em,
            Baseline::Bottom => desc * em,
        };
        [dx, dy]
    }
}
