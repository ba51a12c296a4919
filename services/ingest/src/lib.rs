//! camera-ingest: publishes camera frames, odometry and ground truth on the dmloc topics,
//! from the simulated car park (rendered live), a recorded dataset (at a chosen
//! real-time factor) or a ROS 2 robot's camera and odometry (`ros2`, live). Frames are loaned from shared memory and written in place.
//!
//! A library with a thin binary: `pacing` is the pure core (tested in-process), `source` the sim, dataset and recording sources, `shell` the ports around them.

pub mod pacing;
mod ros2;
mod shell;
pub mod source;

pub use shell::main;
