//! Child processes and waits, shared by the launcher, the bench and the end-to-end tests: one
//! guard that stops and reaps a child, one bounded wait, one way to pick a loopback endpoint.

use std::net::TcpListener;
use std::process::Child;
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

/// How often the waits here look again.
pub const POLL: Duration = Duration::from_millis(20);

/// ZENOH_RUNTIME for nodes started by the launcher and the bench (see zenoh-runtime): one
/// worker per pool, and the pools that make links (`acc` accepts, `net` connects) handed over
/// to the receive pool. Three processes share two cores, and idle pool threads only add context
/// switches to the loop. A socket is polled by the runtime that made it: with links made on
/// their own pools, every received sample woke that pool's thread first, which then woke the
/// receive thread; handed over, the receive thread is woken by the socket itself. On the
/// 2-core AMD VM that took lockstep d = 1 from 4 683-5 212 to 6 216-8 048 steps/s and the
/// floor's ping-pong from 7 094-8 193 to 9 503-11 623 round trips/s (three full benches each,
/// README's performance section).
pub const SMALL_RUNTIME: &str =
    "(app: (worker_threads: 1), acc: (handover: rx), tx: (max_blocking_threads: 1), rx: (worker_threads: 1), net: (handover: rx))";

/// A child process that is stopped and reaped when dropped (a failing caller leaves nothing
/// behind): SIGTERM first, so that a node brakes and a `pantograph up` stops its own nodes,
/// SIGKILL after the grace period.
#[derive(Debug)]
pub struct ChildGuard {
    child: Option<Child>,
    grace: Duration,
}

impl ChildGuard {
    /// Guards `child` with a grace period of 5 s.
    pub fn new(child: Child) -> ChildGuard {
        ChildGuard::with_grace(child, Duration::from_secs(5))
    }

    pub fn with_grace(child: Child, grace: Duration) -> ChildGuard {
        ChildGuard {
            child: Some(child),
            grace,
        }
    }

    pub fn id(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    pub fn child(&mut self) -> Option<&mut Child> {
        self.child.as_mut()
    }

    /// The child, no longer guarded.
    pub fn into_inner(mut self) -> Option<Child> {
        self.child.take()
    }

    /// Its exit status, if it has exited.
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child
            .as_mut()
            .and_then(|c| c.try_wait().ok().flatten())
    }

    /// Waits up to `limit` for the child to exit by itself.
    pub fn wait_exit(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.exited() {
                return Some(status);
            }
            if Instant::now() >= deadline || self.child.is_none() {
                return None;
            }
            std::thread::sleep(POLL);
        }
    }

    /// SIGTERM, up to the grace period for the child to exit, then SIGKILL. True when it had
    /// to be killed.
    pub fn stop(&mut self) -> bool {
        let Some(mut child) = self.child.take() else {
            return false;
        };
        terminate(&child);
        stop_within(&mut child, Instant::now() + self.grace)
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Sends SIGTERM (a child that already exited is left alone).
pub fn terminate(child: &Child) {
    if let Ok(pid) = i32::try_from(child.id()) {
        let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
    }
}

/// Waits for `child` until `deadline`, then kills it; reaps it either way. True when killed.
pub fn stop_within(child: &mut Child, deadline: Instant) -> bool {
    loop {
        match child.try_wait() {
            Ok(Some(_)) => return false,
            Ok(None) if Instant::now() < deadline => std::thread::sleep(POLL),
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return true;
            }
        }
    }
}

/// Polls `ready` until it gives a value or `within` has passed: the one bounded wait, for
/// conditions with no event to wait on (a process's output, a counter over a query).
pub fn wait_until<T>(within: Duration, mut ready: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + within;
    loop {
        if let Some(value) = ready() {
            return Some(value);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(POLL.min(deadline.saturating_duration_since(Instant::now())));
    }
}

/// How the processes of one host reach each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LocalTransport {
    /// Loopback TCP (what a client on another host also speaks).
    #[default]
    Tcp,
    /// Unix domain sockets (zenoh's `unixsock-stream`): no TCP stack, same host only.
    Unix,
}

impl LocalTransport {
    pub fn name(self) -> &'static str {
        match self {
            LocalTransport::Tcp => "tcp",
            LocalTransport::Unix => "unix",
        }
    }
}

impl std::str::FromStr for LocalTransport {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "tcp" => Ok(LocalTransport::Tcp),
            "unix" => Ok(LocalTransport::Unix),
            other => Err(format!("{other:?}: expected tcp or unix")),
        }
    }
}

/// An endpoint to listen on for `transport`: [`free_endpoint`], or a fresh socket path in
/// the temporary folder (`unixsock-stream/<path>`; zenoh removes it when the listener
/// closes).
pub fn local_endpoint(transport: LocalTransport) -> std::io::Result<String> {
    match transport {
        LocalTransport::Tcp => free_endpoint(),
        LocalTransport::Unix => {
            static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
            let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let path = std::env::temp_dir().join(format!(
                "pantograph-{}-{n}-{:x}.sock",
                std::process::id(),
                port_seed() & 0xffff_ffff
            ));
            Ok(format!("unixsock-stream/{}", path.display()))
        }
    }
}

/// A loopback TCP endpoint on a port that was free a moment ago.
///
/// The port is drawn at random *below* the kernel's ephemeral range: a port from that range
/// (what binding port 0 gives) can be taken, between this check and the node's own bind, as
/// the local port of any outgoing connection, and with a dozen nodes dialling each other on
/// two cores that happens. Falls back to port 0 when no such port is free.
pub fn free_endpoint() -> std::io::Result<String> {
    // Ports handed out by this process: a node started a moment ago may not have bound its
    // port yet, and drawing it again would start two listeners on one port (with fifty
    // endpoints, as the bench's scale part draws, that happened).
    static GIVEN: std::sync::Mutex<std::collections::BTreeSet<u16>> =
        std::sync::Mutex::new(std::collections::BTreeSet::new());
    let (low, high) = (10_000u16, ephemeral_low().max(10_001));
    let mut state = port_seed();
    for _ in 0..64 {
        state = splitmix64(state);
        let port = low + (state % u64::from(high - low)) as u16;
        let mut given = GIVEN
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if !given.contains(&port) && TcpListener::bind(("127.0.0.1", port)).is_ok() {
            given.insert(port);
            return Ok(format!("tcp/127.0.0.1:{port}"));
        }
    }
    let listener = TcpListener::bind("127.0.0.1:0")?;
    Ok(format!("tcp/127.0.0.1:{}", listener.local_addr()?.port()))
}

/// The lowest port of the kernel's ephemeral range.
fn ephemeral_low() -> u16 {
    std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|r| {
            r.split_whitespace()
                .next()
                .and_then(|p| p.parse::<u16>().ok())
        })
        .unwrap_or(32768)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_endpoints_are_loopback_ports_outside_the_ephemeral_range() {
        let mut ports = std::collections::BTreeSet::new();
        for _ in 0..20 {
            let ep = free_endpoint().unwrap();
            let port: u16 = ep
                .strip_prefix("tcp/127.0.0.1:")
                .and_then(|p| p.parse().ok())
                .unwrap();
            assert!((10_000..ephemeral_low()).contains(&port), "{ep}");
            ports.insert(port);
        }
        assert_eq!(ports.len(), 20, "never the same port twice: {ports:?}");
    }

    #[test]
    fn a_guarded_child_is_stopped_and_reaped_on_drop() {
        let child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let pid = child.id();
        drop(ChildGuard::with_grace(child, Duration::from_secs(2)));
        // Stopped and reaped: no zombie is left under that pid.
        assert!(!std::path::Path::new(&format!("/proc/{pid}")).exists());
    }

    #[test]
    fn the_bounded_wait_gives_up_and_returns_early() {
        let start = Instant::now();
        assert_eq!(wait_until(Duration::from_millis(60), || None::<()>), None);
        assert!(start.elapsed() >= Duration::from_millis(60));
        let mut n = 0;
        assert_eq!(
            wait_until(Duration::from_secs(10), || {
                n += 1;
                (n == 3).then_some(n)
            }),
            Some(3)
        );
    }
}
