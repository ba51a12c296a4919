//! Evaluation on inputs whose answer is known by construction.

use dmloc_eval::{
    Alignment, EvalError, EvalOptions, PALETTE, Rgb, Sim3, TumPose, associate, evaluate,
    fit_alignment, parse_tum, plot_errors, plot_trajectories, read_tum, write_tum,
};
use dmloc_geometry::Pose2;
use nalgebra::{Rotation3, Vector3};
use std::path::PathBuf;

/// SplitMix64: a tiny seeded generator, so the tests need no extra crate.
struct Rng(u64);
impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A wandering 3D trajectory at 10 Hz with random orientations.
fn random_trajectory(rng: &mut Rng, n: usize, z_spread_m: f64) -> Vec<TumPose> {
    let mut p = [0.0f64; 3];
    (0..n)
        .map(|i| {
            p[0] += rng.uniform(-1.0, 1.0);
            p[1] += rng.uniform(-1.0, 1.0);
            p[2] = rng.uniform(-z_spread_m, z_spread_m);
            let q = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
            ];
            let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            TumPose {
                stamp_s: (i as u64 * 100_000_000) as f64 / 1e9,
                t: p,
                q: q.map(|c| c / n),
            }
        })
        .collect()
}

fn planar_trajectory(n: usize) -> Vec<TumPose> {
    (0..n)
        .map(|i| {
            let a = i as f64 * 0.05;
            TumPose::from_planar(
                i as u64 * 100_000_000,
                &Pose2::new(10.0 * a.cos(), 6.0 * (2.0 * a).sin(), a),
            )
        })
        .collect()
}

fn opts(alignment: Alignment) -> EvalOptions {
    EvalOptions {
        alignment,
        ..EvalOptions::default()
    }
}

/// A unique scratch directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);
impl TempDir {
    fn new(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let dir =
            std::env::temp_dir().join(format!("dmloc-eval-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn a_one_metre_shift_is_one_metre_unaligned_and_nothing_aligned() {
    let gt = planar_trajectory(200);
    let est: Vec<TumPose> = gt
        .iter()
        .map(|p| TumPose {
            t: [p.t[0] + 0.6, p.t[1] - 0.8, p.t[2]],
            ..*p
        })
        .collect();
    let ev = evaluate(&gt, &est, &opts(Alignment::None)).unwrap();
    assert_eq!(ev.matched(), 200);
    for v in [
        ev.ape.rmse,
        ev.ape.mean,
        ev.ape.median,
        ev.ape.min,
        ev.ape.max,
    ] {
        assert!((v - 1.0).abs() < 1e-12, "{:?}", ev.ape);
    }
    assert!(ev.ape.std < 1e-12 && (ev.ape.sse - 200.0).abs() < 1e-9);
    assert!(ev.heading.max < 1e-9, "a shift does not turn");
    assert!(
        ev.rpe.unwrap().max < 1e-9,
        "a shift does not change relative motion"
    );
    for a in [Alignment::Se2, Alignment::Se3] {
        let ev = evaluate(&gt, &est, &opts(a)).unwrap();
        assert!(ev.ape.rmse < 1e-9, "{a}: {:?}", ev.ape);
        assert!((ev.transform.translation - Vector3::new(-0.6, 0.8, 0.0)).norm() < 1e-9);
    }
}

#[test]
fn se3_alignment_recovers_a_rigid_transform() {
    let mut rng = Rng(7);
    let gt = random_trajectory(&mut rng, 150, 2.0);
    let truth = Sim3 {
        rotation: *Rotation3::from_euler_angles(0.3, -0.2, 2.0).matrix(),
        translation: Vector3::new(5.0, -3.0, 1.5),
        scale: 1.0,
    };
    // The estimate is the ground truth seen from another frame: est = truth⁻¹ · gt.
    let inverse = Sim3 {
        rotation: truth.rotation.transpose(),
        translation: -(truth.rotation.transpose() * truth.translation),
        scale: 1.0,
    };
    let est: Vec<TumPose> = gt.iter().map(|p| inverse.apply_pose(p)).collect();
    let fit = fit_alignment(&est, &gt, Alignment::Se3, false).unwrap();
    assert!((fit.rotation - truth.rotation).norm() < 1e-9, "{fit:?}");
    assert!(
        (fit.translation - truth.translation).norm() < 1e-9,
        "{fit:?}"
    );
    let ev = evaluate(&gt, &est, &opts(Alignment::Se3)).unwrap();
    assert!(
        ev.ape.max < 1e-9 && ev.heading.max < 1e-6,
        "{:?}",
        ev.heading
    );

    // With a scale too (Sim(3), evo -s).
    let s = 0.8;
    let est_scaled: Vec<TumPose> = est
        .iter()
        .map(|p| TumPose {
            t: p.t.map(|v| v * s),
            ..*p
        })
        .collect();
    let fit = fit_alignment(&est_scaled, &gt, Alignment::Se3, true).unwrap();
    assert!((fit.scale - 1.0 / s).abs() < 1e-9, "{fit:?}");
    assert!((fit.rotation - truth.rotation).norm() < 1e-9);
    let ev = evaluate(
        &gt,
        &est_scaled,
        &EvalOptions {
            correct_scale: true,
            ..opts(Alignment::Se3)
        },
    )
    .unwrap();
    assert!(ev.ape.max < 1e-9 && ev.rpe.unwrap().max < 1e-9);
}

#[test]
fn se2_alignment_recovers_a_planar_transform_and_ignores_height() {
    let gt = planar_trajectory(120);
    let (yaw, tx, ty) = (-2.5f64, 4.0, 7.0);
    // est = T⁻¹ · gt for T = (yaw, tx, ty); and the estimate is 1.2 m up (a camera).
    let (s, c) = yaw.sin_cos();
    let est: Vec<TumPose> = gt
        .iter()
        .map(|p| {
            let q = p.to_planar();
            let (dx, dy) = (q.x_m - tx, q.y_m - ty);
            let mut e = TumPose::from_planar(
                p.stamp_ns(),
                &Pose2::new(c * dx + s * dy, -s * dx + c * dy, q.yaw_rad - yaw),
            );
            e.t[2] = 1.2;
            e
        })
        .collect();
    let fit = fit_alignment(&est, &gt, Alignment::Se2, false).unwrap();
    let expected = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
    assert!((fit.rotation - expected.matrix()).norm() < 1e-9, "{fit:?}");
    assert!((fit.translation - Vector3::new(tx, ty, 0.0)).norm() < 1e-9);
    let ev = evaluate(&gt, &est, &opts(Alignment::Se2)).unwrap();
    assert!(ev.ape.max < 1e-9 && ev.heading.max < 1e-9);
    // A 3D fit absorbs the constant height in its translation and matches too.
    assert!(evaluate(&gt, &est, &opts(Alignment::Se3)).unwrap().ape.max < 1e-9);
    let ev0 = evaluate(&gt, &est, &opts(Alignment::None)).unwrap();
    assert!(ev0.ape.min > 1.2 - 1e-9);
    // Heading without alignment is the frame rotation, 2.5 rad = 143.2°.
    assert!((ev0.heading.mean - 2.5f64.to_degrees()).abs() < 1e-9);
}

#[test]
fn association_with_jittered_stamps_and_dropped_poses() {
    let mut rng = Rng(11);
    let gt = planar_trajectory(300);
    let mut est = Vec::new();
    let mut expected = Vec::new();
    for (i, g) in gt.iter().enumerate() {
        if i % 7 == 3 {
            continue; // dropped
        }
        let jitter = if i % 50 == 10 {
            0.03 // too far from any ground-truth stamp: never matched
        } else {
            rng.uniform(-0.009, 0.009)
        };
        if i % 50 != 10 {
            expected.push((est.len(), i));
        }
        est.push(TumPose {
            stamp_s: g.stamp_s + jitter,
            ..*g
        });
    }
    let pairs: Vec<(usize, usize)> = associate(&est, &gt, 0.01)
        .into_iter()
        .map(|p| (p.est, p.gt))
        .collect();
    assert_eq!(pairs, expected);
    // The estimate moved along its stamps exactly like the ground truth: zero error.
    let ev = evaluate(&gt, &est, &EvalOptions::default()).unwrap();
    assert_eq!(ev.matched(), expected.len());
    assert!(ev.ape.max < 1e-12);
    // A tighter window keeps only the poses whose jitter fits.
    let tight = associate(&est, &gt, 0.001);
    assert!(
        tight
            .iter()
            .all(|p| (est[p.est].stamp_s - gt[p.gt].stamp_s).abs() <= 0.001)
    );
    assert!(tight.len() < expected.len() / 4);
}

#[test]
fn tum_write_then_read_is_bit_exact() {
    let dir = TempDir::new("roundtrip");
    let mut rng = Rng(3);
    let mut poses = random_trajectory(&mut rng, 500, 3.0);
    for (i, p) in poses.iter_mut().enumerate() {
        p.stamp_s = (1_712_345_678_000_000_000u64 + i as u64 * 33_333_333) as f64 / 1e9;
        p.t[0] *= 1e-7 * (i as f64 + 1.0); // tiny and large magnitudes
        p.t[1] *= 1e5;
    }
    poses.push(TumPose::from_planar(
        123_456_789,
        &Pose2::new(-0.0, 1e-300, 3.0),
    ));
    let path = dir.0.join("traj.tum");
    write_tum(&path, &poses).unwrap();
    let back = read_tum(&path).unwrap();
    assert_eq!(back.len(), poses.len());
    for (a, b) in poses.iter().zip(&back) {
        let bits = |p: &TumPose| {
            let mut v = vec![p.stamp_s.to_bits()];
            v.extend(p.t.iter().chain(&p.q).map(|x| x.to_bits()));
            v
        };
        assert_eq!(bits(a), bits(b), "{a:?} read back as {b:?}");
    }
    assert_eq!(back[500].stamp_ns(), 123_456_789);
}

#[test]
fn malformed_lines_name_file_line_and_problem() {
    let dir = TempDir::new("malformed");
    let good = "1.0 0 0 0 0 0 0 1";
    for (body, line, what) in [
        (
            format!("# c\n{good}\n1.1 0 0 0 0 0 1\n"),
            3,
            "expected 8 values",
        ),
        (
            format!("{good}\n\n1.2 0 x 0 0 0 0 1\n"),
            3,
            "ty \"x\" is not a number",
        ),
        (format!("{good}\n1.2 0 0 nan 0 0 0 1\n"), 2, "tz is nan"),
        ("1.2 0 0 0 0 0 0 inf\n".to_string(), 1, "qw is inf"),
        (
            format!("{good}\n{good}\n1.3 0 0 0 0 0 0 0\n"),
            3,
            "quaternion",
        ),
        (format!("{good} 7\n"), 1, "found 9"),
    ] {
        let path = dir.0.join("bad.tum");
        std::fs::write(&path, &body).unwrap();
        let err = read_tum(&path).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.starts_with(&format!("{}:{line}: ", path.display())) && msg.contains(what),
            "{body:?} gave {msg:?}"
        );
        assert!(matches!(err, EvalError::Parse { line: l, .. } if l == line));
    }
    let missing = dir.0.join("missing.tum");
    let msg = read_tum(&missing).unwrap_err().to_string();
    assert!(msg.contains("missing.tum"), "{msg}");
    assert!(parse_tum("", "empty").unwrap().is_empty());
}

#[test]
fn bad_options_and_inputs_are_errors() {
    let gt = planar_trajectory(20);
    let far: Vec<TumPose> = gt
        .iter()
        .map(|p| TumPose {
            stamp_s: p.stamp_s + 100.0,
            ..*p
        })
        .collect();
    assert!(matches!(
        evaluate(&gt, &far, &EvalOptions::default()),
        Err(EvalError::NoMatches { .. })
    ));
    for o in [
        EvalOptions {
            max_diff_s: f64::NAN,
            ..EvalOptions::default()
        },
        EvalOptions {
            rpe_delta: 0,
            ..EvalOptions::default()
        },
    ] {
        let e = evaluate(&gt, &gt, &o).unwrap_err();
        assert!(matches!(e, EvalError::InvalidOption { .. }), "{e}");
    }
    // One matched pose cannot fix an alignment.
    let e = evaluate(&gt[..1], &gt[..1], &opts(Alignment::Se3)).unwrap_err();
    assert!(matches!(e, EvalError::DegenerateAlignment(_)), "{e}");
    // A pose too few for any RPE pair is not an error: the RPE is absent.
    let ev = evaluate(&gt[..1], &gt[..1], &EvalOptions::default()).unwrap();
    assert!(ev.rpe.is_none() && ev.ape.count == 1);
}

#[test]
fn plots_are_pngs_with_the_series_colours() {
    let dir = TempDir::new("plots");
    let gt = planar_trajectory(200);
    let est: Vec<TumPose> = gt
        .iter()
        .map(|p| TumPose {
            t: [p.t[0] * 1.05 + 0.5, p.t[1] * 0.95, 0.0],
            ..*p
        })
        .collect();
    let path = dir.0.join("traj.png");
    plot_trajectories(
        &path,
        &[
            ("ground truth", &gt, Rgb::GROUND_TRUTH),
            ("estimate", &est, PALETTE[0]),
        ],
        "Top view",
    )
    .unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (1000, 800));
    let has = |c: Rgb| img.pixels().any(|p| p.0 == [c.0, c.1, c.2]);
    assert!(has(Rgb::GROUND_TRUTH) && has(PALETTE[0]));
    assert_eq!(img.get_pixel(2, 2).0, [255, 255, 255], "white background");

    let ev = evaluate(&gt, &est, &opts(Alignment::Se2)).unwrap();
    let series = ev.translation_error_series();
    let path = dir.0.join("errors.png");
    plot_errors(
        &path,
        &[("estimate", &series, PALETTE[1])],
        "APE",
        "error [m]",
    )
    .unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    assert!(
        img.pixels()
            .any(|p| p.0 == [PALETTE[1].0, PALETTE[1].1, PALETTE[1].2])
    );

    let e = plot_trajectories(&dir.0.join("none.png"), &[], "nothing").unwrap_err();
    assert!(e.to_string().contains("none.png"), "{e}");
}
