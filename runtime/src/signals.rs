//! Shutdown on SIGINT or SIGTERM, and on the parent's death.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A flag raised by SIGINT or SIGTERM.
pub fn shutdown_flag() -> std::io::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&flag))?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&flag))?;
    Ok(flag)
}

/// Asks the kernel for SIGTERM when the parent dies, so that a launcher killed with SIGKILL
/// leaves no node behind; raises `flag` at once if the parent is already gone.
pub fn exit_with_parent(flag: &AtomicBool) -> std::io::Result<()> {
    let parent = nix::unistd::getppid();
    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
        .map_err(std::io::Error::from)?;
    if parent.as_raw() == 1 {
        flag.store(true, Ordering::Relaxed);
    }
    Ok(())
}

/// Whether `flag` was raised.
pub fn is_set(flag: &AtomicBool) -> bool {
    flag.load(Ordering::Relaxed)
}
