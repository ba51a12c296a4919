//! The planes' evidence for the belief (`extract.evidence_floor`): each plane scored,
//! floored low, against the belief's prediction and a uniform one's; `ok` withheld while
//! its running average is below `ok_evidence_nats`. Checked against the formula by hand,
//! on a kidnapping (fewer `ok` but wrong poses, no right one lost) and beside a
//! flickering false peak (never withheld).

mod common;

use common::{Rng, kidnap_geometry, kidnap_run, plane_at, tracking_params};
use dmloc_grid::*;

const COV: [[f64; 3]; 3] = [[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.05]];

/// The rig's tracking floor (0.75), the evidence scored at 0.01 and `ok` asking for
/// `ok_evidence_nats` of it (None: only reported).
fn params(ok_evidence_nats: Option<f64>) -> FilterParams {
    let mut p = tracking_params(RecoveryParams::default());
    p.sensor_floor = 0.75;
    p.extract.evidence_floor = 0.01;
    p.extract.ok_evidence_nats = ok_evidence_nats;
    p
}

fn filter(p: FilterParams) -> MarkovFilter {
    let backend = Box::new(CpuBackend::new(p.geometry).unwrap());
    let mut f = MarkovFilter::new(p, backend).unwrap();
    f.init_gaussian(Pose2::new(8.0, 10.0, 0.0), COV).unwrap();
    f
}

#[test]
fn the_evidence_is_the_predicted_beliefs_lead_over_a_uniform_one() {
    let g = kidnap_geometry();
    let p = params(None);
    let mut f = filter(p);
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut average = None;
    for k in 0..3 {
        let mut plane: Vec<f32> = (0..g.plane_len())
            .map(|_| 0.001 + 0.999 * rng.next_f32())
            .collect();
        plane[11 + 7 * k] = 1.0;
        let before = f.floor_marginals().unwrap();
        f.correct(&PlaneView::covering(&g, g.nx, g.ny, &plane))
            .unwrap();
        let l = |v: f32| f64::from(v.max(0.01));
        let total: f64 = before.iter().map(|&m| f64::from(m)).sum();
        let predicted = before
            .iter()
            .zip(&plane)
            .map(|(&m, &v)| f64::from(m) * l(v))
            .sum::<f64>()
            / total;
        let uniform = plane.iter().map(|&v| l(v)).sum::<f64>() / plane.len() as f64;
        let want = predicted.ln() - uniform.ln();
        let want_average = match average {
            None => want,
            Some(a) => a + p.extract.evidence_alpha * (want - a),
        };
        average = Some(want_average);
        let (last, avg) = f.evidence_nats().unwrap();
        assert!(
            (last - want).abs() < 1e-4,
            "plane {k}: {last} nats, by hand {want}"
        );
        assert!(
            (avg - want_average).abs() < 1e-4,
            "plane {k}: average {avg}, by hand {want_average}"
        );
    }
    // Not scored at all without a floor for it.
    let mut q = params(None);
    q.extract.evidence_floor = 0.0;
    let mut f = filter(q);
    f.correct(&PlaneView::covering(
        &g,
        g.nx,
        g.ny,
        &plane_at(&g, &[(8.0, 10.0)]),
    ))
    .unwrap();
    assert_eq!(f.evidence_nats(), None);
}

#[test]
fn evidence_withholds_ok_from_a_kidnapped_belief_but_not_from_a_right_one() {
    let g = kidnap_geometry();
    let (here, there) = (plane_at(&g, &[(8.0, 10.0)]), plane_at(&g, &[(30.0, 10.0)]));
    let plain = kidnap_run(&mut filter(params(None)), &here, &there);
    let asked = kidnap_run(&mut filter(params(Some(1.0))), &here, &there);
    eprintln!(
        "ok while tracking {} / {}, ok but wrong after the jump {} / {}, recovered after {} / {} planes",
        plain.ok_before,
        asked.ok_before,
        plain.ok_wrong_after,
        asked.ok_wrong_after,
        plain.frames_to_recover,
        asked.frames_to_recover
    );
    assert!(plain.ok_before >= 25, "{} ok of 30", plain.ok_before);
    assert_eq!(asked.ok_before, plain.ok_before, "nothing lost while right");
    assert!(
        plain.ok_wrong_after >= 10 && 3 * asked.ok_wrong_after <= plain.ok_wrong_after,
        "ok but wrong: {} asked, {} not",
        asked.ok_wrong_after,
        plain.ok_wrong_after
    );
    // The status only: the belief, and so its recovery, is the same.
    assert_eq!(asked.frames_to_recover, plain.frames_to_recover);
}

#[test]
fn a_right_belief_beside_a_flickering_false_peak_keeps_its_ok() {
    let g = kidnap_geometry();
    let right = plane_at(&g, &[(8.0, 10.0)]);
    let both = plane_at(&g, &[(8.0, 10.0), (30.0, 10.0)]);
    let wrong = plane_at(&g, &[(30.0, 10.0)]);
    let (mut plain, mut asked) = (filter(params(None)), filter(params(Some(1.0))));
    let mut ok = 0;
    // Right first: a belief whose very first plane speaks against it is withheld `ok`
    // (the average starts at that plane), as it should be.
    for k in 1..=150 {
        let plane = match k % 9 {
            0 => &wrong,
            3 | 6 => &both,
            _ => &right,
        };
        let view = PlaneView::covering(&g, g.nx, g.ny, plane);
        plain.correct(&view).unwrap();
        asked.correct(&view).unwrap();
        let (a, b) = (plain.extract().unwrap(), asked.extract().unwrap());
        assert_eq!(a.status, b.status, "plane {k}: the evidence withheld ok");
        ok += usize::from(a.status == PoseStatus::Ok);
    }
    assert!(
        ok >= 120,
        "{ok} of 150 planes ok: the comparison says little"
    );
}

/// The rig's way: two floors, one plane per floor summed and weighted by the floor head
/// (`sensor.floor_evidence` 0.9 in the update; the score floors those weights at the
/// evidence floor), after odometry. The prediction is a twin filter's, moved alike.
#[test]
fn on_two_floors_after_odometry_the_evidence_is_the_formulas() {
    let g = kidnap_geometry();
    let mut p = params(None);
    p.floor_evidence = 0.9;
    let make = || {
        let floors = Floors {
            count: 2,
            ramps: Vec::new(),
        };
        let volumes: Vec<Box<dyn VolumeBackend>> = (0..2)
            .map(|_| Box::new(CpuBackend::new(p.geometry).unwrap()) as Box<dyn VolumeBackend>)
            .collect();
        let mut f = MarkovFilter::with_floors(p, volumes, floors).unwrap();
        f.init_gaussian(Pose2::new(8.0, 10.0, 0.0), COV).unwrap();
        f
    };
    let (mut f, mut twin) = (make(), make());
    let d = OdometryDelta {
        rot1_rad: 0.1,
        trans_m: 0.4,
        rot2_rad: -0.05,
    };
    let s = p.extract.evidence_floor;
    let mut rng = Rng(0x5851_f42d_4c95_7f2d);
    for k in 0..3 {
        f.predict(&d).unwrap();
        twin.predict(&d).unwrap();
        // Floor 0's plane the stronger: the floor head's weight of floor 1 below 1.
        let planes: Vec<Vec<f32>> = [1.0f32, 0.3]
            .iter()
            .map(|&scale| {
                (0..g.plane_len())
                    .map(|_| scale * (0.001 + 0.999 * rng.next_f32()))
                    .collect()
            })
            .collect();
        let before = twin.floor_marginals().unwrap();
        let views: Vec<PlaneView> = planes
            .iter()
            .map(|q| PlaneView::covering(&g, g.nx, g.ny, q))
            .collect();
        f.correct_floors(&views).unwrap();
        twin.correct_floors(&views).unwrap();
        // By hand: the planes' sum floored at s, times each floor's max(m_f / m_top, s).
        let mass: Vec<f64> = planes
            .iter()
            .map(|q| q.iter().map(|&v| f64::from(v)).sum())
            .collect();
        let top = mass.iter().copied().fold(0.0, f64::max);
        let lik = |f: usize, c: usize| {
            let sum = f64::from(planes[0][c]) + f64::from(planes[1][c]);
            sum.max(s) * (mass[f] / top).max(s)
        };
        let n = g.plane_len();
        let total: f64 = before.iter().map(|&m| f64::from(m)).sum();
        let predicted = (0..2)
            .map(|f| {
                (0..n)
                    .map(|c| f64::from(before[f * n + c]) * lik(f, c))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / total;
        let uniform = (0..2)
            .map(|f| (0..n).map(|c| lik(f, c)).sum::<f64>() / n as f64)
            .sum::<f64>()
            / 2.0;
        let want = predicted.ln() - uniform.ln();
        let (last, _) = f.evidence_nats().unwrap();
        assert!(
            (last - want).abs() < 1e-4,
            "plane {k}: {last} nats, by hand {want}"
        );
    }
}

#[test]
fn evidence_settings_out_of_range_are_refused() {
    for (floor, alpha, nats) in [
        (-0.1, 0.2, None),
        (0.01, 0.0, None),
        (0.01, 0.2, Some(f64::NAN)),
    ] {
        let mut p = params(nats);
        p.extract.evidence_floor = floor;
        p.extract.evidence_alpha = alpha;
        let err = p.validate().unwrap_err();
        assert!(err.to_string().contains("evidence"), "{err}");
    }
}
