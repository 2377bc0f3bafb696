//! Launch manifests: which host runs which nodes of one robot, with which Zenoh and robot
//! configuration (deploy/*.toml).
//!
//! Relative paths in a manifest are relative to the manifest's folder, and `up --manifest`
//! starts every node in that folder, so relative paths inside the Zenoh configurations (TLS
//! certificates) resolve there too. In a `zenoh` path, `{node}` is replaced by the node's name,
//! so that each node can have its own certificate.
//!
//! For the host agents (`pantograph launch`), [`Loaded::host_parts`] cuts out each host's part
//! with the configuration files it names, and [`Loaded::from_part`] is the agent's side: the
//! same part checked and written into the agent's folder for that launch, whose
//! [`Loaded::part_launches`] are the very processes `up --manifest --host` would start.

use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};

use panto_protocol::{AgentLaunch, BundleFile, Header, Node, Stepping};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The zenoh project's router, which a manifest may start beside the stack's three programs.
pub const ROUTER: &str = "zenohd";

/// The programs a manifest may start, by name: the router, then each node's binary.
pub fn node_names() -> [&'static str; 4] {
    [
        ROUTER,
        Node::Plant.binary(),
        Node::Observer.binary(),
        Node::Controller.binary(),
    ]
}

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
    pub case: String,
    /// Seed of the plant's PSD noise.
    #[serde(default = "default_seed")]
    pub seed: u64,
    pub hosts: BTreeMap<String, Host>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Host {
    /// Nodes started on this host, in the order given (zenohd is always started first).
    #[serde(default)]
    pub nodes: Vec<String>,
    /// Zenoh configuration (JSON5) of the stack's nodes here; `{node}` is replaced by the node.
    pub zenoh: Option<String>,
    /// Endpoints the nodes connect to (override the file's), e.g. the router's.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints the nodes listen on (peer mode).
    #[serde(default)]
    pub listen: Vec<String>,
    /// The router's configuration when `zenohd` is one of the nodes.
    pub router_zenoh: Option<PathBuf>,
    /// Overrides the manifest's robot_config on this host.
    pub robot_config: Option<PathBuf>,
    /// What a host agent does when a node of this host dies, by node
    /// (`[hosts.<name>.policy.<node>]`); a node not listed is never restarted. `up
    /// --manifest` ignores it: there, one node's exit stops the host's others (systemd's
    /// `Restart=` is the restart policy of that path).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub policy: BTreeMap<String, Policy>,
}

/// Whether a host agent starts a node again after it failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// Stays down, and the status table says how it ended.
    #[default]
    Never,
    /// Started again after an exit other than a clean one (non-zero status, a signal).
    OnFailure,
}

impl Restart {
    pub fn name(self) -> &'static str {
        match self {
            Restart::Never => "never",
            Restart::OnFailure => "on-failure",
        }
    }
}

/// One node's restart policy under a host agent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Policy {
    #[serde(default)]
    pub restart: Restart,
    /// Failures in a row after which it stays down (a run of at least
    /// [`Policy::STABLE_S`] seconds starts the count again).
    #[serde(default = "default_limit")]
    pub limit: u32,
    /// Wait before the first restart, in seconds; doubled for each failure in a row, up to
    /// [`Policy::MAX_BACKOFF_S`].
    #[serde(default = "default_backoff_s")]
    pub backoff_s: f64,
}

impl Policy {
    /// A node that ran this long before it failed is failing afresh.
    pub const STABLE_S: f64 = 60.0;
    /// The back-off never grows beyond this.
    pub const MAX_BACKOFF_S: f64 = 30.0;
}

impl Default for Policy {
    fn default() -> Policy {
        Policy {
            restart: Restart::Never,
            limit: default_limit(),
            backoff_s: default_backoff_s(),
        }
    }
}

fn default_limit() -> u32 {
    5
}

fn default_backoff_s() -> f64 {
    1.0
}

fn default_stepping() -> Stepping {
    Stepping::Realtime
}

fn default_case() -> String {
    "task-dob".into()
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

/// One process to start: the node, its program and arguments, run in `dir`.
#[derive(Debug, Clone, PartialEq)]
pub struct Launch {
    pub node: String,
    pub args: Vec<String>,
}

impl Loaded {
    /// Reads and parses `path`; an error is one line naming the file and the field.
    pub fn read(path: &Path) -> Result<Loaded, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let manifest: Manifest = toml::from_str(&text)
            .map_err(|e| format!("{}: {}", path.display(), one_line(&e.to_string())))?;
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
        let m = &self.manifest;
        let mut problems = self.common_problems();
        if m.hosts.is_empty() {
            problems.push("hosts: no [hosts.<name>] table".into());
        }
        let mut placed: BTreeMap<&str, &str> = BTreeMap::new();
        for (name, host) in &m.hosts {
            problems.extend(self.host_problems(name, host));
            for node in &host.nodes {
                if node == ROUTER || Node::from_binary(node).is_none() {
                    continue;
                }
                if let Some(other) = placed.get(node.as_str()) {
                    if other != name {
                        problems.push(format!(
                            "hosts.{name}.nodes: duplicate node {node:?}, also on host {other:?} (one {node} per robot)"
                        ));
                    }
                    continue;
                }
                placed.insert(node, name);
            }
        }
        // The nodes of one robot: each must run exactly once across the manifest.
        for node in Node::ALL.map(Node::binary) {
            if !m.hosts.is_empty() && !placed.contains_key(node) {
                problems.push(format!("hosts: no host runs {node}"));
            }
        }
        problems
    }

    /// Problems of the manifest's own fields (robot, case, robot_config).
    fn common_problems(&self) -> Vec<String> {
        let m = &self.manifest;
        let mut problems = Vec::new();
        if let Err(e) = panto_protocol::keys::validate_robot_id(&m.robot) {
            problems.push(format!("robot: {e}"));
        }
        if panto_controller::Case::from_name(&m.case).is_none() {
            problems.push(format!(
                "case: unknown case {:?}; one of joint-pd, joint-dob, task-pd, task-dob",
                m.case
            ));
        }
        self.check_robot_config("robot_config", m.robot_config.as_deref(), &mut problems);
        problems
    }

    /// Problems of one host's table on its own (not where the other hosts put their nodes).
    fn host_problems(&self, name: &str, host: &Host) -> Vec<String> {
        let mut problems = Vec::new();
        let field = |f: &str| format!("hosts.{name}.{f}");
        if let Err(e) = panto_protocol::keys::validate_host_name(name) {
            problems.push(format!("hosts.{name}: {e}"));
        }
        let mut here: Vec<&str> = Vec::new();
        for node in &host.nodes {
            if !node_names().contains(&node.as_str()) {
                problems.push(format!(
                    "{}: unknown node {node:?}; one of {}",
                    field("nodes"),
                    node_names().join(", ")
                ));
                continue;
            }
            if here.contains(&node.as_str()) {
                problems.push(format!("{}: {node:?} listed twice", field("nodes")));
                continue;
            }
            here.push(node);
        }
        for (kind, endpoints) in [("connect", &host.connect), ("listen", &host.listen)] {
            for ep in endpoints {
                if let Err(reason) = panto_bus::check_endpoint(ep) {
                    problems.push(format!("{}: bad endpoint {ep:?}: {reason}", field(kind)));
                }
            }
        }
        let stack_nodes: Vec<&str> = here.iter().copied().filter(|n| *n != ROUTER).collect();
        match &host.zenoh {
            Some(pattern) => {
                for node in &stack_nodes {
                    let path = self.resolve(Path::new(&pattern.replace("{node}", node)));
                    self.check_zenoh(&field("zenoh"), &path, &mut problems);
                }
            }
            None if !stack_nodes.is_empty() && host.connect.is_empty() => problems.push(format!(
                "hosts.{name}: nodes need a zenoh config or connect endpoints"
            )),
            None => {}
        }
        match (&host.router_zenoh, here.contains(&ROUTER)) {
            (Some(path), true) => {
                self.check_zenoh(&field("router_zenoh"), &self.resolve(path), &mut problems)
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
            if !stack_nodes.contains(&node.as_str()) {
                problems.push(format!("{at}: {node:?} is not one of this host's nodes"));
            }
            if !(policy.backoff_s.is_finite()
                && (0.0..=Policy::MAX_BACKOFF_S).contains(&policy.backoff_s))
            {
                problems.push(format!(
                    "{at}.backoff_s: {} is not a wait of 0 to {} s",
                    policy.backoff_s,
                    Policy::MAX_BACKOFF_S
                ));
            }
        }
        self.check_robot_config(
            &field("robot_config"),
            host.robot_config.as_deref(),
            &mut problems,
        );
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
    fn host(&self, host: &str) -> Result<&Host, String> {
        self.manifest.hosts.get(host).ok_or_else(|| {
            let names: Vec<&str> = self.manifest.hosts.keys().map(String::as_str).collect();
            format!(
                "--host {host:?}: not in the manifest (hosts: {})",
                names.join(", ")
            )
        })
    }

    /// The processes `host` starts, zenohd first; an error when the host is not in the
    /// manifest or the manifest has problems.
    pub fn launches(&self, host: &str) -> Result<Vec<Launch>, String> {
        let h = self.host(host)?;
        let problems = self.problems();
        if !problems.is_empty() {
            return Err(problems.join("\n"));
        }
        Ok(self.launches_of(h))
    }

    /// The processes of one host's table, zenohd first.
    fn launches_of(&self, h: &Host) -> Vec<Launch> {
        let m = &self.manifest;
        let robot_config = h.robot_config.as_ref().or(m.robot_config.as_ref());
        let mut order: Vec<&String> = h.nodes.iter().filter(|n| *n == "zenohd").collect();
        order.extend(h.nodes.iter().filter(|n| *n != "zenohd"));
        let mut launches = Vec::new();
        for node in order {
            let mut args = Vec::new();
            if node == "zenohd" {
                if let Some(router) = &h.router_zenoh {
                    args.extend(["-c".into(), path_arg(&self.resolve(router))]);
                }
            } else {
                args.extend(["--robot".into(), m.robot.clone()]);
                args.extend(["--stepping".into(), m.stepping.name().into()]);
                if let Some(config) = robot_config {
                    args.extend(["--config".into(), path_arg(&self.resolve(config))]);
                }
                if let Some(pattern) = &h.zenoh {
                    let path = self.resolve(Path::new(&pattern.replace("{node}", node)));
                    args.extend(["--zenoh".into(), path_arg(&path)]);
                }
                for ep in &h.connect {
                    args.extend(["--connect".into(), ep.clone()]);
                }
                for ep in &h.listen {
                    args.extend(["--listen".into(), ep.clone()]);
                }
                match Node::from_binary(node) {
                    Some(Node::Plant) => args.extend(["--seed".into(), m.seed.to_string()]),
                    Some(Node::Controller) => args.extend(["--case".into(), m.case.clone()]),
                    _ => {}
                }
            }
            launches.push(Launch {
                node: node.clone(),
                args,
            });
        }
        launches
    }

    /// The hosts that run nodes an agent starts (zenohd is not one: it runs as its own
    /// service), in the manifest's order.
    pub fn agent_hosts(&self) -> Vec<String> {
        self.manifest
            .hosts
            .iter()
            .filter(|(_, h)| h.nodes.iter().any(|n| n != ROUTER))
            .map(|(name, _)| name.clone())
            .collect()
    }

    /// Every [`Loaded::agent_hosts`] host's part for its agent, once the manifest has no
    /// problem: each a manifest of that host alone, every file it names carried along under
    /// a fixed relative path, hashed. zenohd is left out (an agent reaches `launch` through
    /// the router, which runs as its own service).
    pub fn host_parts(&self) -> Result<Vec<AgentLaunch>, String> {
        let problems = self.problems();
        if !problems.is_empty() {
            return Err(problems.join("\n"));
        }
        self.agent_hosts()
            .iter()
            .map(|host| self.host_part(host))
            .collect()
    }

    /// One host's part (see [`Loaded::host_parts`], which checks the manifest first).
    fn host_part(&self, host: &str) -> Result<AgentLaunch, String> {
        let h = self.host(host)?;
        let m = &self.manifest;
        let read = |path: &Path| {
            std::fs::read_to_string(self.resolve(path))
                .map_err(|e| format!("{}: {e}", self.resolve(path).display()))
        };
        let mut files = Vec::new();
        let robot_config = match h.robot_config.as_ref().or(m.robot_config.as_ref()) {
            Some(path) => {
                files.push(BundleFile {
                    path: PART_ROBOT_CONFIG.into(),
                    text: read(path)?,
                });
                Some(PathBuf::from(PART_ROBOT_CONFIG))
            }
            None => None,
        };
        let nodes: Vec<String> = h.nodes.iter().filter(|n| *n != ROUTER).cloned().collect();
        if let Some(pattern) = &h.zenoh {
            for node in &nodes {
                files.push(BundleFile {
                    path: PART_ZENOH.replace("{node}", node),
                    text: read(Path::new(&pattern.replace("{node}", node)))?,
                });
            }
        }
        let part = Manifest {
            robot: m.robot.clone(),
            stepping: m.stepping,
            robot_config,
            case: m.case.clone(),
            seed: m.seed,
            hosts: BTreeMap::from([(
                host.to_string(),
                Host {
                    nodes,
                    zenoh: h.zenoh.as_ref().map(|_| PART_ZENOH.to_string()),
                    connect: h.connect.clone(),
                    listen: h.listen.clone(),
                    router_zenoh: None,
                    robot_config: None,
                    policy: h.policy.clone(),
                },
            )]),
        };
        let manifest = toml::to_string(&part).map_err(|e| format!("writing {host}'s part: {e}"))?;
        let hash = part_hash(&manifest, &files);
        Ok(AgentLaunch {
            header: Header::new(0, 0),
            host: host.to_string(),
            manifest,
            files,
            hash,
        })
    }

    /// The agent's side of [`Loaded::host_parts`]: checks that the part is for `host`, that
    /// its hash is its content's, that its files stay inside their folder and that the
    /// manifest it carries has no problem, then writes the files into the folder of this
    /// launch, `<state_dir>/<robot>-<hash, 12 digits>`, and returns the part with its paths
    /// there. Each error is one line naming the field.
    pub fn from_part(part: &AgentLaunch, host: &str, state_dir: &Path) -> Result<Loaded, String> {
        if part.host != host {
            return Err(format!(
                "host: the part is for host {:?}; this agent runs host {host:?}",
                part.host
            ));
        }
        let hash = part_hash(&part.manifest, &part.files);
        if hash != part.hash {
            return Err(format!(
                "hash: the part's content hashes to {hash}, not {}",
                part.hash
            ));
        }
        let manifest: Manifest = toml::from_str(&part.manifest)
            .map_err(|e| format!("manifest: {}", one_line(&e.to_string())))?;
        let names: Vec<&String> = manifest.hosts.keys().collect();
        if names != [host] {
            return Err(format!(
                "manifest: names the nodes of hosts {names:?}; an agent runs only its own host's ({host:?})"
            ));
        }
        for file in &part.files {
            let path = Path::new(&file.path);
            let inside = !file.path.is_empty()
                && path.components().all(|c| matches!(c, Component::Normal(_)));
            if !inside {
                return Err(format!(
                    "files: {:?} is not a relative path inside the launch's folder",
                    file.path
                ));
            }
        }
        // The robot id names the folder: a single key chunk, so a plain folder name.
        panto_protocol::keys::validate_robot_id(&manifest.robot)
            .map_err(|e| format!("robot: {e}"))?;
        let dir = state_dir.join(format!("{}-{}", manifest.robot, short(&hash)));
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        for file in &part.files {
            let path = dir.join(&file.path);
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent)
                    .map_err(|e| format!("{}: {e}", parent.display()))?;
            }
            std::fs::write(&path, &file.text).map_err(|e| format!("{}: {e}", path.display()))?;
        }
        let loaded = Loaded { manifest, dir };
        let mut problems = loaded.common_problems();
        if let Some(h) = loaded.manifest.hosts.get(host) {
            problems.extend(loaded.host_problems(host, h));
            if h.nodes.iter().any(|n| n == ROUTER) {
                problems.push(format!(
                    "hosts.{host}.nodes: zenohd is not started by an agent (it runs as its own service)"
                ));
            }
        }
        if !problems.is_empty() {
            return Err(problems.join("; "));
        }
        Ok(loaded)
    }

    /// The processes of a part that [`Loaded::from_part`] accepted, each with its policy.
    pub fn part_launches(&self, host: &str) -> Result<Vec<(Launch, Policy)>, String> {
        let h = self.host(host)?;
        Ok(self
            .launches_of(h)
            .into_iter()
            .map(|launch| {
                let policy = h.policy.get(&launch.node).copied().unwrap_or_default();
                (launch, policy)
            })
            .collect())
    }
}

/// Where a part's robot configuration travels.
const PART_ROBOT_CONFIG: &str = "robot.toml";
/// Where each node's Zenoh configuration travels.
const PART_ZENOH: &str = "zenoh/{node}.json5";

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

fn path_arg(path: &Path) -> String {
    path.display().to_string()
}

/// TOML and zenoh errors span lines (source excerpt, caret); one line is enough here.
fn one_line(message: &str) -> String {
    let lines: Vec<&str> = message
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('|') && !l.chars().all(|c| c == '^'))
        .collect();
    lines.join(": ").replace(": :", ":")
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
        let a = loaded.launches("a").unwrap();
        let nodes: Vec<&str> = a.iter().map(|l| l.node.as_str()).collect();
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
        assert!(loaded.launches("c").unwrap().is_empty());
        let err = loaded.launches("d").unwrap_err();
        assert!(
            err.contains("--host \"d\"") && err.contains("a, b, c"),
            "{err}"
        );
    }

    #[test]
    fn every_problem_is_one_line_naming_the_field() {
        let dir = scratch("bad");
        let bad = r#"
robot = "r0"

[hosts.a]
nodes = ["plant-sim", "controller", "planter", "controller"]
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
            has("hosts.a.nodes: unknown node \"planter\""),
            "{problems:#?}"
        );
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
        assert!(loaded.launches("a").is_err());
    }

    #[test]
    fn unknown_keys_and_bad_files_name_the_field() {
        let dir = scratch("keys");
        let err = Loaded::read(&write(
            &dir,
            "typo.toml",
            "robot = \"r0\"\n[hosts.a]\nnode = []\n",
        ))
        .unwrap_err();
        assert!(
            err.contains("unknown field `node`") && !err.contains('\n'),
            "{err}"
        );
        let err = Loaded::read(&dir.join("missing.toml")).unwrap_err();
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
    fn a_host_part_carries_its_files_and_the_agent_starts_what_up_would() {
        let loaded = with_files("part");
        assert_eq!(loaded.problems(), Vec::<String>::new());
        assert_eq!(loaded.agent_hosts(), ["a", "b"], "c runs no node");
        let part = part_of(&loaded, "a");
        assert_eq!(part.host, "a");
        assert_eq!(part.hash, part_hash(&part.manifest, &part.files));
        assert_eq!(part.hash.len(), 64);
        let paths: Vec<&str> = part.files.iter().map(|f| f.path.as_str()).collect();
        assert_eq!(
            paths,
            [
                "robot.toml",
                "zenoh/plant-sim.json5",
                "zenoh/controller.json5"
            ]
        );
        assert!(!part.manifest.contains("zenohd"), "{}", part.manifest);
        assert!(!part.manifest.contains("hosts.b"), "{}", part.manifest);

        let state = scratch("part-agent");
        let received = Loaded::from_part(&part, "a", &state).unwrap();
        let there = state.join(format!("r0-{}", &part.hash[..12]));
        assert_eq!(received.dir, there);
        let launches = received.part_launches("a").unwrap();
        let here: Vec<Launch> = loaded
            .launches("a")
            .unwrap()
            .into_iter()
            .filter(|l| l.node != ROUTER)
            .collect();
        assert_eq!(launches.len(), here.len());
        for ((got, policy), want) in launches.iter().zip(&here) {
            assert_eq!(got.node, want.node);
            // The same flags, the files now in the launch's folder.
            let dir = loaded.dir.display().to_string();
            let moved = |args: &[String]| -> Vec<String> {
                args.iter()
                    .map(|a| {
                        a.replace(&dir, "<dir>")
                            .replace("zenoh/client.json5", &format!("zenoh/{}.json5", want.node))
                    })
                    .collect()
            };
            let got_args: Vec<String> = got
                .args
                .iter()
                .map(|a| a.replace(&there.display().to_string(), "<dir>"))
                .collect();
            assert_eq!(got_args, moved(&want.args), "{}", want.node);
            let restart = if got.node == "controller" {
                Restart::OnFailure
            } else {
                Restart::Never
            };
            assert_eq!(policy.restart, restart, "{}", got.node);
        }
        assert_eq!(launches[1].1.limit, 2);
        let written = std::fs::read_to_string(there.join("robot.toml")).unwrap();
        assert_eq!(written, part.files[0].text);
        // The same content gives the same hash: what runs is pinned by it.
        assert_eq!(part_of(&loaded, "a").hash, part.hash);
        assert_ne!(part_of(&loaded, "b").hash, part.hash);
    }

    #[test]
    fn an_agent_refuses_another_hosts_part_a_wrong_hash_and_paths_outside_its_folder() {
        let loaded = with_files("refuse");
        let part = part_of(&loaded, "a");
        let there = scratch("refuse-agent");
        let err = Loaded::from_part(&part, "b", &there).unwrap_err();
        assert!(err.starts_with("host: the part is for host \"a\""), "{err}");

        let mut tampered = part.clone();
        tampered.files[0].text.push_str("\n# edited on the way\n");
        let err = Loaded::from_part(&tampered, "a", &there).unwrap_err();
        assert!(err.starts_with("hash: "), "{err}");

        let rehash = |mut p: AgentLaunch| {
            p.hash = part_hash(&p.manifest, &p.files);
            p
        };
        let mut escape = part.clone();
        escape.files.push(BundleFile {
            path: "../../etc/cron.d/x".into(),
            text: String::new(),
        });
        let err = Loaded::from_part(&rehash(escape), "a", &there).unwrap_err();
        assert!(err.starts_with("files: "), "{err}");

        let mut two_hosts = part.clone();
        two_hosts
            .manifest
            .push_str("\n[hosts.b]\nnodes = [\"observer\"]\nconnect = [\"tcp/10.0.0.1:7447\"]\n");
        let err = Loaded::from_part(&rehash(two_hosts), "a", &there).unwrap_err();
        assert!(err.contains("an agent runs only its own host's"), "{err}");

        let mut router = part.clone();
        router.manifest = router
            .manifest
            .replace("nodes = [", "nodes = [\"zenohd\", ");
        let err = Loaded::from_part(&rehash(router), "a", &there).unwrap_err();
        assert!(err.contains("zenohd is not started by an agent"), "{err}");
        assert!(!err.contains('\n'), "{err}");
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
        let err = Loaded::read(&write(
            &dir,
            "q.toml",
            &(GOOD.to_string() + "\n[hosts.a.policy.controller]\nrestart = \"always\"\n"),
        ))
        .unwrap_err();
        assert!(err.contains("restart") && !err.contains('\n'), "{err}");
    }
}
