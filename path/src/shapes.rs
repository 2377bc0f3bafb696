//! Paths a user asks for by shape: a line, an arc, a polyline through waypoints, a rectangle,
//! a Lissajous figure (the figure-eight among them), a raster scan.

use std::f64::consts::{PI, TAU};

use nalgebra::Vector2;

use crate::geometry::{Move, Origin, Segment};
use crate::plan::{Program, Step};

fn feed(segment: Segment, line: u32) -> Move {
    Move {
        segment,
        origin: Origin { line },
        feed_m_s: f64::INFINITY,
    }
}

fn program(moves: Vec<Move>, tolerance_m: f64) -> Program {
    Program {
        start: moves.first().map(|m| m.segment.start()),
        steps: vec![Step::Feed { moves, tolerance_m }],
        notes: Vec::new(),
    }
}

/// A point-to-point move from where the robot is to `to` (Ruckig, jerk-limited).
pub fn point_to_point(to: Vector2<f64>) -> Program {
    Program {
        start: None,
        steps: vec![Step::Move { to, line: 0 }],
        notes: Vec::new(),
    }
}

/// A straight line (timed by TOPP-RA, unlike the point-to-point move's Ruckig profile).
pub fn line(from: Vector2<f64>, to: Vector2<f64>) -> Program {
    program(vec![feed(Segment::Line { from, to }, 0)], 0.0)
}

/// An arc about `center` from `from`, turning by `sweep` (rad, counter-clockwise > 0).
pub fn arc(center: Vector2<f64>, from: Vector2<f64>, sweep: f64) -> Program {
    program(vec![feed(Segment::arc(center, from, sweep), 0)], 0.0)
}

/// Straight lines through the waypoints, each corner blended within `tolerance_m`; the
/// waypoints' `lines` name them in refusals and progress (0: none).
pub fn polyline(points: &[Vector2<f64>], lines: &[u32], tolerance_m: f64) -> Program {
    let moves = points
        .windows(2)
        .enumerate()
        .map(|(i, w)| {
            feed(
                Segment::Line {
                    from: w[0],
                    to: w[1],
                },
                lines.get(i + 1).copied().unwrap_or(0),
            )
        })
        .collect();
    Program {
        start: points.first().copied(),
        ..program(moves, tolerance_m)
    }
}

/// A square of side `side` centred at `center`, started at the middle of its lower side (so that
/// both ends of the closed contour lie on a straight edge), corners blended within
/// `tolerance_m`.
pub fn square(center: Vector2<f64>, side: f64, tolerance_m: f64) -> Program {
    let h = 0.5 * side;
    let c = |x: f64, y: f64| center + Vector2::new(x, y);
    let points = [
        c(0.0, -h),
        c(h, -h),
        c(h, h),
        c(-h, h),
        c(-h, -h),
        c(0.0, -h),
    ];
    polyline(&points, &[], tolerance_m)
}

/// `turns` of the Lissajous figure center + (ax·sin(fx·θ + φ), ay·sin(fy·θ)), θ from 0.
pub fn lissajous(
    center: Vector2<f64>,
    amplitude: [f64; 2],
    frequency: [f64; 2],
    phase: f64,
    turns: f64,
) -> Program {
    // One segment: its parameter is proportional to θ, so the velocity is continuous
    // throughout (pieces, each normalised by its own length, would make it jump).
    let moves = vec![feed(
        Segment::Lissajous {
            center,
            amplitude,
            frequency,
            phase,
            from: 0.0,
            to: TAU * turns,
        },
        0,
    )];
    program(moves, 0.0)
}

/// The figure-eight: a 1:2 Lissajous figure `width` wide and `height` high, one turn.
pub fn figure_eight(center: Vector2<f64>, width: f64, height: f64) -> Program {
    lissajous(center, [0.5 * width, 0.5 * height], [1.0, 2.0], 0.0, 1.0)
}

/// A raster scan of `rows` lines `width` long, `pitch` apart, from the lower-left corner
/// `corner`, joined by half-circle turns (tangent-continuous: the scan never stops).
pub fn raster(corner: Vector2<f64>, width: f64, pitch: f64, rows: usize) -> Program {
    let mut moves = Vec::new();
    for row in 0..rows {
        let y = corner[1] + pitch * row as f64;
        let (x0, x1) = if row % 2 == 0 {
            (corner[0], corner[0] + width)
        } else {
            (corner[0] + width, corner[0])
        };
        let (from, to) = (Vector2::new(x0, y), Vector2::new(x1, y));
        moves.push(feed(Segment::Line { from, to }, 0));
        if row + 1 < rows {
            let center = to + Vector2::new(0.0, 0.5 * pitch);
            let sweep = if row % 2 == 0 { PI } else { -PI };
            moves.push(feed(Segment::arc(center, to, sweep), 0));
        }
    }
    program(moves, 0.0)
}
