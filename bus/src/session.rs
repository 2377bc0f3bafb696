//! One zenoh session: its options (a JSON5 file or flags), the checks of endpoints and
//! configuration files, opening and closing.

use std::path::PathBuf;

use zenoh::Wait;

use crate::{inject, zenoh_err, BusError};

/// How to join the bus.
#[derive(Debug, Clone, Default)]
pub struct BusOptions {
    /// A zenoh JSON5 configuration file; flags below override it.
    pub config_file: Option<PathBuf>,
    /// `peer` (default), `client` or `router`.
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Loss and reordering injected on every subscriber of this session (fault tests only).
    pub faults: Option<inject::Faults>,
    /// Without a configuration file: wait at open for the endpoints to answer, however long,
    /// and reconnect when they go away (a daemon that may start before its router, as
    /// deploy/zenoh/client.json5 does for the nodes). A file says this itself.
    pub wait_for_router: bool,
}

impl BusOptions {
    /// The zenoh configuration these options describe.
    pub fn to_config(&self) -> Result<zenoh::Config, BusError> {
        let cfg_err = |what: &str| {
            let what = what.to_string();
            move |e: zenoh::Error| BusError::Config {
                what,
                reason: e.to_string(),
            }
        };
        let mut config = match &self.config_file {
            Some(path) => {
                zenoh::Config::from_file(path).map_err(cfg_err(&path.display().to_string()))?
            }
            None => {
                let mut c = zenoh::Config::default();
                // Explicit endpoints only: no multicast discovery on the plant's network.
                c.insert_json5("scouting/multicast/enabled", "false")
                    .map_err(cfg_err("scouting/multicast/enabled"))?;
                c
            }
        };
        if let Some(mode) = &self.mode {
            if !matches!(mode.as_str(), "peer" | "client" | "router") {
                return Err(BusError::Config {
                    what: "mode".into(),
                    reason: format!("{mode:?} is not peer, client or router"),
                });
            }
            config
                .insert_json5("mode", &json_string(mode))
                .map_err(cfg_err("mode"))?;
        } else if self.config_file.is_none() {
            config
                .insert_json5("mode", "\"peer\"")
                .map_err(cfg_err("mode"))?;
        }
        if self.mode.as_deref() == Some("router") {
            router_never_blocks(&mut config)?;
        }
        if self.wait_for_router && self.config_file.is_none() {
            for (key, value) in [
                ("connect/timeout_ms", "-1"),
                ("connect/exit_on_failure", "false"),
                (
                    "connect/retry",
                    "{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 }",
                ),
            ] {
                config.insert_json5(key, value).map_err(cfg_err(key))?;
            }
        }
        if !self.connect.is_empty() {
            config
                .insert_json5("connect/endpoints", &json_list(&self.connect))
                .map_err(cfg_err("connect/endpoints"))?;
        }
        if !self.listen.is_empty() {
            config
                .insert_json5("listen/endpoints", &json_list(&self.listen))
                .map_err(cfg_err("listen/endpoints"))?;
        }
        Ok(config)
    }
}

/// The rule every router of the stack runs with (deploy/zenoh/*router*.json5 carry the same):
/// a put it forwards is dropped, not waited for, when the receiver's queue is full. One
/// receiver that stops reading (a stuck dashboard) then loses samples, counted by its step
/// indices, instead of stalling the router and with it every node. The loop's own hops keep
/// their blocking settings where they start; lockstep has one sample per stream in flight, so a
/// healthy receiver's queue never fills.
pub const ROUTER_EGRESS_DROPS: &str = r#"[{ id: "never_block_on_a_slow_receiver", messages: ["put"], flows: ["egress"], overwrite: { congestion_control: "drop" } }]"#;

/// With it, room for a receiver that keeps up on average: each express sample takes a batch of
/// its own, so the real-time and data queues hold 16 (zenoh's default is 2), and the first
/// sample to a full queue waits up to 5 ms before the drops begin (the rest of a congestion
/// spell is dropped at once). A recorder that falls behind for a moment loses nothing.
pub const ROUTER_QUEUE_SIZES: &str = "{ control: 2, real_time: 16, interactive_high: 2, interactive_low: 2, data_high: 2, data: 16, data_low: 2, background: 2 }";
pub const ROUTER_WAIT_BEFORE_DROP_US: &str = "5000";

fn router_never_blocks(config: &mut zenoh::Config) -> Result<(), BusError> {
    let set = config
        .get_json("qos/network")
        .is_ok_and(|rules| rules.trim() != "[]");
    if set {
        // The file has its own rules: they are the user's choice.
        return Ok(());
    }
    for (key, value) in [
        ("qos/network", ROUTER_EGRESS_DROPS),
        ("transport/link/tx/queue/size", ROUTER_QUEUE_SIZES),
        (
            "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
            ROUTER_WAIT_BEFORE_DROP_US,
        ),
    ] {
        config
            .insert_json5(key, value)
            .map_err(|e| BusError::Config {
                what: key.into(),
                reason: e.to_string(),
            })?;
    }
    Ok(())
}

/// Loads a Zenoh configuration file as a node would, without opening a session.
pub fn check_config_file(path: &std::path::Path) -> Result<(), BusError> {
    zenoh::Config::from_file(path)
        .map(|_| ())
        .map_err(|e| BusError::Config {
            what: path.display().to_string(),
            reason: e.to_string(),
        })
}

/// Protocols whose address is `host:port`.
const IP_PROTOCOLS: [&str; 5] = ["tcp", "udp", "tls", "quic", "ws"];

/// Checks an endpoint such as `tcp/10.0.0.1:7447`: Zenoh must parse it, and an IP protocol
/// needs a host and a numeric port. Returns the reason it is refused.
pub fn check_endpoint(endpoint: &str) -> Result<(), String> {
    let parsed: zenoh::config::EndPoint = endpoint.parse().map_err(|e| format!("{e}"))?;
    let locator = parsed.to_locator();
    let protocol = locator.protocol().as_str().to_string();
    let address = locator.address().as_str().to_string();
    if !IP_PROTOCOLS.contains(&protocol.as_str()) {
        return if matches!(
            protocol.as_str(),
            "unixsock-stream" | "unixpipe" | "serial" | "vsock"
        ) {
            Ok(())
        } else {
            Err(format!("unknown protocol {protocol:?}"))
        };
    }
    let (host, port) = address
        .rsplit_once(':')
        .ok_or_else(|| format!("{address:?} has no :port"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(format!("{address:?} has no host"));
    }
    if port.parse::<u16>().is_err() {
        return Err(format!("port {port:?} is not a number in 0..=65535"));
    }
    Ok(())
}

fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::Array(
        items
            .iter()
            .map(|s| serde_json::Value::String(s.clone()))
            .collect(),
    )
    .to_string()
}

/// One zenoh session.
pub struct Bus {
    pub(crate) session: zenoh::Session,
    pub(crate) faults: Option<inject::Faults>,
}
impl Bus {
    pub fn open(options: &BusOptions) -> Result<Bus, BusError> {
        let config = options.to_config()?;
        let session = zenoh::open(config)
            .wait()
            .map_err(zenoh_err("open session"))?;
        if let Some(f) = &options.faults {
            tracing::warn!(
                drop = f.drop,
                reorder = f.reorder,
                seed = f.seed,
                keys = f.keys.as_deref().unwrap_or("all"),
                "injecting sample loss and reordering on receive (fault test)"
            );
        }
        Ok(Bus {
            session,
            faults: options.faults.clone(),
        })
    }

    /// Zenoh id of this session (for logs).
    pub fn id(&self) -> String {
        self.session.zid().to_string()
    }
    /// Closes the session (liveliness tokens disappear at once for the others).
    pub fn close(self) -> Result<(), BusError> {
        self.session
            .close()
            .wait()
            .map_err(zenoh_err("close session"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_build_a_peer_config_without_multicast() {
        let o = BusOptions {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..Default::default()
        };
        let c = o.to_config().unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert!(c
            .get_json("connect/endpoints")
            .unwrap()
            .contains("tcp/127.0.0.1:7447"));
        let bad = BusOptions {
            mode: Some("boss".into()),
            ..Default::default()
        };
        assert!(bad.to_config().unwrap_err().to_string().contains("mode"));
        let missing = BusOptions {
            config_file: Some("/nonexistent.json5".into()),
            ..Default::default()
        };
        assert!(missing.to_config().is_err());
        let router = BusOptions {
            mode: Some("router".into()),
            ..Default::default()
        };
        let qos = router.to_config().unwrap().get_json("qos/network").unwrap();
        assert!(qos.contains("\"drop\"") && qos.contains("egress"), "{qos}");
        let daemon = BusOptions {
            mode: Some("client".into()),
            wait_for_router: true,
            ..Default::default()
        }
        .to_config()
        .unwrap();
        assert_eq!(daemon.get_json("connect/timeout_ms").unwrap(), "-1");
        assert_eq!(daemon.get_json("connect/exit_on_failure").unwrap(), "false");
    }

    /// The shipped router configurations carry the same rule as a router opened from flags.
    #[test]
    fn shipped_routers_drop_rather_than_block_on_a_slow_receiver() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
        for file in ["router.json5", "tls/router.json5", "acl/router.json5"] {
            let config = zenoh::Config::from_file(root.join(file)).unwrap();
            let qos = config.get_json("qos/network").unwrap();
            assert!(
                qos.contains("never_block_on_a_slow_receiver") && qos.contains("\"drop\""),
                "{file}: {qos}"
            );
            let sizes = config.get_json("transport/link/tx/queue/size").unwrap();
            assert!(
                sizes.contains("\"real_time\":16") && sizes.contains("\"data\":16"),
                "{file}: {sizes}"
            );
            let wait = config
                .get_json("transport/link/tx/queue/congestion_control/drop/wait_before_drop")
                .unwrap();
            assert_eq!(wait, ROUTER_WAIT_BEFORE_DROP_US, "{file}");
        }
    }

    #[test]
    fn endpoints_are_checked() {
        for good in [
            "tcp/127.0.0.1:7447",
            "tls/robot-a:7447",
            "tcp/[::1]:7447",
            "udp/10.0.0.1:0",
        ] {
            assert_eq!(check_endpoint(good), Ok(()), "{good}");
        }
        for bad in [
            "127.0.0.1:7447",
            "tcp/127.0.0.1",
            "tcp/127.0.0.1:99999",
            "tcp/:7447",
            "carrier-pigeon/a:1",
        ] {
            assert!(check_endpoint(bad).is_err(), "{bad}");
        }
    }

    use super::check_config_file;

    /// Every Zenoh configuration shipped in deploy/zenoh loads as zenoh reads it.
    #[test]
    fn shipped_zenoh_configs_load() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
        let mut dirs = vec![root];
        let mut checked = 0;
        while let Some(dir) = dirs.pop() {
            for entry in std::fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    dirs.push(path);
                } else if path.extension().is_some_and(|e| e == "json5") {
                    check_config_file(&path).unwrap_or_else(|e| panic!("{e}"));
                    checked += 1;
                }
            }
        }
        assert!(checked >= 9, "{checked} configs");
    }
}
