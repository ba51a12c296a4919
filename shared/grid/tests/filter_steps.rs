//! Each step of the filter on its own, on the CPU backend.
#![allow(clippy::needless_range_loop)]

use dmloc_grid::motion::{apply_dense, apply_separable};
use dmloc_grid::*;

fn geom(nx: usize, ny: usize, nt: usize, cell_m: f64) -> GridGeometry {
    GridGeometry::new(-5.0, 2.0, cell_m, nx, ny, nt).unwrap()
}

fn no_noise() -> MotionNoise {
    MotionNoise {
        alpha1: 0.0,
        alpha2: 0.0,
        alpha3: 0.0,
        alpha4: 0.0,
    }
}

fn params(g: GridGeometry) -> FilterParams {
    FilterParams {
        geometry: g,
        noise: MotionNoise::default(),
        kernel: KernelLimits {
            theta: 7,
            y: 15,
            x: 15,
        },
        sensor_floor: 0.05,
        floor_evidence: 0.0,
        sensor_exponent: 1.0,
        confidence: dmloc_grid::ConfidenceParams::OFF,
        // The fit itself, unscaled: the tests compare it with the Gaussian put in.
        extract: ExtractParams {
            covariance_scale: 1.0,
            ..ExtractParams::default()
        },
        recovery: RecoveryParams::OFF,
        exact_turns: false,
    }
}

fn delta_volume(g: &GridGeometry, c: usize, iy: usize, ix: usize) -> Vec<f32> {
    let mut v = vec![0.0; g.len()];
    v[g.index(c, iy, ix)] = 1.0;
    v
}

#[test]
fn pure_shift_moves_a_delta_exactly() {
    let g = geom(32, 32, 8, 0.5);
    let mut acc = MotionAccumulator::new(g.ntheta);
    // 2.0 m forward: 4 cells along each channel's heading.
    let step = acc.step(
        &g,
        &no_noise(),
        &KernelLimits::default(),
        &OdometryDelta {
            rot1_rad: 0.0,
            trans_m: 2.0,
            rot2_rad: 0.0,
        },
    );
    for (c, (dx, dy)) in [
        (0usize, (4i32, 0i32)),
        (2, (0, 4)),
        (4, (-4, 0)),
        (6, (0, -4)),
        (1, (3, 3)),
    ] {
        let mut vol = delta_volume(&g, c, 16, 16);
        let mut tmp = vec![0.0; g.len()];
        apply_separable(&g, &step, &mut vol, &mut tmp, 1.0);
        let want = g.index(c, (16 + dy) as usize, (16 + dx) as usize);
        assert_eq!(vol[want], 1.0, "channel {c}");
        assert_eq!(vol.iter().filter(|&&v| v != 0.0).count(), 1);
    }
}

#[test]
fn theta_wraps_around() {
    let g = geom(8, 8, 8, 0.5);
    let mut acc = MotionAccumulator::new(g.ntheta);
    // +90° = +2 channels: channel 7 lands in channel 1.
    let step = acc.step(
        &g,
        &no_noise(),
        &KernelLimits::default(),
        &OdometryDelta {
            rot1_rad: 0.0,
            trans_m: 0.0,
            rot2_rad: std::f64::consts::FRAC_PI_2,
        },
    );
    assert_eq!(step.shift_theta, 2);
    let mut vol = delta_volume(&g, 7, 3, 4);
    let mut tmp = vec![0.0; g.len()];
    apply_separable(&g, &step, &mut vol, &mut tmp, 1.0);
    assert_eq!(vol[g.index(1, 3, 4)], 1.0);
    // And backwards: −135° from channel 1 → channel 6.
    let step = acc.step(
        &g,
        &no_noise(),
        &KernelLimits::default(),
        &OdometryDelta {
            rot1_rad: 0.0,
            trans_m: 0.0,
            rot2_rad: -3.0 * std::f64::consts::FRAC_PI_4,
        },
    );
    apply_separable(&g, &step, &mut vol, &mut tmp, 1.0);
    assert_eq!(vol[g.index(6, 3, 4)], 1.0);
    // The dense form wraps the same way.
    let dense = apply_dense(&g, &step, &delta_volume(&g, 1, 3, 4), 1.0);
    assert_eq!(dense[g.index(6, 3, 4)], 1.0);
}

#[test]
fn mass_is_conserved_away_from_borders() {
    let g = geom(64, 64, 16, 0.25);
    let mut f = MarkovFilter::new(params(g), Box::new(CpuBackend::new(g).unwrap())).unwrap();
    let centre = Pose2::new(g.cell_centre_x_m(32.0), g.cell_centre_y_m(32.0), 0.3);
    f.init_gaussian(centre, [[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.1]])
        .unwrap();
    for k in 0..10 {
        f.predict(&OdometryDelta {
            rot1_rad: 0.05,
            trans_m: 0.3 * (k % 3) as f64 - 0.2,
            rot2_rad: -0.1,
        })
        .unwrap();
        f.apply_motion().unwrap();
    }
    // `belief()` normalises, so its sum says nothing; the mass is checked on the raw
    // motion pass below, from this belief.
    let vol = f.belief().unwrap();
    // Mass conservation of the motion itself (no renormalisation): a pass over the volume.
    let mut acc = MotionAccumulator::new(g.ntheta);
    let step = acc.step(
        &g,
        &MotionNoise::default(),
        &KernelLimits::default(),
        &OdometryDelta {
            rot1_rad: 0.2,
            trans_m: 1.5,
            rot2_rad: 0.4,
        },
    );
    let mut v = vol.clone();
    let mut tmp = vec![0.0; g.len()];
    apply_separable(&g, &step, &mut v, &mut tmp, 1.0);
    let moved: f64 = v.iter().map(|&x| x as f64).sum();
    assert!((moved - 1.0).abs() < 1e-5, "mass after motion {moved}");
}

#[test]
fn mass_leaves_through_the_border() {
    let g = geom(16, 16, 8, 0.5);
    let mut acc = MotionAccumulator::new(g.ntheta);
    let step = acc.step(
        &g,
        &no_noise(),
        &KernelLimits::default(),
        &OdometryDelta {
            rot1_rad: 0.0,
            trans_m: 1.0,
            rot2_rad: 0.0,
        },
    );
    let mut vol = delta_volume(&g, 0, 5, 15);
    let mut tmp = vec![0.0; g.len()];
    apply_separable(&g, &step, &mut vol, &mut tmp, 1.0);
    assert!(vol.iter().all(|&v| v == 0.0));
}

#[test]
fn a_blobs_pose_is_its_centre() {
    let g = geom(80, 60, 36, 0.25);
    let mut f = MarkovFilter::new(params(g), Box::new(CpuBackend::new(g).unwrap())).unwrap();
    for (x, y, yaw) in [
        (1.13, 7.31, 0.4),
        (4.0, 9.9, -2.9),
        (-1.7, 12.2, 3.1),
        (9.0, 4.0, 1.0),
    ] {
        f.init_gaussian(
            Pose2::new(x, y, yaw),
            [[0.3, 0.05, 0.0], [0.05, 0.2, 0.0], [0.0, 0.0, 0.05]],
        )
        .unwrap();
        let e = f.extract().unwrap();
        assert!(
            (e.pose_in_map.x_m - x).abs() < 0.5 * g.cell_m,
            "x {} vs {x}",
            e.pose_in_map.x_m
        );
        assert!(
            (e.pose_in_map.y_m - y).abs() < 0.5 * g.cell_m,
            "y {} vs {y}",
            e.pose_in_map.y_m
        );
        let half_bin = 0.5 * g.theta_step_rad();
        assert!(
            wrap_angle(e.pose_in_map.yaw_rad - yaw).abs() < half_bin,
            "yaw {}",
            e.pose_in_map.yaw_rad
        );
        assert_eq!(e.status, PoseStatus::Ok);
    }
}

/// A turn smaller than half a channel moves no mass between channels. With
/// `exact_turns` the pose turns with it and the drive after it follows the turned heading;
/// without, both stay the channel's (the paper's T_t).
#[test]
fn a_turn_below_one_channel_turns_the_pose_and_the_drive() {
    let g = geom(80, 60, 36, 0.25); // 10° channels
    let turn_rad = 4f64.to_radians();
    for exact_turns in [true, false] {
        let p = FilterParams {
            noise: no_noise(),
            exact_turns,
            ..params(g)
        };
        let mut f = MarkovFilter::new(p, Box::new(CpuBackend::new(g).unwrap())).unwrap();
        // σ_yaw 1.8°: the mass is in channel 0, its neighbours hold < 1e-6 of it.
        let cov = [[0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.001]];
        f.init_gaussian(Pose2::new(0.0, 8.0, 0.0), cov).unwrap();
        f.predict(&OdometryDelta {
            rot1_rad: 0.0,
            trans_m: 0.0,
            rot2_rad: turn_rad,
        })
        .unwrap();
        let heading = if exact_turns { turn_rad } else { 0.0 };
        let e = f.extract().unwrap();
        assert!(
            (e.pose_in_map.yaw_rad - heading).abs() < 1e-6,
            "exact {exact_turns}: yaw {}",
            e.pose_in_map.yaw_rad
        );
        for _ in 0..40 {
            f.predict(&OdometryDelta {
                rot1_rad: 0.0,
                trans_m: 0.25,
                rot2_rad: 0.0,
            })
            .unwrap();
            f.apply_motion().unwrap();
        }
        // 10 m along 4°: (9.976, 8.698); along the channel's 0°: (10, 8).
        let e = f.extract().unwrap();
        let (x, y) = (10.0 * heading.cos(), 8.0 + 10.0 * heading.sin());
        assert!(
            (e.pose_in_map.x_m - x).abs() < 0.5 * g.cell_m
                && (e.pose_in_map.y_m - y).abs() < 0.5 * g.cell_m,
            "exact {exact_turns}: pose {:?}, want ({x}, {y})",
            e.pose_in_map
        );
        assert!(
            (e.pose_in_map.yaw_rad - heading).abs() < 1e-4,
            "exact {exact_turns}: yaw {}",
            e.pose_in_map.yaw_rad
        );
    }
}

#[test]
fn covariance_of_a_known_gaussian_within_ten_percent() {
    let g = geom(120, 120, 72, 0.1);
    let mut p = params(g);
    p.extract.fit_radius_m = 5.0;
    let mut f = MarkovFilter::new(p, Box::new(CpuBackend::new(g).unwrap())).unwrap();
    let cov = [[0.64, 0.2, 0.05], [0.2, 0.36, -0.03], [0.05, -0.03, 0.09]];
    f.init_gaussian(Pose2::new(1.0, 8.0, 2.0), cov).unwrap();
    let e = f.extract().unwrap();
    for i in 0..3 {
        let rel = (e.covariance[i][i] - cov[i][i]).abs() / cov[i][i];
        assert!(
            rel < 0.10,
            "var[{i}] {} vs {}",
            e.covariance[i][i],
            cov[i][i]
        );
    }
    // Off-diagonals: within 10 % of the geometric mean of the variances they couple.
    for (i, j) in [(0, 1), (0, 2), (1, 2)] {
        let scale = (cov[i][i] * cov[j][j]).sqrt();
        assert!(
            (e.covariance[i][j] - cov[i][j]).abs() < 0.1 * scale,
            "cov[{i}][{j}] {}",
            e.covariance[i][j]
        );
    }
}

#[test]
fn status_tells_sure_ambiguous_and_lost() {
    let g = geom(80, 80, 16, 0.25);
    let mut f = MarkovFilter::new(params(g), Box::new(CpuBackend::new(g).unwrap())).unwrap();
    let e = f.extract().unwrap();
    assert_eq!(e.status, PoseStatus::Lost);
    assert!(
        (e.entropy_nats - (g.len() as f64).ln()).abs() < 1e-3,
        "uniform entropy {}",
        e.entropy_nats
    );

    // Two equal blobs 10 m apart: ambiguous, both reported as modes.
    let sharp = [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]];
    let a = dmloc_grid::filter::gaussian_volume(&g, Pose2::new(-1.0, 7.0, 0.0), sharp).unwrap();
    let b = dmloc_grid::filter::gaussian_volume(&g, Pose2::new(9.0, 17.0, 1.5), sharp).unwrap();
    let both: Vec<f32> = a.iter().zip(&b).map(|(x, y)| x + y).collect();
    let mut backend = CpuBackend::new(g).unwrap();
    backend.load(&both).unwrap();
    let e = backend.extract(&ExtractParams::default()).unwrap();
    assert_eq!(e.status, PoseStatus::Ambiguous);
    assert!(e.modes.len() >= 2);
    assert!((e.modes[0].mass - 0.5).abs() < 0.05 && (e.modes[1].mass - 0.5).abs() < 0.05);

    // One blob: ok, and the entropy is far below uniform.
    backend.load(&a).unwrap();
    let e = backend.extract(&ExtractParams::default()).unwrap();
    assert_eq!(e.status, PoseStatus::Ok);
    assert!(e.modes[0].mass > 0.95);
}

#[test]
fn correction_pulls_the_belief_and_the_floor_keeps_the_truth() {
    let g = geom(64, 64, 8, 0.5);
    let mut f = MarkovFilter::new(params(g), Box::new(CpuBackend::new(g).unwrap())).unwrap();
    // A plane at a quarter of the grid resolution with a peak near (10 m, 20 m).
    let (m, cell) = (16usize, 2.0);
    let mut data = vec![0.0f32; m * m];
    let (px, py) = ((10.0 - g.origin_x_m) / cell, (20.0 - g.origin_y_m) / cell);
    for j in 0..m {
        for i in 0..m {
            let d2 = (i as f64 + 0.5 - px).powi(2) + (j as f64 + 0.5 - py).powi(2);
            data[j * m + i] = (-0.5 * d2).exp() as f32;
        }
    }
    let plane = PlaneView {
        width: m,
        height: m,
        origin_x_m: g.origin_x_m,
        origin_y_m: g.origin_y_m,
        cell_m: cell,
        data: &data,
    };
    for _ in 0..5 {
        f.correct(&plane).unwrap();
    }
    let e = f.extract().unwrap();
    assert!(
        (e.pose_in_map.x_m - 10.0).abs() < 1.0 && (e.pose_in_map.y_m - 20.0).abs() < 1.0,
        "{e:?}"
    );
    // A plane of zeros (a failed heatmap) cannot zero the belief: the floor holds.
    let zeros = vec![0.0f32; m * m];
    let r = f
        .correct(&PlaneView {
            data: &zeros,
            ..plane
        })
        .unwrap();
    assert!(!r.reset_to_uniform);
    let e2 = f.extract().unwrap();
    assert!((e2.pose_in_map.x_m - e.pose_in_map.x_m).abs() < 1e-6);
}

#[test]
fn nan_odometry_is_refused_and_changes_nothing() {
    let g = geom(16, 16, 8, 0.5);
    let mut f = MarkovFilter::new(params(g), Box::new(CpuBackend::new(g).unwrap())).unwrap();
    f.init_gaussian(
        Pose2::new(0.0, 6.0, 0.0),
        [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]],
    )
    .unwrap();
    let before = f.belief().unwrap();
    let e = f
        .predict(&OdometryDelta {
            rot1_rad: f64::NAN,
            trans_m: 1.0,
            rot2_rad: 0.0,
        })
        .unwrap_err();
    assert!(matches!(e, GridError::NonFiniteOdometry));
    assert!(
        f.predict_between(&Pose2::new(0.0, f64::INFINITY, 0.0), &Pose2::default())
            .is_err()
    );
    assert_eq!(f.belief().unwrap(), before);
}

#[test]
fn gaussian_init_rejects_bad_covariance() {
    let g = geom(16, 16, 8, 0.5);
    let mut f = MarkovFilter::new(params(g), Box::new(CpuBackend::new(g).unwrap())).unwrap();
    let e = f.init_gaussian(
        Pose2::default(),
        [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
    );
    assert!(e.unwrap_err().to_string().contains("positive definite"));
}

/// A plane (16 × 16, 2 m cells over the grid) with one peak at (x, y).
fn peak_plane(g: &GridGeometry, x: f64, y: f64) -> Vec<f32> {
    let (m, cell) = (16usize, 2.0);
    let (px, py) = ((x - g.origin_x_m) / cell, (y - g.origin_y_m) / cell);
    let mut data = vec![0.0f32; m * m];
    for j in 0..m {
        for i in 0..m {
            let d2 = (i as f64 + 0.5 - px).powi(2) + (j as f64 + 0.5 - py).powi(2);
            data[j * m + i] = (-0.5 * d2).exp() as f32;
        }
    }
    data
}

fn view<'a>(g: &GridGeometry, data: &'a [f32]) -> PlaneView<'a> {
    PlaneView {
        width: 16,
        height: 16,
        origin_x_m: g.origin_x_m,
        origin_y_m: g.origin_y_m,
        cell_m: 2.0,
        data,
    }
}

/// Frames until the estimate is within 1.5 m of (x, y) under planes peaked there, from a
/// sharp belief 15 m away (a kidnapping); None if not within `max`.
fn frames_to_recover(recovery: RecoveryParams, max: usize) -> Option<usize> {
    let g = geom(64, 64, 8, 0.5);
    let p = FilterParams {
        recovery,
        ..params(g)
    };
    let mut f = MarkovFilter::new(p, Box::new(CpuBackend::new(g).unwrap())).unwrap();
    let sharp = [[0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.05]];
    f.init_gaussian(Pose2::new(0.0, 10.0, 0.0), sharp).unwrap();
    let (tx, ty) = (15.0, 22.0);
    let data = peak_plane(&g, tx, ty);
    for k in 1..=max {
        f.correct(&view(&g, &data)).unwrap();
        let e = f.extract().unwrap();
        if (e.pose_in_map.x_m - tx).hypot(e.pose_in_map.y_m - ty) < 1.5 {
            return Some(k);
        }
    }
    None
}

#[test]
fn a_kidnapped_belief_recovers_only_with_recovery() {
    // Without any uniform mass the far-off cells underflowed to zero: no plane brings the
    // belief back. With the default recovery it follows the planes within a few frames.
    assert_eq!(frames_to_recover(RecoveryParams::OFF, 40), None);
    let k = frames_to_recover(RecoveryParams::default(), 40).expect("recovers");
    assert!(k <= 15, "took {k} frames");
    // The adaptive share matters: the base weight alone is slower.
    let base_only = RecoveryParams {
        max_weight: 0.0,
        ..RecoveryParams::default()
    };
    let k0 = frames_to_recover(base_only, 40).expect("recovers slowly");
    assert!(k0 >= k, "base only {k0}, adaptive {k}");
}

#[test]
fn recovery_costs_nothing_while_tracking() {
    // Planes that agree with the belief: the estimate with recovery is the one without,
    // to a millimetre, and no more than the base weight is ever injected.
    let g = geom(64, 64, 8, 0.5);
    let run = |recovery: RecoveryParams| {
        let p = FilterParams {
            recovery,
            ..params(g)
        };
        let mut f = MarkovFilter::new(p, Box::new(CpuBackend::new(g).unwrap())).unwrap();
        let cov = [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.05]];
        f.init_gaussian(Pose2::new(2.0, 12.0, 0.0), cov).unwrap();
        let mut injected: f64 = 0.0;
        let mut last = None;
        for k in 0..20 {
            let (x, y) = (2.0 + 0.5 * k as f64, 12.0);
            f.predict(&OdometryDelta {
                rot1_rad: 0.0,
                trans_m: if k == 0 { 0.0 } else { 0.5 },
                rot2_rad: 0.0,
            })
            .unwrap();
            let data = peak_plane(&g, x, y);
            let r = f.correct(&view(&g, &data)).unwrap();
            injected = injected.max(r.injected);
            last = Some(f.extract().unwrap());
        }
        (last.unwrap(), injected)
    };
    let (on, injected) = run(RecoveryParams::default());
    let (off, _) = run(RecoveryParams::OFF);
    let d =
        (on.pose_in_map.x_m - off.pose_in_map.x_m).hypot(on.pose_in_map.y_m - off.pose_in_map.y_m);
    assert!(d < 1e-3, "moved {d} m");
    assert!(injected < 0.02, "injected up to {injected}");
}

#[test]
fn ok_needs_the_dominant_mode_to_hold_ok_mass() {
    let g = geom(80, 80, 16, 0.25);
    let sharp = [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]];
    let a = dmloc_grid::filter::gaussian_volume(&g, Pose2::new(-1.0, 7.0, 0.0), sharp).unwrap();
    // 40 % of the mass in the blob, 60 % spread uniformly: one clear mode but not a sure one.
    let sa: f32 = a.iter().sum();
    let n = g.len() as f32;
    let mixed: Vec<f32> = a.iter().map(|v| 0.4 * v / sa + 0.6 / n).collect();
    let mut backend = CpuBackend::new(g).unwrap();
    backend.load(&mixed).unwrap();
    let lenient = ExtractParams {
        ok_mass: 0.3,
        covariance_scale: 1.0,
        ..ExtractParams::default()
    };
    let strict = ExtractParams {
        ok_mass: 0.6,
        ..ExtractParams::default()
    };
    assert_eq!(backend.extract(&lenient).unwrap().status, PoseStatus::Ok);
    assert_eq!(
        backend.extract(&strict).unwrap().status,
        PoseStatus::Ambiguous
    );
    // The covariance scale multiplies the fitted covariance.
    let e1 = backend.extract(&lenient).unwrap();
    let e2 = backend
        .extract(&ExtractParams {
            covariance_scale: 4.0,
            ..lenient
        })
        .unwrap();
    for i in 0..3 {
        assert!((e2.covariance[i][i] - 4.0 * e1.covariance[i][i]).abs() < 1e-12);
    }
    // A heading scale of its own scales the heading's variance alone, its covariances with
    // x and y by the geometric mean, and leaves the position block as it was.
    let e3 = backend
        .extract(&ExtractParams {
            covariance_scale: 4.0,
            heading_covariance_scale: Some(0.25),
            ..lenient
        })
        .unwrap();
    let d = [2.0, 2.0, 0.5];
    for i in 0..3 {
        for j in 0..3 {
            let want = d[i] * d[j] * e1.covariance[i][j];
            assert!(
                (e3.covariance[i][j] - want).abs() <= 1e-12 * (1.0 + want.abs()),
                "[{i}][{j}]: {} against {want}",
                e3.covariance[i][j]
            );
        }
    }
    assert_eq!(e3.pose_in_map, e1.pose_in_map);
}

/// A plane whose mass is spread over two look-alike places is floored higher with
/// `sensor.confidence` on, so it moves the belief less; a plane with its mass at one
/// place keeps the sensor floor and moves it as before.
#[test]
fn a_spread_plane_is_floored_higher_and_moves_the_belief_less() {
    let g = geom(64, 64, 8, 0.5);
    let one = peak_plane(&g, 5.0, 20.0);
    let two: Vec<f32> = one
        .iter()
        .zip(peak_plane(&g, 20.0, 10.0))
        .map(|(a, b)| a + b)
        .collect();
    let confidence = ConfidenceParams {
        radius_m: 6.0,
        none_below: 0.6,
        full_above: 0.9,
    };
    // The mass near the peak after 3 planes, with and without confidence.
    let run = |plane: &[f32], confidence: ConfidenceParams| {
        let p = FilterParams {
            confidence,
            ..params(g)
        };
        let mut f = MarkovFilter::new(p, Box::new(CpuBackend::new(g).unwrap())).unwrap();
        let mut last = None;
        for _ in 0..3 {
            last = Some(f.correct(&view(&g, plane)).unwrap());
        }
        (f.extract().unwrap().modes[0].mass, last.unwrap())
    };
    let (spread_off, r_off) = run(&two, ConfidenceParams::OFF);
    let (spread_on, r_on) = run(&two, confidence);
    let (single_off, _) = run(&one, ConfidenceParams::OFF);
    let (single_on, r_single) = run(&one, confidence);
    // Two equal peaks 18 m apart: about half the mass near the first (6 m holds nearly
    // all of a peak of σ 2 m); the floor goes to 1 (share ≤ 0.6).
    let share = r_on.peak_share.unwrap();
    assert!((0.45..=0.5).contains(&share), "{share}");
    assert_eq!(r_off.plane_floor, 0.05);
    assert_eq!(r_on.plane_floor, 1.0);
    assert!(spread_on < 0.5 * spread_off, "{spread_on} vs {spread_off}");
    // One peak: all its mass near it, the floor and the result as without confidence.
    assert!(r_single.peak_share.unwrap() > 0.95);
    assert_eq!(r_single.plane_floor, 0.05);
    assert!(
        (single_on - single_off).abs() < 1e-9,
        "{single_on} vs {single_off}"
    );
}

/// The sensor exponent reaches the update: a uniform belief under a plane peaked at one
/// place, floored at 0.75, moves only where the plane rises above 0.75 of its peak; raised
/// to 0.1 first, the update follows `max(l^0.1, 0.75)` cell by cell (to 1e-5 relative
/// after normalising), so cells at a quarter of the peak gain too.
#[test]
fn the_sensor_exponent_tempers_the_plane_before_its_floor() {
    let g = geom(64, 64, 8, 0.5);
    let data = peak_plane(&g, 10.0, 12.0);
    let mut lik = vec![0.0f32; g.plane_len()];
    for exponent in [1.0f32, 0.1] {
        let p = FilterParams {
            sensor_floor: 0.75,
            sensor_exponent: exponent,
            ..params(g)
        };
        let mut f = MarkovFilter::new(p, Box::new(CpuBackend::new(g).unwrap())).unwrap();
        f.init_uniform().unwrap();
        f.correct(&view(&g, &data)).unwrap();
        let belief = f.belief().unwrap();
        // The reference: the plain plane resampled, raised, floored, normalised.
        sensor::resample(&view(&g, &data), &g, 1.0, 0.0, &mut lik).unwrap();
        let want: Vec<f64> = lik
            .iter()
            .map(|&l| f64::from(l.powf(exponent).max(0.75)))
            .collect();
        let total: f64 = want.iter().sum();
        let sum: f64 = belief.iter().map(|&v| f64::from(v)).sum();
        // Every channel alike: compare each channel's plane with the reference.
        let channel = belief.chunks_exact(g.plane_len()).next().unwrap();
        let sum = sum / g.ntheta as f64;
        let mut quarter = 0;
        for (k, (&b, w)) in channel.iter().zip(&want).enumerate() {
            let (b, w) = (f64::from(b) / sum, w / total);
            assert!(
                (b - w).abs() <= 1e-5 * w,
                "τ {exponent}, cell {k}: {b} against {w}"
            );
            if (0.2..0.3).contains(&lik[k]) {
                quarter += 1;
                // At a quarter of the peak: the floor alone says nothing, the tempered
                // plane lifts it above the floor's cells.
                let floor_share = 0.75 / total;
                assert_eq!(w > floor_share * 1.01, exponent < 1.0, "cell {k}");
            }
        }
        assert!(quarter > 0);
    }
}
