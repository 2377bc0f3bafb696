//! Real-time options of a node process (`[realtime]`): CPU affinity for the whole process,
//! locked memory, and SCHED_FIFO for the loop thread, or SCHED_IDLE for a node off the loop's
//! path. Each is applied when the operating system permits; a refusal is one warning and a
//! line in the node's stats, and the loop runs without it (as copper-rs and ros2_control do).

use std::sync::OnceLock;

use panto_protocol::RealtimeApplied;
use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, NormalThreadSchedulePolicy,
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
};

/// What this process asked for.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RealtimeRequest {
    /// 1..=99; 0 or None: the normal scheduler.
    pub fifo_priority: Option<u8>,
    pub lock_memory: bool,
    /// Empty: any CPU.
    pub cpus: Vec<u16>,
    /// SCHED_IDLE instead of `fifo_priority`: the process runs only on a CPU the others
    /// leave idle.
    pub idle: bool,
}

impl RealtimeRequest {
    /// `fifo_priority` 0 is the normal scheduler.
    pub fn new(fifo_priority: u8, lock_memory: bool, cpus: Vec<u16>) -> RealtimeRequest {
        RealtimeRequest {
            fifo_priority: (fifo_priority > 0).then_some(fifo_priority),
            lock_memory,
            cpus,
            idle: false,
        }
    }

    /// The same, at SCHED_IDLE when `idle` (which then replaces SCHED_FIFO).
    pub fn idle(self, idle: bool) -> RealtimeRequest {
        RealtimeRequest { idle, ..self }
    }
}

static APPLIED: OnceLock<RealtimeApplied> = OnceLock::new();

/// What [`apply`] got for this process (the default before, or when nothing was asked).
pub fn applied() -> RealtimeApplied {
    APPLIED.get().cloned().unwrap_or_default()
}

/// Applies `request`, from the thread that runs the loop. SCHED_FIFO (or SCHED_IDLE) is set on
/// that thread and the affinity on every thread of the process; threads created afterwards
/// (zenoh's, when this runs before the session opens, as the node programs do) inherit both. Once per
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
    if request.idle {
        // Lowering one's own priority needs no privilege; refused only where there is no
        // SCHED_IDLE.
        match idle() {
            Ok(()) => applied.idle = true,
            Err(e) => refuse(format!("SCHED_IDLE: {e}")),
        }
    } else if let Some(priority) = request.fifo_priority.filter(|p| *p > 0) {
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

/// The CPUs this process may run on (its affinity), in order; empty when it cannot be read.
pub fn allowed_cpus() -> Vec<u16> {
    nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0))
        .map(|set| {
            (0..CPU_LIMIT)
                .filter(|&cpu| set.is_set(usize::from(cpu)).unwrap_or(false))
                .collect()
        })
        .unwrap_or_default()
}

/// How many CPU numbers [`allowed_cpus`] looks at: as many as the configuration's `CpuSet`
/// holds (`panto_model`, which this crate does not depend on).
const CPU_LIMIT: u16 = 64;

/// SCHED_FIFO at `priority` for the calling thread.
fn fifo(priority: u8) -> Result<(), String> {
    let value = ThreadPriorityValue::try_from(priority).map_err(|e| e.to_string())?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(os_error)
}

/// SCHED_IDLE for the calling thread.
fn idle() -> Result<(), String> {
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
    )
    .map_err(os_error)
}

fn os_error(e: thread_priority::Error) -> String {
    match e {
        thread_priority::Error::OS(errno) => std::io::Error::from_raw_os_error(errno).to_string(),
        other => other.to_string(),
    }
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

    /// SCHED_IDLE holds for the thread that asked and for the threads it starts afterwards
    /// (as zenoh's, started when the session opens), and needs no privilege.
    #[test]
    fn idle_is_inherited_by_later_threads() {
        let policies = std::thread::spawn(|| {
            let got = apply_now(&RealtimeRequest::new(50, false, vec![]).idle(true));
            let own = thread_priority::thread_schedule_policy();
            let child = std::thread::spawn(thread_priority::thread_schedule_policy).join();
            (got, own, child)
        })
        .join();
        let Ok((got, own, Ok(child))) = policies else {
            panic!("a thread of the test panicked");
        };
        assert!(got.idle, "{got:?}");
        assert_eq!(
            got.fifo_priority, None,
            "SCHED_IDLE replaces SCHED_FIFO: {got:?}"
        );
        assert!(got.refused.is_empty(), "{got:?}");
        let idle = ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle);
        assert_eq!(own.ok(), Some(idle));
        assert_eq!(child.ok(), Some(idle));
        assert_eq!(got.describe(), "SCHED_IDLE");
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
