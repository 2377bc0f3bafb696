//! What the bench measures without a bus: the in-process closed loop, and the bare timer loop
//! that gives the machine's own overrun floor for the realtime part.

use std::hint::black_box;
use std::time::{Duration, Instant};

use panto_controller::{Case, Controller, Trajectory};
use panto_model::Config;
use panto_sim::closed_loop::ClosedLoop;

use crate::{long_circle, InProcess};

/// A loop that does nothing but sleep to absolute deadlines at `rate_hz`, with the plant's
/// rule: a tick more than a whole period late is an overrun (and the schedule restarts from
/// now). Returns overruns per tick: what the machine's timer and scheduler allow any loop.
pub fn timer_floor(rate_hz: f64, window: Duration) -> f64 {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let end = Instant::now() + window;
    let mut next = Instant::now() + period;
    let (mut ticks, mut overruns) = (0u64, 0u64);
    while Instant::now() < end {
        ticks += 1;
        let now = Instant::now();
        if now > next + period {
            overruns += 1;
            next = now + period;
        } else {
            if let Some(left) = next.checked_duration_since(now) {
                std::thread::sleep(left);
            }
            next += period;
        }
    }
    overruns as f64 / ticks.max(1) as f64
}

/// The closed loop of `case` in this thread for `window`: steps per second; then the control
/// side alone (observer and controller, as a robot would run them) on the sensor samples of
/// the same loop, recorded first.
pub fn in_process(case: Case, window: Duration) -> anyhow::Result<InProcess> {
    let config = Config::default_config()?;
    let trajectory = Trajectory::Circle(long_circle(&config));
    let fresh = || ClosedLoop::new(&config, case.mode(), trajectory.clone(), 1);
    let mut sim = fresh()?;
    // Warm caches and the branch predictor (bounded in time: a debug build is slow).
    let warm = Instant::now();
    while warm.elapsed() < window / 5 {
        for _ in 0..100 {
            black_box(sim.step());
        }
    }
    let start = Instant::now();
    let mut steps = 0u64;
    while start.elapsed() < window {
        for _ in 0..1000 {
            black_box(sim.step());
        }
        steps += 1000;
    }
    let steps_per_s = steps as f64 / start.elapsed().as_secs_f64();

    // The same run's sensor samples (at most 10 s of simulated time), then only the control
    // side on them, with the loop's estimate delay.
    let recorded = steps.min(100_000) as usize;
    let mut sim = fresh()?;
    let sensors: Vec<_> = (0..recorded).map(|_| sim.step().sensors).collect();
    let mut observer = panto_observer::Observer::from_config(&config);
    let mut controller = Controller::from_config(&config, case.mode())?;
    controller.set_trajectory(trajectory)?;
    let d = config.control.estimate_delay_steps as usize;
    let mut estimates = std::collections::VecDeque::with_capacity(d + 1);
    let start = Instant::now();
    for s in &sensors {
        estimates.push_back(observer.step(s));
        let delayed = if estimates.len() > d {
            estimates.pop_front()
        } else {
            None
        };
        black_box(controller.step(s, delayed.as_ref()));
    }
    let control_steps_per_s = sensors.len() as f64 / start.elapsed().as_secs_f64();
    Ok(InProcess {
        case: case.name().to_string(),
        steps_per_s,
        control_steps_per_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timer_floor_counts_ticks_lost() {
        // 1 kHz for 50 ms: a fraction in [0, 1] (this machine's figure, not asserted).
        let f = timer_floor(1000.0, Duration::from_millis(50));
        assert!((0.0..=1.0).contains(&f), "{f}");
    }
}
