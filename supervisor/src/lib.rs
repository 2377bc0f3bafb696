//! Supervisor of the pantograph stack: the in-process closed loop, the paper's experiment, the
//! Monte Carlo over manufacturing tolerances, and their reports. The `pantograph` binary
//! (src/main.rs) is a thin command-line layer over this library.
//!
//! # Layout
//! - [`closed_loop`]: plant + observer + controller stepped in lockstep in one process;
//! - [`experiment`]: the four cases on the paper's circles, scored against ground truth;
//! - [`tolerance`]: Monte Carlo over random link-length errors, on every core;
//! - [`metrics`]: absolute and offset-removed error statistics;
//! - [`report`]: tables for people, JSON for scripts;
//! - [`recording`]: MCAP recordings (JSON with schemas, and the postcard bytes), written and
//!   read; [`recorder`]: the live recorder on the bus;
//! - [`replay`]: a recording fed to a controller in-process, compared bit for bit;
//! - [`output`]: the recordings and figures `experiment` and `demo` write;
//! - [`plot`]: figures of a run (path, error, torques, disturbance estimate);
//! - [`bench`]: `pantograph bench`, the loop's speed against Zenoh's own round trip;
//! - [`launcher`] and [`manifest`]: starting nodes on this machine, or this host's share of a
//!   multi-host deployment.

pub mod bench;
pub mod client;
pub mod closed_loop;
pub mod distributed;
pub mod experiment;
pub mod launcher;
pub mod manifest;
pub mod metrics;
pub mod output;
pub mod plot;
pub mod recorder;
pub mod recording;
pub mod replay;
pub mod report;
pub mod tolerance;
