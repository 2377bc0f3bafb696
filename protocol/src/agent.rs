//! Requests and replies of the host agents (`pantograph agent`), on `panto/@agent/<host>/...`
//! ([`crate::keys::agent`]): `pantograph launch` sends each host its part of a manifest with
//! the configuration files it names, stops nodes, asks what runs and reads node logs.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::Header;

/// Query payload on `panto/@agent/<host>/launch`: one host's part of a manifest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AgentLaunch {
    pub header: Header,
    /// The host this part is for; an agent of another host refuses it.
    pub host: String,
    /// The part as a manifest (TOML) with only this host, its paths naming `files`.
    pub manifest: String,
    /// The configuration files the part names (robot TOML, Zenoh JSON5), by relative path.
    pub files: Vec<BundleFile>,
    /// SHA-256 of `manifest` and `files` (hex), as the sender computed it: the agent checks it
    /// and reports it in its status, so what runs is what the manifest said.
    pub hash: String,
}

/// A configuration file travelling with a launch.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct BundleFile {
    /// Relative path (no `..`, not absolute) under the agent's folder for this launch.
    pub path: String,
    pub text: String,
}

/// Query payload on `panto/@agent/<host>/stop`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AgentStop {
    pub header: Header,
    /// The nodes to stop (program names); empty: every node of the host.
    pub nodes: Vec<String>,
}

/// Reply of every agent service but logs: whether the request was taken, and what runs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AgentReply {
    pub header: Header,
    pub accepted: bool,
    /// Why a request was refused (`"<field>: <reason>"`), empty when accepted.
    pub reason: String,
    pub status: AgentStatus,
}

/// What one agent runs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AgentStatus {
    pub host: String,
    /// Robot of the running launch; empty when none was launched.
    pub robot: String,
    /// The launch's [`AgentLaunch::hash`]; empty when none was launched.
    pub hash: String,
    pub nodes: Vec<NodeRun>,
    /// Requests to this agent whose payload did not decode, since it started.
    pub bad_requests: u64,
}

/// One node under an agent.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct NodeRun {
    /// Program name (plant-sim, observer, controller).
    pub node: String,
    /// Process id while it runs.
    pub pid: Option<u32>,
    pub state: RunState,
    /// The policy, as the manifest spells it (`never`, `on-failure`).
    pub restart: String,
    /// Times the agent started it again after a failure.
    pub restarts: u32,
    /// How it last ended (`exit status: 1`, `signal: 9 (SIGKILL)`), empty if it never did.
    pub last_exit: String,
}

/// Where a node is in its life under an agent (JSON: the [`RunState::name`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum RunState {
    Running,
    /// Failed; started again once its back-off has passed.
    Restarting,
    /// Ended on its own and stays down (policy `never`, or a clean exit).
    Exited,
    /// Failed more often in a row than its restart limit allows: stays down.
    GaveUp,
    /// Stopped by a stop request.
    Stopped,
}

impl RunState {
    pub fn name(self) -> &'static str {
        match self {
            RunState::Running => "running",
            RunState::Restarting => "restarting",
            RunState::Exited => "exited",
            RunState::GaveUp => "gave-up",
            RunState::Stopped => "stopped",
        }
    }

    /// Running now or about to be again.
    pub fn is_up(self) -> bool {
        matches!(self, RunState::Running | RunState::Restarting)
    }
}

/// Query payload on `panto/@agent/<host>/logs`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct LogsRequest {
    pub header: Header,
    pub node: String,
    /// Lines numbered from this on (0: the oldest kept); a follower passes the last reply's
    /// `next`.
    pub from: u64,
}

/// Reply of `panto/@agent/<host>/logs`: the node's kept lines from the request's `from`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct LogsReply {
    pub header: Header,
    pub accepted: bool,
    pub reason: String,
    /// Number of the first line in `lines`.
    pub first: u64,
    pub lines: Vec<String>,
    /// Number of the next line to come: the `from` of a follower's next request.
    pub next: u64,
    /// Lines between `from` and `first` that the ring no longer holds.
    pub dropped: u64,
}
