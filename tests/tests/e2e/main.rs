//! The end-to-end suites in one test executable (one link of zenoh, not six): the real
//! binaries on loopback and on hosts made of network namespaces. Each test starts its own
//! nodes on free ports with its own scratch folder, so tests run side by side; the ones that
//! need a quiet machine (realtime stepping, whose names say so, the bench and the lockstep
//! recording read back whole) run alone, as `.config/nextest.toml` says.

mod attack;
mod bad_input;
mod bench;
mod conformance;
mod deploy;
mod faults;
mod loopback;
mod paths;
mod ready;
mod record;
mod soak;
mod view;
