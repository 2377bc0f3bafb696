//! Files and figures of a pantograph run, with no bus in sight: the MCAP recordings that
//! `experiment`, `demo` and `record` write (JSON with schemas, and the postcard bytes), read back;
//! a recording replayed against a controller in-process and compared bit for bit; the figures.
//!
//! # Layout
//! - [`recording`]: the MCAP writer and reader;
//! - [`stream`]: the streams a recording keeps, and a sample of one decoded;
//! - [`replay`]: a recording fed to a controller in-process, compared bit for bit;
//! - [`schema`]: the JSON Schemas in the subset Foxglove and Lichtblick read, and the JSON
//!   they describe;
//! - [`plot`]: figures of a run (path, error, torques, disturbance estimate);
//! - [`derived`]: what a recording adds to the streams: the controller's reference at each
//!   truth sample and the error against it (the live view sends the same channels);
//! - [`delay_figure`]: the delay study's figure;
//! - [`output`]: the recordings and figures `experiment` and `demo` write.

pub mod delay_figure;
pub mod derived;
pub mod output;
pub mod plot;
pub mod recording;
pub mod replay;
pub mod schema;
pub mod stream;
