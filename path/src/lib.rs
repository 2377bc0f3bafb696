//! Paths for the pantograph: what a user asks for (a point-to-point move, a line, an arc, a
//! blended polyline, a Lissajous figure, a raster scan, a G-code program, a CSV of
//! waypoints), timed within the robot's limits and checked sample by sample before anything
//! moves.
//!
//! - [`geometry`]: lines, arcs, spirals and Lissajous pieces; corners blended by tangent arcs.
//! - [`topp`]: time-optimal path parameterisation by reachability analysis (TOPP-RA).
//! - [`timing`]: the limits as TOPP-RA constraints on the nominal model, jerk by smoothing.
//! - [`ptp`]: the point-to-point move (Ruckig, phase-synchronised).
//! - [`limits`]: the check of every sample against the workspace and every limit.
//! - [`plan`]: a program of contours, rapids and dwells timed into one [`TimedPath`].
//! - [`shapes`], [`gcode`], [`waypoints`]: the readers.
//!
//! Sans-I/O: the readers take text, the planner returns samples.

pub mod gcode;
pub mod geometry;
pub mod limits;
pub mod plan;
pub mod ptp;
pub mod shapes;
pub mod timing;
pub mod topp;
pub mod waypoints;

pub use limits::{Peaks, Robot, Violation};
pub use panto_protocol::PathPoint;
pub use plan::{time, Program, Report, Step, TimedPath, PATH_PERIOD_S};

/// How a file is read ([`read_file`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReadOptions {
    /// Corner blending tolerance (a G-code program's G64 P overrides it).
    pub tolerance_m: f64,
    /// G-code: accept tool words and ignore them.
    pub ignore_tool_words: bool,
}

/// A program from a file's text, by its name's extension: `.csv` waypoints, otherwise G-code
/// (`.ngc`, `.nc`, `.gcode`, `.tap`, ...). `from` is where the robot is when it starts.
pub fn read_file(
    name: &str,
    text: &str,
    options: &ReadOptions,
    from: nalgebra::Vector2<f64>,
) -> Result<Program, PathError> {
    if name.to_ascii_lowercase().ends_with(".csv") {
        waypoints::read(text, options.tolerance_m)
    } else {
        gcode::read(
            text,
            &gcode::Options {
                tolerance_m: options.tolerance_m,
                ignore_tool_words: options.ignore_tool_words,
            },
            from,
        )
    }
}

/// Why a path is refused, in one line naming the line of its file where there is one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    /// A file's line that cannot be read or run.
    #[error("line {line}: {reason}")]
    Line { line: u32, reason: String },
    /// A point of the path the robot cannot reach or follow.
    #[error("{}{reason}", if *line > 0 { format!("line {line}: ") } else { String::new() })]
    Point { line: u32, reason: String },
    /// A path that cannot be timed within the limits.
    #[error("{0}")]
    Timing(String),
}
