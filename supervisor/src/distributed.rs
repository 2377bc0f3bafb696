//! The experiment across processes: the same cases, scored the same way, on the real nodes.
//!
//! Each lockstep case resets the three nodes ([`start_circle`]), commands the circle and
//! scores the Truth stream. With the same configuration, seed and
//! estimate delay the trajectory is bit-identical to the in-process [`panto_sim::experiment`].

use std::sync::Arc;
use std::time::{Duration, Instant};

use panto_bus::Subscriber;
use panto_controller::{Case, Circle, Mode};
use panto_model::Config;
use panto_path::TimedPath;
use panto_protocol::{keys, Header, Node, ResetRequest, TrajectoryCommand, Truth};

use crate::client::{Client, ClientError};
use panto_sim::experiment::{circle, CaseResult, CircleSpec, Scorer};
use panto_sim::paths::{PathResult, PathScorer};

/// Why a case across processes did not run to its end.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Client(#[from] ClientError),
    #[error(transparent)]
    Bus(#[from] panto_bus::BusError),
    #[error("{node} refused the reset: {reason}")]
    ResetRefused { node: Node, reason: String },
    #[error("circle refused: {0}")]
    CircleRefused(String),
    #[error("path refused: {0}")]
    PathRefused(String),
    #[error("no new truth sample for {STALL:?} at step {step} of {steps}: the loop stalled")]
    Stalled { step: u64, steps: u64 },
    #[error("{0} truth samples lost in lockstep")]
    Lost(u64),
    #[error("the controller did not start the motion within 5 s (is the plant running?)")]
    NotStarted,
}

/// What [`collect`] feeds with a run's truth: a circle's [`Scorer`] or a [`PathScorer`].
pub trait TruthScorer {
    /// Steps of the run.
    fn steps(&self) -> u64;
    /// The first step scored (a loss before it is not counted).
    fn first_scored(&self) -> u64;
    fn push(&mut self, k: u64, truth: &Truth);
}

impl TruthScorer for Scorer {
    fn steps(&self) -> u64 {
        self.steps
    }
    fn first_scored(&self) -> u64 {
        Scorer::first_scored(self)
    }
    fn push(&mut self, k: u64, truth: &Truth) {
        Scorer::push(self, k, truth.position_m);
    }
}

impl TruthScorer for PathScorer {
    fn steps(&self) -> u64 {
        self.steps
    }
    fn first_scored(&self) -> u64 {
        0
    }
    fn push(&mut self, k: u64, truth: &Truth) {
        PathScorer::push(self, k, truth);
    }
}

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
    scorer: &mut dyn TruthScorer,
    mut positions: Option<&mut Vec<[f64; 2]>>,
    progress: Progress<'_>,
) -> Result<u64, RunError> {
    let mut next = 0u64;
    let mut missing = 0u64;
    let mut last_progress = Instant::now();
    let steps = scorer.steps();
    while next < steps {
        match truth.recv_timeout(Duration::from_millis(100)) {
            // Other runs, steps before the start, and the plant's republished samples.
            Some(t) if t.header.epoch != epoch || t.header.seq < start_seq + next => {}
            Some(t) => {
                let k = t.header.seq - start_seq;
                // Only gaps in the scored window matter (a follower that subscribes as the
                // circle starts may miss the first, unscored samples).
                missing += k.saturating_sub(next.max(scorer.first_scored()));
                scorer.push(k, &t);
                if let Some(p) = positions.as_deref_mut() {
                    p.push(t.position_m);
                }
                next = k + 1;
                last_progress = Instant::now();
                if next % 1000 == 0 || next >= steps {
                    progress(next.min(steps), steps);
                }
            }
            None => {}
        }
        if last_progress.elapsed() > STALL {
            return Err(RunError::Stalled { step: next, steps });
        }
    }
    Ok(missing)
}

/// Resets a robot's nodes in the one order that starts a new run cleanly: the controller and
/// the observer first, so that both wait for the plant's new run, then `before_plant` (e.g. a
/// subscription that must see the run from its first sample), then the plant, whose first
/// sample of the new run starts it. A refusal stops the sequence and names the node.
pub fn reset_in_order<T>(
    client: &Client,
    reset: &ResetRequest,
    before_plant: impl FnOnce() -> Result<T, RunError>,
) -> Result<T, RunError> {
    let reset_one = |node: Node| -> Result<(), RunError> {
        let ack = client.reset(node, reset)?;
        match ack.accepted {
            true => Ok(()),
            false => Err(RunError::ResetRefused {
                node,
                reason: ack.reason,
            }),
        }
    };
    reset_one(Node::Controller)?;
    reset_one(Node::Observer)?;
    let before = before_plant()?;
    reset_one(Node::Plant)?;
    Ok(before)
}

/// Resets the three nodes into a new run ([`reset_in_order`], at the circle's start with
/// `seed`) and commands the circle. Returns the run's epoch and what `before_plant` made just
/// before the plant's reset (e.g. a Truth subscription, so that no step of the run is missed).
pub fn start_circle<T>(
    client: &Client,
    circle: Circle,
    case: Case,
    seed: u64,
    before_plant: impl FnOnce() -> Result<T, RunError>,
) -> Result<(u32, T), RunError> {
    let mode = case.mode();
    let epoch = panto_runtime::epoch::next_epoch();
    let reset = ResetRequest {
        header: Header::new(0, 0).in_epoch(epoch),
        seed,
        position_m: Some(circle.sample(0.0).position_m.into()),
        measurement: Some(mode.measurement),
        dob: Some(mode.dob),
    };
    let made = reset_in_order(client, &reset, before_plant)?;
    let ack = client.trajectory(TrajectoryCommand::Circle(circle.into()))?;
    if !ack.accepted {
        return Err(RunError::CircleRefused(ack.reason));
    }
    Ok((epoch, made))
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
) -> Result<CaseResult, RunError> {
    let circle: Circle = circle(config, spec.radius_m);
    let subscribe = || {
        let key = keys::truth(&client.robot);
        Ok(client.bus.subscriber::<Truth>(&key, 1 << 16)?)
    };
    let (epoch, mut truth) = start_circle(client, circle, case, seed, subscribe)?;
    let mut scorer = Scorer::new(circle, config.control.period_s());
    let missing = collect(&mut truth, epoch, 0, &mut scorer, positions, progress)?;
    if missing > 0 {
        return Err(RunError::Lost(missing));
    }
    let stats = client.stats(Node::Controller)?;
    let counters = stats.controller().copied().unwrap_or_default();
    Ok(CaseResult {
        case: case.name(),
        circle: spec.name.clone(),
        error: scorer.summary(),
        rate_hz: config.control.rate_hz,
        seed,
        steps: scorer.steps,
        saturated_steps: counters.saturated,
        faults: counters.faults,
    })
}

/// What [`follow_circle`] measured on a circle someone else commanded.
#[derive(Debug, Clone)]
pub struct Followed {
    pub result: CaseResult,
    /// Truth samples that did not arrive here (scored without them).
    pub missing: u64,
}

/// Follows the circle the controller was just given, from its first step to its end, scoring
/// the plant's truth: the `circle --wait` of a running stack, in any stepping mode. `truth`
/// must be subscribed before the circle was commanded.
pub fn follow_circle(
    client: &Client,
    truth: &mut Subscriber<Truth>,
    circle: Circle,
    progress: Progress<'_>,
) -> Result<Followed, RunError> {
    let (case, config) = running_case(client)?;
    let mut scorer = Scorer::new(circle, 1.0 / config.rate_hz);
    let run = follow_scored(client, truth, &mut scorer, progress)?;
    let result = CaseResult {
        case: case.name(),
        circle: format!("r{:.0}um", circle.radius_m * 1e6),
        error: scorer.summary(),
        rate_hz: config.rate_hz,
        // The seed the running plant was started or last reset with is not reported; 0 = unknown.
        seed: 0,
        steps: scorer.steps,
        saturated_steps: run.saturated,
        faults: run.faults,
    };
    Ok(Followed {
        result,
        missing: run.missing,
    })
}

/// The case the running controller is in (its mode), and its configuration.
fn running_case(client: &Client) -> Result<(Case, panto_protocol::ConfigReply), RunError> {
    let config = client.config(panto_protocol::ConfigRequest::unchanged())?;
    let mode = Mode {
        measurement: config.measurement,
        dob: config.dob,
    };
    let case = Case::ALL
        .into_iter()
        .find(|c| c.mode() == mode)
        .unwrap_or(Case::TaskDob);
    Ok((case, config))
}

/// What [`follow_scored`] counted over a run someone else commanded.
struct FollowedRun {
    missing: u64,
    saturated: u64,
    faults: u64,
}

/// Waits for the motion just commanded to start (its first step read back from the
/// controller), feeds its truth to `scorer` to its end, and counts what the controller
/// saturated and faulted meanwhile.
fn follow_scored(
    client: &Client,
    truth: &mut Subscriber<Truth>,
    scorer: &mut dyn TruthScorer,
    progress: Progress<'_>,
) -> Result<FollowedRun, RunError> {
    let start_seq = panto_runtime::process::wait_until(Duration::from_secs(5), || {
        client.controller_status().ok().and_then(|s| s.start_seq)
    })
    .ok_or(RunError::NotStarted)?;
    let epoch = client.controller_status()?.header.epoch;
    let before = client.stats(Node::Controller)?;
    let missing = collect(truth, epoch, start_seq, scorer, None, progress)?;
    let after = client.stats(Node::Controller)?;
    let grew = |count: fn(&panto_protocol::ControllerCounters) -> u64| {
        let of = |s: &panto_protocol::NodeStats| s.controller().map_or(0, count);
        of(&after).saturating_sub(of(&before))
    };
    Ok(FollowedRun {
        missing,
        saturated: grew(|c| c.saturated),
        faults: grew(|c| c.faults),
    })
}

/// One lockstep case along a timed path on the running nodes, from a reset at the path's
/// start: uploaded, started, scored like the in-process [`panto_sim::paths::run_path`] (and
/// bit-identical to it).
#[allow(clippy::too_many_arguments)]
pub fn run_path_case(
    client: &Client,
    config: &Config,
    case: Case,
    name: &str,
    path: &Arc<TimedPath>,
    seed: u64,
    positions: Option<&mut Vec<[f64; 2]>>,
    progress: Progress<'_>,
) -> Result<PathResult, RunError> {
    let start = path.points.first().map(|p| p.position_m);
    let upload = client.upload_path(path, &mut |_, _| {})?;
    let mode = case.mode();
    let epoch = panto_runtime::epoch::next_epoch();
    let reset = ResetRequest {
        header: Header::new(0, 0).in_epoch(epoch),
        seed,
        position_m: start,
        measurement: Some(mode.measurement),
        dob: Some(mode.dob),
    };
    let mut truth = reset_in_order(client, &reset, || {
        Ok(client
            .bus
            .subscriber::<Truth>(&keys::truth(&client.robot), 1 << 16)?)
    })?;
    start_path(client, upload)?;
    let mut scorer = PathScorer::new(config, path);
    let missing = collect(&mut truth, epoch, 0, &mut scorer, positions, progress)?;
    if missing > 0 {
        return Err(RunError::Lost(missing));
    }
    let counters = client
        .stats(Node::Controller)?
        .controller()
        .copied()
        .unwrap_or_default();
    Ok(scorer.result(case, name, counters.saturated, counters.faults))
}

/// Starts the checked path `upload`.
pub fn start_path(client: &Client, upload: u64) -> Result<(), RunError> {
    let ack = client.trajectory(TrajectoryCommand::Path { upload })?;
    match ack.accepted {
        true => Ok(()),
        false => Err(RunError::PathRefused(ack.reason)),
    }
}

/// What [`follow_path`] measured.
#[derive(Debug, Clone)]
pub struct FollowedPath {
    pub result: PathResult,
    /// Truth samples that did not arrive here (scored without them).
    pub missing: u64,
}

/// Follows the path the controller was just given to its end, scoring the plant's truth:
/// `path --wait` on a running stack, in any stepping mode. `truth` must be subscribed before
/// the path was started.
pub fn follow_path(
    client: &Client,
    truth: &mut Subscriber<Truth>,
    config: &Config,
    name: &str,
    path: &Arc<TimedPath>,
    progress: Progress<'_>,
) -> Result<FollowedPath, RunError> {
    let (case, _) = running_case(client)?;
    let mut scorer = PathScorer::new(config, path);
    let run = follow_scored(client, truth, &mut scorer, progress)?;
    Ok(FollowedPath {
        result: scorer.result(case, name, run.saturated, run.faults),
        missing: run.missing,
    })
}
