//! The live view's core, without I/O: a robot's samples in (key and postcard bytes, as they
//! come off the bus), the frames a viewer is sent out, thinned to its rate.
//!
//! - Every stream is thinned by a [`Decimator`]: per window of `2/R` seconds of sample time it
//!   keeps the two samples where the stream's main signal is smallest and largest (so at most
//!   R messages per second, and a spike is never thinned away), or every sample at full rate.
//! - Repeated (the plant republishes Sensors(k) while it waits) and late samples are never
//!   sent: on every channel the step index increases within a run.
//! - The channels the raw streams lack: the reference and the error against it (the
//!   recordings' derived channels, [`panto_recording::derived`]), and the linkage
//!   ([`super::scene`]) drawn with the configured links.

use std::collections::BTreeMap;

use panto_model::Links;
use panto_protocol::{
    decode, encode_json, Arrival, Command, ControllerEvent, DecodeError, Estimate, Header, Message,
    Sensors, StreamOrder, Truth,
};
use panto_recording::derived::{Tracked, Tracker};
use panto_recording::recording::Stream;
use schemars::JsonSchema;
use serde::Serialize;

use super::scene::Linkage;

/// How many messages per second a viewer gets of each channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rate {
    /// Every sample.
    Full,
    /// At most this many per second and channel.
    Hz(f64),
}

impl std::fmt::Display for Rate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rate::Full => f.write_str("full"),
            Rate::Hz(hz) => write!(f, "{hz} Hz"),
        }
    }
}

/// `full`, or a frequency such as `200Hz` or `1kHz`.
pub fn parse_rate(s: &str) -> Result<Rate, String> {
    if s == "full" {
        return Ok(Rate::Full);
    }
    let hz = panto_model::units::parse_frequency_hz(s).map_err(|e| e.to_string())?;
    if hz.is_finite() && hz >= 1.0 {
        Ok(Rate::Hz(hz))
    } else {
        Err(format!(
            "{s}: the view's rate must be at least 1 Hz (or `full`)"
        ))
    }
}

/// Thins one stream: per window of sample time, the samples with the smallest and the
/// largest main signal, in their order; a window is sent when a sample of the next begins it.
#[derive(Debug, Clone)]
pub struct Decimator<T> {
    /// None: every sample passes.
    window_ns: Option<u64>,
    start_ns: u64,
    low: Option<(f64, u64, T)>,
    high: Option<(f64, u64, T)>,
    /// Samples that went in.
    pub pushed: u64,
    /// Samples that came out.
    pub kept: u64,
}

impl<T: Clone> Decimator<T> {
    pub fn new(rate: Rate) -> Self {
        let window_ns = match rate {
            Rate::Full => None,
            // Two samples per window: at most `hz` per second.
            Rate::Hz(hz) => Some(((2.0e9 / hz) as u64).max(1)),
        };
        Decimator {
            window_ns,
            start_ns: 0,
            low: None,
            high: None,
            pushed: 0,
            kept: 0,
        }
    }

    /// Files one sample with its main signal `value`; appends what leaves to `out`.
    pub fn push(&mut self, stamp_ns: u64, value: f64, item: T, out: &mut Vec<T>) {
        self.pushed += 1;
        let Some(window) = self.window_ns else {
            self.kept += 1;
            out.push(item);
            return;
        };
        // A non-finite signal is the largest: the sample that shows a fault is kept.
        let value = if value.is_nan() { f64::INFINITY } else { value };
        let open = self.low.is_some();
        let ended = stamp_ns < self.start_ns || stamp_ns >= self.start_ns.saturating_add(window);
        if open && ended {
            self.flush(out);
        }
        if self.low.is_none() {
            self.start_ns = stamp_ns;
        }
        if self.low.as_ref().is_none_or(|(v, _, _)| value < *v) {
            self.low = Some((value, stamp_ns, item.clone()));
        }
        if self.high.as_ref().is_none_or(|(v, _, _)| value > *v) {
            self.high = Some((value, stamp_ns, item));
        }
    }

    /// Sends the open window: its low and high samples in time order, once if they are one.
    pub fn flush(&mut self, out: &mut Vec<T>) {
        match (self.low.take(), self.high.take()) {
            (Some((_, tl, l)), Some((_, th, h))) => {
                let (first, second) = if th < tl {
                    (h, Some(l))
                } else {
                    (l, (th != tl).then_some(h))
                };
                out.push(first);
                self.kept += 1;
                if let Some(s) = second {
                    out.push(s);
                    self.kept += 1;
                }
            }
            (Some((_, _, one)), None) | (None, Some((_, _, one))) => {
                out.push(one);
                self.kept += 1;
            }
            (None, None) => {}
        }
    }
}

/// Counts of one channel.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, JsonSchema)]
pub struct ChannelCounts {
    /// Samples received (or derived).
    pub received: u64,
    /// Sent to the viewer.
    pub sent: u64,
    /// Repeats and late samples, never sent.
    pub out_of_turn: u64,
}

/// The bridge's own stats (channel `panto/<robot>/view/stats`, and printed when it stops).
#[derive(Debug, Clone, Default, PartialEq, Serialize, JsonSchema)]
pub struct ViewStats {
    /// By channel name.
    pub channels: BTreeMap<String, ChannelCounts>,
    /// Samples that did not decode.
    pub malformed: u64,
    /// Samples on keys the view does not show.
    pub other_keys: u64,
    /// Samples lost before the view saw them because its queue was full (set by the bridge):
    /// the bus never waits for the view.
    pub queue_dropped: u64,
    /// Viewers connected.
    pub viewers: u64,
}

/// One message for the viewer.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// JSON on the channel named `topic`, of step `seq` at sample time `stamp_ns`.
    Json {
        topic: String,
        json: Vec<u8>,
        seq: u64,
        stamp_ns: u64,
    },
    Linkage(Linkage),
}

/// Samples in, frames out.
pub struct ViewCore {
    robot: String,
    links: Links,
    order: BTreeMap<Stream, StreamOrder>,
    sensors: Decimator<Sensors>,
    truth: Decimator<Truth>,
    command: Decimator<Command>,
    estimate: Decimator<Estimate>,
    tracking: Decimator<Tracked>,
    tracker: Tracker,
    stats: ViewStats,
}

fn norm(v: [f64; 2]) -> f64 {
    v[0].hypot(v[1])
}

impl ViewCore {
    /// A view of `robot` whose linkage has `links` and whose controller steps every
    /// `period_s` (None: unknown until its start event).
    pub fn new(robot: &str, links: Links, period_s: Option<f64>, rate: Rate) -> ViewCore {
        ViewCore {
            robot: robot.to_string(),
            links,
            order: BTreeMap::new(),
            sensors: Decimator::new(rate),
            truth: Decimator::new(rate),
            command: Decimator::new(rate),
            estimate: Decimator::new(rate),
            tracking: Decimator::new(rate),
            tracker: Tracker::new(period_s),
            stats: ViewStats::default(),
        }
    }

    pub fn stats(&self) -> &ViewStats {
        &self.stats
    }

    pub fn stats_mut(&mut self) -> &mut ViewStats {
        &mut self.stats
    }

    /// The topic of a derived channel.
    pub fn derived_topic(&self, channel: &str) -> String {
        panto_protocol::keys::view(&self.robot, channel)
    }

    fn counts(&mut self, topic: &str) -> &mut ChannelCounts {
        if !self.stats.channels.contains_key(topic) {
            self.stats
                .channels
                .insert(topic.to_string(), ChannelCounts::default());
        }
        // Inserted just above when missing.
        self.stats.channels.entry(topic.to_string()).or_default()
    }

    /// One sample off the bus. A sample that does not decode is counted and its error
    /// returned (for a rate-limited warning); it changes nothing else.
    pub fn push(
        &mut self,
        key: &str,
        payload: &[u8],
        out: &mut Vec<Frame>,
    ) -> Result<(), DecodeError> {
        let Some((robot, stream)) = Stream::of_key(key) else {
            self.stats.other_keys += 1;
            return Ok(());
        };
        if robot != self.robot {
            self.stats.other_keys += 1;
            return Ok(());
        }
        let decoded = match stream {
            Stream::Sensors => decode::<Sensors>(payload).map(|m| {
                let value = norm(m.applied_current_a);
                self.thin(stream, key, m, value, |c| &mut c.sensors, out)
            }),
            Stream::Truth => decode::<Truth>(payload).map(|m| self.truth(key, m, out)),
            Stream::Command => decode::<Command>(payload).map(|m| {
                let value = norm(m.current_a);
                self.thin(stream, key, m, value, |c| &mut c.command, out)
            }),
            Stream::Estimate => decode::<Estimate>(payload).map(|m| {
                let value = norm(m.task_disturbance_n).max(norm(m.joint_disturbance_nm));
                self.thin(stream, key, m, value, |c| &mut c.estimate, out)
            }),
            Stream::Event => decode::<ControllerEvent>(payload).map(|m| self.event(key, m, out)),
        };
        if decoded.is_err() {
            self.stats.malformed += 1;
        }
        decoded
    }

    /// Files a sample in its stream's order: true when it is newer than any before.
    fn admit(&mut self, stream: Stream, topic: &str, header: &Header) -> bool {
        self.counts(topic).received += 1;
        let arrival = self.order.entry(stream).or_default().arrive(header);
        let next = matches!(arrival, Arrival::NewRun | Arrival::Next { .. });
        if !next {
            self.counts(topic).out_of_turn += 1;
        }
        next
    }

    fn sent<M: Message>(&mut self, topic: &str, kept: Vec<M>, out: &mut Vec<Frame>) {
        self.counts(topic).sent += kept.len() as u64;
        out.extend(kept.into_iter().map(|m| Frame::Json {
            topic: topic.to_string(),
            seq: m.header().seq,
            stamp_ns: m.header().stamp_ns,
            json: encode_json(&m),
        }));
    }

    /// A stream sample admitted in order, thinned by the decimator `pick` chooses on its main
    /// signal `value`, and what is kept sent.
    fn thin<M: Message + Clone>(
        &mut self,
        stream: Stream,
        key: &str,
        m: M,
        value: f64,
        pick: fn(&mut ViewCore) -> &mut Decimator<M>,
        out: &mut Vec<Frame>,
    ) {
        if self.admit(stream, key, m.header()) {
            let mut kept = Vec::new();
            let stamp_ns = m.header().stamp_ns;
            pick(self).push(stamp_ns, value, m, &mut kept);
            self.sent(key, kept, out);
        }
    }

    /// Events are rare and each one matters: never thinned.
    fn event(&mut self, key: &str, m: ControllerEvent, out: &mut Vec<Frame>) {
        self.counts(key).received += 1;
        self.tracker.event(&m);
        self.sent(key, vec![m], out);
    }

    fn truth(&mut self, key: &str, m: Truth, out: &mut Vec<Frame>) {
        if !self.admit(Stream::Truth, key, &m.header) {
            return;
        }
        let tracked = self.tracker.track(&m);
        let mut kept = Vec::new();
        self.truth
            .push(m.header.stamp_ns, norm(m.torque_nm), m, &mut kept);
        for t in &kept {
            out.push(Frame::Linkage(self.linkage(t)));
        }
        self.sent(key, kept, out);
        let Some(tracked) = tracked else {
            return;
        };
        let error_topic = self.derived_topic("error");
        let reference_topic = self.derived_topic("reference");
        self.counts(&error_topic).received += 1;
        self.counts(&reference_topic).received += 1;
        let mut kept = Vec::new();
        self.tracking.push(
            m.header.stamp_ns,
            tracked.error_norm_m(),
            tracked,
            &mut kept,
        );
        let n = kept.len() as u64;
        self.counts(&error_topic).sent += n;
        self.counts(&reference_topic).sent += n;
        for tracked in kept {
            let (error, point) = tracked.messages();
            let (seq, stamp_ns) = (error.header.seq, error.header.stamp_ns);
            out.push(Frame::Json {
                topic: error_topic.clone(),
                json: serde_json::to_vec(&error).unwrap_or_default(),
                seq,
                stamp_ns,
            });
            out.push(Frame::Json {
                topic: reference_topic.clone(),
                json: serde_json::to_vec(&point).unwrap_or_default(),
                seq,
                stamp_ns,
            });
        }
    }

    /// The linkage of a truth sample, with the reference at its step.
    pub fn linkage(&self, truth: &Truth) -> Linkage {
        Linkage::of(&self.links, truth, self.tracker.reference(&truth.header))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::{encode, CircleParams, ControllerChange, TrajectoryCommand};

    fn header(seq: u64) -> Header {
        // 10 kHz: 100 µs per step.
        Header::new(seq, seq * 100_000)
    }

    fn truth(seq: u64, torque: f64) -> Truth {
        Truth {
            header: header(seq),
            q_rad: [1.2, 1.9],
            qd_rad_s: [0.0; 2],
            position_m: [0.015, 0.065],
            torque_nm: [torque, 0.0],
        }
    }

    #[test]
    fn a_window_keeps_its_low_and_high_in_order_so_a_spike_survives() {
        // 200 Hz: windows of 10 ms, 100 samples of 100 µs each.
        let mut d = Decimator::new(Rate::Hz(200.0));
        let mut out = Vec::new();
        for k in 0..1000u64 {
            let spike = if k == 437 {
                50.0
            } else {
                (k % 7) as f64 * 0.01
            };
            d.push(k * 100_000, spike, k, &mut out);
        }
        d.flush(&mut out);
        assert!(out.contains(&437), "the spike was thinned away: {out:?}");
        assert!(
            out.len() <= 20,
            "{} kept of 1000 at 200 Hz over 0.1 s",
            out.len()
        );
        assert!(out.windows(2).all(|w| w[0] < w[1]), "out of order: {out:?}");
        assert_eq!(d.pushed, 1000);
        assert_eq!(d.kept, out.len() as u64);
    }

    #[test]
    fn full_rate_keeps_every_sample() {
        let mut d = Decimator::new(Rate::Full);
        let mut out = Vec::new();
        for k in 0..10u64 {
            d.push(k, 0.0, k, &mut out);
        }
        assert_eq!(out, (0..10).collect::<Vec<_>>());
    }

    #[test]
    fn a_new_run_restarting_time_closes_the_window() {
        let mut d = Decimator::new(Rate::Hz(1.0));
        let mut out = Vec::new();
        d.push(5_000, 1.0, "old", &mut out);
        d.push(0, 1.0, "new", &mut out);
        assert_eq!(out, vec!["old"]);
    }

    #[test]
    fn the_rate_is_full_or_a_frequency_of_at_least_one_hertz() {
        assert_eq!(parse_rate("full"), Ok(Rate::Full));
        assert_eq!(parse_rate("200Hz"), Ok(Rate::Hz(200.0)));
        assert!(parse_rate("0.5Hz").is_err());
        assert!(parse_rate("fast").is_err());
    }

    fn topics(frames: &[Frame]) -> Vec<String> {
        frames
            .iter()
            .map(|f| match f {
                Frame::Json { topic, .. } => topic.clone(),
                Frame::Linkage(_) => "linkage".into(),
            })
            .collect()
    }

    #[test]
    fn repeats_and_late_samples_are_never_sent_and_steps_increase() {
        let mut core = ViewCore::new("r0", Links::PAPER, Some(1e-4), Rate::Full);
        let key = panto_protocol::keys::truth("r0");
        let mut out = Vec::new();
        for seq in [0, 1, 1, 3, 2, 4] {
            core.push(&key, &encode(&truth(seq, 0.0)), &mut out)
                .unwrap();
        }
        let seqs: Vec<u64> = out
            .iter()
            .filter_map(|f| match f {
                Frame::Json { json, .. } => serde_json::from_slice::<serde_json::Value>(json)
                    .ok()
                    .and_then(|v| v["header"]["seq"].as_u64()),
                Frame::Linkage(_) => None,
            })
            .collect();
        assert_eq!(seqs, vec![0, 1, 3, 4]);
        let counts = &core.stats().channels[&key];
        assert_eq!(
            (counts.received, counts.sent, counts.out_of_turn),
            (6, 4, 2)
        );
    }

    #[test]
    fn malformed_and_foreign_samples_are_counted_not_sent() {
        let mut core = ViewCore::new("r0", Links::PAPER, Some(1e-4), Rate::Full);
        let mut out = Vec::new();
        assert!(core
            .push(&panto_protocol::keys::truth("r0"), &[3, 0, 1], &mut out)
            .is_err());
        core.push(
            &panto_protocol::keys::truth("r1"),
            &encode(&truth(0, 0.0)),
            &mut out,
        )
        .unwrap();
        core.push("panto/r0/plant/stats", &[], &mut out).unwrap();
        assert!(out.is_empty());
        assert_eq!((core.stats().malformed, core.stats().other_keys), (1, 2));
    }

    #[test]
    fn the_error_and_the_linkages_reference_follow_the_circle_from_its_start() {
        let mut core = ViewCore::new("r0", Links::PAPER, Some(1e-4), Rate::Full);
        let mut out = Vec::new();
        let truth_key = panto_protocol::keys::truth("r0");
        // Before any trajectory: no reference, no error.
        core.push(&truth_key, &encode(&truth(0, 0.0)), &mut out)
            .unwrap();
        assert!(!topics(&out).iter().any(|t| t.ends_with("view/error")));
        let circle = CircleParams {
            center_m: [0.015, 0.065],
            radius_m: 50e-6,
            period_s: 2.0,
            turns: 1.0,
            ramp_s: 0.0,
        };
        let event = ControllerEvent {
            header: header(10),
            change: ControllerChange::Trajectory(TrajectoryCommand::Circle(circle)),
        };
        core.push(
            &panto_protocol::keys::controller_event("r0"),
            &encode(&event),
            &mut out,
        )
        .unwrap();
        out.clear();
        let expected = panto_controller::Trajectory::Circle(circle.into())
            .sample(0.0)
            .position_m;
        let mut at_start = truth(10, 0.0);
        at_start.position_m = [expected[0] + 3e-6, expected[1] - 4e-6];
        core.push(&truth_key, &encode(&at_start), &mut out).unwrap();
        let error = out
            .iter()
            .find_map(|f| match f {
                Frame::Json { topic, json, .. } if topic == "panto/r0/view/error" => {
                    serde_json::from_slice::<serde_json::Value>(json).ok()
                }
                _ => None,
            })
            .expect("an error frame");
        assert!(
            (error["norm_um"].as_f64().unwrap() - 5.0).abs() < 1e-3,
            "{error}"
        );
        let linkage = out
            .iter()
            .find_map(|f| match f {
                Frame::Linkage(l) => Some(*l),
                Frame::Json { .. } => None,
            })
            .expect("a linkage frame");
        let reference = linkage.reference_m.expect("the reference");
        assert_eq!(reference, <[f64; 2]>::from(expected));
        assert_eq!(
            topics(&out),
            vec![
                "linkage".to_string(),
                truth_key.clone(),
                "panto/r0/view/error".into(),
                "panto/r0/view/reference".into()
            ]
        );
    }
}
