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
pub mod floors;
pub mod geometry;
pub mod localiser;
pub mod motion;
pub mod odometry;
pub mod sensor;
mod simd;

pub use cpu::CpuBackend;
pub use extract::{ExtractParams, Mode, PoseEstimate, PoseStatus};
pub use filter::{
    CorrectReport, FilterParams, MarkovFilter, Mix, RecoveryParams, RelocaliserParams,
    VolumeBackend,
};
pub use floors::{CellRect, Floors, Ramp, Uphill};
pub use geometry::{GridGeometry, Pose2, wrap_angle};
pub use localiser::{
    Applied, Drops, Localiser, MAX_ODOMETRY_COORDINATE_M, OdometryLimits, Rejected,
};
pub use odometry::{
    Kernel1d, KernelLimits, MotionAccumulator, MotionNoise, MotionStep, OdometryDelta,
};
pub use sensor::{ConfidenceParams, PlaneView, ResampleStats};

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
    /// A [`GridGeometry`] with a bad cell size, origin or cell count, or a backend built
    /// for another geometry than the filter's.
    #[error("grid geometry: {0}")]
    Geometry(String),
    /// A [`MotionNoise`] parameter that is negative or not finite.
    #[error("{0}")]
    Noise(dmloc_geometry::GeometryError),
    /// [`KernelLimits`] with an even size, or a θ size larger than the number of channels.
    #[error("motion kernel: {0}")]
    Kernel(String),
    /// A likelihood plane that is empty, whose payload does not match its header, or whose
    /// cell size or origin is not usable; or a sensor exponent outside `(0, 1]`.
    #[error("likelihood plane: {0}")]
    Plane(String),
    /// Storeys that cannot be: no floor, a ramp to a floor that does not exist, outside
    /// the grid, too short, or overlapping another on a floor they share.
    #[error("floors: {0}")]
    Floors(String),
    /// `sensor_floor` outside `(0, 1]` (the value given).
    #[error("sensor floor must be in (0, 1], got {0}")]
    Floor(f32),
    /// An initial belief that cannot be built: a non-finite mean or covariance, a
    /// covariance that is not symmetric positive definite, or values that do not sum to
    /// a positive finite total.
    #[error("initial pose: {0}")]
    InitialPose(String),
    /// An odometry reading or increment with a NaN or infinite component.
    #[error("odometry is not finite (NaN or infinite)")]
    NonFiniteOdometry,
    /// A belief loaded into a backend with the wrong number of cells.
    #[error("belief has {got} cells, the grid needs {want}")]
    BeliefSize {
        /// Cells in the values given.
        got: usize,
        /// Cells in the grid (`Θ · Y · X`).
        want: usize,
    },
    /// [`ExtractParams`] out of range: a radius ≤ 0, `top_k` of 0, a status threshold
    /// outside `[0, 1]` or a covariance scale not finite and > 0.
    #[error("extraction: {0}")]
    Extract(String),
    /// [`RecoveryParams`] out of range.
    #[error("recovery: {0}")]
    Recovery(String),
    /// A failure inside a volume backend (for wgpu: device, adapter or kernel errors).
    #[error("backend {backend}: {message}")]
    Backend {
        /// The backend's name, as [`VolumeBackend::name`] gives it (`"wgpu"`, …).
        backend: &'static str,
        /// What went wrong, in the backend's words.
        message: String,
    },
}

/// `n` values in [0, 1) from a 64-bit LCG seeded with `seed`: the unit tests' random
/// volumes and planes, reproducible without a dependency.
#[cfg(test)]
pub(crate) fn test_uniforms(seed: u64, n: usize) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect()
}
