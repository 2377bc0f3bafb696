//! Realtime: the configuration the bench runs at each rate, and the ladder of rates from
//! 1 kHz up until one is not sustained.

use std::time::{Duration, Instant};

use panto_controller::{Case, Controller};
use panto_model::Config;
use panto_protocol::{Node, NodeStats, Stepping};
use panto_runtime::process::LocalTransport;

use crate::rounds::long_circle;
use crate::{local, Deploy, Realtime, Windows};

/// Rates tried after 1 kHz.
pub const LADDER_HZ: [f64; 4] = [2000.0, 5000.0, 10_000.0, 20_000.0];
/// A realtime rate is sustained when fewer ticks than this are lost (and the watchdog never
/// trips).
pub const MAX_OVERRUN_FRACTION: f64 = 1e-3;

/// The `[realtime]` options of the bench's second 1 kHz run: SCHED_FIFO 50 for each loop and
/// locked memory (no CPU pinning: which CPUs to give the loops is the deployment's choice).
pub fn realtime_options() -> panto_model::RealtimeParams {
    panto_model::RealtimeParams {
        fifo_priority: 50,
        lock_memory: true,
        ..Default::default()
    }
}

/// Realtime at 1 kHz (also with SCHED_FIFO and locked memory), then up the ladder; and the
/// highest rate sustained without real-time options.
pub(crate) fn ladder(
    deployer: &dyn Deploy,
    progress: &dyn Fn(&str),
    w: &Windows,
) -> anyhow::Result<(Vec<Realtime>, Option<f64>)> {
    let mut realtime = Vec::new();
    for (i, rate) in std::iter::once(1000.0).chain(LADDER_HZ).enumerate() {
        let window = if i == 0 {
            w.realtime_1khz
        } else {
            w.realtime_ladder
        };
        progress(&format!(
            "realtime at {rate:.0} Hz, {:.0} s: a bare timer loop, then the nodes",
            window.as_secs_f64()
        ));
        let timer = local::timer_floor(rate, window);
        let mut r = realtime_run(deployer, rate, window, Default::default())?;
        r.timer_overrun_fraction = timer;
        realtime.push(r);
        if i == 0 {
            progress(&format!(
                "realtime at {rate:.0} Hz, {:.0} s, with SCHED_FIFO and locked memory",
                window.as_secs_f64()
            ));
            let mut r = realtime_run(deployer, rate, window, realtime_options())?;
            r.timer_overrun_fraction = timer;
            realtime.push(r);
        }
    }
    let highest_sustained_hz = realtime
        .iter()
        .filter(|r| r.sustained && r.options == Default::default())
        .map(|r| r.rate_hz)
        .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.max(r))));
    Ok((realtime, highest_sustained_hz))
}

/// The realtime configuration at `rate_hz`: the DOB slowed to 200 rad/s, two steps of
/// estimate delay and a 6 ms estimate age limit, stable from 1 kHz up.
pub fn realtime_config(rate_hz: f64) -> anyhow::Result<Config> {
    // From the paper's gains (ωn = 100 rad/s, velocity filter 314 rad/s): the shipped ones
    // are tuned for 10 kHz.
    let mut config = Config::paper_gains()?;
    config.control.rate_hz = rate_hz;
    config.control.dob_gain_rad_s = 200.0;
    config.control.estimate_delay_steps = 2;
    config.control.max_estimate_age_s = 0.006;
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("{rate_hz} Hz: {e}"))?;
    Controller::from_config(&config, Case::TaskDob.mode())
        .map_err(|e| anyhow::anyhow!("{rate_hz} Hz: {e}"))?;
    Ok(config)
}

fn realtime_run(
    deployer: &dyn Deploy,
    rate_hz: f64,
    window: Duration,
    options: panto_model::RealtimeParams,
) -> anyhow::Result<Realtime> {
    let mut config = realtime_config(rate_hz)?;
    config.realtime = options;
    let deployment = deployer.deploy(&config, Stepping::Realtime, 1, LocalTransport::Tcp)?;
    let stats = |node: Node| deployment.stats(0, node);
    deployment.start(long_circle(&config))?;
    let before = stats(Node::Plant)?;
    let started = Instant::now();
    std::thread::sleep(window);
    let plant = stats(Node::Plant)?;
    let seconds = started.elapsed().as_secs_f64();
    let controller = stats(Node::Controller)?;
    let steps = plant.steps.saturating_sub(before.steps);
    let overruns = plant.overruns.saturating_sub(before.overruns);
    let trips_of = |s: &NodeStats| s.plant().map_or(0, |c| c.watchdog_trips);
    let trips = trips_of(&plant).saturating_sub(trips_of(&before));
    let controller = controller.controller().copied().unwrap_or_default();
    let overrun_fraction = if steps > 0 {
        overruns as f64 / steps as f64
    } else {
        1.0
    };
    Ok(Realtime {
        rate_hz,
        seconds,
        steps,
        overrun_fraction,
        latency_p50_us: plant.latency_p50_us,
        latency_p99_us: plant.latency_p99_us,
        latency_max_us: plant.latency_max_us,
        estimate_age_p50_us: controller.estimate_age_p50_us as f64,
        estimate_age_p99_us: controller.estimate_age_p99_us as f64,
        watchdog_trips: trips,
        sustained: steps > 0 && overrun_fraction < MAX_OVERRUN_FRACTION && trips == 0,
        timer_overrun_fraction: 0.0,
        options: plant.realtime.clone(),
    })
}
