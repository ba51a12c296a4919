//! dmloc-ros2: the ROS 2 bridge. A client of the graph like any other (it subscribes to
//! the pose and the belief, and asks the grid's `control` service), it speaks ROS 2's
//! standard message types over DDS with nav2 amcl's names and QoS by default:
//!
//! - out: `/amcl_pose` (`geometry_msgs/msg/PoseWithCovarianceStamped`, frame `map`, the
//!   3 × 3 covariance at x, y, yaw of the 6 × 6), `/tf` (`map → odom`, future-dated by
//!   `ros2.transform_tolerance_s`), the belief marginal (`nav_msgs/msg/OccupancyGrid`)
//!   and the status, entropy and modes (`diagnostic_msgs/msg/DiagnosticArray`);
//! - in: `/initialpose` (set the pose, its covariance honoured), a global
//!   re-localisation as a `std_srvs/srv/Empty` service and as a `std_msgs/msg/Empty`
//!   topic.
//!
//! Pure Rust (RustDDS through `ros2-client`): nothing of ROS is needed to build or run
//! it. `msgs` holds the message types, `convert` the pure conversions (tested here), the
//! shell the ports.

pub mod convert;
pub mod dds;
pub mod msgs;
pub mod sensors;
mod shell;

pub use shell::main;
