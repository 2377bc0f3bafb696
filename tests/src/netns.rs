//! Hosts made of Linux network namespaces for the deployment tests: three namespaces A, B and
//! C, with veth links A–B (10.231.1.0/24) and A–C (10.231.2.0/24), created and removed here.
//! The addresses exist only inside these namespaces; nothing touches the machine's network.
//! Also: an added delay on the A–B link, by tc netem where the kernel has it, otherwise by a
//! delaying TCP relay inside B.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// A's address on the A–B link (where B's nodes reach the router).
pub const A_TO_B: &str = "10.231.1.1";
pub const B_ADDR: &str = "10.231.1.2";
/// A's address on the A–C link.
pub const A_TO_C: &str = "10.231.2.1";
pub const C_ADDR: &str = "10.231.2.2";

/// Three namespaces, removed (with every process started in them) on drop.
pub struct Hosts {
    pub a: String,
    pub b: String,
    pub c: String,
    children: Vec<Child>,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Hosts {
    /// Creates the namespaces and links; an error (e.g. not permitted) says why.
    pub fn create(tag: &str) -> Result<Hosts, String> {
        let base = format!("panto{}{tag}", std::process::id());
        let hosts = Hosts {
            a: format!("{base}a"),
            b: format!("{base}b"),
            c: format!("{base}c"),
            children: Vec::new(),
        };
        for ns in [&hosts.a, &hosts.b, &hosts.c] {
            ip(&["netns", "add", ns])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        // veth names are per namespace once moved; create them with unique names first.
        for (peer, ours, theirs, a_addr, peer_addr) in [
            (&hosts.b, "vab", "vba", A_TO_B, B_ADDR),
            (&hosts.c, "vac", "vca", A_TO_C, C_ADDR),
        ] {
            let tmp_a = format!("{}{ours}", std::process::id() % 100_000);
            let tmp_p = format!("{}{theirs}", std::process::id() % 100_000);
            ip(&[
                "link", "add", &tmp_a, "type", "veth", "peer", "name", &tmp_p,
            ])?;
            ip(&["link", "set", &tmp_a, "netns", &hosts.a, "name", ours])?;
            ip(&["link", "set", &tmp_p, "netns", peer, "name", theirs])?;
            ip(&[
                "-n",
                &hosts.a,
                "addr",
                "add",
                &format!("{a_addr}/24"),
                "dev",
                ours,
            ])?;
            ip(&[
                "-n",
                peer,
                "addr",
                "add",
                &format!("{peer_addr}/24"),
                "dev",
                theirs,
            ])?;
            ip(&["-n", &hosts.a, "link", "set", ours, "up"])?;
            ip(&["-n", peer, "link", "set", theirs, "up"])?;
        }
        Ok(hosts)
    }

    /// Starts `program args` inside namespace `ns` (ip netns exec replaces itself with the
    /// program, so the child's pid is the program's), stdout/stderr to `log`.
    pub fn spawn(
        &mut self,
        ns: &str,
        program: &Path,
        args: &[&str],
        cwd: &Path,
        envs: &[(&str, &str)],
        log: &Path,
    ) -> usize {
        let file = std::fs::File::create(log).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
        let err = file.try_clone().unwrap_or_else(|e| panic!("{e}"));
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", ns])
            .arg(program)
            .args(args)
            .current_dir(cwd)
            .stdin(Stdio::null())
            .stdout(file)
            .stderr(err);
        for (k, v) in envs {
            cmd.env(k, v);
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("ip netns exec {ns} {}: {e}", program.display()));
        self.children.push(child);
        self.children.len() - 1
    }

    /// Runs `program args` in `ns` to completion, bounded by `timeout`.
    pub fn run(
        &self,
        ns: &str,
        program: &Path,
        args: &[&str],
        cwd: &Path,
        timeout: Duration,
    ) -> std::process::Output {
        let mut child = Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(program)
            .args(args)
            .current_dir(cwd)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("ip netns exec {ns}: {e}"));
        let deadline = Instant::now() + timeout;
        while child.try_wait().ok().flatten().is_none() {
            if Instant::now() > deadline {
                let _ = child.kill();
                let out = child.wait_with_output().unwrap_or_else(|e| panic!("{e}"));
                panic!(
                    "{} {args:?} in {ns} timed out after {timeout:?}; stderr: {}",
                    program.display(),
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        child.wait_with_output().unwrap_or_else(|e| panic!("{e}"))
    }

    pub fn pid(&self, index: usize) -> u32 {
        self.children[index].id()
    }

    /// True while the child started as `index` runs.
    pub fn running(&mut self, index: usize) -> bool {
        self.children[index].try_wait().ok().flatten().is_none()
    }

    /// SIGKILL to one child, reaped.
    pub fn kill(&mut self, index: usize) {
        let _ = self.children[index].kill();
        let _ = self.children[index].wait();
    }

    /// Adds `delay` to both directions of the A–B link with tc netem; false when the kernel
    /// has no netem (the caller then uses a [`DelayRelay`]).
    pub fn netem_delay(&self, delay: Duration) -> bool {
        let ms = format!("{}ms", delay.as_millis());
        [(&self.a, "vab"), (&self.b, "vba")]
            .iter()
            .all(|(ns, dev)| {
                Command::new("ip")
                    .args([
                        "netns", "exec", ns, "tc", "qdisc", "replace", "dev", dev, "root", "netem",
                        "delay", &ms,
                    ])
                    .stdout(Stdio::null())
                    .stderr(Stdio::null())
                    .status()
                    .is_ok_and(|s| s.success())
            })
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for child in &mut self.children {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(child.id() as i32),
                nix::sys::signal::Signal::SIGTERM,
            );
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        for child in &mut self.children {
            while child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        for ns in [&self.a, &self.b, &self.c] {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}

/// True when netem exists in this kernel (probed in a scratch namespace).
pub fn netem_available() -> bool {
    let ns = format!("panto{}probe", std::process::id());
    if ip(&["netns", "add", &ns]).is_err() {
        return false;
    }
    let ok = ip(&["-n", &ns, "link", "set", "lo", "up"]).is_ok()
        && Command::new("ip")
            .args([
                "netns", "exec", &ns, "tc", "qdisc", "add", "dev", "lo", "root", "netem", "delay",
                "1ms",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
    let _ = ip(&["netns", "del", &ns]);
    ok
}

/// A TCP relay inside a namespace that forwards every chunk after an adjustable delay, in both
/// directions: the A–B link's added latency where netem is missing. Its threads live as long
/// as the connections through it.
pub struct DelayRelay {
    pub port: u16,
    delay_us: Arc<AtomicU64>,
}

impl DelayRelay {
    /// Listens on 127.0.0.1 (a free port) inside namespace `ns` and forwards to `upstream`.
    pub fn start(ns: &str, upstream: &str) -> Result<DelayRelay, String> {
        let delay_us = Arc::new(AtomicU64::new(0));
        let (tx, rx) = mpsc::channel();
        let ns_path = format!("/run/netns/{ns}");
        let upstream = upstream.to_string();
        let delay = Arc::clone(&delay_us);
        std::thread::spawn(move || {
            let setup = (|| -> Result<TcpListener, String> {
                let file = std::fs::File::open(&ns_path).map_err(|e| format!("{ns_path}: {e}"))?;
                nix::sched::setns(file, nix::sched::CloneFlags::CLONE_NEWNET)
                    .map_err(|e| format!("setns {ns_path}: {e}"))?;
                TcpListener::bind("127.0.0.1:0").map_err(|e| format!("relay bind: {e}"))
            })();
            let listener = match setup {
                Ok(l) => l,
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            };
            let port = listener.local_addr().map(|a| a.port()).unwrap_or(0);
            let _ = tx.send(Ok(port));
            // Threads spawned from here inherit this thread's network namespace.
            for inbound in listener.incoming().flatten() {
                let Ok(outbound) = TcpStream::connect(&upstream) else {
                    continue;
                };
                let _ = inbound.set_nodelay(true);
                let _ = outbound.set_nodelay(true);
                for (from, to) in [
                    (inbound.try_clone(), outbound.try_clone()),
                    (outbound.try_clone(), inbound.try_clone()),
                ] {
                    if let (Ok(from), Ok(to)) = (from, to) {
                        pipe(from, to, Arc::clone(&delay));
                    }
                }
            }
        });
        let port = rx
            .recv_timeout(Duration::from_secs(5))
            .map_err(|e| format!("relay did not start: {e}"))??;
        Ok(DelayRelay { port, delay_us })
    }

    pub fn set_delay(&self, delay: Duration) {
        self.delay_us
            .store(delay.as_micros() as u64, Ordering::Relaxed);
    }
}

/// One direction: a reader stamps each chunk with its release time, a writer sends it then.
fn pipe(mut from: TcpStream, mut to: TcpStream, delay_us: Arc<AtomicU64>) {
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            match from.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    let due =
                        Instant::now() + Duration::from_micros(delay_us.load(Ordering::Relaxed));
                    if tx.send((due, buf[..n].to_vec())).is_err() {
                        break;
                    }
                }
            }
        }
        let _ = from.shutdown(std::net::Shutdown::Both);
    });
    std::thread::spawn(move || {
        while let Ok((due, chunk)) = rx.recv() {
            let wait = due.saturating_duration_since(Instant::now());
            if !wait.is_zero() {
                std::thread::sleep(wait);
            }
            if to.write_all(&chunk).is_err() {
                break;
            }
        }
        let _ = to.shutdown(std::net::Shutdown::Both);
    });
}
