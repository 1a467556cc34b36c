//! A node process's life: the stop flag (SIGTERM, SIGINT, a closed stdin),
//! the launcher's control lines read on a helper thread, injected-fault
//! flags, the heartbeat clock and the start handshake.

use crate::clock::now_ns;
use crate::control::ToNode;
use std::io::BufRead;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use super::HandshakeError;

pub(super) static STOP: AtomicBool = AtomicBool::new(false);
pub(super) static START_NS: AtomicU64 = AtomicU64::new(0);
/// This process's generation, from `START t0 epoch` (bumped at each restart).
pub(super) static EPOCH: AtomicU64 = AtomicU64::new(0);

/// Faults the launcher injects through the control plane (`selftrig run --inject`).
pub(super) static STALL_NS: AtomicU64 = AtomicU64::new(0);
pub(super) static DROP_NEXT_COMMAND: AtomicBool = AtomicBool::new(false);
pub(super) static NAN_NEXT_SAMPLE: AtomicBool = AtomicBool::new(false);

pub(super) fn take_flag(flag: &AtomicBool) -> bool {
    flag.swap(false, Ordering::AcqRel)
}

/// Sleep out an injected stall, if one is pending (a hung computation);
/// returns whether one was.
pub(super) fn serve_injected_stall() -> bool {
    let ns = STALL_NS.swap(0, Ordering::AcqRel);
    if ns > 0 {
        let until = now_ns().saturating_add(ns);
        while now_ns() < until && !stopped() {
            std::hint::spin_loop();
        }
    }
    ns > 0
}

/// Says when to print a heartbeat ([`FromNode::Heartbeat`]) from the node's
/// main loop, every HEARTBEAT_NS: a loop that stops turning stops the
/// heartbeat, which is how the launcher tells a hung node from a slow one.
pub(super) struct Heartbeat {
    next_ns: u64,
}

pub(super) const HEARTBEAT_NS: u64 = 250_000_000;

/// The longest single wait in a node's loops: well inside the heartbeat
/// period, so a node that waits (for the plant, a command, a sample) still
/// turns its loop and proves it is alive.
pub(super) const WAIT_SLICE: Duration = Duration::from_millis(50);
pub(super) const LATENCY_INTERVAL_NS: u64 = 5_000_000_000;

impl Heartbeat {
    pub(super) fn new() -> Self {
        Self { next_ns: 0 }
    }

    pub(super) fn due(&mut self) -> bool {
        let now = now_ns();
        if now >= self.next_ns {
            self.next_ns = now + HEARTBEAT_NS;
            true
        } else {
            false
        }
    }
}

pub(super) fn stopped() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Ask this process's loops to stop (as SIGTERM or a closed stdin would).
pub(crate) fn request_stop() {
    STOP.store(true, Ordering::Relaxed);
}

/// Whether SIGINT/SIGTERM (or, in a node, the launcher) asked to stop.
pub fn stop_requested() -> bool {
    stopped()
}

pub(super) extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// SIGINT/SIGTERM set the stop flag; iceoryx2's own handling is disabled so
/// ours is the one that runs.
pub fn install_stop_handlers() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_signal as *const () as usize;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGTERM, &sa, std::ptr::null_mut());
        libc::sigaction(libc::SIGINT, &sa, std::ptr::null_mut());
    }
}

/// Read the launcher's control lines from stdin on a helper thread.
pub(super) fn spawn_control_reader() {
    std::thread::spawn(|| {
        let stdin = std::io::stdin();
        for line in stdin.lock().lines() {
            let Ok(line) = line else { break };
            match ToNode::parse(&line) {
                Ok(ToNode::Start { t0_ns, epoch }) => {
                    EPOCH.store(u64::from(epoch), Ordering::Release);
                    START_NS.store(t0_ns.max(1), Ordering::Release);
                }
                Ok(ToNode::Stall { ms }) => STALL_NS.store(ms.saturating_mul(1_000_000), Ordering::Release),
                Ok(ToNode::DropCommand) => DROP_NEXT_COMMAND.store(true, Ordering::Release),
                Ok(ToNode::NanSample) => NAN_NEXT_SAMPLE.store(true, Ordering::Release),
                Ok(ToNode::Stop) => break,
                // For two-machine bridges only.
                Ok(ToNode::GraphReady) => {}
                Err(e) => eprintln!("warning: {e}"),
            }
        }
        STOP.store(true, Ordering::Relaxed);
    });
}

pub(super) fn await_start() -> Result<u64, HandshakeError> {
    loop {
        let t0 = START_NS.load(Ordering::Acquire);
        if t0 != 0 {
            return Ok(t0);
        }
        if stopped() {
            return Err(HandshakeError::Stopped);
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}
