//! The VQ-VAE: the losses are what appendix D defines, training lowers them, the same seed gives
//! the same weights, checkpoints round-trip and damaged ones are refused.

use candle_core::{Device, Tensor};
use g2sd::dataset::{Dataset, GeneratorConfig, generate};
use g2sd::vq::{LimitsNormalizer, VqVae, VqVaeConfig, dataset_states, train};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn small_data() -> Dataset {
    let config = GeneratorConfig {
        steps: 8_000,
        seed: 3,
        ..GeneratorConfig::default()
    };
    generate(&config, |_| {}).unwrap()
}

fn small_config() -> VqVaeConfig {
    VqVaeConfig {
        hidden: 32,
        latent_dim: 4,
        codebook_size: 16,
        epochs: 12,
        states_per_epoch: 8_000,
        lr: 1e-3,
        ..VqVaeConfig::default()
    }
}

#[test]
fn normalizer_maps_the_data_into_the_unit_box_and_back() {
    let d = small_data();
    let n = LimitsNormalizer::fit(&d);
    for s in dataset_states(&d).iter().step_by(97) {
        let z = n.normalize(*s);
        assert!(
            z.iter().all(|v| (-1.0 - 1e-12..=1.0 + 1e-12).contains(v)),
            "{z:?}"
        );
        let back = n.unnormalize(z);
        for k in 0..4 {
            // Two affine maps in f64: relative rounding of a few ulps of values ≤ 10.
            assert!((back[k] - s[k]).abs() < 1e-12);
        }
    }
}

#[test]
fn losses_match_their_definitions_computed_by_hand() {
    let d = small_data();
    let config = small_config();
    let model = VqVae::new(
        config.clone(),
        LimitsNormalizer::fit(&d),
        "x",
        &mut ChaCha8Rng::seed_from_u64(1),
    )
    .unwrap();
    let states: Vec<[f64; 4]> = dataset_states(&d)
        .into_iter()
        .step_by(50)
        .take(64)
        .collect();
    let x = model.input(&states).unwrap();
    let l = model.losses(&x).unwrap();
    // Recompute the usage term and the codebook term from plain arrays.
    let get = |name: &str| -> Vec<Vec<f32>> {
        model
            .params
            .get(name)
            .unwrap()
            .as_tensor()
            .to_vec2()
            .unwrap()
    };
    let xs: Vec<Vec<f32>> = x.to_vec2().unwrap();
    let layer = |h: &[f32], w: &[Vec<f32>], b: &[f32], relu: bool| -> Vec<f32> {
        w.iter()
            .zip(b)
            .map(|(row, bias)| {
                let v = row.iter().zip(h).map(|(a, b)| a * b).sum::<f32>() + bias;
                if relu { v.max(0.0) } else { v }
            })
            .collect()
    };
    let bias = |name: &str| -> Vec<f32> {
        model
            .params
            .get(name)
            .unwrap()
            .as_tensor()
            .to_vec1()
            .unwrap()
    };
    let codebook = get("codebook.weight");
    let z = config.codebook_size;
    let mut qbar = vec![0f64; z];
    let mut cb = 0f64;
    for row in &xs {
        let h1 = layer(row, &get("encoder.0.weight"), &bias("encoder.0.bias"), true);
        let h2 = layer(&h1, &get("encoder.2.weight"), &bias("encoder.2.bias"), true);
        let ze = layer(
            &h2,
            &get("encoder.4.weight"),
            &bias("encoder.4.bias"),
            false,
        );
        let dist: Vec<f64> = codebook
            .iter()
            .map(|e| {
                e.iter()
                    .zip(&ze)
                    .map(|(a, b)| f64::from(a - b).powi(2))
                    .sum()
            })
            .collect();
        let best = dist.iter().copied().fold(f64::INFINITY, f64::min);
        cb += best / config.latent_dim as f64;
        let w: Vec<f64> = dist
            .iter()
            .map(|d| (-(d - best) / config.usage_temperature).exp())
            .collect();
        let s: f64 = w.iter().sum();
        for (q, wi) in qbar.iter_mut().zip(&w) {
            *q += wi / s / xs.len() as f64;
        }
    }
    let usage: f64 = qbar.iter().map(|q| q * (z as f64 * q).ln()).sum();
    cb /= xs.len() as f64;
    // f32 network arithmetic against an f64 re-derivation: agreement to ~1e-4 relative.
    assert!(
        (f64::from(l.usage) - usage).abs() < 1e-4 * (1.0 + usage.abs()),
        "{} vs {usage}",
        l.usage
    );
    assert!(
        (f64::from(l.codebook) - cb).abs() < 1e-4 * (1.0 + cb),
        "{} vs {cb}",
        l.codebook
    );
    assert_eq!(
        l.codebook, l.commit,
        "both are the same distance, with gradients to different sides"
    );
    let total = l.recon + l.codebook + 0.25 * l.commit + 0.4 * l.usage;
    assert!((l.total.to_scalar::<f32>().unwrap() - total).abs() < 1e-5 * (1.0 + total));
    let _ = Tensor::zeros(1, candle_core::DType::F32, &Device::Cpu);
}

#[test]
fn training_lowers_the_loss_and_is_deterministic() {
    let d = small_data();
    let (a, report) = train(&d, &small_config(), |_, _, _| {}).unwrap();
    let (b, _) = train(&d, &small_config(), |_, _, _| {}).unwrap();
    assert_eq!(a.content_hash().unwrap(), b.content_hash().unwrap());
    let first = &report.epochs[0];
    let last = report.epochs.last().unwrap();
    // Measured (seed 0, τ = 0.2, 12 epochs × 32 batches at lr 1e-3): reconstruction falls from
    // 0.252 to 0.103. Requiring it to fall below 60 % of the first epoch's leaves a 30 % margin and
    // still fails a model that does not learn.
    assert!(last.recon < 0.6 * first.recon, "{first:?} → {last:?}");
    assert!(last.valid_codes >= 2);
    let codes = a.encode(&dataset_states(&d)).unwrap();
    assert!(codes.iter().all(|&c| (c as usize) < 16));
    let protos = a.prototypes().unwrap();
    assert_eq!(protos.len(), 16);
}

#[test]
fn checkpoints_round_trip_and_damage_is_refused() {
    let d = small_data();
    let mut config = small_config();
    config.epochs = 1;
    let (m, _) = train(&d, &config, |_, _, _| {}).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("vq.safetensors");
    let hash = m.save(&path, &[]).unwrap();
    let (back, meta) = VqVae::load(&path).unwrap();
    assert_eq!(back.content_hash().unwrap(), hash);
    assert_eq!(meta["dataset_hash"], d.meta.content_hash);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 100]).unwrap();
    let err = VqVae::load(&path).err().unwrap().to_string();
    assert!(
        err.contains("truncated") || err.contains("damaged"),
        "{err}"
    );
    let mut flipped = bytes.clone();
    let n = flipped.len();
    flipped[n - 3] ^= 0x10;
    std::fs::write(&path, &flipped).unwrap();
    let err = VqVae::load(&path).err().unwrap().to_string();
    assert!(err.contains("content hash"), "{err}");
    let bad = VqVaeConfig {
        usage_temperature: 0.0,
        ..VqVaeConfig::default()
    };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("usage_temperature")
    );
}

#[test]
fn velocity_scale_shrinks_the_velocity_features_and_is_invisible_at_one() {
    let d = small_data();
    let scaled = VqVae::new(
        VqVaeConfig {
            velocity_scale: 0.1,
            ..small_config()
        },
        LimitsNormalizer::fit(&d),
        "x",
        &mut ChaCha8Rng::seed_from_u64(1),
    )
    .unwrap();
    let norm = LimitsNormalizer::fit(&d);
    for s in dataset_states(&d).iter().step_by(101) {
        let f = scaled.features(*s);
        let z = norm.normalize(*s);
        assert_eq!([f[0], f[1]], [z[0], z[1]]);
        // One multiplication each: exact to an ulp of values ≤ 1.
        assert!((f[2] - 0.1 * z[2]).abs() < 1e-15 && (f[3] - 0.1 * z[3]).abs() < 1e-15);
        let back = scaled.state_of_features(f);
        for k in 0..4 {
            assert!((back[k] - s[k]).abs() < 1e-12, "{back:?} {s:?}");
        }
    }
    // The encoder input is the features, not the plain normalised state.
    let states = &dataset_states(&d)[..3];
    let x = scaled.input(states).unwrap().to_vec2::<f32>().unwrap();
    assert_eq!(x[1][3], scaled.features(states[1])[3] as f32);
    // At 1 the field is not written, so settings (and content hashes) of models trained before
    // the field existed are unchanged; a file without it reads back as 1.
    let plain = serde_json::to_string(&VqVaeConfig::default()).unwrap();
    assert!(!plain.contains("velocity_scale"), "{plain}");
    let back: VqVaeConfig = serde_json::from_str(&plain).unwrap();
    assert_eq!(back.velocity_scale, 1.0);
    let zero = VqVaeConfig {
        velocity_scale: 0.0,
        ..VqVaeConfig::default()
    };
    assert!(
        zero.validate()
            .unwrap_err()
            .to_string()
            .contains("velocity_scale")
    );
}

#[test]
fn a_config_file_is_read_or_refused_with_its_path_and_reason() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let shipped = VqVaeConfig::read(&root.join("models/vqvae.toml")).expect("the shipped config");
    shipped.validate().expect("a valid config");
    for (path, reason) in [
        (root.join("Cargo.toml"), "not a VQ-VAE config"),
        (root.join("models/no-such.toml"), "cannot read"),
    ] {
        let err = VqVaeConfig::read(&path).unwrap_err().to_string();
        assert!(
            err.contains(reason) && err.contains(&path.display().to_string()),
            "{err}"
        );
    }
}
