//! `pantograph move` and `pantograph line`: one motion from where the robot is, timed within
//! the limits and run like a path file ([`super::path`]).

use anyhow::Result;
use panto_model::units::parse_point_m;
use panto_path::shapes;

use super::path::MotionArgs;
use super::Common;

#[derive(clap::Args)]
pub struct MoveArgs {
    #[command(flatten)]
    common: Common,
    #[command(flatten)]
    motion: MotionArgs,
    /// Where to, e.g. 20mm,60mm: rest to rest, straight, jerk-limited and time-optimal.
    #[arg(long, value_parser = parse_point_m)]
    to: [f64; 2],
}

#[derive(clap::Args)]
pub struct LineArgs {
    #[command(flatten)]
    common: Common,
    #[command(flatten)]
    motion: MotionArgs,
    /// Where the line ends, e.g. 20mm,60mm: a feed move timed along its length.
    #[arg(long, value_parser = parse_point_m)]
    to: [f64; 2],
}

pub fn run_move(args: MoveArgs) -> Result<()> {
    let config = args.motion.config(&args.common)?;
    let to = args.to.into();
    let name = format!("move to {:.3},{:.3} mm", args.to[0] * 1e3, args.to[1] * 1e3);
    args.motion.run(&args.common, &config, &name, |_| {
        Ok(shapes::point_to_point(to))
    })
}

pub fn run_line(args: LineArgs) -> Result<()> {
    let config = args.motion.config(&args.common)?;
    let to = args.to.into();
    let name = format!("line to {:.3},{:.3} mm", args.to[0] * 1e3, args.to[1] * 1e3);
    args.motion.run(&args.common, &config, &name, |from| {
        Ok(shapes::line(from, to))
    })
}
