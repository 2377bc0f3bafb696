//! The shape of a path, apart from its timing: lines and arcs joined end to end, with the
//! corners between lines blended by tangent arcs within a tolerance.
//!
//! A [`Contour`] is parameterised by σ, its length along the path: the arc length for lines and
//! arcs, for spirals and Lissajous pieces σ proportional to the curve's own parameter over each
//! piece (|dp/dσ| is then 1 on average, not at every point; the timing uses |dp/dσ| as it is).
//! [`Contour::at`] gives the point, dp/dσ and d²p/dσ².

use std::f64::consts::PI;

use nalgebra::Vector2;

/// Tangents closer than this (rad) are continuous: no blend, no stop.
pub const TANGENT_CONTINUOUS_RAD: f64 = 1e-4;

/// A corner sharper than this (rad of turning) is not blended: the path stops there.
const REVERSAL_RAD: f64 = PI - 1e-3;

/// One piece of a contour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Segment {
    Line {
        from: Vector2<f64>,
        to: Vector2<f64>,
    },
    /// From `center + r0·e(start)` turning by `sweep` (rad, > 0 counter-clockwise) to
    /// `center + r1·e(start + sweep)`; r0 ≠ r1 is a spiral whose radius changes linearly
    /// with the angle (an arc whose end radius differs from its start radius by the
    /// tolerance a G-code program may have, followed as LinuxCNC does).
    Arc {
        center: Vector2<f64>,
        r0: f64,
        r1: f64,
        start: f64,
        sweep: f64,
    },
    /// A piece of the Lissajous figure p(θ) = center + (ax·sin(fx·θ + φ), ay·sin(fy·θ)),
    /// θ from `from` to `to`.
    Lissajous {
        center: Vector2<f64>,
        amplitude: [f64; 2],
        frequency: [f64; 2],
        phase: f64,
        from: f64,
        to: f64,
    },
}

/// Point, first and second derivative along a segment or a contour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Local {
    pub p: Vector2<f64>,
    pub dp: Vector2<f64>,
    pub ddp: Vector2<f64>,
}

fn unit(angle: f64) -> Vector2<f64> {
    let (s, c) = angle.sin_cos();
    Vector2::new(c, s)
}

impl Segment {
    /// A circular arc from `from` about `center`, turning by `sweep`.
    pub fn arc(center: Vector2<f64>, from: Vector2<f64>, sweep: f64) -> Segment {
        let d = from - center;
        let r = d.norm();
        Segment::Arc {
            center,
            r0: r,
            r1: r,
            start: d[1].atan2(d[0]),
            sweep,
        }
    }

    /// Arc length (for a spiral, by 16-point Gauss-Legendre over the angle: exact to well
    /// below a nanometre for the radius changes a program may have).
    pub fn length(&self) -> f64 {
        match *self {
            Segment::Line { from, to } => (to - from).norm(),
            Segment::Arc { r0, r1, sweep, .. } => {
                if r0 == r1 {
                    return r0 * sweep.abs();
                }
                let (dr, w) = (r1 - r0, sweep.abs());
                gauss16(|u| (dr * dr + (r0 + dr * u).powi(2) * w * w).sqrt())
            }
            // Over 64 pieces: σ need not be the exact arc length, only proportional to θ.
            Segment::Lissajous { .. } => (0..64)
                .map(|k| gauss16(|u| self.at_fraction((f64::from(k) + u) / 64.0).dp.norm()) / 64.0)
                .sum(),
        }
    }

    pub fn start(&self) -> Vector2<f64> {
        self.at_fraction(0.0).p
    }

    pub fn end(&self) -> Vector2<f64> {
        self.at_fraction(1.0).p
    }

    /// Point and derivatives with respect to the fraction u ∈ [0, 1] of the segment.
    fn at_fraction(&self, u: f64) -> Local {
        match *self {
            Segment::Line { from, to } => Local {
                p: from + (to - from) * u,
                dp: to - from,
                ddp: Vector2::zeros(),
            },
            Segment::Arc {
                center,
                r0,
                r1,
                start,
                sweep,
            } => {
                let (r, dr) = (r0 + (r1 - r0) * u, r1 - r0);
                let radial = unit(start + sweep * u);
                let normal = Vector2::new(-radial[1], radial[0]);
                Local {
                    p: center + r * radial,
                    dp: dr * radial + r * sweep * normal,
                    ddp: 2.0 * dr * sweep * normal - r * sweep * sweep * radial,
                }
            }
            Segment::Lissajous {
                center,
                amplitude: [ax, ay],
                frequency: [fx, fy],
                phase,
                from,
                to,
            } => {
                let (w, theta) = (to - from, from + (to - from) * u);
                let (sx, cx) = (fx * theta + phase).sin_cos();
                let (sy, cy) = (fy * theta).sin_cos();
                Local {
                    p: center + Vector2::new(ax * sx, ay * sy),
                    dp: Vector2::new(ax * fx * cx, ay * fy * cy) * w,
                    ddp: Vector2::new(-ax * fx * fx * sx, -ay * fy * fy * sy) * (w * w),
                }
            }
        }
    }

    /// Point and derivatives with respect to σ ∈ [0, length] (σ = u·length).
    pub fn at(&self, sigma: f64, length: f64) -> Local {
        if length <= 0.0 {
            return Local {
                p: self.start(),
                dp: Vector2::zeros(),
                ddp: Vector2::zeros(),
            };
        }
        let f = self.at_fraction((sigma / length).clamp(0.0, 1.0));
        Local {
            p: f.p,
            dp: f.dp / length,
            ddp: f.ddp / (length * length),
        }
    }

    /// Unit tangent at the start and at the end.
    pub fn tangents(&self) -> (Vector2<f64>, Vector2<f64>) {
        let dir = |d: Vector2<f64>| d / d.norm().max(f64::MIN_POSITIVE);
        (dir(self.at_fraction(0.0).dp), dir(self.at_fraction(1.0).dp))
    }

    /// The segment's curvature radius (∞ for a line): how finely the timing must sample it.
    pub fn radius(&self) -> f64 {
        match *self {
            Segment::Line { .. } => f64::INFINITY,
            Segment::Arc { r0, r1, .. } => r0.min(r1),
            // The tightest curvature of a Lissajous piece, bounded below by its sampling.
            Segment::Lissajous { .. } => (0..=RADIUS_SAMPLES)
                .map(|k| {
                    let l = self.at_fraction(f64::from(k) / f64::from(RADIUS_SAMPLES));
                    let (d, dd) = (l.dp.norm(), l.ddp);
                    let cross = (l.dp[0] * dd[1] - l.dp[1] * dd[0]).abs();
                    if cross > 0.0 {
                        d * d * d / cross
                    } else {
                        f64::INFINITY
                    }
                })
                .fold(f64::INFINITY, f64::min),
        }
    }
}

/// Samples of a Lissajous segment for its tightest curvature.
const RADIUS_SAMPLES: u32 = 512;

/// ∫₀¹ f by 16-point Gauss-Legendre.
fn gauss16(f: impl Fn(f64) -> f64) -> f64 {
    const X: [f64; 8] = [
        0.095_012_509_837_637_44,
        0.281_603_550_779_258_9,
        0.458_016_777_657_227_4,
        0.617_876_244_402_643_8,
        0.755_404_408_355_003,
        0.865_631_202_387_831_8,
        0.944_575_023_073_232_6,
        0.989_400_934_991_649_9,
    ];
    const W: [f64; 8] = [
        0.189_450_610_455_068_5,
        0.182_603_415_044_923_6,
        0.169_156_519_395_002_5,
        0.149_595_988_816_576_7,
        0.124_628_971_255_533_9,
        0.095_158_511_682_492_8,
        0.062_253_523_938_647_9,
        0.027_152_459_411_754_1,
    ];
    X.iter()
        .zip(W)
        .map(|(x, w)| w * (f(0.5 + 0.5 * x) + f(0.5 - 0.5 * x)))
        .sum::<f64>()
        * 0.5
}

/// Where a piece of a contour comes from, for progress and refusals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Origin {
    /// Line in the source file (1-based), 0 when the path was not read from a file.
    pub line: u32,
}

/// Lines and arcs joined end to end, tangent-continuous: timed as one motion from rest to rest.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Contour {
    segments: Vec<Segment>,
    lengths: Vec<f64>,
    /// Arc length at each segment's start; the last entry is the total.
    starts: Vec<f64>,
    origins: Vec<Origin>,
    /// Feed ceiling of each segment (m/s; ∞: only the limits).
    feeds: Vec<f64>,
}

impl Contour {
    pub fn new() -> Contour {
        Contour {
            starts: vec![0.0],
            ..Contour::default()
        }
    }

    /// Appends a segment (of non-zero length; a zero-length one is dropped).
    pub fn push(&mut self, segment: Segment, origin: Origin, feed_m_s: f64) {
        let length = segment.length();
        if length.is_nan() || length <= 0.0 {
            return;
        }
        if self.starts.is_empty() {
            self.starts.push(0.0);
        }
        self.segments.push(segment);
        self.lengths.push(length);
        self.origins.push(origin);
        self.feeds.push(feed_m_s);
        let total = self.length() + length;
        self.starts.push(total);
    }

    pub fn is_empty(&self) -> bool {
        self.segments.is_empty()
    }

    pub fn length(&self) -> f64 {
        self.starts.last().copied().unwrap_or(0.0)
    }

    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    pub fn start(&self) -> Option<Vector2<f64>> {
        self.segments.first().map(Segment::start)
    }

    pub fn end(&self) -> Option<Vector2<f64>> {
        self.segments.last().map(Segment::end)
    }

    /// The segment at arc length σ (the last one past the end).
    pub fn index_at(&self, sigma: f64) -> usize {
        let n = self.segments.len();
        let i = self.starts.partition_point(|&s| s <= sigma);
        i.saturating_sub(1).min(n.saturating_sub(1))
    }

    /// Point and derivatives at arc length σ from the start, in segment `i` (from
    /// [`Self::index_at`]).
    pub fn at_in(&self, i: usize, sigma: f64) -> Local {
        self.segments[i].at(sigma - self.starts[i], self.lengths[i])
    }

    pub fn at(&self, sigma: f64) -> Local {
        self.at_in(self.index_at(sigma), sigma)
    }

    pub fn origin(&self, i: usize) -> Origin {
        self.origins[i]
    }

    pub fn feed(&self, i: usize) -> f64 {
        self.feeds[i]
    }

    /// Arc length at the start of segment `i` and the segment's length.
    pub fn span(&self, i: usize) -> (f64, f64) {
        (self.starts[i], self.lengths[i])
    }
}

/// One move of a path before its corners are resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    pub segment: Segment,
    pub origin: Origin,
    pub feed_m_s: f64,
}

/// Splits moves into tangent-continuous contours, blending corners between two lines by a
/// tangent arc that passes within `tolerance_m` of the corner (its tangent points at most half
/// way along either line). A corner at an arc, a reversal, or any corner when the tolerance is
/// 0 is an exact stop: the contour ends there and the next one starts from rest.
pub fn contours(moves: &[Move], tolerance_m: f64) -> Vec<Contour> {
    let mut out = Vec::new();
    let mut current = Contour::new();
    // The segment still to be pushed: its start may be moved back by the next corner's blend.
    let mut pending: Option<Move> = None;
    for &next in moves {
        if next.segment.length().is_nan() || next.segment.length() <= 0.0 {
            continue;
        }
        let Some(mut prev) = pending.take() else {
            pending = Some(next);
            continue;
        };
        let (_, t_out) = prev.segment.tangents();
        let (t_in, _) = next.segment.tangents();
        let turn = t_out.dot(&t_in).clamp(-1.0, 1.0).acos();
        if turn <= TANGENT_CONTINUOUS_RAD {
            current.push(prev.segment, prev.origin, prev.feed_m_s);
            pending = Some(next);
            continue;
        }
        let blended = match (prev.segment, next.segment) {
            (
                Segment::Line {
                    from: a,
                    to: corner,
                },
                Segment::Line { to: b, .. },
            ) if tolerance_m > 0.0 && turn < REVERSAL_RAD => blend(a, corner, b, turn, tolerance_m),
            _ => None,
        };
        match blended {
            Some((end_prev, arc, start_next)) => {
                if let Segment::Line { from, .. } = prev.segment {
                    prev.segment = Segment::Line { from, to: end_prev };
                }
                current.push(prev.segment, prev.origin, prev.feed_m_s);
                // The blend belongs to the move it leads into, at the slower feed of the two.
                current.push(arc, next.origin, prev.feed_m_s.min(next.feed_m_s));
                let mut next = next;
                if let Segment::Line { to, .. } = next.segment {
                    next.segment = Segment::Line {
                        from: start_next,
                        to,
                    };
                }
                pending = Some(next);
            }
            None => {
                current.push(prev.segment, prev.origin, prev.feed_m_s);
                out.push(std::mem::replace(&mut current, Contour::new()));
                pending = Some(next);
            }
        }
    }
    if let Some(last) = pending {
        current.push(last.segment, last.origin, last.feed_m_s);
    }
    if !current.is_empty() {
        out.push(current);
    }
    out
}

/// The tangent arc at the corner a → corner → b (turning by `turn`): the end of the first
/// line, the arc, the start of the second line.
fn blend(
    a: Vector2<f64>,
    corner: Vector2<f64>,
    b: Vector2<f64>,
    turn: f64,
    tolerance_m: f64,
) -> Option<(Vector2<f64>, Segment, Vector2<f64>)> {
    let (d1, d2) = ((corner - a).normalize(), (b - corner).normalize());
    let half = 0.5 * turn;
    // The arc's midpoint lies r·(1/cos(θ/2) − 1) from the corner.
    let mut radius = tolerance_m / (1.0 / half.cos() - 1.0);
    let mut reach = radius * half.tan();
    let room = 0.5 * (corner - a).norm().min((b - corner).norm());
    if reach > room {
        reach = room;
        radius = reach / half.tan();
    }
    if radius.is_nan() || radius <= 1e-9 {
        return None;
    }
    let side = if d1[0] * d2[1] - d1[1] * d2[0] > 0.0 {
        1.0
    } else {
        -1.0
    };
    let tangent_in = corner - d1 * reach;
    let normal = side * Vector2::new(-d1[1], d1[0]);
    let center = tangent_in + normal * radius;
    let arc = Segment::arc(center, tangent_in, side * turn);
    Some((tangent_in, arc, corner + d2 * reach))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(a: [f64; 2], b: [f64; 2]) -> Move {
        Move {
            segment: Segment::Line {
                from: Vector2::from(a),
                to: Vector2::from(b),
            },
            origin: Origin::default(),
            feed_m_s: f64::INFINITY,
        }
    }

    #[test]
    fn derivatives_are_those_of_the_point() {
        let spiral = Segment::Arc {
            center: Vector2::new(0.01, 0.06),
            r0: 2e-3,
            r1: 2.002e-3,
            start: 0.3,
            sweep: -4.0,
        };
        let len = spiral.length();
        let h = 1e-7;
        for k in 1..10 {
            let s = len * f64::from(k) / 10.0;
            let (m, c, p) = (
                spiral.at(s - h, len),
                spiral.at(s, len),
                spiral.at(s + h, len),
            );
            assert!(((p.p - m.p) / (2.0 * h) - c.dp).norm() < 1e-7);
            assert!(((p.dp - m.dp) / (2.0 * h) - c.ddp).norm() < 1e-3);
            // σ is the arc length: |dp/dσ| = 1 to the spiral's slope.
            assert!((c.dp.norm() - 1.0).abs() < 1e-3, "{}", c.dp.norm());
        }
        let arc = Segment::arc(Vector2::zeros(), Vector2::new(1.0, 0.0), PI);
        assert!((arc.length() - PI).abs() < 1e-15);
        assert!((arc.end() - Vector2::new(-1.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn a_square_is_one_contour_whose_corners_pass_within_the_tolerance() {
        let (a, b, c, d) = ([0.0, 0.0], [0.01, 0.0], [0.01, 0.01], [0.0, 0.01]);
        let moves = [line(a, b), line(b, c), line(c, d), line(d, a)];
        let contours = contours(&moves, 0.2e-3);
        assert_eq!(contours.len(), 1);
        let contour = &contours[0];
        assert_eq!(contour.segments().len(), 7);
        // Tangent-continuous throughout; the closest approach to each corner is the tolerance.
        let n = 20_000;
        let mut closest = [f64::INFINITY; 2];
        for k in 0..=n {
            let s = contour.length() * f64::from(k) / f64::from(n);
            let l = contour.at(s);
            assert!((l.dp.norm() - 1.0).abs() < 1e-9);
            closest[0] = closest[0].min((l.p - Vector2::from(b)).norm());
            closest[1] = closest[1].min((l.p - Vector2::from(c)).norm());
        }
        for d in closest {
            assert!((d - 0.2e-3).abs() < 1e-6, "{d}");
        }
        // Without a tolerance every corner is a stop.
        assert_eq!(super::contours(&moves, 0.0).len(), 4);
        // A reversal is a stop whatever the tolerance.
        assert_eq!(super::contours(&[line(a, b), line(b, a)], 1e-3).len(), 2);
    }
}
