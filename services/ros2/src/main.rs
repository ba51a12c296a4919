//! dmloc-ros2: the ROS 2 bridge. Publishes the pose (`/amcl_pose`), the `map → odom`
//! transform, the belief and the status on DDS with ROS 2's message types, and takes
//! `/initialpose` and re-localisation requests to the grid.

fn main() -> std::process::ExitCode {
    dmloc_ros2::main()
}
