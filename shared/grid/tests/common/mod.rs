//! What several of these test files share: a small seeded generator, the odometry noise
//! of the small test grids, and the kidnapping tests' grid and tracking parameters.

#![allow(dead_code)] // each test file uses its part

use dmloc_grid::{
    ExtractParams, FilterParams, GridGeometry, KernelLimits, MotionNoise, RecoveryParams,
};

/// Small deterministic generator (xorshift): each case from one seed.
pub struct Rng(pub u64);

impl Rng {
    /// The next value in [0, 1).
    pub fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Mild odometry noise for the small test grids.
pub const NOISE: MotionNoise = MotionNoise {
    alpha1: 0.01,
    alpha2: 0.001,
    alpha3: 0.01,
    alpha4: 0.001,
};

/// The kidnapping tests' grid: 80 × 40 cells of 0.5 m, 12 headings.
pub fn kidnap_geometry() -> GridGeometry {
    GridGeometry::new(0.0, 0.0, 0.5, 80, 40, 12).unwrap()
}

/// A filter on [`kidnap_geometry`] with the embedded config's sensor floor (0.5) and the
/// given recovery.
pub fn tracking_params(recovery: RecoveryParams) -> FilterParams {
    FilterParams {
        geometry: kidnap_geometry(),
        noise: NOISE,
        kernel: KernelLimits {
            theta: 3,
            y: 5,
            x: 5,
        },
        sensor_floor: 0.5,
        extract: ExtractParams::default(),
        recovery,
    }
}
