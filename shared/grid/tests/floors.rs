//! Storeys on the CPU backend: a second floor without ramps changes nothing but the
//! floor probabilities; ramps move the vehicle between floors by odometry alone (the
//! sensor says nothing: flat planes); mass is conserved; per-floor planes decide the
//! floor.

mod common;

use common::{NOISE, Rng};
use dmloc_grid::*;

fn geom() -> GridGeometry {
    // 60 × 30 cells of 0.5 m, 16 headings: headings that drift sideways reach the
    // borders, so motion carries mass off the map (as on one level, it stays gone).
    GridGeometry::new(0.0, 0.0, 0.5, 60, 30, 16).unwrap()
}

fn params() -> FilterParams {
    FilterParams {
        geometry: geom(),
        noise: NOISE,
        kernel: KernelLimits {
            theta: 5,
            y: 9,
            x: 9,
        },
        sensor_floor: 0.05,
        floor_evidence: 0.0,
        sensor_exponent: 1.0,
        confidence: dmloc_grid::ConfidenceParams::OFF,
        extract: ExtractParams::default(),
        recovery: RecoveryParams::OFF,
        exact_turns: false,
    }
}

fn backends(n: usize) -> Vec<Box<dyn VolumeBackend>> {
    (0..n)
        .map(|_| Box::new(CpuBackend::new(geom()).unwrap()) as Box<dyn VolumeBackend>)
        .collect()
}

/// A ramp from floor 0 up to floor 1 over cells x 20..40 (10..20 m), the grid's whole
/// width in y (so no heading drifts past its side), climbing toward +x.
fn ramp_floors() -> Floors {
    Floors {
        count: 2,
        ramps: vec![Ramp {
            lower: 0,
            region: CellRect {
                ix0: 20,
                ix1: 40,
                iy0: 0,
                iy1: 30,
            },
            uphill: Uphill::PlusX,
        }],
    }
}

fn cov() -> [[f64; 3]; 3] {
    [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.01]]
}

fn forward(m: f64) -> OdometryDelta {
    OdometryDelta {
        rot1_rad: 0.0,
        trans_m: m,
        rot2_rad: 0.0,
    }
}

fn flat(g: &GridGeometry) -> Vec<f32> {
    vec![1.0; g.plane_len()]
}

#[test]
fn a_second_floor_without_ramps_leaves_the_estimate_alone() {
    let g = geom();
    let mut one = MarkovFilter::new(params(), backends(1).pop().unwrap()).unwrap();
    let mut two = MarkovFilter::with_floors(
        params(),
        backends(2),
        Floors {
            count: 2,
            ramps: vec![],
        },
    )
    .unwrap();
    let start = Pose2::new(8.0, 7.5, 0.3);
    one.init_gaussian(start, cov()).unwrap();
    two.init_gaussian(start, cov()).unwrap();
    let mut peak = vec![0.05f32; g.plane_len()];
    for iy in 12..18 {
        for ix in 18..30 {
            peak[iy * g.nx + ix] = 1.0;
        }
    }
    for _ in 0..10 {
        one.predict(&forward(0.6)).unwrap();
        two.predict(&forward(0.6)).unwrap();
        let p = PlaneView::covering(&g, g.nx, g.ny, &peak);
        one.correct(&p).unwrap();
        two.correct(&p).unwrap();
    }
    let (a, b) = (one.xy_marginal().unwrap(), two.xy_marginal().unwrap());
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "marginals differ by {worst}");
    let w = two.floor_probabilities();
    assert!(
        (w[0] - 0.5).abs() < 1e-9 && (w[1] - 0.5).abs() < 1e-9,
        "{w:?}"
    );
    let (ea, eb) = (one.extract().unwrap(), two.extract().unwrap());
    assert!((ea.pose_in_map.x_m - eb.pose_in_map.x_m).abs() < 1e-9);
    // The two floors look alike: the entropy gains ln 2; the position is as sure as on
    // one level (the same place on both floors is one mode), its floor a coin toss —
    // so a position `ok` on one level is `ambiguous` on two.
    assert!((eb.entropy_nats - ea.entropy_nats - 2f64.ln()).abs() < 1e-6);
    assert_eq!(ea.status, PoseStatus::Ok);
    assert_eq!(eb.status, PoseStatus::Ambiguous);
    assert_eq!(eb.modes.len(), ea.modes.len());
    assert!((eb.modes[0].mass - ea.modes[0].mass).abs() < 1e-6);
    // With no floor threshold the status is the position's alone.
    let mut lenient = params();
    lenient.extract.ok_floor_probability = 0.0;
    let mut three = MarkovFilter::with_floors(
        lenient,
        backends(2),
        Floors {
            count: 2,
            ramps: vec![],
        },
    )
    .unwrap();
    three.init_gaussian(start, cov()).unwrap();
    for _ in 0..10 {
        three.predict(&forward(0.6)).unwrap();
        three
            .correct(&PlaneView::covering(&g, g.nx, g.ny, &peak))
            .unwrap();
    }
    assert_eq!(three.extract().unwrap().status, PoseStatus::Ok);
}

#[test]
fn driving_up_and_down_a_ramp_changes_floor_by_odometry_alone() {
    let g = geom();
    let mut f = MarkovFilter::with_floors(params(), backends(2), ramp_floors()).unwrap();
    // On floor 0, west of the ramp, heading +x (up the ramp).
    f.init_gaussian_on_floor(0, Pose2::new(5.0, 7.5, 0.0), cov())
        .unwrap();
    // The same drive on one level: the ramps only move mass between floors at the same
    // cell, so the floors' summed marginal is this one's, cell by cell.
    let mut level = MarkovFilter::new(params(), backends(1).pop().unwrap()).unwrap();
    level
        .init_gaussian(Pose2::new(5.0, 7.5, 0.0), cov())
        .unwrap();
    let plane = flat(&g);
    let mut trace = Vec::new();
    for step in 0..30 {
        f.predict(&forward(0.5)).unwrap();
        level.predict(&forward(0.5)).unwrap();
        let view = PlaneView::covering(&g, g.nx, g.ny, &plane);
        f.correct(&view).unwrap();
        level.correct(&view).unwrap();
        let (a, b) = (f.xy_marginal().unwrap(), level.xy_marginal().unwrap());
        let moved = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            moved < 1e-5,
            "step {step}: the floors' marginal differs by {moved}"
        );
        let e = f.extract().unwrap();
        trace.push((e.pose_in_map.x_m, f.floor_probabilities()[1], e.floor));
    }
    // x 5 → 20 m: the ramp's midpoint is at 15 m.
    for &(x, up, floor) in &trace {
        if x < 13.0 {
            assert!(up < 0.01, "on floor 1 with {up} at x {x}: {trace:?}");
            assert_eq!(floor, 0);
        }
        if x > 17.0 {
            assert!(up > 0.99, "still on floor 0 at x {x}: {trace:?}");
            assert_eq!(floor, 1);
        }
    }
    // And down again: back past the midpoint, on floor 0.
    for _ in 0..20 {
        f.predict(&forward(-0.5)).unwrap();
        f.correct(&PlaneView::covering(&g, g.nx, g.ny, &plane))
            .unwrap();
    }
    let e = f.extract().unwrap();
    assert!(e.pose_in_map.x_m < 12.0, "{:?}", e.pose_in_map);
    assert!(
        f.floor_probabilities()[0] > 0.99,
        "{:?}",
        f.floor_probabilities()
    );
    assert_eq!(e.floor, 0);
    assert_eq!(e.modes[0].floor, 0);
}

#[test]
fn per_floor_planes_decide_between_floors_that_look_alike() {
    let g = geom();
    let mut f = MarkovFilter::with_floors(
        params(),
        backends(3),
        Floors {
            count: 3,
            ramps: vec![],
        },
    )
    .unwrap();
    f.init_uniform().unwrap();
    let lik: Vec<Vec<f32>> = [0.2f32, 0.6, 0.2]
        .iter()
        .map(|&v| vec![v; g.plane_len()])
        .collect();
    for _ in 0..4 {
        let planes: Vec<PlaneView> = lik
            .iter()
            .map(|l| PlaneView::covering(&g, g.nx, g.ny, l))
            .collect();
        f.correct_floors(&planes).unwrap();
    }
    let w = f.floor_probabilities();
    // Each update multiplies the odds by 3: (1/3, 81/83·…): floor 1 holds 81 / 83.
    assert!((w[1] - 81.0 / 83.0).abs() < 1e-6, "{w:?}");
    assert!((w[0] - w[2]).abs() < 1e-9);
    let wrong = [
        PlaneView::covering(&g, g.nx, g.ny, &lik[0]),
        PlaneView::covering(&g, g.nx, g.ny, &lik[1]),
    ];
    assert!(
        f.correct_floors(&wrong)
            .unwrap_err()
            .to_string()
            .contains("2 planes for 3 floors")
    );
}

#[test]
fn recovery_mixes_uniform_mass_over_every_floor() {
    let g = geom();
    let mut p = params();
    p.recovery = RecoveryParams {
        base_weight: 0.1,
        ..RecoveryParams::default()
    };
    let mut f = MarkovFilter::with_floors(
        p,
        backends(2),
        Floors {
            count: 2,
            ramps: vec![],
        },
    )
    .unwrap();
    f.init_gaussian_on_floor(1, Pose2::new(10.0, 7.5, 0.0), cov())
        .unwrap();
    f.correct(&PlaneView::covering(&g, g.nx, g.ny, &flat(&g)))
        .unwrap();
    // (1 − 0.1)·(0, 1) + 0.1·(½, ½), a flat plane changes nothing else.
    let w = f.floor_probabilities();
    assert!(
        (w[0] - 0.05).abs() < 1e-6 && (w[1] - 0.95).abs() < 1e-6,
        "{w:?}"
    );
}

/// The passes every wrapper below takes from the CPU backend it wraps (`self.0`) as they
/// are; each wrapper changes one thing.
macro_rules! cpu_passes {
    () => {
        fn geometry(&self) -> &GridGeometry {
            self.0.geometry()
        }
        fn load(&mut self, values: &[f32]) -> Result<(), GridError> {
            self.0.load(values)
        }
        fn motion(&mut self, step: &MotionStep) -> Result<(), GridError> {
            self.0.motion(step)
        }
        fn correct_mixed(&mut self, l: &[f32], mix: &Mix) -> Result<f64, GridError> {
            self.0.correct_mixed(l, mix)
        }
        fn extract(&mut self, p: &ExtractParams) -> Result<PoseEstimate, GridError> {
            self.0.extract(p)
        }
        fn read(&mut self) -> Result<Vec<f32>, GridError> {
            self.0.read()
        }
        fn xy_marginal(&mut self) -> Result<Vec<f32>, GridError> {
            self.0.xy_marginal()
        }
    };
}

/// The CPU backend with the trait's reference `take_region` / `add_region` (through
/// read / load) instead of its own in-place ones.
struct Reference(CpuBackend);

impl VolumeBackend for Reference {
    fn name(&self) -> &'static str {
        "reference"
    }
    cpu_passes!();
}

/// The in-place transfer against the reference on random beliefs, rectangles and
/// weights, after motion (so the belief has lost border mass and the deferred scale is
/// not 1): values and the resulting belief within 1e-6 of the total.
#[test]
fn the_in_place_transfer_matches_the_reference() {
    let g = GridGeometry::new(0.0, 0.0, 0.5, 24, 18, 8).unwrap();
    let mut seed = 0x1234_5678_u64;
    let mut unit = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for trial in 0..20 {
        let values: Vec<f32> = (0..g.len()).map(|_| unit() as f32).collect();
        let (mut fast, mut slow) = (
            CpuBackend::new(g).unwrap(),
            Reference(CpuBackend::new(g).unwrap()),
        );
        fast.load(&values).unwrap();
        slow.load(&values).unwrap();
        let mut step = MotionStep::identity(g.ntheta);
        step.shift_x = vec![2; g.ntheta];
        step.kernel_x = vec![Kernel1d::gaussian(0.8, 2); g.ntheta];
        fast.motion(&step).unwrap();
        slow.motion(&step).unwrap();
        let ix0 = (unit() * 12.0) as usize;
        let iy0 = (unit() * 9.0) as usize;
        let rect = CellRect {
            ix0,
            ix1: ix0 + 1 + (unit() * 11.0) as usize,
            iy0,
            iy1: iy0 + 1 + (unit() * 8.0) as usize,
        };
        let max_diff = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max)
        };
        let taken = fast.take_region(&rect).unwrap();
        let worst = max_diff(&taken, &slow.take_region(&rect).unwrap());
        assert!(
            worst < 1e-6,
            "trial {trial}: taken values differ by {worst}"
        );
        let add: Vec<f32> = taken.iter().map(|v| v * 0.5).collect();
        let keep = unit() as f32;
        fast.add_region(&rect, &add, keep).unwrap();
        slow.add_region(&rect, &add, keep).unwrap();
        let worst = max_diff(&fast.read().unwrap(), &slow.read().unwrap());
        assert!(worst < 1e-6, "trial {trial}: beliefs differ by {worst}");
        // A second transfer from the state the first left (the kept total included).
        let worst = max_diff(
            &fast.take_region(&rect).unwrap(),
            &slow.take_region(&rect).unwrap(),
        );
        assert!(
            worst < 1e-6,
            "trial {trial}: second take differs by {worst}"
        );
    }
}

/// Two floors that see the same random plane `P`, the floor head 30 / 70 % sure
/// (planes 0.3·P and 0.7·P), with a sensor floor of 0.5: returns each floor's xy marginal
/// (normalised on its floor), the floor probabilities, and a one-floor filter's marginal
/// under `P` itself (the collapsed belief).
fn doubted_floor_update(floor_evidence: f32) -> (Vec<Vec<f64>>, Vec<f64>, Vec<f64>) {
    let g = geom();
    let p = FilterParams {
        sensor_floor: 0.5,
        floor_evidence,
        ..params()
    };
    let mut rng = Rng(7);
    let plane: Vec<f32> = (0..g.plane_len()).map(|_| rng.next_f32()).collect();
    let scaled = |s: f32| plane.iter().map(|v| v * s).collect::<Vec<f32>>();
    let (low, high) = (scaled(0.3), scaled(0.7));
    let floors = Floors {
        count: 2,
        ramps: vec![],
    };
    let mut two = MarkovFilter::with_floors(p, backends(2), floors).unwrap();
    two.init_uniform().unwrap();
    two.correct_floors(&[
        PlaneView::covering(&g, g.nx, g.ny, &low),
        PlaneView::covering(&g, g.nx, g.ny, &high),
    ])
    .unwrap();
    let normalised = |m: &[f32]| {
        let s: f64 = m.iter().map(|&v| f64::from(v)).sum();
        m.iter().map(|&v| f64::from(v) / s).collect::<Vec<f64>>()
    };
    let per_floor = two
        .floor_marginals()
        .unwrap()
        .chunks(g.plane_len())
        .map(normalised)
        .collect();
    let mut one = MarkovFilter::new(p, backends(1).pop().unwrap()).unwrap();
    one.init_uniform().unwrap();
    one.correct(&PlaneView::covering(&g, g.nx, g.ny, &plane))
        .unwrap();
    let collapsed = normalised(&one.xy_marginal().unwrap());
    (per_floor, two.floor_probabilities().to_vec(), collapsed)
}

#[test]
fn floor_evidence_floors_the_position_once_and_bounds_the_floor_head() {
    let max_diff = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    // Off: floor 0's plane (0.3·P ≤ 0.3) lies wholly under the 0.5 floor, so that floor
    // learns nothing of where the vehicle is; floor 1 keeps the cells where 0.7·P > 0.5.
    let (per_floor, _, collapsed) = doubted_floor_update(0.0);
    let uniform = 1.0 / per_floor[0].len() as f64;
    assert!(max_diff(&per_floor[0], &vec![uniform; per_floor[0].len()]) < 1e-9);
    assert!(max_diff(&per_floor[1], &collapsed) > 0.1 * uniform);
    // On at 0.5: both floors take the collapsed belief's shape (to float precision), and
    // the floor head moves floor 0 by max(0.3 / 0.7, 0.5) = 0.5 against floor 1.
    let (per_floor, floor_p, collapsed) = doubted_floor_update(0.5);
    for (f, m) in per_floor.iter().enumerate() {
        let d = max_diff(m, &collapsed);
        assert!(d < 1e-4 * uniform, "floor {f}: {d}");
    }
    assert!((floor_p[0] - 1.0 / 3.0).abs() < 1e-5, "{floor_p:?}");
    assert!((floor_p[1] - 2.0 / 3.0).abs() < 1e-5, "{floor_p:?}");
    // At 1 the floor head says nothing: the floors stay even.
    let (_, floor_p, _) = doubted_floor_update(1.0);
    assert!((floor_p[0] - 0.5).abs() < 1e-5, "{floor_p:?}");
}

#[test]
fn floor_evidence_needs_planes_on_one_raster() {
    let g = geom();
    let p = FilterParams {
        floor_evidence: 0.5,
        sensor_exponent: 1.0,
        ..params()
    };
    let floors = Floors {
        count: 2,
        ramps: vec![],
    };
    let mut f = MarkovFilter::with_floors(p, backends(2), floors).unwrap();
    f.init_uniform().unwrap();
    let fine = vec![1.0; g.plane_len()];
    let coarse = vec![1.0; g.plane_len() / 4];
    let err = f
        .correct_floors(&[
            PlaneView::covering(&g, g.nx, g.ny, &fine),
            PlaneView::covering(&g, g.nx / 2, g.ny / 2, &coarse),
        ])
        .unwrap_err();
    assert!(err.to_string().contains("floor 1's plane"), "{err}");
    // And a value outside [0, 1] is refused when the filter is built.
    let bad = FilterParams {
        floor_evidence: 1.5,
        sensor_exponent: 1.0,
        ..params()
    };
    assert!(MarkovFilter::new(bad, backends(1).pop().unwrap()).is_err());
}

/// The CPU backend, every method its own, but asking for the pass-by-pass schedule
/// (every floor moved, every ramp crossed, then every floor corrected, poses read when
/// asked for) instead of its floor-by-floor one.
struct PassByPass(CpuBackend);

impl VolumeBackend for PassByPass {
    fn name(&self) -> &'static str {
        "pass-by-pass"
    }
    cpu_passes!();
    fn held_mass(&mut self) -> Result<f64, GridError> {
        self.0.held_mass()
    }
    fn take_region(&mut self, rect: &CellRect) -> Result<Vec<f32>, GridError> {
        self.0.take_region(rect)
    }
    fn add_region(&mut self, rect: &CellRect, values: &[f32], keep: f32) -> Result<(), GridError> {
        self.0.add_region(rect, values, keep)
    }
}

/// The CPU backend's floor-by-floor schedule (each floor moved, its ramps crossed,
/// corrected and its pose read in turn) against the pass-by-pass one, on three floors
/// with ramps listed in and out of order, recovery drawing mass from the planes and a
/// relocaliser that hands over: every report, pose and belief value the same to the bit,
/// whether the pose is read after a sensor update, after more odometry, or not at all,
/// and for updates with no motion before them.
#[test]
fn the_floor_by_floor_schedule_changes_nothing() {
    let g = geom();
    let ramp = |lower, ix0, ix1, uphill| Ramp {
        lower,
        region: CellRect {
            ix0,
            ix1,
            iy0: 0,
            iy1: 30,
        },
        uphill,
    };
    let sorted = vec![
        ramp(0, 20, 40, Uphill::PlusX),
        ramp(1, 40, 58, Uphill::MinusX),
    ];
    let unsorted: Vec<Ramp> = sorted.iter().rev().copied().collect();
    let p = FilterParams {
        recovery: RecoveryParams {
            base_weight: 1e-3,
            max_weight: 0.05,
            from_plane: 0.5,
            unsupported_below: 0.3,
            unsupported_weight: 0.1,
            relocaliser: RelocaliserParams {
                sensor_floor: 0.02,
                base_weight: 0.02,
                switch_nats: 1.0,
                from_plane: 0.5,
                ..RelocaliserParams::OFF
            },
            ..RecoveryParams::default()
        },
        // A tracked belief slow to follow a jump, which the relocaliser then corrects.
        sensor_floor: 0.5,
        ..params()
    };
    let volumes = p.volumes_for(3);
    for ramps in [sorted, unsorted] {
        let floors = Floors { count: 3, ramps };
        let fast_backends = backends(volumes);
        let slow_backends: Vec<Box<dyn VolumeBackend>> = (0..volumes)
            .map(|_| Box::new(PassByPass(CpuBackend::new(g).unwrap())) as Box<dyn VolumeBackend>)
            .collect();
        let mut fast = MarkovFilter::with_floors(p, fast_backends, floors.clone()).unwrap();
        let mut slow = MarkovFilter::with_floors(p, slow_backends, floors).unwrap();
        for f in [&mut fast, &mut slow] {
            f.init_gaussian_on_floor(0, Pose2::new(8.0, 7.5, 0.0), cov())
                .unwrap();
        }
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut relocalised = 0;
        let mut true_x = 8.0f32;
        for step in 0..60 {
            // Planes that peak where the vehicle is, on the floor it has climbed to; a
            // jump back 10 m at step 25 (a kidnapping) builds the relocaliser's lead
            // until it hands over.
            if step == 25 {
                true_x -= 10.0;
            }
            let planes: Vec<Vec<f32>> = (0..3)
                .map(|floor| {
                    (0..g.plane_len())
                        .map(|j| {
                            let x = (j % g.nx) as f32 * 0.5 + 0.25;
                            let y = (j / g.nx) as f32 * 0.5 + 0.25;
                            let near = (-((x - true_x).powi(2) + (y - 7.5).powi(2)) / 2.0).exp();
                            let gain = if floor == step / 20 { 1.0 } else { 0.3 };
                            gain * near + 0.1 * rng.next_f32()
                        })
                        .collect()
                })
                .collect();
            let views: Vec<PlaneView<'_>> = planes
                .iter()
                .map(|v| PlaneView::covering(&g, g.nx, g.ny, v))
                .collect();
            let delta = forward(0.3);
            // Now and then a plane with no odometry since the last: no motion, no ramp.
            let still = step % 7 == 3;
            true_x += if still { 0.0 } else { 0.3 } + if step % 3 == 1 { 0.4 } else { 0.0 };
            let mut reports = Vec::new();
            for f in [&mut fast, &mut slow] {
                if !still {
                    f.predict(&delta).unwrap();
                }
                let report = f.correct_floors(&views).unwrap();
                reports.push(report);
                // (Not after a hand-over, whose pose is read at once below.)
                if step % 3 == 1 && !report.relocalised {
                    // More odometry after the update: the pose read must include it.
                    f.predict(&forward(0.4)).unwrap();
                }
            }
            assert_eq!(reports[0], reports[1], "step {step}: the updates differ");
            relocalised += usize::from(reports[0].relocalised);
            if step % 3 != 2 || reports[0].relocalised {
                assert_eq!(
                    fast.extract().unwrap(),
                    slow.extract().unwrap(),
                    "step {step}: the poses differ"
                );
            }
            let (a, b) = (fast.belief().unwrap(), slow.belief().unwrap());
            let differ = a
                .iter()
                .zip(&b)
                .filter(|(x, y)| x.to_bits() != y.to_bits())
                .count();
            assert_eq!(differ, 0, "step {step}: {differ} belief values differ");
            assert_eq!(fast.floor_probabilities(), slow.floor_probabilities());
        }
        assert!(relocalised > 0, "the relocaliser never handed over");
    }
}
