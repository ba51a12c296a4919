//! The car park as a user of the data sees it: determinism, what the camera sees, the
//! dataset round trip, and drivable trajectories.

use dmloc_geometry::Pose2;
use dmloc_world::dataset::{Dataset, DatasetSpec, Route, write_dataset};
use dmloc_world::layout::WALL_M;
use dmloc_world::trajectory::Sample;
use dmloc_world::*;
use std::collections::BTreeMap;
use std::path::Path;

fn small_spec(route: Route, frames: usize) -> DatasetSpec {
    let mut s = DatasetSpec::default_set().remove(1);
    s.route = route;
    s.max_frames = frames;
    s
}

fn read_tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn same_seed_gives_byte_identical_datasets() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let spec = small_spec(Route::TestA, 12);
    write_dataset(a.path(), &spec, &|_, _| {}).unwrap();
    write_dataset(b.path(), &spec, &|_, _| {}).unwrap();
    let (ta, tb) = (read_tree(a.path()), read_tree(b.path()));
    assert_eq!(ta.len(), 12 + 5, "{:?}", ta.keys().collect::<Vec<_>>());
    assert_eq!(ta, tb);
    // Another day's seed changes the pictures (other parked cars).
    let c = tempfile::tempdir().unwrap();
    let mut other = spec.clone();
    other.day.seed += 100;
    write_dataset(c.path(), &other, &|_, _| {}).unwrap();
    let tc = read_tree(c.path());
    assert_ne!(ta["frames/000005.png"], tc["frames/000005.png"]);
}

#[test]
fn world_toml_regenerates_the_dataset() {
    let a = tempfile::tempdir().unwrap();
    let spec = small_spec(Route::TestB, 6);
    write_dataset(a.path(), &spec, &|_, _| {}).unwrap();
    let text = std::fs::read_to_string(a.path().join("world.toml")).unwrap();
    let again: DatasetSpec = toml::from_str(&text).unwrap();
    assert_eq!(again, spec);
}

#[test]
fn a_camera_facing_a_wall_sees_the_wall() {
    let layout = Layout::generate(&WorldParams::default());
    let scene = Scene::new(&layout, &DayParams::default());
    let cam = CameraParams {
        noise_std: 0.0,
        ..CameraParams::default()
    };
    // Facing the top wall from 4 m below it, between the ramp and the corner.
    let [_, h] = layout.params.size_m;
    let (x, y) = (10.0, h - WALL_M - 4.0 - cam.forward_m);
    let (surface, dist) = scene.probe(
        &cam,
        x,
        y,
        std::f64::consts::FRAC_PI_2,
        cam.width_px / 2,
        cam.height_px / 2,
    );
    assert_eq!(surface, Surface::Solid(Material::Wall));
    assert!((dist - 4.0).abs() < 0.05, "distance {dist}");
    // Looking down the same way sees the floor, up the ceiling.
    assert_eq!(
        scene
            .probe(
                &cam,
                x,
                y,
                std::f64::consts::FRAC_PI_2,
                cam.width_px / 2,
                cam.height_px - 1
            )
            .0,
        Surface::Floor
    );
    assert_eq!(
        scene
            .probe(&cam, x, y, std::f64::consts::FRAC_PI_2, cam.width_px / 2, 0)
            .0,
        Surface::Ceiling
    );
    // The rendered centre pixel is the wall's grey, not the dark floor or a bright light.
    let mut img = Vec::new();
    scene.render(&cam, x, y, std::f64::consts::FRAC_PI_2, 0, &mut img);
    let i = ((cam.height_px / 2 * cam.width_px + cam.width_px / 2) * 3) as usize;
    let (r, g, b) = (img[i] as i32, img[i + 1] as i32, img[i + 2] as i32);
    assert!(
        (r - g).abs() < 12 && (g - b).abs() < 12 && r > 30,
        "centre pixel {r} {g} {b}"
    );
}

#[test]
fn dataset_round_trips_and_bad_files_are_named() {
    let d = tempfile::tempdir().unwrap();
    let spec = small_spec(Route::TestA, 10);
    let written = write_dataset(d.path(), &spec, &|_, _| {}).unwrap();
    let ds = Dataset::open(d.path()).unwrap();
    assert_eq!(ds.frames.len(), 10);
    assert_eq!(ds.spec.as_ref(), Some(&spec));
    assert_eq!(ds.ground_truth.len(), written.ground_truth.len());
    for (p, s) in ds.ground_truth.iter().zip(&written.ground_truth) {
        let q = p.to_planar();
        assert_eq!(p.stamp_ns(), s.stamp_ns);
        assert!(
            (q.x_m - s.x_m).abs() < 1e-9
                && (q.y_m - s.y_m).abs() < 1e-9
                && dmloc_geometry::wrap_angle(q.yaw_rad - s.yaw_rad).abs() < 1e-9
        );
    }
    for (k, f) in ds.frames.iter().enumerate() {
        assert_eq!(f.seq, k as u64);
        assert_eq!(f.stamp_ns, k as u64 * 100_000_000);
    }
    assert_eq!(ds.map.size_cells, [160, 160]);
    let (w, h) = (spec.camera.width_px, spec.camera.height_px);
    assert_eq!(ds.load_frame(3, w, h).unwrap().len(), (w * h * 3) as usize);
    let e = ds.load_frame(3, w + 1, h).unwrap_err().to_string();
    assert!(
        e.contains("000003.png") && e.contains("expected 129 × 96"),
        "{e}"
    );
    // A malformed frames.csv line is reported with file and line number.
    let csv = d.path().join("frames.csv");
    let good = std::fs::read_to_string(&csv).unwrap();
    std::fs::write(&csv, format!("{good}11,notanumber,frames/x.png\n")).unwrap();
    let e = Dataset::open(d.path()).unwrap_err().to_string();
    assert!(e.contains("frames.csv:12") && e.contains("stamp_ns"), "{e}");
    // A missing file names its path.
    std::fs::write(&csv, good).unwrap();
    std::fs::remove_file(d.path().join("odometry.tum")).unwrap();
    let e = Dataset::open(d.path()).unwrap_err().to_string();
    assert!(e.contains("odometry.tum"), "{e}");
}

fn speed_ok(samples: &[Sample]) -> bool {
    samples.windows(2).all(|w| {
        let dt = (w[1].stamp_ns - w[0].stamp_ns) as f64 * 1e-9;
        (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m) / dt <= 3.0 + 1e-6
    })
}

#[test]
fn default_trajectories_are_drivable_and_cover_the_aisles() {
    let layout = Layout::generate(&WorldParams::default());
    for spec in DatasetSpec::default_set() {
        let scene = Scene::new(&layout, &spec.day);
        let gt = spec.ground_truth(&scene, None).unwrap();
        assert!(
            speed_ok(&gt),
            "trajectory {} exceeds 3 m/s",
            spec.trajectory_id
        );
        let hits = gt
            .iter()
            .filter(|s| scene.collides(s.x_m, s.y_m, 0.9))
            .count();
        assert_eq!(
            hits, 0,
            "trajectory {} drives through something",
            spec.trajectory_id
        );
        assert!(gt.iter().all(|s| layout.is_inside(s.x_m, s.y_m)));
        let frames = gt.len() / 5;
        if spec.trajectory_id == 1 {
            assert!(frames >= 3000, "training has {frames} frames");
            // Every east–west aisle is driven in both directions.
            for a in &layout.aisles_x {
                let on = |east: bool| {
                    gt.iter().any(|s| {
                        (s.y_m - a.a[1]).abs() < 2.0
                            && (s.yaw_rad.cos() > 0.9) == east
                            && s.yaw_rad.cos().abs() > 0.9
                    })
                };
                assert!(
                    on(true) && on(false),
                    "aisle at y = {} not driven both ways",
                    a.a[1]
                );
            }
        }
        // Reversing happens on the test drives (parking, three-point turn).
        if spec.trajectory_id > 1 {
            let reversing = gt.windows(2).any(|w| {
                let (dx, dy) = (w[1].x_m - w[0].x_m, w[1].y_m - w[0].y_m);
                dx * w[0].yaw_rad.cos() + dy * w[0].yaw_rad.sin() < -1e-3
            });
            assert!(
                reversing,
                "trajectory {} never reverses",
                spec.trajectory_id
            );
        }
    }
}

#[test]
fn an_external_tum_path_is_resampled_and_rendered() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("my_path.tum");
    // A 10 m drive east along aisle 1 in 5 s, given at 2 Hz.
    let layout = Layout::generate(&WorldParams::default());
    let y = layout.aisles_x[1].a[1];
    let poses: Vec<_> = (0..=10)
        .map(|k| {
            dmloc_eval::TumPose::from_planar(k * 500_000_000, &Pose2::new(20.0 + k as f64, y, 0.0))
        })
        .collect();
    dmloc_eval::write_tum(&path, &poses).unwrap();
    let out = d.path().join("set");
    let spec = small_spec(Route::File(path), 0);
    let w = write_dataset(&out, &spec, &|_, _| {}).unwrap();
    // 5 s at 10 Hz, both ends included; ground truth at 50 Hz.
    assert_eq!(w.frames, 51);
    assert_eq!(w.ground_truth.len(), 251);
    assert!(
        (w.ground_truth[125].x_m - 25.0).abs() < 1e-9,
        "{:?}",
        w.ground_truth[125]
    );
    // The path travels with the data, so world.toml regenerates it.
    assert!(out.join("path.tum").is_file());
    let again: DatasetSpec =
        toml::from_str(&std::fs::read_to_string(out.join("world.toml")).unwrap()).unwrap();
    assert_eq!(again.route, Route::File("path.tum".into()));
}

#[test]
fn a_day_pool_renders_each_frame_under_its_own_day_and_regenerates() {
    use dmloc_world::dataset::DayPool;
    let pool = DayPool {
        days: 6,
        ..DayPool::default()
    };
    // Deterministic, and the days really differ (cars, light, mounting).
    assert_eq!(pool.pick(17), pool.pick(17));
    let picks: std::collections::BTreeSet<u32> = (0..200).map(|s| pool.pick(s)).collect();
    assert_eq!(picks.len(), 6, "every day is used: {picks:?}");
    let cam = CameraParams::default();
    let (d0, c0) = pool.day(0, &cam);
    let (d1, c1) = pool.day(1, &cam);
    assert_ne!(d0, d1);
    assert_ne!(c0.pitch_deg, c1.pitch_deg);
    assert!(c0.pitch_deg.abs() <= pool.pitch_jitter_deg);
    assert!((c0.height_m - cam.height_m).abs() <= pool.height_jitter_m);
    // Random days stay away from the test days' seeds and within their ranges.
    for k in 0..50 {
        let d = DayParams::random(k);
        assert!(d.seed >= 0x1000_0000);
        assert!((0.3..=0.95).contains(&d.occupancy) && (0.55..=1.35).contains(&d.light_gain));
    }
    let a = tempfile::tempdir().unwrap();
    let mut spec = small_spec(Route::Training, 8);
    spec.day_pool = Some(pool);
    write_dataset(a.path(), &spec, &|_, _| {}).unwrap();
    let text = std::fs::read_to_string(a.path().join("world.toml")).unwrap();
    let again: DatasetSpec = toml::from_str(&text).unwrap();
    assert_eq!(again, spec);
    // The same drive on its planning day alone gives other pictures.
    let b = tempfile::tempdir().unwrap();
    let mut plain = spec.clone();
    plain.day_pool = None;
    write_dataset(b.path(), &plain, &|_, _| {}).unwrap();
    let (ta, tb) = (read_tree(a.path()), read_tree(b.path()));
    let differ = (0..8)
        .filter(|k| ta[&format!("frames/{k:06}.png")] != tb[&format!("frames/{k:06}.png")])
        .count();
    assert!(differ >= 6, "{differ} of 8 frames differ");
    // Bounds are checked.
    let mut bad = spec.clone();
    bad.day_pool = Some(DayPool {
        days: 0,
        ..DayPool::default()
    });
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("day_pool.days")
    );
}

#[test]
fn a_pitched_camera_moves_the_horizon() {
    let layout = Layout::generate(&WorldParams::default());
    let scene = Scene::new(&layout, &DayParams::default());
    let level = CameraParams {
        noise_std: 0.0,
        ..CameraParams::default()
    };
    let up = CameraParams {
        pitch_deg: 5.0,
        ..level.clone()
    };
    // From the training drive's first pose, down its aisle: a pixel low in the image sees
    // the floor about 3.7 m ahead when level; pitched up 5° the same pixel sees it further.
    let s = dmloc_world::routes::training(&scene, 20_000_000)[0];
    let row = 3 * level.height_px / 4;
    let (s_level, d_level) = scene.probe(&level, s.x_m, s.y_m, s.yaw_rad, level.width_px / 2, row);
    let (s_up, d_up) = scene.probe(&up, s.x_m, s.y_m, s.yaw_rad, up.width_px / 2, row);
    assert_eq!((s_level, s_up), (Surface::Floor, Surface::Floor));
    assert!(d_up > 1.15 * d_level, "level {d_level} m, pitched {d_up} m");
}

#[test]
fn frames_csv_entries_stay_inside_the_dataset_directory() {
    let d = tempfile::tempdir().unwrap();
    let outside = tempfile::tempdir().unwrap();
    let spec = small_spec(Route::TestA, 3);
    write_dataset(d.path(), &spec, &|_, _| {}).unwrap();
    let csv = d.path().join("frames.csv");
    let good = std::fs::read_to_string(&csv).unwrap();
    let secret = outside.path().join("x.png");
    std::fs::copy(d.path().join("frames/000000.png"), &secret).unwrap();
    // A symlink inside the directory that leads out of it, to a file and to a directory.
    std::os::unix::fs::symlink(&secret, d.path().join("frames/link.png")).unwrap();
    std::os::unix::fs::symlink(outside.path(), d.path().join("out")).unwrap();
    let abs = secret.display().to_string();
    for (entry, why) in [
        ("../../../x.png", "`..`"),
        ("frames/../../x.png", "`..`"),
        (abs.as_str(), "absolute path"),
        ("frames/link.png", "symlink"),
        ("out/x.png", "symlink"),
        ("out/missing.png", "symlink"),
    ] {
        std::fs::write(&csv, format!("{good}3,300000000,{entry}\n")).unwrap();
        let e = Dataset::open(d.path()).unwrap_err().to_string();
        assert!(
            e.contains("frames.csv:5") && e.contains(entry) && e.contains(why),
            "{entry}: {e}"
        );
    }
    // Inside is fine, `./` and a symlink that stays inside included.
    std::os::unix::fs::symlink("000001.png", d.path().join("frames/same.png")).unwrap();
    std::fs::write(
        &csv,
        format!("{good}3,300000000,./frames/000002.png\n4,400000000,frames/same.png\n"),
    )
    .unwrap();
    let ds = Dataset::open(d.path()).unwrap();
    assert_eq!(ds.frames.len(), 5);
    let (w, h) = (spec.camera.width_px, spec.camera.height_px);
    assert!(ds.load_frame(4, w, h).is_ok());
    // A frame that is not a regular file is refused, not read.
    std::fs::write(&csv, format!("{good}3,300000000,frames\n")).unwrap();
    let ds = Dataset::open(d.path()).unwrap();
    let e = ds.load_frame(3, w, h).unwrap_err().to_string();
    assert!(e.contains("not a regular file"), "{e}");
    // frames.csv itself must be a regular file.
    std::fs::remove_file(&csv).unwrap();
    std::fs::create_dir(&csv).unwrap();
    let e = Dataset::open(d.path()).unwrap_err().to_string();
    assert!(
        e.contains("frames.csv") && e.contains("not a regular file"),
        "{e}"
    );
}

/// The view jitter moves each frame sideways and turns it within its bounds, never into
/// an obstacle, deterministically; the frame's ground truth is the moved pose while the
/// odometry stays the drive's.
#[test]
fn view_jitter_stays_in_bounds_out_of_obstacles_and_is_the_frames_ground_truth() {
    use dmloc_world::dataset::{Dataset, DayPool};
    let (lateral_jitter_m, yaw_jitter_deg) = DayPool::VIEW_JITTER;
    let pool = DayPool {
        days: 2,
        lateral_jitter_m,
        yaw_jitter_deg,
        ..DayPool::default()
    };
    let pose = Pose2::new(40.0, 20.0, 0.7);
    let (mut moved, mut turned) = (0.0f64, 0.0f64);
    for seq in 0..200 {
        let v = pool.jittered_view(seq, pose, |_, _| true);
        assert_eq!(v, pool.jittered_view(seq, pose, |_, _| true));
        // Sideways only: the offset is across the heading.
        let (dx, dy) = (v.x_m - pose.x_m, v.y_m - pose.y_m);
        let along = dx * pose.yaw_rad.cos() + dy * pose.yaw_rad.sin();
        assert!(along.abs() < 1e-9, "moved along the heading by {along}");
        let side = dx.hypot(dy);
        assert!(side <= pool.lateral_jitter_m + 1e-9, "{side} m");
        assert!((v.yaw_rad - pose.yaw_rad).abs() <= pool.yaw_jitter_deg.to_radians() + 1e-9);
        moved = moved.max(side);
        turned = turned.max((v.yaw_rad - pose.yaw_rad).abs());
    }
    assert!(moved > 0.8 * pool.lateral_jitter_m && turned > 0.8 * pool.yaw_jitter_deg.to_radians());
    // Nowhere free: the drive's own pose.
    assert_eq!(pool.jittered_view(3, pose, |_, _| false), pose);
    // No jitter configured: the drive's own pose.
    let still = DayPool {
        lateral_jitter_m: 0.0,
        yaw_jitter_deg: 0.0,
        ..pool.clone()
    };
    assert_eq!(still.jittered_view(3, pose, |_, _| true), pose);

    // In a dataset: frame poses differ from the drive's, odometry does not.
    let a = tempfile::tempdir().unwrap();
    let mut spec = small_spec(Route::Training, 8);
    spec.day_pool = Some(pool);
    write_dataset(a.path(), &spec, &|_, _| {}).unwrap();
    let b = tempfile::tempdir().unwrap();
    spec.day_pool = Some(still);
    write_dataset(b.path(), &spec, &|_, _| {}).unwrap();
    let (ja, jb) = (
        Dataset::open(a.path()).unwrap(),
        Dataset::open(b.path()).unwrap(),
    );
    assert_eq!(ja.odometry, jb.odometry);
    let off = ja
        .frames
        .iter()
        .zip(&jb.frames)
        .filter(|(fa, fb)| {
            let (pa, pb) = (
                ja.ground_truth
                    .iter()
                    .find(|g| g.stamp_ns() == fa.stamp_ns)
                    .unwrap(),
                jb.ground_truth
                    .iter()
                    .find(|g| g.stamp_ns() == fb.stamp_ns)
                    .unwrap(),
            );
            let (qa, qb) = (pa.to_planar(), pb.to_planar());
            (qa.x_m - qb.x_m).hypot(qa.y_m - qb.y_m) > 0.05
        })
        .count();
    assert!(off >= 6, "{off} of 8 frames seen from off the drive");
}
