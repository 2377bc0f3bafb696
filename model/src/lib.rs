//! Pure model of the five-bar pantograph (no I/O beyond reading a config file, no zenoh).
//!
//! # Layout
//! - [`params`]: robot, uncertainty, sensor and control parameters; the TOML configuration and
//!   its validation (every error names the offending field).
//! - [`kinematics`]: closed-form forward and inverse kinematics, the Jacobian and its inverse,
//!   passive-joint rates and velocity-product accelerations, singularity measures.
//! - [`dynamics`]: inertia matrix M(q), Coriolis/centripetal b(q, q̇), gravity g(q), friction.
//! - [`filter`]: the pseudo-derivative velocity filter shared by controller and observer.
//! - [`sensors`]: the sensor model: encoder counts and PSD readings of a state, and back.
//! - [`isa`]: the instruction set the step code runs compiled for, picked at run time.
//! - [`units`]: parsing of quantities with units (`100um`, `2s`, `10kHz`).
//!
//! Everything is SI: metres, radians, seconds, newton-metres, kilograms, amperes.

pub mod dynamics;
pub mod filter;
pub mod isa;
pub mod kinematics;
pub mod params;
pub mod sensors;
pub mod units;

pub use nalgebra::{Matrix2, Vector2};
pub use params::{
    Config, ConfigError, ControlParams, CpuSet, LimitParams, Links, Plane, RealtimeParams,
    RobotParams, SensorParams, Uncertainty,
};
