//! One error enum per fallible operation of the iceoryx2 driver, each keeping
//! iceoryx2's own typed error as its source: opening ports, sending,
//! waiting for messages, the start handshake and writing the report.
//! [`IpcError`] is what a node's entry point returns: one of them, or a
//! configuration, node-logic or layout failure.

use crate::messages::LAYOUT_VERSION;
use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::listener::{ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::{LoanError, ReceiveError, SendError as IoxSendError};
use iceoryx2::prelude::SemanticStringError;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::service_name::ServiceNameError;
use std::time::Duration;

/// Creating the node or opening one of its ports.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// A run id or service makes an invalid iceoryx2 service name.
    #[error("invalid service name `{name}`")]
    ServiceName {
        /// The name tried.
        name: String,
        /// Why iceoryx2 refused it.
        #[source]
        source: ServiceNameError,
    },
    /// The node name is invalid.
    #[error("invalid node name `{name}`")]
    NodeName {
        /// The name tried.
        name: String,
        /// Why iceoryx2 refused it.
        #[source]
        source: SemanticStringError,
    },
    /// iceoryx2 could not create the node.
    #[error("creating the iceoryx2 node")]
    Node(#[source] NodeCreationFailure),
    /// The publish-subscribe service could not be opened or created.
    #[error("opening publish-subscribe service `{service}`")]
    PubSub {
        /// The service.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: PublishSubscribeOpenOrCreateError,
    },
    /// The event service could not be opened or created.
    #[error("opening event service `{service}`")]
    Event {
        /// The service.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: EventOpenOrCreateError,
    },
    /// No publisher port on the service.
    #[error("creating a publisher on `{service}`")]
    Publisher {
        /// The service.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: PublisherCreateError,
    },
    /// No notifier port on the event service.
    #[error("creating a notifier on `{service}`")]
    Notifier {
        /// The service.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: NotifierCreateError,
    },
    /// No subscriber port on the service.
    #[error("creating a subscriber on `{service}`")]
    Subscriber {
        /// The service.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: SubscriberCreateError,
    },
    /// No listener port on the event service.
    #[error("creating a listener on `{service}`")]
    Listener {
        /// The service.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: ListenerCreateError,
    },
}

/// Loaning, sending or announcing one message.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    /// No sample to loan (the subscribers hold them all).
    #[error("loaning a sample")]
    Loan(#[source] LoanError),
    /// The sample could not be delivered.
    #[error("sending a sample")]
    Send(#[source] IoxSendError),
    /// The reader could not be woken.
    #[error("notifying the reader")]
    Notify(#[source] NotifierNotifyError),
}

/// Receiving or waiting for a message.
#[derive(Debug, thiserror::Error)]
pub enum WaitError {
    /// The subscriber could not receive.
    #[error("receiving a sample")]
    Receive(#[source] ReceiveError),
    /// The listener could not wait for a notification.
    #[error("waiting for a notification")]
    Listen(#[source] ListenerWaitError),
    /// Polling the listener's socket failed (not by a signal).
    #[error("polling a notification socket")]
    Poll(#[source] std::io::Error),
    /// Nothing came for this long while the run went on.
    #[error("nothing for {0:?} while waiting for {1}")]
    NothingFor(Duration, &'static str),
    /// A helper thread of the node ended without its result.
    #[error("the {0} thread died")]
    ThreadDied(&'static str),
}

/// Connecting to the peers and the launcher's START.
#[derive(Debug, thiserror::Error)]
pub enum HandshakeError {
    /// A reader or a message did not come in time.
    #[error("timed out after {0:?} waiting for {1}")]
    Timeout(Duration, &'static str),
    /// The launcher stopped the node (STOP, closed stdin, SIGTERM) first.
    #[error("stopped before the run finished")]
    Stopped,
    /// A port could not connect to its peers' ports before the start.
    #[error("connecting to the peers of {0}")]
    Connect(
        &'static str,
        #[source] iceoryx2::port::update_connections::ConnectionFailure,
    ),
}

/// Writing the node's results into the run directory.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be written.
    #[error("writing results: {0}")]
    Io(#[from] std::io::Error),
    /// The report could not be serialised.
    #[error("serialising the report: {0}")]
    Json(#[from] serde_json::Error),
}

/// Why a node process failed.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// Opening the node or a port.
    #[error("iceoryx2: {0}{src}", src = source_text(.0))]
    Open(#[from] OpenError),
    /// Sending a message.
    #[error("iceoryx2: {0}{src}", src = source_text(.0))]
    Send(#[from] SendError),
    /// Receiving or waiting.
    #[error("{0}{src}", src = source_text(.0))]
    Wait(#[from] WaitError),
    /// The start handshake.
    #[error(transparent)]
    Handshake(#[from] HandshakeError),
    /// Writing the results.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// The node configuration file.
    #[error("node config: {0}")]
    Config(String),
    /// The plant's record could not be written.
    #[error(transparent)]
    Record(#[from] crate::replay::RecordError),
    /// The node logic refused to go on.
    #[error("{0}")]
    Node(#[from] crate::NodeError),
    /// A peer of another build.
    #[error("peer speaks message layout {got}, this build speaks {LAYOUT_VERSION}: rebuild every node from one build")]
    LayoutMismatch {
        /// The peer's `LAYOUT_VERSION`.
        got: u32,
    },
}

impl From<std::io::Error> for IpcError {
    fn from(e: std::io::Error) -> Self {
        IpcError::Report(ReportError::Io(e))
    }
}

/// iceoryx2's own error, the source of an operation's error, as `: <it>`.
fn source_text(e: &dyn std::error::Error) -> String {
    e.source().map(|s| format!(": {s:?}")).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The message names the operation and keeps iceoryx2's error, typed.
    #[test]
    fn an_operation_error_keeps_its_typed_source() {
        let e = IpcError::from(SendError::Loan(LoanError::OutOfMemory));
        let text = e.to_string();
        assert!(
            text.contains("loaning a sample") && text.contains("OutOfMemory"),
            "{text}"
        );
        let IpcError::Send(SendError::Loan(source)) = e else {
            panic!("not a loan error")
        };
        assert_eq!(source, LoanError::OutOfMemory);
    }
}
