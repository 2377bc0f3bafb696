//! Helpers for the end-to-end tests: where the binaries are, temporary configurations, and
//! child processes that are always reaped.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use panto_model::Config;

pub mod netns;
pub mod secure;
pub mod stack;

/// The directory cargo put the workspace binaries in (target/<profile>), found from the
/// running test executable (target/<profile>/deps/<test>).
pub fn bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("PANTOGRAPH_BIN_DIR") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    exe.parent()
        .and_then(|deps| deps.parent())
        .map(PathBuf::from)
        .unwrap_or_default()
}

static MACHINE: std::sync::RwLock<()> = std::sync::RwLock::new(());

/// For a test that may share the machine with others (lockstep: deterministic whatever the
/// load). Under cargo-nextest every test is a process of its own and this guard is free; under
/// a plain `cargo test`, whose tests are threads of one process, it keeps them off the machine
/// while an [`alone`] test runs.
pub fn side_by_side() -> std::sync::RwLockReadGuard<'static, ()> {
    MACHINE
        .read()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// For a test that needs a quiet machine (realtime stepping, the bench). cargo-nextest runs
/// such a test alone (`.config/nextest.toml`: its name says `realtime`, or it is in `bench::`);
/// under a plain `cargo test` this guard does the same.
pub fn alone() -> std::sync::RwLockWriteGuard<'static, ()> {
    MACHINE
        .write()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Path of a workspace binary, checked to exist.
pub fn binary(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.is_file(),
        "{} missing: build the binaries with the test command of the README first",
        path.display()
    );
    path
}

/// The default configuration with `turns` turns per circle, written to a temporary file.
pub fn config_file(tag: &str, turns: f64) -> (Config, PathBuf) {
    let mut config = Config::default_config().unwrap_or_else(|e| panic!("default config: {e}"));
    config.trajectory.turns = turns;
    let dir = std::env::temp_dir().join(format!("panto-e2e-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let path = dir.join("robot.toml");
    std::fs::write(&path, toml::to_string(&config).unwrap_or_default())
        .unwrap_or_else(|e| panic!("{e}"));
    (config, path)
}

/// Runs `pantograph` with `args` (bounded by `timeout`) and returns its output.
pub fn pantograph(args: &[&str], timeout: Duration) -> Output {
    let child = Command::new(binary("pantograph"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("pantograph: {e}"));
    wait_output(child, timeout)
}

/// Waits (bounded) for a child with piped output to exit; kills it and panics after
/// `timeout`, with what it printed on stderr.
pub fn wait_output(mut child: Child, timeout: Duration) -> Output {
    let exited = panto_runtime::process::wait_until(timeout, || child.try_wait().ok().flatten());
    if exited.is_none() {
        let _ = child.kill();
        let out = child.wait_with_output().unwrap_or_else(|e| panic!("{e}"));
        panic!(
            "process {} timed out after {timeout:?}; stderr: {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    child.wait_with_output().unwrap_or_else(|e| panic!("{e}"))
}

/// Waits until `done` holds, checking every 20 ms, and panics naming `what` after `within`:
/// the one bounded wait of the suite (no fixed sleeps).
pub fn wait_for(what: &str, within: Duration, mut done: impl FnMut() -> bool) {
    let met = panto_runtime::process::wait_until(within, || done().then_some(()));
    assert!(met.is_some(), "{what}: not within {within:?}");
}

/// The time given to something that must *not* happen (a refused request moving the plant, a
/// braked plant stepping): a check of absence has no condition to end it early, so it watches
/// for a fixed window. Every wait *for* something is [`wait_for`].
pub fn observation_window(window: Duration) {
    std::thread::sleep(window);
}

/// A child process that is stopped and reaped when dropped (a failing test leaves nothing):
/// SIGTERM first so that a `pantograph up` stops its nodes, SIGKILL after 5 s. The bench and
/// the launcher use the same guard.
pub use panto_runtime::process::ChildGuard as Reaped;

/// True while a process with this pid exists (and is not a zombie).
pub fn process_exists(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !stat
            .split(") ")
            .nth(1)
            .is_some_and(|rest| rest.starts_with('Z')),
        Err(_) => false,
    }
}

/// The zenoh project's router: $PANTOGRAPH_ZENOHD, else the `zenohd` the test command builds
/// beside the node binaries (`-p zenohd`, the version this workspace's lock file pins), else
/// `zenohd` on the PATH or in ~/.cargo/bin.
pub fn zenohd() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("PANTOGRAPH_ZENOHD") {
        return Some(PathBuf::from(p));
    }
    let mut dirs = vec![bin_dir()];
    if let Some(path) = std::env::var_os("PATH") {
        dirs.extend(std::env::split_paths(&path));
    }
    if let Some(home) = std::env::var_os("HOME") {
        dirs.push(PathBuf::from(home).join(".cargo/bin"));
    }
    dirs.into_iter()
        .map(|d| d.join("zenohd"))
        .find(|p| p.is_file())
}

/// What to do when [`zenohd`] finds none.
pub const ZENOHD_MISSING: &str =
    "zenohd not found: the README's test command builds it (`-p zenohd`), or set PANTOGRAPH_ZENOHD";

/// Skips a test that needs something this machine lacks, with a message saying what; fails it
/// instead when PANTOGRAPH_REQUIRE_DEPLOY=1 (set by .ci/run, which installs what is needed).
pub fn skip_or_fail(what: &str) {
    if std::env::var_os("PANTOGRAPH_REQUIRE_DEPLOY").is_some_and(|v| v == "1") {
        panic!("{what} (PANTOGRAPH_REQUIRE_DEPLOY=1)");
    }
    eprintln!("SKIPPED: {what}");
}

/// The repository's deploy/ folder.
pub fn deploy_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

/// Starts `command` with its stdout piped into lines (stderr inherited): the guarded process
/// and the lines as they come.
pub fn spawn_lines(command: &mut Command) -> (Reaped, Receiver<String>) {
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap_or_else(|e| panic!("{command:?}: {e}"));
    let stdout = child.stdout.take().unwrap_or_else(|| panic!("no stdout"));
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (Reaped::new(child), rx)
}

/// Reads `lines` until one satisfies `ready` (returned), for at most `within`.
pub fn wait_line(
    lines: &Receiver<String>,
    what: &str,
    within: Duration,
    mut ready: impl FnMut(&str) -> bool,
) -> String {
    let deadline = Instant::now() + within;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = lines
            .recv_timeout(left)
            .unwrap_or_else(|e| panic!("{what}: not printed within {within:?} ({e})"));
        if ready(&line) {
            return line;
        }
    }
}

/// `pantograph up` as a user starts it; returns the process, its endpoint and the node pids.
pub fn start_up(config: &Path) -> (Reaped, String, Vec<u32>) {
    start_up_with(config, &[])
}

/// [`start_up`] with more flags of `up`; returns once it printed its `connect with:` line.
pub fn start_up_with(config: &Path, extra: &[&str]) -> (Reaped, String, Vec<u32>) {
    let endpoint = panto_runtime::process::free_endpoint().unwrap_or_else(|e| panic!("{e}"));
    let (up, lines) = spawn_lines(
        Command::new(binary("pantograph"))
            .args(["up", "--listen", &endpoint, "--config"])
            .arg(config)
            .args(extra),
    );
    let mut pids = Vec::new();
    wait_line(
        &lines,
        "pantograph up's nodes",
        Duration::from_secs(30),
        |line| {
            if let Some(pid) = line.split("pid ").nth(1) {
                pids.push(pid.trim().parse().unwrap_or_else(|e| panic!("{line}: {e}")));
            }
            line.starts_with("connect with:")
        },
    );
    assert_eq!(pids.len(), 3);
    (up, endpoint, pids)
}

/// The JSON a successful command printed on stdout.
pub fn json_of(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

/// Whether python3 can `import modules` (e.g. `"mcap, jsonschema"`). When it cannot, a test
/// fails if the environment variable `require` is set (`.ci/run` sets it after installing
/// them), and otherwise prints why it skips, with `install` (the pip command).
pub fn python_has(modules: &str, require: &str, install: &str) -> bool {
    let has = Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .status()
        .is_ok_and(|s| s.success());
    if !has {
        assert!(
            std::env::var_os(require).is_none(),
            "python3 with {modules} is required here ({require} is set; .ci/run installs it: {install})"
        );
        eprintln!("SKIPPED: python3 cannot import {modules} ({install})");
    }
    has
}
