//! The streams a recording keeps: their keys, schemas and JSON form, and a sample of one of
//! them decoded.

use panto_protocol::{
    decode, encode_json, Command, ControllerEvent, DecodeError, Estimate, Header, Message, Sensors,
    Truth,
};
use serde::Serialize;

/// The streams a recording keeps, by the key they are published on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stream {
    Sensors,
    Truth,
    Command,
    Estimate,
    Event,
}

impl Stream {
    pub const ALL: [Stream; 5] = [
        Stream::Sensors,
        Stream::Truth,
        Stream::Command,
        Stream::Estimate,
        Stream::Event,
    ];

    /// The key of this stream for `robot` (from [`panto_protocol::keys`]).
    pub fn key(self, robot: &str) -> String {
        use panto_protocol::keys;
        match self {
            Stream::Sensors => keys::sensors(robot),
            Stream::Truth => keys::truth(robot),
            Stream::Command => keys::command(robot),
            Stream::Estimate => keys::estimate(robot),
            Stream::Event => keys::controller_event(robot),
        }
    }

    /// The robot and stream of a key, if it is one of the recorded streams.
    pub fn of_key(key: &str) -> Option<(String, Stream)> {
        let robot = key.strip_prefix("panto/")?.split('/').next()?;
        Stream::ALL
            .into_iter()
            .find(|s| s.key(robot) == key)
            .map(|s| (robot.to_string(), s))
    }

    /// Name of the message type, as the schema's name.
    pub fn type_name(self) -> &'static str {
        match self {
            Stream::Sensors => "panto.Sensors",
            Stream::Truth => "panto.Truth",
            Stream::Command => "panto.Command",
            Stream::Estimate => "panto.Estimate",
            Stream::Event => "panto.ControllerEvent",
        }
    }

    /// The JSON Schema of the message type, in the subset Foxglove and Lichtblick read
    /// ([`crate::schema`]).
    pub fn json_schema(self) -> Vec<u8> {
        use crate::schema::schema_of;
        match self {
            Stream::Sensors => schema_of::<Sensors>(),
            Stream::Truth => schema_of::<Truth>(),
            Stream::Command => schema_of::<Command>(),
            Stream::Estimate => schema_of::<Estimate>(),
            Stream::Event => schema_of::<ControllerEvent>(),
        }
    }

    /// Decodes postcard bytes of this stream: the header and the JSON form (the one its
    /// [`Stream::json_schema`] describes: Nones left out, a unit trajectory as an object).
    pub fn to_json(self, bytes: &[u8]) -> Result<(Header, Vec<u8>), DecodeError> {
        let message = self.decode(bytes)?;
        Ok((*message.header(), message.to_json()?))
    }

    /// Decodes postcard bytes of this stream.
    pub fn decode(self, bytes: &[u8]) -> Result<Decoded, DecodeError> {
        Ok(match self {
            Stream::Sensors => Decoded::Sensors(decode(bytes)?),
            Stream::Truth => Decoded::Truth(decode(bytes)?),
            Stream::Command => Decoded::Command(decode(bytes)?),
            Stream::Estimate => Decoded::Estimate(decode(bytes)?),
            Stream::Event => Decoded::Event(decode(bytes)?),
        })
    }
}

/// A sample of one of the recorded streams, decoded.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    Sensors(Sensors),
    Truth(Truth),
    Command(Command),
    Estimate(Estimate),
    Event(ControllerEvent),
}

impl Decoded {
    pub fn header(&self) -> &Header {
        match self {
            Decoded::Sensors(m) => &m.header,
            Decoded::Truth(m) => &m.header,
            Decoded::Command(m) => &m.header,
            Decoded::Estimate(m) => &m.header,
            Decoded::Event(m) => &m.header,
        }
    }

    /// The JSON form its stream's [`Stream::json_schema`] describes (Nones left out, a unit
    /// trajectory as an object).
    pub fn to_json(&self) -> Result<Vec<u8>, DecodeError> {
        /// Through a JSON value, for the types with Options or unit variants.
        fn viewer<M: Message>(m: &M, paths: &[&[&str]]) -> Result<Vec<u8>, DecodeError> {
            let mut value =
                serde_json::to_value(m).map_err(|e| DecodeError::Malformed(e.to_string()))?;
            Ok(crate::schema::viewer_json(&mut value, paths))
        }
        match self {
            Decoded::Sensors(m) => Ok(encode_json(m)),
            Decoded::Truth(m) => Ok(encode_json(m)),
            Decoded::Command(m) => viewer(m, &[]),
            Decoded::Estimate(m) => Ok(encode_json(m)),
            Decoded::Event(m) => viewer(m, &[&["change", "trajectory"]]),
        }
    }
}
