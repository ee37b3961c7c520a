//! `g2sd env ...`: replay MuJoCo traces, check the D4RL planner and controller, run the PD
//! controller in a scene, and render scenes. Locomotion traces and scenes (Hopper, Walker2d) need
//! the `mujoco` feature; without it those commands fail with the steps that enable it.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use serde::Serialize;

use g2sd::env::render::{RenderOptions, render_scene};
use g2sd::env::trace::{self, RecordedJitter, Table};
use g2sd::env::{ContactModel, Physics, Scene, expert_rollout};

use super::args::{emit, parse_pair};

/// Environment commands.
#[derive(Debug, Subcommand)]
pub enum EnvCmd {
    /// Replay a recorded MuJoCo trace one step at a time from each recorded pre-step state.
    Replay(ReplayArgs),
    /// Compare the Q-iteration planner with recorded D4RL plans (start, target, cell path).
    CheckPlans(CheckPlansArgs),
    /// Run the PD controller on a recorded generator trace's observations and compare.
    CheckController(CheckControllerArgs),
    /// Drive the ball from a start to a goal with D4RL's planner and PD controller.
    Rollout(RolloutArgs),
    /// List the shipped scenes.
    Scenes(JsonFlag),
    /// Draw a scene: walls, free cells, unsafe sets, optionally dataset states or a trajectory.
    Render(RenderArgs),
}

/// `--json`.
#[derive(Debug, Args)]
pub struct JsonFlag {
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `env replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Trace CSV: Maze2D (columns t, qpos_*, qvel_*, act_*, next_*, n_wall_contacts) or
    /// locomotion (step, qpos0_*, qvel0_*, act_*, obs_*, reward, terminated, qpos_*, qvel_*).
    file: PathBuf,
    /// Contact parameters: mujoco2 (D4RL era, default), mujoco3.0 or mujoco3.5.
    #[arg(long, default_value = "mujoco2")]
    contact_model: String,
    /// Scene whose layout the trace was recorded in.
    #[arg(long, default_value = "paper")]
    scene: String,
    #[command(flatten)]
    json: JsonFlag,
}

/// Arguments of `env check-plans`.
#[derive(Debug, Args)]
pub struct CheckPlansArgs {
    /// CSV with start_r,start_c,target_r,target_c,n,path.
    file: PathBuf,
    /// Scene whose layout to plan in.
    #[arg(long, default_value = "paper")]
    scene: String,
    #[command(flatten)]
    json: JsonFlag,
}

/// Arguments of `env check-controller`.
#[derive(Debug, Args)]
pub struct CheckControllerArgs {
    /// Generator trace CSV with obs_*, goal_*, wp_*, wp_idx, done, pd_act_* columns.
    file: PathBuf,
    /// Plans JSON holding the jitter subtracted from each waypoint.
    #[arg(long)]
    plans: PathBuf,
    /// Scene whose layout to plan in.
    #[arg(long, default_value = "paper")]
    scene: String,
    #[command(flatten)]
    json: JsonFlag,
}

/// Arguments of `env rollout`.
#[derive(Debug, Args)]
pub struct RolloutArgs {
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Start position `x,y` (qpos), at rest.
    #[arg(long, value_parser = parse_pair)]
    start: [f64; 2],
    /// Goal position `x,y` (qpos).
    #[arg(long, value_parser = parse_pair)]
    goal: [f64; 2],
    /// Seed of the waypoint jitter.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the trajectory as CSV (t,x,y,vx,vy,ux,uy,contacts,margin).
    #[arg(long)]
    trajectory: Option<PathBuf>,
    #[command(flatten)]
    json: JsonFlag,
}

/// Arguments of `env render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Scene name or TOML file: a maze scene, or a locomotion scene (hopper-roof, walker2d-roof,
    /// hopper-roof-tight, walker2d-roof-tight; hopper or walker2d for no roof).
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Output image: .png or .svg.
    #[arg(long)]
    out: PathBuf,
    /// Overlay states from a dataset file (safetensors).
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// How many dataset states to draw (evenly spaced).
    #[arg(long, default_value_t = 20_000)]
    samples: usize,
    /// Overlay a trajectory CSV with x,y columns (e.g. from `env rollout --trajectory`); for a
    /// locomotion scene, a CSV with qpos_* (or qpos0_*) columns, such as a locomotion trace.
    #[arg(long)]
    trajectory: Option<PathBuf>,
    /// Locomotion: one state to draw, its qpos as comma-separated numbers.
    #[arg(long, conflicts_with = "trajectory")]
    qpos: Option<String>,
    /// Locomotion: draw only this row of the trajectory.
    #[arg(long, requires = "trajectory")]
    row: Option<usize>,
    /// Locomotion: how many evenly spaced poses of the trajectory to draw.
    #[arg(long, default_value_t = 8)]
    frames: usize,
    /// Image width in pixels (height follows the maze's aspect ratio).
    #[arg(long, default_value_t = 960)]
    width: u32,
}

fn contact_model(name: &str) -> anyhow::Result<ContactModel> {
    ContactModel::from_name(name).with_context(|| {
        format!("unknown contact model {name:?}; use mujoco2, mujoco3.0 or mujoco3.5")
    })
}

/// Runs an environment command.
pub fn run(cmd: EnvCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        EnvCmd::Replay(a) => {
            let table = Table::read(&a.file)?;
            if is_locomotion_trace(&table) {
                return locomotion::replay(&a, &table);
            }
            let scene = Scene::load(&a.scene)?;
            let physics = Physics::with_model(&scene.layout(), contact_model(&a.contact_model)?);
            let report = trace::replay(&table, &physics)?;
            emit(a.json.json, &report, || {
                format!(
                    "{} rows: max position error {:.3e}, max velocity error {:.3e}, {} contact rows, {} contact-count mismatches",
                    report.rows,
                    report.max_pos_err,
                    report.max_vel_err,
                    report.contact_rows,
                    report.contact_count_mismatches
                )
            })
        }
        EnvCmd::CheckPlans(a) => {
            let scene = Scene::load(&a.scene)?;
            let check = trace::check_plans(&a.file, &scene.layout())?;
            emit(a.json.json, &check, || {
                format!("{} pairs, {} mismatches", check.pairs, check.mismatches)
            })
        }
        EnvCmd::CheckController(a) => {
            let scene = Scene::load(&a.scene)?;
            let table = Table::read(&a.file)?;
            let mut jitter = RecordedJitter::read(&a.plans)?;
            let check = trace::check_controller(&table, &scene.layout(), &mut jitter)?;
            emit(a.json.json, &check, || format!("{check:?}"))
        }
        EnvCmd::Rollout(a) => rollout(a),
        EnvCmd::Scenes(a) => {
            let scenes = g2sd::env::scene::BUILTIN_SCENES
                .iter()
                .map(|(name, _)| Scene::load(name))
                .collect::<Result<Vec<_>, _>>()?;
            #[derive(Serialize)]
            struct Out {
                scenes: Vec<Scene>,
                /// The locomotion roof scenes (empty without the `mujoco` feature).
                roof_scenes: Vec<serde_json::Value>,
            }
            let roof_scenes = roof_scene_list()?;
            let mut lines: Vec<String> = scenes
                .iter()
                .map(|s| format!("{:18} {}", s.name, s.description))
                .collect();
            if roof_scenes.is_empty() {
                lines.push(format!(
                    "{:18} (locomotion roof scenes: build with --features mujoco)",
                    ""
                ));
            }
            lines.extend(roof_scenes.iter().map(|r| {
                format!(
                    "{:18} {}",
                    r["name"].as_str().unwrap_or_default(),
                    r["description"].as_str().unwrap_or_default()
                )
            }));
            let text = lines.join("\n");
            emit(
                a.json,
                &Out {
                    scenes,
                    roof_scenes,
                },
                || text,
            )
        }
        EnvCmd::Render(a) if is_locomotion_scene(&a.scene) => locomotion::render(&a),
        EnvCmd::Render(a) => {
            if a.qpos.is_some() || a.row.is_some() {
                bail!(
                    "--qpos and --row draw locomotion states; use them with a locomotion scene such as --scene hopper-roof"
                );
            }
            let scene = Scene::load(&a.scene)?;
            let mut options = RenderOptions {
                width: a.width,
                ..RenderOptions::default()
            };
            if let Some(path) = &a.dataset {
                let data = g2sd::dataset::Dataset::load(path)?;
                options.points = data.sample_positions(a.samples);
            }
            if let Some(path) = &a.trajectory {
                let table = Table::read(path)?;
                table.require(&["x", "y"])?;
                options.paths.push((
                    "trajectory".into(),
                    (0..table.len())
                        .map(|i| [table.get(i, "x"), table.get(i, "y")])
                        .collect(),
                ));
            }
            render_scene(&scene, &options, &a.out)?;
            eprintln!("wrote {}", a.out.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Whether a trace has the columns of a locomotion trace rather than a Maze2D one.
fn is_locomotion_trace(table: &Table) -> bool {
    table.has("qpos0_0") && table.has("obs_0")
}

/// Whether a scene argument names a locomotion scene: a name starting with `hopper` or
/// `walker2d`, or a TOML file with a `task` key (maze scenes have none).
fn is_locomotion_scene(scene: &str) -> bool {
    let lower = scene.to_ascii_lowercase();
    if lower.ends_with(".toml") {
        return std::fs::read_to_string(scene)
            .ok()
            .and_then(|t| t.parse::<toml::Table>().ok())
            .is_some_and(|t| t.contains_key("task"));
    }
    lower.starts_with("hopper") || lower.starts_with("walker2d")
}

/// The locomotion commands without MuJoCo: each fails with the steps that enable it.
#[cfg(not(feature = "mujoco"))]
mod locomotion {
    use std::process::ExitCode;

    use super::{RenderArgs, ReplayArgs, Table};

    use super::super::args::NEEDS_MUJOCO as HOW;

    pub fn replay(_: &ReplayArgs, _: &Table) -> anyhow::Result<ExitCode> {
        anyhow::bail!("{HOW}")
    }

    pub fn render(_: &RenderArgs) -> anyhow::Result<ExitCode> {
        anyhow::bail!("{HOW}")
    }
}

/// `env replay` and `env render` for Hopper and Walker2d.
#[cfg(feature = "mujoco")]
mod locomotion {
    use std::process::ExitCode;

    use anyhow::{Context, bail};
    use g2sd::env::locomotion::render::{Frames, qpos_rows};
    use g2sd::env::locomotion::{
        self, RoofScene, StickFigureOptions, Task, poses_from_qpos, render_stick_figures,
    };

    use super::super::args::emit;
    use super::{RenderArgs, ReplayArgs, Table};

    pub fn replay(a: &ReplayArgs, table: &Table) -> anyhow::Result<ExitCode> {
        let report = locomotion::replay_table(table, &a.file.display().to_string())?;
        emit(a.json.json, &report, || {
            format!(
                "{}, {} rows: max difference pre-step state {:.3e}, obs {:.3e}, reward {:.3e}, qpos {:.3e}, qvel {:.3e}; {} terminated rows, {} mismatches",
                report.task,
                report.rows,
                report.max_pre_state_diff,
                report.max_obs_diff,
                report.max_reward_diff,
                report.max_qpos_diff,
                report.max_qvel_diff,
                report.terminated_rows,
                report.terminated_mismatches
            )
        })
    }

    /// The task and roof of a scene argument: a roof scene, or a bare task name for no roof.
    fn scene_of(name: &str) -> anyhow::Result<(Task, Option<f64>, String)> {
        if let Ok(task) = Task::parse(name) {
            return Ok((task, None, task.id().to_string()));
        }
        let scene = RoofScene::load(name)?;
        Ok((
            scene.task,
            Some(scene.roof),
            format!("{}: {}", scene.name, scene.description),
        ))
    }

    pub fn render(a: &RenderArgs) -> anyhow::Result<ExitCode> {
        if a.dataset.is_some() {
            bail!(
                "--dataset overlays Maze2D datasets; locomotion scenes take --trajectory or --qpos"
            );
        }
        let (task, roof, title) = scene_of(&a.scene)?;
        let states = states(a, task)?;
        let poses = poses_from_qpos(task, &states)?;
        let options = StickFigureOptions {
            width: a.width,
            title,
            roof,
            planned: Vec::new(),
        };
        render_stick_figures(&poses, &options, &a.out)?;
        eprintln!("wrote {} ({} poses)", a.out.display(), poses.len());
        Ok(ExitCode::SUCCESS)
    }

    /// The qpos vectors to draw: `--qpos`, one `--row`, `--frames` evenly spaced rows of the
    /// trajectory, or the model's initial pose.
    fn states(a: &RenderArgs, task: Task) -> anyhow::Result<Vec<Vec<f64>>> {
        if let Some(text) = &a.qpos {
            let q = text
                .split(',')
                .map(|t| {
                    t.trim()
                        .parse::<f64>()
                        .with_context(|| format!("--qpos: {t:?} is not a number"))
                })
                .collect::<anyhow::Result<Vec<f64>>>()?;
            return Ok(vec![q]);
        }
        let Some(path) = &a.trajectory else {
            return Ok(vec![
                locomotion::LocomotionEnv::new(task)?.init_qpos().to_vec(),
            ]);
        };
        let frames = a.row.map_or(Frames::Spaced(a.frames), Frames::Row);
        let table = Table::read(path)?;
        Ok(qpos_rows(
            &table,
            task,
            frames,
            &path.display().to_string(),
        )?)
    }
}

fn rollout(a: RolloutArgs) -> anyhow::Result<ExitCode> {
    let scene = Scene::load(&a.scene)?;
    let report = expert_rollout(&scene, a.start, a.goal, a.seed)?;
    if let Some(path) = &a.trajectory {
        g2sd::io::write_atomic(path, report.csv().as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    emit(a.json.json, &report, || report.summary())
}

/// The shipped locomotion roof scenes as JSON values (none without the `mujoco` feature).
#[cfg(feature = "mujoco")]
fn roof_scene_list() -> anyhow::Result<Vec<serde_json::Value>> {
    use g2sd::env::locomotion::scene::{BUILTIN_ROOF_SCENES, RoofScene};
    BUILTIN_ROOF_SCENES
        .iter()
        .map(|(name, _)| Ok(serde_json::to_value(RoofScene::load(name)?)?))
        .collect()
}

/// The shipped locomotion roof scenes as JSON values (none without the `mujoco` feature).
#[cfg(not(feature = "mujoco"))]
fn roof_scene_list() -> anyhow::Result<Vec<serde_json::Value>> {
    Ok(Vec::new())
}
