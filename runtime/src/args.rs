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

/// A node's command line (after the program), from typed fields: the flags of [`NodeArgs`],
/// and the plant's `--seed` and the controller's `--case`, spelled here once for the launcher,
/// `up --manifest --host`, the host agents and the bench. Fields left empty give no flag.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NodeCommand {
    pub robot: Option<String>,
    pub stepping: Option<Stepping>,
    pub config: Option<PathBuf>,
    pub zenoh: Option<PathBuf>,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    /// `peer` or `client`.
    pub mode: Option<String>,
    pub tls: Option<PathBuf>,
    pub exit_with_parent: bool,
    /// plant-sim's random seed.
    pub seed: Option<u64>,
    /// The controller's case (e.g. `task-dob`).
    pub case: Option<String>,
    /// The controller starts without looking for another one (a launcher's own fresh mesh).
    pub allow_second_controller: bool,
}

impl NodeCommand {
    /// The flags, in this order: robot, stepping, configuration, session (Zenoh file,
    /// endpoints, mode, TLS), the seed and the case, `--exit-with-parent`,
    /// `--allow-second-controller`.
    pub fn args(&self) -> Vec<String> {
        let mut args = Vec::new();
        let mut flag = |name: &str, value: String| args.extend([name.to_string(), value]);
        if let Some(robot) = &self.robot {
            flag("--robot", robot.clone());
        }
        if let Some(stepping) = self.stepping {
            flag("--stepping", stepping.name().to_string());
        }
        if let Some(config) = &self.config {
            flag("--config", config.display().to_string());
        }
        if let Some(zenoh) = &self.zenoh {
            flag("--zenoh", zenoh.display().to_string());
        }
        for ep in &self.connect {
            flag("--connect", ep.clone());
        }
        for ep in &self.listen {
            flag("--listen", ep.clone());
        }
        if let Some(mode) = &self.mode {
            flag("--mode", mode.clone());
        }
        if let Some(tls) = &self.tls {
            flag("--tls", tls.display().to_string());
        }
        if let Some(seed) = self.seed {
            flag("--seed", seed.to_string());
        }
        if let Some(case) = &self.case {
            flag("--case", case.clone());
        }
        if self.exit_with_parent {
            args.push("--exit-with-parent".into());
        }
        if self.allow_second_controller {
            args.push("--allow-second-controller".into());
        }
        args
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    /// The node flags as a program parses them, with the plant's and the controller's own.
    #[derive(Debug, clap::Parser)]
    struct Program {
        #[command(flatten)]
        node: NodeArgs,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long)]
        case: Option<String>,
        #[arg(long)]
        allow_second_controller: bool,
    }

    #[test]
    fn every_flag_built_parses_back_as_the_nodes_read_it() {
        let command = NodeCommand {
            robot: Some("r7".into()),
            stepping: Some(Stepping::Realtime),
            config: Some("/etc/pantograph/robot.toml".into()),
            zenoh: Some("zenoh.json5".into()),
            connect: vec!["tls/10.0.0.1:7447".into(), "tls/10.0.0.2:7447".into()],
            listen: vec!["tcp/127.0.0.1:0".into()],
            mode: Some("client".into()),
            tls: Some("certs/robot-pc".into()),
            exit_with_parent: true,
            seed: Some(42),
            case: Some("task-dob".into()),
            allow_second_controller: true,
        };
        let args = command.args();
        let parsed = Program::try_parse_from(std::iter::once("node".to_string()).chain(args))
            .unwrap_or_else(|e| panic!("{e}"));
        let n = &parsed.node;
        assert_eq!(n.robot, "r7");
        assert_eq!(n.stepping, Stepping::Realtime);
        assert_eq!(n.config, command.config);
        assert_eq!(n.zenoh, command.zenoh);
        assert_eq!(n.connect, command.connect);
        assert_eq!(n.listen, command.listen);
        assert_eq!(n.mode.as_deref(), Some("client"));
        assert_eq!(n.tls, command.tls);
        assert!(n.exit_with_parent);
        assert_eq!(
            (parsed.seed, parsed.case.as_deref()),
            (Some(42), Some("task-dob"))
        );
        assert!(parsed.allow_second_controller);
        // Nothing set, nothing said.
        assert!(NodeCommand::default().args().is_empty());
    }
}
