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

mod answering;
mod plant;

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

/// The node's current sample: the newest queued, or the next within [`ANSWER`].
fn current(sensors: &mut Subscriber<Sensors>) -> Result<Sensors, String> {
    sensors
        .latest()
        .0
        .or_else(|| sensors.recv_timeout(ANSWER))
        .ok_or_else(|| "no sample to answer".to_string())
}
