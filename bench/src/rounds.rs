//! Floor and lockstep in rounds, on each one-host setup, and the scale part: the figures that
//! compare the loop with Zenoh's own round trip.

use std::time::{Duration, Instant};

use panto_controller::Circle;
use panto_model::Config;
use panto_protocol::{Node, Stepping};
use panto_runtime::process::LocalTransport;

use crate::{
    floor, median, BenchOptions, Deploy, Deployment, Floor, Lockstep, OneHost, Scale, Windows,
};

/// Floor and lockstep in rounds: lockstep d = 1 and d = 0 on TCP, and d = 1 on the other
/// one-host setups (Unix sockets; both transports placed on CPUs), each beside its own floor in
/// every round. The floor reported is the median round's.
pub(crate) fn in_rounds(
    options: &BenchOptions,
    deployer: &dyn Deploy,
    progress: &dyn Fn(&str),
    w: &Windows,
) -> anyhow::Result<(Floor, Vec<Lockstep>, Vec<OneHost>)> {
    // Floor and lockstep alternate in rounds, so that a slow spell of the machine weighs on
    // both; each figure is the median of its rounds, each ratio the median of the rounds'.
    let (deployments, mut running) = start_setups(deployer, progress)?;
    let mut floors: Vec<Floor> = Vec::new();
    let mut rates: Vec<Vec<f64>> = vec![Vec::new(); deployments.len()];
    for round in 1..=w.rounds {
        progress(&format!(
            "round {round}/{}: zenoh ping-pong, then lockstep d = 1 and d = 0; the same d = 1 {}",
            w.rounds,
            running
                .iter()
                .map(|(setup, _)| setup.name())
                .collect::<Vec<_>>()
                .join("; ")
        ));
        floors.push(floor::floor(
            options,
            w.warmup,
            w.floor,
            LocalTransport::Tcp,
            None,
        )?);
        for (i, (_, deployment)) in deployments.iter().enumerate() {
            rates[i].push(
                lockstep_rates(deployment.as_ref(), w.warmup, w.lockstep)?
                    .iter()
                    .sum(),
            );
            deployment.stop()?;
        }
        for (setup, deployment) in &mut running {
            setup.floors.push(
                floor::floor(
                    options,
                    w.warmup,
                    w.floor,
                    setup.transport,
                    setup.placement.as_ref(),
                )?
                .round_trips_per_s,
            );
            setup.rates.push(
                lockstep_rates(deployment.as_ref(), w.warmup, w.lockstep)?
                    .iter()
                    .sum::<f64>(),
            );
            deployment.stop()?;
        }
    }
    // The nodes stop here; the setups keep their figures.
    let setups: Vec<Setup> = running.into_iter().map(|(setup, _)| setup).collect();
    let floor_rates: Vec<f64> = floors.iter().map(|f| f.round_trips_per_s).collect();
    let floor = median_floor(&floors)?;
    let mut lockstep = Vec::new();
    let tcp_rates = rates[0].clone();
    for ((d, deployment), rounds) in deployments.iter().zip(rates) {
        let missing = deployment
            .stats(0, Node::Controller)
            .map(|s| s.controller().map_or(0, |c| c.estimates_missing))
            .unwrap_or(0);
        lockstep.push(Lockstep {
            d: *d,
            steps_per_s: median(&rounds),
            ratio_to_floor: median(&ratios(&rounds, &floor_rates)),
            estimates_missing: missing,
            rounds,
        });
    }
    drop(deployments);
    let tcp = Setup {
        transport: LocalTransport::Tcp,
        placement: None,
        floors: floor_rates.clone(),
        rates: tcp_rates.clone(),
    };
    let one_host = std::iter::once(tcp)
        .chain(setups)
        .map(|setup| setup.report(&tcp_rates))
        .collect();
    Ok((floor, lockstep, one_host))
}

/// Lockstep on TCP with estimate delay d.
type ByDelay = (u32, Box<dyn Deployment>);
/// Lockstep d = 1 on another one-host setup.
type BySetup = (Setup, Box<dyn Deployment>);

/// The nodes of every one-host setup, started once for all the rounds: lockstep d = 1 and
/// d = 0 on TCP, then d = 1 on the others, Unix sockets and both transports with the nodes
/// placed on CPUs (checked granted).
fn start_setups(
    deployer: &dyn Deploy,
    progress: &dyn Fn(&str),
) -> anyhow::Result<(Vec<ByDelay>, Vec<BySetup>)> {
    let mut deployments = Vec::new();
    for d in [1, 0] {
        progress(&format!("starting the nodes for lockstep, d = {d}"));
        let mut config = Config::default_config()?;
        config.control.estimate_delay_steps = d;
        deployments.push((
            d,
            deployer.deploy(&config, Stepping::Lockstep, 1, LocalTransport::Tcp)?,
        ));
    }
    let placed = placement(&panto_runtime::realtime::allowed_cpus());
    let mut wanted = vec![(LocalTransport::Unix, None)];
    if let Some(p) = placed {
        wanted.extend([
            (LocalTransport::Tcp, Some(p)),
            (LocalTransport::Unix, Some(p)),
        ]);
    }
    let mut running = Vec::new();
    for (transport, placement) in wanted {
        let setup = Setup {
            transport,
            placement,
            floors: Vec::new(),
            rates: Vec::new(),
        };
        progress(&format!(
            "starting the nodes for lockstep, d = 1, {}",
            setup.name()
        ));
        let mut config = Config::default_config()?;
        config.realtime = placement.unwrap_or_default();
        let deployment = deployer.deploy(&config, Stepping::Lockstep, 1, transport)?;
        if placement.is_some() {
            granted(deployment.as_ref())?;
        }
        running.push((setup, deployment));
    }
    Ok((deployments, running))
}

/// The floor of the median round, with every round's rate.
fn median_floor(floors: &[Floor]) -> anyhow::Result<Floor> {
    let floor_rates: Vec<f64> = floors.iter().map(|f| f.round_trips_per_s).collect();
    let median_floor = median(&floor_rates);
    let mut floor = floors
        .iter()
        .min_by(|a, b| {
            (a.round_trips_per_s - median_floor)
                .abs()
                .total_cmp(&(b.round_trips_per_s - median_floor).abs())
        })
        .cloned()
        .ok_or_else(|| anyhow::anyhow!("no floor round"))?;
    floor.round_trips_per_s = median_floor;
    floor.rounds = floor_rates;
    Ok(floor)
}

/// 1, 2, 4, 8 robots (as asked) in lockstep on one bus, and each count's speed-up over one.
pub(crate) fn scale(
    options: &BenchOptions,
    deployer: &dyn Deploy,
    progress: &dyn Fn(&str),
    w: &Windows,
) -> anyhow::Result<Vec<Scale>> {
    let mut scale: Vec<Scale> = Vec::new();
    for &robots in &options.scale {
        progress(&format!("scale: {robots} robot(s) in lockstep on one bus"));
        let config = Config::default_config()?;
        let deployment =
            deployer.deploy(&config, Stepping::Lockstep, robots, LocalTransport::Tcp)?;
        let per_robot = lockstep_rates(deployment.as_ref(), w.warmup, w.scale)?;
        scale.push(Scale {
            robots,
            aggregate_steps_per_s: per_robot.iter().sum(),
            per_robot_steps_per_s: per_robot,
            speedup: None,
        });
    }
    if let Some(one) = scale
        .iter()
        .find(|s| s.robots == 1)
        .map(|s| s.aggregate_steps_per_s)
    {
        for s in &mut scale {
            s.speedup = Some(s.aggregate_steps_per_s / one);
        }
    }
    Ok(scale)
}

/// Where the bench's placed setups run the nodes, from the CPUs this process may use: the
/// plant on the first, the controller on the second, and the observer at SCHED_IDLE on a third
/// or, with two, beside the controller (which waits while the plant integrates, when the
/// observer steps at d = 1; SCHED_IDLE lets the controller's step take the CPU from it at once).
/// None with fewer than two CPUs.
pub fn placement(cpus: &[u16]) -> Option<panto_model::RealtimeParams> {
    let cpu = |c: u16| panto_model::CpuSet::of(&[c]).ok();
    let (plant, controller) = (cpu(*cpus.first()?)?, cpu(*cpus.get(1)?)?);
    let observer = match cpus.get(2) {
        Some(&c) => cpu(c)?,
        None => controller,
    };
    Some(panto_model::RealtimeParams {
        plant_cpus: plant,
        controller_cpus: controller,
        observer_cpus: observer,
        observer_idle: true,
        ..Default::default()
    })
}

/// A placement as the report says it.
pub fn describe_placement(p: &panto_model::RealtimeParams) -> String {
    format!(
        "plant CPU {}, controller CPU {}, observer CPU {}{}",
        p.plant_cpus,
        p.controller_cpus,
        p.observer_cpus,
        if p.observer_idle {
            " at SCHED_IDLE"
        } else {
            ""
        }
    )
}

/// Checks that every node of a placed deployment got its placement (a figure of nodes the
/// system did not place would be reported as placed).
fn granted(deployment: &dyn Deployment) -> anyhow::Result<()> {
    for node in Node::ALL {
        let realtime = deployment.stats(0, node)?.realtime;
        if !realtime.refused.is_empty() {
            return Err(anyhow::anyhow!(
                "placing the {node}: refused {}",
                realtime.refused.join("; ")
            ));
        }
    }
    Ok(())
}

/// One one-host setup and its figures, round by round.
struct Setup {
    transport: LocalTransport,
    placement: Option<panto_model::RealtimeParams>,
    floors: Vec<f64>,
    rates: Vec<f64>,
}

impl Setup {
    fn name(&self) -> String {
        match self.placement {
            None => format!("on {}", self.transport.name()),
            Some(_) => format!("on {}, placed", self.transport.name()),
        }
    }

    /// Medians of the rounds, ratios against its own floor and TCP's lockstep round by round.
    fn report(self, tcp_rates: &[f64]) -> OneHost {
        OneHost {
            transport: self.transport.name().to_string(),
            placement: self.placement.as_ref().map(describe_placement),
            floor_round_trips_per_s: median(&self.floors),
            lockstep_steps_per_s: median(&self.rates),
            ratio_to_floor: median(&ratios(&self.rates, &self.floors)),
            ratio_to_tcp: median(&ratios(&self.rates, tcp_rates)),
            floor_rounds: self.floors,
            lockstep_rounds: self.rates,
        }
    }
}

/// Round by round, `a` over `b` (rates of the same rounds).
fn ratios(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x / y).collect()
}

/// A long circle: the loop keeps stepping for the whole window.
pub fn long_circle(config: &Config) -> Circle {
    let mut circle = panto_sim::experiment::circle(config, 50e-6);
    circle.turns = 1e4;
    circle
}

/// Steps per second of each robot of `deployment` over `window`, after a long circle started
/// and `warmup`, from the plants' own step counters (the bench adds no traffic to the loop).
fn lockstep_rates(
    deployment: &dyn Deployment,
    warmup: Duration,
    window: Duration,
) -> anyhow::Result<Vec<f64>> {
    let config = Config::default_config()?;
    deployment.start(long_circle(&config))?;
    std::thread::sleep(warmup);
    let before = plant_steps(deployment)?;
    std::thread::sleep(window);
    let after = plant_steps(deployment)?;
    Ok(before
        .iter()
        .zip(&after)
        .map(|((s0, t0), (s1, t1))| {
            let dt = t1.duration_since(*t0).as_secs_f64();
            if dt > 0.0 {
                s1.saturating_sub(*s0) as f64 / dt
            } else {
                0.0
            }
        })
        .collect())
}

/// Each plant's step count, with when its reply came.
fn plant_steps(deployment: &dyn Deployment) -> anyhow::Result<Vec<(u64, Instant)>> {
    (0..deployment.robots())
        .map(|r| {
            deployment
                .stats(r, Node::Plant)
                .map(|s| (s.steps, Instant::now()))
                .map_err(|e| anyhow::anyhow!("robot r{r}: {e}"))
        })
        .collect()
}
