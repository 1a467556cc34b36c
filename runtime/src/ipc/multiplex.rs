//! One event multiplexer per node for all its inputs: an iceoryx2 `WaitSet`
//! with every loop's listener attached (and the sampler's wake-up timer),
//! the way a work-queue executor serves many tasks from one thread. A wake
//! names the loops that have input, found by attachment id in a hash map:
//! the cost of a wake grows with the loops that woke, not with all of them.
//!
//! iceoryx2's `wait_and_process_once_with_timeout` collects the woken file
//! descriptors in a small `Vec` of its own on each call: the one allocation
//! on these nodes' hot path, inside iceoryx2, not ours.

use iceoryx2::prelude::*;
use iceoryx2::waitset::{WaitSet, WaitSetAttachmentId, WaitSetGuard};
use std::collections::HashMap;
use std::time::Duration;

use super::errors::{OpenError, WaitError};
use super::{Svc, Wake};

/// A WaitSet with our signal handling (the node's own stop flag decides).
pub(super) fn waitset() -> Result<WaitSet<Svc>, OpenError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(OpenError::WaitSet)
}

/// Which loop each attachment belongs to.
pub(super) struct LoopIndex {
    by_id: HashMap<WaitSetAttachmentId<Svc>, usize>,
}

/// Attach every loop's listener; the guards keep them attached.
pub(super) fn attach_loops<'w, 'a>(
    ws: &'w WaitSet<Svc>,
    wakes: &'a [Wake],
    what: &'static str,
) -> Result<(Vec<WaitSetGuard<'w, 'a, Svc>>, LoopIndex), OpenError> {
    let mut guards = Vec::with_capacity(wakes.len());
    let mut by_id = HashMap::with_capacity(wakes.len());
    for (i, w) in wakes.iter().enumerate() {
        let g = ws
            .attach_notification(w.listener())
            .map_err(|source| OpenError::Attach { what, source })?;
        by_id.insert(WaitSetAttachmentId::from_guard(&g), i);
        guards.push(g);
    }
    Ok((guards, LoopIndex { by_id }))
}

impl LoopIndex {
    /// Wait at most `timeout` for input; push the loops that woke onto
    /// `ready` (it keeps its capacity: no allocation of ours) and return
    /// which of `others` (a timer, a doorbell) fired, bit j for `others[j]`.
    pub(super) fn wait(
        &self,
        ws: &WaitSet<Svc>,
        timeout: Duration,
        others: &[&WaitSetGuard<Svc>],
        ready: &mut Vec<usize>,
    ) -> Result<u32, WaitError> {
        ready.clear();
        let mut fired = 0u32;
        ws.wait_and_process_once_with_timeout(
            |id| {
                if let Some(&i) = self.by_id.get(&id) {
                    ready.push(i);
                } else if let Some(j) = others.iter().position(|g| id.has_event_from(g)) {
                    fired |= 1 << j;
                }
                CallbackProgression::Continue
            },
            timeout,
        )
        .map_err(WaitError::WaitSet)?;
        Ok(fired)
    }
}
