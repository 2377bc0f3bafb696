//! A secured deployment as a user builds one: `pantograph certs` and `pantograph acl` from the
//! manifests, zenohd over QUIC with the generated access control, and sessions that present one
//! identity each.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::{binary, deploy_dir, Reaped};

/// Runs `pantograph` in `dir` and panics with its stderr when it fails; returns its stdout.
pub fn pantograph_in(dir: &Path, args: &[&str]) -> String {
    let out = Command::new(binary("pantograph"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("pantograph: {e}"));
    assert!(
        out.status.success(),
        "pantograph {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `--manifest m` for each manifest.
fn manifest_args<'a>(manifests: &'a [&'a str]) -> Vec<&'a str> {
    manifests.iter().flat_map(|m| ["--manifest", m]).collect()
}

/// `pantograph certs` for `manifests` (relative to `dir`) into `dir/<out>`.
pub fn certs(dir: &Path, manifests: &[&str], out: &str) {
    let mut args = vec!["certs"];
    args.extend(manifest_args(manifests));
    args.extend(["--out", out]);
    pantograph_in(dir, &args);
}

/// Writes `dir/<config>`: the shipped TLS router with the access control `pantograph acl`
/// generates for `manifests`, and the router's files in `dir/router/` (from the certificates
/// folder of `router_host`), where that configuration names them.
pub fn acl_router(dir: &Path, manifests: &[&str], certs: &str, router_host: &str, config: &str) {
    let mut args = vec!["acl"];
    args.extend(manifest_args(manifests));
    let base = deploy_dir().join("zenoh/tls/router.json5");
    let base = base.display().to_string();
    args.extend(["--router-config", &base]);
    let text = pantograph_in(dir, &args);
    std::fs::write(dir.join(config), text).unwrap_or_else(|e| panic!("{config}: {e}"));
    copy_identity(dir, &format!("{certs}/{router_host}"), "router", "router");
}

/// Copies `ca.pem` and `<identity>.{pem,key}` from `dir/<from>` into `dir/<to>/`.
pub fn copy_identity(dir: &Path, from: &str, identity: &str, to: &str) {
    let to = dir.join(to);
    std::fs::create_dir_all(&to).unwrap_or_else(|e| panic!("{}: {e}", to.display()));
    for file in [
        "ca.pem".to_string(),
        format!("{identity}.pem"),
        format!("{identity}.key"),
    ] {
        std::fs::copy(dir.join(from).join(&file), to.join(&file))
            .unwrap_or_else(|e| panic!("{from}/{file}: {e}"));
    }
}

/// A free UDP port of loopback (QUIC's).
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("no free port: {e}"))
}

/// zenohd with `config` (relative to `dir`) listening on `listen`, its log in `dir/<log>`.
pub fn router(
    zenohd: &Path,
    dir: &Path,
    config: &str,
    listen: &str,
    log: &str,
    filter: &str,
) -> Reaped {
    spawn_logged(
        zenohd,
        &["-c", config, "-l", listen],
        dir,
        &[("RUST_LOG", filter)],
        log,
    )
}

/// Starts `program` in `dir` with its output in `dir/<log>`.
pub fn spawn_logged(
    program: &Path,
    args: &[&str],
    dir: &Path,
    envs: &[(&str, &str)],
    log: &str,
) -> Reaped {
    let file = std::fs::File::create(dir.join(log)).unwrap_or_else(|e| panic!("{log}: {e}"));
    let err = file.try_clone().unwrap_or_else(|e| panic!("{log}: {e}"));
    let mut cmd = Command::new(program);
    cmd.args(args).current_dir(dir).stdout(file).stderr(err);
    for (k, v) in envs {
        cmd.env(k, v);
    }
    Reaped::new(
        cmd.spawn()
            .unwrap_or_else(|e| panic!("{}: {e}", program.display())),
    )
}

/// A client session of the router at `endpoint` presenting `identity` of the certificates
/// folder `dir`.
pub fn session(dir: PathBuf, identity: &str, endpoint: &str) -> panto_bus::Bus {
    panto_bus::Bus::open(&panto_bus::BusOptions {
        mode: Some("client".into()),
        connect: vec![endpoint.to_string()],
        tls: Some(panto_bus::TlsIdentity {
            dir,
            name: identity.to_string(),
        }),
        ..Default::default()
    })
    .unwrap_or_else(|e| panic!("{identity}'s session: {e}"))
}

/// Waits (bounded) for an agent's ready line in `log`.
pub fn wait_agent_ready(log: &Path) {
    crate::wait_for(
        &format!("the agent's ready line in {}", log.display()),
        std::time::Duration::from_secs(30),
        || std::fs::read_to_string(log).is_ok_and(|l| l.contains("ready on panto/@agent/")),
    );
}
