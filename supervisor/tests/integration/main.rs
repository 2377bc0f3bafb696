//! The supervisor's integration suites in one test executable: the paper's result on the
//! in-process loop, the Monte Carlo's reproducibility, and the `pantograph` binary as a user
//! runs it.

mod cli;
mod paper_result;
mod tolerance;
