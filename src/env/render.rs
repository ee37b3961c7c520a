//! Pictures of scenes: walls, free cells, unsafe sets, and optionally dataset states, paths and
//! markers. Pure Rust (plotters) with an embedded font, so no system font is needed.
//!
//! The picture follows the layout string: columns (qpos y) run left to right and rows (qpos x)
//! top to bottom.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use super::EnvError;
use super::scene::{Scene, UnsafeSet};

/// DejaVu Sans (Bitstream Vera licence, `assets/fonts/DejaVu-LICENSE.txt`).
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Makes the embedded font available to plotters as `sans-serif`.
pub fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is a valid TrueType file; failure here would be a build defect.
        let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// What to draw on top of the scene.
#[derive(Debug, Clone)]
pub struct RenderOptions {
    /// Image width in pixels; the height follows the maze's aspect ratio.
    pub width: u32,
    /// Title above the maze (defaults to the scene's name and description).
    pub title: Option<String>,
    /// Scattered states (e.g. a dataset sample), drawn as small dots.
    pub points: Vec<[f64; 2]>,
    /// Named polylines (trajectories, plans), drawn in distinct colours with a legend.
    pub paths: Vec<(String, Vec<[f64; 2]>)>,
    /// Named single points (start, goal, route nodes), drawn as labelled markers.
    pub markers: Vec<(String, [f64; 2])>,
    /// A graph drawn under everything else (e.g. the latent graph's node prototypes and edges).
    pub graph: Option<GraphOverlay>,
}

/// A graph in qpos coordinates: kept nodes as grey dots, removed nodes as red dots, edges as thin
/// grey lines.
#[derive(Debug, Clone, Default)]
pub struct GraphOverlay {
    /// Node positions, each with whether it is kept (e.g. not pruned as unsafe).
    pub nodes: Vec<([f64; 2], bool)>,
    /// Edges as pairs of end positions.
    pub edges: Vec<[[f64; 2]; 2]>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            width: 960,
            title: None,
            points: Vec::new(),
            paths: Vec::new(),
            markers: Vec::new(),
            graph: None,
        }
    }
}

/// Colours of successive paths.
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
];

/// Renders `scene` with `options` to `out` (PNG or SVG by extension), written atomically.
///
/// # Errors
/// [`EnvError::Render`] for an unknown extension or a drawing failure; [`EnvError::Io`] when the
/// file cannot be written.
pub fn render_scene(scene: &Scene, options: &RenderOptions, out: &Path) -> Result<(), EnvError> {
    register_fonts();
    let layout = scene.layout();
    let width = options.width.max(200);
    let height = ((width as f64) * layout.rows() as f64 / layout.cols() as f64) as u32 + 80;
    write_picture(
        out,
        (width, height),
        |area| draw(area, scene, options),
        |area| draw(area, scene, options),
    )
    .map_err(|e| match e {
        PictureError::Io { path, source } => EnvError::Io { path, source },
        PictureError::Render(message) => EnvError::Render(message),
    })
}

/// Why a picture could not be written.
#[derive(Debug)]
pub enum PictureError {
    /// The folder could not be made or the file could not be moved into place.
    Io {
        /// The path.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// An unknown extension or a drawing failure.
    Render(String),
}

/// Draws a `size` picture into `out`, PNG or SVG by its extension, atomically: `png` or `svg`
/// draws on the backend's area, into a temporary beside `out` that is renamed into place only
/// when drawing succeeded (and removed otherwise).
///
/// # Errors
/// [`PictureError::Render`] for another extension or a drawing failure, [`PictureError::Io`]
/// when the folder or the file cannot be written.
pub fn write_picture(
    out: &Path,
    size: (u32, u32),
    png: impl FnOnce(DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String>,
    svg: impl FnOnce(DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), String>,
) -> Result<(), PictureError> {
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or_default()
        .to_ascii_lowercase();
    // The temporary keeps the real extension: the PNG encoder picks its format from it.
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = out.with_file_name(format!(".{stem}.partial.{ext}"));
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| PictureError::Io {
            path: dir.display().to_string(),
            source: e,
        })?;
    }
    let result = match ext.as_str() {
        "png" => png(BitMapBackend::new(&tmp, size).into_drawing_area()),
        "svg" => svg(SVGBackend::new(&tmp, size).into_drawing_area()),
        other => Err(format!(
            "cannot write {other:?} images; use a .png or .svg output path"
        )),
    };
    match result {
        Ok(()) => std::fs::rename(&tmp, out).map_err(|e| PictureError::Io {
            path: out.display().to_string(),
            source: e,
        }),
        Err(message) => {
            let _ = std::fs::remove_file(&tmp);
            Err(PictureError::Render(message))
        }
    }
}

/// Text sizes and margins of a maze chart.
#[derive(Debug, Clone, Copy)]
pub struct MazeStyle {
    /// Caption font size.
    pub caption: u32,
    /// Axis label font size.
    pub labels: u32,
    /// Margin around the chart.
    pub margin: u32,
    /// Height of the x-label area.
    pub x_area: u32,
    /// Width of the y-label area.
    pub y_area: u32,
}

/// The chart every picture of a scene starts from: axes in `(qpos y, −qpos x)` coordinates (the
/// layout string's orientation), the walls and the unsafe sets drawn.
///
/// # Errors
/// The message of a plotters failure.
pub fn maze_chart<'a, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    scene: &Scene,
    title: &str,
    style: &MazeStyle,
) -> Result<ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let layout = scene.layout();
    let (lo, hi) = layout.extent();
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", style.caption))
        .margin(style.margin)
        .x_label_area_size(style.x_area)
        .y_label_area_size(style.y_area)
        .build_cartesian_2d(lo[1]..hi[1], -hi[0]..-lo[0])
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("qpos y")
        .y_desc("qpos x")
        .y_label_formatter(&|v| format!("{:.0}", -v + 0.0))
        .label_style(("sans-serif", style.labels))
        .draw()
        .map_err(err)?;
    chart
        .draw_series(layout.walls().iter().map(|w| {
            let (x, y) = (w.centre[0], w.centre[1]);
            Rectangle::new(
                [(y - 0.5, -(x - 0.5)), (y + 0.5, -(x + 0.5))],
                RGBColor(90, 90, 100).filled(),
            )
        }))
        .map_err(err)?;
    for set in &scene.unsafe_sets {
        chart
            .draw_series(std::iter::once(Polygon::new(
                outline(set),
                RGBColor(220, 40, 40).mix(0.45).filled(),
            )))
            .map_err(err)?;
    }
    Ok(chart)
}

/// Boundary of an unsafe set as a closed polygon in `(y, −x)` plot coordinates.
fn outline(set: &UnsafeSet) -> Vec<(f64, f64)> {
    set.boundary(256)
        .into_iter()
        .map(|p| (p[1], -p[0]))
        .collect()
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    scene: &Scene,
    options: &RenderOptions,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let title = options
        .title
        .clone()
        .unwrap_or_else(|| format!("{}: {}", scene.name, scene.description));
    let mut chart = maze_chart(
        &root,
        scene,
        &title,
        &MazeStyle {
            caption: 18,
            labels: 13,
            margin: 10,
            x_area: 30,
            y_area: 40,
        },
    )?;
    if let Some(g) = &options.graph {
        let edge = RGBColor(110, 110, 110).mix(0.25);
        chart
            .draw_series(g.edges.iter().map(|[a, b]| {
                PathElement::new(vec![(a[1], -a[0]), (b[1], -b[0])], edge.stroke_width(1))
            }))
            .map_err(err)?;
        chart
            .draw_series(g.nodes.iter().map(|(p, kept)| {
                let c = if *kept {
                    RGBColor(90, 90, 90)
                } else {
                    RGBColor(214, 39, 40)
                };
                Circle::new((p[1], -p[0]), 3, c.mix(0.8).filled())
            }))
            .map_err(err)?;
    }
    if !options.points.is_empty() {
        chart
            .draw_series(
                options.points.iter().map(|p| {
                    Circle::new((p[1], -p[0]), 1, RGBColor(30, 30, 200).mix(0.25).filled())
                }),
            )
            .map_err(err)?;
    }
    for (i, (name, path)) in options.paths.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                path.iter().map(|p| (p[1], -p[0])),
                colour.stroke_width(2),
            ))
            .map_err(err)?
            .label(name.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
            });
    }
    for (name, p) in &options.markers {
        let pos = (p[1], -p[0]);
        chart
            .draw_series(std::iter::once(
                EmptyElement::at(pos)
                    + Circle::new((0, 0), 5, BLACK.filled())
                    + Text::new(name.clone(), (7, -14), ("sans-serif", 14)),
            ))
            .map_err(err)?;
    }
    if !options.paths.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
