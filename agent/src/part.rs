//! The part of a manifest a host agent runs, as a launch carries it, and the checks it passes
//! before anything is written or started: the trust boundary of `pantograph agent`.
//!
//! A part says what a launch is about: the robot, the stepping, the controller's case, the
//! plant's seed, this host's nodes with their restart policies, and the robot configuration
//! (one file, `robot.toml`). It never says whom a node talks to or what it loads: endpoints,
//! Zenoh configurations and any path but `robot.toml` are refused, naming the field, and the
//! agent runs its nodes with its own host's session ([`NodeSession`]). [`Part::check`] does
//! every check without I/O; [`Checked::unpack`] then writes the one file into a fresh folder of
//! that launch (created 0700, never through a symlink), and [`Unpacked::processes`] gives the
//! processes, with the same arguments `up --manifest --host` gives (`node_command`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use panto_controller::Case;
use panto_protocol::{AgentLaunch, BundleFile, Stepping};
use panto_runtime::args::NodeCommand;
use serde::{Deserialize, Serialize};

use crate::policy::Policy;
use crate::{node_command, one_line, part_hash, short, Process, Program};

/// The one file a launch carries, and the name its `robot_config` must give.
pub const ROBOT_CONFIG: &str = "robot.toml";

/// The part's manifest (TOML): what a launch is about, and nothing else.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Part {
    pub robot: String,
    pub stepping: Stepping,
    /// [`ROBOT_CONFIG`] when the launch carries a robot configuration; the embedded one
    /// otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_config: Option<String>,
    pub case: Case,
    pub seed: u64,
    /// Exactly one host: the agent's.
    pub hosts: BTreeMap<String, PartHost>,
}

/// One host's nodes and their restart policies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartHost {
    pub nodes: Vec<Program>,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub policy: BTreeMap<Program, Policy>,
}

/// Why a part is refused: the field and what is wrong, one line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct PartError {
    pub field: String,
    pub reason: String,
}

fn refuse(field: impl Into<String>, reason: impl Into<String>) -> PartError {
    PartError {
        field: field.into(),
        reason: reason.into(),
    }
}

/// Fields a manifest has and a launch must never carry, with why.
const NEVER_CARRIED: [(&str, &str); 5] = [
    ("connect", "a launch never says whom a node connects to: the agent gives its nodes its own host's router endpoint"),
    ("listen", "a launch never makes a node listen: the agent's nodes are clients of the router"),
    ("zenoh", "a launch never carries a Zenoh configuration: the agent's host decides its nodes' sessions (it could name certificates, endpoints or plugins to load)"),
    ("router_zenoh", "a launch never starts a router: zenohd runs as its own service"),
    ("robot_config", "a launch carries one robot configuration, named at the top of the part"),
];

/// The part's manifest text as a [`Part`], refusing every field a launch does not carry,
/// naming it.
fn parse(text: &str) -> Result<Part, PartError> {
    let table: toml::Table =
        toml::from_str(text).map_err(|e| refuse("manifest", one_line(&e.to_string())))?;
    let top = ["robot", "stepping", "robot_config", "case", "seed", "hosts"];
    for key in table.keys() {
        if !top.contains(&key.as_str()) {
            return Err(refuse(key.clone(), "not a field of a launch"));
        }
    }
    if let Some(toml::Value::Table(hosts)) = table.get("hosts") {
        for (name, host) in hosts {
            let toml::Value::Table(host) = host else {
                continue;
            };
            for key in host.keys() {
                if key == "nodes" || key == "policy" {
                    continue;
                }
                let reason = NEVER_CARRIED
                    .iter()
                    .find(|(field, _)| field == key)
                    .map_or("not a field of a launch", |(_, why)| why);
                return Err(refuse(format!("hosts.{name}.{key}"), reason));
            }
        }
    }
    toml::from_str(text).map_err(|e| match crate::toml_field::locate(text, &e) {
        (Some(field), reason) => refuse(field, reason),
        (None, reason) => refuse("manifest", reason),
    })
}

impl Part {
    /// Checks a launch for `host` completely, without I/O: the host, the hash of its content,
    /// the part's fields, its nodes and policies, and the robot configuration it carries.
    pub fn check(launch: &AgentLaunch, host: &str) -> Result<Checked, PartError> {
        if launch.host != host {
            return Err(refuse(
                "host",
                format!(
                    "the part is for host {:?}; this agent runs host {host:?}",
                    launch.host
                ),
            ));
        }
        let hash = part_hash(&launch.manifest, &launch.files);
        if hash != launch.hash {
            return Err(refuse(
                "hash",
                format!("the part's content hashes to {hash}, not {}", launch.hash),
            ));
        }
        let part = parse(&launch.manifest)?;
        panto_protocol::keys::validate_robot_id(&part.robot)
            .map_err(|e| refuse("robot", e.to_string()))?;
        let names: Vec<&String> = part.hosts.keys().collect();
        if names != [host] {
            return Err(refuse(
                "hosts",
                format!("names the nodes of hosts {names:?}; an agent runs only its own host's ({host:?})"),
            ));
        }
        let here = &part.hosts[host];
        check_nodes(host, here)?;
        let config = check_files(&part, &launch.files)?;
        Ok(Checked {
            part,
            host: host.to_string(),
            hash,
            config,
        })
    }
}

/// The nodes: known programs, each once, never the router; each policy for one of them,
/// within [`Policy`]'s bounds.
fn check_nodes(host: &str, here: &PartHost) -> Result<(), PartError> {
    let field = format!("hosts.{host}.nodes");
    if here.nodes.is_empty() {
        return Err(refuse(field, "no node to run"));
    }
    let mut seen: Vec<Program> = Vec::new();
    for &program in &here.nodes {
        if program == Program::Router {
            return Err(refuse(
                field,
                "zenohd is not started by an agent (it runs as its own service)",
            ));
        }
        if seen.contains(&program) {
            return Err(refuse(field, format!("\"{program}\" listed twice")));
        }
        seen.push(program);
    }
    for (node, policy) in &here.policy {
        let at = format!("hosts.{host}.policy.{node}");
        if !seen.contains(node) {
            return Err(refuse(
                at,
                format!("\"{node}\" is not one of this host's nodes"),
            ));
        }
        policy
            .check()
            .map_err(|(f, reason)| refuse(format!("{at}.{f}"), reason))?;
    }
    Ok(())
}

/// The files: the robot configuration alone, under its one name, and it loads.
fn check_files(part: &Part, files: &[BundleFile]) -> Result<Option<String>, PartError> {
    match part.robot_config.as_deref() {
        None | Some(ROBOT_CONFIG) => {}
        Some(other) => {
            return Err(refuse(
                "robot_config",
                format!("{other:?}: a launch names its robot configuration {ROBOT_CONFIG:?}, the one file it carries"),
            ))
        }
    }
    for file in files {
        if file.path != ROBOT_CONFIG || part.robot_config.is_none() {
            return Err(refuse(
                "files",
                format!(
                    "{:?}: a launch carries its robot configuration ({ROBOT_CONFIG}) and nothing else",
                    file.path
                ),
            ));
        }
    }
    if files.len() > 1 {
        return Err(refuse("files", format!("{ROBOT_CONFIG} twice")));
    }
    let Some(_) = part.robot_config else {
        return Ok(None);
    };
    let Some(file) = files.first() else {
        return Err(refuse(
            "robot_config",
            format!("names {ROBOT_CONFIG}, which the launch does not carry"),
        ));
    };
    panto_model::Config::from_toml_str(&file.text, ROBOT_CONFIG)
        .map_err(|e| refuse("robot_config", one_line(&e.to_string())))?;
    Ok(Some(file.text.clone()))
}

/// A part that passed every check; nothing is written yet.
#[derive(Debug, Clone)]
pub struct Checked {
    pub part: Part,
    pub host: String,
    pub hash: String,
    /// The robot configuration's text, when the launch carries one.
    config: Option<String>,
}

/// How the agent's nodes reach the bus: decided on the agent's host (its flags), never by a
/// launch.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NodeSession {
    /// The router's endpoints (tcp/, tls/ or quic/).
    pub connect: Vec<String>,
    /// The host's certificates folder (`pantograph certs`): each node presents its own
    /// identity of it, `<robot>-<node>`.
    pub tls: Option<PathBuf>,
    /// A Zenoh configuration of the host's for every node (its endpoints and TLS are the
    /// flags above).
    pub zenoh: Option<PathBuf>,
}

impl NodeSession {
    /// The session flags of a node: a client of the router.
    pub fn command(&self) -> NodeCommand {
        NodeCommand {
            zenoh: self.zenoh.clone(),
            connect: self.connect.clone(),
            mode: Some("client".into()),
            tls: self.tls.clone(),
            ..NodeCommand::default()
        }
    }
}

impl Checked {
    /// The folder of this launch under `state_dir`: `<robot>-<hash, 12 digits>`.
    pub fn dir(&self, state_dir: &Path) -> PathBuf {
        state_dir.join(format!("{}-{}", self.part.robot, short(&self.hash)))
    }

    /// Writes the robot configuration into the launch's folder under `state_dir` (created
    /// 0700; a symlink in its place is refused), file mode 0600.
    pub fn unpack(self, state_dir: &Path) -> std::io::Result<Unpacked> {
        let dir = self.dir(state_dir);
        crate::state::private_dir(&dir)?;
        let config = match &self.config {
            Some(text) => {
                let path = dir.join(ROBOT_CONFIG);
                crate::state::write_private(&path, text.as_bytes())?;
                Some(path)
            }
            None => None,
        };
        Ok(Unpacked {
            checked: self,
            dir,
            config,
        })
    }
}

/// A part written into its folder, ready to start.
#[derive(Debug, Clone)]
pub struct Unpacked {
    pub checked: Checked,
    pub dir: PathBuf,
    config: Option<PathBuf>,
}

impl Unpacked {
    /// The processes of the part, each with its policy, as `up --manifest --host` would start
    /// them but with the host's own session.
    pub fn processes(&self, session: &NodeSession) -> Vec<(Process, Policy)> {
        let part = &self.checked.part;
        let here = &part.hosts[&self.checked.host];
        here.nodes
            .iter()
            .filter_map(|&program| {
                let node = program.node()?;
                let process = Process {
                    program,
                    args: node_command(
                        node,
                        &part.robot,
                        part.stepping,
                        self.config.as_deref(),
                        session.command(),
                        part.seed,
                        part.case,
                    ),
                };
                let policy = here.policy.get(&program).copied().unwrap_or_default();
                Some((process, policy))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::Header;

    const PART: &str = r#"robot = "r0"
stepping = "lockstep"
robot_config = "robot.toml"
case = "task-dob"
seed = 1

[hosts.a]
nodes = ["plant-sim", "controller"]

[hosts.a.policy.controller]
restart = "on-failure"
limit = 2
backoff_s = 0.5
"#;

    fn robot_toml() -> String {
        toml::to_string(&panto_model::Config::default_config().unwrap()).unwrap()
    }

    fn launch(manifest: &str, files: Vec<BundleFile>) -> AgentLaunch {
        AgentLaunch {
            header: Header::new(0, 0),
            host: "a".into(),
            hash: part_hash(manifest, &files),
            manifest: manifest.into(),
            files,
        }
    }

    fn good() -> AgentLaunch {
        launch(
            PART,
            vec![BundleFile {
                path: ROBOT_CONFIG.into(),
                text: robot_toml(),
            }],
        )
    }

    /// The launch with `edit` applied to its manifest text, hashed again (a sender may hash
    /// anything it likes: the hash checks integrity, not intent).
    fn edited(edit: impl Fn(&str) -> String) -> AgentLaunch {
        let g = good();
        launch(&edit(PART), g.files)
    }

    fn refused(l: &AgentLaunch) -> PartError {
        Part::check(l, "a").unwrap_err()
    }

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("panto-part-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_good_part_runs_its_nodes_with_the_hosts_session() {
        let checked = Part::check(&good(), "a").unwrap();
        let state = scratch("good");
        let unpacked = checked.unpack(&state).unwrap();
        assert!(unpacked.dir.starts_with(&state));
        let session = NodeSession {
            connect: vec!["quic/10.0.0.1:7447".into()],
            tls: Some("/etc/pantograph/certs".into()),
            zenoh: None,
        };
        let launches = unpacked.processes(&session);
        let names: Vec<&str> = launches.iter().map(|(p, _)| p.program.name()).collect();
        assert_eq!(names, ["plant-sim", "controller"]);
        let plant = launches[0].0.args.join(" ");
        assert!(
            plant.contains("--robot r0 --stepping lockstep --config "),
            "{plant}"
        );
        assert!(
            plant
                .contains("--connect quic/10.0.0.1:7447 --mode client --tls /etc/pantograph/certs"),
            "{plant}"
        );
        assert!(plant.ends_with("--seed 1"), "{plant}");
        assert!(launches[1].0.args.join(" ").ends_with("--case task-dob"));
        assert_eq!(launches[1].1.limit, 2);
        let written = unpacked.dir.join(ROBOT_CONFIG);
        assert_eq!(std::fs::read_to_string(&written).unwrap(), robot_toml());
        use std::os::unix::fs::PermissionsExt;
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&unpacked.dir), 0o700);
        assert_eq!(mode(&written), 0o600);
    }

    /// A part refused names its field and writes nothing.
    fn assert_refused_naming(l: &AgentLaunch, field: &str) {
        let state = scratch(&field.replace('.', "-"));
        let e = Part::check(l, "a").unwrap_err();
        assert_eq!(e.field, field, "{e}");
        assert!(!e.to_string().contains('\n'), "{e}");
        // Programs by their names, never as Rust writes the type.
        assert!(!e.reason.contains("Node("), "{e}");
        assert_eq!(std::fs::read_dir(&state).unwrap().count(), 0);
    }

    #[test]
    fn a_part_never_chooses_whom_a_node_talks_to() {
        for (line, field) in [
            ("connect = [\"tcp/203.0.113.9:7447\"]", "hosts.a.connect"),
            ("listen = [\"tcp/0.0.0.0:7447\"]", "hosts.a.listen"),
            (
                "connect = [\"unixsock-stream//etc/passwd\"]",
                "hosts.a.connect",
            ),
            (
                "listen = [\"unixsock-stream//tmp/victim\"]",
                "hosts.a.listen",
            ),
            ("zenoh = \"zenoh/{node}.json5\"", "hosts.a.zenoh"),
            ("router_zenoh = \"r.json5\"", "hosts.a.router_zenoh"),
            ("robot_config = \"/etc/shadow\"", "hosts.a.robot_config"),
        ] {
            let l = edited(|p| p.replace("[hosts.a]\n", &format!("[hosts.a]\n{line}\n")));
            assert_refused_naming(&l, field);
        }
        let l = edited(|p| {
            format!("zenoh = {{ plugins = {{ x = {{ __path__ = \"/tmp/x.so\" }} }} }}\n{p}")
        });
        assert_refused_naming(&l, "zenoh");
    }

    #[test]
    fn a_part_carries_its_robot_configuration_and_nothing_else() {
        for path in [
            "/etc/passwd",
            "../robot.toml",
            "zenoh/plant-sim.json5",
            "a/../../x",
        ] {
            let l = edited(|p| p.replace("\"robot.toml\"", &format!("{path:?}")));
            assert_refused_naming(&l, "robot_config");
        }
        let mut g = good();
        g.files.push(BundleFile {
            path: "zenoh/plant-sim.json5".into(),
            text: "{ plugins: { x: { __path__: \"/tmp/x.so\" } } }".into(),
        });
        let l = launch(&g.manifest, g.files);
        assert_refused_naming(&l, "files");
        let l = launch(
            PART,
            vec![BundleFile {
                path: "../../etc/cron.d/x".into(),
                text: String::new(),
            }],
        );
        assert_refused_naming(&l, "files");
        let l = launch(PART, vec![]);
        assert_refused_naming(&l, "robot_config");
        let l = launch(
            PART,
            vec![BundleFile {
                path: ROBOT_CONFIG.into(),
                text: "[robot]\nnot = \"a config\"\n".into(),
            }],
        );
        assert_refused_naming(&l, "robot_config");
    }

    #[test]
    fn a_part_is_for_this_host_unaltered_with_sane_nodes_and_policies() {
        let mut other = good();
        other.host = "b".into();
        assert_eq!(refused(&other).field, "host");
        let mut tampered = good();
        tampered.files[0].text.push_str("\n# edited on the way\n");
        assert_eq!(refused(&tampered).field, "hash");
        for (from, to, field) in [
            (
                "restart = \"on-failure\"",
                "restart = \"on-failure\"\nbackoff_s = 0.0",
                "manifest",
            ),
            (
                "backoff_s = 0.5",
                "backoff_s = 0.0",
                "hosts.a.policy.controller.backoff_s",
            ),
            (
                "backoff_s = 0.5",
                "backoff_s = 0.1",
                "hosts.a.policy.controller.backoff_s",
            ),
            (
                "limit = 2",
                "limit = 1000000",
                "hosts.a.policy.controller.limit",
            ),
            (
                "[\"plant-sim\", \"controller\"]",
                "[\"zenohd\"]",
                "hosts.a.nodes",
            ),
            (
                "[\"plant-sim\", \"controller\"]",
                "[\"sh\"]",
                "hosts.a.nodes",
            ),
            (
                "[\"plant-sim\", \"controller\"]",
                "[\"controller\", \"controller\"]",
                "hosts.a.nodes",
            ),
            (
                "[\"plant-sim\", \"controller\"]",
                "[\"plant-sim\"]",
                "hosts.a.policy.controller",
            ),
            ("robot = \"r0\"", "robot = \"../x\"", "robot"),
            ("case = \"task-dob\"", "case = \"rm -rf\"", "case"),
            ("seed = 1", "seed = 1\nexec = \"/bin/sh\"", "exec"),
            (
                "[hosts.a]",
                "[hosts.b]\nnodes = [\"observer\"]\n[hosts.a]",
                "hosts",
            ),
        ] {
            let l = edited(|p| p.replace(from, to));
            assert_refused_naming(&l, field);
        }
    }

    #[test]
    fn a_symlink_in_place_of_the_launch_folder_is_refused() {
        let checked = Part::check(&good(), "a").unwrap();
        let state = scratch("symlink");
        let target = scratch("symlink-target");
        std::os::unix::fs::symlink(&target, checked.dir(&state)).unwrap();
        let e = checked.unpack(&state).unwrap_err();
        assert!(e.to_string().contains("symlink"), "{e}");
        assert_eq!(std::fs::read_dir(&target).unwrap().count(), 0);
    }
}
