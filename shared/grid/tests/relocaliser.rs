//! The relocaliser: a second, global belief that takes over when it explains the planes
//! better. A kidnapped filter recovers sooner with it; a filter that tracks the right
//! place beside a flickering false peak never hands over; on two floors it finds the
//! vehicle on the other floor; the volumes it needs are asked for by name.

mod common;

use common::{KidnapRun, Rng, kidnap_geometry, kidnap_run, plane_at, tracking_params};
use dmloc_grid::*;

fn geom() -> GridGeometry {
    kidnap_geometry()
}

/// The embedded config's tracking (floor 0.5, its recovery), with the relocaliser at
/// `second_floor` (0: off) and its default threshold.
fn params(second_floor: f64) -> FilterParams {
    params_with(second_floor, RelocaliserParams::OFF.switch_nats)
}

fn params_with(second_floor: f64, switch_nats: f64) -> FilterParams {
    tracking_params(RecoveryParams {
        relocaliser: RelocaliserParams {
            sensor_floor: second_floor,
            switch_nats,
            ..RelocaliserParams::OFF
        },
        ..RecoveryParams::default()
    })
}

fn volumes(p: &FilterParams, floors: usize) -> Vec<Box<dyn VolumeBackend>> {
    (0..p.volumes_for(floors))
        .map(|_| Box::new(CpuBackend::new(p.geometry).unwrap()) as Box<dyn VolumeBackend>)
        .collect()
}

const COV: [[f64; 3]; 3] = [[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.05]];

/// Frames after the jump until the pose is within 1.5 m of the new place for good (of 60),
/// and how often the relocaliser took over.
fn frames_to_recover(second_floor: f64, switch_nats: f64) -> (usize, u64) {
    frames_to_recover_drifting(second_floor, switch_nats, 0.0)
}

fn frames_to_recover_drifting(
    second_floor: f64,
    switch_nats: f64,
    drift_nats: f64,
) -> (usize, u64) {
    let mut p = params_with(second_floor, switch_nats);
    p.recovery.relocaliser.drift_nats = drift_nats;
    recover(p)
}

/// A filter with `p` tracking (8, 10) when the vehicle is carried to (30, 10): the run and
/// how often the relocaliser took over.
fn carried(p: FilterParams) -> (KidnapRun, u64) {
    let g = geom();
    let mut f = MarkovFilter::with_floors(p, volumes(&p, 1), Floors::single()).unwrap();
    f.init_gaussian(Pose2::new(8.0, 10.0, 0.0), COV).unwrap();
    let run = kidnap_run(
        &mut f,
        &plane_at(&g, &[(8.0, 10.0)]),
        &plane_at(&g, &[(30.0, 10.0)]),
    );
    (run, f.relocalisations())
}

/// Frames to recover and hand-overs of [`carried`].
fn recover(p: FilterParams) -> (usize, u64) {
    let (run, handed) = carried(p);
    (run.frames_to_recover, handed)
}

#[test]
fn the_relocaliser_recovers_a_kidnapping_sooner() {
    // 16 frames alone, 11 and 8 with the relocaliser when written.
    let (alone, none) = frames_to_recover(0.0, 4.0);
    let (with, handed) = frames_to_recover(0.1, 4.0);
    let (eager, _) = frames_to_recover(0.1, 2.0);
    assert_eq!(none, 0);
    assert_eq!(handed, 1, "one hand-over");
    assert!(alone <= 60, "recovery alone within 60 frames, got {alone}");
    assert!(
        with < alone && eager < with && 2 * eager <= alone,
        "with the relocaliser {with} frames ({eager} with a lower threshold), alone {alone}"
    );
}

/// `ok` poses while tracking (30 planes) and `ok` poses more than 1.5 m off after a 22 m
/// jump (60 planes), with the relocaliser only casting doubt at `doubt_nats` (0: never).
fn ok_before_and_wrong_after(doubt_nats: f64) -> (usize, usize, u64) {
    let mut p = params(0.1);
    p.recovery.relocaliser.hand_over = false;
    p.recovery.relocaliser.doubt_nats = doubt_nats;
    let (run, handed) = carried(p);
    (run.ok_before, run.ok_wrong_after, handed)
}

#[test]
fn it_runs_beside_the_evidence_asked_of_ok_poses() {
    // The evidence only grades the status; the beliefs, and so the recovery, are the same.
    let plain = params(0.3);
    let mut gated = plain;
    gated.extract.evidence_floor = 0.01;
    gated.extract.ok_evidence_nats = Some(0.0);
    assert_eq!(recover(gated), recover(plain));
}

#[test]
fn doubt_withholds_ok_from_a_kidnapped_belief_but_not_from_a_right_one() {
    let (ok_plain, wrong_plain, _) = ok_before_and_wrong_after(0.0);
    // 13 without, 6 with 1 nat when written (the second belief needs a few planes to
    // gather at the new place, and then leads by at most ln 2 per plane).
    let (ok_doubt, wrong_doubt, handed) = ok_before_and_wrong_after(1.0);
    eprintln!(
        "ok while tracking {ok_plain} / {ok_doubt}, ok but wrong {wrong_plain} / {wrong_doubt}"
    );
    assert_eq!(handed, 0, "hand_over = false never hands over");
    assert_eq!(
        ok_doubt, ok_plain,
        "doubt costs nothing while the belief is right"
    );
    assert!(
        wrong_plain >= 3 && 2 * wrong_doubt <= wrong_plain,
        "ok but wrong: {wrong_doubt} with doubt, {wrong_plain} without"
    );
}

#[test]
fn the_drift_allowance_discounts_the_lead() {
    // Scored with the tracked belief's floor (0.5), no plane gives a lead over ln 2 nats:
    // an allowance above it means no hand-over ever; a small one delays it.
    let (plain, _) = frames_to_recover(0.1, 4.0);
    let (small, handed_small) = frames_to_recover_drifting(0.1, 4.0, 0.1);
    let (_, handed_never) = frames_to_recover_drifting(0.1, 4.0, 0.7);
    assert_eq!(handed_small, 1);
    assert_eq!(handed_never, 0);
    assert!(
        small >= plain,
        "{small} frames with a 0.1 nat allowance, {plain} without"
    );
}

/// A filter tracking the right place (8, 10) for 150 planes, every third also (or only,
/// every ninth) showing a false place 22 m away: the relocaliser must never take over.
fn never_replaced_beside_a_flicker(p: FilterParams) {
    let g = geom();
    let mut f = MarkovFilter::with_floors(p, volumes(&p, 1), Floors::single()).unwrap();
    f.init_gaussian(Pose2::new(8.0, 10.0, 0.0), COV).unwrap();
    let right = plane_at(&g, &[(8.0, 10.0)]);
    let both = plane_at(&g, &[(8.0, 10.0), (30.0, 10.0)]);
    let wrong = plane_at(&g, &[(30.0, 10.0)]);
    for k in 0..150 {
        let plane = match k % 9 {
            0 => &wrong,
            3 | 6 => &both,
            _ => &right,
        };
        let r = f
            .correct(&PlaneView::covering(&g, g.nx, g.ny, plane))
            .unwrap();
        assert!(!r.relocalised, "handed over at plane {k}");
        let e = f.extract().unwrap();
        assert!(
            (e.pose_in_map.x_m - 8.0).hypot(e.pose_in_map.y_m - 10.0) < 1.0,
            "plane {k}: {:?}",
            e.pose_in_map
        );
    }
    assert_eq!(f.relocalisations(), 0);
}

#[test]
fn a_right_belief_beside_a_flickering_false_peak_is_never_replaced() {
    never_replaced_beside_a_flicker(params(0.1));
}

/// A filter with `p` on two floors (no ramps), tracking (8, 10) on floor 0.
fn on_floor_zero_of_two(p: FilterParams) -> MarkovFilter {
    let floors = Floors {
        count: 2,
        ramps: Vec::new(),
    };
    let mut f = MarkovFilter::with_floors(p, volumes(&p, 2), floors).unwrap();
    f.init_gaussian_on_floor(0, Pose2::new(8.0, 10.0, 0.0), COV)
        .unwrap();
    f
}

/// Planes until the pose's floor is 1 for good (of 60), where the vehicle tracked on
/// floor 0 turns out to be one floor up: the same place, seen on floor 1's plane only.
fn frames_to_floor(second_floor: f64) -> usize {
    let g = geom();
    let p = params(second_floor);
    let mut f = on_floor_zero_of_two(p);
    let flat = vec![0.02f32; g.plane_len()];
    let here = plane_at(&g, &[(8.0, 10.0)]);
    let mut last_wrong = 0;
    for k in 1..=60 {
        let planes = [
            PlaneView::covering(&g, g.nx, g.ny, &flat),
            PlaneView::covering(&g, g.nx, g.ny, &here),
        ];
        f.correct_floors(&planes).unwrap();
        if f.extract().unwrap().floor != 1 {
            last_wrong = k;
        }
    }
    last_wrong + 1
}

#[test]
fn it_finds_the_vehicle_on_another_floor_sooner() {
    let (alone, with) = (frames_to_floor(0.0), frames_to_floor(0.1));
    assert!(
        with < alone && with <= 15,
        "with the relocaliser {with} planes, alone {alone}"
    );
}

#[test]
fn its_volumes_are_asked_for() {
    let p = params(0.1);
    assert_eq!(p.volumes_for(3), 6);
    assert_eq!(params(0.0).volumes_for(3), 3);
    let err = MarkovFilter::with_floors(p, volumes(&params(0.0), 1), Floors::single())
        .err()
        .unwrap();
    assert!(err.to_string().contains("relocaliser"), "{err}");
    let bad = FilterParams {
        recovery: RecoveryParams {
            relocaliser: RelocaliserParams {
                sensor_floor: 0.1,
                switch_nats: 0.0,
                ..RelocaliserParams::OFF
            },
            ..RecoveryParams::default()
        },
        ..p
    };
    assert!(bad.validate().is_err());
}

/// Frames to recover (of 60) and hand-overs in the kidnapping scenario with the rig's weak
/// evidence: both beliefs floored at 0.75 (a plane moves the odds by at most 4 : 3), the
/// second's uniform share 0.05, `from_plane` of it drawn from the planes.
fn frames_to_recover_weak(from_plane: f64) -> (usize, u64) {
    recover(weak_params(from_plane))
}

/// Both beliefs floored at 0.75, the second's uniform share 0.05, `from_plane` of it drawn
/// from the planes.
fn weak_params(from_plane: f64) -> FilterParams {
    let mut p = params_with(0.75, 4.0);
    p.sensor_floor = 0.75;
    p.recovery.relocaliser.base_weight = 0.05;
    p.recovery.relocaliser.from_plane = from_plane;
    p
}

#[test]
fn drawn_from_the_planes_it_finds_a_kidnapped_vehicle_under_weak_evidence() {
    // When written: 36 frames with the uniform share, 21 with it drawn from the planes (one
    // hand-over; 4 nats at ≤ ln 4/3 per plane need 14 planes once the second belief
    // holds the new place).
    let (uniform, _) = frames_to_recover_weak(0.0);
    let drawn = frames_to_recover_weak(1.0);
    one_hand_over_sooner("drawn from the planes", drawn, uniform, 25, 10);
}

/// `faster` (frames, hand-overs) is one hand-over, recovering within `within` frames and at
/// least `by` frames before `slower`.
fn one_hand_over_sooner(what: &str, faster: (usize, u64), slower: usize, within: usize, by: usize) {
    let (frames, handed) = faster;
    eprintln!("{what}: {frames} frames ({handed} hand-overs), otherwise {slower}");
    assert_eq!(handed, 1, "{what}: one hand-over");
    assert!(
        frames <= within && frames + by <= slower,
        "{what}: {frames} frames, otherwise {slower}"
    );
}

#[test]
fn drawn_from_the_planes_it_still_never_replaces_a_right_belief_beside_a_flicker() {
    never_replaced_beside_a_flicker(weak_params(1.0));
}

#[test]
fn a_share_from_the_planes_outside_zero_to_one_is_refused() {
    let mut p = params(0.1);
    p.recovery.relocaliser.from_plane = 1.5;
    let err = p.validate().unwrap_err();
    assert!(err.to_string().contains("from_plane"), "{err}");
}

/// The lead the CUSUM adds up is each belief's predictive likelihood of the plane floored
/// at `score_floor` (0: at the tracked belief's own floor), computed here by hand from
/// both beliefs' marginals before the plane: the tracked one's Gaussian, the second's
/// uniform start.
fn lead_against_reference(score_floor: f64, floor_used: f32) {
    let g = geom();
    let mut p = params(0.1);
    p.recovery.relocaliser.score_floor = score_floor;
    let mut f = MarkovFilter::with_floors(p, volumes(&p, 1), Floors::single()).unwrap();
    f.init_gaussian(Pose2::new(8.0, 10.0, 0.0), COV).unwrap();
    let tracked = f.floor_marginals().unwrap();
    // A random plane in [0.001, 1], its peak 1.
    let mut rng = Rng(0x2545_f491_4f6c_dd1d);
    let mut plane: Vec<f32> = (0..g.plane_len())
        .map(|_| 0.001 + 0.999 * rng.next_f32())
        .collect();
    plane[7] = 1.0;
    f.correct(&PlaneView::covering(&g, g.nx, g.ny, &plane))
        .unwrap();
    let l = |v: f32| f64::from(v.max(floor_used));
    let total: f64 = tracked.iter().map(|&m| f64::from(m)).sum();
    let first: f64 = tracked
        .iter()
        .zip(&plane)
        .map(|(&m, &v)| f64::from(m) * l(v))
        .sum::<f64>()
        / total;
    let second: f64 = plane.iter().map(|&v| l(v)).sum::<f64>() / plane.len() as f64;
    let want = second.ln() - first.ln();
    let got = f.relocaliser_gain_nats().unwrap();
    assert!(
        (got - want).abs() < 1e-4,
        "score_floor {score_floor}: lead {got} nats, by hand {want}"
    );
}

#[test]
fn the_lead_is_scored_at_the_score_floor() {
    // The tracked belief's floor is the embedded config's 0.5.
    lead_against_reference(0.0, 0.5);
    lead_against_reference(0.01, 0.01);
    lead_against_reference(0.2, 0.2);
}

/// The rig's weak evidence (both beliefs floored at 0.75, the second's uniform share
/// 0.05) but the second belief at a floor of 0.3 and the lead scored at `score_floor`.
fn weak_scored(score_floor: f64) -> FilterParams {
    let mut p = weak_params(0.0);
    p.recovery.relocaliser.sensor_floor = 0.3;
    p.recovery.relocaliser.score_floor = score_floor;
    p
}

#[test]
fn scored_below_the_floor_it_finds_a_kidnapped_vehicle_under_weak_evidence() {
    // When written: 22 frames with the lead scored at the tracked floor, 8 at 0.01.
    let (floored, _) = recover(weak_scored(0.0));
    one_hand_over_sooner(
        "the lead scored at 0.01",
        recover(weak_scored(0.01)),
        floored,
        12,
        8,
    );
}

#[test]
fn scored_below_the_floor_it_still_never_replaces_a_right_belief_beside_a_flicker() {
    never_replaced_beside_a_flicker(weak_scored(0.01));
    let mut p = params(0.1);
    p.recovery.relocaliser.score_floor = 0.01;
    never_replaced_beside_a_flicker(p);
}

#[test]
fn a_score_floor_outside_zero_to_one_is_refused() {
    let mut p = params(0.1);
    p.recovery.relocaliser.score_floor = -0.1;
    let err = p.validate().unwrap_err();
    assert!(err.to_string().contains("score_floor"), "{err}");
}

/// On two floors, tracked on floor 0 and carried to another place on floor 1: the plane
/// of the hand-over already reads the second belief's pose and floor (the floors'
/// weights are the second belief's, not the replaced one's), with and without the lead
/// scored below the floor.
#[test]
fn a_hand_over_takes_the_second_beliefs_floors_at_once() {
    for score_floor in [0.0, 0.01] {
        let g = geom();
        let mut p = params(0.1);
        p.recovery.relocaliser.score_floor = score_floor;
        let mut f = on_floor_zero_of_two(p);
        let flat = vec![0.02f32; g.plane_len()];
        let (here, there) = (plane_at(&g, &[(8.0, 10.0)]), plane_at(&g, &[(30.0, 10.0)]));
        let mut handed_at = None;
        for k in 0..60 {
            let planes: [&[f32]; 2] = if k < 10 {
                [&here, &flat]
            } else {
                [&flat, &there]
            };
            let views: Vec<PlaneView> = planes
                .iter()
                .map(|p| PlaneView::covering(&g, g.nx, g.ny, p))
                .collect();
            let r = f.correct_floors(&views).unwrap();
            if r.relocalised {
                let e = f.extract().unwrap();
                assert_eq!(e.floor, 1, "score_floor {score_floor}, plane {k}: {e:?}");
                let d = (e.pose_in_map.x_m - 30.0).hypot(e.pose_in_map.y_m - 10.0);
                assert!(d < 1.5, "score_floor {score_floor}, plane {k}: {d} m off");
                handed_at.get_or_insert(k);
            }
        }
        assert_eq!(f.relocalisations(), 1, "score_floor {score_floor}");
        assert!(handed_at.is_some());
    }
}
