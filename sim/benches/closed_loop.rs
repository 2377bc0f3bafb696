//! The in-process closed loop (plant + observer + controller, lockstep, d = 1) per case:
//! criterion reports the time of 1000 control periods, i.e. steps/s = 1000 / time.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use panto_controller::{Case, Circle, Trajectory};
use panto_model::Config;
use panto_sim::closed_loop::ClosedLoop;

fn closed_loop(c: &mut Criterion) {
    let Ok(config) = Config::default_config() else {
        return;
    };
    let circle = Circle {
        center_m: [0.015, 0.065],
        radius_m: 50e-6,
        period_s: 2.0,
        turns: 1e5,
        ramp_s: 0.5,
    };
    let mut group = c.benchmark_group("closed loop, 1000 steps");
    group.throughput(Throughput::Elements(1000));
    for case in Case::ALL {
        let Ok(mut sim) = ClosedLoop::new(&config, case.mode(), Trajectory::Circle(circle), 1)
        else {
            return;
        };
        group.bench_function(case.name(), |b| {
            b.iter(|| {
                for _ in 0..1000 {
                    black_box(sim.step());
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, closed_loop);
criterion_main!(benches);
