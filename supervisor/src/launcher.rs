//! Starts the node binaries as child processes and stops them with SIGTERM: the three nodes on
//! loopback, wired peer to peer with explicit endpoints (no router, no multicast), or one
//! host's share of a launch manifest.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

use crate::manifest::Loaded;

/// The node binaries, in start order, and the names they use on the bus.
pub const NODE_BINARIES: [(&str, &str); 3] = [
    ("plant-sim", "plant"),
    ("observer", "observer"),
    ("controller", "controller"),
];

/// How to start the nodes.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// Directory holding plant-sim, observer and controller.
    pub bin_dir: PathBuf,
    pub robot: String,
    /// `lockstep` or `realtime`.
    pub stepping: String,
    pub config: Option<PathBuf>,
    /// Zenoh configuration (JSON5) for every node; endpoints are set by the launcher.
    pub zenoh: Option<PathBuf>,
    /// The endpoint every node connects to (the supervisor's own session listens there).
    pub hub: String,
    /// Extra arguments for plant-sim (e.g. `--seed 3`), the controller (`--case task-pd`)
    /// and the observer.
    pub plant_args: Vec<String>,
    pub controller_args: Vec<String>,
    pub observer_args: Vec<String>,
}

/// ZENOH_RUNTIME for nodes started here (see zenoh-runtime): one worker per pool.
pub const SMALL_RUNTIME: &str =
    "(app: (worker_threads: 1), acc: (worker_threads: 1), tx: (max_blocking_threads: 1), rx: (worker_threads: 1), net: (worker_threads: 1))";

/// The running nodes; stopped (SIGTERM, then SIGKILL after a grace period) on drop.
pub struct NodeSet {
    children: Vec<(String, Child)>,
}

/// A loopback TCP endpoint on a port that was free a moment ago.
///
/// The port is drawn at random *below* the kernel's ephemeral range: a port from that range
/// (what binding port 0 gives) can be taken, between this check and the node's own bind, as
/// the local port of any outgoing connection, and with a dozen nodes dialling each other on
/// two cores that happens. Falls back to port 0 when no such port is free.
pub fn free_endpoint() -> std::io::Result<String> {
    let ephemeral_low = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|r| {
            r.split_whitespace()
                .next()
                .and_then(|p| p.parse::<u16>().ok())
        })
        .unwrap_or(32768);
    let (low, high) = (10_000u16, ephemeral_low.max(10_001));
    let mut state = port_seed();
    for _ in 0..64 {
        state = splitmix64(state);
        let port = low + (state % u64::from(high - low)) as u16;
        if TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return Ok(format!("tcp/127.0.0.1:{port}"));
        }
    }
    let listener = TcpListener::bind("127.0.0.1:0")?;
    Ok(format!("tcp/127.0.0.1:{}", listener.local_addr()?.port()))
}

/// A seed that differs between calls and processes (not for anything secret).
fn port_seed() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static CALLS: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    nanos ^ (u64::from(std::process::id()) << 32) ^ CALLS.fetch_add(1, Ordering::Relaxed)
}

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Where the node binaries are: next to the running executable (cargo puts every workspace
/// binary in one directory), unless `PANTOGRAPH_BIN_DIR` says otherwise.
pub fn default_bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("PANTOGRAPH_BIN_DIR") {
        return PathBuf::from(dir);
    }
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

impl NodeSet {
    /// Starts plant-sim, observer and controller. Each listens on its own free port and
    /// connects to the hub and to every node started before it: a full mesh on loopback.
    pub fn launch(options: &LaunchOptions) -> Result<NodeSet, String> {
        let mut set = NodeSet {
            children: Vec::new(),
        };
        let mut endpoints = vec![options.hub.clone()];
        for (binary, name) in NODE_BINARIES {
            let path = options.bin_dir.join(binary);
            if !path.is_file() {
                return Err(format!(
                    "{} not found: build it with `cargo build --release --workspace` or set PANTOGRAPH_BIN_DIR",
                    path.display()
                ));
            }
            let listen = free_endpoint().map_err(|e| format!("no free loopback port: {e}"))?;
            let mut cmd = Command::new(&path);
            cmd.arg("--robot")
                .arg(&options.robot)
                .arg("--stepping")
                .arg(&options.stepping)
                .arg("--listen")
                .arg(&listen);
            cmd.arg("--exit-with-parent");
            for ep in &endpoints {
                cmd.arg("--connect").arg(ep);
            }
            if let Some(config) = &options.config {
                cmd.arg("--config").arg(config);
            }
            if let Some(zenoh) = &options.zenoh {
                cmd.arg("--zenoh").arg(zenoh);
            }
            match name {
                "plant" => cmd.args(&options.plant_args),
                "controller" => cmd.args(&options.controller_args),
                _ => cmd.args(&options.observer_args),
            };
            // One thread per zenoh runtime pool unless the user chose: three processes share
            // two cores, and idle pool threads only add context switches to the loop.
            if std::env::var_os("ZENOH_RUNTIME").is_none() {
                cmd.env("ZENOH_RUNTIME", SMALL_RUNTIME);
            }
            cmd.stdin(Stdio::null());
            let child = cmd
                .spawn()
                .map_err(|e| format!("starting {}: {e}", path.display()))?;
            set.children.push((name.to_string(), child));
            endpoints.push(listen);
        }
        Ok(set)
    }

    /// Starts this host's share of a manifest (see [`crate::manifest`]), zenohd first, each
    /// process in the manifest's folder. `zenohd` is the router's program (a bare name is
    /// looked up on the PATH).
    pub fn launch_manifest(
        loaded: &Loaded,
        host: &str,
        bin_dir: &Path,
        zenohd: &Path,
    ) -> Result<NodeSet, String> {
        let launches = loaded.launches(host)?;
        let mut set = NodeSet {
            children: Vec::new(),
        };
        for launch in launches {
            let mut cmd = if launch.node == "zenohd" {
                Command::new(zenohd)
            } else {
                let path = bin_dir.join(&launch.node);
                if !path.is_file() {
                    return Err(format!(
                        "{} not found: build it with `cargo build --release --workspace` or set PANTOGRAPH_BIN_DIR",
                        path.display()
                    ));
                }
                let mut cmd = Command::new(path);
                cmd.arg("--exit-with-parent");
                if std::env::var_os("ZENOH_RUNTIME").is_none() {
                    cmd.env("ZENOH_RUNTIME", SMALL_RUNTIME);
                }
                cmd
            };
            cmd.args(&launch.args)
                .current_dir(&loaded.dir)
                .stdin(Stdio::null());
            let child = cmd.spawn().map_err(|e| {
                if launch.node == "zenohd" {
                    format!(
                        "starting {}: {e} (install it with `cargo install zenohd --version 1.10.2 --locked`)",
                        zenohd.display()
                    )
                } else {
                    format!("starting {}: {e}", launch.node)
                }
            })?;
            set.children.push((launch.node, child));
            if set.children.len() == 1 && set.children[0].0 == "zenohd" {
                // Let the router bind its listeners before its local clients dial it.
                std::thread::sleep(Duration::from_millis(300));
            }
        }
        Ok(set)
    }

    pub fn pids(&self) -> Vec<(String, u32)> {
        self.children
            .iter()
            .map(|(n, c)| (n.clone(), c.id()))
            .collect()
    }

    /// A node that exited on its own, with its status.
    pub fn exited(&mut self) -> Option<String> {
        for (name, child) in &mut self.children {
            if let Ok(Some(status)) = child.try_wait() {
                return Some(format!("{name} exited ({status})"));
            }
        }
        None
    }

    /// SIGTERM to every node, then waits up to `grace` for each before SIGKILL.
    /// Returns the names of the nodes that had to be killed.
    pub fn shutdown(&mut self, grace: Duration) -> Vec<String> {
        for (_, child) in &self.children {
            let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM);
        }
        let deadline = Instant::now() + grace;
        let mut killed = Vec::new();
        for (name, child) in &mut self.children {
            loop {
                match child.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    _ => {
                        let _ = child.kill();
                        let _ = child.wait();
                        killed.push(name.clone());
                        break;
                    }
                }
            }
        }
        self.children.clear();
        killed
    }
}

impl Drop for NodeSet {
    fn drop(&mut self) {
        self.shutdown(Duration::from_secs(3));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_endpoints_are_loopback_ports_outside_the_ephemeral_range() {
        let ephemeral_low: u16 = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
            .ok()
            .and_then(|r| r.split_whitespace().next().and_then(|p| p.parse().ok()))
            .unwrap_or(32768);
        let mut ports = std::collections::BTreeSet::new();
        for _ in 0..20 {
            let ep = free_endpoint().unwrap();
            let port: u16 = ep
                .strip_prefix("tcp/127.0.0.1:")
                .and_then(|p| p.parse().ok())
                .unwrap();
            assert!((10_000..ephemeral_low).contains(&port), "{ep}");
            ports.insert(port);
        }
        assert!(ports.len() > 15, "drawn at random: {ports:?}");
    }
}
