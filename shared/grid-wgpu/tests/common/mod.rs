//! Shared by the GPU tests: the device (or a failure naming the driver), a seeded generator and
//! comparisons.

#![allow(dead_code)]

use dmloc_grid::{GridGeometry, Kernel1d, Mode, MotionStep, PoseEstimate, wrap_angle};
use dmloc_grid_wgpu::{GpuContext, Preference};

/// Any wgpu adapter (lavapipe where there is no GPU). A missing adapter fails the test,
/// naming the driver to install: a GPU test that silently passes proves nothing. Only
/// `DMLOC_SKIP_GPU_TESTS=1` turns that into a visible skip (returns None).
pub fn gpu() -> Option<GpuContext> {
    let skip = std::env::var("DMLOC_SKIP_GPU_TESTS").is_ok_and(|v| v == "1");
    match GpuContext::open(Preference::Wgpu) {
        Ok(Some(ctx)) => Some(ctx),
        Ok(None) => unreachable!("Preference::Wgpu never falls back"),
        Err(e) => {
            assert!(
                skip,
                "{e}: install a Vulkan driver (apt-get install mesa-vulkan-drivers), or set DMLOC_SKIP_GPU_TESTS=1 to skip the GPU tests"
            );
            eprintln!("SKIPPED (DMLOC_SKIP_GPU_TESTS=1): no wgpu adapter: {e}");
            None
        }
    }
}

/// SplitMix64: deterministic inputs without a dependency.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    pub fn int(&mut self, lo: i64, hi_inclusive: i64) -> i64 {
        lo + (self.next_u64() % (hi_inclusive - lo + 1) as u64) as i64
    }
}

/// A random grid in the small test range: Θ 8..12, 20..40 cells a side.
pub fn random_geometry(rng: &mut Rng) -> GridGeometry {
    let nx = rng.int(20, 40) as usize;
    let ny = rng.int(20, 40) as usize;
    let nt = rng.int(8, 12) as usize;
    GridGeometry::new(-3.0, 2.0, 0.5, nx, ny, nt).expect("valid test geometry")
}

/// Random positive values spanning many decades, a few below the subnormal flush and a
/// few exact zeros, as a belief that has been multiplied many times looks.
pub fn random_volume(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| match rng.int(0, 49) {
            0 => 0.0,
            1 => 1e-33,
            2 => 1e-38,
            _ => (10f64.powf(rng.range(-12.0, 0.0))) as f32,
        })
        .collect()
}

/// A Gaussian, or (one time in three) random lopsided taps: a symmetric kernel would
/// hide a tap applied the wrong way round.
pub fn random_kernel(rng: &mut Rng, max_radius: usize, max_sigma: f64) -> Kernel1d {
    if rng.int(0, 2) == 0 {
        let len = 2 * rng.int(0, max_radius as i64) as usize + 1;
        let raw: Vec<f64> = (0..len).map(|_| rng.unit() + 0.01).collect();
        let sum: f64 = raw.iter().sum();
        Kernel1d {
            taps: raw.iter().map(|w| (w / sum) as f32).collect(),
        }
    } else {
        Kernel1d::gaussian(
            rng.range(0.0, max_sigma),
            rng.int(1, max_radius as i64) as usize,
        )
    }
}

/// A motion step with independent random shifts and kernels per channel.
pub fn random_step(rng: &mut Rng, ntheta: usize) -> MotionStep {
    let mut s = MotionStep::identity(ntheta);
    for c in 0..ntheta {
        s.shift_x[c] = rng.int(-3, 3) as i32;
        s.shift_y[c] = rng.int(-3, 3) as i32;
        s.kernel_x[c] = random_kernel(rng, 5, 2.5);
        s.kernel_y[c] = random_kernel(rng, 5, 2.5);
    }
    s.shift_theta = rng.int(-13, 13) as i32;
    s.kernel_theta = random_kernel(rng, 3, 1.5);
    s
}

/// Every |a − b| ≤ rel · max|b| (and both have the same length).
pub fn assert_close(a: &[f32], b: &[f32], rel: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let max = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let (i, worst) = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .enumerate()
        .fold((0, 0.0f32), |w, (i, d)| if d > w.1 { (i, d) } else { w });
    assert!(
        worst <= rel * max,
        "{what}: cell {i}: {} vs {} (|Δ| = {worst:e}, allowed {:e})",
        a[i],
        b[i],
        rel * max
    );
}

pub fn rel_diff(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

/// Mean resultant length below which a heading is undefined: its yaw, and the θ rows of
/// the covariance (taken about that yaw), are then arbitrary on any backend.
pub const HEADING_DEFINED: f64 = 0.05;

/// Two estimates agree: positions within 1e-5 of the map extent, the heading's resultant
/// vector (concentration · (cos, sin) yaw) within 1e-5 (so yaw within 1e-5 rad for a
/// sharp heading), masses and concentrations within 1e-5, covariance within 1e-4 of its
/// largest entry (θ rows only where the heading is defined), entropy within 1e-5
/// relative, same status and mode count. Returns the largest position difference.
pub fn assert_same_estimate(
    a: &PoseEstimate,
    b: &PoseEstimate,
    g: &GridGeometry,
    what: &str,
) -> f64 {
    let (w, h) = g.extent_m();
    let tol = 1e-5 * w.max(h);
    assert_eq!(a.status, b.status, "{what}: status");
    assert_eq!(a.modes.len(), b.modes.len(), "{what}: modes");
    let mut worst = 0.0f64;
    let resultant = |m: &Mode| {
        let (s, c) = m.pose_in_map.yaw_rad.sin_cos();
        (m.heading_concentration * c, m.heading_concentration * s)
    };
    for (i, (ma, mb)) in a.modes.iter().zip(&b.modes).enumerate() {
        let (pa, pb) = (ma.pose_in_map, mb.pose_in_map);
        let d = (pa.x_m - pb.x_m).abs().max((pa.y_m - pb.y_m).abs());
        worst = worst.max(d);
        assert!(d < tol, "{what}: mode {i} at {pa:?} vs {pb:?}");
        let (ra, rb) = (resultant(ma), resultant(mb));
        assert!(
            (ra.0 - rb.0).hypot(ra.1 - rb.1) < 1e-5,
            "{what}: mode {i} heading {ma:?} vs {mb:?}"
        );
        if mb.heading_concentration > HEADING_DEFINED {
            let dyaw = wrap_angle(pa.yaw_rad - pb.yaw_rad).abs();
            assert!(
                dyaw < 1e-5 / mb.heading_concentration,
                "{what}: mode {i} yaw {pa:?} vs {pb:?}"
            );
        }
        assert!(
            (ma.mass - mb.mass).abs() < 1e-5,
            "{what}: mode {i} mass {ma:?} vs {mb:?}"
        );
    }
    let (pa, pb) = (a.pose_in_map, b.pose_in_map);
    assert!(
        (pa.x_m - pb.x_m).abs() < tol && (pa.y_m - pb.y_m).abs() < tol,
        "{what}: pose {pa:?} vs {pb:?}"
    );
    let heading = b
        .modes
        .first()
        .is_some_and(|m| m.heading_concentration > HEADING_DEFINED);
    let n = if heading { 3 } else { 2 };
    let scale = b
        .covariance
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (a.covariance[i][j], b.covariance[i][j]);
            assert!(
                (x - y).abs() <= 1e-4 * scale,
                "{what}: covariance[{i}][{j}] {x} vs {y}"
            );
        }
    }
    assert!(
        (a.entropy_nats - b.entropy_nats).abs() <= 1e-5 * b.entropy_nats.abs().max(1.0),
        "{what}: entropy {} vs {}",
        a.entropy_nats,
        b.entropy_nats
    );
    worst
}
