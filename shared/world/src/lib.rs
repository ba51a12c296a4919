//! The synthetic multi-storey car park: a seeded world generator, a camera renderer,
//! scripted trajectories with noisy odometry, and the dataset format on disk.

#![warn(missing_docs)]

pub mod dataset;
pub mod layout;
pub mod odometry;
pub mod params;
pub mod pictures;
pub mod recording;
pub mod render;
pub mod rng;
pub mod routes;
pub mod trajectory;

pub use layout::{Layout, Material, Solid};
pub use params::{CameraParams, DayParams, RigCamera, WorldParams};
pub use render::{Scene, Surface};

/// Everything that can go wrong while generating, writing or reading a world or dataset.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// A file could not be read, written or parsed.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// A parameter out of range, or a request the dataset cannot serve (a missing frame).
    #[error("{0}")]
    Invalid(String),
}
