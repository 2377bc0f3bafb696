//! The router's access control, generated from the manifests' identities
//! ([`crate::identities`]): an allow-list, deny by default, in which each identity may do
//! exactly what its role needs, on its own robot's keys.
//!
//! Zenoh applies a rule to a message when the rule's key expression *includes* the message's:
//! a rule on a literal key never covers a wildcard. So nothing here allows a broad
//! `panto/**`: a `get` on `panto/**` (or `**`, or a `*` in place of a chunk) from any
//! certificate passes no rule and is dropped at the router, while the same identity's queries
//! of the keys it needs pass. The only wildcard rules are the ones a role needs as such: a
//! recorder's subscription to `panto/<robot>/**`, a dashboard's query of `panto/<robot>/*/stats`,
//! the liveliness of `panto/<robot>/alive/**`.
//!
//! | identity | may publish | may serve | may ask |
//! |---|---|---|---|
//! | `<r>-plant-sim` | sensors, truth of robot r | its stats, reset | the controller's status |
//! | `<r>-controller` | command, event of r | trajectory, path, config, status, stats, reset | another controller's status (at start) |
//! | `<r>-observer` | estimate of r | estimate, stats, reset | — |
//! | `agent-<h>` | — | `panto/@agent/<h>/{launch,stop,status,logs}` | — |
//! | `supervisor` | — | — | every query of every robot, the agents |
//! | `viewer`, `rest` | — | — | the read-only queries (stats, status, estimate) |
//!
//! Every identity but the agents and the router may subscribe to its robot's streams (the
//! nodes to what they read; the clients to `panto/<r>/**`).

use std::collections::BTreeSet;

use panto_protocol::keys::{self, AgentService};
use panto_protocol::Node;
use serde_json::{json, Value};

use crate::identities::{Identities, Identity, Role};

/// One allow rule: messages of one flow on some keys.
struct Rule {
    id: String,
    flow: &'static str,
    messages: &'static [&'static str],
    keys: Vec<String>,
}

/// What one identity may do.
struct Grant {
    name: String,
    rules: Vec<Rule>,
}

impl Grant {
    fn new(name: String) -> Grant {
        Grant {
            name,
            rules: Vec::new(),
        }
    }

    fn allow(
        &mut self,
        what: &str,
        flow: &'static str,
        messages: &'static [&'static str],
        keys: Vec<String>,
    ) {
        if keys.is_empty() {
            return;
        }
        self.rules.push(Rule {
            id: format!("{}/{what}", self.name),
            flow,
            messages,
            keys,
        });
    }
}

const INGRESS: &str = "ingress";
const EGRESS: &str = "egress";

/// The keys one node publishes, serves, reads, holds a token under, watches and asks.
struct NodeKeys {
    publishes: Vec<String>,
    serves: Vec<String>,
    reads: Vec<String>,
    tokens: Vec<String>,
    watches: Vec<String>,
    asks: Vec<String>,
}

fn node_keys(robot: &str, node: Node) -> NodeKeys {
    let r = robot;
    match node {
        Node::Plant => NodeKeys {
            publishes: vec![keys::sensors(r), keys::truth(r)],
            serves: vec![keys::stats(r, node), keys::reset(r, node)],
            reads: vec![keys::command(r)],
            tokens: vec![keys::alive(r, node)],
            watches: vec![keys::controller_instances(r)],
            // Whether a silent controller stopped on purpose (`stop` mid-circle).
            asks: vec![keys::status(r)],
        },
        Node::Observer => NodeKeys {
            publishes: vec![keys::estimate(r)],
            serves: vec![
                keys::estimate(r),
                keys::stats(r, node),
                keys::reset(r, node),
            ],
            reads: vec![keys::sensors(r)],
            tokens: vec![keys::alive(r, node)],
            watches: vec![],
            asks: vec![],
        },
        Node::Controller => NodeKeys {
            publishes: vec![keys::command(r), keys::controller_event(r)],
            serves: vec![
                keys::trajectory(r),
                keys::path(r),
                keys::config(r),
                keys::status(r),
                keys::stats(r, node),
                keys::reset(r, node),
            ],
            reads: vec![keys::sensors(r), keys::estimate(r)],
            tokens: vec![keys::alive(r, node), keys::controller_instances(r)],
            // At start: is another controller of the robot alive, and does it answer?
            watches: vec![keys::controller_instances(r)],
            asks: vec![keys::status(r)],
        },
    }
}

/// A robot's queries that change nothing (a dashboard's, the REST bridge's).
fn read_only_queries(robot: &str) -> Vec<String> {
    let mut keys: Vec<String> = Node::ALL.iter().map(|&n| keys::stats(robot, n)).collect();
    keys.extend([
        keys::status(robot),
        keys::estimate(robot),
        // Every node's stats at once (`curl .../panto/r0/*/stats`).
        format!("panto/{robot}/*/stats"),
    ]);
    keys
}

/// A robot's queries that command: motion, configuration, resets.
fn motion_queries(robot: &str) -> Vec<String> {
    let mut keys = vec![
        keys::trajectory(robot),
        keys::path(robot),
        keys::config(robot),
    ];
    keys.extend(Node::ALL.iter().map(|&n| keys::reset(robot, n)));
    keys
}

fn agent_keys(host: &str) -> Vec<String> {
    AgentService::ALL
        .iter()
        .map(|&s| keys::agent(host, s))
        .collect()
}

fn liveliness_of(robot: &str) -> String {
    format!("panto/{robot}/alive/**")
}

fn node_grant(robot: &str, node: Node) -> Grant {
    let k = node_keys(robot, node);
    let mut g = Grant::new(panto_runtime::args::node_identity(robot, node.binary()));
    g.allow("publish", INGRESS, &["put"], k.publishes.clone());
    // Who subscribes to what it publishes (a recorder on panto/<r>/**): metadata only, so
    // that its publisher knows it is listened to.
    g.allow(
        "listened-to",
        EGRESS,
        &["declare_subscriber"],
        vec![keys::all(robot)],
    );
    g.allow("read", INGRESS, &["declare_subscriber"], k.reads.clone());
    g.allow("receive", EGRESS, &["put"], k.reads);
    g.allow(
        "serve",
        INGRESS,
        &["declare_queryable", "reply"],
        k.serves.clone(),
    );
    let mut asked = k.serves;
    if asked.iter().any(|key| key.ends_with("/stats")) {
        asked.push(format!("panto/{robot}/*/stats"));
    }
    g.allow("asked", EGRESS, &["query"], asked);
    g.allow("alive", INGRESS, &["liveliness_token"], k.tokens);
    g.allow(
        "watch",
        INGRESS,
        &["declare_liveliness_subscriber", "liveliness_query"],
        k.watches.clone(),
    );
    g.allow("watched", EGRESS, &["liveliness_token"], k.watches);
    g.allow("ask", INGRESS, &["query"], k.asks.clone());
    g.allow("answered", EGRESS, &["declare_queryable", "reply"], k.asks);
    g
}

fn agent_grant(host: &str) -> Grant {
    let mut g = Grant::new(crate::identities::agent_identity(host));
    g.allow(
        "serve",
        INGRESS,
        &["declare_queryable", "reply"],
        agent_keys(host),
    );
    g.allow("asked", EGRESS, &["query"], agent_keys(host));
    g.allow(
        "alive",
        INGRESS,
        &["liveliness_token"],
        vec![keys::agent_alive(host)],
    );
    g
}

fn client_grant(role: Role, ids: &Identities) -> Grant {
    let mut g = Grant::new(role.name().to_string());
    let mut queries = Vec::new();
    let mut streams = Vec::new();
    let mut liveliness = Vec::new();
    for robot in ids.robots.keys() {
        queries.extend(read_only_queries(robot));
        if role == Role::Supervisor {
            queries.extend(motion_queries(robot));
        }
        streams.push(keys::all(robot));
        liveliness.push(liveliness_of(robot));
    }
    if role == Role::Supervisor {
        for host in ids.agent_hosts() {
            queries.extend(agent_keys(host));
            liveliness.push(keys::agent_alive(host));
        }
    }
    g.allow("ask", INGRESS, &["query"], queries.clone());
    g.allow("answered", EGRESS, &["declare_queryable", "reply"], queries);
    g.allow(
        "subscribe",
        INGRESS,
        &["declare_subscriber"],
        streams.clone(),
    );
    g.allow("receive", EGRESS, &["put"], streams);
    g.allow(
        "watch",
        INGRESS,
        &["declare_liveliness_subscriber", "liveliness_query"],
        liveliness.clone(),
    );
    g.allow("watched", EGRESS, &["liveliness_token"], liveliness);
    g
}

/// Every identity's grant, in a stable order.
fn grants(ids: &Identities) -> Vec<Grant> {
    let mut out = Vec::new();
    let all: BTreeSet<Identity> = ids.all().into_keys().collect();
    for id in &all {
        match id {
            // The router's own session is no subject of its access control; its certificate
            // only proves it is the router.
            Identity::Router => {}
            Identity::Agent { host } => out.push(agent_grant(host)),
            Identity::Node { robot, node } => out.push(node_grant(robot, *node)),
            Identity::Client(role) => out.push(client_grant(*role, ids)),
        }
    }
    out
}

/// The router's `access_control` section for `ids`, as Zenoh's configuration has it.
pub fn access_control(ids: &Identities) -> Value {
    let grants = grants(ids);
    let rules: Vec<Value> = grants
        .iter()
        .flat_map(|g| &g.rules)
        .map(|r| {
            json!({
                "id": r.id,
                "messages": r.messages,
                "flows": [r.flow],
                "permission": "allow",
                "key_exprs": r.keys,
            })
        })
        .collect();
    let subjects: Vec<Value> = grants
        .iter()
        .map(|g| json!({ "id": g.name, "cert_common_names": [g.name] }))
        .collect();
    let policies: Vec<Value> = grants
        .iter()
        .map(|g| {
            let ids: Vec<&str> = g.rules.iter().map(|r| r.id.as_str()).collect();
            json!({ "id": g.name, "rules": ids, "subjects": [g.name] })
        })
        .collect();
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// The section as JSON5 text for a router configuration, `access_control: {...},`: one rule,
/// subject or policy a line, each identity's rules under a comment naming it, so that a
/// review reads who may do what.
pub fn access_control_json5(ids: &Identities, sources: &[String]) -> String {
    let grants = grants(ids);
    let list = |items: &[&str]| serde_json::to_string(items).unwrap_or_default();
    let mut out = format!(
        "  // Generated by `pantograph acl` from {}: regenerate it when who runs where\n  // changes, never edit it by hand. Deny by default; each certificate's common name may do\n  // what its role needs, on its own robot's keys.\n  access_control: {{\n    enabled: true,\n    default_permission: \"deny\",\n    rules: [\n",
        sources.join(", ")
    );
    for g in &grants {
        out.push_str(&format!("      // {}\n", g.name));
        for r in &g.rules {
            let keys: Vec<&str> = r.keys.iter().map(String::as_str).collect();
            out.push_str(&format!(
                "      {{ id: {}, messages: {}, flows: [{}], permission: \"allow\", key_exprs: {} }},\n",
                serde_json::Value::from(r.id.as_str()),
                list(r.messages),
                serde_json::Value::from(r.flow),
                list(&keys)
            ));
        }
    }
    out.push_str("    ],\n    subjects: [\n");
    for g in &grants {
        out.push_str(&format!(
            "      {{ id: {name}, cert_common_names: [{name}] }},\n",
            name = serde_json::Value::from(g.name.as_str())
        ));
    }
    out.push_str("    ],\n    policies: [\n");
    for g in &grants {
        let rules: Vec<&str> = g.rules.iter().map(|r| r.id.as_str()).collect();
        out.push_str(&format!(
            "      {{ id: {name}, rules: {}, subjects: [{name}] }},\n",
            list(&rules),
            name = serde_json::Value::from(g.name.as_str())
        ));
    }
    out.push_str("    ],\n  },\n");
    out
}

/// Why a router configuration could not be written around the access control.
#[derive(Debug, thiserror::Error)]
pub enum RouterConfigError {
    #[error("the base configuration has its own access_control: give one without")]
    HasAccessControl,
    #[error("the base configuration is not a JSON5 object")]
    NotAnObject,
    #[error(transparent)]
    Zenoh(#[from] panto_bus::BusError),
}

/// `base` (a router configuration's JSON5 text, without access control) with the section
/// inserted before its closing brace; checked by loading it as Zenoh would.
pub fn router_config(
    base: &str,
    ids: &Identities,
    sources: &[String],
) -> Result<String, RouterConfigError> {
    if panto_bus::session::access_control_enabled(base)? {
        return Err(RouterConfigError::HasAccessControl);
    }
    let end = base.rfind('}').ok_or(RouterConfigError::NotAnObject)?;
    let mut out = format!(
        "// Written by `pantograph acl --manifest {} --router-config <this base>`: the base's\n// settings with the access control for who runs where. Regenerate it, never edit it.\n",
        sources.join(" --manifest ")
    );
    out.push_str(base[..end].trim_end());
    if !out.ends_with(',') && !out.ends_with('{') {
        out.push(',');
    }
    out.push('\n');
    out.push_str(&access_control_json5(ids, sources));
    out.push_str(&base[end..]);
    panto_bus::session::access_control_enabled(&out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identities::tests::{site, SITE};

    fn rules_of<'a>(acl: &'a Value, identity: &str) -> Vec<&'a Value> {
        let policy = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["id"] == identity)
            .unwrap_or_else(|| panic!("no policy of {identity}"));
        let ids: Vec<&str> = policy["rules"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_str().unwrap())
            .collect();
        acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| ids.contains(&r["id"].as_str().unwrap()))
            .collect()
    }

    /// The keys `identity` may send `message` on in `flow`.
    fn allowed(acl: &Value, identity: &str, flow: &str, message: &str) -> Vec<String> {
        let mut keys: Vec<String> = rules_of(acl, identity)
            .into_iter()
            .filter(|r| {
                r["flows"][0] == flow
                    && r["messages"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|m| m == message)
            })
            .flat_map(|r| {
                r["key_exprs"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|k| k.as_str().unwrap().to_string())
            })
            .collect();
        keys.sort();
        keys
    }

    fn acl() -> Value {
        access_control(&Identities::of(&[site("acl", SITE)]).unwrap())
    }

    #[test]
    fn no_rule_is_broader_than_a_robot_and_no_agent_key_is_wildcarded() {
        let acl = acl();
        assert_eq!(acl["default_permission"], "deny");
        for rule in acl["rules"].as_array().unwrap() {
            assert_eq!(rule["permission"], "allow", "{rule}");
            for key in rule["key_exprs"].as_array().unwrap() {
                let key = key.as_str().unwrap();
                assert!(
                    key.starts_with("panto/r0/") || key.starts_with("panto/@agent/"),
                    "{rule}"
                );
                if key.starts_with("panto/@agent/") {
                    assert!(!key.contains('*'), "{rule}");
                }
            }
        }
    }

    #[test]
    fn only_the_supervisor_asks_for_motion_and_the_agents() {
        let acl = acl();
        for id in [
            "r0-plant-sim",
            "r0-controller",
            "r0-observer",
            "agent-a",
            "agent-b",
            "viewer",
            "rest",
        ] {
            let asks = allowed(&acl, id, "ingress", "query");
            for key in asks.iter() {
                assert!(
                    !key.contains("@agent")
                        && !key.ends_with("/trajectory")
                        && !key.ends_with("/config")
                        && !key.ends_with("/reset"),
                    "{id} may ask {key}"
                );
            }
            assert!(allowed(&acl, id, "ingress", "put")
                .iter()
                .all(|k| !k.ends_with("/command") || id == "r0-controller"));
        }
        let sup = allowed(&acl, "supervisor", "ingress", "query");
        for key in [
            "panto/r0/controller/trajectory",
            "panto/@agent/a/launch",
            "panto/@agent/b/stop",
            "panto/r0/plant/reset",
        ] {
            assert!(sup.contains(&key.to_string()), "{sup:?}");
        }
        assert!(allowed(&acl, "supervisor", "ingress", "put").is_empty());
        assert_eq!(
            allowed(&acl, "r0-plant-sim", "ingress", "put"),
            ["panto/r0/plant/sensors", "panto/r0/plant/truth"]
        );
        assert_eq!(
            allowed(&acl, "r0-plant-sim", "ingress", "query"),
            ["panto/r0/controller/status"]
        );
    }

    #[test]
    fn an_agent_serves_only_its_own_hosts_keys() {
        let acl = acl();
        let a = allowed(&acl, "agent-a", "ingress", "declare_queryable");
        assert_eq!(
            a,
            [
                "panto/@agent/a/launch",
                "panto/@agent/a/logs",
                "panto/@agent/a/status",
                "panto/@agent/a/stop"
            ]
        );
        assert_eq!(
            allowed(&acl, "agent-a", "ingress", "liveliness_token"),
            ["panto/@agent/a/alive"]
        );
        assert!(allowed(&acl, "agent-a", "ingress", "declare_subscriber").is_empty());
    }

    #[test]
    fn the_text_and_the_json_are_the_same_section() {
        let ids = Identities::of(&[site("acl-same", SITE)]).unwrap();
        let config = router_config("{ mode: \"router\" }", &ids, &[]).unwrap();
        let from_text = panto_bus::session::access_control_json(&config).unwrap();
        let generated = access_control(&ids);
        // Zenoh fills in what the section leaves out (a subject's interfaces, usernames...):
        // compare what the section says.
        fn said(zenoh: &Value, ours: &Value) -> Value {
            match (zenoh, ours) {
                (Value::Object(z), Value::Object(o)) => {
                    Value::Object(o.keys().map(|k| (k.clone(), said(&z[k], &o[k]))).collect())
                }
                (Value::Array(z), Value::Array(o)) if z.len() == o.len() => {
                    Value::Array(z.iter().zip(o).map(|(z, o)| said(z, o)).collect())
                }
                (z, _) => z.clone(),
            }
        }
        assert_eq!(said(&from_text, &generated), generated);
    }

    #[test]
    fn the_section_goes_into_a_router_configuration_zenoh_loads() {
        let ids = Identities::of(&[site("acl-config", SITE)]).unwrap();
        let base = "// a router\n{\n  mode: \"router\",\n  listen: { endpoints: [\"quic/0.0.0.0:7447\"] },\n}\n";
        let config = router_config(base, &ids, &["site.toml".into()]).unwrap();
        assert!(
            config.starts_with("// Written by `pantograph acl --manifest site.toml"),
            "{config}"
        );
        assert!(config.contains("// a router\n{"), "{config}");
        assert!(
            config.contains("Generated by `pantograph acl` from site.toml"),
            "{config}"
        );
        assert!(panto_bus::session::access_control_enabled(&config).unwrap());
        let twice = router_config(&config, &ids, &[]).unwrap_err().to_string();
        assert!(twice.contains("its own access_control"), "{twice}");
    }
}
