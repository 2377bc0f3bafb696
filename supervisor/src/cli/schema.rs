//! `pantograph schema [NAME]`: the JSON Schema of every message and request (docs/protocol.md
//! describes their bytes), the same schemas the recordings carry.

use anyhow::{bail, Result};

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// One message or request by its name (`Sensors`, `TrajectoryRequest`, ...); without it,
    /// every one, as a JSON object by name.
    name: Option<String>,
    /// Only the names, one a line.
    #[arg(long, conflicts_with = "name")]
    list: bool,
}

pub fn run(args: Args) -> Result<()> {
    let all = panto_recording::schema::every_message();
    if args.list {
        for (name, _) in &all {
            println!("{name}");
        }
        return Ok(());
    }
    let Some(wanted) = args.name else {
        let mut object = serde_json::Map::new();
        for (name, schema) in all {
            object.insert(name.to_string(), serde_json::from_slice(&schema)?);
        }
        println!("{}", serde_json::to_string_pretty(&object)?);
        return Ok(());
    };
    match all.iter().find(|(name, _)| *name == wanted) {
        Some((_, schema)) => {
            let value: serde_json::Value = serde_json::from_slice(schema)?;
            println!("{}", serde_json::to_string_pretty(&value)?);
            Ok(())
        }
        None => {
            let names: Vec<&str> = all.iter().map(|(name, _)| *name).collect();
            bail!("no message {wanted:?}; one of {}", names.join(", "))
        }
    }
}
