//! The report's figures, drawn with plotters and the embedded font: each is written as a PNG
//! (and an SVG) and returned as pixels for the PDF.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::ReportError;
use super::results::{LemmaSection, SceneRoutes, Theorem1Section, Theorem2Section};
use super::vector::{Drawing, VectorBackend};
use crate::env::Scene;

/// A figure that can be drawn on any plotters backend.
pub trait Figure {
    /// Pixel size.
    fn size(&self) -> (u32, u32);
    /// Draws the figure.
    ///
    /// # Errors
    /// A message when plotters fails.
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String>;
}

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Draws `figure` to `dir/NAME.png` and `dir/NAME.svg` and returns it as vector shapes for the
/// PDF (text measured with the report font's metrics).
///
/// # Errors
/// [`ReportError::Render`] when drawing or encoding fails, [`ReportError::Io`] when writing.
pub fn render<F: Figure>(figure: &F, dir: &Path, name: &str) -> Result<Drawing, ReportError> {
    crate::env::render::register_fonts();
    let (w, h) = figure.size();
    let mut pixels = vec![0u8; (3 * w * h) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        figure.draw(root).map_err(ReportError::Render)?;
    }
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        figure.draw(root).map_err(ReportError::Render)?;
    }
    let metrics = super::pdf::Metrics::new()?;
    let mut drawing = Drawing::default();
    {
        let root = VectorBackend::new(&mut drawing, (w, h), &metrics).into_drawing_area();
        figure.draw(root).map_err(ReportError::Render)?;
    }
    let png = encode_png(&pixels, w, h)?;
    write(&dir.join(format!("{name}.png")), &png)?;
    write(&dir.join(format!("{name}.svg")), svg.as_bytes())?;
    Ok(drawing)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    crate::io::write_atomic(path, bytes).map_err(|e| ReportError::Io {
        path: path.display().to_string(),
        source: e,
    })
}

fn encode_png(pixels: &[u8], w: u32, h: u32) -> Result<Vec<u8>, ReportError> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder
        .write_header()
        .map_err(|e| ReportError::Render(e.to_string()))?;
    writer
        .write_image_data(pixels)
        .map_err(|e| ReportError::Render(e.to_string()))?;
    writer
        .finish()
        .map_err(|e| ReportError::Render(e.to_string()))?;
    Ok(out)
}

const BLUE: RGBColor = RGBColor(31, 119, 180);
const ORANGE: RGBColor = RGBColor(230, 110, 10);
const GREEN: RGBColor = RGBColor(30, 150, 50);
const GREY: RGBColor = RGBColor(120, 120, 120);
const SHADE: RGBColor = RGBColor(255, 200, 200);

/// A vertical interval bar from `lo` to `hi` at `x`.
fn bar<X: Clone, Y>(x: X, lo: Y, hi: Y) -> PathElement<(X, Y)> {
    PathElement::new(vec![(x.clone(), lo), (x, hi)], BLACK.stroke_width(3))
}

fn font(size: u32) -> (&'static str, u32) {
    ("sans-serif", size)
}

/// `Q(b)` against the Lemma's bound, with Monte-Carlo estimates and their intervals.
pub struct LemmaFigure<'a>(pub &'a LemmaSection);

impl Figure for LemmaFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 820)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        let l = self.0;
        root.fill(&WHITE).map_err(err)?;
        let (lo, hi) = (1e-9f64, 3.0f64);
        let b_max = l.grid.iter().map(|p| p.b).fold(0.0, f64::max);
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Lemma: Q(b) = P(sup|B°| > b) and the bound 2exp(−2b²)",
                font(30),
            )
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(100)
            .build_cartesian_2d(0.0..b_max, (lo..hi).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("b = β / (σ√Δt)")
            .y_desc("probability")
            .label_style(font(22))
            .y_label_formatter(&|v| power_of_ten(*v))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        let threshold = (std::f64::consts::LN_2 / 2.0).sqrt();
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, lo), (threshold, hi)],
                SHADE.mix(0.5).filled(),
            )))
            .map_err(err)?
            .label("bound vacuous (≥ 1): b < 0.5887")
            .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], SHADE.filled()));
        let clip = |v: f64| v.clamp(lo, hi);
        chart
            .draw_series(LineSeries::new(
                l.grid.iter().map(|p| (p.b, clip(p.upper))),
                ORANGE.stroke_width(3),
            ))
            .map_err(err)?
            .label("Lemma bound 2exp(−2b²)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], ORANGE.stroke_width(3)));
        chart
            .draw_series(LineSeries::new(
                l.grid.iter().map(|p| (p.b, clip(p.q))),
                BLUE.stroke_width(3),
            ))
            .map_err(err)?
            .label("exact Q(b)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(3)));
        chart
            .draw_series(DashedLineSeries::new(
                l.grid
                    .iter()
                    .filter(|p| p.lower > lo)
                    .map(|p| (p.b, clip(p.lower))),
                8,
                6,
                GREY.stroke_width(2),
            ))
            .map_err(err)?
            .label("lower bracket 2(exp(−2b²) − exp(−8b²))")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREY.stroke_width(2)));
        chart
            .draw_series(
                l.monte_carlo
                    .iter()
                    .map(|m| bar(m.x, clip(m.ci_low), clip(m.ci_high))),
            )
            .map_err(err)?
            .label(format!(
                "Monte Carlo, exact sampler, Clopper–Pearson α = {:.0e}",
                l.alpha
            ))
            .legend(|(x, y)| Circle::new((x + 10, y), 5, BLACK.filled()));
        chart
            .draw_series(l.monte_carlo.iter().map(|m| {
                let p = m.hits as f64 / m.trials as f64;
                Circle::new((m.x, clip(p)), 5, BLACK.filled())
            }))
            .map_err(err)?;
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        root.present().map_err(err)
    }
}

/// A tick label for a logarithmic axis: `10⁻³`, or `2·10⁻³` between powers.
pub fn power_of_ten(v: f64) -> String {
    if !(v.is_finite() && v > 0.0) {
        return format!("{v}");
    }
    let e = v.log10().floor();
    let mut m = v / 10f64.powf(e);
    let mut e = e as i32;
    if (m - 10.0).abs() < 1e-6 {
        m = 1.0;
        e += 1;
    }
    let sup = super::markup::superscript(e);
    if (m - 1.0).abs() < 1e-6 {
        format!("10{sup}")
    } else {
        format!("{}·10{sup}", (m * 10.0).round() / 10.0)
    }
}

/// Height in pixels of the strip under a maze map that holds its legend, so the legend covers
/// no part of the maze.
const LEGEND_STRIP: u32 = 230;

/// What a legend entry shows beside its text.
#[derive(Clone, Copy)]
enum Swatch {
    /// A line of this colour and width.
    Line(RGBColor, u32),
    /// A filled dot.
    Dot(RGBColor),
    /// A cross.
    Cross(RGBColor),
}

/// A legend drawn in its own area (the strip under a maze map), so it covers no data: entries in
/// two columns inside a frame.
fn legend_strip<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    items: &[(String, Swatch)],
) -> Result<(), String> {
    let (w, h) = area.dim_in_pixel();
    let (left, top, row) = (100i32, 12i32, 44i32);
    let rows = items.len().div_ceil(2) as i32;
    let column = (w as i32 - 2 * left) / 2;
    area.draw(&Rectangle::new(
        [
            (left - 14, top),
            (
                w as i32 - left + 14,
                (top + rows * row + 8).min(h as i32 - 1),
            ),
        ],
        BLACK.stroke_width(1),
    ))
    .map_err(err)?;
    for (i, (label, swatch)) in items.iter().enumerate() {
        let x = left + (i as i32 % 2) * column;
        let y = top + 8 + (i as i32 / 2) * row + row / 2;
        match *swatch {
            Swatch::Line(c, width) => area
                .draw(&PathElement::new(
                    vec![(x, y), (x + 36, y)],
                    c.stroke_width(width),
                ))
                .map_err(err)?,
            Swatch::Dot(c) => area
                .draw(&Circle::new((x + 18, y), 6, c.filled()))
                .map_err(err)?,
            Swatch::Cross(c) => area
                .draw(&Cross::new((x + 18, y), 7, c.stroke_width(3)))
                .map_err(err)?,
        }
        area.draw(&Text::new(
            label.clone(),
            (x + 48, y),
            TextStyle::from(font(22).into_font()).pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Left,
                plotters::style::text_anchor::VPos::Center,
            )),
        ))
        .map_err(err)?;
    }
    Ok(())
}

fn legend<'a, DB: DrawingBackend + 'a, X: Ranged, Y: Ranged>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    position: SeriesLabelPosition,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(font(20))
        .draw()
        .map_err(err)
}

/// Theorem 2: the bound, the exact model probability and Monte Carlo against `M`, one panel
/// per `c`, with the vacuous interval shaded and `M*`, `M₊` marked.
pub struct Theorem2Figure<'a>(pub &'a Theorem2Section);

impl Figure for Theorem2Figure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 560 * self.0.curves.len().max(1) as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(err)?;
        let panels = root.split_evenly((self.0.curves.len().max(1), 1));
        let (lo, hi) = (1e-6f64, 30.0f64);
        for (curve, area) in self.0.curves.iter().zip(panels) {
            // Show M up to where the bound falls below the plot's floor, so each panel is legible.
            let last = curve.points.iter().map(|p| p.0).max().unwrap_or(1) as f64;
            let m_max = curve
                .points
                .iter()
                .find(|p| p.0 as f64 > curve.m_star && p.3 < lo)
                .map_or(last, |p| (p.0 as f64 * 1.15).min(last));
            let mut chart = ChartBuilder::on(&area)
                .caption(format!("Theorem 2, c = 2δ²/(σ²H) = {}", curve.c), font(28))
                .margin(15)
                .margin_right(45)
                .x_label_area_size(55)
                .y_label_area_size(100)
                .build_cartesian_2d(1.0..m_max, (lo..hi).log_scale())
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("number of segments M")
                .y_desc("violation probability")
                .label_style(font(20))
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| power_of_ten(*v))
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .map_err(err)?;
            let clip = |v: f64| v.clamp(lo, hi);
            if let (Some(a), Some(b)) = (curve.m_minus, curve.m_plus) {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(a.max(1.0), lo), (b.min(m_max), hi)],
                        SHADE.mix(0.5).filled(),
                    )))
                    .map_err(err)?
                    .label(format!("vacuous: 2M exp(−cM) ≥ 1 on [{a:.2}, {b:.1}]"))
                    .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], SHADE.filled()));
            }
            let c = curve.c;
            chart
                .draw_series(LineSeries::new(
                    curve
                        .points
                        .iter()
                        .map(|p| (p.0 as f64, clip(2.0 * p.0 as f64 * (-c * p.0 as f64).exp()))),
                    ORANGE.stroke_width(3),
                ))
                .map_err(err)?
                .label("paper's bound 2M exp(−cM), unclipped")
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], ORANGE.stroke_width(3))
                });
            chart
                .draw_series(LineSeries::new(
                    curve.points.iter().map(|p| (p.0 as f64, clip(p.1))),
                    BLUE.stroke_width(3),
                ))
                .map_err(err)?
                .label("exact model probability 1 - (1 - Q(a√M))^M")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(3)));
            let marks = [
                (curve.m_star, "M* = 1/c", hi / 4.0),
                (curve.m_plus.unwrap_or(0.0), "M+", hi / 60.0),
            ];
            for (m, label, y) in marks {
                if m >= 1.0 && m <= m_max {
                    chart
                        .draw_series(std::iter::once(PathElement::new(
                            vec![(m, lo), (m, hi)],
                            GREEN.stroke_width(2),
                        )))
                        .map_err(err)?;
                    chart
                        .draw_series(std::iter::once(Text::new(
                            format!("{label} = {m:.1}"),
                            (m, y),
                            font(20),
                        )))
                        .map_err(err)?;
                }
            }
            chart
                .draw_series(
                    curve
                        .monte_carlo
                        .iter()
                        .map(|m| bar(m.x, clip(m.ci_low), clip(m.ci_high))),
                )
                .map_err(err)?
                .label("Monte Carlo (exact segment draws) with interval")
                .legend(|(x, y)| Circle::new((x + 10, y), 5, BLACK.filled()));
            chart
                .draw_series(curve.monte_carlo.iter().map(|m| {
                    Circle::new(
                        (m.x, clip(m.hits as f64 / m.trials as f64)),
                        5,
                        BLACK.filled(),
                    )
                }))
                .map_err(err)?;
            legend(&mut chart, SeriesLabelPosition::LowerLeft)?;
        }
        root.present().map_err(err)
    }
}

/// Theorem 1 on the sphere: exact and Monte-Carlo `(E r' − r)/η` against the first-order
/// prediction, and the remainder's rate.
pub struct Theorem1Figure<'a>(pub &'a Theorem1Section);

impl Figure for Theorem1Figure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 640)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(err)?;
        let s = &self.0.sphere;
        let (left, right) = root.split_horizontally(700);
        let eta_lo = s.exact.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
        let eta_hi = s.exact.iter().map(|p| p.0).fold(0.0, f64::max);
        let values = s
            .exact
            .iter()
            .map(|p| p.1)
            .chain(
                s.monte_carlo
                    .iter()
                    .flat_map(|m| [m.1 - 5.0 * m.2, m.1 + 5.0 * m.2]),
            )
            .chain(std::iter::once(s.first_order));
        let (mut y0, mut y1) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        let pad = 0.1 * (y1 - y0).max(1e-3);
        y0 -= pad;
        y1 += pad;
        let x_range = (eta_lo / 2.0..eta_hi * 2.0).log_scale();
        let mut chart = ChartBuilder::on(&left)
            .caption("(E[r'] - r)/η against η", font(26))
            .margin(15)
            .x_label_area_size(55)
            .y_label_area_size(90)
            .build_cartesian_2d(x_range.clone(), y0..y1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("step size η")
            .y_desc("increment per unit η")
            .label_style(font(20))
            .x_label_formatter(&|v| power_of_ten(*v))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(
                [(eta_lo / 2.0, s.first_order), (eta_hi * 2.0, s.first_order)],
                ORANGE.stroke_width(3),
            ))
            .map_err(err)?
            .label("first order d nᵀg + Tr∇²r / 2")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], ORANGE.stroke_width(3)));
        chart
            .draw_series(LineSeries::new(
                s.exact.iter().copied(),
                BLUE.stroke_width(3),
            ))
            .map_err(err)?
            .label("exact")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(3)));
        chart
            .draw_series(s.exact.iter().map(|p| Circle::new(*p, 5, BLUE.filled())))
            .map_err(err)?;
        chart
            .draw_series(
                s.monte_carlo
                    .iter()
                    .map(|m| bar(m.0, m.1 - 4.75 * m.2, m.1 + 4.75 * m.2)),
            )
            .map_err(err)?
            .label("Monte Carlo ± 4.75 s.e.")
            .legend(|(x, y)| Circle::new((x + 10, y), 5, BLACK.filled()));
        chart
            .draw_series(
                s.monte_carlo
                    .iter()
                    .map(|m| Circle::new((m.0, m.1), 5, BLACK.filled())),
            )
            .map_err(err)?;
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        let rem: Vec<(f64, f64)> = s
            .exact
            .iter()
            .map(|p| (p.0, (p.1 - s.first_order).abs().max(1e-300)))
            .collect();
        let r_lo = rem.iter().map(|p| p.1).fold(f64::INFINITY, f64::min) / 3.0;
        let r_hi = rem.iter().map(|p| p.1).fold(0.0, f64::max) * 3.0;
        let mut chart = ChartBuilder::on(&right)
            .caption("remainder |exact - first order|", font(26))
            .margin(15)
            .x_label_area_size(55)
            .y_label_area_size(90)
            .build_cartesian_2d(x_range, (r_lo..r_hi).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("step size η")
            .label_style(font(20))
            .x_label_formatter(&|v| power_of_ten(*v))
            .y_label_formatter(&|v| power_of_ten(*v))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(rem.iter().copied(), BLUE.stroke_width(3)))
            .map_err(err)?
            .label("exact remainder")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(3)));
        chart
            .draw_series(rem.iter().map(|p| Circle::new(*p, 5, BLUE.filled())))
            .map_err(err)?;
        if let Some(&(e0, r0)) = rem.iter().max_by(|a, b| a.0.total_cmp(&b.0)) {
            chart
                .draw_series(DashedLineSeries::new(
                    rem.iter().map(|p| (p.0, r0 * p.0 / e0)),
                    8,
                    6,
                    GREY.stroke_width(2),
                ))
                .map_err(err)?
                .label("slope 1 reference")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREY.stroke_width(2)));
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        root.present().map_err(err)
    }
}

/// The paper's Figure 1 analogue: the maze, the unsafe set, the graph's nodes (kept and pruned),
/// kept edges and one certified route.
pub struct RouteMap<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// Its routes section.
    pub routes: &'a SceneRoutes,
}

/// The report's maze chart: the environment's, with the report's text sizes.
fn maze_chart<'a, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    scene: &Scene,
    title: &str,
) -> Result<
    ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    String,
> {
    crate::env::render::maze_chart(
        root,
        scene,
        title,
        &crate::env::render::MazeStyle {
            caption: 28,
            labels: 20,
            margin: 15,
            x_area: 50,
            y_area: 60,
        },
    )
}

/// The paper's Figure 1 comparison: every method's plan for one episode.
pub struct PlansMap<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// The plans.
    pub example: &'a super::results::ExamplePlans,
}

impl Figure for PlansMap<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 1150 + LEGEND_STRIP)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(err)?;
        let title = format!(
            "Scene {}, episode {}: every method's plan",
            self.scene.name, self.example.episode
        );
        let (map, strip) = root.split_vertically(1150);
        let mut chart = maze_chart(&map, self.scene, &title)?;
        let colours = [
            RGBColor(0, 150, 0),
            RGBColor(30, 90, 220),
            RGBColor(230, 140, 0),
            RGBColor(150, 60, 200),
            RGBColor(200, 30, 110),
            RGBColor(0, 170, 170),
            RGBColor(120, 80, 30),
        ];
        let mut items = Vec::new();
        for (k, (method, path, spec, outcome)) in self.example.plans.iter().enumerate() {
            let c = colours[k % colours.len()];
            let width = if method == "g2sd" { 5 } else { 3 };
            chart
                .draw_series(LineSeries::new(
                    path.iter().map(|p| (p[1], -p[0])),
                    c.stroke_width(width),
                ))
                .map_err(err)?;
            items.push((
                format!("{method}: plan Safety-SPEC {spec:.2}, {outcome:?}"),
                Swatch::Line(c, 4),
            ));
        }
        let e = self.example;
        for (name, p) in [("start", e.start), ("goal", e.goal)] {
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at((p[1], -p[0]))
                        + Circle::new((0, 0), 9, BLACK.filled())
                        + Text::new(name, (12, -24), font(24)),
                ))
                .map_err(err)?;
        }
        legend_strip(&strip, &items)?;
        root.present().map_err(err)
    }
}

impl Figure for RouteMap<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 1150 + LEGEND_STRIP)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(err)?;
        let title = format!(
            "Scene {}: pruned latent graph and a certified route",
            self.scene.name
        );
        let (map, strip) = root.split_vertically(1150);
        let mut chart = maze_chart(&map, self.scene, &title)?;
        let f = &self.routes.figure;
        chart
            .draw_series(f.edges.iter().map(|e| {
                PathElement::new(
                    vec![(e[0][1], -e[0][0]), (e[1][1], -e[1][0])],
                    RGBColor(150, 170, 210).stroke_width(1),
                )
            }))
            .map_err(err)?;
        let mut items = vec![
            (
                "kept edges".to_string(),
                Swatch::Line(RGBColor(150, 170, 210), 2),
            ),
            ("kept nodes (prototypes)".to_string(), Swatch::Dot(BLUE)),
            (
                "pruned nodes".to_string(),
                Swatch::Cross(RGBColor(200, 0, 0)),
            ),
        ];
        chart
            .draw_series(
                f.nodes
                    .iter()
                    .filter(|n| n.1)
                    .map(|n| Circle::new((n.0[1], -n.0[0]), 5, BLUE.filled())),
            )
            .map_err(err)?;
        chart
            .draw_series(
                f.nodes
                    .iter()
                    .filter(|n| !n.1)
                    .map(|n| Cross::new((n.0[1], -n.0[0]), 7, RGBColor(200, 0, 0).stroke_width(3))),
            )
            .map_err(err)?;
        if !f.route.is_empty() {
            chart
                .draw_series(LineSeries::new(
                    f.route.iter().map(|p| (p[1], -p[0])),
                    GREEN.stroke_width(5),
                ))
                .map_err(err)?;
            items.push((
                "certified route (start, node prototypes, goal)".to_string(),
                Swatch::Line(GREEN, 5),
            ));
            let ends = [("start", f.route[0]), ("goal", f.route[f.route.len() - 1])];
            for (name, p) in ends {
                chart
                    .draw_series(std::iter::once(
                        EmptyElement::at((p[1], -p[0]))
                            + Circle::new((0, 0), 9, BLACK.filled())
                            + Text::new(name, (12, -24), font(24)),
                    ))
                    .map_err(err)?;
            }
        }
        legend_strip(&strip, &items)?;
        root.present().map_err(err)
    }
}
