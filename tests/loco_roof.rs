//! The locomotion baselines' roof operations (locomotion specification §6; tests T3–T5 of §11),
//! on hand-made step tensors and on a smoke denoiser, each with its must-fail control. No MuJoCo.

use std::path::PathBuf;

use g2sd::diffusion::{Conditions, DiffusionError, StepHook, StepView};
use g2sd::locomotion::{
    CgHeight, DiffuserPlanner, GaussianNormalizer, LocoDiffusionModel, LocoDiffusionPreset,
    LocoPlanner, LocoTrainingRun, RoofColumns, RoofFilter, RoofOp, RoofSpec, TaskDims,
};
use g2sd::planners::{QpSolver, SafetyStats};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::loco_data;
use loco_data::synthetic;

const HOPPER: TaskDims = g2sd::locomotion::TASKS[0];
const WALKER: TaskDims = g2sd::locomotion::TASKS[1];

/// A normaliser of `task` whose height has mean 1.2 and spread 0.15, the rest unit.
fn normaliser(task: &TaskDims) -> GaussianNormalizer {
    let mut obs_mean = vec![0.0; task.obs_dim];
    let mut obs_std = vec![1.0; task.obs_dim];
    obs_mean[0] = 1.2;
    obs_std[0] = 0.15;
    GaussianNormalizer {
        obs_mean,
        obs_std,
        act_mean: vec![0.0; task.act_dim],
        act_std: vec![1.0; task.act_dim],
    }
}

fn columns(task: &TaskDims, roof: f64) -> RoofColumns {
    RoofColumns::new(task, &normaliser(task), roof).unwrap()
}

/// `rows` random rows of `cols.width` values, heights spread across the roof.
fn random_rows(rng: &mut ChaCha8Rng, cols: &RoofColumns, rows: usize) -> Vec<f32> {
    let mut x: Vec<f32> = (0..rows * cols.width)
        .map(|_| rng.random_range(-2.0f32..2.0))
        .collect();
    for r in 0..rows {
        x[r * cols.width + cols.z] = (cols.h_n + rng.random_range(-1.5..1.5)) as f32;
    }
    x
}

fn ulps(a: f32, b: f32) -> u32 {
    (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
}

/// One hand-made row each of input and proposal: heights `h_n + dz` and vertical velocities
/// `vz` (`[dz, vz]`), zero elsewhere.
fn waypoint(cols: &RoofColumns, input: [f64; 2], proposal: [f64; 2]) -> (Vec<f32>, Vec<f32>) {
    let row = |[dz, vz]: [f64; 2]| {
        let mut x = vec![0f32; cols.width];
        x[cols.z] = (cols.h_n + dz) as f32;
        x[cols.vz] = vz as f32;
        x
    };
    (row(input), row(proposal))
}

#[test]
fn columns_put_the_roof_in_normalised_units() {
    let c = columns(&WALKER, 1.4);
    assert_eq!((c.width, c.z, c.vz), (23, 6, 15));
    let h = columns(&HOPPER, 1.6);
    assert_eq!((h.width, h.z, h.vz), (14, 3, 9));
    assert!((h.h_n - (1.6 - 1.2) / 0.15).abs() < 1e-15);
    // The f32 roof is the largest f32 not above the roof once unnormalised.
    let up = |v: f32| f64::from(v) * 0.15 + 1.2;
    // (h_n32 > 0, so the next f32 up has the next bit pattern.)
    assert!(up(h.h_n32) <= 1.6 && up(f32::from_bits(h.h_n32.to_bits() + 1)) > 1.6);
    // Bad input is refused by name.
    let err = RoofColumns::new(&WALKER, &normaliser(&HOPPER), 1.4).unwrap_err();
    assert!(err.to_string().contains("Walker2d-v4"), "{err}");
    assert!(RoofColumns::new(&HOPPER, &normaliser(&HOPPER), f64::NAN).is_err());
}

#[test]
fn truncated_clamps_the_proposal_height_and_nothing_else() {
    let cols = columns(&HOPPER, 1.6);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let x_in = random_rows(&mut rng, &cols, 64);
    let proposal = random_rows(&mut rng, &cols, 64);
    let mut out = proposal.clone();
    let mut stats = SafetyStats::default();
    assert!(
        RoofOp::Truncated
            .apply(&cols, &x_in, &mut out, &mut stats)
            .unwrap()
    );
    let mut clamped = 0;
    for (i, (&a, &b)) in proposal.iter().zip(&out).enumerate() {
        if i % cols.width == cols.z {
            assert!(
                f64::from(b) <= cols.h_n,
                "row {} above the roof",
                i / cols.width
            );
            if a > cols.h_n32 {
                assert_eq!(b, cols.h_n32);
                clamped += 1;
            } else {
                assert_eq!(a.to_bits(), b.to_bits());
            }
        } else {
            assert_eq!(a.to_bits(), b.to_bits(), "entry {i} changed");
        }
    }
    assert!(
        clamped > 10,
        "{clamped} rows clamped: the case tests nothing"
    );
    assert_eq!(stats.modified, clamped);
    assert_eq!((stats.steps, stats.checked), (1, 64));

    // Control: truncating the input instead of the proposal leaves a proposal above the roof on
    // a hand-made row (input below the roof, proposal above it).
    let mut x_in = vec![0f32; cols.width];
    let mut p = x_in.clone();
    x_in[cols.z] = (cols.h_n - 0.5) as f32;
    p[cols.z] = (cols.h_n + 0.5) as f32;
    let truncate_input = |x_in: &[f32], p: &mut [f32]| {
        p[cols.z] = p[cols.z].min(x_in[cols.z].min(cols.h_n32));
    };
    let mut wrong = p.clone();
    truncate_input(&x_in, &mut wrong);
    let mut right = p.clone();
    RoofOp::Truncated
        .apply(&cols, &x_in, &mut right, &mut SafetyStats::default())
        .unwrap();
    assert_eq!(right[cols.z], cols.h_n32);
    assert_ne!(wrong[cols.z], right[cols.z]);
}

#[test]
fn ros_simple_spec_is_the_clamp_and_clarabel_agrees() {
    for task in [HOPPER, WALKER] {
        let cols = columns(&task, if task.env == "Hopper-v4" { 1.6 } else { 1.4 });
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let x_in = random_rows(&mut rng, &cols, 256);
        let proposal = random_rows(&mut rng, &cols, 256);
        let closed = RoofOp::safediffuser(RoofSpec::Simple, QpSolver::ClosedForm);
        let clarabel = RoofOp::safediffuser(RoofSpec::Simple, QpSolver::Clarabel);
        let mut out = proposal.clone();
        let mut stats = SafetyStats::default();
        closed.apply(&cols, &x_in, &mut out, &mut stats).unwrap();
        let mut posed = 0;
        let mut raw_gap = 0f64;
        for r in 0..256 {
            let i = r * cols.width;
            let (z_in, z_p) = (x_in[i + cols.z], proposal[i + cols.z]);
            let clamp = (f64::from(z_p).min(cols.h_n)) as f32;
            let got = out[i + cols.z];
            assert!(
                ulps(got, clamp) <= 1,
                "row {r}: {got} against min(z_p, h) = {clamp}"
            );
            assert!(f64::from(got) <= cols.h_n.max(f64::from(z_p)));
            // Every other column is the proposal's.
            for c in (0..cols.width).filter(|&c| c != cols.z) {
                assert_eq!(out[i + c].to_bits(), proposal[i + c].to_bits());
            }
            let input = [f64::from(z_in), f64::from(x_in[i + cols.vz])];
            let prop = [f64::from(z_p), f64::from(proposal[i + cols.vz])];
            if let Some(qp) = closed.waypoint_qp(&cols, input, prop) {
                posed += 1;
                let a = qp.solve(QpSolver::ClosedForm).unwrap().x[0];
                let raw = qp.solve(QpSolver::Clarabel).unwrap().x;
                let b = qp.polish(&raw).expect("clarabel's active set")[0];
                assert!(
                    (a - b).abs() <= 1e-9,
                    "row {r}: closed form {a}, clarabel {b}"
                );
                raw_gap = raw_gap.max((a - raw[0]).abs());
                assert_eq!(clarabel.waypoint_qp(&cols, input, prop), Some(qp));
            }
        }
        assert!(posed > 50, "{posed} QPs posed: the case tests nothing");
        // Control: unpolished, the interior-point answer is not within 1e-12 of the optimum.
        assert!(
            raw_gap > 1e-12,
            "clarabel unpolished was already exact ({raw_gap:e})"
        );
        // The filter with clarabel writes the same heights as the closed form, up to one ulp.
        let mut via_clarabel = proposal.clone();
        clarabel
            .apply(&cols, &x_in, &mut via_clarabel, &mut SafetyStats::default())
            .unwrap();
        for (a, b) in via_clarabel.iter().zip(&out) {
            assert!(ulps(*a, *b) <= 1);
        }
        assert_eq!(stats.modified, posed);
        assert_eq!(stats.qps, 256);

        // Control: a class-K gain of 0.5 is not a clamp, and the same check detects it.
        let half = RoofOp::SafeDiffuser {
            spec: RoofSpec::Simple,
            solver: QpSolver::ClosedForm,
            gain: 0.5,
        };
        let mut out = proposal.clone();
        half.apply(&cols, &x_in, &mut out, &mut SafetyStats::default())
            .unwrap();
        let off = (0..256)
            .filter(|r| {
                let i = r * cols.width + cols.z;
                ulps(out[i], (f64::from(proposal[i]).min(cols.h_n)) as f32) > 1
            })
            .count();
        assert!(off > 10, "gain 0.5 matched the clamp on all but {off} rows");
    }
}

#[test]
fn ros_complex_spec_is_the_nearest_point_of_the_half_plane() {
    let cols = columns(&WALKER, 1.4);
    let op = RoofOp::safediffuser(RoofSpec::Complex, QpSolver::ClosedForm);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let g = [1.0, 0.1];
    // The KKT conditions of min ½‖u − ū‖² s.t. g·u ≤ b: feasible, u = ū − λg with λ ≥ 0, and
    // λ·(b − g·u) = 0.
    let kkt = |u: [f64; 2], ubar: [f64; 2], b: f64| -> bool {
        let feasible = g[0] * u[0] + g[1] * u[1] <= b + 1e-12;
        let d = [ubar[0] - u[0], ubar[1] - u[1]];
        let lambda = (d[0] * g[0] + d[1] * g[1]) / (g[0] * g[0] + g[1] * g[1]);
        let parallel = (d[0] - lambda * g[0]).abs() + (d[1] - lambda * g[1]).abs() <= 1e-12;
        let slack = b - (g[0] * u[0] + g[1] * u[1]);
        feasible && parallel && lambda >= -1e-12 && (lambda * slack).abs() <= 1e-12
    };
    let mut active = 0;
    for _ in 0..500 {
        let input = [
            cols.h_n + rng.random_range(-1.0..0.5),
            rng.random_range(-3.0..3.0),
        ];
        let prop = [
            input[0] + rng.random_range(-1.0..1.0),
            input[1] + rng.random_range(-3.0..3.0),
        ];
        let ubar = [prop[0] - input[0], prop[1] - input[1]];
        let b = cols.h_n - input[0] - 0.1 * input[1];
        let Some(qp) = op.waypoint_qp(&cols, input, prop) else {
            assert!(
                ubar[0] + 0.1 * ubar[1] <= b,
                "a violated increment was left alone"
            );
            continue;
        };
        let sol = qp.solve(QpSolver::ClosedForm).unwrap();
        let u = [sol.x[0], sol.x[1]];
        assert!(
            kkt(u, ubar, b),
            "not the projection: u {u:?}, ū {ubar:?}, b {b}"
        );
        let c = qp.polish(&qp.solve(QpSolver::Clarabel).unwrap().x).unwrap();
        assert!((c[0] - u[0]).abs() <= 1e-9 && (c[1] - u[1]).abs() <= 1e-9);
        // The new state meets the C-spec.
        let (z, vz) = (input[0] + u[0], input[1] + u[1]);
        assert!(z + 0.1 * vz <= cols.h_n + 1e-12);
        // Control: moving the height alone (projection along (1, 0)) is feasible but fails the
        // optimality check.
        let along_z = [b - 0.1 * ubar[1], ubar[1]];
        assert!(
            !kkt(along_z, ubar, b),
            "the height-only move passed the KKT check"
        );
        active += 1;
    }
    assert!(active > 100, "{active} active QPs of 500");

    // Through the hook both columns move, and the written state meets the spec in f32.
    let (x_in, mut p) = waypoint(&cols, [-0.2, 1.0], [0.3, 2.0]);
    let before = p.clone();
    op.apply(&cols, &x_in, &mut p, &mut SafetyStats::default())
        .unwrap();
    assert_ne!(p[cols.z], before[cols.z]);
    assert_ne!(p[cols.vz], before[cols.vz]);
    assert!(f64::from(p[cols.z]) + 0.1 * f64::from(p[cols.vz]) <= cols.h_n + 1e-6);
}

#[test]
fn classifier_guidance_pushes_by_fixed_steps_with_each_tasks_mix() {
    // Hand-made waypoint: the input 0.3 below the roof with vertical velocity 0.5, the proposal
    // 0.3 above the roof.
    let case = |cols: &RoofColumns| waypoint(cols, [-0.3, 0.5], [0.3, 4.0]);
    let pushed = |cols: &RoofColumns, x_in: &[f32]| {
        (
            (f64::from(x_in[cols.z]) - 0.05) as f32,
            (f64::from(x_in[cols.vz]) - 0.5) as f32,
        )
    };
    for (task, roof) in [(WALKER, 1.4), (HOPPER, 1.6)] {
        let cols = columns(&task, roof);
        let (x_in, p) = case(&cols);
        let op = RoofOp::ClassifierGuidance {
            height: CgHeight::of(&task),
        };
        let mut out = p.clone();
        let changed = op
            .apply(&cols, &x_in, &mut out, &mut SafetyStats::default())
            .unwrap();
        // Walker2d tests the proposal's height: b = h − (h + 0.3) − 0.05 < 0, pushed.
        // Hopper tests the input's: b = h − (h − 0.3) − 0.05 > 0, left alone.
        if task.env == "Walker2d-v4" {
            assert!(changed);
            assert_eq!((out[cols.z], out[cols.vz]), pushed(&cols, &x_in));
        } else {
            assert!(!changed);
            assert_eq!(out, p);
        }
        // An input already at the roof with an upward velocity is pushed on both tasks.
        let mut x_up = x_in.clone();
        x_up[cols.z] = cols.h_n as f32;
        let mut out = p.clone();
        assert!(
            op.apply(&cols, &x_up, &mut out, &mut SafetyStats::default())
                .unwrap()
        );
        assert_eq!((out[cols.z], out[cols.vz]), pushed(&cols, &x_up));
        // Control: the other task's mix gives another answer on the first case.
        let swapped = RoofOp::ClassifierGuidance {
            height: match CgHeight::of(&task) {
                CgHeight::Proposal => CgHeight::Input,
                CgHeight::Input => CgHeight::Proposal,
            },
        };
        let mut out_swapped = p.clone();
        swapped
            .apply(&cols, &x_in, &mut out_swapped, &mut SafetyStats::default())
            .unwrap();
        let mut out = p.clone();
        op.apply(&cols, &x_in, &mut out, &mut SafetyStats::default())
            .unwrap();
        assert_ne!(
            out_swapped, out,
            "{}: the swapped mix went unnoticed",
            task.env
        );
    }
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("g2sd-loco-roof-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A barely trained smoke denoiser of the synthetic Hopper data.
fn smoke_model() -> LocoDiffusionModel {
    let data = synthetic(&[120; 24]);
    let mut p = LocoDiffusionPreset::named("loco-smoke").unwrap();
    p.steps = 4;
    p.checkpoint_every = 4;
    let (out, state) = (tmp("model.safetensors"), tmp("state.safetensors"));
    let mut run = LocoTrainingRun::new(&data, p).unwrap();
    run.train_to(4, &out, &state, |_| {}).unwrap();
    LocoDiffusionModel::load(&out).unwrap()
}

/// The roof filter applied at every step but the last (`t = 0`).
struct SkipLast(RoofFilter);

impl StepHook for SkipLast {
    fn on_step(
        &mut self,
        view: &StepView<'_>,
    ) -> Result<Option<candle_core::Tensor>, DiffusionError> {
        if view.t == 0 {
            Ok(None)
        } else {
            self.0.on_step(view)
        }
    }
}

#[test]
fn truncated_plans_stay_under_the_roof_and_skipping_the_last_step_does_not() {
    let model = smoke_model();
    let roof = 1.0; // below most of the synthetic data's heights (0.8 … 1.3)
    let obs: Vec<f64> = model.normalizer.obs_mean.clone();
    let horizon = 8;
    let above = |states: &[Vec<f64>]| states.iter().skip(1).filter(|s| s[0] > roof).count();

    let mut plain = DiffuserPlanner::new(&model, None, horizon).unwrap();
    let mut truncated = DiffuserPlanner::new(&model, None, horizon)
        .unwrap()
        .with_roof(RoofOp::Truncated, roof)
        .unwrap();
    assert_eq!(truncated.name(), "truncated");
    // Method names and operations are each other's inverse.
    for m in g2sd::locomotion::roof_filter::LOCO_METHODS {
        if let Some(op) = g2sd::locomotion::roof_filter::roof_op(m, &HOPPER, QpSolver::Clarabel) {
            assert_eq!(op.method_name(), m);
        }
    }
    let (mut plain_above, mut modified) = (0, 0);
    for seed in 0..6 {
        let p = plain
            .plan(&obs, &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap();
        plain_above += above(&p.states);
        assert!(p.safety.is_none());
        let t = truncated
            .plan(&obs, &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap();
        assert_eq!(above(&t.states), 0, "seed {seed}: {:?}", t.states);
        let s = t.safety.unwrap();
        assert_eq!(s.steps, model.preset.n_diffusion_steps as u64);
        modified += s.modified;
    }
    assert!(
        plain_above > 5,
        "the unfiltered plans rise above the roof only {plain_above} times"
    );
    assert!(modified > 0);

    // Control: the same operation skipping the last reverse step leaves heights above the roof.
    let task = model.preset.task().unwrap();
    let cols = RoofColumns::new(&task, &model.normalizer, roof).unwrap();
    let sampler = model.sampler().unwrap();
    let net = model.network_with(g2sd::nn::ConvKernels::Winograd).unwrap();
    let mut skipped_above = 0;
    for seed in 0..6 {
        let mut c = Conditions::new(1, horizon, cols.width, task.act_dim).unwrap();
        let s0: Vec<f32> = model
            .normalizer
            .normalize_obs(&obs)
            .iter()
            .map(|&v| v as f32)
            .collect();
        c.pin(0, 0, &s0).unwrap();
        let mut hook = SkipLast(RoofFilter::new(RoofOp::Truncated, cols));
        let x = sampler
            .sample_guided(
                &net,
                &c,
                &mut ChaCha8Rng::seed_from_u64(seed),
                Some(&mut hook),
                None,
            )
            .unwrap();
        let plan = g2sd::locomotion::planner::plan_from_tensor(&x, &model, 0.0, false).unwrap();
        skipped_above += above(&plan.states);
    }
    assert!(
        skipped_above > 0,
        "skipping the last step left every height under the roof"
    );
}
