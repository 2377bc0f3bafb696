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
    /// deploy/zenoh/insecure-client.json5 does for the nodes). A file says this itself.
    pub wait_for_router: bool,
    /// Mutual TLS with one identity of a folder that `pantograph certs` wrote (overrides the
    /// file's TLS settings): the router is checked against the folder's CA, and this session
    /// presents the identity's certificate, whose common name the router's access control
    /// knows it by.
    pub tls: Option<TlsIdentity>,
}

/// One identity of a certificates folder: `<dir>/ca.pem`, `<dir>/<name>.pem`, `<dir>/<name>.key`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsIdentity {
    pub dir: PathBuf,
    /// The certificate's common name: `supervisor`, `agent-<host>`, `<robot>-<node>`, ...
    pub name: String,
}

impl TlsIdentity {
    pub fn ca(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }

    pub fn certificate(&self) -> PathBuf {
        self.dir.join(format!("{}.pem", self.name))
    }

    pub fn key(&self) -> PathBuf {
        self.dir.join(format!("{}.key", self.name))
    }

    /// The three files are there, or which one is missing.
    pub fn check(&self) -> Result<(), String> {
        for file in [self.ca(), self.certificate(), self.key()] {
            if !file.is_file() {
                return Err(format!(
                    "{}: no such file (the identity {:?} of a folder written by `pantograph certs`)",
                    file.display(),
                    self.name
                ));
            }
        }
        Ok(())
    }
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
            Some(path) => zenoh::Config::from_file(path).map_err(|e| BusError::Config {
                what: path.display().to_string(),
                reason: crate::without_source_location(&e.to_string()),
            })?,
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
        if let Some(tls) = &self.tls {
            tls.check().map_err(|reason| BusError::Config {
                what: "tls".into(),
                reason,
            })?;
            let path = |p: PathBuf| {
                json_string(&std::path::absolute(&p).unwrap_or(p).display().to_string())
            };
            for (key, value) in [
                ("transport/link/tls/root_ca_certificate", path(tls.ca())),
                (
                    "transport/link/tls/connect_certificate",
                    path(tls.certificate()),
                ),
                ("transport/link/tls/connect_private_key", path(tls.key())),
                ("transport/link/tls/enable_mtls", "true".to_string()),
                (
                    "transport/link/tls/verify_name_on_connect",
                    "true".to_string(),
                ),
            ] {
                config.insert_json5(key, &value).map_err(cfg_err(key))?;
            }
        }
        bound_messages(&mut config)?;
        Ok(config)
    }

    /// Why a session of these options is not a client of its router over mutual TLS (which a
    /// host agent requires unless told `--insecure`), or None when it is: client mode, every
    /// endpoint `tls/` or `quic/`, listening on none, a CA to check the router against and a
    /// certificate of its own to present.
    pub fn insecurity(&self) -> Result<Option<String>, BusError> {
        let config = self.to_config()?;
        let get = |key: &str| config.get_json(key).unwrap_or_default();
        let list = |key: &str| -> Vec<String> {
            serde_json::from_str::<Vec<String>>(&get(key)).unwrap_or_default()
        };
        let mode = get("mode");
        if mode.trim_matches('"') != "client" {
            return Ok(Some(format!("mode {mode} is not client")));
        }
        let connect = list("connect/endpoints");
        if connect.is_empty() {
            return Ok(Some("no endpoint to connect to".into()));
        }
        if let Some(plain) = connect
            .iter()
            .find(|e| !(e.starts_with("tls/") || e.starts_with("quic/")))
        {
            return Ok(Some(format!("endpoint {plain} is neither tls/ nor quic/")));
        }
        let listen = list("listen/endpoints");
        if !listen.is_empty() {
            return Ok(Some(format!(
                "it listens on {} (a client listens on nothing)",
                listen.join(", ")
            )));
        }
        let set = |key: &str| {
            let v = get(key);
            !(v.is_empty() || v == "null" || v == "\"\"")
        };
        if get("transport/link/tls/enable_mtls") != "true" {
            return Ok(Some(
                "mutual TLS is not enabled (transport/link/tls/enable_mtls)".into(),
            ));
        }
        for key in [
            "transport/link/tls/root_ca_certificate",
            "transport/link/tls/connect_certificate",
            "transport/link/tls/connect_private_key",
        ] {
            if !set(key) {
                return Ok(Some(format!("{key} is not set")));
            }
        }
        Ok(None)
    }
}

/// The largest message any session of the stack takes from the network (zenoh's default is 1
/// GiB): a sample is tens of bytes, a request at most
/// [`panto_protocol::MAX_REQUEST_BYTES`]; a recording's subscriber needs no more either.
pub const MAX_MESSAGE_BYTES: usize = 4 * 1024 * 1024;

/// zenoh's own default for `transport/link/rx/max_message_size`.
const ZENOH_DEFAULT_MAX_MESSAGE: &str = "1073741824";

/// Bounds what one message may make the session buffer, unless the file chose a size.
fn bound_messages(config: &mut zenoh::Config) -> Result<(), BusError> {
    let key = "transport/link/rx/max_message_size";
    if config
        .get_json(key)
        .is_ok_and(|v| v != ZENOH_DEFAULT_MAX_MESSAGE)
    {
        return Ok(());
    }
    config
        .insert_json5(key, &MAX_MESSAGE_BYTES.to_string())
        .map_err(|e| BusError::Config {
            what: key.into(),
            reason: e.to_string(),
        })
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
            reason: crate::without_source_location(&e.to_string()),
        })
}

/// Whether a Zenoh configuration (JSON5 text) loads, and whether its access control is on.
pub fn access_control_enabled(json5: &str) -> Result<bool, BusError> {
    let config = zenoh::Config::from_json5(json5).map_err(|e| BusError::Config {
        what: "router configuration".into(),
        reason: e.to_string(),
    })?;
    Ok(config
        .get_json("access_control/enabled")
        .is_ok_and(|v| v == "true"))
}

/// Why a router configuration file defeats its own access control, if it does: a plugin
/// loaded into an access-controlled router (the REST plugin, say) uses zenohd's own session,
/// which the access control does not see, so every request through it passes.
pub fn router_config_problem(path: &std::path::Path) -> Result<Option<String>, BusError> {
    let config = zenoh::Config::from_file(path).map_err(|e| BusError::Config {
        what: path.display().to_string(),
        reason: crate::without_source_location(&e.to_string()),
    })?;
    let acl = config
        .get_json("access_control/enabled")
        .is_ok_and(|v| v == "true");
    let plugins: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&config.get_json("plugins").unwrap_or_default()).unwrap_or_default();
    Ok(match plugins.keys().next() {
        Some(plugin) if acl => Some(format!(
            "loads the {plugin:?} plugin into an access-controlled router: a plugin uses zenohd's own session, which the access control does not see; run it in a zenohd of its own, a client of the router (deploy/zenoh/rest-bridge.json5)"
        )),
        _ => None,
    })
}

/// A Zenoh configuration's (JSON5 text) `access_control` section, as JSON, the way zenoh
/// reads it.
pub fn access_control_json(json5: &str) -> Result<serde_json::Value, BusError> {
    let config = zenoh::Config::from_json5(json5).map_err(|e| BusError::Config {
        what: "router configuration".into(),
        reason: e.to_string(),
    })?;
    let text = config.get_json("access_control").unwrap_or_default();
    serde_json::from_str(&text).map_err(|e| BusError::Config {
        what: "access_control".into(),
        reason: e.to_string(),
    })
}

/// Protocols whose address is `host:port`.
const IP_PROTOCOLS: [&str; 5] = ["tcp", "udp", "tls", "quic", "ws"];

/// The protocols a deployment across machines uses (a manifest's endpoints, an agent's
/// router): a Unix socket endpoint names a file (zenoh removes it and binds there), a serial
/// or vsock endpoint a device, none of which a launch may choose.
pub const NETWORK_PROTOCOLS: [&str; 3] = ["tcp", "tls", "quic"];

/// [`check_endpoint`], and the endpoint is one of [`NETWORK_PROTOCOLS`].
pub fn check_network_endpoint(endpoint: &str) -> Result<(), String> {
    check_endpoint(endpoint)?;
    let protocol = endpoint.split('/').next().unwrap_or_default();
    if NETWORK_PROTOCOLS.contains(&protocol) {
        Ok(())
    } else {
        Err(format!(
            "protocol {protocol:?}: a deployment's endpoints are {}",
            NETWORK_PROTOCOLS.join(", ")
        ))
    }
}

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
    client: bool,
}
impl Bus {
    pub fn open(options: &BusOptions) -> Result<Bus, BusError> {
        let config = options.to_config()?;
        let client = config
            .get_json("mode")
            .is_ok_and(|m| m.trim_matches('"') == "client");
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
            client,
        })
    }

    /// Whether this session is a client (everything it sends and receives passes its router).
    pub fn is_client(&self) -> bool {
        self.client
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
        for file in [
            "insecure-router.json5",
            "tls/router.json5",
            "acl/router.json5",
        ] {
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
            let max = config
                .get_json("transport/link/rx/max_message_size")
                .unwrap();
            assert_eq!(
                max,
                MAX_MESSAGE_BYTES.to_string(),
                "{file}: bounded messages"
            );
        }
    }

    #[test]
    fn a_deployment_uses_network_endpoints_only() {
        for good in ["tcp/10.0.0.1:7447", "tls/robot-pc:7447", "quic/[::1]:7447"] {
            assert_eq!(check_network_endpoint(good), Ok(()), "{good}");
        }
        for bad in [
            "unixsock-stream//tmp/victim",
            "udp/10.0.0.1:7447",
            "ws/10.0.0.1:7447",
            "serial//dev/ttyS0",
            "vsock/1:2",
        ] {
            assert!(check_network_endpoint(bad).is_err(), "{bad}");
        }
    }

    fn identity(dir: &std::path::Path, name: &str) -> TlsIdentity {
        std::fs::create_dir_all(dir).unwrap();
        for file in [
            "ca.pem".to_string(),
            format!("{name}.pem"),
            format!("{name}.key"),
        ] {
            std::fs::write(dir.join(file), "").unwrap();
        }
        TlsIdentity {
            dir: dir.to_path_buf(),
            name: name.into(),
        }
    }

    #[test]
    fn only_a_client_over_mutual_tls_is_secure() {
        let dir = std::env::temp_dir().join(format!("panto-bus-tls-{}", std::process::id()));
        let tls = identity(&dir, "agent-a");
        let secure = BusOptions {
            mode: Some("client".into()),
            connect: vec!["quic/10.0.0.1:7447".into()],
            tls: Some(tls.clone()),
            ..Default::default()
        };
        assert_eq!(secure.insecurity().unwrap(), None);
        let c = secure.to_config().unwrap();
        assert_eq!(
            c.get_json("transport/link/tls/enable_mtls").unwrap(),
            "true"
        );
        assert!(c
            .get_json("transport/link/tls/connect_certificate")
            .unwrap()
            .ends_with("agent-a.pem\""));
        let why = |o: BusOptions| o.insecurity().unwrap().unwrap_or_default();
        assert!(why(BusOptions {
            connect: vec!["tcp/10.0.0.1:7447".into()],
            ..secure.clone()
        })
        .contains("tcp/10.0.0.1:7447"));
        assert!(why(BusOptions {
            tls: None,
            ..secure.clone()
        })
        .contains("enable_mtls"));
        assert!(why(BusOptions {
            mode: Some("peer".into()),
            ..secure.clone()
        })
        .contains("not client"));
        assert!(why(BusOptions {
            listen: vec!["quic/0.0.0.0:7447".into()],
            ..secure.clone()
        })
        .contains("listens"));
        let missing = BusOptions {
            tls: Some(TlsIdentity {
                name: "nobody".into(),
                ..tls
            }),
            ..secure
        };
        assert!(missing
            .to_config()
            .unwrap_err()
            .to_string()
            .contains("nobody.pem"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_plugin_in_an_access_controlled_router_is_a_problem() {
        let dir = std::env::temp_dir().join(format!("panto-bus-rest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, text: &str| {
            let path = dir.join(name);
            std::fs::write(&path, text).unwrap();
            path
        };
        let acl = "access_control: { enabled: true, default_permission: \"deny\" }";
        let rest = "plugins: { rest: { http_port: 8000 } }";
        let both = write(
            "both.json5",
            &format!("{{ mode: \"router\", {acl}, {rest} }}"),
        );
        let problem = router_config_problem(&both).unwrap().unwrap();
        assert!(
            problem.contains("\"rest\" plugin") && problem.contains("rest-bridge"),
            "{problem}"
        );
        for fine in [format!("{{ {acl} }}"), format!("{{ {rest} }}")] {
            assert_eq!(
                router_config_problem(&write("fine.json5", &fine)).unwrap(),
                None
            );
        }
        let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
        assert_eq!(
            router_config_problem(&shipped.join("acl/router.json5")).unwrap(),
            None
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_session_takes_messages_of_bounded_size() {
        let c = BusOptions::default().to_config().unwrap();
        assert_eq!(
            c.get_json("transport/link/rx/max_message_size").unwrap(),
            MAX_MESSAGE_BYTES.to_string()
        );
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
        assert!(checked >= 7, "{checked} configs");
    }
}
