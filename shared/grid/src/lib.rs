//! Grid-based Markov localisation with convolutional odometry (Mendez et al., ICRA 2021).
//!
//! The belief is a `[Θ × Y × X]` f32 volume over (heading, y, x) in the `map` frame. Each
//! cycle moves it with odometry ([`MarkovFilter::predict`], applied lazily as whole-cell
//! shifts plus a Gaussian blur), multiplies it by a likelihood plane from the sensor model
//! ([`MarkovFilter::correct`]) and reads a pose off it ([`MarkovFilter::extract`]).
//!
//! The filter logic lives in [`MarkovFilter`]; the volume itself lives in a
//! [`VolumeBackend`]: [`CpuBackend`] here (rayon), a GPU backend elsewhere. The dense
//! stacked-kernel convolution of the paper ([`motion::apply_dense`]) is the reference the
//! fast separable form is tested against.

// 3 × 3 covariance code reads best with explicit indices.
#![allow(clippy::needless_range_loop)]

pub mod cpu;
pub mod extract;
pub mod filter;
pub mod geometry;
pub mod localiser;
pub mod motion;
pub mod odometry;
pub mod sensor;
mod simd;

pub use cpu::CpuBackend;
pub use extract::{ExtractParams, Mode, PoseEstimate, PoseStatus};
pub use filter::{CorrectReport, FilterParams, MarkovFilter, RecoveryParams, VolumeBackend};
pub use geometry::{GridGeometry, Pose2, wrap_angle};
pub use localiser::{
    Applied, Drops, Localiser, MAX_ODOMETRY_COORDINATE_M, OdometryLimits, Rejected,
};
pub use odometry::{
    Kernel1d, KernelLimits, MotionAccumulator, MotionNoise, MotionStep, OdometryDelta,
};
pub use sensor::{PlaneView, ResampleStats};

/// Belief values below this are stored as zero. The belief sums to one, so nothing this
/// small matters; without it Gaussian tails decay into subnormal floats, which x86 CPUs
/// multiply about a hundred times slower than normal ones.
pub const FLUSH_BELOW: f32 = 1e-30;

impl From<dmloc_geometry::GeometryError> for GridError {
    fn from(e: dmloc_geometry::GeometryError) -> Self {
        match e {
            dmloc_geometry::GeometryError::NonFiniteOdometry => GridError::NonFiniteOdometry,
            other => GridError::Noise(other),
        }
    }
}

/// Which backend holds the belief volume (`grid.backend`). The CPU backend lives here;
/// `dmloc-grid-wgpu` opens the one chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "lowercase")
)]
pub enum BackendChoice {
    /// wgpu on a real GPU adapter, else the CPU backend.
    Auto,
    /// wgpu on any adapter (software ones included); none is an error.
    Wgpu,
    /// The CPU backend.
    Cpu,
}

impl BackendChoice {
    /// The name as a config file spells it.
    pub fn as_str(&self) -> &'static str {
        match self {
            BackendChoice::Auto => "auto",
            BackendChoice::Wgpu => "wgpu",
            BackendChoice::Cpu => "cpu",
        }
    }
}

/// Everything that can go wrong in the grid library.
#[derive(Debug, thiserror::Error)]
pub enum GridError {
    #[error("grid geometry: {0}")]
    Geometry(String),
    #[error("{0}")]
    Noise(dmloc_geometry::GeometryError),
    #[error("motion kernel: {0}")]
    Kernel(String),
    #[error("likelihood plane: {0}")]
    Plane(String),
    #[error("sensor floor must be in (0, 1], got {0}")]
    Floor(f32),
    #[error("initial pose: {0}")]
    InitialPose(String),
    #[error("odometry is not finite (NaN or infinite)")]
    NonFiniteOdometry,
    #[error("belief has {got} cells, the grid needs {want}")]
    BeliefSize { got: usize, want: usize },
    #[error("extraction: {0}")]
    Extract(String),
    #[error("recovery: {0}")]
    Recovery(String),
    #[error("backend {backend}: {message}")]
    Backend {
        backend: &'static str,
        message: String,
    },
}
