//! The planar vocabulary every dmloc crate shares, so a pose means one thing from the
//! simulator to the wire: [`Pose2`] and [`wrap_angle`], the [`nees`] of an error under a
//! covariance, and Thrun's odometry motion model ([`OdometryDelta`], [`MotionNoise`]),
//! which the filter blurs its belief with and the simulator draws odometry from.

#![warn(missing_docs)]

use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// What a geometric input can get wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// A pose or odometry reading with a NaN or infinite component.
    #[error("odometry is not finite (NaN or infinite)")]
    NonFiniteOdometry,
    /// A noise parameter that is negative or not finite.
    #[error("odometry noise: {name} must be finite and ≥ 0, got {value}")]
    Noise {
        /// Which parameter (`alpha1`..`alpha4`).
        name: &'static str,
        /// Its value.
        value: f64,
    },
}

/// A planar pose (REP-105 conventions: x forward/east, y left/north, yaw counter-clockwise).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading, rad (counter-clockwise from +x).
    pub yaw_rad: f64,
}

impl Pose2 {
    /// A pose from its parts.
    pub const fn new(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        Self { x_m, y_m, yaw_rad }
    }

    /// `self ∘ other`: `other` expressed in this pose's frame, taken to the parent frame.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let (s, c) = self.yaw_rad.sin_cos();
        Pose2 {
            x_m: self.x_m + c * other.x_m - s * other.y_m,
            y_m: self.y_m + s * other.x_m + c * other.y_m,
            yaw_rad: wrap_angle(self.yaw_rad + other.yaw_rad),
        }
    }

    /// The pose `p` such that `self ∘ p == other` (the motion from `self` to `other`).
    pub fn between(&self, other: &Pose2) -> Pose2 {
        let (s, c) = self.yaw_rad.sin_cos();
        let dx = other.x_m - self.x_m;
        let dy = other.y_m - self.y_m;
        Pose2 {
            x_m: c * dx + s * dy,
            y_m: -s * dx + c * dy,
            yaw_rad: wrap_angle(other.yaw_rad - self.yaw_rad),
        }
    }

    /// Whether every component is finite (not NaN or infinite).
    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.yaw_rad.is_finite()
    }

    /// `self` as `[x_m, y_m, yaw_rad]`.
    pub fn to_array(&self) -> [f64; 3] {
        [self.x_m, self.y_m, self.yaw_rad]
    }
}

/// Wraps an angle to `[-π, π)`.
pub fn wrap_angle(a_rad: f64) -> f64 {
    let w = (a_rad + PI).rem_euclid(TAU) - PI;
    // rem_euclid can return TAU for tiny negative inputs through rounding.
    if w >= PI { w - TAU } else { w }
}

/// Normalised estimation error squared of `estimate` against `truth` under `covariance`
/// over (x, y, yaw): eᵀ Σ⁻¹ e, with the heading error wrapped. A consistent estimator's
/// NEES follows χ²₃ (mean 3, 90 % below 7.81). `None` when Σ is not positive definite
/// enough to invert (determinant ≤ 0 or not finite).
pub fn nees(estimate: &Pose2, truth: &Pose2, covariance: &[[f64; 3]; 3]) -> Option<f64> {
    let e = [
        estimate.x_m - truth.x_m,
        estimate.y_m - truth.y_m,
        wrap_angle(estimate.yaw_rad - truth.yaw_rad),
    ];
    let m = covariance;
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if !(det.is_finite() && det > 0.0) {
        return None;
    }
    // Cofactor inverse of the symmetric 3 × 3 covariance.
    let mut q = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            let (a, b) = ((j + 1) % 3, (j + 2) % 3);
            let (c, d) = ((i + 1) % 3, (i + 2) % 3);
            let inv_ij = (m[a][c] * m[b][d] - m[a][d] * m[b][c]) / det;
            q += e[i] * inv_ij * e[j];
        }
    }
    Some(q)
}

/// The two parts of [`nees`] that calibrate apart: the position's, over (x, y) under the
/// covariance's position block (χ²₂ when consistent: mean 2), and the heading's, its
/// squared error over its variance (χ²₁: mean 1). Either is `None` when its block is not
/// positive definite.
pub fn nees_position_heading(
    estimate: &Pose2,
    truth: &Pose2,
    covariance: &[[f64; 3]; 3],
) -> (Option<f64>, Option<f64>) {
    let (dx, dy) = (estimate.x_m - truth.x_m, estimate.y_m - truth.y_m);
    let dt = wrap_angle(estimate.yaw_rad - truth.yaw_rad);
    let m = covariance;
    let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    let position = (det.is_finite() && det > 0.0 && m[0][0] > 0.0)
        .then(|| (m[1][1] * dx * dx - (m[0][1] + m[1][0]) * dx * dy + m[0][0] * dy * dy) / det);
    let heading = (m[2][2].is_finite() && m[2][2] > 0.0).then(|| dt * dt / m[2][2]);
    (position, heading)
}

/// Below this translation the heading of travel is undefined; δrot1 is taken as 0.
const STANDSTILL_M: f64 = 1e-9;

/// Odometry between two readings as rotate → translate → rotate (Thrun, *Probabilistic
/// Robotics*, §5.4). `trans_m` is signed: a reversing vehicle has `trans_m < 0` and a small
/// `rot1_rad`, instead of a half-turn, a drive and another half-turn.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OdometryDelta {
    /// First rotation, towards the direction of travel, rad.
    pub rot1_rad: f64,
    /// Signed translation along it, m.
    pub trans_m: f64,
    /// Second rotation, to the final heading, rad.
    pub rot2_rad: f64,
}

impl OdometryDelta {
    /// Decomposes the motion from odometry pose `a` to odometry pose `b`.
    pub fn between(a: &Pose2, b: &Pose2) -> Result<Self, GeometryError> {
        if !a.is_finite() || !b.is_finite() {
            return Err(GeometryError::NonFiniteOdometry);
        }
        Ok(Self::from_relative(&a.between(b)))
    }

    /// Decomposes a motion given in the frame of the starting pose.
    pub fn from_relative(rel: &Pose2) -> Self {
        let dist = rel.x_m.hypot(rel.y_m);
        if dist < STANDSTILL_M {
            return Self {
                rot1_rad: 0.0,
                trans_m: 0.0,
                rot2_rad: wrap_angle(rel.yaw_rad),
            };
        }
        let mut rot1 = rel.y_m.atan2(rel.x_m);
        let mut trans = dist;
        if rot1.abs() > FRAC_PI_2 {
            // Driving backwards: face the other way and translate negatively.
            rot1 = wrap_angle(rot1 + PI);
            trans = -dist;
        }
        Self {
            rot1_rad: rot1,
            trans_m: trans,
            rot2_rad: wrap_angle(rel.yaw_rad - rot1),
        }
    }

    /// The motion in the starting pose's frame.
    pub fn to_relative(&self) -> Pose2 {
        Pose2 {
            x_m: self.trans_m * self.rot1_rad.cos(),
            y_m: self.trans_m * self.rot1_rad.sin(),
            yaw_rad: wrap_angle(self.rot1_rad + self.rot2_rad),
        }
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.rot1_rad.is_finite() && self.trans_m.is_finite() && self.rot2_rad.is_finite()
    }
}

/// Odometry noise, variance form (Thrun Table 5.6; nav2's `alpha1..alpha4`).
///
/// var(δrot1) = α1·δrot1² + α2·δtrans², var(δtrans) = α3·δtrans² + α4·(δrot1² + δrot2²),
/// var(δrot2) = α1·δrot2² + α2·δtrans².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionNoise {
    /// Rotation noise from rotation, rad²/rad².
    pub alpha1: f64,
    /// Rotation noise from translation, rad²/m².
    pub alpha2: f64,
    /// Translation noise from translation, m²/m².
    pub alpha3: f64,
    /// Translation noise from rotation, m²/rad².
    pub alpha4: f64,
}

impl Default for MotionNoise {
    fn default() -> Self {
        Self {
            alpha1: 0.2,
            alpha2: 0.2,
            alpha3: 0.2,
            alpha4: 0.2,
        }
    }
}

impl MotionNoise {
    /// Every α finite and ≥ 0, or the first that is not.
    pub fn validate(&self) -> Result<(), GeometryError> {
        for (name, value) in [
            ("alpha1", self.alpha1),
            ("alpha2", self.alpha2),
            ("alpha3", self.alpha3),
            ("alpha4", self.alpha4),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(GeometryError::Noise { name, value });
            }
        }
        Ok(())
    }

    /// (var δrot1 in rad², var δtrans in m², var δrot2 in rad²).
    pub fn variances(&self, d: &OdometryDelta) -> (f64, f64, f64) {
        let r1 = d.rot1_rad * d.rot1_rad;
        let t = d.trans_m * d.trans_m;
        let r2 = d.rot2_rad * d.rot2_rad;
        (
            self.alpha1 * r1 + self.alpha2 * t,
            self.alpha3 * t + self.alpha4 * (r1 + r2),
            self.alpha1 * r2 + self.alpha2 * t,
        )
    }

    /// A noisy version of `d`: each component plus a zero-mean Gaussian with the model's
    /// variance; `standard_normal` draws N(0, 1) (the caller owns the random stream, so a
    /// simulation stays reproducible from its seed).
    pub fn sample(
        &self,
        d: &OdometryDelta,
        mut standard_normal: impl FnMut() -> f64,
    ) -> OdometryDelta {
        let (v_rot1, v_trans, v_rot2) = self.variances(d);
        OdometryDelta {
            rot1_rad: d.rot1_rad + v_rot1.sqrt() * standard_normal(),
            trans_m: d.trans_m + v_trans.sqrt() * standard_normal(),
            rot2_rad: d.rot2_rad + v_rot2.sqrt() * standard_normal(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrapping_lands_in_the_half_open_interval() {
        for a in [-7.0, -PI, -1e-17, 0.0, 1.0, PI, 3.0 * PI, 100.0] {
            let w = wrap_angle(a);
            assert!((-PI..PI).contains(&w), "{a} → {w}");
            assert!(((a - w) / TAU - ((a - w) / TAU).round()).abs() < 1e-9);
        }
        assert_eq!(wrap_angle(PI), -PI);
    }

    #[test]
    fn between_undoes_compose() {
        let a = Pose2::new(3.0, -2.0, 2.5);
        let d = Pose2::new(1.5, 0.25, -0.7);
        let b = a.compose(&d);
        let back = a.between(&b);
        for (x, y) in back.to_array().iter().zip(d.to_array()) {
            assert!((x - y).abs() < 1e-12);
        }
    }

    #[test]
    fn the_decomposition_round_trips_forwards_and_backwards() {
        for rel in [
            Pose2::new(1.0, 0.2, 0.3),
            Pose2::new(-0.8, 0.1, -0.2),
            Pose2::new(0.0, 0.0, 1.0),
        ] {
            let d = OdometryDelta::from_relative(&rel);
            assert!(d.rot1_rad.abs() <= FRAC_PI_2 + 1e-12);
            let back = d.to_relative();
            for (x, y) in back.to_array().iter().zip(rel.to_array()) {
                assert!((x - y).abs() < 1e-12, "{rel:?} → {back:?}");
            }
        }
        // Reversing: negative translation, not a half-turn.
        assert!(OdometryDelta::from_relative(&Pose2::new(-1.0, 0.0, 0.0)).trans_m < 0.0);
        assert_eq!(
            OdometryDelta::between(&Pose2::new(f64::NAN, 0.0, 0.0), &Pose2::default()),
            Err(GeometryError::NonFiniteOdometry)
        );
    }

    /// Thrun's Table 5.6 written out by hand for one motion: δrot1 = 0.3, δtrans = 2,
    /// δrot2 = -0.1 with α = (0.1, 0.2, 0.3, 0.4).
    #[test]
    fn variances_are_thruns_formula_by_hand() {
        let n = MotionNoise {
            alpha1: 0.1,
            alpha2: 0.2,
            alpha3: 0.3,
            alpha4: 0.4,
        };
        let d = OdometryDelta {
            rot1_rad: 0.3,
            trans_m: 2.0,
            rot2_rad: -0.1,
        };
        let (r1, t, r2) = n.variances(&d);
        // 0.1·0.09 + 0.2·4 = 0.809; 0.3·4 + 0.4·(0.09 + 0.01) = 1.24; 0.1·0.01 + 0.8 = 0.801.
        assert!((r1 - 0.809).abs() < 1e-12);
        assert!((t - 1.24).abs() < 1e-12);
        assert!((r2 - 0.801).abs() < 1e-12);
        assert_eq!(
            MotionNoise { alpha3: -1.0, ..n }.validate(),
            Err(GeometryError::Noise {
                name: "alpha3",
                value: -1.0
            })
        );
    }

    #[test]
    fn sampling_adds_the_model_standard_deviation() {
        let n = MotionNoise {
            alpha1: 0.0,
            alpha2: 0.0,
            alpha3: 0.25,
            alpha4: 0.0,
        };
        let d = OdometryDelta {
            rot1_rad: 0.0,
            trans_m: 2.0,
            rot2_rad: 0.0,
        };
        // var δtrans = 0.25 · 4 = 1: one unit of the normal moves it by 1 m.
        let s = n.sample(&d, || 1.0);
        assert!((s.trans_m - 3.0).abs() < 1e-12);
        assert_eq!(s.rot1_rad, 0.0);
    }

    #[test]
    fn nees_is_the_mahalanobis_distance() {
        let cov = [[4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.25]];
        let q = nees(&Pose2::new(2.0, 1.0, 0.5), &Pose2::new(0.0, 0.0, 0.0), &cov).unwrap();
        // 2²/4 + 1²/1 + 0.5²/0.25 = 3.
        assert!((q - 3.0).abs() < 1e-12);
        // A correlated covariance against its explicit inverse.
        let cov = [[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0]];
        let q = nees(&Pose2::new(1.0, 0.0, 0.0), &Pose2::default(), &cov).unwrap();
        // Σ⁻¹ = [[2, -1], [-1, 2]] / 3 → eᵀΣ⁻¹e = 2/3.
        assert!((q - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(
            nees(&Pose2::default(), &Pose2::default(), &[[0.0; 3]; 3]),
            None
        );
    }

    /// The parts are the marginal NEES of their blocks: with no cross terms they sum to
    /// the whole; a correlated position block against its explicit inverse.
    #[test]
    fn nees_parts_are_the_blocks_marginals() {
        let cov = [[4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.25]];
        let (est, truth) = (Pose2::new(2.0, 1.0, 0.5), Pose2::default());
        let (p, h) = nees_position_heading(&est, &truth, &cov);
        assert!((p.unwrap() - 2.0).abs() < 1e-12 && (h.unwrap() - 1.0).abs() < 1e-12);
        assert!((p.unwrap() + h.unwrap() - nees(&est, &truth, &cov).unwrap()).abs() < 1e-12);
        let cov = [[2.0, 1.0, 0.3], [1.0, 2.0, 0.1], [0.3, 0.1, 1.0]];
        let (p, h) = nees_position_heading(&Pose2::new(1.0, 0.0, 0.5), &truth, &cov);
        assert!((p.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert!((h.unwrap() - 0.25).abs() < 1e-12);
        let (p, h) = nees_position_heading(&est, &truth, &[[0.0; 3]; 3]);
        assert_eq!((p, h), (None, None));
    }

    #[test]
    fn standing_still_is_zero() {
        let p = Pose2::new(3.0, 4.0, 1.0);
        let d = OdometryDelta::between(&p, &p).unwrap();
        assert_eq!(d, OdometryDelta::default());
    }

    #[test]
    fn pure_rotation_goes_to_rot2() {
        let d =
            OdometryDelta::between(&Pose2::new(1.0, 1.0, 0.2), &Pose2::new(1.0, 1.0, 1.2)).unwrap();
        assert_eq!(d.trans_m, 0.0);
        assert_eq!(d.rot1_rad, 0.0);
        assert!((d.rot2_rad - 1.0).abs() < 1e-12);
    }

    #[test]
    fn reversing_is_negative_translation() {
        // Heading +x, moving to −x: a reverse, not a U-turn.
        let d = OdometryDelta::between(&Pose2::new(0.0, 0.0, 0.0), &Pose2::new(-2.0, 0.0, 0.0))
            .unwrap();
        assert!((d.trans_m + 2.0).abs() < 1e-12);
        assert!(d.rot1_rad.abs() < 1e-12 && d.rot2_rad.abs() < 1e-12);
        // Reversing while turning.
        let a = Pose2::new(1.0, 2.0, 0.5);
        let rel = Pose2::new(-1.0, -0.2, 0.3);
        let d = OdometryDelta::from_relative(&rel);
        assert!(d.trans_m < 0.0 && d.rot1_rad.abs() < FRAC_PI_2);
        let b = a.compose(&d.to_relative());
        let b_true = a.compose(&rel);
        assert!((b.x_m - b_true.x_m).abs() < 1e-12 && (b.y_m - b_true.y_m).abs() < 1e-12);
        assert!(wrap_angle(b.yaw_rad - b_true.yaw_rad).abs() < 1e-12);
    }
}
