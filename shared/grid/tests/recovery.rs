//! Recovery's mass drawn from the plane: the CPU backend's mixed correction against the
//! formula written out in f64 on random inputs (relative tolerance 1e-5 per cell), and a
//! kidnapped filter that recovers sooner when part of the injected mass comes from where
//! the plane says it is.

mod common;

use common::{Rng, kidnap_geometry, kidnap_run, square_plane, tracking_params};
use dmloc_grid::*;

#[test]
fn the_mixed_correction_is_the_formula() {
    for seed in 1..6u64 {
        let mut r = Rng(seed * 7919);
        let g = GridGeometry::new(0.0, 0.0, 0.5, 9 + seed as usize, 7, 4 + seed as usize).unwrap();
        let vol: Vec<f32> = (0..g.len()).map(|_| r.next_f32() + 0.01).collect();
        let lik: Vec<f32> = (0..g.plane_len())
            .map(|_| 0.3 + 0.7 * r.next_f32())
            .collect();
        let mix = Mix {
            keep: 0.7,
            uniform: 0.1 / g.len() as f32,
            from_plane: 0.2 * r.next_f32(),
            plane_floor: 0.5,
        };
        let mut cpu = CpuBackend::new(g).unwrap();
        cpu.load(&vol).unwrap();
        cpu.correct_mixed(&lik, &mix).unwrap();
        let got = cpu.read().unwrap();
        // The formula, in f64, on the belief as loaded (normalised).
        let total: f64 = vol.iter().map(|&v| f64::from(v)).sum();
        let want: Vec<f64> = (0..g.len())
            .map(|k| {
                let l = f64::from(lik[k % g.plane_len()]);
                let add = f64::from(mix.uniform)
                    + f64::from(mix.from_plane) * (l - f64::from(mix.plane_floor)).max(0.0);
                f64::from(vol[k]) / total * l * f64::from(mix.keep) + add * l
            })
            .collect();
        let sum: f64 = want.iter().sum();
        for (k, (&a, &b)) in got.iter().zip(&want).enumerate() {
            let b = b / sum;
            assert!(
                (f64::from(a) - b).abs() <= 1e-5 * b,
                "seed {seed} cell {k}: {a} vs {b}"
            );
        }
    }
}

fn geom() -> GridGeometry {
    kidnap_geometry()
}

/// The filter on [`geom`] with the embedded config's sensor floor and recovery but for
/// `from_plane` and `base_weight`.
fn filter_params(from_plane: f64, base_weight: f64) -> FilterParams {
    tracking_params(RecoveryParams {
        base_weight,
        from_plane,
        ..RecoveryParams::default()
    })
}

/// A plane at the sensor floor (0.5, as the embedded config's) everywhere but a 2 m
/// square around (x, y).
fn plane_at(g: &GridGeometry, x_m: f64, y_m: f64) -> Vec<f32> {
    square_plane(g, x_m, y_m, 1.0, 0.5)
}

/// Frames after the jump until the pose is within 1.5 m of the new place for good (of 60).
fn frames_to_recover(from_plane: f64) -> usize {
    let g = geom();
    let params = filter_params(from_plane, RecoveryParams::default().base_weight);
    let mut f = MarkovFilter::new(params, Box::new(CpuBackend::new(g).unwrap())).unwrap();
    let cov = [[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.05]];
    f.init_gaussian(Pose2::new(8.0, 10.0, 0.0), cov).unwrap();
    // Standing still: the planes agree with the belief, then it is carried to (30, 10).
    kidnap_run(&mut f, &plane_at(&g, 8.0, 10.0), &plane_at(&g, 30.0, 10.0)).frames_to_recover
}

#[test]
fn drawing_from_the_plane_recovers_a_kidnapping_sooner() {
    // 16 and 9 frames when written.
    let (uniform, plane) = (frames_to_recover(0.0), frames_to_recover(1.0));
    assert!(
        uniform <= 60,
        "uniform recovery within 60 frames, got {uniform}"
    );
    assert!(
        3 * plane <= 2 * uniform,
        "from the plane {plane} frames, uniformly {uniform}"
    );
}

#[test]
fn a_plane_that_says_nothing_leaves_the_mix_uniform() {
    let g = geom();
    let params = |from_plane| filter_params(from_plane, 0.01);
    let run = |from_plane| {
        let mut f =
            MarkovFilter::new(params(from_plane), Box::new(CpuBackend::new(g).unwrap())).unwrap();
        f.init_gaussian(
            Pose2::new(8.0, 10.0, 0.0),
            [[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.05]],
        )
        .unwrap();
        let flat = vec![0.5f32; g.plane_len()];
        for _ in 0..20 {
            f.predict(&OdometryDelta {
                rot1_rad: 0.0,
                trans_m: 0.5,
                rot2_rad: 0.0,
            })
            .unwrap();
            f.correct(&PlaneView::covering(&g, g.nx, g.ny, &flat))
                .unwrap();
        }
        f.belief().unwrap()
    };
    let (a, b) = (run(0.0), run(1.0));
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-7, "volumes differ by {worst}");
}
