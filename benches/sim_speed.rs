//! Speed of the fast headless simulator against real time: a 60 s episode of
//! primitives played back to back (physics + the real onboard logic + protocol
//! encoding and decoding), as simulated seconds per wall second.
//!
//! `cargo bench --bench sim_speed` prints the ratio (real time = 1x; the target is
//! at least 100x on one core, i.e. a 60 s episode in 0.6 s or less) and lets
//! criterion time the episode.

use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

use brittlestar::config::TankConfig;
use brittlestar::primitives::PrimitiveLibrary;
use brittlestar::sim::headless::HeadlessSim;
use brittlestar::sim::SimConfig;
use criterion::{criterion_group, criterion_main, Criterion};

fn library() -> PrimitiveLibrary {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/primitives.toml");
    match PrimitiveLibrary::load(&path) {
        Ok(lib) => lib,
        Err(e) => panic!("{e}"),
    }
}

/// Plays primitives until 60 s of simulated time have passed; returns the
/// simulated seconds.
fn episode(lib: &PrimitiveLibrary, seed: u64) -> f64 {
    let mut sim = match HeadlessSim::new(&SimConfig::default(), &TankConfig::default(), seed) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    let start = sim.now_s();
    let mut k = 0;
    while sim.now_s() - start < 60.0 {
        let p = &lib.primitives[k % lib.primitives.len()];
        black_box(sim.run_primitive(p));
        k += 1;
    }
    sim.now_s() - start
}

fn bench(c: &mut Criterion) {
    let lib = library();
    let wall = Instant::now();
    let simulated = episode(&lib, 1);
    let wall_s = wall.elapsed().as_secs_f64();
    println!(
        "headless episode: {simulated:.1} s simulated in {:.3} s wall = {:.0}x real time \
         (baseline: real time = 1x; target >= 100x)",
        wall_s,
        simulated / wall_s
    );
    let mut group = c.benchmark_group("headless");
    group.sample_size(10);
    group.bench_function("episode_60s", |b| b.iter(|| episode(&lib, 1)));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
