//! Starts the node binaries as child processes and stops them with SIGTERM: the three nodes on
//! loopback, wired peer to peer with explicit endpoints (no router, no multicast), or one
//! host's share of a launch manifest.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use panto_protocol::{Node, Stepping};
use panto_runtime::args::NodeCommand;
pub use panto_runtime::process::{free_endpoint, local_endpoint, LocalTransport, SMALL_RUNTIME};
use panto_runtime::process::{stop_within, terminate};

use crate::manifest::{Loaded, Program};
pub use panto_agent::Programs;

/// How to start the nodes.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// What runs plant-sim, observer and controller.
    pub programs: Programs,
    pub robot: String,
    pub stepping: Stepping,
    pub config: Option<PathBuf>,
    /// Zenoh configuration (JSON5) for every node; endpoints are set by the launcher.
    pub zenoh: Option<PathBuf>,
    /// The endpoint every node connects to (the supervisor's own session listens there).
    pub hub: String,
    /// How the nodes reach each other (their own listeners; the hub's is `hub`).
    pub transport: LocalTransport,
    /// Extra arguments for plant-sim (e.g. `--seed 3`), the controller (`--case task-pd`)
    /// and the observer.
    pub plant_args: Vec<String>,
    pub controller_args: Vec<String>,
    pub observer_args: Vec<String>,
    /// Roles not started here: someone else runs them (a drive, a node in another language),
    /// connected to `hub`.
    pub external: Vec<Node>,
}

/// The running nodes; stopped (SIGTERM, then SIGKILL after a grace period) on drop.
pub struct NodeSet {
    children: Vec<(String, Child)>,
}

/// Why a node set did not start.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// The node programs are not where they were looked for.
    #[error("{0}")]
    Programs(String),
    #[error("no free loopback port: {0}")]
    NoPort(std::io::Error),
    #[error("starting {program}: {source}{hint}")]
    Spawn {
        program: String,
        source: std::io::Error,
        hint: &'static str,
    },
    #[error(transparent)]
    Manifest(#[from] crate::manifest::ManifestError),
}

impl NodeSet {
    /// Starts plant-sim, observer and controller. Each listens on its own free port and
    /// connects to the hub and to every node started before it: a full mesh on loopback.
    pub fn launch(options: &LaunchOptions) -> Result<NodeSet, LaunchError> {
        let mut set = NodeSet {
            children: Vec::new(),
        };
        let mut endpoints = vec![options.hub.clone()];
        options.programs.check().map_err(LaunchError::Programs)?;
        for node in Node::ALL
            .into_iter()
            .filter(|n| !options.external.contains(n))
        {
            let listen = local_endpoint(options.transport).map_err(LaunchError::NoPort)?;
            let mut cmd = options.programs.command(node);
            cmd.args(
                NodeCommand {
                    robot: Some(options.robot.clone()),
                    stepping: Some(options.stepping),
                    config: options.config.clone(),
                    zenoh: options.zenoh.clone(),
                    connect: endpoints.clone(),
                    listen: vec![listen.clone()],
                    exit_with_parent: true,
                    // The mesh is this launch's own (free ports, the hub announced once
                    // ready): no other controller can be in it, and the look for one would
                    // cost every start a second. With the user's Zenoh configuration it may
                    // reach further: look.
                    allow_second_controller: node == Node::Controller && options.zenoh.is_none(),
                    ..NodeCommand::default()
                }
                .args(),
            );
            match node {
                Node::Plant => cmd.args(&options.plant_args),
                Node::Controller => cmd.args(&options.controller_args),
                Node::Observer => cmd.args(&options.observer_args),
            };
            // One thread per zenoh runtime pool unless the user chose: three processes share
            // two cores, and idle pool threads only add context switches to the loop.
            if std::env::var_os("ZENOH_RUNTIME").is_none() {
                cmd.env("ZENOH_RUNTIME", SMALL_RUNTIME);
            }
            cmd.stdin(Stdio::null());
            let child = cmd.spawn().map_err(|source| LaunchError::Spawn {
                program: node.binary().to_string(),
                source,
                hint: "",
            })?;
            set.children.push((node.name().to_string(), child));
            endpoints.push(listen);
        }
        Ok(set)
    }

    /// Starts this host's share of a manifest (see [`crate::manifest`]), zenohd first, each
    /// process in the manifest's folder. `zenohd` is the router's program (a bare name is
    /// looked up on the PATH).
    pub fn launch_manifest(
        loaded: &Loaded,
        host: &str,
        programs: &Programs,
        zenohd: &Path,
    ) -> Result<NodeSet, LaunchError> {
        let processes = loaded.processes(host)?;
        let mut set = NodeSet {
            children: Vec::new(),
        };
        for process in processes {
            let mut cmd = if let Some(node) = process.program.node() {
                programs.check().map_err(LaunchError::Programs)?;
                let mut cmd = programs.command(node);
                cmd.args(
                    NodeCommand {
                        exit_with_parent: true,
                        ..NodeCommand::default()
                    }
                    .args(),
                );
                if std::env::var_os("ZENOH_RUNTIME").is_none() {
                    cmd.env("ZENOH_RUNTIME", SMALL_RUNTIME);
                }
                cmd
            } else {
                Command::new(zenohd)
            };
            cmd.args(&process.args)
                .current_dir(&loaded.dir)
                .stdin(Stdio::null());
            let child = cmd
                .spawn()
                .map_err(|source| match process.program == Program::Router {
                    true => LaunchError::Spawn {
                        program: zenohd.display().to_string(),
                        source,
                        hint: " (install it with `cargo install zenohd --version 1.10.2 --locked`)",
                    },
                    false => LaunchError::Spawn {
                        program: process.program.to_string(),
                        source,
                        hint: "",
                    },
                })?;
            set.children.push((process.program.to_string(), child));
            if set.children.len() == 1 && process.program == Program::Router {
                // Let the router bind its listeners before its local clients dial it.
                std::thread::sleep(Duration::from_millis(300));
            }
        }
        Ok(set)
    }

    /// Children started elsewhere, supervised and stopped as nodes.
    pub fn from_children(children: Vec<(String, Child)>) -> NodeSet {
        NodeSet { children }
    }

    pub fn pids(&self) -> Vec<(String, u32)> {
        self.children
            .iter()
            .map(|(n, c)| (n.clone(), c.id()))
            .collect()
    }

    /// A node that exited on its own, with its status.
    pub fn exited(&mut self) -> Option<String> {
        for (name, child) in &mut self.children {
            if let Ok(Some(status)) = child.try_wait() {
                return Some(format!("{name} exited ({status})"));
            }
        }
        None
    }

    /// SIGTERM to every node, then waits up to `grace` for each before SIGKILL.
    /// Returns the names of the nodes that had to be killed.
    pub fn shutdown(&mut self, grace: Duration) -> Vec<String> {
        for (_, child) in &self.children {
            terminate(child);
        }
        let deadline = Instant::now() + grace;
        let mut killed = Vec::new();
        for (name, child) in &mut self.children {
            if stop_within(child, deadline) {
                killed.push(name.clone());
            }
        }
        self.children.clear();
        killed
    }
}

impl Drop for NodeSet {
    fn drop(&mut self) {
        self.shutdown(Duration::from_secs(3));
    }
}
