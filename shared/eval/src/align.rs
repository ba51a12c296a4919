//! Least-squares alignment of an estimate to the ground truth (Umeyama 1991, as used by
//! Sturm et al. for the ATE and by evo's `-a` / `-s`).
//!
//! An estimate lives in its own frame (odometry starts wherever it starts), so before its
//! positions are compared with the ground truth it is moved by the rigid (or similarity)
//! transform that fits it best.

use crate::{EvalError, TumPose};
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::str::FromStr;

/// Which transform the estimate may be moved by before it is compared.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// Compared as given (both already in the `map` frame).
    #[default]
    None,
    /// Planar: both trajectories are dropped onto the xy plane (z = 0, orientation
    /// reduced to yaw) and the estimate is rotated about z and shifted in x and y.
    Se2,
    /// Rotation and translation in 3D (evo `-a`).
    Se3,
}

impl Alignment {
    /// The lowercase name, as `from_str` parses it and serde writes it.
    pub fn as_str(self) -> &'static str {
        match self {
            Alignment::None => "none",
            Alignment::Se2 => "se2",
            Alignment::Se3 => "se3",
        }
    }
}

impl std::fmt::Display for Alignment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Alignment {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "none" => Ok(Alignment::None),
            "se2" => Ok(Alignment::Se2),
            "se3" => Ok(Alignment::Se3),
            _ => Err(format!(
                "unknown alignment {s:?} (expected none, se2 or se3)"
            )),
        }
    }
}

/// A similarity transform `p ↦ scale · rotation · p + translation` (evo applies the
/// scale first, then the rigid part; the same thing).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3 {
    /// The rotation, an orthonormal matrix with determinant +1.
    pub rotation: Matrix3<f64>,
    /// The translation, metres, added after the scaled rotation.
    pub translation: Vector3<f64>,
    /// The scale factor; 1 unless a scale was fitted.
    pub scale: f64,
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Sim3 {
    /// The transform that moves nothing.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
            scale: 1.0,
        }
    }

    /// Moves a point.
    pub fn apply_point(&self, p: [f64; 3]) -> [f64; 3] {
        let v = self.rotation * Vector3::from(p) * self.scale + self.translation;
        [v.x, v.y, v.z]
    }

    /// Moves a pose: its position as [`Sim3::apply_point`], its orientation by the
    /// rotation (the scale has no effect on orientation).
    pub fn apply_pose(&self, pose: &TumPose) -> TumPose {
        let r =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.rotation));
        let [x, y, z, w] = pose.q;
        let q = r * UnitQuaternion::new_normalize(nalgebra::Quaternion::new(w, x, y, z));
        TumPose {
            stamp_s: pose.stamp_s,
            t: self.apply_point(pose.t),
            q: [q.i, q.j, q.k, q.w],
        }
    }

    /// The rotation's angle in degrees (about its own axis).
    pub fn rotation_angle_deg(&self) -> f64 {
        Rotation3::from_matrix_unchecked(self.rotation)
            .angle()
            .to_degrees()
    }

    /// Only the scale of this transform.
    fn scale_only(&self) -> Self {
        Self {
            scale: self.scale,
            ..Self::identity()
        }
    }
}

/// The transform that moves the estimate's positions onto the matched ground-truth
/// positions (`est[i]` ↔ `gt[i]`) in the least-squares sense.
///
/// `Alignment::None` with `with_scale` fits only a scale about the origin (evo `-s`
/// without `-a`); without it, the identity. `Se2` fits on x and y only and returns a
/// rotation about z. Fails when the positions do not determine the transform (fewer
/// than two, or for `Se3` all on one line).
pub fn fit_alignment(
    est: &[TumPose],
    gt: &[TumPose],
    alignment: Alignment,
    with_scale: bool,
) -> Result<Sim3, EvalError> {
    if est.len() != gt.len() {
        return Err(EvalError::DegenerateAlignment(format!(
            "{} estimate positions but {} ground-truth positions",
            est.len(),
            gt.len()
        )));
    }
    match alignment {
        Alignment::None if !with_scale => Ok(Sim3::identity()),
        Alignment::None => Ok(umeyama(&positions(est), &positions(gt), true)?.scale_only()),
        Alignment::Se3 => umeyama(&positions(est), &positions(gt), with_scale),
        Alignment::Se2 => umeyama_2d(&planar(est), &planar(gt), with_scale),
    }
}

fn positions(poses: &[TumPose]) -> Vec<[f64; 3]> {
    poses.iter().map(|p| p.t).collect()
}

fn planar(poses: &[TumPose]) -> Vec<[f64; 2]> {
    poses.iter().map(|p| [p.t[0], p.t[1]]).collect()
}

/// Umeyama in 3D: the rotation, translation (and with `with_scale` the scale) that
/// move the points `from` onto the points `to`.
pub fn umeyama(from: &[[f64; 3]], to: &[[f64; 3]], with_scale: bool) -> Result<Sim3, EvalError> {
    let (r, t, c) = umeyama_nd(
        &columns(from.iter().map(|p| &p[..])),
        &columns(to.iter().map(|p| &p[..])),
        with_scale,
    )?;
    Ok(Sim3 {
        rotation: Matrix3::from_fn(|i, j| r[(i, j)]),
        translation: Vector3::new(t[0], t[1], t[2]),
        scale: c,
    })
}

/// Umeyama in the plane: a rotation about z, an xy translation (and a scale).
pub fn umeyama_2d(from: &[[f64; 2]], to: &[[f64; 2]], with_scale: bool) -> Result<Sim3, EvalError> {
    let (r, t, c) = umeyama_nd(
        &columns(from.iter().map(|p| &p[..])),
        &columns(to.iter().map(|p| &p[..])),
        with_scale,
    )?;
    let mut rotation = Matrix3::identity();
    rotation.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
    Ok(Sim3 {
        rotation,
        translation: Vector3::new(t[0], t[1], 0.0),
        scale: c,
    })
}

/// Points as the columns of an m × n matrix.
fn columns<'a>(points: impl ExactSizeIterator<Item = &'a [f64]>) -> DMatrix<f64> {
    let n = points.len();
    let mut m = 0;
    let mut data = Vec::new();
    for p in points {
        m = p.len();
        data.extend_from_slice(p);
    }
    DMatrix::from_column_slice(m, n, &data)
}

/// Umeyama (PAMI 1991) eqs. 34–43 on m × n point matrices, following evo's
/// `umeyama_alignment`, including its rank test.
fn umeyama_nd(
    x: &DMatrix<f64>,
    y: &DMatrix<f64>,
    with_scale: bool,
) -> Result<(DMatrix<f64>, DVector<f64>, f64), EvalError> {
    let (m, n) = x.shape();
    if n < 2 {
        return Err(EvalError::DegenerateAlignment(format!(
            "{n} matched position(s); at least 2 are needed"
        )));
    }
    let mean_x = x.column_mean();
    let mean_y = y.column_mean();
    let xc = x - &mean_x * DMatrix::from_element(1, n, 1.0);
    let yc = y - &mean_y * DMatrix::from_element(1, n, 1.0);
    let sigma_x = xc.norm_squared() / n as f64;
    let cov = &yc * xc.transpose() / n as f64;

    // nalgebra sorts the singular values in decreasing order, as numpy does.
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(EvalError::DegenerateAlignment(
            "the SVD of the covariance did not converge".into(),
        ));
    };
    let d = svd.singular_values;
    let rank = d.iter().filter(|&&s| s > f64::EPSILON).count();
    if rank + 1 < m {
        return Err(EvalError::DegenerateAlignment(format!(
            "the matched positions span {rank} dimension(s) (all on a line or a point); \
             a {m}D rotation needs at least {}",
            m - 1
        )));
    }
    let mut s = DMatrix::<f64>::identity(m, m);
    if u.determinant() * v_t.determinant() < 0.0 {
        // A reflection fits better; the best proper rotation flips the weakest axis.
        s[(m - 1, m - 1)] = -1.0;
    }
    let r = &u * &s * &v_t;
    let c = if with_scale {
        (0..m).map(|i| d[i] * s[(i, i)]).sum::<f64>() / sigma_x
    } else {
        1.0
    };
    let t = mean_y - &r * mean_x * c;
    Ok((r, t, c))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_names() {
        for a in [Alignment::None, Alignment::Se2, Alignment::Se3] {
            assert_eq!(a.as_str().parse::<Alignment>(), Ok(a));
        }
        assert!("sim3".parse::<Alignment>().is_err());
    }

    #[test]
    fn points_on_a_line_cannot_fix_a_3d_rotation() {
        let line: Vec<[f64; 3]> = (0..10).map(|i| [i as f64, 0.0, 0.0]).collect();
        assert!(matches!(
            umeyama(&line, &line, false),
            Err(EvalError::DegenerateAlignment(_))
        ));
        // In the plane a line is enough.
        let line2: Vec<[f64; 2]> = line.iter().map(|p| [p[0], p[1]]).collect();
        let t = umeyama_2d(&line2, &line2, false).unwrap();
        assert!((t.rotation - Matrix3::identity()).norm() < 1e-12);
        assert!(umeyama(&line[..1], &line[..1], false).is_err());
    }
}
