//! Simulated wheel odometry: Thrun's odometry motion model (variance form) sampled at every
//! odometry step, so the integrated odometry drifts as a real vehicle's does.

use crate::rng::Rng;
use crate::trajectory::Sample;
use dmloc_geometry::{MotionNoise, OdometryDelta, Pose2};

/// Draws a noisy version of `delta` from the model (`MotionNoise::sample`) with this
/// simulation's random stream.
pub fn sample_delta(delta: &OdometryDelta, noise: &MotionNoise, rng: &mut Rng) -> OdometryDelta {
    noise.sample(delta, || rng.normal())
}

/// Odometry poses for a ground-truth trajectory sampled at the odometry rate. The `odom`
/// frame coincides with `map` at the first sample, so raw odometry can be compared with
/// ground truth directly; from there on every step's noise accumulates.
pub fn noisy_odometry(ground_truth: &[Sample], noise: &MotionNoise, seed: u64) -> Vec<Sample> {
    let mut rng = Rng::derive(seed, 0x0D0);
    let Some(first) = ground_truth.first() else {
        return Vec::new();
    };
    let mut odom = Pose2::new(first.x_m, first.y_m, first.yaw_rad);
    let mut out = Vec::with_capacity(ground_truth.len());
    // Wheel odometry is planar: the odom frame is map's at the first pose, on its floor.
    out.push(Sample { z_m: 0.0, ..*first });
    for w in ground_truth.windows(2) {
        let a = Pose2::new(w[0].x_m, w[0].y_m, w[0].yaw_rad);
        let b = Pose2::new(w[1].x_m, w[1].y_m, w[1].yaw_rad);
        let delta = OdometryDelta::from_relative(&a.between(&b));
        let noisy = sample_delta(&delta, noise, &mut rng);
        odom = odom.compose(&noisy.to_relative());
        out.push(Sample {
            stamp_ns: w[1].stamp_ns,
            x_m: odom.x_m,
            y_m: odom.y_m,
            yaw_rad: odom.yaw_rad,
            // Wheel odometry is planar.
            z_m: 0.0,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_variance_matches_the_formula() {
        let noise = MotionNoise {
            alpha1: 0.2,
            alpha2: 0.1,
            alpha3: 0.3,
            alpha4: 0.05,
        };
        let d = OdometryDelta {
            rot1_rad: 0.3,
            trans_m: 0.5,
            rot2_rad: -0.2,
        };
        // Thrun's variance form (Probabilistic Robotics, table 5.6), by hand, not through
        // `MotionNoise::variances`:
        //   rot1:  α1·0.3² + α2·0.5²           = 0.2·0.09 + 0.1·0.25        = 0.043
        //   trans: α3·0.5² + α4·(0.3² + 0.2²)  = 0.3·0.25 + 0.05·(0.09+0.04) = 0.0815
        //   rot2:  α1·0.2² + α2·0.5²           = 0.2·0.04 + 0.1·0.25        = 0.033
        let (v1, vt, v2) = (0.043, 0.0815, 0.033);
        let mut rng = Rng::new(42);
        let n = 200_000;
        let draws: Vec<OdometryDelta> =
            (0..n).map(|_| sample_delta(&d, &noise, &mut rng)).collect();
        let var = |f: &dyn Fn(&OdometryDelta) -> f64, mean: f64| {
            draws.iter().map(|x| (f(x) - mean).powi(2)).sum::<f64>() / n as f64
        };
        let s1 = var(&|x| x.rot1_rad, d.rot1_rad);
        let st = var(&|x| x.trans_m, d.trans_m);
        let s2 = var(&|x| x.rot2_rad, d.rot2_rad);
        for (got, want) in [(s1, v1), (st, vt), (s2, v2)] {
            assert!(
                (got - want).abs() < 0.1 * want,
                "sample variance {got} vs {want}"
            );
        }
    }

    #[test]
    fn standing_still_does_not_drift_and_motion_does() {
        let still: Vec<Sample> = (0..100)
            .map(|k| Sample {
                stamp_ns: k * 20_000_000,
                x_m: 3.0,
                y_m: 4.0,
                yaw_rad: 0.5,
                z_m: 0.0,
            })
            .collect();
        let odom = noisy_odometry(&still, &MotionNoise::default(), 1);
        assert!(
            odom.iter()
                .all(|s| (s.x_m - 3.0).abs() < 1e-12 && (s.y_m - 4.0).abs() < 1e-12)
        );
        let moving: Vec<Sample> = (0..500)
            .map(|k| Sample {
                stamp_ns: k * 20_000_000,
                x_m: 0.05 * k as f64,
                y_m: 0.0,
                yaw_rad: 0.0,
                z_m: 0.0,
            })
            .collect();
        let odom = noisy_odometry(&moving, &MotionNoise::default(), 1);
        let last = odom.last().unwrap();
        assert!(((last.x_m - 24.95).powi(2) + last.y_m.powi(2)).sqrt() > 0.01);
        assert_eq!(noisy_odometry(&moving, &MotionNoise::default(), 1), odom);
    }
}
