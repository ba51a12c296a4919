//! The one error type of this crate.

use crate::topics::Topic;

/// An iceoryx2 error kept as the source of a [`MsgError`] (shared, so the error stays
/// `Clone`). A chain printed with `{:#}` shows it after the message.
pub type Cause = std::sync::Arc<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can go wrong while naming, opening or reading a dmloc topic.
///
/// Messages name the full service name (or the topic) so that a log line alone tells
/// which part of the graph failed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum MsgError {
    /// The topic prefix cannot form valid service names.
    #[error("invalid topic prefix {prefix:?}: {reason}")]
    InvalidPrefix {
        /// The rejected prefix.
        prefix: String,
        /// Why it was rejected.
        reason: String,
    },

    /// The node name is not a valid iceoryx2 node name.
    #[error("invalid node name {name:?}")]
    InvalidNodeName {
        /// The rejected name.
        name: String,
        /// The iceoryx2 cause.
        #[source]
        cause: Cause,
    },

    /// The iceoryx2 node could not be created.
    #[error("cannot create node {name:?}")]
    Node {
        /// The node name.
        name: String,
        /// The iceoryx2 cause.
        #[source]
        cause: Cause,
    },

    /// A service could not be opened or created (often a QoS or type mismatch with the
    /// process that created it).
    #[error("cannot open {pattern} service '{service}'")]
    Open {
        /// Full service name, prefix included.
        service: String,
        /// Messaging pattern: publish-subscribe, event or request-response.
        pattern: &'static str,
        /// The iceoryx2 cause.
        #[source]
        cause: Cause,
    },

    /// A port (publisher, subscriber, notifier, listener, client, server) could not be
    /// created on an opened service.
    #[error("cannot create {port} on service '{service}'")]
    Port {
        /// Full service name, prefix included.
        service: String,
        /// Kind of port.
        port: &'static str,
        /// The iceoryx2 cause.
        #[source]
        cause: Cause,
    },

    /// A value was written with another payload layout than this build understands.
    #[error("topic '{topic}': layout version {found} is not supported (expected {expected})")]
    LayoutVersion {
        /// The topic the value came from.
        topic: Topic,
        /// The version in the value's header.
        found: u32,
        /// [`crate::LAYOUT_VERSION`].
        expected: u32,
    },

    /// A value is well versioned but inconsistent (sizes, enum codes, geometry).
    #[error("topic '{topic}': malformed value: {reason}")]
    Malformed {
        /// The topic the value came from.
        topic: Topic,
        /// What is wrong with it.
        reason: String,
    },

    /// A u32 code does not name a known variant of an enumeration.
    #[error("unknown {kind} code {value}")]
    UnknownCode {
        /// The enumeration, e.g. "pixel format".
        kind: &'static str,
        /// The offending code.
        value: u32,
    },

    /// Listing or cleaning the nodes of dead processes failed.
    #[error("dead node cleanup failed")]
    Cleanup {
        /// The iceoryx2 cause.
        #[source]
        cause: Cause,
    },
}

/// Two errors are equal when they are the same variant and say the same, causes included
/// (a cause is compared by what it prints: iceoryx2's errors are plain enums).
impl PartialEq for MsgError {
    fn eq(&self, other: &Self) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other)
            && format!("{self:?}") == format!("{other:?}")
    }
}
