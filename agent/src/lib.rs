//! The host agent (`pantograph agent`): one per host, a client of the router, that starts,
//! restarts and stops its host's nodes for `pantograph launch`. A crate of its own because it
//! is what a request from the network reaches on every host: the code a security review reads,
//! with no view, bench, tuner or simulator in its dependency tree.
//!
//! # Layout
//! - [`serve`]: the agent's request loop ([`Agent`]): launch, stop, status, logs;
//! - [`part`]: the part of a manifest a launch carries, checked completely before anything is
//!   written, and the host's own session for its nodes ([`part::NodeSession`]);
//! - [`state`]: what the agent writes (private folders, files through no symlink, rotated logs,
//!   lines cut before they are buffered);
//! - [`slot`]: one node's life by its restart [`policy`], sans-I/O;
//! - [`logs`]: the numbered ring of a node's output;
//! - [`programs`]: the programs a host runs ([`Program`]) and which executables run them;
//! - [`toml_field`]: a TOML error as one line naming its field;
//! - here: a node's command line ([`node_command`]), shared with `up --manifest --host`, and
//!   the part's hash ([`part_hash`]).

pub mod logs;
pub mod part;
pub mod policy;
pub mod programs;
pub mod serve;
pub mod slot;
pub mod state;
pub mod toml_field;

use std::path::Path;

use panto_controller::Case;
use panto_protocol::{BundleFile, Node, Stepping};
use panto_runtime::args::NodeCommand;
use sha2::{Digest, Sha256};

pub use programs::{Program, Programs};
pub use serve::{Agent, AgentOptions, Served};

/// The zenoh project's router, which a manifest may start beside the stack's three programs.
pub const ROUTER: &str = "zenohd";

/// One process to start: the program and its arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct Process {
    pub program: Program,
    pub args: Vec<String>,
}

/// The command line of one node (after the program): `session` (its Zenoh flags) with the
/// robot, the stepping, the robot configuration, and the plant's seed or the controller's
/// case. `up --manifest --host` and the host agents both build it here.
pub fn node_command(
    node: Node,
    robot: &str,
    stepping: Stepping,
    robot_config: Option<&Path>,
    session: NodeCommand,
    seed: u64,
    case: Case,
) -> Vec<String> {
    NodeCommand {
        robot: Some(robot.to_string()),
        stepping: Some(stepping),
        config: robot_config.map(Path::to_path_buf),
        seed: (node == Node::Plant).then_some(seed),
        case: (node == Node::Controller).then(|| case.name().to_string()),
        ..session
    }
    .args()
}

/// The first 12 hex digits of a part's hash, as the agents' folders and tables show it.
pub fn short(hash: &str) -> &str {
    hash.get(..12).unwrap_or(hash)
}

/// SHA-256 (hex) of a part's manifest and files, each length-prefixed so that no two parts
/// share a digest by moving bytes between fields.
pub fn part_hash(manifest: &str, files: &[BundleFile]) -> String {
    let mut hasher = Sha256::new();
    let mut field = |bytes: &[u8]| {
        hasher.update((bytes.len() as u64).to_le_bytes());
        hasher.update(bytes);
    };
    field(manifest.as_bytes());
    for file in files {
        field(file.path.as_bytes());
        field(file.text.as_bytes());
    }
    hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// TOML and zenoh errors span lines (source excerpt, caret); one line is enough here.
pub fn one_line(message: &str) -> String {
    let lines: Vec<&str> = message
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('|') && !l.chars().all(|c| c == '^'))
        .collect();
    lines.join(": ").replace(": :", ":")
}
