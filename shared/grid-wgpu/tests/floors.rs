//! Storeys on the GPU backend against the CPU backend: three floors joined by two ramps,
//! 40 cycles of random odometry and per-floor likelihood planes give the same floor
//! probabilities (within 1e-5), the same estimate (`common::assert_same_estimate`'s
//! tolerances) and the same belief marginal on every floor (1e-5). The ramps' transfer
//! goes through the backends' `take_region` / `add_region`; likewise with
//! `floor_evidence` bounding the floor head's evidence.

mod common;

use common::*;
use dmloc_grid::{
    CellRect, CpuBackend, ExtractParams, FilterParams, Floors, GridGeometry, KernelLimits,
    MarkovFilter, MotionNoise, OdometryDelta, PlaneView, Pose2, Ramp, RecoveryParams, Uphill,
    VolumeBackend,
};
use dmloc_grid_wgpu::WgpuBackend;

/// A filter on these tests' grid (40 × 24 cells of 0.5 m, 12 headings; kernels up to
/// 5 × 9 × 9) with the given sensor floor and recovery.
fn params_on_small_grid(sensor_floor: f32, recovery: RecoveryParams) -> FilterParams {
    FilterParams {
        geometry: GridGeometry::new(0.0, 0.0, 0.5, 40, 24, 12).unwrap(),
        noise: MotionNoise::default(),
        kernel: KernelLimits {
            theta: 5,
            y: 9,
            x: 9,
        },
        sensor_floor,
        floor_evidence: 0.0,
        sensor_exponent: 1.0,
        confidence: dmloc_grid::ConfidenceParams::OFF,
        extract: ExtractParams::default(),
        recovery,
        exact_turns: false,
    }
}

#[test]
fn three_floors_and_two_ramps_give_the_same_belief_on_both_backends() {
    three_floors_alike(0.0);
}

/// The same with the floor head's evidence bounded apart from the position's: the summed,
/// floored plane and the floors' weights are formed before either backend sees them.
#[test]
fn bounded_floor_evidence_gives_the_same_belief_on_both_backends() {
    three_floors_alike(0.5);
}

fn three_floors_alike(floor_evidence: f32) {
    let Some(ctx) = gpu() else { return };
    let mut rng = Rng::new(11);
    let params = FilterParams {
        floor_evidence,
        ..params_on_small_grid(
            0.2,
            RecoveryParams {
                base_weight: 0.01,
                ..RecoveryParams::default()
            },
        )
    };
    let geometry = params.geometry;
    let floors = Floors {
        count: 3,
        ramps: vec![
            Ramp {
                lower: 0,
                region: CellRect {
                    ix0: 10,
                    ix1: 30,
                    iy0: 0,
                    iy1: 8,
                },
                uphill: Uphill::PlusX,
            },
            Ramp {
                lower: 1,
                region: CellRect {
                    ix0: 10,
                    ix1: 30,
                    iy0: 16,
                    iy1: 24,
                },
                uphill: Uphill::MinusX,
            },
        ],
    };
    let gpu: Vec<Box<dyn VolumeBackend>> = (0..3)
        .map(|_| {
            Box::new(WgpuBackend::new(&ctx, geometry, params.kernel).unwrap())
                as Box<dyn VolumeBackend>
        })
        .collect();
    let cpu: Vec<Box<dyn VolumeBackend>> = (0..3)
        .map(|_| Box::new(CpuBackend::new(geometry).unwrap()) as Box<dyn VolumeBackend>)
        .collect();
    let mut fg = MarkovFilter::with_floors(params, gpu, floors.clone()).unwrap();
    let mut fc = MarkovFilter::with_floors(params, cpu, floors).unwrap();
    let start = Pose2::new(3.0, 2.0, 0.0);
    let cov = [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.05]];
    fg.init_gaussian_on_floor(0, start, cov).unwrap();
    fc.init_gaussian_on_floor(0, start, cov).unwrap();
    // The most each upper floor held: the ramps were used.
    let mut reached = [0.0f64; 3];
    for cycle in 0..40 {
        let d = OdometryDelta {
            rot1_rad: rng.range(-0.05, 0.05),
            trans_m: rng.range(0.2, 0.6),
            rot2_rad: rng.range(-0.05, 0.05),
        };
        fg.predict(&d).unwrap();
        fc.predict(&d).unwrap();
        let planes: Vec<Vec<f32>> = (0..3)
            .map(|_| {
                (0..geometry.plane_len())
                    .map(|_| rng.range(0.5, 1.0) as f32)
                    .collect()
            })
            .collect();
        let views: Vec<PlaneView> = planes
            .iter()
            .map(|p| PlaneView::covering(&geometry, geometry.nx, geometry.ny, p))
            .collect();
        let (rg, rc) = (
            fg.correct_floors(&views).unwrap(),
            fc.correct_floors(&views).unwrap(),
        );
        assert!(rel_diff(rg.agreement, rc.agreement) < 1e-5, "cycle {cycle}");
        for (a, b) in fg
            .floor_probabilities()
            .iter()
            .zip(fc.floor_probabilities())
        {
            assert!(
                (a - b).abs() < 1e-5,
                "cycle {cycle}: {:?} vs {:?}",
                fg.floor_probabilities(),
                fc.floor_probabilities()
            );
        }
        for (r, w) in reached.iter_mut().zip(fc.floor_probabilities()) {
            *r = r.max(*w);
        }
        let (eg, ec) = (fg.extract().unwrap(), fc.extract().unwrap());
        assert_eq!(eg.floor, ec.floor, "cycle {cycle}");
        assert_same_estimate(&eg, &ec, &geometry, &format!("cycle {cycle}"));
    }
    assert!(
        reached[1] > 0.2 && reached[2] > 0.05,
        "the ramps were not used: {reached:?}"
    );
    let (mg, mc) = (fg.floor_marginals().unwrap(), fc.floor_marginals().unwrap());
    assert_close(&mg, &mc, 1e-5, "per-floor marginals");
}

/// The device's transfer (fold, rectangle rows, mask) against the CPU backend's on
/// random beliefs after motion and random rectangles: taken values and the beliefs left
/// within 1e-6 of the total.
#[test]
fn the_device_transfer_matches_the_cpu_backend() {
    use dmloc_grid::{Kernel1d, MotionStep};
    let Some(ctx) = gpu() else { return };
    let mut rng = Rng::new(5);
    let g = GridGeometry::new(0.0, 0.0, 0.5, 30, 20, 8).unwrap();
    let max_diff = |a: &[f32], b: &[f32]| {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };
    for trial in 0..10 {
        let values: Vec<f32> = (0..g.len()).map(|_| rng.unit() as f32).collect();
        let mut dev = WgpuBackend::new(&ctx, g, KernelLimits::default()).unwrap();
        let mut cpu = CpuBackend::new(g).unwrap();
        dev.load(&values).unwrap();
        cpu.load(&values).unwrap();
        let mut step = MotionStep::identity(g.ntheta);
        step.shift_x = vec![3; g.ntheta];
        step.kernel_x = vec![Kernel1d::gaussian(0.8, 2); g.ntheta];
        dev.motion(&step).unwrap();
        cpu.motion(&step).unwrap();
        let ix0 = rng.int(0, 20) as usize;
        let iy0 = rng.int(0, 12) as usize;
        let rect = CellRect {
            ix0,
            ix1: ix0 + rng.int(1, 10) as usize,
            iy0,
            iy1: iy0 + rng.int(1, 8) as usize,
        };
        let taken = cpu.take_region(&rect).unwrap();
        let d = max_diff(&dev.take_region(&rect).unwrap(), &taken);
        assert!(d < 1e-6, "trial {trial}: taken values differ by {d}");
        let add: Vec<f32> = taken.iter().map(|v| v * 0.7).collect();
        let keep = rng.unit() as f32;
        dev.add_region(&rect, &add, keep).unwrap();
        cpu.add_region(&rect, &add, keep).unwrap();
        let d = max_diff(&dev.read().unwrap(), &cpu.read().unwrap());
        assert!(d < 1e-6, "trial {trial}: beliefs differ by {d}");
        // Nothing kept: the belief is the values alone.
        dev.add_region(&rect, &add, 0.0).unwrap();
        cpu.add_region(&rect, &add, 0.0).unwrap();
        let d = max_diff(&dev.read().unwrap(), &cpu.read().unwrap());
        assert!(
            d < 1e-6,
            "trial {trial}: beliefs (nothing kept) differ by {d}"
        );
    }
}

/// The relocaliser's second belief on the GPU against the CPU backend: two floors, the
/// vehicle tracked on floor 0 is carried off and seen on floor 1 elsewhere; both
/// backends hand over at the same plane and agree on the pose (within 1 mm), its floor
/// and status on every plane; with its uniform share, with half of it drawn from the
/// planes, and with the lead scored below the tracked belief's floor (`score_floor`).
#[test]
fn the_relocaliser_hands_over_alike_on_both_backends() {
    hands_over_alike(0.0, 0.0);
    hands_over_alike(0.5, 0.0);
    hands_over_alike(0.0, 0.01);
}

fn hands_over_alike(from_plane: f64, score_floor: f64) {
    use dmloc_grid::RelocaliserParams;
    let Some(ctx) = gpu() else { return };
    let params = params_on_small_grid(
        0.5,
        RecoveryParams {
            relocaliser: RelocaliserParams {
                sensor_floor: 0.1,
                from_plane,
                score_floor,
                ..RelocaliserParams::OFF
            },
            ..RecoveryParams::default()
        },
    );
    let geometry = params.geometry;
    let floors = Floors {
        count: 2,
        ramps: Vec::new(),
    };
    let n = params.volumes_for(2);
    let gpu: Vec<Box<dyn VolumeBackend>> = (0..n)
        .map(|_| {
            Box::new(WgpuBackend::new(&ctx, geometry, params.kernel).unwrap())
                as Box<dyn VolumeBackend>
        })
        .collect();
    let cpu: Vec<Box<dyn VolumeBackend>> = (0..n)
        .map(|_| Box::new(CpuBackend::new(geometry).unwrap()) as Box<dyn VolumeBackend>)
        .collect();
    let mut fg = MarkovFilter::with_floors(params, gpu, floors.clone()).unwrap();
    let mut fc = MarkovFilter::with_floors(params, cpu, floors).unwrap();
    let cov = [[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.05]];
    fg.init_gaussian_on_floor(0, Pose2::new(5.25, 5.25, 0.0), cov)
        .unwrap();
    fc.init_gaussian_on_floor(0, Pose2::new(5.25, 5.25, 0.0), cov)
        .unwrap();
    let peak = |x_m: f64, y_m: f64| -> Vec<f32> {
        (0..geometry.plane_len())
            .map(|k| {
                let (ix, iy) = (k % geometry.nx, k / geometry.nx);
                let (cx, cy) = (ix as f64 * 0.5 + 0.25, iy as f64 * 0.5 + 0.25);
                // A cone, peaked at one cell centre: no ties for the modes to break.
                (1.0 - (cx - x_m).hypot(cy - y_m) / 1.5).max(0.02) as f32
            })
            .collect()
    };
    let flat = vec![0.02f32; geometry.plane_len()];
    let (here, there) = (peak(5.25, 5.25), peak(15.25, 8.25));
    let d = OdometryDelta {
        rot1_rad: 0.0,
        trans_m: 0.0,
        rot2_rad: 0.0,
    };
    for cycle in 0..40 {
        fg.predict(&d).unwrap();
        fc.predict(&d).unwrap();
        let planes: [&[f32]; 2] = if cycle < 10 {
            [&here, &flat]
        } else {
            [&flat, &there]
        };
        let views: Vec<PlaneView> = planes
            .iter()
            .map(|p| PlaneView::covering(&geometry, geometry.nx, geometry.ny, p))
            .collect();
        let (rg, rc) = (
            fg.correct_floors(&views).unwrap(),
            fc.correct_floors(&views).unwrap(),
        );
        assert_eq!(
            rg.relocalised, rc.relocalised,
            "from_plane {from_plane}, score_floor {score_floor}, cycle {cycle}"
        );
        let (eg, ec) = (fg.extract().unwrap(), fc.extract().unwrap());
        // The pose, floor and status only: the weaker modes lie on a flat belief, where
        // the backends break ties apart.
        assert_eq!(
            (eg.floor, eg.status),
            (ec.floor, ec.status),
            "cycle {cycle}"
        );
        let (pg, pc) = (eg.pose_in_map, ec.pose_in_map);
        assert!(
            (pg.x_m - pc.x_m).hypot(pg.y_m - pc.y_m) < 1e-3,
            "cycle {cycle}: {pg:?} vs {pc:?}"
        );
    }
    assert_eq!(fc.relocalisations(), 1, "one hand-over");
    assert_eq!(fg.relocalisations(), 1);
    let e = fc.extract().unwrap();
    assert_eq!(e.floor, 1);
    assert!((e.pose_in_map.x_m - 15.25).hypot(e.pose_in_map.y_m - 8.25) < 1.0);
}
