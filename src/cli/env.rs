//! `g2sd env ...`: replay MuJoCo traces, check the D4RL planner and controller, run the PD
//! controller in a scene, and render scenes.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use serde::Serialize;

use g2sd::env::render::{RenderOptions, render_scene};
use g2sd::env::trace::{self, RecordedJitter, Table};
use g2sd::env::{
    ContactModel, MazeEnv, Physics, QIterationPlanner, Scene, State, WaypointController,
    check_position,
};

use super::print_json;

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
    /// Trace CSV (columns t, qpos_*, qvel_*, act_*, next_*, n_wall_contacts).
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
    /// Scene name or TOML file.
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
    /// Overlay a trajectory CSV with x,y columns (e.g. from `env rollout --trajectory`).
    #[arg(long)]
    trajectory: Option<PathBuf>,
    /// Image width in pixels (height follows the maze's aspect ratio).
    #[arg(long, default_value_t = 960)]
    width: u32,
}

/// Parses `x,y` into two finite numbers.
pub fn parse_pair(s: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [a, b] = parts.as_slice() else {
        return Err(format!("expected two numbers as x,y, got {s:?}"));
    };
    let parse = |t: &str| {
        t.parse::<f64>()
            .map_err(|_| format!("{t:?} is not a number"))
            .and_then(|v| {
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(format!("{t:?} is not finite"))
                }
            })
    };
    Ok([parse(a)?, parse(b)?])
}

fn contact_model(name: &str) -> anyhow::Result<ContactModel> {
    Ok(match name {
        "mujoco2" => ContactModel::MUJOCO_2,
        "mujoco3.0" => ContactModel::MUJOCO_3_0,
        "mujoco3.5" => ContactModel::MUJOCO_3_5,
        other => bail!("unknown contact model {other:?}; use mujoco2, mujoco3.0 or mujoco3.5"),
    })
}

/// Runs an environment command.
pub fn run(cmd: EnvCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        EnvCmd::Replay(a) => {
            let scene = Scene::load(&a.scene)?;
            let physics = Physics::with_model(&scene.layout(), contact_model(&a.contact_model)?);
            let table = Table::read(&a.file)?;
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
            }
            let text = scenes
                .iter()
                .map(|s| format!("{:18} {}", s.name, s.description))
                .collect::<Vec<_>>()
                .join("\n");
            emit(a.json, &Out { scenes }, || text)
        }
        EnvCmd::Render(a) => {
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

/// Outcome of `env rollout`.
#[derive(Debug, Serialize)]
struct RolloutReport {
    scene: String,
    start: [f64; 2],
    goal: [f64; 2],
    reached: bool,
    steps: usize,
    wall_contact_steps: usize,
    min_margin: f64,
    plan_cells: Vec<(i64, i64)>,
    final_state: [f64; 4],
}

fn rollout(a: RolloutArgs) -> anyhow::Result<ExitCode> {
    use rand::SeedableRng;
    let scene = Scene::load(&a.scene)?;
    let layout = scene.layout();
    check_position(&layout, "start", a.start)?;
    check_position(&layout, "goal", a.goal)?;
    for (what, p) in [("start", a.start), ("goal", a.goal)] {
        let margin = scene.margin(p);
        if margin < 0.0 {
            return Err(g2sd::env::EnvError::InUnsafeSet {
                what: what.into(),
                pos: p,
                margin,
                scene: scene.name.clone(),
            }
            .into());
        }
    }
    let mut env = MazeEnv::new(&layout);
    env.reset_to(State::new(a.start, [0.0, 0.0]))?;
    env.set_target(a.goal);
    let mut controller = WaypointController::new(QIterationPlanner::new(&layout));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
    let (limit, ..) = g2sd::env::maze_env::episode_constants(scene.layout);
    let mut rows = vec![];
    let mut report = RolloutReport {
        scene: scene.name.clone(),
        start: a.start,
        goal: a.goal,
        reached: false,
        steps: 0,
        wall_contact_steps: 0,
        min_margin: scene.margin(a.start),
        plan_cells: vec![],
        final_state: env.state().to_array(),
    };
    for t in 0..limit {
        let s = env.state();
        let out = controller.act(s.pos, s.vel, a.goal, &mut rng)?;
        if t == 0 {
            report.plan_cells = controller.plan_cells().to_vec();
        }
        let step = env.step(out.action)?;
        report.steps = t + 1;
        report.wall_contact_steps += usize::from(step.contacts > 0);
        report.min_margin = report.min_margin.min(scene.margin(step.state.pos));
        rows.push((t, s, out.action, step.contacts, scene.margin(s.pos)));
        if out.done {
            report.reached = true;
            break;
        }
    }
    report.final_state = env.state().to_array();
    if let Some(path) = &a.trajectory {
        let mut text = String::from("t,x,y,vx,vy,ux,uy,contacts,margin\n");
        for (t, s, u, c, m) in &rows {
            text.push_str(&format!(
                "{t},{},{},{},{},{},{},{c},{m}\n",
                s.pos[0], s.pos[1], s.vel[0], s.vel[1], u[0], u[1]
            ));
        }
        g2sd::io::write_atomic(path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    emit(a.json.json, &report, || {
        format!(
            "{} after {} steps; {} steps in wall contact; min margin {:.3}",
            if report.reached {
                "reached the goal"
            } else {
                "did not reach the goal"
            },
            report.steps,
            report.wall_contact_steps,
            report.min_margin
        )
    })
}

/// Prints `value` as JSON or `text()` as a line.
pub(crate) fn emit<T: Serialize>(
    json: bool,
    value: &T,
    text: impl FnOnce() -> String,
) -> anyhow::Result<ExitCode> {
    if json {
        print_json(value)?;
    } else {
        println!("{}", text());
    }
    Ok(ExitCode::SUCCESS)
}
