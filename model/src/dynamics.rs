//! Rigid-body dynamics of the five-bar in its active joints (docs/control.md §3):
//! M(q) q̈ + b(q, q̇) + g(q) = τ − τ_f(q̇).
//!
//! Uniform rods (COM at mid-length, I = m l²/12), a point payload at P, rotor inertia on each
//! motor through the gear ratio N. The Coriolis/centripetal vector b is built from the exact
//! velocity-product accelerations of every body (Kane's form Σ Jᵀ m J̇q̇), not by differencing,
//! so that the truth integrator conserves energy to its own truncation error.

use nalgebra::{Matrix2, Vector2};

use crate::kinematics::{forward, KinematicsError, Pose};
use crate::params::{Plane, RobotParams};

/// Standard gravity, acting along −y in a vertical plane.
pub const GRAVITY_M_S2: f64 = 9.81;

/// The model terms at one state (q, q̇).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicsTerms {
    pub pose: Pose,
    pub jacobian: Matrix2<f64>,
    /// M(q), symmetric positive definite (kg·m²).
    pub mass: Matrix2<f64>,
    /// b(q, q̇): Coriolis and centripetal torques (N·m).
    pub bias: Vector2<f64>,
    /// g(q): gravity torques (N·m), zero in a horizontal plane.
    pub gravity: Vector2<f64>,
    /// J̇ q̇ (m/s²).
    pub jdot_qdot: Vector2<f64>,
}

/// The same terms mapped to task space (eq. 28): Mt ẍ + bt + gt = F, τ = Jᵀ F.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskSpaceTerms {
    pub jacobian_inverse: Matrix2<f64>,
    /// Mt = J⁻ᵀ M J⁻¹ (kg).
    pub mass: Matrix2<f64>,
    /// bt = J⁻ᵀ b − Mt J̇ q̇ (N).
    pub bias: Vector2<f64>,
    /// gt = J⁻ᵀ g (N).
    pub gravity: Vector2<f64>,
}

/// Evaluates M, b, g and J̇q̇ at (q, q̇) on the paper's kinematic branch.
#[inline]
pub fn evaluate(
    robot: &RobotParams,
    q: Vector2<f64>,
    qd: Vector2<f64>,
) -> Result<DynamicsTerms, KinematicsError> {
    let pose = forward(&robot.links, q)?;
    Ok(evaluate_at(robot, &pose, qd))
}

/// As [`evaluate`], for a pose already closed. A loop that evaluates the same robot many times
/// holds a [`Dynamics`] instead, which computes the constant terms once.
#[inline]
pub fn evaluate_at(robot: &RobotParams, pose: &Pose, qd: Vector2<f64>) -> DynamicsTerms {
    Dynamics::new(robot).evaluate_at(pose, qd)
}

/// One robot's model with its constant terms computed once: inertias, inverse lengths, 1/ε.
/// `evaluate` and `evaluate_at` give exactly what the free functions give; `friction` equals
/// the free one to rounding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dynamics {
    robot: RobotParams,
    /// Inertia of each proximal link about its axis plus the reflected rotor, N² Jm. Two
    /// scalars rather than a lane of [`LegLanes`]: as a `Vector2` the truth's sub-step took 196
    /// more instructions per closed-loop step (the same sums).
    proximal: [f64; 2],
    inv_friction_smoothing: f64,
    /// The legs' constants side by side as [`Self::evaluate_at`] takes them (lane 0 leg 1,
    /// lane 1 leg 4), so that they are loaded, not assembled, at each evaluation.
    lanes: LegLanes,
}

/// Per-leg constants in the lanes of a `Vector2`: proximal and distal lengths, the distal
/// links' masses and inertias, and the products the terms take of them.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LegLanes {
    /// [l1, l4] and [l2, l3].
    prox: Vector2<f64>,
    dist: Vector2<f64>,
    inv_dist: Vector2<f64>,
    /// Half the distal lengths: the COM of each distal link.
    half: Vector2<f64>,
    /// [m2, m3], and the rod inertias about their COMs [I2, I3], I = m l²/12.
    mass: Vector2<f64>,
    inertia: Vector2<f64>,
    /// prox², prox·half.
    prox_sq: Vector2<f64>,
    prox_half: Vector2<f64>,
}

/// What [`Dynamics::leg_kinematics`] gives [`Dynamics::evaluate_at`]: per-leg terms in the
/// lanes of a `Vector2` (lane 0 leg 1, lane 1 leg 4), as named there.
#[derive(Debug, Clone, Copy)]
struct LegKinematics {
    e1: Vector2<f64>,
    e3: Vector2<f64>,
    e4: Vector2<f64>,
    ep1: Vector2<f64>,
    ep2: Vector2<f64>,
    ep3: Vector2<f64>,
    ep4: Vector2<f64>,
    sin: Vector2<f64>,
    cos: Vector2<f64>,
    s21: f64,
    s32: f64,
    c32: f64,
    k: Vector2<f64>,
    j1: Vector2<f64>,
    j4: Vector2<f64>,
    pc: Vector2<f64>,
    own: Vector2<f64>,
    other: Vector2<f64>,
    t_s: Vector2<f64>,
    t2s: f64,
    w1s: f64,
    pw: Vector2<f64>,
    t_dd: Vector2<f64>,
    t2dd: f64,
    pdd: Vector2<f64>,
}

impl Dynamics {
    pub fn new(robot: &RobotParams) -> Dynamics {
        let l = &robot.links;
        let [m1, m2, m3, m4] = robot.link_mass_kg;
        let rotor = robot.gear_ratio * robot.gear_ratio * robot.rotor_inertia_kgm2;
        let (prox, dist) = (Vector2::new(l.l1_m, l.l4_m), Vector2::new(l.l2_m, l.l3_m));
        let half = 0.5 * dist;
        Dynamics {
            robot: *robot,
            proximal: [
                m1 * l.l1_m * l.l1_m / 3.0 + rotor,
                m4 * l.l4_m * l.l4_m / 3.0 + rotor,
            ],
            inv_friction_smoothing: 1.0 / robot.friction_smoothing_rad_s,
            lanes: LegLanes {
                prox,
                dist,
                inv_dist: Vector2::new(1.0 / l.l2_m, 1.0 / l.l3_m),
                half,
                mass: Vector2::new(m2, m3),
                inertia: Vector2::new(m2 * l.l2_m * l.l2_m / 12.0, m3 * l.l3_m * l.l3_m / 12.0),
                prox_sq: prox.component_mul(&prox),
                prox_half: prox.component_mul(&half),
            },
        }
    }

    pub fn robot(&self) -> &RobotParams {
        &self.robot
    }

    /// As [`evaluate`].
    #[inline]
    pub fn evaluate(
        &self,
        q: Vector2<f64>,
        qd: Vector2<f64>,
    ) -> Result<DynamicsTerms, KinematicsError> {
        let pose = forward(&self.robot.links, q)?;
        Ok(self.evaluate_at(&pose, qd))
    }

    /// Friction as [`friction`], equal to rounding: by the inverse of the smoothing rate, and
    /// both joints' tanh at once ([`tanh_pair`]).
    #[inline]
    pub fn friction(&self, qd: Vector2<f64>) -> Vector2<f64> {
        let r = &self.robot;
        let n = r.gear_ratio;
        let motor = [n * qd[0], n * qd[1]];
        let smooth = tanh_pair(motor.map(|m| m * self.inv_friction_smoothing));
        Vector2::new(
            n * (r.coulomb_friction_nm * smooth[0] + r.viscous_friction_nm_s_per_rad * motor[0]),
            n * (r.coulomb_friction_nm * smooth[1] + r.viscous_friction_nm_s_per_rad * motor[1]),
        )
    }

    /// g(q) of [`Self::evaluate_at`]: in a vertical plane, the links' and the payload's
    /// weights through the vertical components of their COM Jacobian columns (`h_own`,
    /// `h_other`: half the distal lengths times the distal angles' own and other entries of
    /// Jθ); zero in a horizontal one.
    #[inline(always)]
    fn gravity(
        &self,
        lk: &LegKinematics,
        h_own: Vector2<f64>,
        h_other: Vector2<f64>,
    ) -> Vector2<f64> {
        let robot = &self.robot;
        let (l1, l4) = (robot.links.l1_m, robot.links.l4_m);
        let [m1, m2, m3, m4] = robot.link_mass_kg;
        let mp = robot.payload_kg;
        let LegKinematics {
            e1,
            e4,
            ep1,
            ep2,
            ep3,
            ep4,
            j1,
            j4,
            ..
        } = *lk;
        let (a1, b1, a3c, b3c) = (h_own[0], h_other[0], h_other[1], h_own[1]);
        match robot.plane {
            Plane::Horizontal => Vector2::zeros(),
            Plane::Vertical => {
                // The vertical components of the columns v2, v3, j1, j4.
                let v2 = [l1 * ep1[1] + a1 * ep2[1], b1 * ep2[1]];
                let v3 = [a3c * ep3[1], l4 * ep4[1] + b3c * ep3[1]];
                let jp = [j1[1], j4[1]];
                let lift = |a: usize| m2 * v2[a] + m3 * v3[a] + mp * jp[a];
                GRAVITY_M_S2
                    * Vector2::new(
                        m1 * 0.5 * l1 * e1[0] + lift(0),
                        m4 * 0.5 * l4 * e4[0] + lift(1),
                    )
            }
        }
    }

    /// The velocity-level kinematics of both legs at `pose` and `qd`, what M(q), b(q, q̇) and
    /// g(q) of [`Self::evaluate_at`] are built from: the unit vectors and their normals, the
    /// sines and cosines between the links, J's columns, the distal rates and the
    /// velocity-product accelerations.
    #[inline(always)]
    fn leg_kinematics(&self, pose: &Pose, qd: Vector2<f64>) -> LegKinematics {
        let robot = &self.robot;
        let l = &robot.links;
        let (l1, l2) = (l.l1_m, l.l2_m);
        let (e1, e4) = (pose.e_q1, pose.e_q4);
        let (e2, e3) = (pose.e_theta2, pose.e_theta3);
        let perp = |v: Vector2<f64>| Vector2::new(-v[1], v[0]);
        let cross = |a: Vector2<f64>, b: Vector2<f64>| a[0] * b[1] - a[1] * b[0];
        let (ep1, ep2, ep3, ep4) = (perp(e1), perp(e2), perp(e3), perp(e4));

        // Leg 1 (q1, l1, θ2, l2) and leg 4 (q4, l4, θ3, l3) are mirror images: most terms
        // come in pairs, one per leg, computed together as the lanes of a Vector2 (lane 0 leg 1,
        // lane 1 leg 4); `swap` takes the other leg's term.
        let lanes = |a: f64, b: f64| Vector2::new(a, b);
        let swap = |v: Vector2<f64>| Vector2::new(v[1], v[0]);
        let LegLanes {
            prox,
            dist,
            inv_dist,
            ..
        } = self.lanes;

        // sin and cos of θ2 − q1 and θ3 − q4 (lanes), and of θ3 − θ2.
        let (ax, ay) = (lanes(e1[0], e4[0]), lanes(e1[1], e4[1]));
        let (bx, by) = (lanes(e2[0], e3[0]), lanes(e2[1], e3[1]));
        let sin = ax.component_mul(&by) - ay.component_mul(&bx);
        let cos = ax.component_mul(&bx) + ay.component_mul(&by);
        let s21 = sin[0];
        let (s32, c32) = (cross(e2, e3), e2.dot(&e3));
        let inv_s32 = 1.0 / s32;

        // J = A⁻¹B (Pose::jacobian): columns −k1 e⊥(θ3) and k4 e⊥(θ2).
        let k = prox.component_mul(&sin) * inv_s32;
        let (k1, k4) = (k[0], k[1]);
        let (j1, j4) = (-k1 * ep3, k4 * ep2);
        // Rows Jθ2, Jθ3 (Pose::distal_jacobians): each distal angle's own leg's entry and the
        // other leg's, own = [Jθ2₁, Jθ3₄], other = [Jθ2₄, Jθ3₁].
        let signed_k = lanes(-k1, k4);
        let pc = prox.component_mul(&cos);
        let own = (signed_k * c32 - pc).component_mul(&inv_dist);
        let other = swap(signed_k).component_mul(&inv_dist);

        // Rates and velocity-product accelerations (Pose::rates): [θ̇2, θ̇3], the squares of
        // the rates by lanes, [θ̈2, θ̈3] at q̈ = 0.
        let t_d = own.component_mul(&qd) + other.component_mul(&swap(qd));
        let (w_s, t_s) = (qd.component_mul(&qd), t_d.component_mul(&t_d));
        let (w1s, t2s) = (w_s[0], t_s[0]);
        let pw = prox.component_mul(&w_s);
        let dt = dist.component_mul(&t_s);
        let r = pw[0] * e1 + dt[0] * e2 - pw[1] * e4 - dt[1] * e3;
        let t_dd = lanes(r.dot(&e3), r.dot(&e2)).component_mul(&inv_dist) * inv_s32;
        let t2dd = t_dd[0];
        let pdd = -l1 * w1s * e1 + l2 * (t2dd * ep2 - t2s * e2);

        LegKinematics {
            e1,
            e3,
            e4,
            ep1,
            ep2,
            ep3,
            ep4,
            sin,
            cos,
            s21,
            s32,
            c32,
            k,
            j1,
            j4,
            pc,
            own,
            other,
            t_s,
            t2s,
            w1s,
            pw,
            t_dd,
            t2dd,
            pdd,
        }
    }

    /// As [`evaluate_at`].
    ///
    /// Written out in scalars from the unit vectors of the pose, the two legs' mirror-image
    /// terms side by side in the lanes of a `Vector2` (which the compiler packs two to a
    /// register: 1 400 fewer instructions per closed-loop step than one scalar at a time). The
    /// matrix form (J, Jθ2, Jθ3 and the COM Jacobians as matrices, M = Σ m Jvᵀ Jv + I Jθᵀ Jθ,
    /// b = Σ m Jvᵀ a_vp + I Jθᵀ θ̈_vp) is the test module's reference, which this matches to
    /// rounding. The truth evaluates it four times per sub-step, the observer and controller
    /// once or twice a step.
    /// Always inlined: the truth's sub-steps are most of a closed-loop step, and a call (with
    /// its terms returned through memory) costs them a tenth more instructions.
    #[inline(always)]
    pub fn evaluate_at(&self, pose: &Pose, qd: Vector2<f64>) -> DynamicsTerms {
        let robot = &self.robot;
        let l = &robot.links;
        let (l1, l2) = (l.l1_m, l.l2_m);
        let mp = robot.payload_kg;
        let lanes = |a: f64, b: f64| Vector2::new(a, b);
        let swap = |v: Vector2<f64>| Vector2::new(v[1], v[0]);
        let LegLanes {
            half,
            mass: md,
            inertia: id,
            prox_sq,
            prox_half,
            ..
        } = self.lanes;
        let cross = |a: Vector2<f64>, b: Vector2<f64>| a[0] * b[1] - a[1] * b[0];
        let lk = self.leg_kinematics(pose, qd);
        let LegKinematics {
            e1,
            e3,
            sin,
            cos,
            s21,
            s32,
            c32,
            k,
            j1,
            j4,
            pc,
            own,
            other,
            t_s,
            t2s,
            w1s,
            pw,
            t_dd,
            t2dd,
            pdd,
            ..
        } = lk;
        let (k1, k4) = (k[0], k[1]);

        // The entries as dot products of unit vectors, which are the sines and cosines above
        // (e⊥a·e⊥b = ea·eb, e⊥a·eb = ea × eb): the distal links' COM Jacobian columns are
        // v2 = [l1 e⊥1 + ½l2 Jθ2₁ e⊥2, ½l2 Jθ2₄ e⊥2], v3 = [½l3 Jθ3₁ e⊥3, l4 e⊥4 + ½l3 Jθ3₄ e⊥3],
        // the payload's j1 = −k1 e⊥3, j4 = k4 e⊥2; their velocity-product accelerations
        // a2 = −l1 ω1² e1 + ½l2 (θ̈2 e⊥2 − θ̇2² e2), a3 likewise, and p̈. By lanes: [v2₁·v2₁,
        // v3₄·v3₄], [v2₁·v2₄, v3₁·v3₄] and [v2₄·v2₄, v3₁·v3₁].
        let (h_own, h_other) = (half.component_mul(&own), half.component_mul(&other));
        let v_own = prox_sq + h_own.component_mul(&(2.0 * pc + h_own));
        let v_mix = h_other.component_mul(&(pc + h_own));
        let v_other = h_other.component_mul(&h_other);
        let diag_own = md.component_mul(&v_own) + id.component_mul(&own.component_mul(&own));
        let diag_other =
            md.component_mul(&v_other) + id.component_mul(&other.component_mul(&other));
        let diag = diag_own + swap(diag_other) + mp * k.component_mul(&k);
        let off = md.component_mul(&v_mix) + id.component_mul(&own.component_mul(&other));
        let m01 = off[0] + off[1] - mp * k1 * k4 * c32;
        let mass = Matrix2::new(
            self.proximal[0] + diag[0],
            m01,
            m01,
            self.proximal[1] + diag[1],
        );
        // e⊥2·a2 and e⊥3·a3 (lanes), then the columns' products with the accelerations.
        let p = pw.component_mul(&sin) + half.component_mul(&t_dd);
        let va_own = prox_half.component_mul(&(t_dd.component_mul(&cos) - t_s.component_mul(&sin)))
            + h_own.component_mul(&p);
        let va_other = h_other.component_mul(&p);
        // e⊥3·p̈ and e⊥2·p̈ for the payload.
        let s31 = cross(e3, e1);
        let p3_pdd = -l1 * w1s * s31 + l2 * (t2dd * c32 + t2s * s32);
        let p2_pdd = l1 * w1s * s21 + l2 * t2dd;
        let bias_own = md.component_mul(&va_own) + id.component_mul(&own.component_mul(&t_dd));
        let bias_other =
            md.component_mul(&va_other) + id.component_mul(&other.component_mul(&t_dd));
        let bias = bias_own + swap(bias_other) + lanes(-mp * k1 * p3_pdd, mp * k4 * p2_pdd);
        let gravity = self.gravity(&lk, h_own, h_other);

        DynamicsTerms {
            pose: *pose,
            jacobian: Matrix2::from_columns(&[j1, j4]),
            mass,
            bias,
            gravity,
            jdot_qdot: pdd,
        }
    }
}

impl DynamicsTerms {
    /// Maps the terms to task space; an error at a leg singularity.
    #[inline]
    pub fn task_space(&self, robot: &RobotParams) -> Result<TaskSpaceTerms, KinematicsError> {
        Ok(self.task_space_with(self.pose.jacobian_inverse(&robot.links)?))
    }

    /// As [`Self::task_space`] with J⁻¹ at this pose already at hand.
    #[inline]
    pub fn task_space_with(&self, j_inv: Matrix2<f64>) -> TaskSpaceTerms {
        let j_inv_t = j_inv.transpose();
        let mass = j_inv_t * self.mass * j_inv;
        let mass = 0.5 * (mass + mass.transpose());
        TaskSpaceTerms {
            jacobian_inverse: j_inv,
            mass,
            bias: j_inv_t * self.bias - mass * self.jdot_qdot,
            gravity: j_inv_t * self.gravity,
        }
    }
}

/// Joint friction τ_f = N·(τc·tanh(N q̇/ε) + bv·N q̇), opposing motion.
#[inline]
pub fn friction(robot: &RobotParams, qd: Vector2<f64>) -> Vector2<f64> {
    let n = robot.gear_ratio;
    qd.map(|w| {
        let motor = n * w;
        n * (robot.coulomb_friction_nm * tanh(motor / robot.friction_smoothing_rad_s)
            + robot.viscous_friction_nm_s_per_rad * motor)
    })
}

/// tanh by one `exp`: (1 − e^(−2|x|)) / (1 + e^(−2|x|)) with the sign of x. Within 4.5e-16 of
/// `f64::tanh` (four units in the last place of 1) in absolute terms; the relative error grows
/// as |x| → 0, where friction is nil. Cheaper than `f64::tanh` (its `expm1`); the free
/// [`friction`] takes it, the truth's sub-steps take [`tanh_pair`].
#[inline]
fn tanh(x: f64) -> f64 {
    let a = x.abs();
    // tanh(x) rounds to ±1 beyond |x| ≈ 19.06.
    let magnitude = if a >= 20.0 {
        1.0
    } else {
        let t = (-2.0 * a).exp();
        (1.0 - t) / (1.0 + t)
    };
    magnitude.copysign(x)
}

/// [`tanh`] of two arguments (both joints' friction), with e^(−2|x|) from a polynomial instead
/// of two `exp` calls: the same operations on both lanes, which the compiler packs two to a
/// register. Never inlined: inside the truth's large sub-step the compiler leaves the two lanes
/// unpacked (measured: 670 more instructions per closed-loop step; 76 more once the sub-step
/// became a function of its own).
///
/// e^y for y = −2|x| ∈ [−40, 0]: y = k ln 2 + r with k the nearest integer to y/ln 2 (so that
/// |r| ≤ ½ ln 2), ln 2 in two parts (Cody and Waite: k·LN2_HI is exact), e^r by its Taylor
/// series to r¹³ (the rest is under 5e-18 of it), times 2^k built from its exponent bits.
/// Beyond |x| = 20 the argument is held at 20, where the quotient is 1 as in [`tanh`].
#[inline(never)]
fn tanh_pair(x: [f64; 2]) -> [f64; 2] {
    // ln 2 with its low 21 bits cleared, and the rest (fdlibm's ln2_hi and ln2_lo).
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // Added and taken away again, rounds y/ln 2 to the nearest integer, which it leaves in the
    // low bits of the sum.
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    const TAYLOR: [f64; 13] = [
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ];
    let x = Vector2::from(x);
    // Held at 20, NaN kept (a comparison with NaN is false).
    let y = x.map(|x| -2.0 * if x.abs() > 20.0 { 20.0 } else { x.abs() });
    let shifted = (y * std::f64::consts::LOG2_E).add_scalar(SHIFT);
    let k = shifted.add_scalar(-SHIFT);
    let r = (y - k * LN2_HI) - k * LN2_LO;
    let mut p = Vector2::repeat(1.0 / 6_227_020_800.0);
    for c in TAYLOR {
        p = p.component_mul(&r).add_scalar(c);
    }
    // 2^k: k + 1023 in the exponent field; k ≥ −58 here, a normal number.
    let scale = shifted.map(|s| f64::from_bits(s.to_bits().wrapping_add(1023) << 52));
    let t = p.component_mul(&scale);
    let quotient = t.map(|t| 1.0 - t).component_div(&t.add_scalar(1.0));
    [quotient[0].copysign(x[0]), quotient[1].copysign(x[1])]
}

/// Kinetic energy ½ q̇ᵀ M q̇ (J).
pub fn kinetic_energy(terms: &DynamicsTerms, qd: Vector2<f64>) -> f64 {
    0.5 * qd.dot(&(terms.mass * qd))
}

/// Potential energy in the configured plane (J), zero in a horizontal plane.
pub fn potential_energy(robot: &RobotParams, pose: &Pose) -> f64 {
    if robot.plane == Plane::Horizontal {
        return 0.0;
    }
    let l = &robot.links;
    let [m1, m2, m3, m4] = robot.link_mass_kg;
    let y_b1 = l.l1_m * pose.e_q1[1];
    let y_b4 = l.l4_m * pose.e_q4[1];
    let y_p = pose.position_m[1];
    GRAVITY_M_S2
        * (m1 * 0.5 * y_b1
            + m4 * 0.5 * y_b4
            + m2 * 0.5 * (y_b1 + y_p)
            + m3 * 0.5 * (y_b4 + y_p)
            + robot.payload_kg * y_p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::inverse;
    use crate::params::Config;
    use proptest::prelude::*;

    fn nominal() -> RobotParams {
        Config::default_config().unwrap().robot
    }

    fn q_at(robot: &RobotParams, p: [f64; 2]) -> Vector2<f64> {
        inverse(&robot.links, Vector2::from(p)).unwrap()
    }

    /// The matrix form evaluate_at is written out from.
    fn reference_terms(robot: &RobotParams, pose: &Pose, qd: Vector2<f64>) -> DynamicsTerms {
        let l = &robot.links;
        let [m1, m2, m3, m4] = robot.link_mass_kg;
        let mp = robot.payload_kg;
        let (e1, e4) = (pose.e_q1, pose.e_q4);
        let (e2, e3) = (pose.e_theta2, pose.e_theta3);
        let perp = |v: Vector2<f64>| Vector2::new(-v[1], v[0]);

        let j = pose.jacobian(l);
        let (jt2, jt3) = pose.distal_jacobians(l, &j);
        let rates = pose.rates(l, &j, qd);

        // COM Jacobians of the distal links.
        let half2 = 0.5 * l.l2_m;
        let half3 = 0.5 * l.l3_m;
        let ep2 = perp(e2);
        let ep3 = perp(e3);
        let jv2 = Matrix2::from_columns(&[
            l.l1_m * perp(e1) + half2 * ep2 * jt2[0],
            half2 * ep2 * jt2[1],
        ]);
        let jv3 = Matrix2::from_columns(&[
            half3 * ep3 * jt3[0],
            l.l4_m * perp(e4) + half3 * ep3 * jt3[1],
        ]);

        let i2 = m2 * l.l2_m * l.l2_m / 12.0;
        let i3 = m3 * l.l3_m * l.l3_m / 12.0;
        let rotor = robot.gear_ratio * robot.gear_ratio * robot.rotor_inertia_kgm2;
        let proximal = Matrix2::new(
            m1 * l.l1_m * l.l1_m / 3.0 + rotor,
            0.0,
            0.0,
            m4 * l.l4_m * l.l4_m / 3.0 + rotor,
        );
        let mass = proximal
            + m2 * jv2.transpose() * jv2
            + i2 * jt2.transpose() * jt2
            + m3 * jv3.transpose() * jv3
            + i3 * jt3.transpose() * jt3
            + mp * j.transpose() * j;
        // Exact symmetry (the sum is symmetric up to rounding).
        let mass = 0.5 * (mass + mass.transpose());

        // Velocity-product accelerations of the distal COMs (the proximal links rotate about fixed
        // axes and contribute none).
        let (t2d, t3d) = (rates.theta2_dot, rates.theta3_dot);
        let a2 =
            -l.l1_m * e1 * qd[0] * qd[0] + half2 * (ep2 * rates.theta2_ddot_vp - e2 * t2d * t2d);
        let a3 =
            -l.l4_m * e4 * qd[1] * qd[1] + half3 * (ep3 * rates.theta3_ddot_vp - e3 * t3d * t3d);
        let bias = m2 * jv2.transpose() * a2
            + i2 * jt2.transpose() * rates.theta2_ddot_vp
            + m3 * jv3.transpose() * a3
            + i3 * jt3.transpose() * rates.theta3_ddot_vp
            + mp * j.transpose() * rates.position_ddot_vp;

        let gravity = match robot.plane {
            Plane::Horizontal => Vector2::zeros(),
            Plane::Vertical => {
                GRAVITY_M_S2
                    * (Vector2::new(m1 * 0.5 * l.l1_m * e1[0], m4 * 0.5 * l.l4_m * e4[0])
                        + m2 * jv2.row(1).transpose()
                        + m3 * jv3.row(1).transpose()
                        + mp * j.row(1).transpose())
            }
        };

        DynamicsTerms {
            pose: *pose,
            jacobian: j,
            mass,
            bias,
            gravity,
            jdot_qdot: rates.position_ddot_vp,
        }
    }

    proptest! {
        #[test]
        fn scalar_terms_match_the_matrix_form(
            q1 in 1.2..2.6f64, q4 in 0.5..1.9f64, w1 in -20.0..20.0f64, w4 in -20.0..20.0f64
        ) {
            let mut r = nominal();
            r.plane = Plane::Vertical;
            let pose = forward(&r.links, Vector2::new(q1, q4));
            prop_assume!(pose.as_ref().is_ok_and(|p| p.singularity().worst().1 >= 0.05));
            let pose = pose.unwrap();
            let qd = Vector2::new(w1, w4);
            let fast = evaluate_at(&r, &pose, qd);
            let reference = reference_terms(&r, &pose, qd);
            let close = |a: f64, b: f64, scale: f64| (a - b).abs() <= 1e-12 * scale;
            let (mf, mr) = (fast.mass, reference.mass);
            for (a, b) in mf.iter().zip(mr.iter()) {
                prop_assert!(close(*a, *b, mr.norm()), "M {} vs {}", mf, mr);
            }
            for (a, b) in fast.jacobian.iter().zip(reference.jacobian.iter()) {
                prop_assert!(close(*a, *b, reference.jacobian.norm()));
            }
            for (f, rf) in [
                (fast.bias, reference.bias),
                (fast.gravity, reference.gravity),
                (fast.jdot_qdot, reference.jdot_qdot),
            ] {
                prop_assert!((f - rf).norm() <= 1e-12 * rf.norm().max(1e-30), "{} vs {}", f, rf);
            }
        }
    }

    #[test]
    fn mass_at_work_point_matches_science() {
        let r = nominal();
        let t = evaluate(&r, q_at(&r, [0.015, 0.065]), Vector2::zeros()).unwrap();
        let m = t.mass;
        assert!((m[(0, 0)] - 8.9e-6).abs() < 0.1e-6, "M = {m}");
        assert!((m[(1, 1)] - 8.9e-6).abs() < 0.1e-6, "M = {m}");
        assert!((m[(0, 1)] - 7.6e-8).abs() < 0.3e-8, "M = {m}");
    }

    #[test]
    fn mass_changes_little_over_a_small_circle() {
        let r = nominal();
        let m0 = evaluate(&r, q_at(&r, [0.015, 0.065]), Vector2::zeros())
            .unwrap()
            .mass;
        for i in 0..36 {
            let a = f64::from(i) * std::f64::consts::TAU / 36.0;
            let p = [0.015 + 50e-6 * a.cos(), 0.065 + 50e-6 * a.sin()];
            let m = evaluate(&r, q_at(&r, p), Vector2::zeros()).unwrap().mass;
            assert!((m - m0).norm() / m0.norm() < 0.004);
        }
    }

    /// The Lagrangian identity b = Ṁq̇ − ½ ∂(q̇ᵀMq̇)/∂q, checked by differencing M.
    #[test]
    fn bias_matches_lagrangian_identity() {
        let r = nominal();
        let q = q_at(&r, [0.012, 0.060]);
        let qd = Vector2::new(1.3, -0.7);
        let t = evaluate(&r, q, qd).unwrap();
        let h = 1e-6;
        let m_at = |q: Vector2<f64>| evaluate(&r, q, Vector2::zeros()).unwrap().mass;
        let mdot = (m_at(q + h * qd) - m_at(q - h * qd)) / (2.0 * h);
        let mut grad = Vector2::zeros();
        for i in 0..2 {
            let mut dq = Vector2::zeros();
            dq[i] = h;
            grad[i] =
                0.5 * (qd.dot(&(m_at(q + dq) * qd)) - qd.dot(&(m_at(q - dq) * qd))) / (2.0 * h);
        }
        let expect = mdot * qd - grad;
        assert!(
            (t.bias - expect).norm() < 1e-6 * expect.norm().max(1e-9),
            "b = {} vs {}",
            t.bias,
            expect
        );
    }

    #[test]
    fn gravity_is_gradient_of_potential() {
        let mut r = nominal();
        r.plane = Plane::Vertical;
        let q = q_at(&r, [0.018, 0.062]);
        let t = evaluate(&r, q, Vector2::zeros()).unwrap();
        let h = 1e-7;
        for i in 0..2 {
            let mut dq = Vector2::zeros();
            dq[i] = h;
            let vp = potential_energy(&r, &forward(&r.links, q + dq).unwrap());
            let vm = potential_energy(&r, &forward(&r.links, q - dq).unwrap());
            let fd = (vp - vm) / (2.0 * h);
            assert!(
                (fd - t.gravity[i]).abs() < 1e-8,
                "g[{i}] = {} vs {fd}",
                t.gravity[i]
            );
        }
        let mut flat = r;
        flat.plane = Plane::Horizontal;
        assert_eq!(
            evaluate(&flat, q, Vector2::zeros()).unwrap().gravity,
            Vector2::zeros()
        );
    }

    #[test]
    fn tanh_matches_the_standard_library() {
        for i in -4000..=4000 {
            let x = f64::from(i) * 6e-3;
            assert!(
                (tanh(x) - x.tanh()).abs() < 4.5e-16,
                "tanh({x}): {}",
                tanh(x) - x.tanh()
            );
        }
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(1e300), 1.0);
        assert_eq!(tanh(-f64::INFINITY), -1.0);
        assert!(tanh(f64::NAN).is_nan());
    }

    #[test]
    fn paired_tanh_matches_the_standard_library() {
        for i in -4000..=4000 {
            let x = f64::from(i) * 6e-3 + 1.3e-4;
            let [a, b] = tanh_pair([x, -0.37 * x]);
            assert!(
                (a - x.tanh()).abs() < 4.5e-16,
                "tanh({x}): {}",
                a - x.tanh()
            );
            let y = -0.37 * x;
            assert!(
                (b - y.tanh()).abs() < 4.5e-16,
                "tanh({y}): {}",
                b - y.tanh()
            );
            assert!(
                (a - tanh(x)).abs() <= 2.0 * f64::EPSILON,
                "tanh({x}) by exp"
            );
        }
        assert_eq!(tanh_pair([0.0, -0.0]), [0.0, -0.0]);
        assert_eq!(tanh_pair([1e300, -f64::INFINITY]), [1.0, -1.0]);
        assert_eq!(tanh_pair([20.0, 19.9]), [tanh(20.0), tanh(19.9)]);
        let [nan, one] = tanh_pair([f64::NAN, 40.0]);
        assert!(nan.is_nan());
        assert_eq!(one, 1.0);
    }

    #[test]
    fn friction_of_the_model_is_the_free_function_to_rounding() {
        let mut r = nominal();
        r.coulomb_friction_nm = 1e-4;
        r.viscous_friction_nm_s_per_rad = 1e-7;
        let model = Dynamics::new(&r);
        for i in -300..=300 {
            let qd = Vector2::new(f64::from(i) * 1e-3, f64::from(i) * -2.9e-4);
            let (a, b) = (model.friction(qd), friction(&r, qd));
            assert!(
                (a - b).amax() <= 4.0 * f64::EPSILON * b.amax(),
                "{qd}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn friction_opposes_motion() {
        let mut r = nominal();
        r.coulomb_friction_nm = 1e-4;
        r.viscous_friction_nm_s_per_rad = 1e-7;
        let f = friction(&r, Vector2::new(1.0, -1.0));
        assert!(f[0] > 0.99e-4 && f[1] < -0.99e-4);
        assert_eq!(friction(&r, Vector2::zeros()), Vector2::zeros());
    }

    proptest! {
        #[test]
        fn mass_is_symmetric_positive_definite(
            q1 in 1.2..2.6f64, q4 in 0.5..1.9f64
        ) {
            let r = nominal();
            let pose = forward(&r.links, Vector2::new(q1, q4));
            prop_assume!(pose.is_ok_and(|p| p.singularity().worst().1 >= 0.1));
            let t = evaluate(&r, Vector2::new(q1, q4), Vector2::zeros()).unwrap();
            let m = t.mass;
            prop_assert_eq!(m[(0, 1)], m[(1, 0)]);
            prop_assert!(m[(0, 0)] > 0.0 && m.determinant() > 0.0);
            let task = t.task_space(&r).unwrap();
            prop_assert!(task.mass[(0, 0)] > 0.0 && task.mass.determinant() > 0.0);
        }
    }
}
