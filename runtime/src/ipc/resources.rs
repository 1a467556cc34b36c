//! The iceoryx2 resources of a run: listing them (leak checks) and removing
//! what dead nodes left behind. Failures are returned, never dropped: a leak
//! check that cannot list must not pass.

use iceoryx2::node::{NodeCleanupFailure, NodeListFailure};
use iceoryx2::prelude::*;
use iceoryx2::service::ServiceListError;

use super::{iox_config, ServiceNames, Svc};

/// Listing the machine's iceoryx2 services or nodes failed.
#[derive(Debug, thiserror::Error)]
pub enum ResourceError {
    /// The service list could not be read.
    #[error("listing iceoryx2 services: {0:?}")]
    Services(#[source] ServiceListError),
    /// The node list could not be read.
    #[error("listing iceoryx2 nodes: {0:?}")]
    Nodes(#[source] NodeListFailure),
}

/// Every iceoryx2 service and node of run `run_id` that still exists (empty
/// after a clean teardown).
pub fn run_resources(run_id: &str) -> Result<Vec<String>, ResourceError> {
    use iceoryx2::node::NodeView;
    use iceoryx2::service::Service as _;
    let prefix = format!("{}/", ServiceNames::new(run_id).prefix());
    let mut found = Vec::new();
    Svc::list(&iox_config(), |s| {
        let name = s.static_details.name().to_string();
        if name.starts_with(&prefix) {
            found.push(format!("service {name}"));
        }
        CallbackProgression::Continue
    })
    .map_err(ResourceError::Services)?;
    let node_suffix = format!("-{run_id}");
    Node::<Svc>::list(&iox_config(), |state| {
        let (kind, details) = match &state {
            NodeState::Alive(v) => ("alive", v.details().clone()),
            NodeState::Dead(v) => ("dead", v.details().clone()),
            _ => return CallbackProgression::Continue,
        };
        if let Some(d) = details {
            let name = d.name().to_string();
            if name.ends_with(&node_suffix) {
                found.push(format!("{kind} node {name}"));
            }
        }
        CallbackProgression::Continue
    })
    .map_err(ResourceError::Nodes)?;
    Ok(found)
}

/// What [`cleanup_dead_nodes`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Cleanup {
    /// Dead nodes whose resources were removed.
    pub removed: usize,
    /// Dead nodes whose resources could not be removed, with iceoryx2's reason.
    pub failed: Vec<String>,
}

/// Remove the shared-memory resources of every dead iceoryx2 node (a node
/// killed with SIGKILL cannot remove its own).
pub fn cleanup_dead_nodes() -> Result<Cleanup, ResourceError> {
    use iceoryx2::node::NodeView;
    let mut done = Cleanup::default();
    Node::<Svc>::list(&iox_config(), |state| {
        if let NodeState::Dead(view) = state {
            let id = format!("{:?}", view.id());
            match view.try_remove_stale_resources() {
                Ok(()) => done.removed += 1,
                // Another process cleans it up: not a failure of ours.
                Err(
                    NodeCleanupFailure::ResourcesAlreadyCleanedUp
                    | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
                ) => {}
                Err(e) => done.failed.push(format!("dead node {id}: {e:?}")),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(ResourceError::Nodes)?;
    Ok(done)
}
