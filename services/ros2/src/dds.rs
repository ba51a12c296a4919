//! Joining DDS as a ROS 2 node and opening topics from the config's names and QoS.

use anyhow::{Context as _, Result, anyhow};
use dmloc_config::{Ros2, Ros2Qos};
use ros2_client::dds::rustdds::Topic;
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile,
};

/// A ROS 2 message type: package and name (`geometry_msgs`, `PoseWithCovarianceStamped`).
pub type RosType = (&'static str, &'static str);

/// `geometry_msgs/msg/PoseWithCovarianceStamped`.
pub const POSE_WITH_COVARIANCE: RosType = ("geometry_msgs", "PoseWithCovarianceStamped");
/// `tf2_msgs/msg/TFMessage`.
pub const TF_MESSAGE: RosType = ("tf2_msgs", "TFMessage");
/// `nav_msgs/msg/OccupancyGrid`.
pub const OCCUPANCY_GRID: RosType = ("nav_msgs", "OccupancyGrid");
/// `diagnostic_msgs/msg/DiagnosticArray`.
pub const DIAGNOSTIC_ARRAY: RosType = ("diagnostic_msgs", "DiagnosticArray");
/// `std_msgs/msg/Empty`.
pub const EMPTY: RosType = ("std_msgs", "Empty");
/// `nav_msgs/msg/Odometry`.
pub const ODOMETRY: RosType = ("nav_msgs", "Odometry");
/// `sensor_msgs/msg/Image`.
pub const IMAGE: RosType = ("sensor_msgs", "Image");

/// The config's QoS in ros2-client's terms (keep-last history).
pub fn qos(q: &Ros2Qos) -> QosProfile {
    use ros2_client::qos::{Durability, History, Reliability, WhenFull};
    QosProfile::publisher_default()
        .reliability(match q.reliability {
            dmloc_config::Reliability::Reliable => Reliability::Reliable {
                when_full: WhenFull::DEFAULT,
            },
            dmloc_config::Reliability::BestEffort => Reliability::BestEffort,
        })
        .durability(match q.durability {
            dmloc_config::Durability::Volatile => Durability::Volatile,
            dmloc_config::Durability::TransientLocal => Durability::TransientLocal,
        })
        .history(History::KeepLast {
            depth: q.depth as usize,
        })
}

/// A ROS 2 name from a validated absolute topic name (`/a/b/c`).
pub fn name(key: &str, topic: &str) -> Result<Name> {
    Name::parse(topic).map_err(|e| anyhow!("{key} = {topic:?}: {e:?}"))
}

/// Joins `ros2.domain_id` as node `ros2.node_name` (no rosout: dmloc logs itself).
pub fn join(r: &Ros2) -> Result<(Context, Node)> {
    let context = Context::with_options(ContextOptions::new().domain_id(r.domain_id))
        .with_context(|| format!("joining DDS domain {} (ros2.domain_id)", r.domain_id))?;
    let node = context
        .new_node(
            NodeName::new("/", &r.node_name)
                .map_err(|e| anyhow!("ros2.node_name = {:?}: {e:?}", r.node_name))?,
            NodeOptions::new().enable_rosout(false),
        )
        .context("creating the ROS 2 node")?;
    Ok((context, node))
}

/// The DDS topic for config key `key` (`topic` "" is off: None), of type `ty`.
pub fn topic(
    node: &Node,
    key: &str,
    topic: &str,
    ty: RosType,
    q: &Ros2Qos,
) -> Result<Option<Topic>> {
    if topic.is_empty() {
        return Ok(None);
    }
    node.create_topic(
        &name(key, topic)?,
        MessageTypeName::new(ty.0, ty.1),
        &qos(q),
    )
    .with_context(|| format!("{key} {topic}"))
    .map(Some)
}
