//! Launch manifests: which host runs which nodes of one robot, with which Zenoh and robot
//! configuration (deploy/*.toml).
//!
//! Relative paths in a manifest are relative to the manifest's folder, and `up --manifest`
//! starts every node in that folder, so relative paths inside the Zenoh configurations (TLS
//! certificates) resolve there too. In a `zenoh` path, `{node}` is replaced by the node's name,
//! so that each node can have its own certificate.
//!
//! For the host agents (`pantograph launch`), [`Loaded::host_parts`] cuts out each host's part:
//! what the launch is about (robot, stepping, case, seed, the host's nodes and policies, the
//! robot configuration), never its endpoints, Zenoh configurations or certificates, which stay
//! on each host. The agent's side is [`panto_agent::part`].
//!
//! A host's `tls` folder (one of those `pantograph certs` writes) gives its nodes mutual TLS,
//! each with its own identity `<robot>-<node>`; a host's `roles` say which client identities
//! (supervisor, viewer, rest) run there, for `pantograph certs` and `pantograph acl`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use panto_controller::Case;
use panto_protocol::{AgentLaunch, BundleFile, Header, Node, Stepping};
use panto_runtime::args::NodeCommand;
use serde::{Deserialize, Serialize};

pub use crate::identities::Role;
pub(crate) use panto_agent::one_line;
use panto_agent::part::{Part, PartHost, ROBOT_CONFIG};
pub use panto_agent::policy::{Policy, Restart};
pub use panto_agent::{node_command, part_hash, short, Process, Program};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Robot id: keys are panto/<robot>/...
    pub robot: String,
    /// `lockstep` or `realtime` (default).
    #[serde(default = "default_stepping")]
    pub stepping: Stepping,
    /// Robot and control configuration (TOML) of every node; default: the embedded one.
    pub robot_config: Option<PathBuf>,
    /// The controller's initial case.
    #[serde(default = "default_case")]
    pub case: Case,
    /// Seed of the plant's PSD noise.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Roles (`plant`, `observer`, `controller`) run by their owner, not by an agent: a drive
    /// or a node in another language. `launch` waits for them under the readiness contract
    /// like for the others; no host lists them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub external: Vec<Node>,
    pub hosts: BTreeMap<String, Host>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Host {
    /// Nodes started on this host, in the order given (zenohd is always started first).
    #[serde(default)]
    pub nodes: Vec<Program>,
    /// Zenoh configuration (JSON5) of the stack's nodes here; `{node}` is replaced by the node.
    pub zenoh: Option<String>,
    /// Endpoints the nodes connect to (override the file's), e.g. the router's.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints the nodes listen on (peer mode).
    #[serde(default)]
    pub listen: Vec<String>,
    /// This host's certificates folder (one of those `pantograph certs` writes): its nodes
    /// are clients of the router over mutual TLS, each presenting `<robot>-<node>`.
    pub tls: Option<PathBuf>,
    /// The client identities that run here (`supervisor`, `viewer`, `rest`): `pantograph
    /// certs` issues their certificates into this host's folder, `pantograph acl` grants
    /// their rights.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub roles: Vec<Role>,
    /// The router's configuration when `zenohd` is one of the nodes.
    pub router_zenoh: Option<PathBuf>,
    /// Overrides the manifest's robot_config on this host.
    pub robot_config: Option<PathBuf>,
    /// What a host agent does when a node of this host dies, by node
    /// (`[hosts.<name>.policy.<node>]`); a node not listed is never restarted. `up
    /// --manifest` ignores it: there, one node's exit stops the host's others (systemd's
    /// `Restart=` is the restart policy of that path).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub policy: BTreeMap<Program, Policy>,
}

fn default_stepping() -> Stepping {
    Stepping::Realtime
}

fn default_case() -> Case {
    Case::TaskDob
}

fn default_seed() -> u64 {
    1
}

/// A manifest read from a file, with the folder its relative paths start from.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub manifest: Manifest,
    pub dir: PathBuf,
}

/// Why a manifest cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// A file that could not be read, or does not parse: one line naming it and the field.
    #[error("{path}: {reason}")]
    File { path: String, reason: String },
    /// What [`Loaded::problems`] found, one per line.
    #[error("{}", .0.join("\n"))]
    Problems(Vec<String>),
    #[error("--host {host:?}: not in the manifest (hosts: {known})")]
    NoHost { host: String, known: String },
    #[error("writing {host}'s part: {reason}")]
    Part { host: String, reason: String },
}

impl ManifestError {
    fn file(path: &Path, reason: impl std::fmt::Display) -> ManifestError {
        ManifestError::File {
            path: path.display().to_string(),
            reason: one_line(&reason.to_string()),
        }
    }
}

impl Loaded {
    /// Reads and parses `path`; an error is one line naming the file and the field.
    pub fn read(path: &Path) -> Result<Loaded, ManifestError> {
        let text = std::fs::read_to_string(path).map_err(|e| ManifestError::file(path, e))?;
        let manifest: Manifest = toml::from_str(&text)
            .map_err(|e| ManifestError::file(path, panto_agent::toml_field::describe(&text, &e)))?;
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        let dir = std::path::absolute(&dir).unwrap_or(dir);
        Ok(Loaded { manifest, dir })
    }

    fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() {
            path.to_path_buf()
        } else {
            self.dir.join(path)
        }
    }

    /// Every problem of the manifest, one line each; empty when it can be launched.
    pub fn problems(&self) -> Vec<String> {
        self.problems_with(true)
    }

    /// The problems of who runs where (hosts, nodes, endpoints, roles), without the files the
    /// manifest names: `pantograph certs` and `pantograph acl` write some of them from it.
    pub fn layout_problems(&self) -> Vec<String> {
        self.problems_with(false)
    }

    /// Every problem; the files the manifest names too when `files`.
    fn problems_with(&self, files: bool) -> Vec<String> {
        let m = &self.manifest;
        let mut problems = self.common_problems(files);
        if m.hosts.is_empty() {
            problems.push("hosts: no [hosts.<name>] table".into());
        }
        let mut placed: BTreeMap<Node, &str> = BTreeMap::new();
        for (i, &node) in m.external.iter().enumerate() {
            if m.external[..i].contains(&node) {
                problems.push(format!("external: \"{node}\" listed twice"));
            }
            placed.insert(node, "external");
        }
        for (name, host) in &m.hosts {
            problems.extend(self.host_problems(name, host, files));
            for node in host.nodes.iter().filter_map(|p| p.node()) {
                if let Some(other) = placed.get(&node) {
                    if *other == "external" && m.external.contains(&node) {
                        problems.push(format!(
                            "hosts.{name}.nodes: \"{bin}\" is external (run by its owner): no host runs it",
                            bin = node.binary()
                        ));
                    } else if other != name {
                        problems.push(format!(
                            "hosts.{name}.nodes: duplicate node \"{bin}\", also on host {other:?} (one {bin} per robot)",
                            bin = node.binary()
                        ));
                    }
                    continue;
                }
                placed.insert(node, name);
            }
        }
        // The nodes of one robot: each must run exactly once across the manifest.
        for node in Node::ALL {
            if !m.hosts.is_empty() && !placed.contains_key(&node) {
                let node = Node::binary(node);
                problems.push(format!("hosts: no host runs {node}"));
            }
        }
        problems
    }

    /// Problems of the manifest's own fields (robot, case, robot_config).
    fn common_problems(&self, files: bool) -> Vec<String> {
        let m = &self.manifest;
        let mut problems = Vec::new();
        if let Err(e) = panto_protocol::keys::validate_robot_id(&m.robot) {
            problems.push(format!("robot: {e}"));
        }
        if files {
            self.check_robot_config("robot_config", m.robot_config.as_deref(), &mut problems);
        }
        problems
    }

    /// Problems of one host's table on its own (not where the other hosts put their nodes).
    fn host_problems(&self, name: &str, host: &Host, files: bool) -> Vec<String> {
        let mut problems = Vec::new();
        let field = |f: &str| format!("hosts.{name}.{f}");
        if let Err(e) = panto_protocol::keys::validate_host_name(name) {
            problems.push(format!("hosts.{name}: {e}"));
        }
        let mut here: Vec<Program> = Vec::new();
        for &program in &host.nodes {
            if here.contains(&program) {
                problems.push(format!("{}: \"{program}\" listed twice", field("nodes")));
                continue;
            }
            here.push(program);
        }
        for (kind, endpoints) in [("connect", &host.connect), ("listen", &host.listen)] {
            for ep in endpoints {
                if let Err(reason) = panto_bus::check_network_endpoint(ep) {
                    problems.push(format!("{}: bad endpoint {ep:?}: {reason}", field(kind)));
                }
            }
        }
        if let Some(dir) = &host.tls {
            let dir = self.resolve(dir);
            if files && !dir.is_dir() {
                problems.push(format!(
                    "{}: {}: no such folder (write it with `pantograph certs --manifest ...`)",
                    field("tls"),
                    dir.display()
                ));
            }
            for ep in host.connect.iter().chain(&host.listen) {
                if !(ep.starts_with("tls/") || ep.starts_with("quic/")) {
                    problems.push(format!(
                        "{}: {ep:?} is not tls/ or quic/, but the host's nodes use TLS",
                        field("connect")
                    ));
                }
            }
        }
        let stack_nodes: Vec<Program> = here
            .iter()
            .copied()
            .filter(|p| *p != Program::Router)
            .collect();
        match &host.zenoh {
            Some(pattern) => {
                for node in &stack_nodes {
                    let path = self.resolve(Path::new(&pattern.replace("{node}", node.name())));
                    if files {
                        self.check_zenoh(&field("zenoh"), &path, &mut problems);
                    }
                }
            }
            None if !stack_nodes.is_empty() && host.connect.is_empty() => problems.push(format!(
                "hosts.{name}: nodes need a zenoh config or connect endpoints"
            )),
            None => {}
        }
        match (&host.router_zenoh, here.contains(&Program::Router)) {
            (Some(path), true) => {
                if files {
                    let path = self.resolve(path);
                    self.check_zenoh(&field("router_zenoh"), &path, &mut problems);
                    if let Ok(Some(problem)) = panto_bus::session::router_config_problem(&path) {
                        problems.push(format!("{}: {problem}", field("router_zenoh")));
                    }
                }
            }
            (None, true) => problems.push(format!(
                "{}: zenohd needs its configuration",
                field("router_zenoh")
            )),
            (Some(_), false) => problems.push(format!(
                "{}: set but zenohd is not one of the nodes",
                field("router_zenoh")
            )),
            (None, false) => {}
        }
        for (node, policy) in &host.policy {
            let at = format!("{}.{node}", field("policy"));
            if !stack_nodes.contains(node) {
                problems.push(format!("{at}: \"{node}\" is not one of this host's nodes"));
            }
            if let Err((f, reason)) = policy.check() {
                problems.push(format!("{at}.{f}: {reason}"));
            }
        }
        if files {
            self.check_robot_config(
                &field("robot_config"),
                host.robot_config.as_deref(),
                &mut problems,
            );
        }
        problems
    }

    fn check_zenoh(&self, field: &str, path: &Path, problems: &mut Vec<String>) {
        if !path.is_file() {
            problems.push(format!("{field}: {}: no such file", path.display()));
        } else if let Err(e) = panto_bus::check_config_file(path) {
            problems.push(format!("{field}: {}", one_line(&e.to_string())));
        }
    }

    fn check_robot_config(&self, field: &str, path: Option<&Path>, problems: &mut Vec<String>) {
        let Some(path) = path else { return };
        let path = self.resolve(path);
        if !path.is_file() {
            problems.push(format!("{field}: {}: no such file", path.display()));
        } else if let Err(e) = panto_model::Config::load(&path) {
            problems.push(format!("{field}: {}", one_line(&e.to_string())));
        }
    }

    /// The host's table, or an error naming the hosts there are.
    fn host(&self, host: &str) -> Result<&Host, ManifestError> {
        self.manifest.hosts.get(host).ok_or_else(|| {
            let names: Vec<&str> = self.manifest.hosts.keys().map(String::as_str).collect();
            ManifestError::NoHost {
                host: host.to_string(),
                known: names.join(", "),
            }
        })
    }

    /// None when the manifest has no problem.
    fn refuse_problems(&self) -> Result<(), ManifestError> {
        let problems = self.problems();
        match problems.is_empty() {
            true => Ok(()),
            false => Err(ManifestError::Problems(problems)),
        }
    }

    /// The processes `host` starts, zenohd first; an error when the host is not in the
    /// manifest or the manifest has problems.
    pub fn processes(&self, host: &str) -> Result<Vec<Process>, ManifestError> {
        let h = self.host(host)?;
        self.refuse_problems()?;
        Ok(self.processes_of(h))
    }

    /// The processes of one host's table, zenohd first.
    fn processes_of(&self, h: &Host) -> Vec<Process> {
        let m = &self.manifest;
        let robot_config = h
            .robot_config
            .as_ref()
            .or(m.robot_config.as_ref())
            .map(|p| self.resolve(p));
        let mut order: Vec<Program> = h.nodes.clone();
        order.sort_by_key(|p| *p != Program::Router);
        let mut processes = Vec::new();
        for program in order {
            let args = match program.node() {
                None => match &h.router_zenoh {
                    Some(router) => vec!["-c".into(), path_arg(&self.resolve(router))],
                    None => Vec::new(),
                },
                Some(node) => node_command(
                    node,
                    &m.robot,
                    m.stepping,
                    robot_config.as_deref(),
                    self.session(h, program),
                    m.seed,
                    m.case,
                ),
            };
            processes.push(Process { program, args });
        }
        processes
    }

    /// The session flags a host's table gives its node `program`: its Zenoh file, endpoints
    /// and certificates folder (a client of the router with it).
    fn session(&self, h: &Host, program: Program) -> NodeCommand {
        NodeCommand {
            zenoh: h
                .zenoh
                .as_ref()
                .map(|pattern| self.resolve(Path::new(&pattern.replace("{node}", program.name())))),
            connect: h.connect.clone(),
            listen: h.listen.clone(),
            mode: h.tls.as_ref().map(|_| "client".to_string()),
            tls: h.tls.as_ref().map(|dir| self.resolve(dir)),
            ..NodeCommand::default()
        }
    }

    /// The hosts that run nodes an agent starts (zenohd is not one: it runs as its own
    /// service), in the manifest's order.
    pub fn agent_hosts(&self) -> Vec<String> {
        self.manifest
            .hosts
            .iter()
            .filter(|(_, h)| h.nodes.iter().any(|p| *p != Program::Router))
            .map(|(name, _)| name.clone())
            .collect()
    }

    /// Every [`Loaded::agent_hosts`] host's part for its agent, once the manifest has no
    /// problem: each a manifest of that host alone, every file it names carried along under
    /// a fixed relative path, hashed. zenohd is left out (an agent reaches `launch` through
    /// the router, which runs as its own service).
    pub fn host_parts(&self) -> Result<Vec<AgentLaunch>, ManifestError> {
        self.refuse_problems()?;
        self.agent_hosts()
            .iter()
            .map(|host| self.host_part(host))
            .collect()
    }

    /// One host's part (see [`Loaded::host_parts`], which checks the manifest first): what
    /// the launch is about and the robot configuration, nothing of the host's session.
    fn host_part(&self, host: &str) -> Result<AgentLaunch, ManifestError> {
        let h = self.host(host)?;
        let m = &self.manifest;
        let mut files = Vec::new();
        let robot_config = match h.robot_config.as_ref().or(m.robot_config.as_ref()) {
            Some(path) => {
                let text = std::fs::read_to_string(self.resolve(path))
                    .map_err(|e| ManifestError::file(&self.resolve(path), e))?;
                files.push(BundleFile {
                    path: ROBOT_CONFIG.into(),
                    text,
                });
                Some(ROBOT_CONFIG.to_string())
            }
            None => None,
        };
        let part = Part {
            robot: m.robot.clone(),
            stepping: m.stepping,
            robot_config,
            case: m.case,
            seed: m.seed,
            hosts: BTreeMap::from([(
                host.to_string(),
                PartHost {
                    nodes: h
                        .nodes
                        .iter()
                        .copied()
                        .filter(|p| *p != Program::Router)
                        .collect(),
                    policy: h.policy.clone(),
                },
            )]),
        };
        let manifest = toml::to_string(&part).map_err(|e| ManifestError::Part {
            host: host.to_string(),
            reason: e.to_string(),
        })?;
        let hash = part_hash(&manifest, &files);
        Ok(AgentLaunch {
            header: Header::new(0, 0),
            host: host.to_string(),
            manifest,
            files,
            hash,
        })
    }
}

fn path_arg(path: &Path) -> String {
    path.display().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).unwrap();
        }
        std::fs::write(&path, text).unwrap();
        path
    }

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("panto-manifest-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        write(&dir, "zenoh/client.json5", "{ mode: \"client\" }");
        write(&dir, "zenoh/router.json5", "{ mode: \"router\" }");
        dir
    }

    const GOOD: &str = r#"
robot = "r0"
stepping = "lockstep"

[hosts.a]
nodes = ["plant-sim", "zenohd", "controller"]
zenoh = "zenoh/client.json5"
connect = ["tcp/10.0.0.1:7447"]
router_zenoh = "zenoh/router.json5"

[hosts.b]
nodes = ["observer"]
zenoh = "zenoh/client.json5"
connect = ["tcp/10.0.0.1:7447"]

[hosts.c]
connect = ["tcp/10.0.0.1:7447"]
"#;

    #[test]
    fn a_good_manifest_launches_each_hosts_nodes_router_first() {
        let dir = scratch("good");
        let loaded = Loaded::read(&write(&dir, "site.toml", GOOD)).unwrap();
        assert_eq!(loaded.problems(), Vec::<String>::new());
        let a = loaded.processes("a").unwrap();
        let nodes: Vec<&str> = a.iter().map(|p| p.program.name()).collect();
        assert_eq!(nodes, ["zenohd", "plant-sim", "controller"]);
        assert_eq!(
            a[0].args[1],
            dir.join("zenoh/router.json5").display().to_string()
        );
        let plant = a[1].args.join(" ");
        assert!(plant.contains("--robot r0 --stepping lockstep"), "{plant}");
        assert!(plant.contains("--connect tcp/10.0.0.1:7447"), "{plant}");
        assert!(plant.contains("--seed 1"), "{plant}");
        assert!(a[2].args.join(" ").contains("--case task-dob"));
        assert!(loaded.processes("c").unwrap().is_empty());
        let err = loaded.processes("d").unwrap_err().to_string();
        assert!(
            err.contains("--host \"d\"") && err.contains("a, b, c"),
            "{err}"
        );
    }

    /// An external role is run by its owner: no host may list it, no agent is sent it, and the
    /// manifest is complete without it.
    #[test]
    fn an_external_role_is_started_by_no_host() {
        let dir = scratch("external");
        let external = GOOD
            .replace(
                "stepping = \"lockstep\"",
                "stepping = \"lockstep\"\nexternal = [\"plant\"]",
            )
            .replace(
                "nodes = [\"plant-sim\", \"zenohd\", \"controller\"]",
                "nodes = [\"zenohd\", \"controller\"]",
            );
        let loaded = Loaded::read(&write(&dir, "site.toml", &external)).unwrap();
        assert_eq!(loaded.problems(), Vec::<String>::new());
        assert_eq!(loaded.manifest.external, [Node::Plant]);
        let parts = loaded.host_parts().unwrap();
        assert!(
            parts.iter().all(|p| !p.manifest.contains("plant-sim")),
            "{parts:?}"
        );
        // Listed by a host as well, or twice: one line each.
        let both = external.replace(
            "external = [\"plant\"]",
            "external = [\"plant\", \"observer\", \"plant\"]",
        );
        let loaded = Loaded::read(&write(&dir, "both.toml", &both)).unwrap();
        assert_eq!(
            loaded.problems(),
            [
                "external: \"plant\" listed twice",
                "hosts.b.nodes: \"observer\" is external (run by its owner): no host runs it",
            ]
        );
        // Not listed anywhere: still missing.
        let none = external.replace("external = [\"plant\"]", "");
        let loaded = Loaded::read(&write(&dir, "none.toml", &none)).unwrap();
        assert_eq!(loaded.problems(), ["hosts: no host runs plant-sim"]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn every_problem_is_one_line_naming_the_field() {
        let dir = scratch("bad");
        let bad = r#"
robot = "r0"

[hosts.a]
nodes = ["plant-sim", "controller", "controller"]
zenoh = "zenoh/clinet.json5"
connect = ["tcp/10.0.0.1"]

[hosts.b]
nodes = ["controller", "zenohd"]
connect = ["tcp/10.0.0.1:7447"]
listen = ["pigeon/x:1"]
"#;
        let loaded = Loaded::read(&write(&dir, "bad.toml", bad)).unwrap();
        let problems = loaded.problems();
        let has = |needle: &str| problems.iter().any(|p| p.contains(needle));
        assert!(
            has("hosts.a.nodes: \"controller\" listed twice"),
            "{problems:#?}"
        );
        assert!(
            has("hosts.b.nodes: duplicate node \"controller\", also on host \"a\""),
            "{problems:#?}"
        );
        assert!(
            has("hosts.a.zenoh:") && has("clinet.json5: no such file"),
            "{problems:#?}"
        );
        assert!(
            has("hosts.a.connect: bad endpoint \"tcp/10.0.0.1\""),
            "{problems:#?}"
        );
        assert!(
            has("hosts.b.listen: bad endpoint \"pigeon/x:1\""),
            "{problems:#?}"
        );
        assert!(
            has("hosts.b.router_zenoh: zenohd needs its configuration"),
            "{problems:#?}"
        );
        assert!(has("hosts: no host runs observer"), "{problems:#?}");
        assert!(problems.iter().all(|p| !p.contains('\n')), "{problems:#?}");
        assert!(loaded.processes("a").is_err());
    }

    #[test]
    fn unknown_keys_and_bad_files_name_the_field() {
        let dir = scratch("keys");
        let err = Loaded::read(&write(
            &dir,
            "typo.toml",
            "robot = \"r0\"\n[hosts.a]\nnode = []\n",
        ))
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("unknown field `node`") && !err.contains('\n'),
            "{err}"
        );
        for (text, field, what) in [
            (
                "robot = \"r0\"\n[hosts.a]\nnodes = [\n  \"plant-sim\",\n  \"planter\",\n]\n",
                "hosts.a.nodes: ",
                "unknown node \"planter\"; one of zenohd, plant-sim, observer, controller",
            ),
            (
                "robot = \"r0\"\ncase = \"task-pid\"\n",
                "case: ",
                "task-pid",
            ),
        ] {
            let err = Loaded::read(&write(&dir, "typed.toml", text))
                .unwrap_err()
                .to_string();
            assert!(
                err.contains(&format!("typed.toml: {field}")) && err.contains(what),
                "{err}"
            );
            assert!(!err.contains('\n'), "{err}");
        }
        let err = Loaded::read(&dir.join("missing.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing.toml"), "{err}");
        write(&dir, "robot.toml", "[robot]\n");
        write(&dir, "zenoh/broken.json5", "{ mode: ");
        let text = GOOD
            .replace(
                "stepping = \"lockstep\"",
                "stepping = \"lockstep\"\nrobot_config = \"robot.toml\"",
            )
            .replace("zenoh/router.json5", "zenoh/broken.json5");
        let problems = Loaded::read(&write(&dir, "files.toml", &text))
            .unwrap()
            .problems();
        assert!(
            problems.iter().any(|p| p.starts_with("robot_config: ")),
            "{problems:#?}"
        );
        assert!(
            problems
                .iter()
                .any(|p| p.starts_with("hosts.a.router_zenoh: ")),
            "{problems:#?}"
        );
    }

    /// The part of `host` among the manifest's parts.
    fn part_of(loaded: &Loaded, host: &str) -> AgentLaunch {
        let parts = loaded.host_parts().unwrap();
        parts.into_iter().find(|p| p.host == host).unwrap()
    }

    /// GOOD with a robot configuration and a restart policy, in a folder of its own.
    fn with_files(tag: &str) -> Loaded {
        let dir = scratch(tag);
        let config = panto_model::Config::default_config().unwrap();
        write(&dir, "robot.toml", &toml::to_string(&config).unwrap());
        let text = GOOD.replace(
            "stepping = \"lockstep\"",
            "stepping = \"lockstep\"\nrobot_config = \"robot.toml\"",
        ) + "\n[hosts.a.policy.controller]\nrestart = \"on-failure\"\nlimit = 2\n";
        Loaded::read(&write(&dir, "site.toml", &text)).unwrap()
    }

    #[test]
    fn a_host_part_carries_what_the_launch_is_about_and_the_agent_starts_what_up_would() {
        let loaded = with_files("part");
        assert_eq!(loaded.problems(), Vec::<String>::new());
        assert_eq!(loaded.agent_hosts(), ["a", "b"], "c runs no node");
        let part = part_of(&loaded, "a");
        assert_eq!(part.host, "a");
        assert_eq!(part.hash, part_hash(&part.manifest, &part.files));
        assert_eq!(part.hash.len(), 64);
        let paths: Vec<&str> = part.files.iter().map(|f| f.path.as_str()).collect();
        assert_eq!(paths, ["robot.toml"], "no Zenoh configuration travels");
        for never in [
            "zenohd", "hosts.b", "connect", "listen", "zenoh", "10.0.0.1",
        ] {
            assert!(!part.manifest.contains(never), "{never}: {}", part.manifest);
        }

        let checked = panto_agent::part::Part::check(&part, "a").unwrap();
        let state = scratch("part-agent");
        let unpacked = checked.unpack(&state).unwrap();
        let there = state.join(format!("r0-{}", &part.hash[..12]));
        assert_eq!(unpacked.dir, there);
        let session = panto_agent::part::NodeSession {
            connect: vec!["tcp/10.0.0.1:7447".into()],
            ..Default::default()
        };
        let launches = unpacked.processes(&session);
        let here: Vec<Process> = loaded
            .processes("a")
            .unwrap()
            .into_iter()
            .filter(|p| p.program != Program::Router)
            .collect();
        assert_eq!(launches.len(), here.len());
        for ((got, policy), want) in launches.iter().zip(&here) {
            assert_eq!(got.program, want.program);
            // The same flags but the session's: the configuration now in the launch's
            // folder, the endpoints the agent's own.
            let config = |args: &[String]| -> String {
                let i = args.iter().position(|a| a == "--config").unwrap();
                args[i + 1].clone()
            };
            assert_eq!(
                config(&got.args),
                there.join("robot.toml").display().to_string()
            );
            assert_eq!(
                config(&want.args),
                loaded.dir.join("robot.toml").display().to_string()
            );
            let session_flags = [
                "--config",
                "--zenoh",
                "--connect",
                "--listen",
                "--mode",
                "--tls",
            ];
            let rest = |args: &[String]| -> Vec<String> {
                let mut out = Vec::new();
                let mut skip = false;
                for a in args {
                    if skip {
                        skip = false;
                    } else if session_flags.contains(&a.as_str()) {
                        skip = true;
                    } else {
                        out.push(a.clone());
                    }
                }
                out
            };
            assert_eq!(rest(&got.args), rest(&want.args), "{}", want.program);
            let line = got.args.join(" ");
            assert!(
                line.contains("--connect tcp/10.0.0.1:7447") && line.contains("--mode client"),
                "{line}"
            );
            let restart = if got.program == Program::Node(Node::Controller) {
                Restart::OnFailure
            } else {
                Restart::Never
            };
            assert_eq!(policy.restart, restart, "{}", got.program);
        }
        assert_eq!(launches[1].1.limit, 2);
        let written = std::fs::read_to_string(there.join("robot.toml")).unwrap();
        assert_eq!(written, part.files[0].text);
        // The same content gives the same hash: what runs is pinned by it.
        assert_eq!(part_of(&loaded, "a").hash, part.hash);
        assert_ne!(part_of(&loaded, "b").hash, part.hash);
    }

    #[test]
    fn a_manifest_uses_network_endpoints_and_tls_endpoints_with_a_tls_folder() {
        let dir = scratch("endpoints");
        let text = GOOD.replacen(
            "connect = [\"tcp/10.0.0.1:7447\"]\n",
            "connect = [\"unixsock-stream//tmp/x\"]\ntls = \"certs/a\"\n",
            1,
        );
        let problems = Loaded::read(&write(&dir, "e.toml", &text))
            .unwrap()
            .problems();
        let has = |needle: &str| problems.iter().any(|p| p.contains(needle));
        assert!(
            has("hosts.a.connect: bad endpoint \"unixsock-stream//tmp/x\""),
            "{problems:#?}"
        );
        assert!(
            has("hosts.a.tls: ") && has("certs/a: no such folder"),
            "{problems:#?}"
        );
        assert!(
            has("hosts.a.connect: \"unixsock-stream//tmp/x\" is not tls/ or quic/"),
            "{problems:#?}"
        );
    }

    #[test]
    fn a_policy_names_a_node_of_its_host_and_a_sane_backoff() {
        let dir = scratch("policy");
        let text = GOOD.to_string()
            + "\n[hosts.a.policy.observer]\nrestart = \"on-failure\"\n[hosts.a.policy.controller]\nrestart = \"on-failure\"\nbackoff_s = -1.0\n";
        let problems = Loaded::read(&write(&dir, "p.toml", &text))
            .unwrap()
            .problems();
        let has = |needle: &str| problems.iter().any(|p| p.contains(needle));
        assert!(
            has("hosts.a.policy.observer: \"observer\" is not one of this host's nodes"),
            "{problems:#?}"
        );
        assert!(
            has("hosts.a.policy.controller.backoff_s: -1 is not a wait"),
            "{problems:#?}"
        );
        for (line, field) in [
            (
                "backoff_s = 0.0",
                "backoff_s: 0 is not a wait of 0.5 to 30 s",
            ),
            ("limit = 101", "limit: 101 is more than 100"),
        ] {
            let text = GOOD.to_string()
                + &format!("\n[hosts.a.policy.controller]\nrestart = \"on-failure\"\n{line}\n");
            let problems = Loaded::read(&write(&dir, "r.toml", &text))
                .unwrap()
                .problems();
            assert!(
                problems
                    .iter()
                    .any(|p| p.contains(&format!("hosts.a.policy.controller.{field}"))),
                "{problems:#?}"
            );
        }
        let err = Loaded::read(&write(
            &dir,
            "q.toml",
            &(GOOD.to_string() + "\n[hosts.a.policy.controller]\nrestart = \"always\"\n"),
        ))
        .unwrap_err()
        .to_string();
        assert!(err.contains("restart") && !err.contains('\n'), "{err}");
    }
}
