//! Side views (world x–z plane) of Hopper and Walker2d as stick figures: each capsule of the model
//! drawn from its axis end points (`geom_xpos`, `geom_xmat`), each body origin (`xpos`) as a dot,
//! with the ground and, for a roof scene, the roof h_r. Several poses of a trajectory are drawn
//! on one chart, older ones paler. Pure Rust (plotters) with the project's embedded font.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::LocomotionError;
use super::env::LocomotionEnv;
use super::task::Task;
use crate::env::render::{PictureError, register_fonts, write_picture};

/// One pose to draw: capsule axes `(end, end, radius)` and body origins, in world coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    /// Capsules of the limbs and torso.
    pub limbs: Vec<([f64; 3], [f64; 3], f64)>,
    /// Body origins (`xpos`), the world body excluded.
    pub bodies: Vec<[f64; 3]>,
}

impl Pose {
    /// The pose of the environment's current state.
    pub fn of(env: &LocomotionEnv) -> Self {
        Self {
            limbs: env.limb_segments(),
            bodies: env.body_positions().into_iter().map(|(_, p)| p).collect(),
        }
    }
}

/// Which rows of a trajectory to draw: one row, or `frames` rows evenly spaced from the first
/// to the last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frames {
    /// The row of that index.
    Row(usize),
    /// This many rows (at least 1, at most the table's).
    Spaced(usize),
}

/// The qpos vectors of `frames` rows of a trajectory table of `task` (columns `qpos_0…` of a
/// plan or episode file, or `qpos0_0…` of a recorded trace).
///
/// # Errors
/// [`LocomotionError::Format`] for a table without the task's qpos columns, without rows, or a
/// row past the last one.
pub fn qpos_rows(
    table: &crate::env::trace::Table,
    task: Task,
    frames: Frames,
    path: &str,
) -> Result<Vec<Vec<f64>>, LocomotionError> {
    let format = |message: String| LocomotionError::Format {
        path: path.to_string(),
        message,
    };
    let prefix = if table.has("qpos_0") {
        "qpos_"
    } else {
        "qpos0_"
    };
    let names: Vec<String> = (0..task.nq()).map(|i| format!("{prefix}{i}")).collect();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    table.require(&refs).map_err(|e| {
        format(format!(
            "needs qpos_0..qpos_{} for {} ({e})",
            task.nq() - 1,
            task.id()
        ))
    })?;
    if table.is_empty() {
        return Err(format("no rows".into()));
    }
    let rows: Vec<usize> = match frames {
        Frames::Row(r) if r >= table.len() => {
            return Err(format(format!(
                "row {r} is past the last row {}",
                table.len() - 1
            )));
        }
        Frames::Row(r) => vec![r],
        Frames::Spaced(n) => {
            let n = n.clamp(1, table.len());
            (0..n)
                .map(|k| {
                    if n == 1 {
                        0
                    } else {
                        k * (table.len() - 1) / (n - 1)
                    }
                })
                .collect()
        }
    };
    Ok(rows
        .into_iter()
        .map(|r| refs.iter().map(|n| table.get(r, n)).collect())
        .collect())
}

/// Poses of a sequence of qpos vectors (forward kinematics only; velocities do not matter).
///
/// # Errors
/// [`LocomotionError::Shape`] or [`LocomotionError::NonFinite`] for a bad qpos.
pub fn poses_from_qpos(task: Task, qpos: &[Vec<f64>]) -> Result<Vec<Pose>, LocomotionError> {
    let mut env = LocomotionEnv::new(task)?;
    let zero = vec![0.0; task.nq()];
    qpos.iter()
        .map(|q| {
            env.set_state(q, &zero)?;
            Ok(Pose::of(&env))
        })
        .collect()
}

/// What to draw besides the poses.
#[derive(Debug, Clone)]
pub struct StickFigureOptions {
    /// Image width in pixels; the height follows the drawn extent (x and z to the same scale).
    pub width: u32,
    /// Title above the chart.
    pub title: String,
    /// Roof height to draw, if any.
    pub roof: Option<f64>,
    /// Poses of a plan, drawn over the others as thin blue lines (body origins joined limb by
    /// limb), older ones paler; empty for none.
    pub planned: Vec<Pose>,
}

/// Renders `poses` (oldest first) to `out`, PNG or SVG by extension, written atomically.
///
/// # Errors
/// [`LocomotionError::Render`] for no poses, an unknown extension or a drawing failure;
/// [`LocomotionError::Io`] when the file cannot be written.
pub fn render_stick_figures(
    poses: &[Pose],
    options: &StickFigureOptions,
    out: &Path,
) -> Result<(), LocomotionError> {
    if poses.is_empty() {
        return Err(LocomotionError::Render("no pose to draw".into()));
    }
    register_fonts();
    let all: Vec<Pose> = poses.iter().chain(&options.planned).cloned().collect();
    let extent = Extent::of(&all, options.roof);
    let width = options.width.max(300);
    let plot_w = f64::from(width - 70);
    let height = ((plot_w * extent.z_span() / extent.x_span()) as u32 + 90).clamp(220, 4 * width);
    write_picture(
        out,
        (width, height),
        |area| draw(area, poses, options, &extent),
        |area| draw(area, poses, options, &extent),
    )
    .map_err(|e| match e {
        PictureError::Io { path, source } => LocomotionError::Io { path, source },
        PictureError::Render(message) => LocomotionError::Render(message),
    })
}

/// The drawn range of world x and z.
struct Extent {
    x: (f64, f64),
    z: (f64, f64),
}

impl Extent {
    fn of(poses: &[Pose], roof: Option<f64>) -> Self {
        let points = poses
            .iter()
            .flat_map(|p| p.limbs.iter().flat_map(|(a, b, _)| [*a, *b]));
        let (mut x, mut z) = ((f64::INFINITY, f64::NEG_INFINITY), (0.0f64, 0.0f64));
        for p in points {
            x = (x.0.min(p[0]), x.1.max(p[0]));
            z = (z.0.min(p[2]), z.1.max(p[2]));
        }
        if let Some(r) = roof {
            z.1 = z.1.max(r);
        }
        Self {
            x: (x.0 - 0.4, x.1 + 0.4),
            z: (z.0 - 0.1, z.1 + 0.25),
        }
    }

    fn x_span(&self) -> f64 {
        self.x.1 - self.x.0
    }

    fn z_span(&self) -> f64 {
        self.z.1 - self.z.0
    }
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    poses: &[Pose],
    options: &StickFigureOptions,
    extent: &Extent,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let caption = if poses.len() > 1 {
        format!("{} ({} poses, paler = earlier)", options.title, poses.len())
    } else {
        options.title.clone()
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(extent.x.0..extent.x.1, extent.z.0..extent.z.1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("z (m)")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    let ground = RGBColor(90, 120, 90);
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(extent.x.0, extent.z.0), (extent.x.1, 0.0)],
            ground.mix(0.35).filled(),
        )))
        .map_err(err)?;
    // Vertical metres per pixel of the plotting area, for labels placed in pixels.
    let metres_per_px = extent.z_span() / f64::from(chart.plotting_area().dim_in_pixel().1.max(1));
    let above = Pos::new(HPos::Left, VPos::Bottom);
    if let Some(r) = options.roof {
        let red = RGBColor(210, 40, 40);
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(extent.x.0, r), (extent.x.1, r)],
                red.stroke_width(2),
            )))
            .map_err(err)?;
        // Bottom-anchored a few pixels above the line, so that no width or height of the
        // picture draws the line through the label.
        chart
            .draw_series(std::iter::once(Text::new(
                format!("roof h_r = {r}"),
                (extent.x.0 + 0.05, r + 3.0 * metres_per_px),
                ("sans-serif", 13).into_font().color(&red).pos(above),
            )))
            .map_err(err)?;
    }
    // Pixels per metre, to draw capsules at their true thickness.
    let scale = f64::from(chart.plotting_area().dim_in_pixel().0) / extent.x_span();
    let n = poses.len();
    for (i, pose) in poses.iter().enumerate() {
        let alpha = fade(i, n, 0.2);
        let limb = RGBColor(200, 130, 60).mix(alpha);
        for (a, b, radius) in &pose.limbs {
            // Half the capsule's true thickness, so that overlapping limbs stay apart.
            let w = ((radius * scale).round() as u32).max(2);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(a[0], a[2]), (b[0], b[2])],
                    limb.stroke_width(w),
                )))
                .map_err(err)?;
        }
        chart
            .draw_series(
                pose.bodies
                    .iter()
                    .map(|p| Circle::new((p[0], p[2]), 3, BLACK.mix(alpha).filled())),
            )
            .map_err(err)?;
    }
    let m = options.planned.len();
    for (i, pose) in options.planned.iter().enumerate() {
        let alpha = fade(i, m, 0.25);
        let plan = RGBColor(40, 80, 200).mix(alpha);
        for (a, b, _) in &pose.limbs {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(a[0], a[2]), (b[0], b[2])],
                    plan.stroke_width(2),
                )))
                .map_err(err)?;
        }
    }
    if m > 0 {
        chart
            .draw_series(std::iter::once(Text::new(
                format!("blue: {m} planned poses; orange: executed"),
                (extent.x.0 + 0.05, extent.z.0 + 3.0 * metres_per_px),
                ("sans-serif", 13)
                    .into_font()
                    .color(&RGBColor(40, 80, 200))
                    .pos(above),
            )))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Opacity of pose `i` of `n`, from `floor` for the oldest to 1 for the newest.
fn fade(i: usize, n: usize, floor: f64) -> f64 {
    if n == 1 {
        1.0
    } else {
        floor + (1.0 - floor) * i as f64 / (n - 1) as f64
    }
}
