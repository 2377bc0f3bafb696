//! One control step of each of the paper's four cases, on sensor readings from a running loop
//! (so the IK integrators and filters are in their steady state).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use panto_controller::{Case, Circle, Controller, Trajectory};
use panto_model::Config;
use panto_observer::Observer;
use panto_plant_sim::Plant;
use panto_protocol::Sensors;

fn control_steps(c: &mut Criterion) {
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
    // Readings from a short run, replayed in a loop.
    let Ok(mut plant) = Plant::from_config(&config, circle.sample(0.0).position_m.into(), 1) else {
        return;
    };
    let readings: Vec<Sensors> = (0..1000)
        .map(|_| {
            let s = plant.sensors();
            plant.brake();
            s
        })
        .collect();
    let mut group = c.benchmark_group("control step");
    for case in Case::ALL {
        let Ok(mut controller) = Controller::from_config(&config, case.mode()) else {
            return;
        };
        if controller
            .set_trajectory(Trajectory::Circle(circle))
            .is_err()
        {
            return;
        }
        let mut observer = Observer::from_config(&config);
        let estimate = observer.step(&readings[0]);
        let mut i = 0;
        group.bench_function(case.name(), |b| {
            b.iter(|| {
                i = (i + 1) % readings.len();
                let mut s = readings[i];
                s.header.seq = controller.stats().steps;
                black_box(controller.step(black_box(&s), Some(&estimate)))
            })
        });
    }
    group.finish();
    let mut observer = Observer::from_config(&config);
    let mut i = 0;
    c.bench_function("observer step (joint + task DOB)", |b| {
        b.iter(|| {
            i = (i + 1) % readings.len();
            black_box(observer.step(black_box(&readings[i])))
        })
    });
}

criterion_group!(benches, control_steps);
criterion_main!(benches);
