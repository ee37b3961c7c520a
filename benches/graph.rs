//! Graph benchmarks: building the latent graph from the 4M-row dataset, routing with a certificate
//! at Z = 256 and Z = 4096 codes, and checking a certificate; VQ-VAE encoding if the shipped model
//! is present. One thread, median of several runs.
//!
//! Run with `cargo bench --bench graph` from the repository root (the dataset is regenerated into
//! `data/` if absent). The discretisation is a uniform position grid, so the numbers depend only
//! on the code count, not on a trained model.

mod common;

use std::hint::black_box;
use std::path::Path;

use g2sd::certify::{RouteCertificate, check_route};
use g2sd::dataset::{Dataset, GeneratorConfig, generate};
use g2sd::env::{Layout, LayoutName, Scene};
use g2sd::graph::{GraphConfig, LatentGraph, PruneConfig, RouteQuery, SafeGraph};

use common::time;

/// The code of a position on a `side × side` grid over the maze's extent.
fn grid_code(layout: &Layout, side: usize, p: [f64; 2]) -> u32 {
    let (lo, hi) = layout.extent();
    let cell = |v: f64, k: usize| {
        (((v - lo[k]) / (hi[k] - lo[k]) * side as f64).floor() as usize).min(side - 1)
    };
    (cell(p[0], 0) * side + cell(p[1], 1)) as u32
}

/// Codes of every dataset row and the grid cells' centres as prototypes.
fn grid_codes(data: &Dataset, layout: &Layout, side: usize) -> (Vec<u32>, Vec<[f64; 4]>) {
    let (lo, hi) = layout.extent();
    let codes = (0..data.len())
        .map(|i| {
            let o = data.observation(i);
            grid_code(layout, side, [f64::from(o[0]), f64::from(o[1])])
        })
        .collect();
    let protos = (0..side * side)
        .map(|k| {
            let (r, c) = (k / side, k % side);
            let x = lo[0] + (r as f64 + 0.5) / side as f64 * (hi[0] - lo[0]);
            let y = lo[1] + (c as f64 + 0.5) / side as f64 * (hi[1] - lo[1]);
            [x, y, 0.0, 0.0]
        })
        .collect();
    (codes, protos)
}

fn main() {
    let cpu = g2sd::io::machine_name();
    println!("machine: {cpu} (one thread)");
    let path = Path::new("data/maze2d-large.safetensors");
    let data = Dataset::load(path).unwrap_or_else(|_| {
        let d = generate(&GeneratorConfig::default(), |_| {}).expect("generation succeeds");
        d.save(path).expect("writable data/");
        d
    });
    let layout = Layout::named(LayoutName::Large);
    let scene = Scene::load("paper").expect("shipped scene");
    for side in [16usize, 64] {
        let (codes, protos) = grid_codes(&data, &layout, side);
        let build = time(3, || {
            black_box(
                LatentGraph::build(&data, &codes, &protos, GraphConfig::default(), "grid").unwrap(),
            );
        });
        let mut graph =
            LatentGraph::build(&data, &codes, &protos, GraphConfig::default(), "grid").unwrap();
        let annotate = time(3, || {
            let mut g = graph.clone();
            g.annotate(&data, &codes, &scene).unwrap();
            black_box(g);
        });
        graph.annotate(&data, &codes, &scene).unwrap();
        graph.content_hash = graph.compute_hash();
        let safe = SafeGraph::new(&graph, &scene, PruneConfig::default()).unwrap();
        let start = [1.0, 1.0];
        let goal = [7.0, 9.0];
        let code_of = |p: [f64; 2]| grid_code(&layout, side, p);
        let query = RouteQuery {
            start,
            start_code: code_of(start),
            goal,
            goal_code: code_of(goal),
        };
        let reps = 200;
        let route_time = time(5, || {
            for _ in 0..reps {
                let r = safe.route(&query).unwrap();
                black_box(RouteCertificate::issue(&safe, &r, start, goal));
            }
        }) / reps as f64;
        let route = safe.route(&query).unwrap();
        let cert = RouteCertificate::issue(&safe, &route, start, goal);
        let check_time = time(5, || {
            for _ in 0..reps {
                assert!(check_route(&cert, &graph, &scene).valid);
            }
        }) / reps as f64;
        println!(
            "Z = {:5} ({} valid nodes, {} edges): build {:.3} s, annotate one scene {:.3} s, route + certificate {:.3} ms, check {:.3} ms",
            side * side,
            graph.valid_nodes(),
            graph.edges.len(),
            build,
            annotate,
            route_time * 1e3,
            check_time * 1e3
        );
    }
    if let Ok((vq, _)) = g2sd::vq::VqVae::load(Path::new("models/vqvae.safetensors")) {
        let states = g2sd::vq::dataset_states(&data);
        let enc = time(3, || {
            black_box(vq.encode(&states).unwrap());
        });
        println!("VQ-VAE encoding of {} states: {:.2} s", states.len(), enc);
    }
}
