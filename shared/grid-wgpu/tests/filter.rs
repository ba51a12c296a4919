//! The whole `MarkovFilter` on the GPU backend against the CPU backend: 50 cycles of
//! random odometry and random likelihood planes give the same poses.
//!
//! Tolerances, every cycle: those of `common::assert_same_estimate` (positions within 1e-5
//! of the map extent, here 0.2 mm; yaw within 1e-5 rad where the heading is defined;
//! masses 1e-5; covariance 1e-4 of its largest entry; entropy 1e-5 relative), the
//! correction's agreement within 1e-5 relative, same status, mode count and resets. The
//! two backends differ only in float summation order (≈ 1e-7 per cycle).

mod common;

use common::*;
use dmloc_grid::{
    CpuBackend, ExtractParams, FilterParams, GridGeometry, KernelLimits, MarkovFilter, MotionNoise,
    OdometryDelta, PlaneView, Pose2, RecoveryParams, wrap_angle,
};
use dmloc_grid_wgpu::WgpuBackend;

const PLANE: usize = 16;

/// A smooth heatmap: a bump at the true position and a couple of false ones, as a
/// sensor model that is right most of the time produces.
fn plane(rng: &mut Rng, g: &GridGeometry, truth: Pose2) -> Vec<f32> {
    let (w, h) = g.extent_m();
    let mut bumps = vec![(truth.x_m, truth.y_m, rng.range(0.6, 1.0))];
    for _ in 0..rng.int(0, 3) {
        bumps.push((
            g.origin_x_m + rng.range(0.0, w),
            g.origin_y_m + rng.range(0.0, h),
            rng.range(0.3, 1.2),
        ));
    }
    let cell = w / PLANE as f64;
    (0..PLANE * PLANE)
        .map(|i| {
            let x = g.origin_x_m + ((i % PLANE) as f64 + 0.5) * cell;
            let y = g.origin_y_m + ((i / PLANE) as f64 + 0.5) * cell;
            let v: f64 = bumps
                .iter()
                .map(|&(bx, by, a)| a * (-((x - bx).powi(2) + (y - by).powi(2)) / 8.0).exp())
                .sum();
            v as f32
        })
        .collect()
}

#[test]
fn fifty_random_cycles_give_the_same_poses() {
    let Some(ctx) = gpu() else { return };
    let mut rng = Rng::new(7);
    let geometry = GridGeometry::new(-4.0, 1.0, 0.5, 36, 30, 12).unwrap();
    let params = FilterParams {
        geometry,
        noise: MotionNoise::default(),
        kernel: KernelLimits {
            theta: 7,
            y: 11,
            x: 11,
        },
        sensor_floor: 0.2,
        floor_evidence: 0.0,
        sensor_exponent: 1.0,
        confidence: dmloc_grid::ConfidenceParams::OFF,
        extract: ExtractParams::default(),
        recovery: RecoveryParams {
            base_weight: 0.01,
            ..RecoveryParams::default()
        },
        exact_turns: false,
    };
    let gpu_backend = WgpuBackend::new(&ctx, geometry, params.kernel).unwrap();
    let mut fg = MarkovFilter::new(params, Box::new(gpu_backend)).unwrap();
    let mut fc = MarkovFilter::new(params, Box::new(CpuBackend::new(geometry).unwrap())).unwrap();
    assert_eq!(fg.backend_name(), "wgpu");
    let (w, h) = geometry.extent_m();
    let mut truth = Pose2::new(-4.0 + 0.5 * w, 1.0 + 0.5 * h, 0.4);
    // Global localisation: both start uniform, so the sequence passes through `lost` and
    // `ambiguous` before it settles.
    let mut worst = 0.0f64;
    let mut statuses = std::collections::BTreeSet::new();
    for cycle in 0..50 {
        // One to three odometry increments per camera frame, forward or reversing.
        for _ in 0..rng.int(1, 3) {
            let d = OdometryDelta {
                rot1_rad: rng.range(-0.2, 0.2),
                trans_m: rng.range(-0.3, 0.9),
                rot2_rad: rng.range(-0.2, 0.2),
            };
            let moved = truth.compose(&d.to_relative());
            // Stay on the map: turn back at the edges.
            truth = if moved.x_m < -3.0 || moved.x_m > w - 5.0 || moved.y_m < 2.0 || moved.y_m > h {
                Pose2::new(truth.x_m, truth.y_m, wrap_angle(truth.yaw_rad + 2.5))
            } else {
                moved
            };
            fg.predict(&d).unwrap();
            fc.predict(&d).unwrap();
        }
        let data = plane(&mut rng, &geometry, truth);
        let view = PlaneView::covering(&geometry, PLANE, PLANE, &data);
        let (rg, rc) = (fg.correct(&view).unwrap(), fc.correct(&view).unwrap());
        assert!(
            rel_diff(rg.agreement, rc.agreement) < 1e-5,
            "cycle {cycle}: agreement {} vs {}",
            rg.agreement,
            rc.agreement
        );
        assert_eq!(rg.reset_to_uniform, rc.reset_to_uniform);
        let (eg, ec) = (fg.extract().unwrap(), fc.extract().unwrap());
        statuses.insert(ec.status.as_str());
        worst = worst.max(assert_same_estimate(
            &eg,
            &ec,
            &geometry,
            &format!("cycle {cycle}"),
        ));
    }
    assert_eq!(fg.resets(), fc.resets());
    let (mg, mc) = (fg.xy_marginal().unwrap(), fc.xy_marginal().unwrap());
    assert_close(&mg, &mc, 1e-5, "final marginal");
    eprintln!("50 cycles, statuses {statuses:?}: largest position difference {worst:.2e} m");
}
