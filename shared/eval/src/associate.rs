//! Pairing estimate poses with ground-truth poses by stamp.
//!
//! Follows evo's `associate_trajectories` (nearest stamp, `--t_max_diff`): the poses of
//! the shorter trajectory (the estimate on a tie) are each matched to the nearest stamp
//! of the longer one, if it lies within `max_diff_s`; on an exact tie between the two
//! neighbours the earlier one wins. One difference: evo can pair one pose of the longer
//! trajectory with two of the shorter (when the shorter is locally denser); here each
//! pose is used at most once and the closer pair wins, the earlier on a tie.

use crate::TumPose;

/// One matched pair: indices into the estimate and the ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StampPair {
    /// Index into the estimate.
    pub est: usize,
    /// Index into the ground truth.
    pub gt: usize,
}

/// Matches estimate to ground-truth poses whose stamps differ by at most `max_diff_s`.
///
/// Pairs come in the order of the shorter trajectory, which is time order for the
/// usual sorted files. An empty result means nothing matched.
pub fn associate(est: &[TumPose], gt: &[TumPose], max_diff_s: f64) -> Vec<StampPair> {
    let est_stamps: Vec<f64> = est.iter().map(|p| p.stamp_s).collect();
    let gt_stamps: Vec<f64> = gt.iter().map(|p| p.stamp_s).collect();
    // evo starts from the trajectory with fewer poses, so none of its poses are lost.
    let est_is_short = est.len() <= gt.len();
    let (short, long) = if est_is_short {
        (&est_stamps, &gt_stamps)
    } else {
        (&gt_stamps, &est_stamps)
    };
    let raw = match_nearest(short, long, max_diff_s);

    // Each pose of the longer trajectory at most once: keep the closest claim.
    let mut best: Vec<Option<(usize, f64)>> = vec![None; long.len()];
    for &(i_short, i_long) in &raw {
        let diff = (short[i_short] - long[i_long]).abs();
        match best[i_long] {
            Some((_, d)) if d <= diff => {}
            _ => best[i_long] = Some((i_short, diff)),
        }
    }
    raw.into_iter()
        .filter(|&(i_short, i_long)| best[i_long].is_some_and(|(s, _)| s == i_short))
        .map(|(i_short, i_long)| {
            if est_is_short {
                StampPair {
                    est: i_short,
                    gt: i_long,
                }
            } else {
                StampPair {
                    est: i_long,
                    gt: i_short,
                }
            }
        })
        .collect()
}

/// evo's `matching_time_indices`: for each stamp of `short` (in order) the index of the
/// nearest stamp of `long` within `max_diff`; binary search when `long` is sorted,
/// otherwise a linear search.
fn match_nearest(short: &[f64], long: &[f64], max_diff: f64) -> Vec<(usize, usize)> {
    let mut out = Vec::with_capacity(short.len().min(long.len()));
    let (Some(&first), Some(&last)) = (long.first(), long.last()) else {
        return out;
    };
    if !long.windows(2).all(|w| w[1] >= w[0]) {
        for (i, &s) in short.iter().enumerate() {
            // The first index of the smallest difference, as numpy's argmin.
            let mut best = (0usize, f64::INFINITY);
            for (j, &l) in long.iter().enumerate() {
                let d = (l - s).abs();
                if d < best.1 {
                    best = (j, d);
                }
            }
            if best.1 <= max_diff {
                out.push((i, best.0));
            }
        }
        return out;
    }
    for (i, &s) in short.iter().enumerate() {
        if s < first - max_diff || s > last + max_diff {
            continue;
        }
        // numpy's searchsorted(side="right"), clamped to the last index.
        let upper = long.partition_point(|&l| l <= s).min(long.len() - 1);
        let diff_ub = long[upper] - s;
        let diff_lb = if upper > 0 {
            s - long[upper - 1]
        } else {
            f64::INFINITY
        };
        if diff_ub <= max_diff && diff_ub < diff_lb {
            out.push((i, upper));
        } else if diff_lb <= max_diff && diff_lb <= diff_ub {
            out.push((i, upper - 1));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poses(stamps: &[f64]) -> Vec<TumPose> {
        stamps
            .iter()
            .map(|&s| TumPose {
                stamp_s: s,
                t: [0.0; 3],
                q: [0.0, 0.0, 0.0, 1.0],
            })
            .collect()
    }

    fn pairs(est: &[f64], gt: &[f64], max_diff: f64) -> Vec<(usize, usize)> {
        associate(&poses(est), &poses(gt), max_diff)
            .into_iter()
            .map(|p| (p.est, p.gt))
            .collect()
    }

    #[test]
    fn nearest_within_max_diff() {
        let gt = [0.0, 0.1, 0.2, 0.3, 0.4];
        // 0.149 is nearer 0.1 (0.049 > max diff, dropped); 0.305 → 0.3; 0.5 out of range.
        assert_eq!(
            pairs(&[0.004, 0.149, 0.305, 0.5], &gt, 0.01),
            [(0, 0), (2, 3)]
        );
        assert_eq!(
            pairs(&[0.05], &gt, 0.05),
            [(0, 0)],
            "a tie goes to the earlier"
        );
    }

    #[test]
    fn longer_estimate_is_matched_from_the_ground_truth_side() {
        let est = [0.0, 0.01, 0.02, 0.099, 0.105, 0.2];
        let gt = [0.0, 0.1, 0.2];
        assert_eq!(pairs(&est, &gt, 0.01), [(0, 0), (3, 1), (5, 2)]);
    }

    #[test]
    fn each_pose_used_once() {
        // Both estimates are nearest to gt 0.1; only the closer one keeps it.
        let est = [0.098, 0.1005];
        let gt = [0.0, 0.1, 0.2];
        assert_eq!(pairs(&est, &gt, 0.01), [(1, 1)]);
    }

    #[test]
    fn unsorted_ground_truth_falls_back_to_linear_search() {
        let gt = [0.2, 0.0, 0.1];
        assert_eq!(pairs(&[0.001, 0.199], &gt, 0.01), [(0, 1), (1, 0)]);
    }

    #[test]
    fn nothing_matches() {
        assert!(pairs(&[5.0], &[0.0, 1.0], 0.01).is_empty());
        assert!(pairs(&[], &[0.0, 1.0], 0.01).is_empty());
        assert!(pairs(&[0.0], &[], 0.01).is_empty());
    }
}
