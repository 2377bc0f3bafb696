//! `pantograph plot`: a recording's last circle or path drawn: reference vs actual path, error,
//! torques and disturbance estimate.

use std::path::PathBuf;

use anyhow::Result;
use panto_recording::{output, plot};

use super::load_config_file;

#[derive(clap::Args)]
pub struct Args {
    /// The recording (.mcap).
    file: PathBuf,
    /// The figure: .png or .svg.
    #[arg(short, long, value_name = "FIG")]
    output: PathBuf,
    /// Size in pixels, WIDTHxHEIGHT.
    #[arg(long, default_value = "900x1200", value_parser = parse_size)]
    size: (u32, u32),
    /// Configuration of the run (PSD resolution, rate); default: the recorded one.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let config = args
        .config
        .map(|path| load_config_file(Some(&path)))
        .transpose()?;
    let trace = output::trace_of_recording(&args.file, config.as_ref())?;
    plot::draw(&[&trace], &args.output, args.size)?;
    println!("{}: {}", args.output.display(), trace.title);
    Ok(())
}

/// `WIDTHxHEIGHT` in pixels, e.g. 1200x900.
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("size {s:?}: expected WIDTHxHEIGHT in pixels, e.g. 1200x900");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.parse().map_err(|_| bad())?, h.parse().map_err(|_| bad())?);
    if !(64..=10_000).contains(&w) || !(64..=10_000).contains(&h) {
        return Err(format!("size {s:?}: each side must be 64 to 10000 pixels"));
    }
    Ok((w, h))
}
