//! What several of these test files share: a small seeded generator, the odometry noise
//! of the small test grids, and the kidnapping tests' grid and tracking parameters.

#![allow(dead_code)] // each test file uses its part

use dmloc_grid::{
    ExtractParams, FilterParams, GridGeometry, KernelLimits, MarkovFilter, MotionNoise, PlaneView,
    PoseStatus, RecoveryParams,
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
        floor_evidence: 0.0,
        sensor_exponent: 1.0,
        confidence: dmloc_grid::ConfidenceParams::OFF,
        extract: ExtractParams::default(),
        recovery,
        exact_turns: false,
    }
}

/// What a filter did in the kidnapping scenario ([`kidnap_run`]).
pub struct KidnapRun {
    /// `ok` poses while tracking.
    pub ok_before: usize,
    /// The largest share of recovery mass mixed in while tracking.
    pub max_injected_before: f64,
    /// `ok` poses more than 1.5 m from the new place after the jump.
    pub ok_wrong_after: usize,
    /// Frames after the jump until the pose is within 1.5 m of the new place for good.
    pub frames_to_recover: usize,
}

/// The kidnapping scenario on [`kidnap_geometry`]: `f` (its belief already at (8, 10))
/// sees `here` for 30 planes, then `there` — the vehicle carried to (30, 10) — for 60.
pub fn kidnap_run(f: &mut MarkovFilter, here: &[f32], there: &[f32]) -> KidnapRun {
    let g = kidnap_geometry();
    let mut run = KidnapRun {
        ok_before: 0,
        max_injected_before: 0.0,
        ok_wrong_after: 0,
        frames_to_recover: 0,
    };
    for _ in 0..30 {
        let r = f
            .correct(&PlaneView::covering(&g, g.nx, g.ny, here))
            .unwrap();
        run.max_injected_before = run.max_injected_before.max(r.injected);
        run.ok_before += usize::from(f.extract().unwrap().status == PoseStatus::Ok);
    }
    let mut last_wrong = 0;
    for k in 1..=60 {
        f.correct(&PlaneView::covering(&g, g.nx, g.ny, there))
            .unwrap();
        let e = f.extract().unwrap();
        if (e.pose_in_map.x_m - 30.0).hypot(e.pose_in_map.y_m - 10.0) > 1.5 {
            last_wrong = k;
            run.ok_wrong_after += usize::from(e.status == PoseStatus::Ok);
        }
    }
    run.frames_to_recover = last_wrong + 1;
    run
}

/// A plane of `background` everywhere but 1 in the square of half-side `half_m` around
/// `(x_m, y_m)` (a calibrated plane's shape).
pub fn square_plane(
    g: &GridGeometry,
    x_m: f64,
    y_m: f64,
    half_m: f64,
    background: f32,
) -> Vec<f32> {
    let mut p = vec![background; g.plane_len()];
    for iy in 0..g.ny {
        for ix in 0..g.nx {
            let (cx, cy) = ((ix as f64 + 0.5) * g.cell_m, (iy as f64 + 0.5) * g.cell_m);
            if (cx - x_m).abs() < half_m && (cy - y_m).abs() < half_m {
                p[iy * g.nx + ix] = 1.0;
            }
        }
    }
    p
}

/// A calibrated plane's shape: 0.02 everywhere but 1 in a 2 m square around each of
/// `peaks`.
pub fn plane_at(g: &GridGeometry, peaks: &[(f64, f64)]) -> Vec<f32> {
    let mut p = vec![0.02f32; g.plane_len()];
    for &(x, y) in peaks {
        for (o, v) in p.iter_mut().zip(square_plane(g, x, y, 1.0, 0.0)) {
            *o = o.max(v);
        }
    }
    p
}
