//! The conformance kit (`pantograph conformance`): drives one running node of a role through
//! every obligation of docs/protocol.md, playing the other roles itself, and reports pass or
//! fail per obligation with the document's clause.
//!
//! The node is started alone (`pantograph node plant-sim --listen EP`, a drive of one's own, a
//! node in another language) and the kit connects to it. Each obligation is one function that
//! either passes with what it saw or fails saying what it did not see; an obligation whose
//! prerequisite failed (the node never came up) fails as not checked. Every wait is bounded.

use std::time::{Duration, Instant};

use panto_bus::{Answer, Bus, BusError, StreamQos, Subscriber};
use panto_model::Config;
use panto_plant_sim::drive::{Drive, SimDrive};
use panto_protocol::{
    encode, keys, sensor_flags, Ack, BrakeReason, Command, Estimate, Header, Message, Node,
    NodeCounters, NodeStats, ResetRequest, Sensors, Stepping, TrajectoryCommand, TrajectoryRequest,
};
use serde::Serialize;

/// One obligation's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Obligation {
    /// Short name (`liveliness`, `reset`, `watchdog` ...).
    pub id: &'static str,
    /// The section of docs/protocol.md that states it.
    pub clause: &'static str,
    pub passed: bool,
    /// What was seen (or not).
    pub detail: String,
}

/// The kit's report, what `--json` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub role: Node,
    pub stepping: Stepping,
    pub obligations: Vec<Obligation>,
}

impl Report {
    /// True when every obligation passed.
    pub fn passed(&self) -> bool {
        self.obligations.iter().all(|o| o.passed)
    }

    /// One line per obligation, and a last line with the verdict.
    pub fn text(&self) -> String {
        let mut out = String::new();
        for o in &self.obligations {
            let verdict = if o.passed { "pass" } else { "FAIL" };
            out.push_str(&format!(
                "{verdict}  {:<16} [{}] {}\n",
                o.id, o.clause, o.detail
            ));
        }
        let failed = self.obligations.iter().filter(|o| !o.passed).count();
        out.push_str(&format!(
            "{} {} ({}): {} of {} obligations passed\n",
            if failed == 0 {
                "conformant:"
            } else {
                "NOT conformant:"
            },
            self.role,
            self.stepping,
            self.obligations.len() - failed,
            self.obligations.len()
        ));
        out
    }
}

const LIVELINESS: &str = "Liveliness and readiness";
const HEADERS: &str = "Headers, runs and resets";
const STEPPING: &str = "Stepping";
const ENCODING: &str = "Encoding";
const VERSIONS: &str = "Versions";
const REQUESTS: &str = "Requests";
const SAFETY: &str = "Stepping: e-stop, watchdog and step timeout";

/// Longest wait for one answer (a sample, a reply).
const ANSWER: Duration = Duration::from_secs(1);
/// How long "nothing happens" is watched for.
const QUIET: Duration = Duration::from_millis(300);
/// Steps driven through the answer obligation.
const STEPS: u64 = 200;
/// Larger than the requests' size limit.
const OVERSIZED: usize = 300 * 1024;

/// What the kit needs to know about the deployment it tests.
#[derive(Debug, Clone)]
pub struct Target {
    pub robot: String,
    pub role: Node,
    pub stepping: Stepping,
    /// The robot configuration the node runs (rate, watchdog, step timeout).
    pub config: Config,
    /// How long the node has to come up.
    pub wait: Duration,
}

/// Runs every obligation of `target.role` against the node reachable on `bus`.
pub fn check(bus: &Bus, target: &Target) -> Result<Report, BusError> {
    let mut kit = Kit {
        bus,
        target,
        robot: target.robot.clone(),
        epoch: kit_epoch(),
        obligations: Vec::new(),
    };
    let up = kit.liveliness();
    let stats = up && kit.stats();
    if stats {
        match target.role {
            Node::Plant => kit.plant()?,
            Node::Observer | Node::Controller => kit.answering(target.role)?,
        }
    } else {
        let why = if up {
            "not checked: the node does not answer its stats"
        } else {
            "not checked: the node never came up"
        };
        for (id, clause) in obligations_of(target.role, target.stepping) {
            kit.record(id, clause, Err(why.to_string()));
        }
    }
    Ok(Report {
        role: target.role,
        stepping: target.stepping,
        obligations: kit.obligations,
    })
}

/// The report on a node the kit could not reach at all (`why`): liveliness failed, every other
/// obligation not checked.
pub fn unreachable(target: &Target, why: &str) -> Report {
    let mut obligations = vec![Obligation {
        id: "liveliness",
        clause: LIVELINESS,
        passed: false,
        detail: why.to_string(),
    }];
    let rest =
        std::iter::once(("stats", LIVELINESS)).chain(obligations_of(target.role, target.stepping));
    obligations.extend(rest.map(|(id, clause)| Obligation {
        id,
        clause,
        passed: false,
        detail: "not checked: the node never came up".into(),
    }));
    Report {
        role: target.role,
        stepping: target.stepping,
        obligations,
    }
}

/// The obligations after liveliness and stats, for a role and stepping (also what is reported
/// as not checked when the node never came up).
pub fn obligations_of(role: Node, stepping: Stepping) -> Vec<(&'static str, &'static str)> {
    let mut list = vec![("reset", HEADERS)];
    if role == Node::Controller {
        list.push(("trajectory", LIVELINESS));
    }
    list.extend([("answer", STEPPING), ("encoding", ENCODING)]);
    if role == Node::Plant {
        list.push(("stale-run", HEADERS));
    }
    list.extend([
        ("wrong-version", VERSIONS),
        ("malformed", ENCODING),
        ("reset-refusals", REQUESTS),
    ]);
    match (role, stepping) {
        (Node::Plant, Stepping::Lockstep) => list.push(("step-timeout", SAFETY)),
        (Node::Plant, Stepping::Realtime) => list.push(("watchdog", SAFETY)),
        (Node::Observer | Node::Controller, _) => {}
    }
    list.push(("readiness", LIVELINESS));
    list
}

/// An epoch of the kit's own, different from any a node draws at start (the top bit set).
fn kit_epoch() -> u32 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.subsec_nanos());
    0x8000_0000 | (nanos & 0x7fff_ffff)
}

struct Kit<'a> {
    bus: &'a Bus,
    target: &'a Target,
    robot: String,
    /// The run the kit resets the node into.
    epoch: u32,
    obligations: Vec<Obligation>,
}

type Outcome = Result<String, String>;

impl Kit<'_> {
    fn record(&mut self, id: &'static str, clause: &'static str, outcome: Outcome) -> bool {
        let passed = outcome.is_ok();
        let detail = outcome.unwrap_or_else(|e| e);
        self.obligations.push(Obligation {
            id,
            clause,
            passed,
            detail,
        });
        passed
    }

    fn role(&self) -> Node {
        self.target.role
    }

    fn liveliness(&mut self) -> bool {
        let key = keys::alive(&self.robot, self.role());
        let deadline = Instant::now() + self.target.wait;
        let outcome = loop {
            match self.bus.alive(&key, ANSWER) {
                Ok(alive) if !alive.is_empty() => break Ok(format!("{key} alive")),
                Ok(_) if Instant::now() < deadline => continue,
                Ok(_) => {
                    break Err(format!(
                        "no token {key} within {:.0} s",
                        self.target.wait.as_secs_f64()
                    ))
                }
                Err(e) => break Err(e.to_string()),
            }
        };
        self.record("liveliness", LIVELINESS, outcome)
    }

    fn ask_stats(&self) -> Result<NodeStats, String> {
        let key = keys::stats(&self.robot, self.role());
        match self.bus.get::<Ack, NodeStats>(&key, None, ANSWER) {
            Ok(Answer::Replies(replies)) => match replies.into_iter().next() {
                Some(Ok(stats)) => Ok(stats),
                Some(Err(e)) => Err(format!("{key}: {e}")),
                None => Err(format!("{key}: no reply within {ANSWER:?}")),
            },
            Ok(Answer::Unmatched) => Err(format!("{key}: not served")),
            Err(e) => Err(e.to_string()),
        }
    }

    fn stats(&mut self) -> bool {
        let outcome = self.ask_stats().and_then(|s| {
            if s.node != self.role() {
                Err(format!(
                    "stats of node {} (expected {})",
                    s.node,
                    self.role()
                ))
            } else if s.stepping != self.target.stepping {
                Err(format!(
                    "the node steps in {} (the kit was asked for {})",
                    s.stepping, self.target.stepping
                ))
            } else {
                Ok(format!("{} in {}, {} steps", s.node, s.stepping, s.steps))
            }
        });
        self.record("stats", LIVELINESS, outcome)
    }

    /// Resets the node into the kit's run: accepted, and (for a plant) its next sample is of
    /// that run at step 0.
    fn reset(&mut self, sensors: Option<&mut Subscriber<Sensors>>) -> Outcome {
        let request = ResetRequest {
            header: Header::new(0, 0).in_epoch(self.epoch),
            seed: 1,
            position_m: None,
            measurement: None,
            dob: None,
        };
        let key = keys::reset(&self.robot, self.role());
        let ack = match self
            .bus
            .get::<ResetRequest, Ack>(&key, Some(&request), ANSWER)
        {
            Ok(Answer::Replies(r)) => r.into_iter().next(),
            Ok(Answer::Unmatched) => return Err(format!("{key}: not served")),
            Err(e) => return Err(e.to_string()),
        };
        match ack {
            Some(Ok(ack)) if ack.accepted => {}
            Some(Ok(ack)) => return Err(format!("refused: {}", ack.reason)),
            Some(Err(e)) => return Err(format!("{key}: {e}")),
            None => return Err(format!("{key}: no reply within {ANSWER:?}")),
        }
        let Some(sensors) = sensors else {
            return Ok(format!("accepted run {}", self.epoch));
        };
        let deadline = Instant::now() + ANSWER;
        while let Some(s) = sensors.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            if s.header.epoch == self.epoch {
                return if s.header.seq == 0 {
                    Ok(format!(
                        "accepted; Sensors of run {} from step 0",
                        self.epoch
                    ))
                } else {
                    Err(format!(
                        "first sample of the new run at step {}",
                        s.header.seq
                    ))
                };
            }
        }
        Err(format!(
            "no Sensors of run {} within {ANSWER:?}",
            self.epoch
        ))
    }

    /// The requests that must change nothing: a wildcard, no payload, oversized, another
    /// version. Each refused with an `Ack` naming what is wrong.
    fn reset_refusals(&mut self) -> Outcome {
        let exact = keys::reset(&self.robot, self.role());
        let wildcard = format!("panto/{}/*/reset", self.robot);
        let request = ResetRequest {
            header: Header::new(0, 0).in_epoch(self.epoch ^ 1),
            seed: 1,
            position_m: None,
            measurement: None,
            dob: None,
        };
        let mut old = encode(&request);
        old[0] = old[0].wrapping_sub(1);
        let cases = [
            ("a wildcard", wildcard, Some(encode(&request)), "key:"),
            ("no payload", exact.clone(), None, "request:"),
            (
                "an oversized payload",
                exact.clone(),
                Some(vec![0u8; OVERSIZED]),
                "request:",
            ),
            ("another version", exact, Some(old), "request:"),
        ];
        let mut seen = Vec::new();
        for (what, key, payload, prefix) in cases {
            let replies = self
                .bus
                .get_raw(&key, payload, ANSWER)
                .map_err(|e| e.to_string())?;
            let acks: Vec<Ack> = replies
                .iter()
                .filter_map(|r| r.as_ref().ok())
                .filter_map(|p| panto_protocol::decode::<Ack>(p).ok())
                .collect();
            match acks.first() {
                Some(a) if !a.accepted && a.reason.starts_with(prefix) => {
                    seen.push(format!("{what}: {}", a.reason))
                }
                Some(a) if a.accepted => return Err(format!("{what} on {key} was accepted")),
                Some(a) => return Err(format!("{what}: refused as {:?}, not {prefix}", a.reason)),
                None => return Err(format!("{what} on {key}: no Ack within {ANSWER:?}")),
            }
        }
        Ok(seen.join("; "))
    }

    /// A counter of the node's stats grew after `act`.
    fn counted(
        &self,
        what: &str,
        counter: fn(&NodeStats) -> u64,
        act: impl FnOnce(&Bus) -> Result<(), BusError>,
    ) -> Outcome {
        let before = counter(&self.ask_stats()?);
        act(self.bus).map_err(|e| e.to_string())?;
        let deadline = Instant::now() + ANSWER;
        loop {
            let now = counter(&self.ask_stats()?);
            if now > before {
                return Ok(format!("{what}: counted ({before} → {now})"));
            }
            if Instant::now() >= deadline {
                return Err(format!(
                    "{what}: not counted within {ANSWER:?} (still {now})"
                ));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The key the node reads its input from (where malformed input is sent).
    fn input_key(&self) -> String {
        match self.role() {
            Node::Plant => keys::command(&self.robot),
            Node::Observer | Node::Controller => keys::sensors(&self.robot),
        }
    }

    fn malformed(&mut self) -> Outcome {
        let key = self.input_key();
        let counted = self.counted(
            "3 bytes of garbage",
            |s| s.decode_errors,
            |bus| bus.put_raw(&key, vec![0xff, 0xff, 0xff]),
        )?;
        let stats = self.ask_stats()?;
        Ok(format!(
            "{counted}; still answering ({} steps)",
            stats.steps
        ))
    }

    fn wrong_version<M: Message>(&mut self, message: &M) -> Outcome {
        let key = self.input_key();
        let mut bytes = encode(message);
        // The version is the first varint; every version so far fits one byte.
        bytes[0] = bytes[0].wrapping_sub(1);
        let what = format!("{} of version {}", M::NAME, bytes[0]);
        self.counted(&what, |s| s.decode_errors, |bus| bus.put_raw(&key, bytes))
    }

    fn readiness(&mut self) {
        let failed: Vec<&str> = self
            .obligations
            .iter()
            .filter(|o| {
                !o.passed && matches!(o.id, "liveliness" | "stats" | "answer" | "trajectory")
            })
            .map(|o| o.id)
            .collect();
        let outcome = if failed.is_empty() {
            Ok("token alive, stats answered, samples answered".to_string())
        } else {
            Err(format!("not ready: {} failed", failed.join(", ")))
        };
        self.record("readiness", LIVELINESS, outcome);
    }
}

/// The plant role: the kit is the controller (and the observer it does not need).
impl Kit<'_> {
    fn plant(&mut self) -> Result<(), BusError> {
        let probe = self.bus.encoding_probe(&keys::sensors(&self.robot))?;
        let mut sensors = self
            .bus
            .subscriber::<Sensors>(&keys::sensors(&self.robot), 4096)?;
        let commands = self
            .bus
            .publisher::<Command>(&keys::command(&self.robot), StreamQos::Control)?;
        let reset = self.reset(Some(&mut sensors));
        let reset_ok = self.record("reset", HEADERS, reset);
        let answer = match (reset_ok, self.target.stepping) {
            (false, _) => Err("not checked: the reset failed".into()),
            (true, Stepping::Lockstep) => self.lockstep_answers(&mut sensors, &commands),
            (true, Stepping::Realtime) => self.realtime_answers(&mut sensors, &commands),
        };
        self.record("answer", STEPPING, answer);
        let encoding = declared::<Sensors>(&probe);
        self.record("encoding", ENCODING, encoding);
        let stale = self.stale_run(&mut sensors, &commands);
        self.record("stale-run", HEADERS, stale);
        let last = newest(&mut sensors).map_or(Header::new(0, 0), |s| s.header);
        let wrong = self.wrong_version(&Command {
            header: last,
            current_a: [0.0; 2],
            estimate_seq: None,
        });
        self.record("wrong-version", VERSIONS, wrong);
        let malformed = self.malformed();
        self.record("malformed", ENCODING, malformed);
        let refusals = self.reset_refusals();
        self.record("reset-refusals", REQUESTS, refusals);
        match self.target.stepping {
            Stepping::Lockstep => {
                let timeout = self.step_timeout(&mut sensors, &commands);
                self.record("step-timeout", SAFETY, timeout);
            }
            Stepping::Realtime => {
                let watchdog = self.watchdog(&mut sensors, &commands);
                self.record("watchdog", SAFETY, watchdog);
            }
        }
        self.readiness();
        Ok(())
    }

    /// Lockstep: each Command(k) of the run gets Sensors(k + 1), and nothing steps without it.
    fn lockstep_answers(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        let mut stale = 0;
        for k in 0..STEPS {
            let s = match sensors.wait_for(self.epoch, k, ANSWER, &mut stale) {
                panto_bus::Waited::Found(s) => s,
                panto_bus::Waited::Ahead(s) => {
                    return Err(format!(
                        "waiting for Sensors({k}), got Sensors({}): it stepped without a command",
                        s.header.seq
                    ))
                }
                panto_bus::Waited::TimedOut => {
                    return Err(format!(
                        "no Sensors({k}) within {ANSWER:?} of Command({})",
                        k.saturating_sub(1)
                    ))
                }
            };
            commands
                .put(&answer_to(&s, [0.2, -0.2]))
                .map_err(|e| e.to_string())?;
        }
        match sensors.wait_for(self.epoch, STEPS, ANSWER, &mut stale) {
            panto_bus::Waited::Found(_) => Ok(format!(
                "{STEPS} commands, {STEPS} steps, each after its command"
            )),
            _ => Err(format!("no Sensors({STEPS}) after the last command")),
        }
    }

    /// Realtime: a sample every period on its own deadline, commands answered as they come.
    fn realtime_answers(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        let rate = self.target.config.control.rate_hz;
        let watch = Duration::from_millis(500);
        let start = Instant::now();
        let (mut first, mut last, mut count, mut gaps) = (None, 0u64, 0u64, 0u64);
        while start.elapsed() < watch {
            let Some(s) = sensors.recv_timeout(ANSWER) else {
                return Err(format!("no sample within {ANSWER:?}"));
            };
            if s.header.epoch != self.epoch {
                continue;
            }
            if first.is_some() && s.header.seq != last + 1 {
                gaps += 1;
            }
            first.get_or_insert(s.header.seq);
            last = s.header.seq;
            count += 1;
            commands
                .put(&answer_to(&s, [0.0, 0.0]))
                .map_err(|e| e.to_string())?;
        }
        let steps = last - first.unwrap_or(last);
        let measured = steps as f64 / start.elapsed().as_secs_f64();
        let detail = format!(
            "{count} samples, steps at {measured:.0} Hz (configured {rate:.0} Hz), {gaps} gaps"
        );
        if (measured - rate).abs() <= 0.25 * rate {
            Ok(detail)
        } else {
            Err(detail)
        }
    }

    /// Commands of another run are never applied: counted as stale, and (lockstep) no step.
    fn stale_run(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        let Some(s) = newest(sensors).or_else(|| sensors.recv_timeout(ANSWER)) else {
            return Err("no sample to answer".into());
        };
        let mut other = answer_to(&s, [0.5, 0.5]);
        other.header.epoch ^= 1;
        let counted = self.counted(
            "a Command of another run",
            |s| s.stale_samples,
            |_| commands.put(&other),
        )?;
        if self.target.stepping == Stepping::Lockstep {
            if let Some(next) = sensors
                .recv_timeout(QUIET)
                .filter(|n| n.header.seq > s.header.seq)
            {
                return Err(format!(
                    "stepped to {} on a command of another run",
                    next.header.seq
                ));
            }
            // Go on in the kit's run.
            commands
                .put(&answer_to(&s, [0.2, -0.2]))
                .map_err(|e| e.to_string())?;
        }
        Ok(counted)
    }

    /// Lockstep: with the mechanism moving and no command for `plant.step_timeout_s`, the plant
    /// brakes to rest on its own, flags it and records the brake.
    fn step_timeout(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        // Push the mechanism for a while so that it moves when the commands stop.
        let mut stale = 0;
        let Some(now) = newest(sensors).or_else(|| sensors.recv_timeout(ANSWER)) else {
            return Err("no sample to answer".into());
        };
        let mut k = now.header.seq;
        for _ in 0..STEPS {
            match sensors.wait_for(self.epoch, k, ANSWER, &mut stale) {
                panto_bus::Waited::Found(s) => {
                    commands
                        .put(&answer_to(&s, [1.0, -1.0]))
                        .map_err(|e| e.to_string())?;
                    k += 1;
                }
                _ => return Err(format!("no Sensors({k}) while pushing the mechanism")),
            }
        }
        let timeout = Duration::from_secs_f64(self.target.config.plant.step_timeout_s);
        let deadline = Instant::now() + timeout + 3 * ANSWER;
        while let Some(s) = sensors.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            if s.header.epoch == self.epoch
                && s.header.seq > k
                && s.flags & sensor_flags::WATCHDOG_BRAKE != 0
            {
                let brake = match self.ask_stats()?.counters {
                    NodeCounters::Plant(p) => p.last_brake,
                    _ => None,
                };
                return match brake {
                    Some(b)
                        if matches!(
                            b.reason,
                            BrakeReason::ControllerGone | BrakeReason::ControllerSilent
                        ) =>
                    {
                        Ok(format!(
                            "braked on its own from step {} ({})",
                            b.step,
                            b.reason.describe()
                        ))
                    }
                    other => Err(format!("braked, but the stats' last_brake is {other:?}")),
                };
            }
        }
        Err(format!(
            "no braked sample within {:.1} s of the last command",
            (timeout + 3 * ANSWER).as_secs_f64()
        ))
    }

    /// Realtime: with no fresh command for `plant.watchdog_periods`, zero torque and
    /// `WATCHDOG_BRAKE`, and a trip counted.
    fn watchdog(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        // Commands first, so that one is held when they stop.
        for _ in 0..20 {
            if let Some(s) = sensors.recv_timeout(ANSWER) {
                commands
                    .put(&answer_to(&s, [0.1, -0.1]))
                    .map_err(|e| e.to_string())?;
            }
        }
        let trips = |stats: &NodeStats| match &stats.counters {
            NodeCounters::Plant(p) => p.watchdog_trips,
            _ => 0,
        };
        let before = trips(&self.ask_stats()?);
        let deadline = Instant::now() + ANSWER;
        while let Some(s) = sensors.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            if s.flags & sensor_flags::WATCHDOG_BRAKE != 0 {
                if s.applied_current_a != [0.0; 2] {
                    return Err(format!(
                        "WATCHDOG_BRAKE at step {} with current {:?}",
                        s.header.seq, s.applied_current_a
                    ));
                }
                let after = trips(&self.ask_stats()?);
                return if after > before {
                    Ok(format!(
                        "zero torque and WATCHDOG_BRAKE from step {}; trips {before} → {after}",
                        s.header.seq
                    ))
                } else {
                    Err(format!(
                        "braked at step {} but no trip counted",
                        s.header.seq
                    ))
                };
            }
        }
        Err(format!(
            "no WATCHDOG_BRAKE within {ANSWER:?} of the last command"
        ))
    }
}

/// The observer and controller roles: the kit is the plant (and, for a controller, the
/// observer), publishing samples of a simulated robot.
impl Kit<'_> {
    fn answering(&mut self, role: Node) -> Result<(), BusError> {
        let robot = self.robot.clone();
        let sensors = self
            .bus
            .publisher::<Sensors>(&keys::sensors(&robot), StreamQos::Control)?;
        let estimates = self
            .bus
            .publisher::<Estimate>(&keys::estimate(&robot), StreamQos::Control)?;
        let answer_key = match role {
            Node::Observer => keys::estimate(&robot),
            _ => keys::command(&robot),
        };
        let probe = self.bus.encoding_probe(&answer_key)?;
        let mut answers = match role {
            Node::Observer => Answers::Estimates(
                self.bus
                    .subscriber::<Estimate>(&keys::estimate(&robot), 4096)?,
            ),
            _ => Answers::Commands(
                self.bus
                    .subscriber::<Command>(&keys::command(&robot), 4096)?,
            ),
        };
        let reset = self.reset(None);
        let mut reset_ok = self.record("reset", HEADERS, reset);
        if role == Node::Controller {
            // A stopped controller sends nothing in lockstep: it is told to hold first.
            let hold = self.hold();
            reset_ok &= self.record("trajectory", LIVELINESS, hold);
        }
        let answer = if reset_ok {
            self.answers(&sensors, &estimates, &mut answers)
        } else {
            Err("not checked: the reset (or the hold) failed".into())
        };
        self.record("answer", STEPPING, answer);
        let encoding = match role {
            Node::Observer => declared::<Estimate>(&probe),
            _ => declared::<Command>(&probe),
        };
        self.record("encoding", ENCODING, encoding);
        let wrong = self.wrong_version(&Sensors {
            header: Header::new(STEPS + 1, 0).in_epoch(self.epoch),
            encoder_counts: [0; 2],
            psd_counts: [0; 2],
            applied_current_a: [0.0; 2],
            flags: 0,
        });
        self.record("wrong-version", VERSIONS, wrong);
        let malformed = self.malformed();
        self.record("malformed", ENCODING, malformed);
        let refusals = self.reset_refusals();
        self.record("reset-refusals", REQUESTS, refusals);
        self.readiness();
        Ok(())
    }

    /// The controller's trajectory queryable is served (the readiness contract) and takes a
    /// hold at the configured centre.
    fn hold(&self) -> Outcome {
        let key = keys::trajectory(&self.robot);
        let at = self.target.config.trajectory.center_m;
        let request = TrajectoryRequest {
            header: Header::new(0, 0).in_epoch(self.epoch),
            command: TrajectoryCommand::Hold { position_m: at },
        };
        match self
            .bus
            .get::<TrajectoryRequest, Ack>(&key, Some(&request), ANSWER)
        {
            Ok(Answer::Replies(r)) => match r.into_iter().next() {
                Some(Ok(ack)) if ack.accepted => {
                    Ok(format!("{key} served; a hold at {at:?} accepted"))
                }
                Some(Ok(ack)) => Err(format!("a hold at {at:?} refused: {}", ack.reason)),
                Some(Err(e)) => Err(format!("{key}: {e}")),
                None => Err(format!("{key}: no reply within {ANSWER:?}")),
            },
            Ok(Answer::Unmatched) => Err(format!("{key} is not served")),
            Err(e) => Err(e.to_string()),
        }
    }

    /// Each Sensors(k) of a simulated robot gets its answer with the same header.
    fn answers(
        &self,
        sensors: &panto_bus::Publisher<Sensors>,
        estimates: &panto_bus::Publisher<Estimate>,
        answers: &mut Answers,
    ) -> Outcome {
        let config = &self.target.config;
        let mut drive =
            SimDrive::new(config, config.trajectory.center_m, 1).map_err(|e| e.to_string())?;
        let period = Duration::from_secs_f64(config.control.period_s());
        for k in 0..STEPS {
            let stamp = match self.target.stepping {
                Stepping::Lockstep => (k as f64 * config.control.period_s() * 1e9).round() as u64,
                Stepping::Realtime => wall_clock_ns(),
            };
            let header = Header::new(k, stamp).in_epoch(self.epoch);
            let r = drive.read();
            let sample = Sensors {
                header,
                encoder_counts: r.raw_encoder_counts,
                psd_counts: r.psd_counts,
                applied_current_a: r.applied_current_a,
                flags: r.flags,
            };
            sensors.put(&sample).map_err(|e| e.to_string())?;
            if let Answers::Commands(_) = answers {
                // The observer's part, so that the controller has the estimate it waits for.
                estimates
                    .put(&Estimate {
                        header,
                        valid: true,
                        joint_disturbance_nm: [0.0; 2],
                        task_disturbance_n: [0.0; 2],
                    })
                    .map_err(|e| e.to_string())?;
            }
            let started = Instant::now();
            let answered = answers.wait(header, ANSWER)?;
            drive.write(answered);
            if self.target.stepping == Stepping::Realtime {
                std::thread::sleep(period.saturating_sub(started.elapsed()));
            }
        }
        Ok(format!(
            "{STEPS} samples, each answered with its own header"
        ))
    }
}

/// What the node under test answers with.
enum Answers {
    Estimates(Subscriber<Estimate>),
    Commands(Subscriber<Command>),
}

impl Answers {
    /// The answer to the sample of `header` (its currents, for a command), within `timeout`.
    fn wait(&mut self, header: Header, timeout: Duration) -> Result<[f64; 2], String> {
        let deadline = Instant::now() + timeout;
        let left = || deadline.saturating_duration_since(Instant::now());
        let (name, found) = match self {
            Answers::Estimates(sub) => ("Estimate", {
                let mut found = None;
                while let Some(e) = sub.recv_timeout(left()) {
                    if e.header.epoch == header.epoch && e.header.seq == header.seq {
                        found = Some((e.header, [0.0; 2]));
                        break;
                    }
                }
                found
            }),
            Answers::Commands(sub) => ("Command", {
                let mut found = None;
                while let Some(c) = sub.recv_timeout(left()) {
                    if c.header.epoch == header.epoch && c.header.seq == header.seq {
                        found = Some((c.header, c.current_a));
                        break;
                    }
                }
                found
            }),
        };
        match found {
            Some((h, current)) if h == header => Ok(current),
            Some((h, _)) => Err(format!(
                "{name}({}) carries {h:?}, not the sample's {header:?}",
                header.seq
            )),
            None => Err(format!("no {name}({}) within {timeout:?}", header.seq)),
        }
    }
}

/// The stream's samples declare `application/octet-stream;<Name>;protocol=<version>`.
fn declared<M: Message>(probe: &panto_bus::EncodingProbe) -> Outcome {
    let expected = format!(
        "application/octet-stream;{}",
        panto_protocol::schema_name::<M>()
    );
    match probe.seen() {
        Some(seen) if seen == expected => Ok(format!("{} declares {seen}", M::NAME)),
        Some(seen) => Err(format!("{} declares {seen:?}, not {expected:?}", M::NAME)),
        None => Err(format!("no {} sample seen", M::NAME)),
    }
}

/// The command answering `sensors` with `current_a`.
fn answer_to(sensors: &Sensors, current_a: [f64; 2]) -> Command {
    Command {
        header: sensors.header,
        current_a,
        estimate_seq: None,
    }
}

/// Nanoseconds since the Unix epoch (realtime stamps).
fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The newest sample queued, if any.
fn newest(sensors: &mut Subscriber<Sensors>) -> Option<Sensors> {
    sensors.latest().0
}
