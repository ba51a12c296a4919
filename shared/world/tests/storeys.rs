//! The multi-storey car park: floors on one structural grid joined by a sloped ramp, the
//! drives that cross them, what the camera sees on and beside the ramp, and the height in
//! the ground truth.

use dmloc_world::dataset::{Dataset, DatasetSpec, Route, write_dataset};
use dmloc_world::trajectory::Sample;
use dmloc_world::*;

const PERIOD_NS: u64 = 20_000_000;

fn building(floors: u32) -> (Layout, Scene) {
    let params = WorldParams {
        floors,
        ..WorldParams::default()
    };
    let layout = Layout::generate(&params);
    let scene = Scene::new(&layout, &DayParams::default());
    (layout, scene)
}

/// The floors a drive visits, in order (consecutive repeats merged).
fn floor_sequence(layout: &Layout, gt: &[Sample]) -> Vec<u32> {
    let mut seq: Vec<u32> = gt.iter().map(|s| layout.floor_of_z(s.z_m)).collect();
    seq.dedup();
    seq
}

#[test]
fn scissor_ramps_join_each_floor_to_the_next_without_a_step() {
    let (lay, _) = building(3);
    let s = lay.params.storey_m;
    let r = lay.ramp;
    let mid_x = 0.5 * (r.min[0] + r.max[0]);
    for j in 0..2u32 {
        let lane = lay.ramp_lane(j);
        let y = 0.5 * (lane.rect.min[1] + lane.rect.max[1]);
        let (foot_x, top_x) = if lane.rises_east {
            (r.min[0], r.max[0])
        } else {
            (r.max[0], r.min[0])
        };
        let (zf, zt) = (lay.floor_z_m(j), lay.floor_z_m(j + 1));
        // Level with floor j at its foot, with floor j + 1 at its top, half a storey at
        // its middle (where the floor changes).
        assert!((lay.surface_z_m(foot_x, y, zf) - zf).abs() < 1e-9);
        assert!((lay.surface_z_m(top_x, y, zt) - zt).abs() < 1e-9);
        let zm = lay.surface_z_m(mid_x, y, zf + 0.4 * s);
        assert!((zm - (zf + 0.5 * s)).abs() < 1e-9, "ramp {j}: {zm}");
        assert_eq!(lay.floor_of_z(zf + 0.49 * s), j);
        assert_eq!(lay.floor_of_z(zf + 0.51 * s), j + 1);
    }
    // The two ramps a floor meets lie in different lanes (a scissor pair).
    assert!(!lay.ramp_lane(0).rect.contains(
        mid_x,
        0.5 * (lay.ramp_lane(1).rect.min[1] + lay.ramp_lane(1).rect.max[1])
    ));
    // Off the ramps the surface is the nearest floor; a one-storey building has none.
    assert_eq!(lay.surface_z_m(10.0, 10.0, 3.4), 3.0);
    let (flat, _) = building(1);
    assert!(!flat.on_ramp(mid_x, 0.5 * (r.min[1] + r.max[1])));
}

#[test]
fn trajectory_1_covers_every_floor_both_ways_and_drives_every_ramp_up_and_down() {
    let (lay, scene) = building(3);
    for gt in [
        routes::training(&scene, PERIOD_NS),
        routes::training_with_laps(&scene, PERIOD_NS),
    ] {
        covers_every_floor_both_ways(&lay, &gt);
    }
}

fn covers_every_floor_both_ways(lay: &Layout, gt: &[Sample]) {
    let s = lay.params.storey_m;
    for w in gt.windows(2) {
        // 50 Hz at ≤ 3 m/s on an 8 % ramp: the height never jumps.
        assert!(
            (w[1].z_m - w[0].z_m).abs() < 0.05,
            "{:?} → {:?}",
            w[0],
            w[1]
        );
    }
    let r = lay.ramp;
    for p in gt {
        let level = p.z_m / s;
        // (Samples interpolate between path points 5 cm apart: a margin at the ramp's ends.)
        let near_ramp = p.x_m > r.min[0] - 0.1
            && p.x_m < r.max[0] + 0.1
            && p.y_m > r.min[1]
            && p.y_m < r.max[1];
        if (level - level.round()).abs() > 1e-6 {
            assert!(near_ramp, "between floors off the ramp: {p:?}");
        }
    }
    for floor in 0..3u32 {
        for (k, aisle) in lay.aisles_x.iter().enumerate() {
            let mid = 0.5 * (aisle.a[0] + aisle.b[0]);
            let here = |east: bool| {
                gt.iter().any(|p| {
                    lay.floor_of_z(p.z_m) == floor
                        && (p.y_m - aisle.a[1]).abs() < 2.5
                        && (p.x_m - mid).abs() < 5.0
                        && (p.yaw_rad.cos() > 0.9) == east
                        && p.yaw_rad.cos().abs() > 0.9
                })
            };
            assert!(
                here(true) && here(false),
                "floor {floor} aisle {k}: east {} west {}",
                here(true),
                here(false)
            );
        }
    }
    // Each ramp's midpoint height is crossed going up and going down.
    for j in 0..2 {
        let mid = (j as f64 + 0.5) * s;
        let up = gt.windows(2).any(|w| w[0].z_m < mid && w[1].z_m >= mid);
        let down = gt.windows(2).any(|w| w[0].z_m >= mid && w[1].z_m < mid);
        assert!(up && down, "ramp {j}: up {up} down {down}");
    }
    assert_eq!(floor_sequence(lay, gt), vec![0, 1, 2, 1, 0]);
}

#[test]
fn trajectory_1_with_laps_drives_both_cross_aisles_end_to_end_on_every_floor() {
    let (lay, scene) = building(3);
    let aisles = &lay.aisles_x;
    // Whether `gt` passes (x, y) on `floor` northbound (`Some(true)`), southbound or either.
    let driven = |gt: &[Sample], floor: u32, (x, y): (f64, f64), north: Option<bool>| {
        gt.iter().any(|p| {
            lay.floor_of_z(p.z_m) == floor
                && (p.x_m - x).abs() < 3.0
                && (p.y_m - y).abs() < 1.0
                && north.is_none_or(|n| p.yaw_rad.sin() * if n { 1.0 } else { -1.0 } > 0.9)
        })
    };
    // The middle of each cross aisle's stretch between aisles k and k + 1.
    let stretch = |west: bool, k: usize| {
        let x = if west { aisles[k].a[0] } else { aisles[k].b[0] };
        (x, 0.5 * (aisles[k].a[1] + aisles[k + 1].a[1]))
    };
    // Without laps the serpentine's two passes over a floor turn at the same ends.
    let plain = routes::training(&scene, PERIOD_NS);
    assert!(!driven(&plain, 0, stretch(true, 0), None));
    // With them every stretch is driven on every floor, and both ways on some floor.
    let gt = routes::training_with_laps(&scene, PERIOD_NS);
    for west in [true, false] {
        let side = if west { "west" } else { "east" };
        for k in 0..aisles.len() - 1 {
            let at = stretch(west, k);
            for floor in 0..3 {
                assert!(
                    driven(&gt, floor, at, None),
                    "floor {floor}: the {side} cross aisle between aisles {k} and {} is never driven",
                    k + 1
                );
            }
            assert!(
                (0..3).any(|f| driven(&gt, f, at, Some(true)))
                    && (0..3).any(|f| driven(&gt, f, at, Some(false))),
                "the {side} cross aisle between aisles {k} and {}: not both ways",
                k + 1
            );
        }
    }
}

#[test]
fn the_test_drives_visit_the_floors_in_new_orders() {
    let (lay, scene) = building(3);
    let a = routes::test_a(&scene, PERIOD_NS);
    let b = routes::test_b(&scene, PERIOD_NS);
    assert_eq!(floor_sequence(&lay, &a), vec![1, 0, 1, 2]);
    assert_eq!(floor_sequence(&lay, &b), vec![2, 1, 0, 1]);
    let training = routes::training(&scene, PERIOD_NS);
    let laps = routes::training_with_laps(&scene, PERIOD_NS);
    for gt in [&a, &b, &training, &laps] {
        for p in gt.iter() {
            let floor = lay.floor_of_z(p.z_m);
            assert!(
                !scene.collides_on(p.x_m, p.y_m, floor, 0.6),
                "drives into a solid on floor {floor}: {p:?}"
            );
        }
    }
}

#[test]
fn the_validation_drive_is_a_fourth_order_off_the_training_line() {
    for floors in [1, 3] {
        let (lay, scene) = building(floors);
        let v = routes::validation(&scene, PERIOD_NS);
        assert!(v.len() > 1000, "{floors} floors: {} samples", v.len());
        let want = if floors == 3 {
            vec![0, 1, 2, 1]
        } else {
            vec![0]
        };
        assert_eq!(floor_sequence(&lay, &v), want);
        for p in &v {
            let floor = lay.floor_of_z(p.z_m);
            assert!(
                !scene.collides_on(p.x_m, p.y_m, floor, 0.6),
                "drives into a solid on floor {floor}: {p:?}"
            );
        }
        // Off the other drives' lines: most of its samples are over 0.25 m from every
        // sample of trajectory 1 (on the same floor), and it is not a test drive.
        let training = routes::training(&scene, PERIOD_NS);
        let off = v
            .iter()
            .step_by(25)
            .filter(|p| {
                training.iter().all(|q| {
                    lay.floor_of_z(q.z_m) != lay.floor_of_z(p.z_m)
                        || (q.x_m - p.x_m).hypot(q.y_m - p.y_m) > 0.25
                })
            })
            .count();
        let n = v.iter().step_by(25).count();
        assert!(
            off * 2 > n,
            "{floors} floors: {off} of {n} off the training line"
        );
        for t in [
            routes::test_a(&scene, PERIOD_NS),
            routes::test_b(&scene, PERIOD_NS),
        ] {
            assert_ne!(t.len(), v.len());
        }
    }
}

#[test]
fn the_camera_sees_the_ramp_rise_and_the_walled_ends() {
    let (lay, scene) = building(3);
    let (_, flat) = building(1);
    let cam = CameraParams::default();
    let r = lay.ramp;
    let lane = lay.ramp_lane(0).rect;
    let y = 0.5 * (lane.min[1] + lane.max[1]);
    let x = r.min[0] - 8.0;
    let (col, row) = (cam.width_px / 2, cam.height_px / 2 + 8);
    // Looking east along the first ramp's lane from the ground floor: the rising ramp
    // meets the ray sooner than a flat floor would.
    let (surface, d_ramp) = scene.probe_at(&cam, [x, y, 0.0], 0.0, col, row);
    let (flat_surface, d_flat) = flat.probe_at(&cam, [x, y, 0.0], 0.0, col, row);
    assert_eq!(surface, Surface::Floor);
    assert_eq!(flat_surface, Surface::Floor);
    assert!(d_ramp < d_flat - 0.5, "ramp {d_ramp} m, flat {d_flat} m");
    // On floor 1 (odd: it meets its ramps at the east end) the west end is walled; on the
    // top floor the lane is a flat floor over the ramp below.
    let horizon = cam.height_px / 2;
    let (one, d_one) = scene.probe_at(&cam, [x, y, lay.floor_z_m(1)], 0.0, col, horizon);
    assert_eq!(one, Surface::Solid(Material::RampWall));
    assert!(
        (d_one - (8.0 - 0.3 - cam.forward_m)).abs() < 0.05,
        "{d_one}"
    );
    let (top, d_top) = scene.probe_at(&cam, [x, y, lay.floor_z_m(2)], 0.0, col, row);
    assert_eq!(top, Surface::Floor);
    assert!((d_top - d_flat).abs() < 1e-6, "{d_top} vs {d_flat}");
    // On a ramp the vehicle pitches with it: nose up driving up either ramp.
    let slope = (lay.params.storey_m / (r.max[0] - r.min[0])).atan();
    let mid = 0.5 * (r.min[0] + r.max[0]);
    let z_mid = lay.surface_z_m(mid, y, 1.5);
    assert!((scene.vehicle_pitch_rad(mid, y, z_mid, 0.0) - slope).abs() < 1e-9);
    assert!((scene.vehicle_pitch_rad(mid, y, z_mid, std::f64::consts::PI) + slope).abs() < 1e-9);
    let lane1 = lay.ramp_lane(1).rect;
    let y1 = 0.5 * (lane1.min[1] + lane1.max[1]);
    let z1 = lay.surface_z_m(mid, y1, 4.5);
    assert!((z1 - 4.5).abs() < 1e-9, "{z1}");
    assert!((scene.vehicle_pitch_rad(mid, y1, z1, std::f64::consts::PI) - slope).abs() < 1e-9);
    assert_eq!(scene.vehicle_pitch_rad(10.0, 8.5, 0.0, 0.3), 0.0);
}

#[test]
fn floors_look_alike_but_not_the_same() {
    let (lay, scene) = building(3);
    let cam = CameraParams::default();
    let aisle = lay.aisles_x[2];
    let (x, y) = (0.5 * (aisle.a[0] + aisle.b[0]), aisle.a[1] - 1.3);
    let frame = |floor: u32| {
        let mut out = Vec::new();
        scene.render_at(&cam, [x, y, lay.floor_z_m(floor)], 0.0, 7, &mut out);
        out
    };
    let (f0, f1) = (frame(0), frame(1));
    let differ = f0
        .iter()
        .zip(&f1)
        .filter(|(a, b)| a.abs_diff(**b) > 12)
        .count();
    // The same structure (most pixels within sensor noise) with other cars and bands.
    assert!(differ > 100, "{differ} pixels differ");
    assert!(
        differ < f0.len() / 2,
        "{differ} of {} values differ",
        f0.len()
    );
    // The ground floor of a 3-storey building keeps the cars of a one-storey building's day.
    let (_, flat) = building(1);
    let mut g = Vec::new();
    flat.render_at(&cam, [x, y, 0.0], 0.0, 7, &mut g);
    let same = f0.iter().zip(&g).filter(|(a, b)| a == b).count();
    assert!(same > f0.len() * 9 / 10, "{same} of {}", f0.len());
}

#[test]
fn ground_truth_carries_the_height_and_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = DatasetSpec::default_set().remove(2);
    spec.world.floors = 3;
    spec.route = Route::TestB;
    spec.max_frames = 12;
    write_dataset(dir.path(), &spec, &|_, _| {}).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    // Trajectory 3 starts on the top floor: 6 m up.
    assert!(ds.ground_truth.iter().all(|p| (p.t[2] - 6.0).abs() < 1e-9));
    assert!(ds.odometry.iter().all(|p| p.t[2] == 0.0));
    // A bad floor count is refused with the key named.
    spec.world.floors = 0;
    let err = write_dataset(dir.path(), &spec, &|_, _| {}).unwrap_err();
    assert!(err.to_string().contains("world.floors"), "{err}");
    spec.world.floors = 2;
    spec.world.storey_m = 2.0;
    let err = write_dataset(dir.path(), &spec, &|_, _| {}).unwrap_err();
    assert!(err.to_string().contains("world.storey_m"), "{err}");
}
