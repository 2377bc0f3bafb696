//! `pantograph acl --manifest F [--json] [--router-config BASE]`: the router's access control
//! for the manifests' identities (see [`panto_supervisor::acl`]).

use std::path::PathBuf;

use anyhow::{anyhow, Context, Result};

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Launch manifest (repeatable: robots that share one router).
    #[arg(long, value_name = "FILE", required = true)]
    manifest: Vec<PathBuf>,
    /// Print the access_control section alone as JSON (for zenohd's
    /// `--cfg "access_control:$(pantograph acl ... --json)"`).
    #[arg(long, conflicts_with = "router_config")]
    json: bool,
    /// Print this router configuration (JSON5, without access control of its own) with the
    /// section in it: a whole configuration for zenohd -c.
    #[arg(long, value_name = "FILE")]
    router_config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let ids = super::identities(&args.manifest)?;
    let sources: Vec<String> = args
        .manifest
        .iter()
        .map(|m| {
            m.file_name().map_or_else(
                || m.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            )
        })
        .collect();
    if args.json {
        println!("{}", panto_supervisor::acl::access_control(&ids));
    } else if let Some(base) = &args.router_config {
        let text = std::fs::read_to_string(base)
            .with_context(|| format!("--router-config {}", base.display()))?;
        let config = panto_supervisor::acl::router_config(&text, &ids, &sources)
            .map_err(|e| anyhow!("--router-config {}: {e}", base.display()))?;
        print!("{config}");
    } else {
        print!(
            "{}",
            panto_supervisor::acl::access_control_json5(&ids, &sources)
        );
    }
    Ok(())
}
