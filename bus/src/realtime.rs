//! Real-time options of a node process (`[realtime]`): CPU affinity for the whole process,
//! locked memory, and SCHED_FIFO for the loop thread. Each is applied when the operating
//! system permits; a refusal is one warning and a line in the node's stats, and the loop runs
//! without it (as copper-rs and ros2_control do).

use std::sync::OnceLock;

use panto_protocol::RealtimeApplied;

/// What this process asked for.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RealtimeRequest {
    /// 1..=99; 0 or None: the normal scheduler.
    pub fifo_priority: Option<u8>,
    pub lock_memory: bool,
    /// Empty: any CPU.
    pub cpus: Vec<u16>,
}

impl RealtimeRequest {
    /// `fifo_priority` 0 is the normal scheduler.
    pub fn new(fifo_priority: u8, lock_memory: bool, cpus: Vec<u16>) -> RealtimeRequest {
        RealtimeRequest {
            fifo_priority: (fifo_priority > 0).then_some(fifo_priority),
            lock_memory,
            cpus,
        }
    }
}

static APPLIED: OnceLock<RealtimeApplied> = OnceLock::new();

/// What [`apply`] got for this process (the default before, or when nothing was asked).
pub fn applied() -> RealtimeApplied {
    APPLIED.get().cloned().unwrap_or_default()
}

/// Applies `request`, from the thread that runs the loop. SCHED_FIFO is set on that thread
/// and the affinity on every thread of the process; threads created afterwards (zenoh's, when
/// this runs before the session opens, as the node programs do) inherit both. Once per
/// process: a second call changes nothing and returns the first outcome.
pub fn apply(request: &RealtimeRequest) -> RealtimeApplied {
    APPLIED.get_or_init(|| apply_now(request)).clone()
}

fn apply_now(request: &RealtimeRequest) -> RealtimeApplied {
    let mut applied = RealtimeApplied::default();
    let mut refuse = |what: String| {
        tracing::warn!("real-time option refused, running without it: {what}");
        applied.refused.push(what);
    };
    if !request.cpus.is_empty() {
        match pin_process(&request.cpus) {
            Ok(()) => applied.cpus = request.cpus.clone(),
            Err(e) => refuse(format!("CPU affinity {:?}: {e}", request.cpus)),
        }
    }
    if request.lock_memory {
        let flags =
            nix::sys::mman::MlockAllFlags::MCL_CURRENT | nix::sys::mman::MlockAllFlags::MCL_FUTURE;
        match nix::sys::mman::mlockall(flags) {
            Ok(()) => applied.memory_locked = true,
            Err(e) => refuse(format!("mlockall: {e}")),
        }
    }
    if let Some(priority) = request.fifo_priority.filter(|p| *p > 0) {
        match fifo(priority) {
            Ok(()) => applied.fifo_priority = Some(priority),
            Err(e) => refuse(format!("SCHED_FIFO {priority}: {e}")),
        }
    }
    applied
}

/// Pins every thread of this process to `cpus`.
fn pin_process(cpus: &[u16]) -> Result<(), String> {
    let mut set = nix::sched::CpuSet::new();
    for &cpu in cpus {
        set.set(usize::from(cpu))
            .map_err(|e| format!("CPU {cpu}: {e}"))?;
    }
    let tasks =
        std::fs::read_dir("/proc/self/task").map_err(|e| format!("/proc/self/task: {e}"))?;
    for task in tasks.flatten() {
        let Some(tid) = task
            .file_name()
            .to_str()
            .and_then(|t| t.parse::<i32>().ok())
        else {
            continue;
        };
        nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(tid), &set)
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// SCHED_FIFO at `priority` for the calling thread.
fn fifo(priority: u8) -> Result<(), String> {
    use thread_priority::{
        set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy,
        ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    let value = ThreadPriorityValue::try_from(priority).map_err(|e| e.to_string())?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(errno) => std::io::Error::from_raw_os_error(errno).to_string(),
        other => other.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_asked_is_nothing_applied() {
        assert_eq!(
            apply_now(&RealtimeRequest::default()),
            RealtimeApplied::default()
        );
    }

    #[test]
    fn an_impossible_cpu_is_refused_and_named() {
        let got = apply_now(&RealtimeRequest {
            cpus: vec![1023],
            ..Default::default()
        });
        assert!(got.cpus.is_empty());
        assert_eq!(got.refused.len(), 1, "{got:?}");
        assert!(got.refused[0].contains("1023"), "{got:?}");
    }
}
