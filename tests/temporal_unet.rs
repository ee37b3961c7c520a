//! The temporal U-Net: parameter count against the layer list of Diffuser's `TemporalUnet`, state
//! dict names, seeded initialisation, checkpoint round trip, shapes and input validation, and the
//! output and every gradient against a PyTorch implementation (`benches/pytorch_diffuser.py`).

use std::collections::HashMap;

use candle_core::{Device, Tensor, Var};
use g2sd::nn::{NnError, ParamInit, ParamStore, TemporalUnet, UnetConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn parameter_counts_match_diffuser() {
    // Diffuser's Maze2D network (dim 32, mults (1, 4, 8), transition 6), counted from its layers.
    assert_eq!(
        UnetConfig::diffuser(6, 32, &[1, 4, 8]).num_params(),
        3_682_118
    );
    assert_eq!(
        UnetConfig::diffuser(6, 32, &[1, 2, 4]).num_params(),
        997_574
    );
}

#[test]
fn built_network_holds_every_parameter() {
    let cfg = UnetConfig::diffuser(6, 32, &[1, 2, 4]);
    let store = ParamStore::init(&cfg.param_specs(), &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
    assert_eq!(store.num_params(), 997_574);
    let names = store.names();
    for expected in [
        "time_mlp.1.weight",
        "time_mlp.3.bias",
        "downs.0.0.blocks.0.block.0.weight",
        "downs.0.0.blocks.1.block.2.weight",
        "downs.0.0.time_mlp.1.weight",
        "downs.0.0.residual_conv.weight",
        "downs.1.2.conv.weight",
        "mid_block2.blocks.1.block.0.bias",
        "ups.0.0.residual_conv.weight",
        "ups.1.2.conv.weight",
        "final_conv.0.block.0.weight",
        "final_conv.1.bias",
    ] {
        assert!(names.iter().any(|n| n == expected), "missing {expected}");
    }
    // The last level has no downsampler, and identity residuals have no convolution.
    assert!(!names.iter().any(|n| n.starts_with("downs.2.2")));
    assert!(!names.iter().any(|n| n == "downs.0.1.residual_conv.weight"));
    // PyTorch layouts: ConvTranspose1d is (in, out, k), Conv1d (out, in, k).
    assert_eq!(
        store.get("ups.0.2.conv.weight").unwrap().dims(),
        [64, 64, 4]
    );
    assert_eq!(
        store
            .get("downs.0.0.blocks.0.block.0.weight")
            .unwrap()
            .dims(),
        [32, 6, 5]
    );
}

#[test]
fn initialisation_follows_pytorch_bounds_and_is_seeded() {
    let cfg = UnetConfig::diffuser(6, 32, &[1, 2, 4]);
    let specs = cfg.param_specs();
    let a = ParamStore::init(&specs, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    let b = ParamStore::init(&specs, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    let c = ParamStore::init(&specs, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    let flat = |s: &ParamStore, n: &str| -> Vec<f32> {
        s.get(n).unwrap().flatten_all().unwrap().to_vec1().unwrap()
    };
    for spec in &specs {
        let va = flat(&a, &spec.name);
        assert_eq!(
            va,
            flat(&b, &spec.name),
            "{} differs for one seed",
            spec.name
        );
        match spec.init {
            ParamInit::Uniform { bound } => {
                assert!(
                    va.iter().all(|v| f64::from(v.abs()) <= bound),
                    "{}",
                    spec.name
                );
                assert_ne!(va, flat(&c, &spec.name), "{} ignores the seed", spec.name);
            }
            ParamInit::Ones => assert!(va.iter().all(|&v| v == 1.0)),
            ParamInit::Zeros => assert!(va.iter().all(|&v| v == 0.0)),
        }
    }
    // kaiming_uniform(a = √5) gives 1/√fan_in: fan_in = in·k for Conv1d, out·k for the
    // transposed convolution, in for Linear.
    let bound = |n: &str| match specs.iter().find(|s| s.name == n).unwrap().init {
        ParamInit::Uniform { bound } => bound,
        other => panic!("{n}: {other:?}"),
    };
    // Exact: both sides are 1/√(fan_in) computed the same way in f64.
    assert_eq!(
        bound("downs.0.0.blocks.0.block.0.weight"),
        1.0 / 30f64.sqrt()
    );
    assert_eq!(bound("ups.0.2.conv.weight"), 1.0 / 256f64.sqrt());
    assert_eq!(bound("ups.0.2.conv.bias"), 1.0 / 256f64.sqrt());
    assert_eq!(bound("time_mlp.3.weight"), 1.0 / 128f64.sqrt());
}

fn small() -> (UnetConfig, ParamStore) {
    let cfg = UnetConfig::diffuser(3, 8, &[1, 2]);
    let store = ParamStore::init(&cfg.param_specs(), &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
    (cfg, store)
}

#[test]
fn forward_keeps_shape_and_frozen_copy_agrees() {
    let (cfg, store) = small();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let data: Vec<f32> = (0..48).map(|_| rng.random_range(-1.0..1.0)).collect();
    let x = Tensor::from_vec(data, (2, 8, 3), &Device::Cpu).unwrap();
    let live = TemporalUnet::new(&cfg, &store.tracked()).unwrap();
    let frozen = TemporalUnet::new(&cfg, &store.detached()).unwrap();
    let a = live.forward(&x, &[0, 5]).unwrap();
    let b = frozen.forward(&x, &[0, 5]).unwrap();
    assert_eq!(a.dims(), [2, 8, 3]);
    // The trainable network records the autograd graph; the frozen copy records none.
    assert!(a.track_op());
    assert!(!b.track_op());
    let (va, vb): (Vec<f32>, Vec<f32>) = (
        a.flatten_all().unwrap().to_vec1().unwrap(),
        b.flatten_all().unwrap().to_vec1().unwrap(),
    );
    // Same kernels on the same values: bit-identical.
    assert_eq!(va, vb);
    assert!(va.iter().all(|v| v.is_finite()));
    // The frozen copy reads packed convolution weights; the trainable one cannot.
    assert!(frozen.uses_packed_weights());
    assert!(!live.uses_packed_weights());
}

/// At the shipped network's size and a sampling batch (where the gemm kernel takes other paths
/// than on the small network above), packed weights give the same bits as unpacked ones.
#[test]
fn packed_weights_change_no_bit_of_the_shipped_shape() {
    let cfg = UnetConfig::diffuser(6, 32, &[1, 2, 4]);
    let store = ParamStore::init(&cfg.param_specs(), &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let data: Vec<f32> = (0..8 * 32 * 6)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let x = Tensor::from_vec(data, (8, 32, 6), &Device::Cpu).unwrap();
    let packed = TemporalUnet::new(&cfg, &store.detached()).unwrap();
    assert!(packed.uses_packed_weights());
    let plain = TemporalUnet::new_unpacked(&cfg, &store.detached()).unwrap();
    assert!(!plain.uses_packed_weights());
    let t = [255, 200, 128, 64, 32, 9, 1, 0];
    let bits = |net: &TemporalUnet| -> Vec<u32> {
        let y = net.forward(&x, &t).unwrap();
        y.flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect()
    };
    assert_eq!(bits(&packed), bits(&plain));
}

#[test]
fn bad_inputs_are_named() {
    let (cfg, store) = small();
    let net = TemporalUnet::new(&cfg, &store.detached()).unwrap();
    let x = Tensor::zeros((1, 7, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
    let err = net.forward(&x, &[0]).unwrap_err();
    assert!(matches!(
        err,
        NnError::Horizon {
            horizon: 7,
            divisor: 2,
            ..
        }
    ));
    assert_eq!(
        err.to_string(),
        "horizon 7 is not divisible by 2: the U-Net with 2 levels halves it 1 times; use a \
         horizon that is a multiple of 2"
    );
    let x = Tensor::zeros((1, 8, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(matches!(net.forward(&x, &[0]), Err(NnError::Shape { .. })));
    let mut params = store.detached();
    params.remove("final_conv.1.bias");
    assert!(matches!(
        TemporalUnet::new(&cfg, &params),
        Err(NnError::Param { name, .. }) if name == "final_conv.1.bias"
    ));
}

#[test]
fn checkpoint_round_trip_keeps_names_values_and_metadata() {
    let (cfg, store) = small();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("unet.safetensors");
    let meta = [("seed".to_string(), "1".to_string())]
        .into_iter()
        .collect();
    store.save(&path, meta).unwrap();
    let (loaded, meta) = ParamStore::load(&path, &cfg.param_specs()).unwrap();
    assert_eq!(meta["seed"], "1");
    assert_eq!(loaded.names(), store.names());
    for name in store.names() {
        let a: Vec<f32> = store
            .get(name)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let b: Vec<f32> = loaded
            .get(name)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(a, b, "{name}");
    }
    let other = UnetConfig::diffuser(3, 16, &[1, 2]);
    assert!(matches!(
        ParamStore::load(&path, &other.param_specs()),
        Err(NnError::Param { .. })
    ));
}

/// The largest |a − b| relative to `1 + max|b|`.
fn relative_gap(a: &Tensor, b: &Tensor) -> f32 {
    let a: Vec<f32> = a.flatten_all().unwrap().to_vec1().unwrap();
    let b: Vec<f32> = b.flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(a.len(), b.len());
    let scale = 1.0 + b.iter().fold(0f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(&b)
        .fold(0f32, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

/// The fixture's network `prefix` as a parameter store, with its GroupNorm weight `bump`
/// scaled by 1.01 when given (the control).
fn fixture_store(
    fixture: &HashMap<String, Tensor>,
    prefix: &str,
    cfg: &UnetConfig,
    bump: Option<&str>,
) -> ParamStore {
    let tag = format!("{prefix}.param.");
    let params: HashMap<String, Tensor> = fixture
        .iter()
        .filter_map(|(k, v)| {
            let name = k.strip_prefix(&tag)?;
            let v = if bump == Some(name) {
                (v * 1.01).unwrap()
            } else {
                v.clone()
            };
            Some((name.to_string(), v))
        })
        .collect();
    ParamStore::from_map(&cfg.param_specs(), params).unwrap()
}

/// Forward and backward through the network on the fixture's input: the output, the input's
/// gradient and every parameter's gradient of `sum(out · r)`.
fn run_fixture(
    fixture: &HashMap<String, Tensor>,
    prefix: &str,
    cfg: &UnetConfig,
    store: &ParamStore,
) -> (Tensor, Tensor, HashMap<String, Tensor>) {
    let x = Var::from_tensor(&fixture[&format!("{prefix}.input")]).unwrap();
    let t: Vec<usize> = fixture[&format!("{prefix}.time")]
        .to_vec1::<i64>()
        .unwrap()
        .into_iter()
        .map(|v| v as usize)
        .collect();
    let net = TemporalUnet::new(cfg, &store.tracked()).unwrap();
    let out = net.forward(x.as_tensor(), &t).unwrap();
    let loss = (&out * &fixture[&format!("{prefix}.cotangent")])
        .unwrap()
        .sum_all()
        .unwrap();
    let grads = loss.backward().unwrap();
    let grad_x = grads.get(x.as_tensor()).unwrap().clone();
    let grad_params = store
        .names()
        .iter()
        .zip(store.vars())
        .map(|(n, v)| (n.clone(), grads.get(v.as_tensor()).unwrap().clone()))
        .collect();
    (out, grad_x, grad_params)
}

#[test]
fn forward_and_every_gradient_match_pytorch() {
    // `tests/data/unet-pytorch.safetensors` is written by `benches/pytorch_diffuser.py
    // --fixture`: a PyTorch implementation of Diffuser's network with its state-dict names, two
    // seeded dim-8 networks (Diffuser's resampling kernels, and the HD high level's (4, 3) down,
    // (3, 4) up at horizon 26), an input at t = 0, 100, 255, PyTorch's output, and PyTorch's
    // gradients of sum(out · r) for a random r. Tolerance: both sides compute in f32 through
    // about 30 layers whose sums PyTorch and gemm order differently; rounding differences
    // grow to about 1e-5 relative (measured: at most 7.3e-6), and 1e-4 leaves room for other
    // BLAS kernels, while a 1 % change of one GroupNorm weight (the control) moves the output by
    // more than 1e-3 and most gradients by more than 1e-4.
    let fixture =
        candle_core::safetensors::load("tests/data/unet-pytorch.safetensors", &Device::Cpu)
            .expect("the fixture; regenerate with benches/pytorch_diffuser.py --fixture");
    const TOL: f32 = 1e-4;
    let configs = [
        ("a", UnetConfig::diffuser(6, 8, &[1, 2, 4])),
        (
            "b",
            UnetConfig::diffuser(6, 8, &[1, 2, 4]).with_resampling(&[4, 3], &[3, 4]),
        ),
    ];
    for (prefix, cfg) in &configs {
        let store = fixture_store(&fixture, prefix, cfg, None);
        let (out, grad_x, grads) = run_fixture(&fixture, prefix, cfg, &store);
        let gap = relative_gap(&out, &fixture[&format!("{prefix}.output")]);
        assert!(gap < TOL, "{prefix}: output differs by {gap}");
        let gap = relative_gap(&grad_x, &fixture[&format!("{prefix}.grad_input")]);
        assert!(gap < TOL, "{prefix}: input gradient differs by {gap}");
        assert_eq!(grads.len(), cfg.param_specs().len());
        let mut worst = 0f32;
        for (name, g) in &grads {
            let gap = relative_gap(g, &fixture[&format!("{prefix}.grad.{name}")]);
            assert!(gap < TOL, "{prefix}: gradient of {name} differs by {gap}");
            worst = worst.max(gap);
        }
        eprintln!("{prefix}: worst relative gradient gap {worst:.2e}");

        // Control: one GroupNorm weight 1 % off is caught by the output and by the gradients.
        let name = "downs.1.0.blocks.0.block.2.weight";
        let bumped = fixture_store(&fixture, prefix, cfg, Some(name));
        let (out, _, grads) = run_fixture(&fixture, prefix, cfg, &bumped);
        assert!(relative_gap(&out, &fixture[&format!("{prefix}.output")]) > 10.0 * TOL);
        let moved = grads
            .iter()
            .filter(|(n, g)| relative_gap(g, &fixture[&format!("{prefix}.grad.{n}")]) > TOL)
            .count();
        assert!(
            moved > grads.len() / 2,
            "{prefix}: only {moved} gradients moved"
        );
    }
}
