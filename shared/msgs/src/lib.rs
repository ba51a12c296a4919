//! Payload types of every dmloc topic, and the one place that opens their iceoryx2
//! services.
//!
//! Topics are publish-subscribe services named `{prefix}/{topic}` ([`Topics`]), each with
//! a paired event service of the same name for waking subscribers ([`open_events`]);
//! `control` is request-response. Payloads are `#[repr(C)]`, hole-free and versioned
//! ([`LAYOUT_VERSION`]), with stable `Dmloc*` type names so that clients in other
//! languages can subscribe. Frames and planes are slices loaned from shared memory and
//! written in place.
//!
//! ```no_run
//! use dmloc_msgs::{Header, Pose2, PoseEstimate, Stamped, Topics, create_node, open_pose};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let topics = Topics::from_env_or(dmloc_msgs::DEFAULT_PREFIX)?;
//! let node = create_node("example")?;
//! let pose = open_pose(&node, &topics)?;
//! let publisher = pose.publisher()?;
//! let subscriber = pose.subscriber()?;
//!
//! let estimate = PoseEstimate {
//!     header: Header::new(1, 1_000),
//!     pose_in_map: Pose2::new(1.0, 2.0, 0.5),
//!     ..PoseEstimate::default()
//! };
//! publisher.send_copy(estimate)?;
//! if let Some(sample) = subscriber.receive()? {
//!     sample.payload().check_version()?;
//! }
//! # Ok(())
//! # }
//! ```

#![warn(missing_docs)]

mod control;
mod error;
mod estimate;
mod fixed_str;
mod geometry;
mod header;
mod health;
mod sensors;
mod services;
mod topics;

pub use control::{ANY_FLOOR, CONTROL_MESSAGE_BYTES, ControlKind, ControlRequest, ControlResponse};
pub use error::MsgError;
pub use estimate::{
    BeliefHeader, LikelihoodHeader, MAX_COORDINATE_M, MAX_LIKELIHOOD, MAX_MODES, MAX_PLANE_CELL_M,
    MAX_PLANE_SIDE, MAX_PLANES, MIN_PLANE_CELL_M, PlaneGeometry, PoseEstimate, PoseStatus,
    check_likelihoods,
};
pub use fixed_str::{read_fixed_str, write_fixed_str};
pub use geometry::{Covariance3, Mode, Pose2};
pub use header::{Header, LAYOUT_VERSION, Stamped};
pub use health::{
    Health, LAST_ERROR_BYTES, MAX_SERVICES, SERVICE_NAME_BYTES, ServiceHealth, ServiceState,
};
pub use sensors::{FrameHeader, GroundTruth, MAX_CAMERAS, Odometry, PixelFormat, odometry_flags};
pub use services::{
    BELIEF_QOS, BeliefService, CONTROL_QOS, CleanupReport, ControlQos, ControlService, EVENT_QOS,
    EventQos, Events, FRAMES_QOS, FramesService, GROUND_TRUTH_QOS, GroundTruthService, HEALTH_QOS,
    HealthService, LIKELIHOOD_QOS, LikelihoodService, MAX_NODES, ODOMETRY_QOS, OdometryService,
    POSE_QOS, PoseService, PubSub, PubSubQos, SlicePubSub, cleanup_dead_nodes, create_node,
    create_node_with_config, default_config, open_belief, open_control, open_events, open_frames,
    open_ground_truth, open_health, open_likelihood, open_listeners, open_odometry, open_pose,
};
pub use topics::{DEFAULT_PREFIX, PREFIX_ENV, Topic, Topics};

/// The iceoryx2 crate this one is built against, so users name the same version.
pub use iceoryx2;

#[cfg(test)]
mod tests;
