//! Absolute and relative pose errors of an estimate against the ground truth: the
//! association, alignment and statistics put together.

use crate::align::{Alignment, Sim3, fit_alignment};
use crate::associate::{StampPair, associate};
use crate::stats::ErrorStats;
use crate::{EvalError, TumPose};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

/// How to compare two trajectories. The defaults are evo's.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalOptions {
    /// Largest stamp difference for two poses to be compared (evo `--t_max_diff`).
    pub max_diff_s: f64,
    /// The transform the estimate may be moved by first (evo `-a` is [`Alignment::Se3`]).
    pub alignment: Alignment,
    /// Also fit a scale (evo `-s`): for monocular estimates, whose scale is unknown.
    pub correct_scale: bool,
    /// RPE pose pairs are this many matched poses apart (evo `--delta`, unit frames).
    pub rpe_delta: usize,
    /// RPE over every pair `(i, i + delta)` instead of consecutive ones
    /// `(0, delta), (delta, 2·delta), …` (evo `--all_pairs`).
    pub rpe_all_pairs: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            max_diff_s: 0.01,
            alignment: Alignment::None,
            correct_scale: false,
            rpe_delta: 1,
            rpe_all_pairs: false,
        }
    }
}

impl EvalOptions {
    fn validate(&self) -> Result<(), EvalError> {
        if !(self.max_diff_s.is_finite() && self.max_diff_s >= 0.0) {
            return Err(EvalError::InvalidOption {
                name: "max_diff_s",
                value: self.max_diff_s.to_string(),
                reason: "must be a finite number of seconds ≥ 0",
            });
        }
        if self.rpe_delta == 0 {
            return Err(EvalError::InvalidOption {
                name: "rpe_delta",
                value: "0".into(),
                reason: "must be at least 1 frame",
            });
        }
        Ok(())
    }
}

/// The error of one matched pose.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseError {
    /// The estimate's stamp.
    pub stamp_s: f64,
    /// Index into the estimate as given.
    pub est_index: usize,
    /// Index into the ground truth as given.
    pub gt_index: usize,
    /// Distance between the aligned estimate's position and the ground truth's.
    pub translation_m: f64,
    /// |wrap(yaw_est − yaw_gt)|, in [0, 180].
    pub heading_deg: f64,
}

/// The relative error of one pose pair.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RelativeError {
    /// The estimate's stamp at the pair's second pose.
    pub stamp_s: f64,
    /// The pair's first pose, as an index into the matched sequence.
    pub from: usize,
    /// The pair's second pose: `from` plus the RPE delta.
    pub to: usize,
    /// Translation part of `(Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)` (Sturm et al.; evo_rpe `-r trans_part`).
    pub translation_m: f64,
}

/// Everything one comparison produced.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// The options the comparison ran with.
    pub options: EvalOptions,
    /// Poses in the ground truth, matched or not.
    pub gt_poses: usize,
    /// Poses in the estimate, matched or not.
    pub est_poses: usize,
    /// The transform that was applied to the estimate.
    pub transform: Sim3,
    /// The matched ground truth and the matched, aligned estimate, pose for pose (for
    /// plots). Planar when the alignment is [`Alignment::Se2`].
    pub gt_matched: Vec<TumPose>,
    /// The matched estimate after `transform`, pose for pose with `gt_matched`.
    pub est_aligned: Vec<TumPose>,
    /// Per matched pose, in the order of `gt_matched`.
    pub per_pose: Vec<PoseError>,
    /// Per RPE pair.
    pub per_pair: Vec<RelativeError>,
    /// APE on the translation part, metres (evo_ape's default `-r trans_part`).
    pub ape: ErrorStats,
    /// Heading error, degrees.
    pub heading: ErrorStats,
    /// RPE on the translation part, metres; `None` when fewer than `rpe_delta + 1` poses
    /// matched.
    pub rpe: Option<ErrorStats>,
}

impl Evaluation {
    /// Number of matched pose pairs.
    pub fn matched(&self) -> usize {
        self.per_pose.len()
    }

    /// (seconds since the first matched pose, translation error in metres), for plots.
    pub fn translation_error_series(&self) -> Vec<(f64, f64)> {
        let t0 = self.per_pose.first().map_or(0.0, |e| e.stamp_s);
        self.per_pose
            .iter()
            .map(|e| (e.stamp_s - t0, e.translation_m))
            .collect()
    }

    /// (seconds since the first matched pose, heading error in degrees), for plots.
    pub fn heading_error_series(&self) -> Vec<(f64, f64)> {
        let t0 = self.per_pose.first().map_or(0.0, |e| e.stamp_s);
        self.per_pose
            .iter()
            .map(|e| (e.stamp_s - t0, e.heading_deg))
            .collect()
    }
}

/// Compares `est` with `gt`: associate by stamp, align, then the APE, heading and RPE
/// statistics and their per-pose series.
pub fn evaluate(
    gt: &[TumPose],
    est: &[TumPose],
    options: &EvalOptions,
) -> Result<Evaluation, EvalError> {
    options.validate()?;
    let pairs: Vec<StampPair> = associate(est, gt, options.max_diff_s);
    if pairs.is_empty() {
        return Err(EvalError::NoMatches {
            est_poses: est.len(),
            gt_poses: gt.len(),
            max_diff_s: options.max_diff_s,
        });
    }
    let planar = options.alignment == Alignment::Se2;
    let pick = |p: &TumPose| {
        if planar { p.projected_to_plane() } else { *p }
    };
    let gt_matched: Vec<TumPose> = pairs.iter().map(|p| pick(&gt[p.gt])).collect();
    let est_matched: Vec<TumPose> = pairs.iter().map(|p| pick(&est[p.est])).collect();
    let transform = fit_alignment(
        &est_matched,
        &gt_matched,
        options.alignment,
        options.correct_scale,
    )?;
    let est_aligned: Vec<TumPose> = est_matched
        .iter()
        .map(|p| transform.apply_pose(p))
        .collect();

    let translation = translation_errors(&gt_matched, &est_aligned);
    let heading = heading_errors_deg(&gt_matched, &est_aligned);
    let per_pose: Vec<PoseError> = pairs
        .iter()
        .zip(translation.iter().zip(&heading))
        .map(|(p, (&translation_m, &heading_deg))| PoseError {
            stamp_s: est[p.est].stamp_s,
            est_index: p.est,
            gt_index: p.gt,
            translation_m,
            heading_deg,
        })
        .collect();
    let per_pair = rpe_translation_errors(
        &gt_matched,
        &est_aligned,
        options.rpe_delta,
        options.rpe_all_pairs,
    );
    let rpe_values: Vec<f64> = per_pair.iter().map(|e| e.translation_m).collect();
    // Both series are non-empty: there is at least one pair.
    let stats = |v: &[f64]| ErrorStats::from_errors(v).expect("non-empty error series");
    Ok(Evaluation {
        options: *options,
        gt_poses: gt.len(),
        est_poses: est.len(),
        transform,
        ape: stats(&translation),
        heading: stats(&heading),
        rpe: ErrorStats::from_errors(&rpe_values),
        gt_matched,
        est_aligned,
        per_pose,
        per_pair,
    })
}

/// Position error per pose of two equally long, already matched and aligned sequences.
pub fn translation_errors(gt: &[TumPose], est: &[TumPose]) -> Vec<f64> {
    gt.iter()
        .zip(est)
        .map(|(g, e)| {
            let d = [e.t[0] - g.t[0], e.t[1] - g.t[1], e.t[2] - g.t[2]];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
        })
        .collect()
}

/// Heading error per pose, |wrap(yaw_est − yaw_gt)| in degrees.
pub fn heading_errors_deg(gt: &[TumPose], est: &[TumPose]) -> Vec<f64> {
    gt.iter()
        .zip(est)
        .map(|(g, e)| {
            dmloc_geometry::wrap_angle(e.yaw_rad() - g.yaw_rad())
                .abs()
                .to_degrees()
        })
        .collect()
}

/// Relative translation errors between poses `delta` apart of two matched sequences,
/// as evo_rpe computes them (`--delta_unit f`).
pub fn rpe_translation_errors(
    gt: &[TumPose],
    est: &[TumPose],
    delta: usize,
    all_pairs: bool,
) -> Vec<RelativeError> {
    let n = gt.len().min(est.len());
    if delta == 0 {
        return Vec::new();
    }
    let starts: Vec<usize> = if all_pairs {
        (0..n.saturating_sub(delta)).collect()
    } else {
        (0..n).step_by(delta).filter(|i| i + delta < n).collect()
    };
    starts
        .into_iter()
        .map(|i| {
            let j = i + delta;
            let q_rel = iso(&gt[i]).inv_mul(&iso(&gt[j]));
            let p_rel = iso(&est[i]).inv_mul(&iso(&est[j]));
            let e = q_rel.inv_mul(&p_rel);
            RelativeError {
                stamp_s: est[j].stamp_s,
                from: i,
                to: j,
                translation_m: e.translation.vector.norm(),
            }
        })
        .collect()
}

fn iso(p: &TumPose) -> Isometry3<f64> {
    let [x, y, z, w] = p.q;
    Isometry3::from_parts(
        Translation3::new(p.t[0], p.t[1], p.t[2]),
        UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z)),
    )
}
