//! Who runs where, read from launch manifests: the identities of a secured deployment, one
//! certificate each, whose common name the router's access control knows it by.
//!
//! - `router`: the host that runs zenohd (its certificate is valid for localhost, 127.0.0.1 and
//!   every address the manifests connect to);
//! - `agent-<host>`: the host agent of every host that runs nodes;
//! - `<robot>-<node>` (e.g. `r0-plant-sim`): every node of every robot, on its host;
//! - `supervisor` (commands motion and the agents), `viewer` and `rest` (read-only: a recorder
//!   or live view, zenohd's REST bridge): the hosts whose `roles` name them.
//!
//! `pantograph certs` issues these, `pantograph acl` grants their rights
//! ([`crate::acl`]): both from the same manifests, so the rules cannot drift from who runs
//! where.

use std::collections::{BTreeMap, BTreeSet};

use panto_protocol::Node;
use serde::{Deserialize, Serialize};

use crate::manifest::{Loaded, Program};

/// A client identity a host runs besides its nodes (`[hosts.<name>] roles = [...]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    /// The CLI and the live view: commands motion, resets, launches and stops.
    Supervisor,
    /// A recorder or a dashboard: subscribes and asks read-only queries.
    Viewer,
    /// zenohd's REST plugin, run as a client of the router (deploy/zenoh/rest-bridge.json5):
    /// read-only, as a viewer.
    Rest,
}

impl Role {
    pub const ALL: [Role; 3] = [Role::Supervisor, Role::Viewer, Role::Rest];

    pub fn name(self) -> &'static str {
        match self {
            Role::Supervisor => "supervisor",
            Role::Viewer => "viewer",
            Role::Rest => "rest",
        }
    }
}

/// One identity of a deployment.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Identity {
    Router,
    Agent { host: String },
    Node { robot: String, node: Node },
    Client(Role),
}

impl Identity {
    /// The certificate's common name.
    pub fn name(&self) -> String {
        match self {
            Identity::Router => "router".into(),
            Identity::Agent { host } => agent_identity(host),
            Identity::Node { robot, node } => {
                panto_runtime::args::node_identity(robot, node.binary())
            }
            Identity::Client(role) => role.name().into(),
        }
    }
}

/// The identity of the agent of `host`.
pub fn agent_identity(host: &str) -> String {
    format!("agent-{host}")
}

/// The identities of one or more manifests (one router shared by several robots).
#[derive(Debug, Clone, Default)]
pub struct Identities {
    /// Each host's identities.
    pub hosts: BTreeMap<String, BTreeSet<Identity>>,
    /// Each robot's nodes.
    pub robots: BTreeMap<String, BTreeSet<Node>>,
    /// Names the router's certificate is valid for: localhost, 127.0.0.1 and the hosts of
    /// every endpoint the manifests connect to.
    pub router_names: BTreeSet<String>,
}

/// Why the manifests name no complete secured deployment.
#[derive(Debug, thiserror::Error)]
pub enum IdentityError {
    /// A manifest's own layout problems, one per line.
    #[error("{}", .0.join("\n"))]
    Layout(Vec<String>),
    #[error("hosts: no host runs zenohd; list it in the nodes of the router's host (an agent never starts it, but its certificate goes there)")]
    NoRouter,
    #[error("hosts: no host has roles = [\"supervisor\"]; name the host the CLI runs on, or nothing could command the robot")]
    NoSupervisor,
}

impl Identities {
    /// Every identity of `manifests`; an error names what is missing (a router, a supervisor)
    /// or a manifest's own problems.
    pub fn of(manifests: &[Loaded]) -> Result<Identities, IdentityError> {
        let mut ids = Identities::default();
        ids.router_names
            .extend(["localhost".to_string(), "127.0.0.1".to_string()]);
        for loaded in manifests {
            let problems = loaded.layout_problems();
            if !problems.is_empty() {
                return Err(IdentityError::Layout(problems));
            }
            let m = &loaded.manifest;
            for (host, h) in &m.hosts {
                let here = ids.hosts.entry(host.clone()).or_default();
                for &program in &h.nodes {
                    match program {
                        Program::Node(node) => {
                            here.insert(Identity::Node {
                                robot: m.robot.clone(),
                                node,
                            });
                            here.insert(Identity::Agent { host: host.clone() });
                            ids.robots.entry(m.robot.clone()).or_default().insert(node);
                        }
                        Program::Router => {
                            here.insert(Identity::Router);
                        }
                    }
                }
                here.extend(h.roles.iter().map(|&r| Identity::Client(r)));
                for ep in h.connect.iter().chain(&h.listen) {
                    if let Some(name) = endpoint_host(ep) {
                        ids.router_names.insert(name);
                    }
                }
            }
        }
        let any = |want: &Identity| ids.hosts.values().any(|ids| ids.contains(want));
        if !any(&Identity::Router) {
            return Err(IdentityError::NoRouter);
        }
        if !any(&Identity::Client(Role::Supervisor)) {
            return Err(IdentityError::NoSupervisor);
        }
        Ok(ids)
    }

    /// The hosts that run an agent.
    pub fn agent_hosts(&self) -> Vec<&str> {
        self.hosts
            .iter()
            .filter(|(_, ids)| ids.iter().any(|i| matches!(i, Identity::Agent { .. })))
            .map(|(h, _)| h.as_str())
            .collect()
    }

    /// Every identity once, with the hosts it goes to (one client role may run on several).
    pub fn all(&self) -> BTreeMap<Identity, Vec<&str>> {
        let mut all: BTreeMap<Identity, Vec<&str>> = BTreeMap::new();
        for (host, ids) in &self.hosts {
            for id in ids {
                all.entry(id.clone()).or_default().push(host);
            }
        }
        all
    }
}

/// The host of an endpoint such as `quic/10.0.0.1:7447` or `tls/[::1]:7447`.
fn endpoint_host(endpoint: &str) -> Option<String> {
    let (_, address) = endpoint.split_once('/')?;
    let address = address.split(['?', '#']).next()?;
    let (host, _port) = address.rsplit_once(':')?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    (!host.is_empty()).then(|| host.to_string())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::path::{Path, PathBuf};

    /// Three hosts: zenohd, plant and controller on a; the observer on b; the supervisor on
    /// c; a viewer on c too and the REST bridge on a.
    pub(crate) const SITE: &str = r#"
robot = "r0"
stepping = "lockstep"

[hosts.a]
nodes = ["zenohd", "plant-sim", "controller"]
router_zenoh = "zenoh/router.json5"
connect = ["quic/localhost:7447"]
roles = ["rest"]

[hosts.b]
nodes = ["observer"]
connect = ["quic/10.0.0.1:7447"]

[hosts.c]
connect = ["quic/10.0.1.1:7447"]
roles = ["supervisor", "viewer"]
"#;

    pub(crate) fn site(tag: &str, text: &str) -> Loaded {
        let dir = std::env::temp_dir().join(format!("panto-ids-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("zenoh")).unwrap();
        std::fs::write(dir.join("zenoh/router.json5"), "{ mode: \"router\" }").unwrap();
        let path: PathBuf = dir.join("site.toml");
        std::fs::write(&path, text).unwrap();
        Loaded::read(Path::new(&path)).unwrap()
    }

    #[test]
    fn every_host_node_agent_and_role_has_its_identity() {
        let ids = Identities::of(&[site("ids", SITE)]).unwrap();
        let names =
            |host: &str| -> Vec<String> { ids.hosts[host].iter().map(Identity::name).collect() };
        assert_eq!(
            names("a"),
            ["router", "agent-a", "r0-plant-sim", "r0-controller", "rest"]
        );
        assert_eq!(names("b"), ["agent-b", "r0-observer"]);
        assert_eq!(names("c"), ["supervisor", "viewer"]);
        assert_eq!(ids.agent_hosts(), ["a", "b"]);
        let routers: Vec<&str> = ids.router_names.iter().map(String::as_str).collect();
        assert_eq!(routers, ["10.0.0.1", "10.0.1.1", "127.0.0.1", "localhost"]);
    }

    #[test]
    fn a_deployment_needs_a_router_host_and_a_supervisor() {
        let e = Identities::of(&[site(
            "no-router",
            &SITE
                .replace("\"zenohd\", ", "")
                .replace("router_zenoh = \"zenoh/router.json5\"\n", ""),
        )])
        .unwrap_err()
        .to_string();
        assert!(e.contains("no host runs zenohd"), "{e}");
        let e = Identities::of(&[site("no-sup", &SITE.replace("\"supervisor\", ", ""))])
            .unwrap_err()
            .to_string();
        assert!(e.contains("roles = [\"supervisor\"]"), "{e}");
    }

    #[test]
    fn two_robots_share_a_router_and_a_supervisor() {
        let r1 = SITE
            .replace("robot = \"r0\"", "robot = \"r1\"")
            .replace("\"zenohd\", ", "")
            .replace("router_zenoh = \"zenoh/router.json5\"\n", "")
            .replace("roles = [\"rest\"]\n", "");
        let ids = Identities::of(&[site("two-r0", SITE), site("two-r1", &r1)]).unwrap();
        let a: Vec<String> = ids.hosts["a"].iter().map(Identity::name).collect();
        assert!(
            a.contains(&"r1-plant-sim".to_string()) && a.contains(&"r0-plant-sim".to_string()),
            "{a:?}"
        );
        assert_eq!(ids.robots.len(), 2);
    }
}
