//! Key expressions of the stack, as functions of the robot id: call sites never type a key.

use crate::Node;

/// Why a robot id cannot be used in a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("robot id {0:?} must be 1-64 characters of [A-Za-z0-9_-]")]
pub struct RobotIdError(pub String);

/// Why a host name cannot be used in a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("host name {0:?} must be 1-64 characters of [A-Za-z0-9_-]")]
pub struct HostNameError(pub String);

/// A single, wildcard-free key chunk of at most 64 characters.
fn is_chunk(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// Checks that `robot` is a single, wildcard-free key chunk (never a verbatim `@` chunk, so no
/// robot can share the agents' keys).
pub fn validate_robot_id(robot: &str) -> Result<(), RobotIdError> {
    if is_chunk(robot) {
        Ok(())
    } else {
        Err(RobotIdError(robot.to_string()))
    }
}

/// Checks that `host` (a manifest's host, an agent's `--host`) is a single key chunk.
pub fn validate_host_name(host: &str) -> Result<(), HostNameError> {
    if is_chunk(host) {
        Ok(())
    } else {
        Err(HostNameError(host.to_string()))
    }
}

/// The chunk under `panto/` that the host agents own. It starts with `@`, which makes it
/// verbatim in Zenoh's key expressions: neither `*` nor `**` matches it, so `get panto/**` (or
/// any wildcard that does not spell `@agent`) never reaches an agent, and an access-control
/// rule on `panto/**` never covers one. No robot id can be a verbatim chunk.
const AGENT_ROOT_CHUNK: &str = "@agent";

/// What a host agent answers, each under `panto/@agent/<host>/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentService {
    /// Start the host's part of a manifest (`AgentLaunch` → `AgentReply`).
    Launch,
    /// Stop some or all of its nodes (`AgentStop` → `AgentReply`).
    Stop,
    /// What runs (no payload → `AgentReply`).
    Status,
    /// A node's last log lines (`LogsRequest` → `LogsReply`).
    Logs,
}

impl AgentService {
    pub const ALL: [AgentService; 4] = [
        AgentService::Launch,
        AgentService::Stop,
        AgentService::Status,
        AgentService::Logs,
    ];

    pub fn name(self) -> &'static str {
        match self {
            AgentService::Launch => "launch",
            AgentService::Stop => "stop",
            AgentService::Status => "status",
            AgentService::Logs => "logs",
        }
    }
}

/// One service of the agent of `host`: `panto/@agent/<host>/<service>`.
pub fn agent(host: &str, service: AgentService) -> String {
    format!("panto/{AGENT_ROOT_CHUNK}/{host}/{}", service.name())
}

/// Everything the agent of `host` serves: `panto/@agent/<host>/*`.
pub fn agent_all(host: &str) -> String {
    format!("panto/{AGENT_ROOT_CHUNK}/{host}/*")
}

/// Liveliness token of the agent of `host`: `panto/@agent/<host>/alive`.
pub fn agent_alive(host: &str) -> String {
    format!("panto/{AGENT_ROOT_CHUNK}/{host}/alive")
}

/// Root of everything one robot publishes: `panto/<robot>`.
pub fn robot_root(robot: &str) -> String {
    format!("panto/{robot}")
}

/// Everything of one robot, for recording: `panto/<robot>/**`.
pub fn all(robot: &str) -> String {
    format!("panto/{robot}/**")
}

pub fn sensors(robot: &str) -> String {
    format!("panto/{robot}/plant/sensors")
}

pub fn truth(robot: &str) -> String {
    format!("panto/{robot}/plant/truth")
}

pub fn command(robot: &str) -> String {
    format!("panto/{robot}/controller/command")
}

pub fn estimate(robot: &str) -> String {
    format!("panto/{robot}/observer/estimate")
}

/// The controller's state changes, each stamped with the first step it applies to.
pub fn controller_event(robot: &str) -> String {
    format!("panto/{robot}/controller/event")
}

/// Queryable: circle, hold, path or stop.
pub fn trajectory(robot: &str) -> String {
    format!("panto/{robot}/controller/trajectory")
}

/// Queryable: a timed path uploaded in parts, checked before a trajectory request starts it.
pub fn path(robot: &str) -> String {
    format!("panto/{robot}/controller/path")
}

/// Queryable: measurement mode, DOB on/off, gains.
pub fn config(robot: &str) -> String {
    format!("panto/{robot}/controller/config")
}

/// Queryable: the controller's motion state.
pub fn status(robot: &str) -> String {
    format!("panto/{robot}/controller/status")
}

/// Queryable of one node's stats.
pub fn stats(robot: &str, node: Node) -> String {
    format!("panto/{robot}/{node}/stats")
}

/// Queryable that resets one node to step 0.
pub fn reset(robot: &str, node: Node) -> String {
    format!("panto/{robot}/{node}/reset")
}

/// A channel of the live view (`pantograph view`) that no node publishes, e.g. `error`:
/// `panto/<robot>/view/<channel>`. Only the viewer's WebSocket carries it, under this name.
pub fn view(robot: &str, channel: &str) -> String {
    format!("panto/{robot}/view/{channel}")
}

/// Liveliness token of one node.
pub fn alive(robot: &str, node: Node) -> String {
    format!("panto/{robot}/alive/{node}")
}

/// Liveliness token of one controller process (`<zid>` is its Zenoh id): two alive at once
/// means two controllers for one plant.
pub fn controller_instance(robot: &str, zid: &str) -> String {
    format!("panto/{robot}/alive/controller/{zid}")
}

/// Every controller process of one robot.
pub fn controller_instances(robot: &str) -> String {
    format!("panto/{robot}/alive/controller/*")
}

/// Every liveliness token of one robot.
pub fn alive_all(robot: &str) -> String {
    format!("panto/{robot}/alive/*")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_of_robot_r0() {
        assert_eq!(sensors("r0"), "panto/r0/plant/sensors");
        assert_eq!(command("r0"), "panto/r0/controller/command");
        assert_eq!(estimate("r0"), "panto/r0/observer/estimate");
        assert_eq!(truth("r0"), "panto/r0/plant/truth");
        assert_eq!(all("r0"), "panto/r0/**");
        assert_eq!(trajectory("r0"), "panto/r0/controller/trajectory");
        assert_eq!(config("r0"), "panto/r0/controller/config");
        assert_eq!(stats("r0", Node::Plant), "panto/r0/plant/stats");
        assert_eq!(alive("r0", Node::Observer), "panto/r0/alive/observer");
        assert_eq!(alive_all("r0"), "panto/r0/alive/*");
        assert_eq!(agent("a", AgentService::Launch), "panto/@agent/a/launch");
        assert_eq!(agent("a", AgentService::Logs), "panto/@agent/a/logs");
        assert_eq!(agent_alive("robot-pc"), "panto/@agent/robot-pc/alive");
    }

    #[test]
    fn robot_ids_are_single_chunks() {
        assert!(validate_robot_id("r0").is_ok());
        for bad in ["", "a/b", "*", "r$", "r 0", "@agent", "@r0"] {
            assert!(validate_robot_id(bad).is_err(), "{bad}");
        }
        assert!(validate_host_name("robot-pc").is_ok());
        assert!(validate_host_name("agent").is_ok());
        for bad in ["", "a/b", "**", "pc 1"] {
            assert!(validate_host_name(bad).is_err(), "{bad}");
        }
    }
}
