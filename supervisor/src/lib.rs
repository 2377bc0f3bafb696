//! Supervisor of the pantograph stack, the component `pantograph` is named by: it reaches the
//! nodes over the bus, starts them (on this machine or as one host of a manifest), keeps them
//! running, records them, and judges their health. The `pantograph` binary (src/main.rs, one
//! module per subcommand under src/cli/) is a thin command-line layer over this library, the
//! in-process simulation ([`panto_sim`]), the files and figures ([`panto_recording`]) and the
//! benchmark ([`panto_bench`]).
//!
//! # Layout
//! - [`client`]: one robot's requests and replies on the bus;
//! - [`conformance`]: the conformance kit, one running node driven through the protocol's
//!   obligations;
//! - [`distributed`]: a case run across processes from a reset, and a running circle
//!   followed and scored (`demo`, `circle --wait`);
//! - [`health`]: why a running robot is degraded (`status`);
//! - [`launcher`] and [`manifest`]: starting nodes on this machine, or this host's share of a
//!   multi-host deployment; [`supervise`]: keeping them running (tokio);
//! - [`deployment`]: a whole manifest launched, stopped and asked through the host agents (the
//!   agent itself is the crate `panto-agent`);
//! - [`identities`]: who runs where on a secured deployment, from the manifests; [`certs`]:
//!   their certificates (`pantograph certs`); [`acl`]: the router's allow-list for them
//!   (`pantograph acl`);
//! - [`probe`]: whether this machine holds a realtime rate, measured before `up` starts;
//! - [`recorder`]: the live recorder on the bus;
//! - [`bench_stack`]: the deployments `pantograph bench` measures;
//! - [`view`]: the live view for Foxglove and Lichtblick (`pantograph view`).

pub mod acl;
pub mod bench_stack;
pub mod certs;
pub mod client;
pub mod conformance;
pub mod deployment;
pub mod distributed;
pub mod health;
pub mod identities;
pub mod launcher;
pub mod manifest;
pub mod probe;
pub mod recorder;
pub mod supervise;
pub mod view;
