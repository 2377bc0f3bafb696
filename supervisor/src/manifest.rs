//! Launch manifests: which host runs which nodes of one robot, with which Zenoh and robot
//! configuration (deploy/*.toml).
//!
//! Relative paths in a manifest are relative to the manifest's folder, and `up --manifest`
//! starts every node in that folder, so relative paths inside the Zenoh configurations (TLS
//! certificates) resolve there too. In a `zenoh` path, `{node}` is replaced by the node's name,
//! so that each node can have its own certificate.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use panto_protocol::{Node, Stepping};
use serde::Deserialize;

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

#[derive(Debug, Clone, Deserialize)]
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

#[derive(Debug, Clone, Deserialize)]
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
        if m.hosts.is_empty() {
            problems.push("hosts: no [hosts.<name>] table".into());
        }
        self.check_robot_config("robot_config", m.robot_config.as_deref(), &mut problems);
        let mut placed: BTreeMap<&str, &str> = BTreeMap::new();
        for (name, host) in &m.hosts {
            let field = |f: &str| format!("hosts.{name}.{f}");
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
                if node == "zenohd" {
                    continue;
                }
                if let Some(other) = placed.insert(node, name) {
                    problems.push(format!(
                        "{}: duplicate node {node:?}, also on host {other:?} (one {node} per robot)",
                        field("nodes")
                    ));
                }
            }
            for (kind, endpoints) in [("connect", &host.connect), ("listen", &host.listen)] {
                for ep in endpoints {
                    if let Err(reason) = panto_bus::check_endpoint(ep) {
                        problems.push(format!("{}: bad endpoint {ep:?}: {reason}", field(kind)));
                    }
                }
            }
            let stack_nodes: Vec<&str> = here.iter().copied().filter(|n| *n != "zenohd").collect();
            match &host.zenoh {
                Some(pattern) => {
                    for node in &stack_nodes {
                        let path = self.resolve(Path::new(&pattern.replace("{node}", node)));
                        self.check_zenoh(&field("zenoh"), &path, &mut problems);
                    }
                }
                None if !stack_nodes.is_empty() && host.connect.is_empty() => problems.push(
                    format!("hosts.{name}: nodes need a zenoh config or connect endpoints"),
                ),
                None => {}
            }
            match (&host.router_zenoh, here.contains(&"zenohd")) {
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
            self.check_robot_config(
                &field("robot_config"),
                host.robot_config.as_deref(),
                &mut problems,
            );
        }
        // The nodes of one robot: each must run exactly once across the manifest.
        for node in Node::ALL.map(Node::binary) {
            if !m.hosts.is_empty() && !placed.contains_key(node) {
                problems.push(format!("hosts: no host runs {node}"));
            }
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

    /// The processes `host` starts, zenohd first; an error when the host is not in the
    /// manifest or the manifest has problems.
    pub fn launches(&self, host: &str) -> Result<Vec<Launch>, String> {
        let m = &self.manifest;
        let Some(h) = m.hosts.get(host) else {
            let names: Vec<&str> = m.hosts.keys().map(String::as_str).collect();
            return Err(format!(
                "--host {host:?}: not in the manifest (hosts: {})",
                names.join(", ")
            ));
        };
        let problems = self.problems();
        if !problems.is_empty() {
            return Err(problems.join("\n"));
        }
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
        Ok(launches)
    }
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
}
