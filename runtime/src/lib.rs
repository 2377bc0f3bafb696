//! The node runtime: what every program of the stack (the three nodes, the supervisor, the host
//! agent, the bench) does around its loop, without zenoh. A node written against another bus
//! finds here everything of ours it would reuse.
//!
//! # Layout
//! - [`args`]: [`args::NodeArgs`], the flags every node program takes, and the identity a node
//!   presents on a secured deployment;
//! - [`signals`]: shutdown on SIGINT/SIGTERM and on the parent's death;
//! - [`logging`]: the log set-up (`RUST_LOG`) and [`logging::RateLimit`] for repeated
//!   warnings;
//! - [`meters`]: [`meters::LatencyHistogram`] and [`meters::RateMeter`] behind the stats
//!   queryables;
//! - [`epoch`]: run numbers;
//! - [`faults`]: the `--inject-faults` spec (the bus applies it);
//! - [`realtime`]: SCHED_FIFO, CPU affinity and locked memory, each applied when permitted and
//!   reported otherwise;
//! - [`process`]: child processes, bounded waits and free loopback endpoints, for the
//!   launcher, the agent, the bench and the tests.

pub mod args;
pub mod epoch;
pub mod faults;
pub mod logging;
pub mod meters;
pub mod process;
pub mod realtime;
pub mod signals;
