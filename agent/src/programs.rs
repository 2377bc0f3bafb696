//! The programs a host runs ([`Program`]: the router or a node) and which executables run the
//! nodes ([`Programs`]: the standalone binaries of a deployment, or `pantograph` itself as
//! `pantograph node <program>`).

use std::fmt;
use std::path::PathBuf;
use std::process::Command;
use std::str::FromStr;

use panto_protocol::Node;
use serde::{Deserialize, Serialize};

use crate::ROUTER;

/// Which executables run the nodes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Programs {
    /// The standalone binaries (plant-sim, observer, controller) in this folder, as a
    /// deployment installs them.
    Binaries(PathBuf),
    /// This very executable, as `pantograph node <program> ...`: the nodes are always the
    /// build the user ran (`cargo run --bin pantograph -- demo` builds nothing else).
    Myself(PathBuf),
}

impl Programs {
    /// `--bin-dir` when given, else `PANTOGRAPH_BIN_DIR`, else this executable.
    pub fn resolve(bin_dir: Option<PathBuf>) -> Result<Programs, String> {
        if let Some(dir) =
            bin_dir.or_else(|| std::env::var_os("PANTOGRAPH_BIN_DIR").map(PathBuf::from))
        {
            return Ok(Programs::Binaries(dir));
        }
        std::env::current_exe()
            .map(Programs::Myself)
            .map_err(|e| format!("locating this program to start the nodes: {e}"))
    }

    /// The node programs are there.
    pub fn check(&self) -> Result<(), String> {
        for node in Node::ALL {
            let path = match self {
                Programs::Binaries(dir) => dir.join(node.binary()),
                Programs::Myself(exe) => exe.clone(),
            };
            if !path.is_file() {
                return Err(format!(
                    "{} not found: build it with `cargo build --release --workspace`, or leave out --bin-dir and PANTOGRAPH_BIN_DIR to run the nodes from `pantograph` itself",
                    path.display()
                ));
            }
        }
        Ok(())
    }

    /// The command that starts `node` (its flags still to add).
    pub fn command(&self, node: Node) -> Command {
        match self {
            Programs::Binaries(dir) => Command::new(dir.join(node.binary())),
            Programs::Myself(exe) => {
                let mut cmd = Command::new(exe);
                cmd.args(["node", node.binary()]);
                cmd
            }
        }
    }
}

/// A program a manifest starts on a host: the zenoh project's router, or one node of the
/// robot. Written by its executable's name (`zenohd`, `plant-sim`, `observer`, `controller`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Program {
    Router,
    Node(Node),
}

impl Program {
    /// Every program, the router first (it starts first on its host).
    pub const ALL: [Program; 4] = [
        Program::Router,
        Program::Node(Node::Plant),
        Program::Node(Node::Observer),
        Program::Node(Node::Controller),
    ];

    /// The executable's name, as manifests, logs and the agents' replies write it.
    pub fn name(self) -> &'static str {
        match self {
            Program::Router => ROUTER,
            Program::Node(node) => node.binary(),
        }
    }

    /// The node it runs; None for the router.
    pub fn node(self) -> Option<Node> {
        match self {
            Program::Router => None,
            Program::Node(node) => Some(node),
        }
    }

    /// Every name, for an error saying what is known.
    pub fn names() -> String {
        Program::ALL.map(Program::name).join(", ")
    }
}

impl fmt::Display for Program {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A program name that is not one of [`Program::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown node {0:?}; one of {names}", names = Program::names())]
pub struct UnknownProgram(pub String);

impl FromStr for Program {
    type Err = UnknownProgram;

    fn from_str(name: &str) -> Result<Program, UnknownProgram> {
        Program::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| UnknownProgram(name.to_string()))
    }
}

impl TryFrom<String> for Program {
    type Error = UnknownProgram;

    fn try_from(name: String) -> Result<Program, UnknownProgram> {
        name.parse()
    }
}

impl From<Program> for String {
    fn from(program: Program) -> String {
        program.name().to_string()
    }
}
