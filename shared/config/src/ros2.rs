//! `[ros2]`: the optional ROS 2 bridge (`dmloc-ros2`): nav2's topic names, frames and
//! QoS by default, every one of them configurable.

use crate::{ConfigError, MAX_DURATION_S, invalid};
use serde::{Deserialize, Serialize};

/// Reliability of a DDS endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Reliability {
    /// Every sample is delivered (retransmitted) while it is in the history.
    Reliable,
    /// Samples may be lost; nothing is retransmitted.
    BestEffort,
}

/// Durability of a DDS endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Durability {
    /// A late joiner gets nothing published before it matched.
    Volatile,
    /// A late joiner gets the writer's history (amcl's `/amcl_pose`, a map).
    TransientLocal,
}

/// How a ROS 2 service's request and reply are laid out on DDS: each RMW has its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ServiceMapping {
    /// `rmw_fastrtps` (ROS 2's default RMW) and Connext's extended mapping: the request
    /// id in the sample's inline QoS.
    Enhanced,
    /// `rmw_cyclonedds`: the client's GUID and a sequence number before the payload.
    Cyclone,
    /// The RPC over DDS "basic" mapping: a request header in the payload.
    Basic,
}

/// The QoS of one ROS 2 topic, in ROS 2's vocabulary (history is always keep-last).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Qos {
    /// `reliable` or `best-effort`.
    pub reliability: Reliability,
    /// `volatile` or `transient-local`.
    pub durability: Durability,
    /// Keep-last depth, samples (1..=1000).
    pub depth: u32,
}

impl Ros2Qos {
    const fn new(reliability: Reliability, durability: Durability, depth: u32) -> Self {
        Self {
            reliability,
            durability,
            depth,
        }
    }
}

/// `[ros2]`: what the bridge publishes and takes, on which names, frames and QoS.
/// Topic names are absolute ROS 2 names (`/amcl_pose`); an empty name turns that
/// topic (or service) off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2 {
    /// Start `dmloc-ros2` with the graph (supervised like the other services).
    pub enabled: bool,
    /// DDS domain (`ROS_DOMAIN_ID`), 0..=232.
    pub domain_id: u16,
    /// The bridge's ROS 2 node name.
    pub node_name: String,
    /// The map frame (`frame_id` of the pose, the belief and the transform's parent).
    pub map_frame: String,
    /// The odometry frame (the transform's child, as amcl's `odom_frame_id`).
    pub odom_frame: String,
    /// The vehicle's frame (the odometry input's `child_frame_id`).
    pub base_frame: String,
    /// The `map → odom` transform is stamped this far in the future, seconds (amcl's
    /// `transform_tolerance`: it stays usable until the next pose).
    pub transform_tolerance_s: f64,
    /// `geometry_msgs/msg/PoseWithCovarianceStamped`, as amcl's.
    pub pose_topic: String,
    /// `tf2_msgs/msg/TFMessage` carrying `map → odom`.
    pub tf_topic: String,
    /// `nav_msgs/msg/OccupancyGrid`: the belief's xy marginal, 0..100 per cell, scaled
    /// so the most probable cell is 100.
    pub belief_topic: String,
    /// At most one belief grid per this many seconds (0: every one the grid publishes).
    pub belief_period_s: f64,
    /// `diagnostic_msgs/msg/DiagnosticArray`: status, entropy and modes per pose.
    pub status_topic: String,
    /// `geometry_msgs/msg/PoseWithCovarianceStamped` in: set the pose (covariance used).
    pub initial_pose_topic: String,
    /// `std_msgs/msg/Empty` in: global re-localisation.
    pub relocalise_topic: String,
    /// `std_srvs/srv/Empty` service: global re-localisation (amcl's name).
    pub relocalise_service: String,
    /// The RMW the service's callers use: `enhanced` (rmw_fastrtps, ROS 2's default),
    /// `cyclone` (rmw_cyclonedds) or `basic`.
    pub service_mapping: ServiceMapping,
    /// `nav_msgs/msg/Odometry` in, when `source.kind = "ros2"`: the robot's odometry
    /// (`header.frame_id` = `odom_frame`, `child_frame_id` = `base_frame`).
    pub odom_topic: String,
    /// `sensor_msgs/msg/Image` in, when `source.kind = "ros2"`: the camera, of
    /// `source.frame_size`, encoded `rgb8`, `bgr8`, `rgba8`, `bgra8` or `mono8`.
    pub image_topic: String,
    /// QoS of the sensor inputs (ROS 2's sensor-data profile: best-effort, volatile,
    /// depth 10; a best-effort reader takes reliable writers too).
    pub sensor_qos: Ros2Qos,
    /// QoS of `pose_topic` (amcl: reliable, transient-local, depth 1).
    pub pose_qos: Ros2Qos,
    /// QoS of `tf_topic` (tf2: reliable, volatile, depth 100).
    pub tf_qos: Ros2Qos,
    /// QoS of `belief_topic` (a map's: reliable, transient-local, depth 1).
    pub belief_qos: Ros2Qos,
    /// QoS of `status_topic`.
    pub status_qos: Ros2Qos,
    /// QoS of the inputs (`initial_pose_topic`, `relocalise_topic`; rclpy's default:
    /// reliable, volatile, depth 10).
    pub input_qos: Ros2Qos,
}

impl Default for Ros2 {
    fn default() -> Self {
        use Durability::{TransientLocal, Volatile};
        use Reliability::Reliable;
        Self {
            enabled: false,
            domain_id: 0,
            node_name: "dmloc".into(),
            map_frame: "map".into(),
            odom_frame: "odom".into(),
            base_frame: "base_link".into(),
            transform_tolerance_s: 0.1,
            pose_topic: "/amcl_pose".into(),
            tf_topic: "/tf".into(),
            belief_topic: "/dmloc/belief".into(),
            belief_period_s: 0.5,
            status_topic: "/dmloc/status".into(),
            initial_pose_topic: "/initialpose".into(),
            relocalise_topic: "/dmloc/relocalise".into(),
            relocalise_service: "/reinitialize_global_localization".into(),
            service_mapping: ServiceMapping::Enhanced,
            odom_topic: "/odom".into(),
            image_topic: "/camera/image_raw".into(),
            sensor_qos: Ros2Qos::new(Reliability::BestEffort, Volatile, 10),
            pose_qos: Ros2Qos::new(Reliable, TransientLocal, 1),
            tf_qos: Ros2Qos::new(Reliable, Volatile, 100),
            belief_qos: Ros2Qos::new(Reliable, TransientLocal, 1),
            status_qos: Ros2Qos::new(Reliable, Volatile, 10),
            input_qos: Ros2Qos::new(Reliable, Volatile, 10),
        }
    }
}

/// Whether `name` is an absolute ROS 2 topic name: `/` then tokens of letters, digits
/// and `_` separated by single `/`, no token starting with a digit, no trailing `/`.
pub fn is_ros2_topic_name(name: &str) -> bool {
    let Some(rest) = name.strip_prefix('/') else {
        return false;
    };
    !rest.is_empty()
        && rest.split('/').all(|token| {
            token
                .chars()
                .next()
                .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                && token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        })
}

/// Whether `name` is a usable tf frame id: non-empty, no leading `/` (tf2 refuses it),
/// printable ASCII without spaces.
fn is_frame_id(name: &str) -> bool {
    !name.is_empty() && !name.starts_with('/') && name.chars().all(|c| c.is_ascii_graphic())
}

impl Ros2 {
    /// Checks every value a parse cannot; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        // ROS 2's own limit: the domain id maps to UDP ports below 65536.
        if self.domain_id > 232 {
            return Err(invalid("ros2.domain_id", self.domain_id, "must be 0..=232"));
        }
        let node_ok = self
            .node_name
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && self
                .node_name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !node_ok {
            return Err(invalid(
                "ros2.node_name",
                &self.node_name,
                "must be letters, digits and '_', not starting with a digit",
            ));
        }
        for (key, v) in [
            ("ros2.map_frame", &self.map_frame),
            ("ros2.odom_frame", &self.odom_frame),
            ("ros2.base_frame", &self.base_frame),
        ] {
            if !is_frame_id(v) {
                return Err(invalid(
                    key,
                    v,
                    "must be a non-empty frame id without spaces or a leading '/'",
                ));
            }
        }
        if self.map_frame == self.odom_frame {
            return Err(invalid(
                "ros2.odom_frame",
                &self.odom_frame,
                "must differ from ros2.map_frame",
            ));
        }
        if self.base_frame == self.odom_frame || self.base_frame == self.map_frame {
            return Err(invalid(
                "ros2.base_frame",
                &self.base_frame,
                "must differ from ros2.odom_frame and ros2.map_frame",
            ));
        }
        for (key, v) in [
            ("ros2.transform_tolerance_s", self.transform_tolerance_s),
            ("ros2.belief_period_s", self.belief_period_s),
        ] {
            if !(v.is_finite() && (0.0..=MAX_DURATION_S).contains(&v)) {
                return Err(invalid(key, v, "must be ≥ 0 and at most a day (86400)"));
            }
        }
        let topics = [
            ("ros2.pose_topic", &self.pose_topic),
            ("ros2.tf_topic", &self.tf_topic),
            ("ros2.belief_topic", &self.belief_topic),
            ("ros2.status_topic", &self.status_topic),
            ("ros2.initial_pose_topic", &self.initial_pose_topic),
            ("ros2.relocalise_topic", &self.relocalise_topic),
            ("ros2.relocalise_service", &self.relocalise_service),
            ("ros2.odom_topic", &self.odom_topic),
            ("ros2.image_topic", &self.image_topic),
        ];
        for (key, v) in topics {
            if !v.is_empty() && !is_ros2_topic_name(v) {
                return Err(invalid(
                    key,
                    v,
                    "must be an absolute ROS 2 name like \"/amcl_pose\" (or \"\" for off)",
                ));
            }
        }
        for (i, (key, a)) in topics.iter().enumerate() {
            if a.is_empty() {
                continue;
            }
            if let Some((other, _)) = topics[i + 1..].iter().find(|(_, b)| b == a) {
                return Err(invalid(key, a, format!("is also {other}")));
            }
        }
        for (key, q) in [
            ("ros2.pose_qos.depth", self.pose_qos),
            ("ros2.tf_qos.depth", self.tf_qos),
            ("ros2.belief_qos.depth", self.belief_qos),
            ("ros2.status_qos.depth", self.status_qos),
            ("ros2.input_qos.depth", self.input_qos),
            ("ros2.sensor_qos.depth", self.sensor_qos),
        ] {
            if !(1..=1000).contains(&q.depth) {
                return Err(invalid(key, q.depth, "must be 1..=1000"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_names_follow_ros2_rules() {
        for ok in ["/amcl_pose", "/tf", "/dmloc/belief", "/_x/y2"] {
            assert!(is_ros2_topic_name(ok), "{ok}");
        }
        for bad in ["amcl_pose", "/", "/a//b", "/a/", "/2d", "/a b", "/a-b", ""] {
            assert!(!is_ros2_topic_name(bad), "{bad}");
        }
    }

    #[test]
    fn the_defaults_are_valid_and_bad_values_name_their_key() {
        Ros2::default().validate().unwrap();
        type Spoil = fn(&mut Ros2);
        let cases: [(&str, Spoil); 7] = [
            ("ros2.domain_id", |r| r.domain_id = 300),
            ("ros2.node_name", |r| r.node_name = "9x".into()),
            ("ros2.map_frame", |r| r.map_frame = "/map".into()),
            ("ros2.odom_frame", |r| r.odom_frame = "map".into()),
            ("ros2.transform_tolerance_s", |r| {
                r.transform_tolerance_s = f64::NAN
            }),
            ("ros2.pose_topic", |r| r.pose_topic = "/tf".into()),
            ("ros2.input_qos.depth", |r| r.input_qos.depth = 0),
        ];
        for (key, spoil) in cases {
            let mut r = Ros2::default();
            spoil(&mut r);
            let e = r.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
    }
}
