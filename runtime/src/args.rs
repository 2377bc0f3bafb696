//! The flags every node program takes, and the identity a node presents.

use std::path::PathBuf;

use panto_protocol::Stepping;

/// Flags common to plant-sim, controller and observer.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// Robot and control configuration (TOML); default: the embedded deploy/robot.toml.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Zenoh configuration (JSON5); --connect/--listen override its endpoints.
    #[arg(long, value_name = "FILE")]
    pub zenoh: Option<PathBuf>,
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Session mode: peer (on one machine, the nodes' full mesh) or client (of a router across
    /// machines: waits for it at start and reconnects when it restarts). Default: the Zenoh
    /// file's, else peer.
    #[arg(long, value_name = "MODE", value_parser = ["peer", "client"])]
    pub mode: Option<String>,
    /// Mutual TLS with the certificates of this folder (as `pantograph certs` writes one per
    /// host): ca.pem, and the identity's .pem and .key.
    #[arg(long, value_name = "DIR")]
    pub tls: Option<PathBuf>,
    /// The identity of --tls to present (default: <robot>-<program>, e.g. r0-plant-sim).
    #[arg(long, value_name = "NAME", requires = "tls")]
    pub identity: Option<String>,
    /// Robot id: keys are panto/<robot>/...
    #[arg(long, default_value = "r0")]
    pub robot: String,
    /// Stepping mode: lockstep or realtime.
    #[arg(long, default_value_t = Stepping::Lockstep)]
    pub stepping: Stepping,
    /// Receive SIGTERM when the parent process dies (set by `pantograph up`/`demo`).
    #[arg(long, hide = true)]
    pub exit_with_parent: bool,
    /// Fault tests only: drop and reorder received samples, e.g.
    /// `drop=0.02,reorder=0.02,seed=7,keys=estimate` (logged as a warning at start).
    #[arg(long, value_name = "SPEC")]
    pub inject_faults: Option<crate::faults::Faults>,
}

/// The identity a node presents on a secured deployment: `<robot>-<program>`, e.g.
/// `r0-plant-sim` (the certificate's common name, which the router's access control grants
/// that node's rights to, on that robot's keys only).
pub fn node_identity(robot: &str, program: &str) -> String {
    format!("{robot}-{program}")
}
