//! The simulation's integration suites in one test executable: the paper's result on the
//! in-process loop and the Monte Carlo's reproducibility. Neither links zenoh, mcap or plotters.

mod paper_result;
mod tolerance;
mod tune;
