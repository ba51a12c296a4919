//! The one place that opens dmloc's iceoryx2 services.
//!
//! A service's QoS is fixed by whichever process creates it and every later opener must
//! ask for compatible settings, so each topic's settings live here as a constant and
//! every process opens through these functions.

use core::fmt::Debug;
use core::time::Duration;

use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::Builder as PubSubBuilder;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::{
    BeliefHeader, ControlRequest, ControlResponse, FrameHeader, GroundTruth, Health,
    LikelihoodHeader, MsgError, Odometry, PoseEstimate, Topic, Topics,
};

/// Nodes (roughly: processes) one service admits: supervisor, three services, their
/// restarts before cleanup, and a handful of clients and recorders.
pub const MAX_NODES: usize = 32;

/// Publish-subscribe settings of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubQos {
    /// When a subscriber's buffer is full, replace its oldest sample instead of blocking
    /// the publisher. Always true here: a lossless publisher blocks for minutes on a
    /// subscriber that was SIGKILLed.
    pub safe_overflow: bool,
    /// Samples a late-joining subscriber receives (the publisher must be alive).
    pub history_size: usize,
    /// Samples queued per subscriber.
    pub subscriber_max_buffer_size: usize,
    /// Samples a subscriber may hold at once.
    pub subscriber_max_borrowed_samples: usize,
    /// Publishers at once (a restarted publisher overlaps its dead predecessor until
    /// cleanup).
    pub max_publishers: usize,
    /// Subscribers at once; sizes every publisher's shared memory, so kept lower on the
    /// large slice topics.
    pub max_subscribers: usize,
    /// Nodes at once.
    pub max_nodes: usize,
}

/// `frames`: newest wins. Inference processes the newest frame and drops the rest, so a
/// buffer of 2 lets it finish one frame while the next arrives; no history (a stale
/// image is useless to a late joiner).
pub const FRAMES_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    history_size: 0,
    subscriber_max_buffer_size: 2,
    subscriber_max_borrowed_samples: 2,
    max_publishers: 4,
    max_subscribers: 8,
    max_nodes: MAX_NODES,
};

/// `odometry`: the grid differences consecutive readings, so it must see all of them;
/// 256 readings (seconds at typical rates) absorb a stalled grid cycle. Still safe
/// overflow: losing the oldest under a long stall beats blocking the sensor. History 1
/// gives a restarted grid the current odom pose at once.
pub const ODOMETRY_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    history_size: 1,
    subscriber_max_buffer_size: 256,
    subscriber_max_borrowed_samples: 2,
    max_publishers: 4,
    max_subscribers: 16,
    max_nodes: MAX_NODES,
};

/// `ground_truth`: evaluators match it to poses by stamp, so keep a generous queue; history
/// 1 for a late-joining viewer.
pub const GROUND_TRUTH_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    history_size: 1,
    subscriber_max_buffer_size: 64,
    subscriber_max_borrowed_samples: 2,
    max_publishers: 4,
    max_subscribers: 16,
    max_nodes: MAX_NODES,
};

/// `likelihood`: the grid applies planes in order after the odometry up to their stamp;
/// 8 planes cover a short stall of the grid without loss. No history: an old plane
/// would be dropped as stale anyway.
pub const LIKELIHOOD_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    history_size: 0,
    subscriber_max_buffer_size: 8,
    subscriber_max_borrowed_samples: 2,
    max_publishers: 4,
    max_subscribers: 8,
    max_nodes: MAX_NODES,
};

/// `pose`: history 1 so a late joiner (a client, or a restarted grid while another
/// publisher holds the last pose) gets the current pose at once; 16 queued for clients
/// that log every pose.
pub const POSE_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    history_size: 1,
    subscriber_max_buffer_size: 16,
    subscriber_max_borrowed_samples: 2,
    max_publishers: 4,
    max_subscribers: 16,
    max_nodes: MAX_NODES,
};

// Late joiners of `pose` must get the last pose.
const _: () = assert!(POSE_QOS.history_size >= 1);

/// `belief`: for viewers and recorders; a subscriber more than four marginals behind
/// loses the oldest (a recorder keeps up, a viewer takes the newest of what it finds).
pub const BELIEF_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    history_size: 0,
    subscriber_max_buffer_size: 4,
    subscriber_max_borrowed_samples: 2,
    max_publishers: 4,
    max_subscribers: 8,
    max_nodes: MAX_NODES,
};

/// `health`: history 1 so a monitor that joins late sees the current state at once.
pub const HEALTH_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    history_size: 1,
    subscriber_max_buffer_size: 4,
    subscriber_max_borrowed_samples: 2,
    max_publishers: 4,
    max_subscribers: 16,
    max_nodes: MAX_NODES,
};

impl Topic {
    /// The publish-subscribe settings of this topic; `None` for [`Topic::Control`].
    pub const fn pubsub_qos(self) -> Option<PubSubQos> {
        match self {
            Topic::Frames => Some(FRAMES_QOS),
            Topic::Odometry => Some(ODOMETRY_QOS),
            Topic::GroundTruth => Some(GROUND_TRUTH_QOS),
            Topic::Likelihood => Some(LIKELIHOOD_QOS),
            Topic::Pose => Some(POSE_QOS),
            Topic::Belief => Some(BELIEF_QOS),
            Topic::Health => Some(HEALTH_QOS),
            Topic::Control => None,
        }
    }
}

/// Settings of the `.event()` service paired with each topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventQos {
    /// Notifiers at once (one per publisher, plus restarts).
    pub max_notifiers: usize,
    /// Listeners at once (one per waiting subscriber).
    pub max_listeners: usize,
    /// Nodes at once.
    pub max_nodes: usize,
}

/// Event settings, the same for every topic.
pub const EVENT_QOS: EventQos = EventQos {
    max_notifiers: 8,
    max_listeners: 16,
    max_nodes: MAX_NODES,
};

/// Settings of the `control` request-response service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlQos {
    /// Overflow instead of blocking in both directions: a dead peer must never stall the
    /// grid's cycle.
    pub safe_overflow: bool,
    /// Requests one client may have in flight.
    pub max_active_requests_per_client: usize,
    /// Responses queued per request.
    pub max_response_buffer_size: usize,
    /// Servers at once (the grid, and a restarted grid before cleanup).
    pub max_servers: usize,
    /// Clients at once (command-line clients, supervisor, tests).
    pub max_clients: usize,
    /// Nodes at once.
    pub max_nodes: usize,
}

/// `control`: rare, small requests; one answer each.
pub const CONTROL_QOS: ControlQos = ControlQos {
    safe_overflow: true,
    max_active_requests_per_client: 2,
    max_response_buffer_size: 2,
    max_servers: 2,
    max_clients: 16,
    max_nodes: MAX_NODES,
};

/// A `list_publishers` visitor: stops at `id`, noting that it was found.
/// Whether the publisher `id` is among those `list` walks (a topic's dynamic config).
fn lists_publisher(
    list: impl FnOnce(
        &mut dyn FnMut(
            &iceoryx2::service::dynamic_config::publish_subscribe::PublisherDetails,
        ) -> CallbackProgression,
    ),
    id: iceoryx2::identifiers::UniquePublisherId,
) -> bool {
    let mut found = false;
    list(&mut |d| {
        if d.publisher_id == id {
            found = true;
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    found
}

/// An opened publish-subscribe topic with a fixed-size payload.
#[derive(Debug)]
pub struct PubSub<P: Debug + ZeroCopySend + 'static> {
    topic: Topic,
    service: publish_subscribe::PortFactory<ipc::Service, P, ()>,
}

impl<P: Debug + ZeroCopySend + 'static> PubSub<P> {
    /// The topic.
    pub fn topic(&self) -> Topic {
        self.topic
    }

    /// The full service name.
    pub fn name(&self) -> &ServiceName {
        self.service.name()
    }

    /// The underlying iceoryx2 service, for what this wrapper does not cover.
    pub fn service(&self) -> &publish_subscribe::PortFactory<ipc::Service, P, ()> {
        &self.service
    }

    /// Whether the publisher `id` still exists on this topic (a stream's source is gone
    /// once it does not).
    pub fn has_publisher(&self, id: iceoryx2::identifiers::UniquePublisherId) -> bool {
        lists_publisher(|f| self.service.dynamic_config().list_publishers(f), id)
    }

    /// A publisher port.
    pub fn publisher(&self) -> Result<Publisher<ipc::Service, P, ()>, MsgError> {
        self.service
            .publisher_builder()
            .create()
            .map_err(|e| port_error(self.name(), "publisher", e))
    }

    /// A subscriber port (buffer and history as the topic's QoS).
    pub fn subscriber(&self) -> Result<Subscriber<ipc::Service, P, ()>, MsgError> {
        self.service
            .subscriber_builder()
            .create()
            .map_err(|e| port_error(self.name(), "subscriber", e))
    }
}

/// An opened publish-subscribe topic whose payload is a slice `[E]` after a user header
/// `H`; publishers may loan up to `max_len` elements.
#[derive(Debug)]
pub struct SlicePubSub<E: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static> {
    topic: Topic,
    max_len: usize,
    service: publish_subscribe::PortFactory<ipc::Service, [E], H>,
}

impl<E: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static> SlicePubSub<E, H> {
    /// The topic.
    pub fn topic(&self) -> Topic {
        self.topic
    }

    /// The full service name.
    pub fn name(&self) -> &ServiceName {
        self.service.name()
    }

    /// Elements a publisher created here can loan at most.
    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// The underlying iceoryx2 service, for what this wrapper does not cover.
    pub fn service(&self) -> &publish_subscribe::PortFactory<ipc::Service, [E], H> {
        &self.service
    }

    /// Whether the publisher `id` still exists on this topic (a stream's source is gone
    /// once it does not).
    pub fn has_publisher(&self, id: iceoryx2::identifiers::UniquePublisherId) -> bool {
        lists_publisher(|f| self.service.dynamic_config().list_publishers(f), id)
    }

    /// A publisher port whose loans hold up to [`SlicePubSub::max_len`] elements; larger
    /// loans fail with `ExceedsMaxLoanSize` rather than reallocating shared memory.
    pub fn publisher(&self) -> Result<Publisher<ipc::Service, [E], H>, MsgError> {
        self.service
            .publisher_builder()
            .initial_max_slice_len(self.max_len)
            .create()
            .map_err(|e| port_error(self.name(), "publisher", e))
    }

    /// A subscriber port (buffer and history as the topic's QoS).
    pub fn subscriber(&self) -> Result<Subscriber<ipc::Service, [E], H>, MsgError> {
        self.service
            .subscriber_builder()
            .create()
            .map_err(|e| port_error(self.name(), "subscriber", e))
    }
}

/// The `frames` topic.
pub type FramesService = SlicePubSub<u8, FrameHeader>;
/// The `odometry` topic.
pub type OdometryService = PubSub<Odometry>;
/// The `ground_truth` topic.
pub type GroundTruthService = PubSub<GroundTruth>;
/// The `likelihood` topic.
pub type LikelihoodService = SlicePubSub<f32, LikelihoodHeader>;
/// The `pose` topic.
pub type PoseService = PubSub<PoseEstimate>;
/// The `belief` topic.
pub type BeliefService = SlicePubSub<f32, BeliefHeader>;
/// The `health` topic.
pub type HealthService = PubSub<Health>;

/// The event service paired with a topic: publishers `notify()` after `send()`, and
/// subscribers wait on a `WaitSet` instead of polling (busy-spinning starves small
/// machines).
#[derive(Debug)]
pub struct Events {
    topic: Topic,
    service: event::PortFactory<ipc::Service>,
}

impl Events {
    /// The topic whose samples these events announce.
    pub fn topic(&self) -> Topic {
        self.topic
    }

    /// The full service name (the same as the topic's).
    pub fn name(&self) -> &ServiceName {
        self.service.name()
    }

    /// The underlying iceoryx2 service.
    pub fn service(&self) -> &event::PortFactory<ipc::Service> {
        &self.service
    }

    /// A notifier port, for the publishing side.
    pub fn notifier(&self) -> Result<Notifier<ipc::Service>, MsgError> {
        self.service
            .notifier_builder()
            .create()
            .map_err(|e| port_error(self.name(), "notifier", e))
    }

    /// A listener port, for the subscribing side; attach it to a `WaitSet` and drain it
    /// with `try_wait` after each wake-up, or the WaitSet keeps waking.
    pub fn listener(&self) -> Result<Listener<ipc::Service>, MsgError> {
        self.service
            .listener_builder()
            .create()
            .map_err(|e| port_error(self.name(), "listener", e))
    }
}

type ControlFactory =
    request_response::PortFactory<ipc::Service, ControlRequest, (), ControlResponse, ()>;

/// The opened `control` request-response service.
#[derive(Debug)]
pub struct ControlService {
    service: ControlFactory,
}

impl ControlService {
    /// The full service name.
    pub fn name(&self) -> &ServiceName {
        self.service.name()
    }

    /// The underlying iceoryx2 service.
    pub fn service(&self) -> &ControlFactory {
        &self.service
    }

    /// A client port, for programs sending requests.
    pub fn client(
        &self,
    ) -> Result<Client<ipc::Service, ControlRequest, (), ControlResponse, ()>, MsgError> {
        self.service
            .client_builder()
            .create()
            .map_err(|e| port_error(self.name(), "client", e))
    }

    /// A server port, for the grid.
    pub fn server(
        &self,
    ) -> Result<Server<ipc::Service, ControlRequest, (), ControlResponse, ()>, MsgError> {
        self.service
            .server_builder()
            .create()
            .map_err(|e| port_error(self.name(), "server", e))
    }
}

fn port_error(
    service: &ServiceName,
    port: &'static str,
    cause: impl std::error::Error + Send + Sync + 'static,
) -> MsgError {
    MsgError::Port {
        service: service.to_string(),
        port,
        cause: std::sync::Arc::new(cause),
    }
}

fn open_error(
    service: &ServiceName,
    pattern: &'static str,
    cause: impl std::error::Error + Send + Sync + 'static,
) -> MsgError {
    MsgError::Open {
        service: service.to_string(),
        pattern,
        cause: std::sync::Arc::new(cause),
    }
}

fn apply_qos<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    builder: PubSubBuilder<P, H, ipc::Service>,
    qos: &PubSubQos,
) -> PubSubBuilder<P, H, ipc::Service> {
    builder
        .enable_safe_overflow(qos.safe_overflow)
        .history_size(qos.history_size)
        .subscriber_max_buffer_size(qos.subscriber_max_buffer_size)
        .subscriber_max_borrowed_samples(qos.subscriber_max_borrowed_samples)
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
}

fn open_fixed<P: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    topics: &Topics,
    topic: Topic,
    qos: &PubSubQos,
) -> Result<PubSub<P>, MsgError> {
    let name = topics.service_name(topic);
    let builder = node.service_builder(&name).publish_subscribe::<P>();
    let service = apply_qos(builder, qos)
        .open_or_create()
        .map_err(|e| open_error(&name, "publish-subscribe", e))?;
    Ok(PubSub { topic, service })
}

fn open_slice<E: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    topics: &Topics,
    topic: Topic,
    qos: &PubSubQos,
    max_len: usize,
) -> Result<SlicePubSub<E, H>, MsgError> {
    let name = topics.service_name(topic);
    let builder = node
        .service_builder(&name)
        .publish_subscribe::<[E]>()
        .user_header::<H>();
    let service = apply_qos(builder, qos)
        .open_or_create()
        .map_err(|e| open_error(&name, "publish-subscribe", e))?;
    Ok(SlicePubSub {
        topic,
        max_len: max_len.max(1),
        service,
    })
}

/// Opens `frames`; publishers loan up to `max_frame_bytes` (the configured frame size:
/// stride × height). QoS: [`FRAMES_QOS`].
pub fn open_frames(
    node: &Node<ipc::Service>,
    topics: &Topics,
    max_frame_bytes: usize,
) -> Result<FramesService, MsgError> {
    open_slice(node, topics, Topic::Frames, &FRAMES_QOS, max_frame_bytes)
}

/// Opens `odometry`. QoS: [`ODOMETRY_QOS`].
pub fn open_odometry(
    node: &Node<ipc::Service>,
    topics: &Topics,
) -> Result<OdometryService, MsgError> {
    open_fixed(node, topics, Topic::Odometry, &ODOMETRY_QOS)
}

/// Opens `ground_truth`. QoS: [`GROUND_TRUTH_QOS`].
pub fn open_ground_truth(
    node: &Node<ipc::Service>,
    topics: &Topics,
) -> Result<GroundTruthService, MsgError> {
    open_fixed(node, topics, Topic::GroundTruth, &GROUND_TRUTH_QOS)
}

/// Opens `likelihood`; publishers loan up to `max_cells` f32 cells (M × M).
/// QoS: [`LIKELIHOOD_QOS`].
pub fn open_likelihood(
    node: &Node<ipc::Service>,
    topics: &Topics,
    max_cells: usize,
) -> Result<LikelihoodService, MsgError> {
    open_slice(node, topics, Topic::Likelihood, &LIKELIHOOD_QOS, max_cells)
}

/// Opens `pose`. QoS: [`POSE_QOS`].
pub fn open_pose(node: &Node<ipc::Service>, topics: &Topics) -> Result<PoseService, MsgError> {
    open_fixed(node, topics, Topic::Pose, &POSE_QOS)
}

/// Opens `belief`; publishers loan up to `max_cells` f32 cells. QoS: [`BELIEF_QOS`].
pub fn open_belief(
    node: &Node<ipc::Service>,
    topics: &Topics,
    max_cells: usize,
) -> Result<BeliefService, MsgError> {
    open_slice(node, topics, Topic::Belief, &BELIEF_QOS, max_cells)
}

/// Opens `health`. QoS: [`HEALTH_QOS`].
pub fn open_health(node: &Node<ipc::Service>, topics: &Topics) -> Result<HealthService, MsgError> {
    open_fixed(node, topics, Topic::Health, &HEALTH_QOS)
}

/// Opens the event service paired with `topic` (same name, event pattern).
/// QoS: [`EVENT_QOS`].
pub fn open_events(
    node: &Node<ipc::Service>,
    topics: &Topics,
    topic: Topic,
) -> Result<Events, MsgError> {
    let name = topics.service_name(topic);
    let service = node
        .service_builder(&name)
        .event()
        .max_notifiers(EVENT_QOS.max_notifiers)
        .max_listeners(EVENT_QOS.max_listeners)
        .max_nodes(EVENT_QOS.max_nodes)
        .open_or_create()
        .map_err(|e| open_error(&name, "event", e))?;
    Ok(Events { topic, service })
}

/// A listener on the event service of each of `topics_of_interest`: what a client that
/// follows several streams sleeps on.
pub fn open_listeners(
    node: &Node<ipc::Service>,
    topics: &Topics,
    topics_of_interest: &[Topic],
) -> Result<Vec<iceoryx2::port::listener::Listener<ipc::Service>>, MsgError> {
    topics_of_interest
        .iter()
        .map(|&t| open_events(node, topics, t).and_then(|e| e.listener()))
        .collect()
}

/// Opens `control`. QoS: [`CONTROL_QOS`].
pub fn open_control(
    node: &Node<ipc::Service>,
    topics: &Topics,
) -> Result<ControlService, MsgError> {
    let name = topics.service_name(Topic::Control);
    let q = &CONTROL_QOS;
    let service = node
        .service_builder(&name)
        .request_response::<ControlRequest, ControlResponse>()
        .enable_safe_overflow_for_requests(q.safe_overflow)
        .enable_safe_overflow_for_responses(q.safe_overflow)
        .max_active_requests_per_client(q.max_active_requests_per_client)
        .max_response_buffer_size(q.max_response_buffer_size)
        .max_servers(q.max_servers)
        .max_clients(q.max_clients)
        .max_nodes(q.max_nodes)
        .open_or_create()
        .map_err(|e| open_error(&name, "request-response", e))?;
    Ok(ControlService { service })
}

/// The iceoryx2 configuration dmloc uses: the library defaults, built in code so that
/// no config file lookup (and its "No config file was loaded" warning) happens.
pub fn default_config() -> Config {
    Config::default()
}

/// Creates a node named `name` with [`default_config`].
///
/// The node handles SIGINT/SIGTERM as termination requests (reported by `Node::wait`
/// and `WaitSet`), so a service loop must wait through them to stop on a signal.
pub fn create_node(name: &str) -> Result<Node<ipc::Service>, MsgError> {
    create_node_with_config(name, &default_config())
}

/// Creates a node named `name` with an explicit configuration (e.g. one loaded from the
/// project's iceoryx2 config file, or an isolated one for tests).
pub fn create_node_with_config(
    name: &str,
    config: &Config,
) -> Result<Node<ipc::Service>, MsgError> {
    let node_name = NodeName::new(name).map_err(|e| MsgError::InvalidNodeName {
        name: name.to_owned(),
        cause: std::sync::Arc::new(e),
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .create::<ipc::Service>()
        .map_err(|e| MsgError::Node {
            name: name.to_owned(),
            cause: std::sync::Arc::new(e),
        })
}

/// Outcome of [`cleanup_dead_nodes`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes whose resources are now removed.
    pub cleaned: usize,
    /// Dead nodes that could not be cleaned (permissions, or another process still busy
    /// cleaning after the timeout).
    pub failed: usize,
}

/// How long to wait for another process that is cleaning the same dead node.
const CLEANUP_TIMEOUT: Duration = Duration::from_millis(500);

/// Removes the stale resources of every dead node under `config` (processes that died
/// without dropping their node, e.g. SIGKILL), so a restarted process finds its
/// services and port slots free. The supervisor calls it before each restart.
pub fn cleanup_dead_nodes(config: &Config) -> Result<CleanupReport, MsgError> {
    let mut report = CleanupReport::default();
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            match view.blocking_remove_stale_resources(CLEANUP_TIMEOUT) {
                Ok(()) => report.cleaned += 1,
                Err(_) => report.failed += 1,
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| MsgError::Cleanup {
        cause: std::sync::Arc::new(e),
    })?;
    Ok(report)
}
