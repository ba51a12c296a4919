//! The synthetic multi-storey car park: a seeded world generator, a camera renderer,
//! scripted trajectories with noisy odometry, and the dataset format on disk.

pub mod dataset;
pub mod layout;
pub mod odometry;
pub mod params;
pub mod pictures;
pub mod render;
pub mod rng;
pub mod routes;
pub mod trajectory;

pub use layout::{Layout, Material, Solid};
pub use params::{CameraParams, DayParams, WorldParams};
pub use render::{Scene, Surface};

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error("{0}")]
    Invalid(String),
}
