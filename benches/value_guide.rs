//! The value guide's input gradient (locomotion specification §9.2: "the guide gradient costs
//! at most two value forwards"): for the Hopper-sized value network (transition 14, dim 32,
//! multipliers (1, 2, 4), H = 32) at batch 1 on one thread, the median time of
//!
//! - one forward pass on the frozen network;
//! - one input gradient by the hand-written reverse pass (`ValueNet::gradient`);
//! - the same gradient by candle's reverse mode on a tracked input (the previous method);
//! - one denoiser forward of the U-Net the guide steers (transition 14, dim 32, (1, 2, 4)),
//!
//! each over 200 calls, median of five runs, with the ratios to the value forward. Random
//! weights: the cost does not depend on their values.
//!
//! Run with `RAYON_NUM_THREADS=1 cargo bench --bench value_guide`.

mod common;

use std::hint::black_box;

use candle_core::Var;
use g2sd::nn::{ParamStore, TemporalUnet, UnetConfig, ValueConfig, ValueNet};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use common::time;

const CALLS: usize = 200;
const RUNS: usize = 5;
const H: usize = 32;

fn main() {
    println!("machine: {} (one thread)", g2sd::io::machine_name());
    let config = ValueConfig {
        transition_dim: 14,
        dim: 32,
        dim_mults: vec![1, 2, 4],
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let params = ParamStore::init(&config.param_specs(H), &mut rng).expect("valid specs");
    let net = ValueNet::new(&config, &params.detached(), H, (0.0, 1.0)).expect("valid network");
    let unet_config = UnetConfig::diffuser(14, 32, &[1, 2, 4]);
    let unet_params = ParamStore::init(&unet_config.param_specs(), &mut rng).expect("valid specs");
    let unet = TemporalUnet::new(&unet_config, &unet_params.detached()).expect("valid network");
    let x = g2sd::diffusion::sampler_gaussian(&mut rng, (1, H, 14)).expect("a tensor");
    let t = [10usize];
    let per_call = |f: &mut dyn FnMut()| {
        time(RUNS, || {
            for _ in 0..CALLS {
                f();
            }
        }) / CALLS as f64
    };
    let forward = per_call(&mut || {
        black_box(net.forward(&x, &t).expect("forward"));
    });
    let manual = per_call(&mut || {
        black_box(net.gradient(&x, &t).expect("gradient"));
    });
    let reverse = per_call(&mut || {
        let var = Var::from_tensor(&x).expect("a variable");
        let y = net.forward_raw(var.as_tensor(), &t).expect("forward");
        let grads = y.sum_all().expect("sum").backward().expect("backward");
        black_box(grads.get(var.as_tensor()).cloned());
    });
    let denoiser = per_call(&mut || {
        black_box(unet.forward(&x, &t).expect("forward"));
    });
    let ms = |s: f64| 1e3 * s;
    println!(
        "value forward {:.3} ms; gradient, hand-written {:.3} ms ({:.2} forwards); gradient, \
         reverse mode {:.3} ms ({:.2} forwards; {:.2}x the hand-written); denoiser forward {:.3} ms",
        ms(forward),
        ms(manual),
        manual / forward,
        ms(reverse),
        reverse / forward,
        reverse / manual,
        ms(denoiser)
    );
}
