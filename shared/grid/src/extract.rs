//! Pose extraction: the xy marginal, entropy, the top-k modes, a Gaussian fit around the
//! dominant one, and a status a client can act on.

use crate::geometry::{GridGeometry, Pose2, wrap_angle};
use rayon::prelude::*;

/// How sure the filter is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseStatus {
    /// One dominant mode holds most of the mass.
    Ok,
    /// A second mode holds at least `ambiguous_ratio` of the dominant mode's mass.
    Ambiguous,
    /// The dominant mode holds less than `lost_mass` of the belief (or there is no belief).
    Lost,
}

impl PoseStatus {
    pub fn as_str(&self) -> &'static str {
        match self {
            PoseStatus::Ok => "ok",
            PoseStatus::Ambiguous => "ambiguous",
            PoseStatus::Lost => "lost",
        }
    }
}

/// Thresholds and windows of the extraction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtractParams {
    /// Radius of the disc around a mode in which its mass and the Gaussian fit are taken.
    pub fit_radius_m: f64,
    /// Modes closer than this to a stronger one are the same mode.
    pub mode_separation_m: f64,
    /// How many modes to report.
    pub top_k: usize,
    /// Dominant-mode mass below which the status is `lost`.
    pub lost_mass: f64,
    /// Second-to-first mode mass ratio at or above which the status is `ambiguous`.
    pub ambiguous_ratio: f64,
}

impl Default for ExtractParams {
    fn default() -> Self {
        Self {
            fit_radius_m: 3.0,
            mode_separation_m: 6.0,
            top_k: 4,
            lost_mass: 0.25,
            ambiguous_ratio: 0.3,
        }
    }
}

/// One mode of the belief.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    pub pose_in_map: Pose2,
    /// Probability mass within `fit_radius_m` of the mode.
    pub mass: f64,
    /// Mean resultant length of the heading at the mode, in [0, 1]: 1 when every bit of mass
    /// points the same way, near 0 when the heading is unknown (then the yaw means little).
    pub heading_concentration: f64,
}

/// What the filter believes, in map units.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    /// Mean of the Gaussian fitted around the dominant mode.
    pub pose_in_map: Pose2,
    /// Covariance over (x [m], y [m], yaw [rad]), row-major, in m², m·rad and rad².
    pub covariance: [[f64; 3]; 3],
    pub status: PoseStatus,
    /// Shannon entropy of the whole volume, in nats (ln(Θ·X·Y) when uniform).
    pub entropy_nats: f64,
    /// Strongest first; `modes[0]` is the dominant mode.
    pub modes: Vec<Mode>,
}

/// ln(x) for x > 0 to about 1e-7 relative, branch-free so the entropy pass vectorises.
/// Zero gives a finite value, so `0 · ln_fast(0) = 0`.
#[inline]
pub fn ln_fast(x: f32) -> f32 {
    const SQRT2: f32 = std::f32::consts::SQRT_2;
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
    let big = m > SQRT2;
    m = if big { m * 0.5 } else { m };
    e += big as i32;
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let series =
        t * (2.0 + t2 * (2.0 / 3.0 + t2 * (2.0 / 5.0 + t2 * (2.0 / 7.0 + t2 * (2.0 / 9.0)))));
    e as f32 * std::f32::consts::LN_2 + series
}

/// One pass over the volume: the xy marginal (sum over θ, unnormalised), the total mass
/// and Σ v·ln v, both in f64.
pub fn marginal_and_entropy_terms(
    geom: &GridGeometry,
    vol: &[f32],
    marg: &mut [f32],
) -> (f64, f64) {
    const CHUNK: usize = 2048;
    let p = geom.plane_len();
    assert_eq!(marg.len(), p);
    marg.par_chunks_mut(CHUNK)
        .enumerate()
        .map(|(k, m)| marginal_chunk(geom, vol, m, k * CHUNK))
        .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
}

/// Marginal and entropy terms of the xy cells `[j0, j0 + m.len())`.
fn marginal_chunk(geom: &GridGeometry, vol: &[f32], m: &mut [f32], j0: usize) -> (f64, f64) {
    let p = geom.plane_len();
    m.fill(0.0);
    let mut vlnv = 0.0f64;
    for c in 0..geom.ntheta {
        let src = &vol[c * p + j0..c * p + j0 + m.len()];
        // Eight independent lanes: a single f32 accumulator would serialise the
        // loop (float addition is not reassociated), lanes let it vectorise.
        let mut lanes = [0.0f32; 8];
        let mut dc = m.chunks_exact_mut(8);
        let mut sc = src.chunks_exact(8);
        for (d8, s8) in (&mut dc).zip(&mut sc) {
            for k in 0..8 {
                d8[k] += s8[k];
                lanes[k] += s8[k] * ln_fast(s8[k]);
            }
        }
        for (d, &v) in dc.into_remainder().iter_mut().zip(sc.remainder()) {
            *d += v;
            lanes[0] += v * ln_fast(v);
        }
        vlnv += lanes.iter().map(|&l| l as f64).sum::<f64>();
    }
    let mass: f64 = m.iter().map(|&v| v as f64).sum();
    (mass, vlnv)
}

/// The cells of a disc of `radius_cells` around `(cx, cy)`, clipped to the grid.
fn disc(
    geom: &GridGeometry,
    cx: usize,
    cy: usize,
    radius_cells: f64,
) -> impl Iterator<Item = (usize, usize)> {
    let r = radius_cells.max(0.0);
    let ri = r.floor() as isize;
    let (nx, ny) = (geom.nx as isize, geom.ny as isize);
    let (cx, cy) = (cx as isize, cy as isize);
    (-ri..=ri).flat_map(move |dy| {
        (-ri..=ri).filter_map(move |dx| {
            let (x, y) = (cx + dx, cy + dy);
            let inside = x >= 0 && y >= 0 && x < nx && y < ny;
            ((dx * dx + dy * dy) as f64 <= r * r && inside).then_some((x as usize, y as usize))
        })
    })
}

/// Gaussian fit over the disc around a mode: mean (circular in θ) and covariance.
/// Returns (pose, covariance, mass in the disc as a fraction of `total`, heading
/// concentration).
fn fit(
    geom: &GridGeometry,
    vol: &[f32],
    total: f64,
    cx: usize,
    cy: usize,
    radius_cells: f64,
) -> (Pose2, [[f64; 3]; 3], f64, f64) {
    let p = geom.plane_len();
    let cells: Vec<(usize, usize)> = disc(geom, cx, cy, radius_cells).collect();
    // First pass: mass, position and heading moments.
    let (mut w, mut sx, mut sy, mut sc, mut ss) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
    let trig: Vec<(f64, f64)> = (0..geom.ntheta)
        .map(|c| geom.theta_rad(c).sin_cos())
        .collect();
    for c in 0..geom.ntheta {
        let (s, co) = trig[c];
        for &(x, y) in &cells {
            let v = vol[c * p + y * geom.nx + x] as f64;
            w += v;
            sx += v * x as f64;
            sy += v * y as f64;
            sc += v * co;
            ss += v * s;
        }
    }
    if w <= 0.0 {
        let pose = Pose2::new(
            geom.cell_centre_x_m(cx as f64),
            geom.cell_centre_y_m(cy as f64),
            0.0,
        );
        return (pose, [[0.0; 3]; 3], 0.0, 0.0);
    }
    let (mx, my, mt) = (sx / w, sy / w, ss.atan2(sc));
    let mut cov = [[0.0f64; 3]; 3];
    {
        let cell = geom.cell_m;
        for c in 0..geom.ntheta {
            let dt = wrap_angle(geom.theta_rad(c) - mt);
            for &(x, y) in &cells {
                let v = vol[c * p + y * geom.nx + x] as f64;
                if v == 0.0 {
                    continue;
                }
                let d = [(x as f64 - mx) * cell, (y as f64 - my) * cell, dt];
                for i in 0..3 {
                    for j in 0..3 {
                        cov[i][j] += v * d[i] * d[j];
                    }
                }
            }
        }
        // A cell is an interval, not a point: add the variance of a uniform over one cell
        // (and one channel), so a belief in a single cell still reports its resolution.
        let quant = [
            cell * cell / 12.0,
            cell * cell / 12.0,
            geom.theta_step_rad().powi(2) / 12.0,
        ];
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] /= w;
            }
            cov[i][i] += quant[i];
        }
    }
    let pose = Pose2::new(
        geom.cell_centre_x_m(mx),
        geom.cell_centre_y_m(my),
        wrap_angle(mt),
    );
    (pose, cov, w / total, sc.hypot(ss) / w)
}

/// Extracts the estimate from a (not necessarily normalised) volume and its xy marginal,
/// as computed by [`marginal_and_entropy_terms`].
pub fn extract_from(
    geom: &GridGeometry,
    params: &ExtractParams,
    vol: &[f32],
    marg: &[f32],
    total: f64,
    sum_vlnv: f64,
) -> PoseEstimate {
    if !(total.is_finite() && total > 0.0) {
        return PoseEstimate {
            pose_in_map: Pose2::default(),
            covariance: [[0.0; 3]; 3],
            status: PoseStatus::Lost,
            entropy_nats: f64::NAN,
            modes: Vec::new(),
        };
    }
    // With p = v / S: Σ p ln p = (Σ v ln v)/S − ln S.
    let entropy_nats = (total.ln() - sum_vlnv / total).max(0.0);
    let fit_r = params.fit_radius_m / geom.cell_m;
    let sep_r = params.mode_separation_m.max(params.fit_radius_m) / geom.cell_m;
    let mut work = marg.to_vec();
    let mut found: Vec<(Mode, [[f64; 3]; 3])> = Vec::with_capacity(params.top_k);
    for _ in 0..params.top_k.max(1) {
        let (best, &peak) = match work.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) {
            Some(b) => b,
            None => break,
        };
        if peak <= 0.0 {
            break;
        }
        let (cx, cy) = (best % geom.nx, best / geom.nx);
        let (pose, cov, mass, heading_concentration) = fit(geom, vol, total, cx, cy, fit_r);
        found.push((
            Mode {
                pose_in_map: pose,
                mass,
                heading_concentration,
            },
            cov,
        ));
        for (x, y) in disc(geom, cx, cy, sep_r) {
            work[y * geom.nx + x] = 0.0;
        }
    }
    // The dominant mode is the one with the most mass, not the highest peak.
    found.sort_by(|a, b| b.0.mass.total_cmp(&a.0.mass));
    let (pose_in_map, covariance) = found
        .first()
        .map_or((Pose2::default(), [[0.0; 3]; 3]), |(m, c)| {
            (m.pose_in_map, *c)
        });
    let modes: Vec<Mode> = found.into_iter().map(|(m, _)| m).collect();
    let m1 = modes.first().map_or(0.0, |m| m.mass);
    let m2 = modes.get(1).map_or(0.0, |m| m.mass);
    let status = if m1 < params.lost_mass {
        PoseStatus::Lost
    } else if m2 >= params.ambiguous_ratio * m1 {
        PoseStatus::Ambiguous
    } else {
        PoseStatus::Ok
    };
    PoseEstimate {
        pose_in_map,
        covariance,
        status,
        entropy_nats,
        modes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_fast_matches_ln() {
        let mut x = 1e-30f32;
        while x < 1e30 {
            let rel = (ln_fast(x) - x.ln()).abs() / x.ln().abs().max(1.0);
            assert!(rel < 2e-6, "x={x}: {} vs {}", ln_fast(x), x.ln());
            x *= 1.37;
        }
        assert_eq!(0.0 * ln_fast(0.0), 0.0);
    }
}
