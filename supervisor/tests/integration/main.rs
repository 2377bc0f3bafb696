//! The supervisor's integration suite: the `pantograph` binary as a user runs it. (The paper's
//! result on the in-process loop and the Monte Carlo are in sim/tests.)

mod cli;
mod docs;
