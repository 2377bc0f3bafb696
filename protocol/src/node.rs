//! The names the stack is built from: its three nodes and its two stepping modes. Every key,
//! flag, manifest field and stats reply names them through these types, never a string.

use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// One node of a robot.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Node {
    Plant,
    Observer,
    Controller,
}

impl Node {
    /// In start order: the plant first (it owns time), the controller last.
    pub const ALL: [Node; 3] = [Node::Plant, Node::Observer, Node::Controller];

    /// The name in keys (`panto/<robot>/<name>/...`), logs and stats.
    pub fn name(self) -> &'static str {
        match self {
            Node::Plant => "plant",
            Node::Observer => "observer",
            Node::Controller => "controller",
        }
    }

    /// The program that runs it.
    pub fn binary(self) -> &'static str {
        match self {
            Node::Plant => "plant-sim",
            Node::Observer => "observer",
            Node::Controller => "controller",
        }
    }

    /// The node a program runs (`plant-sim` or `plant`, ...).
    pub fn from_binary(program: &str) -> Option<Node> {
        Node::ALL
            .into_iter()
            .find(|n| n.binary() == program || n.name() == program)
    }
}

impl fmt::Display for Node {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Node {
    type Err = String;

    fn from_str(s: &str) -> Result<Node, String> {
        Node::ALL
            .into_iter()
            .find(|n| n.name() == s)
            .ok_or_else(|| format!("{s:?} is not a node: one of plant, observer, controller"))
    }
}

/// How the nodes step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Stepping {
    /// The plant owns simulated time: Sensors(k) → Command(k) → step. Deterministic.
    Lockstep,
    /// Wall-clock deadlines, zero-order hold of the latest command.
    Realtime,
}

impl Stepping {
    pub const ALL: [Stepping; 2] = [Stepping::Lockstep, Stepping::Realtime];

    pub fn name(self) -> &'static str {
        match self {
            Stepping::Lockstep => "lockstep",
            Stepping::Realtime => "realtime",
        }
    }
}

impl fmt::Display for Stepping {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Stepping {
    type Err = String;

    fn from_str(s: &str) -> Result<Stepping, String> {
        Stepping::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("{s:?} is not lockstep or realtime"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_ones_are_refused() {
        for n in Node::ALL {
            assert_eq!(n.name().parse::<Node>(), Ok(n));
            assert_eq!(Node::from_binary(n.binary()), Some(n));
        }
        for m in Stepping::ALL {
            assert_eq!(m.to_string().parse::<Stepping>(), Ok(m));
        }
        assert!("plants".parse::<Node>().unwrap_err().contains("plants"));
        assert!("lock-step"
            .parse::<Stepping>()
            .unwrap_err()
            .contains("lockstep or realtime"));
        assert_eq!(Node::from_binary("zenohd"), None);
    }
}
