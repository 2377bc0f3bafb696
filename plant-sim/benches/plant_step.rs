//! One plant step: a control period of truth dynamics (RK4 on the configured sub-steps) plus
//! encoder and PSD sampling.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use panto_model::Config;
use panto_plant_sim::Plant;
use panto_protocol::{Command, Header};

fn plant_step(c: &mut Criterion) {
    let Ok(config) = Config::default_config() else {
        return;
    };
    let Ok(mut plant) = Plant::from_config(&config, [0.01505, 0.065], 1) else {
        return;
    };
    let command = Command {
        header: Header::new(0, 0),
        current_a: [1e-3, -1e-3],
        estimate_seq: None,
    };
    c.bench_function("plant step (4 RK4 sub-steps)", |b| {
        b.iter(|| {
            plant.step(black_box(&command));
            black_box(plant.sensors())
        })
    });
}

criterion_group!(benches, plant_step);
criterion_main!(benches);
