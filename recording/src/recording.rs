//! Recordings: MCAP files that open in Foxglove and the `mcap` tools.
//!
//! Each recorded key gets two channels: `<key>` with JSON messages and a jsonschema schema (so
//! fields plot by name), and `postcard/<key>` with the original bytes, for exact replay. Samples
//! are filed per key by [`StreamOrder`]: the plant's republished samples (lockstep, while it
//! waits) are recorded once, gaps in the step index are counted, late samples are kept.
//!
//! The writer and reader are plain file I/O; the live recorder (`pantograph record`) feeds the
//! writer from a bus subscription on a thread of its own.

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::Path;

use panto_protocol::{
    decode, Arrival, Command, ControllerEvent, Estimate, Header, Message, Sensors, StreamOrder,
    Truth,
};
use serde::Serialize;

use crate::derived::{derived_channels, Tracker};
pub use crate::stream::{Decoded, Stream};

/// Prefix of the channels that keep the original postcard bytes.
pub const RAW_PREFIX: &str = "postcard/";
/// Message encoding of the raw channels (not a well-known MCAP encoding: readers skip it).
pub const RAW_ENCODING: &str = "postcard";

/// The schema of a [`TruthChannel`]: as MCAP names it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSchema {
    pub name: String,
    /// e.g. `protobuf` or `jsonschema`.
    pub encoding: String,
    pub data: Vec<u8>,
    /// e.g. `protobuf` or `json`.
    pub message_encoding: String,
}

/// A channel drawn from the truth by code this crate does not hold (the live view's linkage
/// scene), on `panto/<robot>/view/<name>`, so that a recording opens in a viewer as the live
/// run did. One per recorded robot, fed in the order the samples are filed.
pub trait TruthChannel: Send {
    /// Its name under `panto/<robot>/view/`.
    fn name(&self) -> &'static str;
    fn schema(&self) -> ChannelSchema;
    /// A controller event, filed before the truth samples it applies to.
    fn event(&mut self, event: &ControllerEvent);
    /// The message of a truth sample in order (`reference_m`: the controller's reference at
    /// its step, if it follows one); None: nothing for this sample.
    fn truth(&mut self, truth: &Truth, reference_m: Option<[f64; 2]>) -> Option<Vec<u8>>;
}

/// The schema of the derived JSON channel `name` (`error`, `reference`).
fn derived_schema(name: &str) -> ChannelSchema {
    let (schema_name, data) = derived_channels()
        .into_iter()
        .find(|(channel, _, _)| *channel == name)
        .map_or((String::new(), Vec::new()), |(_, n, d)| (n.to_string(), d));
    ChannelSchema {
        name: schema_name,
        encoding: "jsonschema".into(),
        data,
        message_encoding: "json".into(),
    }
}

/// What is derived of one robot's samples, with the ids of its channels once they are added
/// (their topics and schemas are made once, on the first message).
struct Derived {
    tracker: Tracker,
    error: Option<u16>,
    reference: Option<u16>,
    drawn: Vec<(Box<dyn TruthChannel>, Option<u16>)>,
}

impl Derived {
    fn new(makers: &[fn() -> Box<dyn TruthChannel>]) -> Derived {
        Derived {
            tracker: Tracker::new(None),
            error: None,
            reference: None,
            drawn: makers.iter().map(|make| (make(), None)).collect(),
        }
    }

    fn event(&mut self, event: &ControllerEvent) {
        self.tracker.event(event);
        for (channel, _) in &mut self.drawn {
            channel.event(event);
        }
    }

    /// A truth sample filed in order: its reference and error, and the drawn channels'
    /// messages, into `mcap`.
    fn truth<W: Write + Seek>(
        &mut self,
        mcap: &mut mcap::Writer<W>,
        robot: &str,
        truth: &Truth,
        log_time_ns: u64,
    ) -> Result<(), mcap::McapError> {
        let tracked = self.tracker.track(truth);
        let reference = tracked.map(|t| t.reference_m);
        if let Some(tracked) = tracked {
            let (error, point) = tracked.messages();
            let error_json = serde_json::to_vec(&error).unwrap_or_default();
            let point_json = serde_json::to_vec(&point).unwrap_or_default();
            for (id, name, data) in [
                (&mut self.error, "error", error_json),
                (&mut self.reference, "reference", point_json),
            ] {
                let id = derived_channel(mcap, id, robot, name, || derived_schema(name))?;
                write_known(mcap, id, &truth.header, &data, log_time_ns)?;
            }
        }
        for (channel, id) in &mut self.drawn {
            let Some(data) = channel.truth(truth, reference) else {
                continue;
            };
            let id = derived_channel(mcap, id, robot, channel.name(), || channel.schema())?;
            write_known(mcap, id, &truth.header, &data, log_time_ns)?;
        }
        Ok(())
    }
}

/// What is derived of `robot`'s samples, made on its first.
fn derived_of<'a>(
    derived: &'a mut BTreeMap<String, Derived>,
    makers: &[fn() -> Box<dyn TruthChannel>],
    robot: &str,
) -> Option<&'a mut Derived> {
    if !derived.contains_key(robot) {
        derived.insert(robot.to_string(), Derived::new(makers));
    }
    derived.get_mut(robot)
}

/// The id of a derived channel (`panto/<robot>/view/<name>`) in `id`, the channel added on its
/// first message.
fn derived_channel<W: Write + Seek>(
    mcap: &mut mcap::Writer<W>,
    id: &mut Option<u16>,
    robot: &str,
    name: &str,
    schema: impl FnOnce() -> ChannelSchema,
) -> Result<u16, mcap::McapError> {
    if let Some(id) = *id {
        return Ok(id);
    }
    let schema = schema();
    let schema_id = mcap.add_schema(&schema.name, &schema.encoding, &schema.data)?;
    let topic = panto_protocol::keys::view(robot, name);
    let added = mcap.add_channel(
        schema_id,
        &topic,
        &schema.message_encoding,
        &BTreeMap::new(),
    )?;
    *id = Some(added);
    Ok(added)
}

/// One message of a sample stamped `header` on a channel already added.
fn write_known<W: Write + Seek>(
    mcap: &mut mcap::Writer<W>,
    channel_id: u16,
    header: &Header,
    data: &[u8],
    log_time_ns: u64,
) -> Result<(), mcap::McapError> {
    let message = mcap::records::MessageHeader {
        channel_id,
        // MCAP's sequence is 32 bits: the step index modulo 2^32.
        sequence: header.seq as u32,
        log_time: log_time_ns,
        publish_time: header.stamp_ns,
    };
    mcap.write_to_known_channel(&message, data)
}

/// What went wrong writing or reading a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {what}")]
    Mcap { path: String, what: String },
    #[error("{path}: {what}")]
    Content { path: String, what: String },
}

/// Counts of one recorded key.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct StreamCounts {
    /// Messages written (one per step, the plant's republished samples once).
    pub messages: u64,
    /// Step indices that never arrived (gaps in the sequence).
    pub gaps: u64,
    /// Samples that arrived after a later one (written, at their arrival time).
    pub late: u64,
    /// Republished samples of a step already written (not written again).
    pub repeats: u64,
}

/// What a recording holds, printed at the end of `pantograph record`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct RecordSummary {
    /// By key.
    pub streams: BTreeMap<String, StreamCounts>,
    /// Samples on recorded keys that did not decode (not written).
    pub malformed: u64,
    /// Samples on other keys (not written).
    pub other_keys: u64,
    /// Samples the recorder could not keep up with (its queue was full); set by the recorder.
    pub dropped: u64,
}

impl RecordSummary {
    pub fn messages(&self) -> u64 {
        self.streams.values().map(|c| c.messages).sum()
    }

    pub fn gaps(&self) -> u64 {
        self.streams.values().map(|c| c.gaps).sum()
    }
}

struct Channels {
    json: u16,
    raw: u16,
    order: StreamOrder,
}

/// Writes samples into an MCAP file.
pub struct RecordingWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    path: String,
    schemas: BTreeMap<Stream, u16>,
    channels: BTreeMap<String, Channels>,
    summary: RecordSummary,
    /// Per robot, the derived channels (the live view's error and reference, and the
    /// channels of [`Self::with_truth_channel`]), so that a viewer's layout opens a recording
    /// too.
    derived: BTreeMap<String, Derived>,
    /// Makes a robot's [`TruthChannel`]s.
    truth_channels: Vec<fn() -> Box<dyn TruthChannel>>,
}

impl RecordingWriter<std::io::BufWriter<std::fs::File>> {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path) -> Result<Self, RecordingError> {
        let name = path.display().to_string();
        let file = std::fs::File::create(path).map_err(|source| RecordingError::Io {
            path: name.clone(),
            source,
        })?;
        RecordingWriter::new(std::io::BufWriter::new(file), name)
    }
}

impl<W: Write + Seek> RecordingWriter<W> {
    /// A recording into `w`; `name` names it in errors.
    pub fn new(w: W, name: String) -> Result<Self, RecordingError> {
        let mcap = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("pantograph ", env!("CARGO_PKG_VERSION")))
            .create(w)
            .map_err(|e| RecordingError::Mcap {
                path: name.clone(),
                what: e.to_string(),
            })?;
        Ok(RecordingWriter {
            mcap,
            path: name,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            summary: RecordSummary::default(),
            derived: BTreeMap::new(),
            truth_channels: Vec::new(),
        })
    }

    /// Adds a channel drawn from each robot's truth by `make`'s [`TruthChannel`].
    pub fn with_truth_channel(mut self, make: fn() -> Box<dyn TruthChannel>) -> Self {
        self.truth_channels.push(make);
        self
    }

    fn mcap_error(&self, e: mcap::McapError) -> RecordingError {
        RecordingError::Mcap {
            path: self.path.clone(),
            what: e.to_string(),
        }
    }

    /// The JSON and raw channel ids of `key`, added on its first sample.
    fn channels_for(&mut self, key: &str, stream: Stream) -> Result<(u16, u16), RecordingError> {
        if let Some(c) = self.channels.get(key) {
            return Ok((c.json, c.raw));
        }
        {
            let schema = match self.schemas.get(&stream) {
                Some(&id) => id,
                None => {
                    let id = self
                        .mcap
                        .add_schema(stream.type_name(), "jsonschema", &stream.json_schema())
                        .map_err(|e| self.mcap_error(e))?;
                    self.schemas.insert(stream, id);
                    id
                }
            };
            let none = BTreeMap::new();
            let json = self
                .mcap
                .add_channel(schema, key, "json", &none)
                .map_err(|e| self.mcap_error(e))?;
            let raw = self
                .mcap
                .add_channel(0, &format!("{RAW_PREFIX}{key}"), RAW_ENCODING, &none)
                .map_err(|e| self.mcap_error(e))?;
            self.channels.insert(
                key.to_string(),
                Channels {
                    json,
                    raw,
                    order: StreamOrder::new(),
                },
            );
            Ok((json, raw))
        }
    }

    /// Files one received sample: written on both channels of its key unless it repeats the
    /// last step, is malformed, or is not a recorded stream.
    pub fn write(
        &mut self,
        key: &str,
        payload: &[u8],
        log_time_ns: u64,
    ) -> Result<(), RecordingError> {
        let Some((robot, stream)) = Stream::of_key(key) else {
            self.summary.other_keys += 1;
            return Ok(());
        };
        let Some((message, json)) = stream
            .decode(payload)
            .ok()
            .and_then(|m| m.to_json().ok().map(|json| (m, json)))
        else {
            self.summary.malformed += 1;
            return Ok(());
        };
        let header = *message.header();
        let (json_id, raw_id) = self.channels_for(key, stream)?;
        // Events come several to a step: each is kept.
        let arrival = match stream {
            Stream::Event => None,
            _ => self.channels.get_mut(key).map(|c| c.order.arrive(&header)),
        };
        let counts = self.summary.streams.entry(key.to_string()).or_default();
        let in_order = !matches!(arrival, Some(Arrival::Late));
        if let Some(arrival) = arrival {
            match arrival {
                Arrival::Repeat => {
                    counts.repeats += 1;
                    return Ok(());
                }
                Arrival::Late => counts.late += 1,
                Arrival::Next { lost } => counts.gaps += lost,
                Arrival::NewRun => {}
            }
        }
        counts.messages += 1;
        // MCAP's sequence is 32 bits: the step index modulo 2^32 (a run of 5 days at 10 kHz).
        let sequence = header.seq as u32;
        for (channel_id, data) in [(json_id, json.as_slice()), (raw_id, payload)] {
            let message = mcap::records::MessageHeader {
                channel_id,
                sequence,
                log_time: log_time_ns,
                publish_time: header.stamp_ns,
            };
            self.mcap
                .write_to_known_channel(&message, data)
                .map_err(|e| self.mcap_error(e))?;
        }
        match &message {
            Decoded::Truth(truth) if in_order => {
                if let Some(derived) = derived_of(&mut self.derived, &self.truth_channels, &robot) {
                    let written = derived.truth(&mut self.mcap, &robot, truth, log_time_ns);
                    written.map_err(|e| self.mcap_error(e))?;
                }
            }
            Decoded::Event(event) => {
                if let Some(derived) = derived_of(&mut self.derived, &self.truth_channels, &robot) {
                    derived.event(event);
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Writes a message of an in-process run (experiments): as if received at `log_time_ns`.
    pub fn write_message<M: Message>(
        &mut self,
        stream: Stream,
        robot: &str,
        message: &M,
        log_time_ns: u64,
    ) -> Result<(), RecordingError> {
        self.write(
            &stream.key(robot),
            &panto_protocol::encode(message),
            log_time_ns,
        )
    }

    pub fn summary(&self) -> &RecordSummary {
        &self.summary
    }

    /// Writes the summary and index sections; the file is complete after this.
    pub fn finish(mut self) -> Result<RecordSummary, RecordingError> {
        self.mcap.finish().map_err(|e| self.mcap_error(e))?;
        Ok(self.summary)
    }
}

/// One raw message of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    pub stream: Stream,
    pub log_time_ns: u64,
    pub payload: Vec<u8>,
}

/// One run (epoch) of a recording, decoded, each stream by step index.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunRecord {
    pub epoch: u32,
    pub sensors: BTreeMap<u64, Sensors>,
    pub truth: BTreeMap<u64, Truth>,
    pub commands: BTreeMap<u64, Command>,
    pub estimates: BTreeMap<u64, Estimate>,
    /// In the order they were published.
    pub events: Vec<ControllerEvent>,
}

/// A recording read back: the raw channels of one robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub path: String,
    pub robot: String,
    /// In file order.
    pub messages: Vec<Recorded>,
    /// Raw messages that did not decode (skipped).
    pub malformed: u64,
}

impl Recording {
    /// Reads `path`; a clear error if it is empty, not MCAP, or holds no pantograph streams.
    pub fn open(path: &Path) -> Result<Recording, RecordingError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| RecordingError::Io {
            path: name.clone(),
            source,
        })?;
        Recording::from_bytes(&bytes, name)
    }

    pub fn from_bytes(bytes: &[u8], name: String) -> Result<Recording, RecordingError> {
        let content = |what: String| RecordingError::Content {
            path: name.clone(),
            what,
        };
        if bytes.is_empty() {
            return Err(content("empty file, not an MCAP recording".into()));
        }
        let not_mcap = |e: mcap::McapError| RecordingError::Mcap {
            path: name.clone(),
            what: format!("not a readable MCAP recording: {e}"),
        };
        let mut robots = std::collections::BTreeSet::new();
        let mut messages = Vec::new();
        let mut malformed = 0;
        for message in mcap::MessageStream::new(bytes).map_err(not_mcap)? {
            let message = message.map_err(not_mcap)?;
            let Some(key) = message.channel.topic.strip_prefix(RAW_PREFIX) else {
                continue;
            };
            let Some((robot, stream)) = Stream::of_key(key) else {
                continue;
            };
            robots.insert(robot);
            if stream.to_json(&message.data).is_err() {
                malformed += 1;
                continue;
            }
            messages.push(Recorded {
                stream,
                log_time_ns: message.log_time,
                payload: message.data.into_owned(),
            });
        }
        let mut robots = robots.into_iter();
        let robot = match (robots.next(), robots.next()) {
            (Some(robot), None) => robot,
            (None, _) => {
                return Err(content(format!(
                    "no pantograph streams in this MCAP file (expected {RAW_PREFIX}panto/<robot>/... channels)"
                )))
            }
            (Some(a), Some(b)) => {
                return Err(content(format!(
                    "streams of more than one robot ({a}, {b}); record one robot per file"
                )))
            }
        };
        Ok(Recording {
            path: name,
            robot,
            messages,
            malformed,
        })
    }

    /// The runs, in the order they first appear.
    pub fn runs(&self) -> Vec<RunRecord> {
        let mut runs: Vec<RunRecord> = Vec::new();
        // Each message decoded once, as its type; its header says which run it belongs to.
        for m in &self.messages {
            let payload = &m.payload;
            match m.stream {
                Stream::Sensors => file(&mut runs, payload, |r| &mut r.sensors),
                Stream::Truth => file(&mut runs, payload, |r| &mut r.truth),
                Stream::Command => file(&mut runs, payload, |r| &mut r.commands),
                Stream::Estimate => file(&mut runs, payload, |r| &mut r.estimates),
                Stream::Event => {
                    if let Ok(e) = decode::<ControllerEvent>(payload) {
                        run_of(&mut runs, e.header.epoch).events.push(e);
                    }
                }
            }
        }
        runs
    }
}

/// The run `epoch` of `runs`, added at the end on its first message.
fn run_of(runs: &mut Vec<RunRecord>, epoch: u32) -> &mut RunRecord {
    let index = match runs.iter().position(|r| r.epoch == epoch) {
        Some(i) => i,
        None => {
            runs.push(RunRecord {
                epoch,
                ..RunRecord::default()
            });
            runs.len() - 1
        }
    };
    &mut runs[index]
}

/// Files a decoded message under its run and step index.
fn file<M: Message>(
    runs: &mut Vec<RunRecord>,
    payload: &[u8],
    stream: impl Fn(&mut RunRecord) -> &mut BTreeMap<u64, M>,
) {
    if let Ok(m) = decode::<M>(payload) {
        let header = *m.header();
        stream(run_of(runs, header.epoch)).insert(header.seq, m);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::{encode, Header};

    fn sensors(epoch: u32, seq: u64) -> Vec<u8> {
        encode(&Sensors {
            header: Header::new(seq, seq * 100_000).in_epoch(epoch),
            encoder_counts: [1, 2],
            psd_counts: [3, 4],
            applied_current_a: [0.5, -0.5],
            flags: 0,
        })
    }

    fn written(steps: &[(u32, u64)], extra: &[(&str, Vec<u8>)]) -> (RecordSummary, Vec<u8>) {
        let mut w = RecordingWriter::new(std::io::Cursor::new(Vec::new()), "test".into()).unwrap();
        let key = Stream::Sensors.key("r0");
        for (i, &(epoch, seq)) in steps.iter().enumerate() {
            w.write(&key, &sensors(epoch, seq), i as u64).unwrap();
        }
        for (key, payload) in extra {
            w.write(key, payload, 0).unwrap();
        }
        let summary = w.summary().clone();
        let mut mcap = w.mcap;
        mcap.finish().unwrap();
        (summary, mcap.into_inner().into_inner())
    }

    #[test]
    fn keys_map_to_streams_and_back() {
        for s in Stream::ALL {
            assert_eq!(Stream::of_key(&s.key("arm-2")), Some(("arm-2".into(), s)));
        }
        for key in [
            "panto/r0/plant/stats",
            "panto/r0/alive/plant",
            "other/r0/plant/sensors",
            "panto",
        ] {
            assert_eq!(Stream::of_key(key), None, "{key}");
        }
    }

    #[test]
    fn repeats_are_written_once_gaps_and_late_samples_counted() {
        // Steps 0, 1, 1 (republished), 3 (2 lost), 2 (late), then a new run from 0.
        let (summary, bytes) = written(
            &[(7, 0), (7, 1), (7, 1), (7, 3), (7, 2), (8, 0), (8, 1)],
            &[
                ("panto/r0/plant/sensors", vec![0xff, 0x00]),
                ("panto/r0/somewhere/else", vec![1]),
            ],
        );
        let c = &summary.streams["panto/r0/plant/sensors"];
        assert_eq!((c.messages, c.gaps, c.late, c.repeats), (6, 1, 1, 1));
        assert_eq!((summary.malformed, summary.other_keys), (1, 1));
        let recording = Recording::from_bytes(&bytes, "test".into()).unwrap();
        assert_eq!(recording.robot, "r0");
        assert_eq!(recording.messages.len(), 6);
        let runs = recording.runs();
        let steps: Vec<(u32, Vec<u64>)> = runs
            .iter()
            .map(|r| (r.epoch, r.sensors.keys().copied().collect()))
            .collect();
        assert_eq!(steps, [(7, vec![0, 1, 2, 3]), (8, vec![0, 1])]);
    }

    #[test]
    fn json_messages_carry_every_field_their_schema_requires() {
        let (_, bytes) = written(&[(0, 0), (0, 1)], &[]);
        let mut seen = 0;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.message_encoding != "json" {
                continue;
            }
            let schema: serde_json::Value =
                serde_json::from_slice(&m.channel.schema.as_ref().unwrap().data).unwrap();
            let value: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            for field in schema["required"].as_array().unwrap() {
                assert!(value.get(field.as_str().unwrap()).is_some(), "{field}");
            }
            assert_eq!(value["header"]["seq"], m.sequence);
            seen += 1;
        }
        assert_eq!(seen, 2);
    }

    #[test]
    fn foreign_and_truncated_files_are_refused_with_the_reason() {
        let err = |bytes: &[u8]| {
            Recording::from_bytes(bytes, "f.mcap".into())
                .unwrap_err()
                .to_string()
        };
        assert!(err(b"").contains("empty file"));
        assert!(err(b"hello").contains("not a readable MCAP recording"));
        let (_, bytes) = written(&[(0, 0), (0, 1)], &[]);
        assert!(err(&bytes[..bytes.len() / 2]).starts_with("f.mcap: "));
    }
}
