//! Closed-form kinematics of the five-bar (docs/control.md §1).
//!
//! Active joints A1 = (0, 0) with angle q1 and A4 = (l0, 0) with angle q4, angles from +x, CCW.
//! Elbows B1 = l1·e(q1), B4 = (l0, 0) + l4·e(q4); the end effector P closes the loop with
//! |P − B1| = l2, |P − B4| = l3. θ2, θ3 are the absolute angles of the distal links.
//! The default branch is the paper's: elbows out, end effector above the elbows.

use nalgebra::{Matrix2, RowVector2, Vector2};

use crate::params::Links;

/// e(t) = (cos t, sin t).
#[inline]
pub fn e(t: f64) -> Vector2<f64> {
    Vector2::new(t.cos(), t.sin())
}

/// e(t + δ) from e(t): a rotation by δ, by its Taylor series for the small δ of an integration
/// stage (exact to rounding for |δ| < 0.01 rad) and by `sin_cos` beyond. Below 1e-5 rad (an
/// RK4 stage of the truth turns a joint by 1e-7 on the experiments' circles) the series stops at
/// δ³ and δ²: the next terms are under 5e-22 of the first.
#[inline]
pub fn rotate_unit(e_t: Vector2<f64>, delta: f64) -> Vector2<f64> {
    let (s, c) = if delta.abs() < 1e-5 {
        let d2 = delta * delta;
        (delta * (1.0 + d2 * (-1.0 / 6.0)), 1.0 + d2 * -0.5)
    } else if delta.abs() < 0.01 {
        let d2 = delta * delta;
        (
            delta * (1.0 + d2 * (-1.0 / 6.0 + d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0)))),
            1.0 + d2 * (-0.5 + d2 * (1.0 / 24.0 + d2 * (-1.0 / 720.0 + d2 * (1.0 / 40320.0)))),
        )
    } else {
        delta.sin_cos()
    };
    Vector2::new(e_t[0] * c - e_t[1] * s, e_t[1] * c + e_t[0] * s)
}

/// e(q1), e(q4) turned by the joints' increments `delta`, as [`rotate_unit`] turns each, to the
/// bit. When both increments are in the same tier of its series (|δ| < 1e-5: every RK4 stage
/// of the truth; |δ| < 0.01: a control period's) the two rotations run side by side in the
/// lanes of a `Vector2`, x and y components apart: the same operations in the same order.
#[inline(always)]
pub fn rotate_units(
    e_q1: Vector2<f64>,
    e_q4: Vector2<f64>,
    delta: Vector2<f64>,
) -> (Vector2<f64>, Vector2<f64>) {
    let within = |bound: f64| delta.iter().all(|d| d.abs() < bound);
    let (s, c) = if within(1e-5) {
        let d2 = delta.component_mul(&delta);
        (
            delta.component_mul(&(d2 * (-1.0 / 6.0)).add_scalar(1.0)),
            (d2 * -0.5).add_scalar(1.0),
        )
    } else if within(0.01) {
        let d2 = delta.component_mul(&delta);
        let s = Vector2::repeat(1.0 / 120.0) - d2 * (1.0 / 5040.0);
        let s = d2.component_mul(&s).add_scalar(-1.0 / 6.0);
        let c = d2.component_mul(&(d2 * (1.0 / 40320.0)).add_scalar(-1.0 / 720.0));
        let c = d2.component_mul(&c.add_scalar(1.0 / 24.0)).add_scalar(-0.5);
        (
            delta.component_mul(&d2.component_mul(&s).add_scalar(1.0)),
            d2.component_mul(&c).add_scalar(1.0),
        )
    } else {
        return (rotate_unit(e_q1, delta[0]), rotate_unit(e_q4, delta[1]));
    };
    let (x, y) = (
        Vector2::new(e_q1[0], e_q4[0]),
        Vector2::new(e_q1[1], e_q4[1]),
    );
    let x_new = x.component_mul(&c) - y.component_mul(&s);
    let y_new = y.component_mul(&c) + x.component_mul(&s);
    (
        Vector2::new(x_new[0], y_new[0]),
        Vector2::new(x_new[1], y_new[1]),
    )
}

/// A loop that carries e(q1), e(q4) from step to step by [`rotate_unit`] recomputes them from
/// `sin_cos` this often (the plant's sample, [`CarriedPose`]): each rotation adds a rounding
/// error, and starting afresh bounds what they gather far below 1e-14.
pub const RESYNC_STEPS: u64 = 256;

/// [`e`] for an angle that moves a little from one call to the next (a reference's phase): the
/// last unit vector rotated by the change ([`rotate_unit`]), every [`RESYNC_STEPS`]th new angle
/// from `sin_cos` again; the same angle as the last call gives the last vector again. Equal to
/// `e` to rounding.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CarriedUnit {
    last: Option<(f64, Vector2<f64>)>,
    calls: u64,
}

impl CarriedUnit {
    #[inline]
    pub fn at(&mut self, angle: f64) -> Vector2<f64> {
        match self.last {
            Some((last, unit)) if last == angle => return unit,
            _ => {}
        }
        self.calls += 1;
        let unit = match self.last {
            // Not from or to a non-finite angle.
            Some((last, unit)) if self.calls % RESYNC_STEPS != 0 && (angle - last).is_finite() => {
                rotate_unit(unit, angle - last)
            }
            _ => e(angle),
        };
        self.last = Some((angle, unit));
        unit
    }
}

/// [`forward`] for joint angles that move a little from one call to the next (a sensor read
/// each period, an integrator's state): the unit vectors of the last pose rotated by the change
/// instead of `sin_cos`, every [`RESYNC_STEPS`]th new angle from `sin_cos` again; the same
/// angles as the last call give the last pose again. Equal to `forward` to rounding; any change
/// of angle is allowed (a large one takes `sin_cos` in the rotation).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CarriedPose {
    last: Option<Pose>,
    calls: u64,
}

impl CarriedPose {
    /// The loop closed at `q` on the paper's branch. Always inlined: into the observer's and
    /// the controller's [`crate::isa::Isa`] copies.
    #[inline(always)]
    pub fn at(&mut self, links: &Links, q: Vector2<f64>) -> Result<Pose, KinematicsError> {
        if let Some(last) = self.last.filter(|last| last.q == q) {
            return Ok(last);
        }
        self.calls += 1;
        let pose = match self.last {
            Some(last) if self.calls % RESYNC_STEPS != 0 && q.iter().all(|v| v.is_finite()) => {
                let (e_q1, e_q4) = rotate_units(last.e_q1, last.e_q4, q - last.q);
                close_loop(links, q, e_q1, e_q4, FkBranch::Left)
            }
            _ => forward(links, q),
        };
        self.last = pose.as_ref().ok().copied();
        pose
    }
}

/// Why a kinematic computation has no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinematicsError {
    #[error("non-finite input")]
    NonFinite,
    #[error("the loop cannot close at q = ({q1:.6}, {q4:.6}) rad")]
    LoopOpen { q1: f64, q4: f64 },
    #[error("point ({x:.6}, {y:.6}) m is out of reach of {leg}")]
    Unreachable { x: f64, y: f64, leg: &'static str },
    #[error("singular configuration ({measure} = {value:.3e})")]
    Singular { measure: &'static str, value: f64 },
}

/// Which of the two closures forward kinematics picks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FkBranch {
    /// P to the left of the directed line B1→B4 (the paper's working mode).
    #[default]
    Left,
    Right,
}

/// Which elbow posture inverse kinematics picks for each leg.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IkBranch {
    /// Both elbows pointing away from the base centre (the paper's working mode).
    #[default]
    ElbowsOut,
    ElbowsIn,
}

/// A closed configuration: active angles, end-effector position, and the unit vectors of the
/// four moving links, e(q1), e(q4), e(θ2), e(θ3).
///
/// The unit vectors are what every Jacobian and inertia term needs: with them the model needs
/// no trigonometry beyond the two `sin_cos` of forward kinematics (sin(θ2 − q1) is the cross
/// product of e(q1) and e(θ2), and so on).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub q: Vector2<f64>,
    pub position_m: Vector2<f64>,
    pub e_q1: Vector2<f64>,
    pub e_q4: Vector2<f64>,
    pub e_theta2: Vector2<f64>,
    pub e_theta3: Vector2<f64>,
}

/// a × b = sin(angle of b − angle of a) for unit vectors.
#[inline]
fn cross(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// The unit vector a quarter turn counter-clockwise: perp(e(t)) = e⊥(t).
#[inline]
fn perp(a: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(-a[1], a[0])
}

/// Distances from the three singularities: each sine → 0 at one of them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SingularityMeasures {
    /// sin(θ3 − θ2): distal links collinear (J blows up).
    pub distal_sin: f64,
    /// sin(θ2 − q1): leg 1 stretched or folded (workspace boundary).
    pub leg1_sin: f64,
    /// sin(θ3 − q4): leg 4 stretched or folded.
    pub leg4_sin: f64,
}

impl SingularityMeasures {
    /// The smallest |sin| and which singularity it belongs to.
    pub fn worst(&self) -> (&'static str, f64) {
        [
            (
                "distal links collinear |sin(θ3 − θ2)|",
                self.distal_sin.abs(),
            ),
            ("leg 1 stretched/folded |sin(θ2 − q1)|", self.leg1_sin.abs()),
            ("leg 4 stretched/folded |sin(θ3 − q4)|", self.leg4_sin.abs()),
        ]
        .into_iter()
        .fold(
            ("", f64::INFINITY),
            |acc, m| if m.1 < acc.1 { m } else { acc },
        )
    }
}

/// Rates and velocity-product accelerations (those at q̈ = 0) of one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    /// Ṗ = J q̇.
    pub position_dot: Vector2<f64>,
    pub theta2_dot: f64,
    pub theta3_dot: f64,
    /// J̇ q̇: the end-effector acceleration at q̈ = 0.
    pub position_ddot_vp: Vector2<f64>,
    pub theta2_ddot_vp: f64,
    pub theta3_ddot_vp: f64,
}

/// Forward kinematics on the paper's branch.
#[inline]
pub fn forward(links: &Links, q: Vector2<f64>) -> Result<Pose, KinematicsError> {
    forward_branch(links, q, FkBranch::Left)
}

/// Forward kinematics by circle intersection on the chosen branch.
#[inline]
pub fn forward_branch(
    links: &Links,
    q: Vector2<f64>,
    branch: FkBranch,
) -> Result<Pose, KinematicsError> {
    if !(q[0].is_finite() && q[1].is_finite()) {
        return Err(KinematicsError::NonFinite);
    }
    close_loop(links, q, e(q[0]), e(q[1]), branch)
}

/// [`forward_branch`] given e(q1) and e(q4): the loop closure without trigonometry, for an
/// integrator that carries the unit vectors from one stage to the next.
#[inline]
pub fn close_loop(
    links: &Links,
    q: Vector2<f64>,
    e_q1: Vector2<f64>,
    e_q4: Vector2<f64>,
    branch: FkBranch,
) -> Result<Pose, KinematicsError> {
    let b1 = links.l1_m * e_q1;
    let b4 = Vector2::new(links.l0_m, 0.0) + links.l4_m * e_q4;
    let diff = b4 - b1;
    let d2 = diff.norm_squared();
    let open = KinematicsError::LoopOpen { q1: q[0], q4: q[1] };
    if d2.is_nan() || d2 < 1e-24 {
        return Err(open);
    }
    // P = B1 + a·u + h·u⊥ with u = diff/d, a = (l2² − l3² + d²)/(2d), h² = l2² − a²: written
    // in diff itself, P = B1 + α·diff + β·diff⊥ with α = a/d, β = h/d, so that the chain
    // from q to P holds one division and one square root, not two of each.
    let (l2, l3) = (links.l2_m, links.l3_m);
    let inv_d2 = 1.0 / d2;
    let alpha = 0.5 * (l2 * l2 - l3 * l3 + d2) * inv_d2;
    let beta2 = l2 * l2 * inv_d2 - alpha * alpha;
    if beta2.is_nan() || beta2 < 0.0 {
        return Err(open);
    }
    let beta = match branch {
        FkBranch::Left => beta2.sqrt(),
        FkBranch::Right => -beta2.sqrt(),
    };
    let p = b1 + alpha * diff + beta * Vector2::new(-diff[1], diff[0]);
    // The reciprocals do not wait on P.
    let (inv_l2, inv_l3) = (1.0 / l2, 1.0 / l3);
    Ok(Pose {
        q,
        position_m: p,
        e_q1,
        e_q4,
        e_theta2: (p - b1) * inv_l2,
        e_theta3: (p - b4) * inv_l3,
    })
}

/// Inverse kinematics on the paper's branch (elbows out).
#[inline]
pub fn inverse(links: &Links, p: Vector2<f64>) -> Result<Vector2<f64>, KinematicsError> {
    inverse_branch(links, p, IkBranch::ElbowsOut)
}

/// Inverse kinematics, closed form, on the chosen branch. Never returns NaN: an acos argument
/// outside [−1, 1] is an [`KinematicsError::Unreachable`].
#[inline]
pub fn inverse_branch(
    links: &Links,
    p: Vector2<f64>,
    branch: IkBranch,
) -> Result<Vector2<f64>, KinematicsError> {
    let legs = Legs::reaching(links, p)?;
    let sign = match branch {
        IkBranch::ElbowsOut => 1.0,
        IkBranch::ElbowsIn => -1.0,
    };
    let q1 = legs.to_p1[1].atan2(legs.to_p1[0]) + sign * legs.cos1.acos();
    let q4 = legs.to_p4[1].atan2(legs.to_p4[0]) - sign * legs.cos4.acos();
    Ok(Vector2::new(q1, q4))
}

/// The closed loop at end-effector position `p` on the paper's branches (elbows out, which
/// [`forward`] closes again at the same P): [`inverse`] then [`forward`] without their acos
/// and `sin_cos`. Each elbow's unit vector is the direction to P turned by the leg's angle,
/// whose cosine the triangle gives and whose sine is its root; q from those unit vectors
/// (atan2, in (−π, π]). Equal to rounding to `forward(inverse(p))`, P itself exactly.
#[inline]
pub fn inverse_pose(links: &Links, p: Vector2<f64>) -> Result<Pose, KinematicsError> {
    let legs = Legs::reaching(links, p)?;
    let u1 = legs.to_p1 / legs.r1;
    let u4 = legs.to_p4 / legs.r4;
    let sin1 = ((1.0 - legs.cos1) * (1.0 + legs.cos1)).sqrt();
    let sin4 = ((1.0 - legs.cos4) * (1.0 + legs.cos4)).sqrt();
    // Elbows out: leg 1 turned counter-clockwise from its direction to P, leg 4 clockwise.
    let e_q1 = legs.cos1 * u1 + sin1 * perp(&u1);
    let e_q4 = legs.cos4 * u4 - sin4 * perp(&u4);
    Ok(Pose {
        q: Vector2::new(e_q1[1].atan2(e_q1[0]), e_q4[1].atan2(e_q4[0])),
        position_m: p,
        e_q1,
        e_q4,
        e_theta2: (p - links.l1_m * e_q1) / links.l2_m,
        e_theta3: (legs.to_p4 - links.l4_m * e_q4) / links.l3_m,
    })
}

/// Each leg's triangle (base, elbow, P) for a point P: the vectors and distances from A1 and A4
/// to P and the cosine of the angle at each base between the proximal link and the line to P.
struct Legs {
    to_p1: Vector2<f64>,
    to_p4: Vector2<f64>,
    r1: f64,
    r4: f64,
    cos1: f64,
    cos4: f64,
}

impl Legs {
    /// An error when P is not finite, on a base, or out of a leg's reach.
    #[inline]
    fn reaching(links: &Links, p: Vector2<f64>) -> Result<Legs, KinematicsError> {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(KinematicsError::NonFinite);
        }
        let (x, y) = (p[0], p[1]);
        let (l1, l2, l3, l4) = (links.l1_m, links.l2_m, links.l3_m, links.l4_m);
        let to_p4 = Vector2::new(x - links.l0_m, y);
        let r1 = (x * x + y * y).sqrt();
        let r4 = (to_p4[0].powi(2) + y * y).sqrt();
        let unreachable = |leg| KinematicsError::Unreachable { x, y, leg };
        if r1 < 1e-12 {
            return Err(unreachable("leg 1"));
        }
        if r4 < 1e-12 {
            return Err(unreachable("leg 4"));
        }
        let cos1 = (l1 * l1 + r1 * r1 - l2 * l2) / (2.0 * l1 * r1);
        let cos4 = (l4 * l4 + r4 * r4 - l3 * l3) / (2.0 * l4 * r4);
        if !(-1.0..=1.0).contains(&cos1) {
            return Err(unreachable("leg 1"));
        }
        if !(-1.0..=1.0).contains(&cos4) {
            return Err(unreachable("leg 4"));
        }
        Ok(Legs {
            to_p1: p,
            to_p4,
            r1,
            r4,
            cos1,
            cos4,
        })
    }
}

/// Condition number σmax/σmin of a 2×2 matrix (∞ when singular).
pub fn condition_number(m: &Matrix2<f64>) -> f64 {
    let frob2 = m.norm_squared();
    let det = m.determinant().abs();
    let disc = (frob2 * frob2 - 4.0 * det * det).max(0.0).sqrt();
    let smax2 = 0.5 * (frob2 + disc);
    let smin2 = 0.5 * (frob2 - disc);
    if smin2 <= 0.0 {
        f64::INFINITY
    } else {
        (smax2 / smin2).sqrt()
    }
}

impl Pose {
    /// Closes the loop at q on the paper's branch (shorthand for [`forward`]).
    pub fn at(links: &Links, q: Vector2<f64>) -> Result<Pose, KinematicsError> {
        forward(links, q)
    }

    /// Absolute angle θ2 of the distal link from B1 to P.
    pub fn theta2(&self) -> f64 {
        self.e_theta2[1].atan2(self.e_theta2[0])
    }

    /// Absolute angle θ3 of the distal link from B4 to P.
    pub fn theta3(&self) -> f64 {
        self.e_theta3[1].atan2(self.e_theta3[0])
    }

    pub fn singularity(&self) -> SingularityMeasures {
        SingularityMeasures {
            distal_sin: cross(&self.e_theta2, &self.e_theta3),
            leg1_sin: cross(&self.e_q1, &self.e_theta2),
            leg4_sin: cross(&self.e_q4, &self.e_theta3),
        }
    }

    /// A = [cosθ2 sinθ2; cosθ3 sinθ3] and B = diag(l1 sin(θ2 − q1), l4 sin(θ3 − q4)).
    #[inline]
    fn a_b(&self, links: &Links) -> (Matrix2<f64>, Vector2<f64>) {
        let (t2, t3) = (&self.e_theta2, &self.e_theta3);
        let a = Matrix2::new(t2[0], t2[1], t3[0], t3[1]);
        let b = Vector2::new(
            links.l1_m * cross(&self.e_q1, t2),
            links.l4_m * cross(&self.e_q4, t3),
        );
        (a, b)
    }

    /// J = A⁻¹B with ẋ = J q̇ (m/rad).
    #[inline]
    pub fn jacobian(&self, links: &Links) -> Matrix2<f64> {
        let (a, b) = self.a_b(links);
        // A⁻¹ in closed form; det A = sin(θ3 − θ2), zero only at the distal singularity.
        let det = a.determinant();
        let a_inv = Matrix2::new(a[(1, 1)], -a[(0, 1)], -a[(1, 0)], a[(0, 0)]) / det;
        a_inv * Matrix2::from_diagonal(&b)
    }

    /// J⁻¹ = B⁻¹A, no general inverse needed; an error at a leg singularity.
    #[inline]
    pub fn jacobian_inverse(&self, links: &Links) -> Result<Matrix2<f64>, KinematicsError> {
        let (a, b) = self.a_b(links);
        let tiny = 1e-9 * links.l1_m.max(links.l4_m);
        if b[0].abs() < tiny {
            return Err(KinematicsError::Singular {
                measure: "sin(θ2 − q1)",
                value: b[0],
            });
        }
        if b[1].abs() < tiny {
            return Err(KinematicsError::Singular {
                measure: "sin(θ3 − q4)",
                value: b[1],
            });
        }
        Ok(Matrix2::new(
            a[(0, 0)] / b[0],
            a[(0, 1)] / b[0],
            a[(1, 0)] / b[1],
            a[(1, 1)] / b[1],
        ))
    }

    /// Rows Jθ2, Jθ3 with θ̇2 = Jθ2 q̇, θ̇3 = Jθ3 q̇, given J.
    #[inline]
    pub fn distal_jacobians(
        &self,
        links: &Links,
        j: &Matrix2<f64>,
    ) -> (RowVector2<f64>, RowVector2<f64>) {
        let jt2 = (perp(&self.e_theta2).transpose() * j
            - RowVector2::new(links.l1_m * self.e_q1.dot(&self.e_theta2), 0.0))
            / links.l2_m;
        let jt3 = (perp(&self.e_theta3).transpose() * j
            - RowVector2::new(0.0, links.l4_m * self.e_q4.dot(&self.e_theta3)))
            / links.l3_m;
        (jt2, jt3)
    }

    /// Passive rates and the velocity-product accelerations at joint rates `qd`.
    #[inline]
    pub fn rates(&self, links: &Links, j: &Matrix2<f64>, qd: Vector2<f64>) -> Rates {
        let (l1, l2, l3, l4) = (links.l1_m, links.l2_m, links.l3_m, links.l4_m);
        let (e1, e4) = (&self.e_q1, &self.e_q4);
        let (e2, e3) = (&self.e_theta2, &self.e_theta3);
        let xd = j * qd;
        let t2d = (perp(e2).dot(&xd) - l1 * qd[0] * e1.dot(e2)) / l2;
        let t3d = (perp(e3).dot(&xd) - l4 * qd[1] * e4.dot(e3)) / l3;
        // Twice-differentiated loop closure at q̈ = 0:
        // l2 e⊥(θ2) θ̈2 − l3 e⊥(θ3) θ̈3 = l1 e(q1) q̇1² + l2 e(θ2) θ̇2² − l4 e(q4) q̇4² − l3 e(θ3) θ̇3²
        let r = l1 * e1 * qd[0] * qd[0] + l2 * e2 * t2d * t2d
            - l4 * e4 * qd[1] * qd[1]
            - l3 * e3 * t3d * t3d;
        let s32 = cross(e2, e3);
        let t2dd = r.dot(e3) / (l2 * s32);
        let t3dd = r.dot(e2) / (l3 * s32);
        let pdd = -l1 * e1 * qd[0] * qd[0] + l2 * (perp(e2) * t2dd - e2 * t2d * t2d);
        Rates {
            position_dot: xd,
            theta2_dot: t2d,
            theta3_dot: t3d,
            position_ddot_vp: pdd,
            theta2_ddot_vp: t2dd,
            theta3_ddot_vp: t3dd,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const L: Links = Links::PAPER;
    const PC: [f64; 2] = [0.015, 0.065];

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn science_test_vector_at_work_point() {
        let q = inverse(&L, Vector2::from(PC)).unwrap();
        assert!(close(q[0], 1.928740, 2e-6), "q1 = {}", q[0]);
        assert!(close(q[1], 1.212852, 2e-6), "q4 = {}", q[1]);
        let pose = forward(&L, q).unwrap();
        assert!(
            close(pose.theta2(), 0.759255, 2e-6),
            "θ2 = {}",
            pose.theta2()
        );
        assert!(
            close(pose.theta3(), 2.382338, 2e-6),
            "θ3 = {}",
            pose.theta3()
        );
        assert!((pose.position_m - Vector2::from(PC)).norm() < 1e-12);
        let j = pose.jacobian(&L);
        let expect = Matrix2::new(-0.025382, -0.025382, -0.026745, 0.026745);
        assert!((j - expect).abs().max() < 2e-6, "J = {j}");
        let cond = condition_number(&j);
        assert!(close(cond, 1.05, 0.01), "cond = {cond}");
    }

    #[test]
    fn science_test_vector_at_q_2_1p2() {
        let pose = forward(&L, Vector2::new(2.0, 1.2)).unwrap();
        assert!(
            close(pose.position_m[0], 0.013541, 2e-6),
            "{}",
            pose.position_m
        );
        assert!(
            close(pose.position_m[1], 0.062617, 2e-6),
            "{}",
            pose.position_m
        );
        let j = pose.jacobian(&L);
        let expect = Matrix2::new(-0.024655, -0.025314, -0.030123, 0.029116);
        assert!((j - expect).abs().max() < 2e-6, "J = {j}");
    }

    #[test]
    fn unreachable_points_are_errors_not_nan() {
        for p in [
            [0.015, 0.2],
            [0.015, -0.09],
            [0.0, 0.0],
            [0.2, 0.0],
            [f64::NAN, 0.06],
        ] {
            let r = inverse(&L, Vector2::from(p));
            assert!(r.is_err(), "{p:?} gave {r:?}");
        }
        // Legs pointing apart: the distal links cannot meet.
        assert!(matches!(
            forward(&L, Vector2::new(std::f64::consts::PI, 0.0)),
            Err(KinematicsError::LoopOpen { .. })
        ));
        assert_eq!(
            forward(&L, Vector2::new(f64::INFINITY, 0.0)),
            Err(KinematicsError::NonFinite)
        );
    }

    #[test]
    fn near_singular_points_are_flagged() {
        // Nearly at full reach of leg 1: the leg is almost stretched.
        let reach = L.l1_m + L.l2_m - 1e-7;
        let p = Vector2::new(reach * 1.2f64.cos(), reach * 1.2f64.sin());
        let q = inverse(&L, p).unwrap();
        let pose = forward(&L, q).unwrap();
        let (name, value) = pose.singularity().worst();
        assert!(value < 0.01 && name.contains("leg 1"), "{name} {value}");
        assert!(condition_number(&pose.jacobian(&L)) > 10.0);
        // Exactly at a leg singularity J⁻¹ is refused, not infinite.
        let mut stretched = pose;
        stretched.e_theta2 = stretched.e_q1;
        assert!(stretched.jacobian_inverse(&L).is_err());
    }

    #[test]
    fn rotated_unit_vector_matches_the_angle_sum() {
        for (t, delta) in [
            (2.0, 1e-8),
            (0.4, -3e-6),
            (1.1, 9.99e-6),
            (1.9, 2.5e-4),
            (0.7, -3e-3),
            (2.4, 0.0099),
            (1.2, 0.02),
            (0.3, -0.5),
        ] {
            let r = rotate_unit(e(t), delta);
            let exact = e(t + delta);
            assert!(
                (r - exact).amax() < 4e-16,
                "t = {t}, δ = {delta}: {r} vs {exact}"
            );
            // The rotation by δ's own sine and cosine, without the rounding of t + δ.
            let (s, c) = delta.sin_cos();
            let rotated = Vector2::new(e(t)[0] * c - e(t)[1] * s, e(t)[1] * c + e(t)[0] * s);
            assert!(
                (r - rotated).amax() <= f64::EPSILON,
                "t = {t}, δ = {delta}: {r} vs {rotated}"
            );
        }
    }

    #[test]
    fn both_units_turn_to_the_bit_as_each_alone() {
        let increments = [
            (1e-8, -3e-6),
            (9.99e-6, 1e-5),
            (2.5e-4, -3e-3),
            (0.0099, 1e-7),
            (-0.5, 0.02),
            (0.0, 0.0),
            (f64::NAN, 1e-6),
        ];
        let (e1, e4) = (e(1.9), e(0.7));
        for (d1, d4) in increments {
            let (r1, r4) = rotate_units(e1, e4, Vector2::new(d1, d4));
            let (s1, s4) = (rotate_unit(e1, d1), rotate_unit(e4, d4));
            for (a, b) in [(r1, s1), (r4, s4)] {
                assert!(
                    a.iter()
                        .zip(b.iter())
                        .all(|(x, y)| x.to_bits() == y.to_bits()),
                    "δ = ({d1}, {d4}): {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn a_carried_unit_is_e_to_rounding_and_starts_afresh() {
        let mut carried = CarriedUnit::default();
        let mut worst = 0.0f64;
        for call in 1..=3 * RESYNC_STEPS {
            // A phase that speeds up as a ramp does, by 3e-4 rad a call at most.
            let t = call as f64 / (3 * RESYNC_STEPS) as f64;
            let angle = 0.8 + 0.25 * t * t;
            let unit = carried.at(angle);
            assert_eq!(carried.at(angle), unit, "the same angle, the same vector");
            if call == 1 || call % RESYNC_STEPS == 0 {
                assert_eq!(unit, e(angle), "call {call} starts from sin_cos");
            }
            worst = worst.max((unit - e(angle)).amax());
        }
        assert!(worst < 2e-15, "{worst:e}");
        assert!(
            (carried.at(2.5) - e(2.5)).amax() < 1e-15,
            "a jump: a rotation by sin_cos"
        );
        assert!(carried.at(f64::NAN).iter().all(|v| v.is_nan()));
        assert_eq!(carried.at(0.3), e(0.3), "after a non-finite angle, sin_cos");
    }

    #[test]
    fn carried_pose_is_forward_to_rounding_and_starts_afresh() {
        let mut carried = CarriedPose::default();
        let q0 = inverse(&L, Vector2::from(PC)).unwrap();
        let mut worst = 0.0f64;
        for call in 1..=3 * RESYNC_STEPS {
            let t = call as f64 * 1e-4;
            let q = q0 + Vector2::new(0.01 * (7.0 * t).sin(), -0.02 * (5.0 * t).sin());
            let pose = carried.at(&L, q).unwrap();
            // Asked again at the same angles: the same pose, and no new call counted.
            assert_eq!(carried.at(&L, q).unwrap(), pose);
            let expect = forward(&L, q).unwrap();
            if call == 1 || call % RESYNC_STEPS == 0 {
                assert_eq!(pose, expect, "call {call} closes the loop from sin_cos");
            }
            assert_eq!(pose.q, q);
            for (a, b) in [
                (pose.e_q1, expect.e_q1),
                (pose.e_q4, expect.e_q4),
                (pose.e_theta2, expect.e_theta2),
                (pose.e_theta3, expect.e_theta3),
            ] {
                worst = worst.max((a - b).amax());
            }
        }
        assert!(worst < 5e-15, "{worst:e}");
        // A jump is a rotation by sin_cos; a non-finite angle is refused as by forward.
        let far = q0 + Vector2::new(0.05, -0.04);
        let jumped = carried.at(&L, far).unwrap();
        assert!((jumped.e_q1 - e(far[0])).amax() < 1e-15);
        assert_eq!(
            carried.at(&L, Vector2::new(f64::NAN, 1.0)),
            Err(KinematicsError::NonFinite)
        );
        assert!(carried.at(&L, q0).is_ok());
    }

    #[test]
    fn branches_differ() {
        let q = Vector2::new(1.9, 1.2);
        let left = forward_branch(&L, q, FkBranch::Left).unwrap();
        let right = forward_branch(&L, q, FkBranch::Right).unwrap();
        assert!(left.position_m[1] > right.position_m[1]);
        let p = Vector2::from(PC);
        let q_in = inverse_branch(&L, p, IkBranch::ElbowsIn).unwrap();
        let q_out = inverse(&L, p).unwrap();
        assert!(q_out[0] > q_in[0] && q_out[1] < q_in[1]);
    }

    /// Points of the usable workspace: reachable and at least 0.2 from every singularity sine.
    fn workspace_point() -> impl Strategy<Value = Vector2<f64>> {
        (-0.02..0.02f64, -0.02..0.012f64)
            .prop_map(|(dx, dy)| Vector2::new(PC[0] + dx, PC[1] + dy))
            .prop_filter("outside the usable workspace", |p| {
                inverse(&L, *p)
                    .and_then(|q| forward(&L, q))
                    .is_ok_and(|pose| pose.singularity().worst().1 >= 0.2)
            })
    }

    proptest! {
        #[test]
        fn ik_fk_round_trip(p in workspace_point()) {
            let q = inverse(&L, p).unwrap();
            let pose = forward(&L, q).unwrap();
            prop_assert!((pose.position_m - p).norm() < 1e-12);
            let q2 = inverse(&L, pose.position_m).unwrap();
            prop_assert!((q2 - q).norm() < 1e-9);
        }

        #[test]
        fn inverse_pose_is_forward_of_inverse_to_rounding(p in workspace_point()) {
            let expect = forward(&L, inverse(&L, p).unwrap()).unwrap();
            let pose = inverse_pose(&L, p).unwrap();
            prop_assert_eq!(pose.position_m, p);
            prop_assert!((pose.position_m - expect.position_m).amax() < 1e-16);
            prop_assert!((pose.q - expect.q).amax() < 1e-14, "{} vs {}", pose.q, expect.q);
            for (a, b) in [
                (pose.e_q1, expect.e_q1),
                (pose.e_q4, expect.e_q4),
                (pose.e_theta2, expect.e_theta2),
                (pose.e_theta3, expect.e_theta3),
            ] {
                prop_assert!((a - b).amax() < 1e-14, "{} vs {}", a, b);
            }
        }

        #[test]
        fn jacobian_matches_finite_difference(p in workspace_point()) {
            let q = inverse(&L, p).unwrap();
            let pose = forward(&L, q).unwrap();
            let j = pose.jacobian(&L);
            let h = 1e-7;
            for col in 0..2 {
                let mut dq = Vector2::zeros();
                dq[col] = h;
                let plus = forward(&L, q + dq).unwrap().position_m;
                let minus = forward(&L, q - dq).unwrap().position_m;
                let fd = (plus - minus) / (2.0 * h);
                prop_assert!((fd - j.column(col)).norm() < 1e-8, "col {} fd {} J {}", col, fd, j);
            }
            let j_inv = pose.jacobian_inverse(&L).unwrap();
            prop_assert!((j_inv * j - Matrix2::identity()).abs().max() < 1e-9);
        }

        #[test]
        fn velocity_product_matches_finite_difference(
            p in workspace_point(), w1 in -2.0..2.0f64, w4 in -2.0..2.0f64
        ) {
            // Along q(t) = q + t·q̇ (so q̈ = 0), P̈ and θ̈ equal the velocity-product terms.
            let q = inverse(&L, p).unwrap();
            let qd = Vector2::new(w1, w4);
            let pose = forward(&L, q).unwrap();
            let rates = pose.rates(&L, &pose.jacobian(&L), qd);
            let h = 1e-5;
            let at = |t: f64| forward(&L, q + t * qd).unwrap();
            let (pp, p0, pm) = (at(h), at(0.0), at(-h));
            let pdd = (pp.position_m - 2.0 * p0.position_m + pm.position_m) / (h * h);
            prop_assert!((pdd - rates.position_ddot_vp).norm() < 1e-5 * (1.0 + rates.position_ddot_vp.norm()));
            let t2dd = (pp.theta2() - 2.0 * p0.theta2() + pm.theta2()) / (h * h);
            prop_assert!((t2dd - rates.theta2_ddot_vp).abs() < 1e-4 * (1.0 + rates.theta2_ddot_vp.abs()));
            let t3d = (pp.theta3() - pm.theta3()) / (2.0 * h);
            prop_assert!((t3d - rates.theta3_dot).abs() < 1e-6 * (1.0 + t3d.abs()));
        }
    }
}
