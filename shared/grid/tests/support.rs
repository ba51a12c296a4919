//! The planes' support of the belief (`extract.ok_support`): its share of a plane's peak
//! above the sensor floor, averaged over planes. A belief on the peak has support 1, one
//! away from it 0, a flat plane leaves the average alone, and with a threshold a
//! kidnapped belief stops being reported `ok` while a tracking one stays `ok`.

mod common;

use common::{kidnap_geometry, kidnap_run, square_plane, tracking_params};
use dmloc_grid::*;

const COV: [[f64; 3]; 3] = [[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.05]];

/// Near 0 everywhere but 1 in a 4 m square around `(x, y)`.
fn plane_at(g: &GridGeometry, x: f64, y: f64) -> Vec<f32> {
    square_plane(g, x, y, 2.0, 0.02)
}

fn filter(ok_support: f64, support_alpha: f64) -> MarkovFilter {
    let mut p = tracking_params(RecoveryParams::default());
    p.extract.ok_support = ok_support;
    p.extract.support_alpha = support_alpha;
    let mut f = MarkovFilter::new(p, Box::new(CpuBackend::new(p.geometry).unwrap())).unwrap();
    f.init_gaussian(Pose2::new(8.0, 10.0, 0.0), COV).unwrap();
    f
}

#[test]
fn support_is_the_beliefs_share_of_the_peak() {
    let g = kidnap_geometry();
    let mut f = filter(0.0, 0.5);
    assert_eq!(f.support(), None, "no plane yet");
    let here = plane_at(&g, 8.0, 10.0);
    f.correct(&PlaneView::covering(&g, g.nx, g.ny, &here))
        .unwrap();
    let (last, avg) = f.support().unwrap();
    // σ ≈ 0.45 m around the peak's centre: nearly all of it inside the 4 m square.
    assert!(last > 0.97 && (avg - last).abs() < 1e-12, "{last} {avg}");
    // A plane flat at its floor says nothing: the average stays.
    let flat = vec![0.3f32; g.plane_len()];
    f.correct(&PlaneView::covering(&g, g.nx, g.ny, &flat))
        .unwrap();
    assert_eq!(f.support().unwrap().1, avg);
    // A peak 22 m away: none of the belief is on it; the average moves halfway (α 0.5).
    let there = plane_at(&g, 30.0, 10.0);
    f.correct(&PlaneView::covering(&g, g.nx, g.ny, &there))
        .unwrap();
    let (last, avg2) = f.support().unwrap();
    assert!(last < 0.01, "{last}");
    assert!((avg2 - (avg + 0.5 * (last - avg))).abs() < 1e-9, "{avg2}");
}

/// `ok` poses while tracking (30 planes), then `ok` poses more than 1.5 m off after a 22 m
/// jump (60 planes).
fn ok_before_and_wrong_after(ok_support: f64) -> (usize, usize) {
    let g = kidnap_geometry();
    let mut f = filter(ok_support, 0.2);
    let run = kidnap_run(&mut f, &plane_at(&g, 8.0, 10.0), &plane_at(&g, 30.0, 10.0));
    (run.ok_before, run.ok_wrong_after)
}

#[test]
fn without_support_a_kidnapped_belief_is_not_ok_but_a_tracking_one_is() {
    let (ok_plain, wrong_plain) = ok_before_and_wrong_after(0.0);
    let (ok_support, wrong_support) = ok_before_and_wrong_after(0.5);
    assert_eq!(ok_plain, 30);
    assert_eq!(ok_support, 30, "a belief on every peak stays ok");
    assert!(
        wrong_plain >= 5,
        "the plain filter is ok and wrong for a while: {wrong_plain}"
    );
    // With α 0.2 the average falls below 0.5 on the fourth plane after the jump.
    assert!(
        wrong_support <= 3 && wrong_support < wrong_plain,
        "ok but wrong after the jump: {wrong_support} with support, {wrong_plain} without"
    );
}

/// Frames after a 22 m jump until the pose is within 1.5 m of the new place for good (of
/// 60), with mass drawn from the planes below `unsupported_below` (0: never).
fn frames_to_recover(unsupported_below: f64) -> usize {
    let g = kidnap_geometry();
    let mut p = tracking_params(RecoveryParams {
        unsupported_below,
        unsupported_weight: 0.05,
        ..RecoveryParams::default()
    });
    p.extract.support_alpha = 0.2;
    let mut f = MarkovFilter::new(p, Box::new(CpuBackend::new(p.geometry).unwrap())).unwrap();
    f.init_gaussian(Pose2::new(8.0, 10.0, 0.0), COV).unwrap();
    let run = kidnap_run(&mut f, &plane_at(&g, 8.0, 10.0), &plane_at(&g, 30.0, 10.0));
    // A supported belief draws nothing from the planes: only the base share.
    assert!(
        run.max_injected_before < 1e-3,
        "injected {} while supported",
        run.max_injected_before
    );
    run.frames_to_recover
}

#[test]
fn mass_drawn_from_unsupporting_planes_recovers_a_kidnapping_sooner() {
    let plain = frames_to_recover(0.0);
    let drawn = frames_to_recover(0.3);
    assert!(plain <= 60, "recovery alone within 60 frames, got {plain}");
    // 15 frames alone, 12 with when written: the average (α 0.2) needs 6 planes to fall
    // from 1 below 0.3, then the drawn mass doubles every plane as the uniform mass does.
    assert!(
        drawn + 2 <= plain,
        "{drawn} frames with mass from the planes, {plain} without"
    );
}
