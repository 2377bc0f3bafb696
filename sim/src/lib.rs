//! The pantograph's whole loop in one process, and what is measured with it: the paper's four
//! cases on its circles, the Monte Carlo over manufacturing tolerances, and their scores and
//! tables. No zenoh, no files: the step code of the nodes, called in lockstep.
//!
//! # Layout
//! - [`closed_loop`]: plant + observer + controller stepped exactly as the distributed nodes are;
//! - [`experiment`]: the four cases on the paper's circles, scored against ground truth;
//! - [`tolerance`]: Monte Carlo over random link-length errors, on every core;
//! - [`metrics`]: absolute and offset-removed error statistics;
//! - [`tune`]: control gains searched for the configured robot over a Monte Carlo, with
//!   stability margins and a robustness check;
//! - [`validation`]: the chosen gains on robots they were not tuned on, and checked again;
//! - [`delay_study`]: the best task-dob error for each estimate delay, gains retuned for each;
//! - [`report`]: tables for people, JSON for scripts.

pub mod closed_loop;
pub mod delay_study;
pub mod experiment;
pub mod metrics;
pub mod paths;
pub mod report;
pub mod tolerance;
pub mod tune;
pub mod validation;
