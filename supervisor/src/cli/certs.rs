//! `pantograph certs --manifest F --out DIR`: the deployment's CA and one certificate per
//! identity of the manifests (see [`panto_supervisor::certs`]).

use std::path::PathBuf;

use anyhow::Result;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Launch manifest (repeatable: robots that share one router and one CA).
    #[arg(long, value_name = "FILE", required = true)]
    manifest: Vec<PathBuf>,
    /// Folder to write: ca/ (the CA's key: keep it on this machine) and one folder per host
    /// (copy each to its host only).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let ids = super::identities(&args.manifest)?;
    let written = panto_supervisor::certs::write_all(&ids, &args.out)?;
    println!(
        "{} {} (its key stays on this machine)",
        if written.new_ca {
            "CA written to"
        } else {
            "CA reused from"
        },
        written.ca.display()
    );
    for (host, names) in &written.hosts {
        println!(
            "  {}/  ca.pem {}",
            args.out.join(host).display(),
            names.join(" ")
        );
    }
    let names: Vec<&str> = ids.router_names.iter().map(String::as_str).collect();
    println!("router certificate valid for: {}", names.join(", "));
    println!("copy each host's folder to that host only (keys are 0600, folders 0700)");
    Ok(())
}
