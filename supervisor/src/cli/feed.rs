//! `pantograph pause`, `resume` and `override 50%`: the feed of the moving path, changed by a
//! ramp along the path that keeps every limit.

use anyhow::{bail, Result};
use panto_protocol::TrajectoryCommand;

use super::BusArgs;

#[derive(Debug, Clone, clap::Args)]
pub struct OverrideArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The share of the path's timed feed, e.g. 50% (at most 100%: it is timed at the limits).
    #[arg(value_parser = parse_share)]
    share: f64,
}

/// `50%` (or `0.5`) as a share in (0, 1].
fn parse_share(text: &str) -> Result<f64, String> {
    let share = match text.strip_suffix('%') {
        Some(percent) => percent.trim().parse::<f64>().map(|p| p / 100.0),
        None => text.trim().parse::<f64>(),
    }
    .map_err(|e| format!("{text:?}: a share such as 50% ({e})"))?;
    if share.is_nan() || share <= 0.0 || share > 1.0 {
        return Err(format!("{text:?}: between 0 % (excluded) and 100 %"));
    }
    Ok(share)
}

fn send(bus: &BusArgs, command: TrajectoryCommand, what: &str) -> Result<()> {
    let ack = bus.client()?.trajectory(command)?;
    if !ack.accepted {
        bail!("{what} refused: {}", ack.reason);
    }
    Ok(())
}

pub fn pause(args: BusArgs) -> Result<()> {
    send(&args, TrajectoryCommand::Pause, "pause")?;
    println!("pausing: the path decelerates along itself to rest (`pantograph resume` goes on)");
    Ok(())
}

pub fn resume(args: BusArgs) -> Result<()> {
    send(&args, TrajectoryCommand::Resume, "resume")?;
    println!("resuming");
    Ok(())
}

pub fn run_override(args: OverrideArgs) -> Result<()> {
    send(
        &args.bus,
        TrajectoryCommand::FeedOverride { share: args.share },
        "override",
    )?;
    println!("feed at {:.0} % of the path's timing", args.share * 100.0);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_share_is_a_percentage_or_a_fraction_in_range() {
        assert_eq!(parse_share("50%"), Ok(0.5));
        assert_eq!(parse_share("100%"), Ok(1.0));
        assert_eq!(parse_share("0.25"), Ok(0.25));
        for bad in ["0%", "150%", "-5%", "half", "nan%"] {
            assert!(parse_share(bad).is_err(), "{bad}");
        }
    }
}
