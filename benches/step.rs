//! Micro-benchmarks of the DEM time step on the shared 10,000-sphere peer problem
//! (`grainbreak bench`): broad-phase detection, the pair force kernel, the gather stage
//! through a full step, and the full step. Run with `cargo bench --bench step`.
//! Throughput is reported per particle (detection, step) or per candidate pair (kernel).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use grainbreak::dem::World;
use grainbreak::dem::contact::detection::find_pairs;
use grainbreak::protocol::bench::{PEER_PACKING_CSV, bench_world};
use std::hint::black_box;

/// The peer packing as `x,y,z,radius` rows, m.
fn rows() -> Vec<[f64; 4]> {
    PEER_PACKING_CSV
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split(',')
                .map(|x| x.trim().parse().expect("number"))
                .collect();
            [v[0], v[1], v[2], v[3]]
        })
        .collect()
}

/// The benchmark world after 200 steps, so contacts carry tangential history.
fn warm_world() -> World {
    let mut w = bench_world(&rows(), 1);
    for _ in 0..200 {
        w.step().expect("finite");
    }
    w
}

fn detection(c: &mut Criterion) {
    let w = warm_world();
    let mut g = c.benchmark_group("detection");
    g.throughput(Throughput::Elements(w.particles.len() as u64));
    g.bench_function("find_pairs_10k", |b| {
        b.iter(|| {
            find_pairs(
                black_box(&w.particles.pos),
                &w.particles.radius,
                w.solver.skin,
            )
        })
    });
    g.finish();
}

fn force_kernel(c: &mut Criterion) {
    let w = warm_world();
    let mut contacts = w.contacts.clone();
    let (mut force, mut torque) = (w.force.clone(), w.torque.clone());
    let mut g = c.benchmark_group("pair_forces");
    g.throughput(Throughput::Elements(contacts.len() as u64));
    g.bench_function("compute_forces_10k", |b| {
        // The history advances each call, as in a run at a standstill: the cost is the same.
        // The sums per particle are made as the pairs are evaluated, so they are part of it.
        b.iter(|| {
            contacts.compute_forces(
                &w.particles,
                &w.pair_params,
                w.solver.dt,
                &mut force,
                &mut torque,
            )
        })
    });
    g.finish();
}

fn full_step(c: &mut Criterion) {
    let mut w = warm_world();
    let mut g = c.benchmark_group("step");
    g.throughput(Throughput::Elements(w.particles.len() as u64));
    g.bench_function("step_10k", |b| b.iter(|| w.step().expect("finite")));
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = detection, force_kernel, full_step
}
criterion_main!(benches);
