//! Which executables run the nodes: the standalone binaries of a deployment, or `pantograph`
//! itself as `pantograph node <program>`.

use std::path::PathBuf;
use std::process::Command;

use panto_protocol::Node;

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
