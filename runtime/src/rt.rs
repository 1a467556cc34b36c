//! Real-time setup of a node process: CPU pinning, SCHED_FIFO priority,
//! locked memory and the `/dev/cpu_dma_latency` hold. Each request that the
//! system refuses falls back with one warning; what was actually applied is
//! returned so the node can record it in the run directory.

use serde::{Deserialize, Serialize};
use std::io::Write;

/// What a node asks for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtRequest {
    /// Pin the process to this CPU.
    #[serde(default)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority 1..=99; None keeps SCHED_OTHER.
    #[serde(default)]
    pub fifo_priority: Option<u8>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE): no page faults on the hot path.
    #[serde(default)]
    pub mlockall: bool,
    /// Hold /dev/cpu_dma_latency at 0 for the life of the process (keeps CPUs
    /// out of deep idle states: wake-ups drop from ~35 us to ~7 us here).
    #[serde(default)]
    pub dma_latency_hold: bool,
}

/// What the system granted.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtApplied {
    /// What was asked for.
    pub requested: RtRequest,
    /// CPU the thread was pinned to, if granted.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority granted, if any (None: SCHED_OTHER).
    pub fifo_priority: Option<u8>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` succeeded.
    pub mlockall: bool,
    /// `/dev/cpu_dma_latency` is held at 0.
    pub dma_latency_hold: bool,
    /// Every request refused, one line each.
    pub warnings: Vec<String>,
}

/// Keeps the `/dev/cpu_dma_latency` request alive: the kernel drops it when
/// the file is closed.
#[derive(Debug)]
pub struct DmaLatencyGuard(#[allow(dead_code)] Option<std::fs::File>);

/// Apply `req` to the calling thread and process. Never fails: refusals become
/// warnings (printed once to stderr and recorded).
pub fn apply(req: &RtRequest, node: &str) -> (RtApplied, DmaLatencyGuard) {
    let mut out = RtApplied {
        requested: *req,
        ..RtApplied::default()
    };
    if let Some(cpu) = req.cpu {
        let ids = core_affinity::get_core_ids().unwrap_or_default();
        match ids.into_iter().find(|c| c.id == cpu) {
            Some(id) if core_affinity::set_for_current(id) => out.cpu = Some(cpu),
            Some(_) => out
                .warnings
                .push(format!("cannot pin to CPU {cpu}: refused by the system")),
            None => out
                .warnings
                .push(format!("cannot pin to CPU {cpu}: no such CPU on this machine")),
        }
    }
    if let Some(p) = req.fifo_priority {
        match set_fifo(p) {
            Ok(()) => out.fifo_priority = Some(p),
            Err(e) => out.warnings.push(format!(
                "SCHED_FIFO priority {p} not applied ({e}); running SCHED_OTHER"
            )),
        }
    }
    if req.mlockall {
        // SAFETY: mlockall takes flags only and has no memory-safety preconditions.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            out.mlockall = true;
        } else {
            out.warnings
                .push(format!("mlockall refused ({})", std::io::Error::last_os_error()));
        }
    }
    let mut guard = DmaLatencyGuard(None);
    if req.dma_latency_hold {
        match hold_dma_latency() {
            Ok(f) => {
                guard = DmaLatencyGuard(Some(f));
                out.dma_latency_hold = true;
            }
            Err(e) => out
                .warnings
                .push(format!("cannot hold /dev/cpu_dma_latency at 0 ({e})")),
        }
    }
    for w in &out.warnings {
        eprintln!("warning: {node}: {w}");
    }
    (out, guard)
}

/// Put the calling thread under SCHED_FIFO at `priority`.
pub(crate) fn set_fifo(priority: u8) -> Result<(), String> {
    use thread_priority::unix::{
        set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadSchedulePolicy,
    };
    use thread_priority::ThreadPriority;
    let value = priority.try_into().map_err(|e| format!("{e:?}"))?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| format!("{e:?}"))
}

fn hold_dma_latency() -> std::io::Result<std::fs::File> {
    let mut f = std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency")?;
    f.write_all(&0i32.to_ne_bytes())?;
    Ok(f)
}

/// Number of CPUs this process may run on.
pub fn available_cpus() -> usize {
    core_affinity::get_core_ids().map(|v| v.len()).unwrap_or(1).max(1)
}
