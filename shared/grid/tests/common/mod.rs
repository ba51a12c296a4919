//! What several of these test files share: a small seeded generator and the odometry
//! noise of the small test grids.

#![allow(dead_code)] // each test file uses its part

use dmloc_grid::MotionNoise;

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
