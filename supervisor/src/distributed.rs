//! The experiment across processes: the same cases, scored the same way, on the real nodes.
//!
//! Each lockstep case resets the three nodes ([`start_circle`]), commands the circle and
//! scores the Truth stream. With the same configuration, seed and
//! estimate delay the trajectory is bit-identical to the in-process [`crate::experiment`].

use std::time::{Duration, Instant};

use panto_bus::Subscriber;
use panto_controller::{Case, Circle};
use panto_model::Config;
use panto_protocol::{keys, Header, ResetRequest, TrajectoryCommand, Truth};

use crate::client::Client;
use crate::experiment::{circle, CaseResult, CircleSpec, Scorer};

/// Longest silence on the Truth stream before a run is declared stalled.
const STALL: Duration = Duration::from_secs(10);

/// Progress of a run: (steps received, steps expected).
pub type Progress<'a> = &'a mut dyn FnMut(u64, u64);

/// Collects Truth(start + k) for k = 0..scorer.steps into `scorer` and returns how many
/// scored samples never arrived (zero in lockstep, where every step is waited for; a realtime stream
/// may lose samples under load, and they are skipped, not waited for). `positions` (if given)
/// receives every true position in order, for bit-exact comparisons.
pub fn collect(
    truth: &mut Subscriber<Truth>,
    epoch: u32,
    start_seq: u64,
    scorer: &mut Scorer,
    mut positions: Option<&mut Vec<[f64; 2]>>,
    progress: Progress<'_>,
) -> Result<u64, String> {
    let mut next = 0u64;
    let mut missing = 0u64;
    let mut last_progress = Instant::now();
    while next < scorer.steps {
        match truth.recv_timeout(Duration::from_millis(100)) {
            // Other runs, steps before the start, and the plant's republished samples.
            Some(t) if t.header.epoch != epoch || t.header.seq < start_seq + next => {}
            Some(t) => {
                let k = t.header.seq - start_seq;
                // Only gaps in the scored window matter (a follower that subscribes as the
                // circle starts may miss the first, unscored samples).
                missing += k.saturating_sub(next.max(scorer.first_scored()));
                scorer.push(k, t.position_m);
                if let Some(p) = positions.as_deref_mut() {
                    p.push(t.position_m);
                }
                next = k + 1;
                last_progress = Instant::now();
                if next % 1000 == 0 || next >= scorer.steps {
                    progress(next.min(scorer.steps), scorer.steps);
                }
            }
            None => {}
        }
        if last_progress.elapsed() > STALL {
            return Err(format!(
                "no new truth sample for {STALL:?} at step {next} of {}: the loop stalled",
                scorer.steps
            ));
        }
    }
    Ok(missing)
}

/// A run number no earlier reset of this process used (wrapping), starting at a value drawn
/// from the clock so that two supervisors in a row do not reuse each other's.
fn next_epoch() -> u32 {
    use std::sync::atomic::{AtomicU32, Ordering};
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let seed = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.subsec_nanos() | 1);
    let _ = NEXT.compare_exchange(0, seed, Ordering::Relaxed, Ordering::Relaxed);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// Resets the three nodes into a new run (controller first, so that the plant waits at step
/// 0; then the observer; then the plant, at the circle's start with `seed`) and commands the
/// circle. Returns the run's epoch and, with `subscribe_truth`, a Truth subscription opened
/// before the plant's reset, so that no step of the run is missed.
pub fn start_circle(
    client: &Client,
    circle: Circle,
    case: Case,
    seed: u64,
    subscribe_truth: bool,
) -> Result<(u32, Option<Subscriber<Truth>>), String> {
    let mode = case.mode();
    let err = |e: crate::client::ClientError| e.to_string();
    let epoch = next_epoch();
    let reset = ResetRequest {
        header: Header::new(0, 0).in_epoch(epoch),
        seed,
        position_m: Some(circle.sample(0.0).position_m.into()),
        measurement: Some(mode.measurement),
        dob: Some(mode.dob),
    };
    for node in ["controller", "observer"] {
        let ack = client.reset(node, &reset).map_err(err)?;
        if !ack.accepted {
            return Err(format!("{node} refused the reset: {}", ack.reason));
        }
    }
    let truth = match subscribe_truth {
        true => Some(
            client
                .bus
                .subscriber::<Truth>(&keys::truth(&client.robot), 1 << 16)
                .map_err(|e| e.to_string())?,
        ),
        false => None,
    };
    let ack = client.reset("plant", &reset).map_err(err)?;
    if !ack.accepted {
        return Err(format!("plant refused the reset: {}", ack.reason));
    }
    let ack = client
        .trajectory(TrajectoryCommand::Circle(circle.into()))
        .map_err(err)?;
    if !ack.accepted {
        return Err(format!("circle refused: {}", ack.reason));
    }
    Ok((epoch, truth))
}

/// One lockstep case on the running nodes, from a reset; scored like the in-process run.
pub fn run_case(
    client: &Client,
    config: &Config,
    case: Case,
    spec: &CircleSpec,
    seed: u64,
    positions: Option<&mut Vec<[f64; 2]>>,
    progress: Progress<'_>,
) -> Result<CaseResult, String> {
    let circle: Circle = circle(config, spec.radius_m);
    let err = |e: crate::client::ClientError| e.to_string();
    let (epoch, truth) = start_circle(client, circle, case, seed, true)?;
    let mut truth = truth.ok_or("no truth subscription")?;
    let mut scorer = Scorer::new(circle, config.control.period_s());
    let missing = collect(&mut truth, epoch, 0, &mut scorer, positions, progress)?;
    if missing > 0 {
        return Err(format!("{missing} truth samples lost in lockstep"));
    }
    let stats = client.stats("controller").map_err(err)?;
    let counter = |name: &str| stats.counter(name).unwrap_or(0);
    Ok(CaseResult {
        case: case.name(),
        circle: spec.name.clone(),
        error: scorer.summary(),
        rate_hz: config.control.rate_hz,
        seed,
        steps: scorer.steps,
        saturated_steps: counter("saturated"),
        faults: counter("faults"),
    })
}
