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
    /// The lowercase name (`"ok"`, `"ambiguous"`, `"lost"`), as logs and messages spell it.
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
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields, default)
)]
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
    /// Dominant-mode mass needed for `ok`: the belief's own probability that the pose is
    /// within `fit_radius_m`. Between `lost_mass` and this the status is `ambiguous`.
    pub ok_mass: f64,
    /// The fitted covariance is multiplied by this: successive camera frames see nearly
    /// the same view, so the filter multiplies in evidence that is not independent and
    /// its belief is narrower than its errors; calibrated on held-out data.
    pub covariance_scale: f64,
    /// The heading's variance is multiplied by this instead (its covariances with x and y
    /// by the geometric mean of the two scales, so the matrix stays a covariance); `None`:
    /// `covariance_scale`. The belief's heading spread is the motion model's turning noise
    /// over whole channels, wider against its heading errors than its position spread is
    /// against its position errors, so one scale cannot calibrate both.
    pub heading_covariance_scale: Option<f64>,
    /// On several floors, `ok` also needs the dominant mode's floor to hold at least this
    /// probability: a pose on the wrong storey is not a right pose, however sure its
    /// position. No effect on one floor.
    pub ok_floor_probability: f64,
    /// `ok` also needs the planes' recent support of the belief at least this (0: off):
    /// a floored plane never speaks against a belief, so a belief left in the wrong place
    /// (a kidnapping, a false peak followed) stays sure of itself while the planes' peaks
    /// lie elsewhere. Support is the belief's share of the plane's peak above the sensor
    /// floor, `Σ b · (l − floor) / (max l − floor)`, averaged over planes.
    pub ok_support: f64,
    /// Weight of each new plane in that running average (in `(0, 1]`).
    pub support_alpha: f64,
    /// The floor at which the planes' evidence for the belief is scored, in `[0, 1]`
    /// (0: not scored): per plane, how much better than a uniform belief the predicted
    /// belief explained the plane floored this low, `ln Σ b · l − ln mean l` (nats). The
    /// update's high floor hides a plane that shows the vehicle elsewhere; scored this
    /// low, such a plane counts against the belief by several nats. With
    /// `sensor.floor_evidence` the floor head's weights are floored at this value too.
    pub evidence_floor: f64,
    /// Weight of each new plane in the evidence's running average (in `(0, 1]`).
    pub evidence_alpha: f64,
    /// `ok` also needs that running evidence at least this (nats; `None`: not asked, the
    /// evidence only reported): a belief the planes have lately spoken against is not
    /// reported sure of itself, however concentrated.
    pub ok_evidence_nats: Option<f64>,
}

impl Default for ExtractParams {
    fn default() -> Self {
        Self {
            fit_radius_m: 3.0,
            mode_separation_m: 6.0,
            top_k: 4,
            lost_mass: 0.25,
            ambiguous_ratio: 0.3,
            // Tuned on the validation drive (README; config/default.toml).
            ok_mass: 0.8,
            covariance_scale: 1.7,
            heading_covariance_scale: None,
            // Tuned on the rig's held-out drive (README; config/default.toml).
            ok_floor_probability: 0.9,
            ok_support: 0.0,
            support_alpha: 0.05,
            evidence_floor: 0.0,
            evidence_alpha: 0.2,
            ok_evidence_nats: None,
        }
    }
}

/// One mode of the belief.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    /// Mean of the Gaussian fitted in the disc around the mode, in the `map` frame.
    pub pose_in_map: Pose2,
    /// Probability mass within `fit_radius_m` of the mode.
    pub mass: f64,
    /// Mean resultant length of the heading at the mode, in [0, 1]: 1 when every bit of mass
    /// points the same way, near 0 when the heading is unknown (then the yaw means little).
    pub heading_concentration: f64,
    /// The floor the mode is on (0 = the lowest; always 0 on a single level).
    pub floor: usize,
}

/// What the filter believes, in map units.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    /// Mean of the Gaussian fitted around the dominant mode.
    pub pose_in_map: Pose2,
    /// Covariance over (x, y, yaw), row-major, in m², m·rad and rad².
    pub covariance: [[f64; 3]; 3],
    /// How far to trust `pose_in_map`, from the mode masses and `ExtractParams` thresholds.
    pub status: PoseStatus,
    /// Shannon entropy of the whole volume, in nats (ln(Θ·X·Y) when uniform).
    pub entropy_nats: f64,
    /// Strongest first; `modes[0]` is the dominant mode.
    pub modes: Vec<Mode>,
    /// The floor of the dominant mode.
    pub floor: usize,
    /// Each floor's probability (one entry, 1, on a single level).
    pub floor_probabilities: Vec<f64>,
}

impl PoseEstimate {
    /// The probability of the pose's own floor (`floor_probabilities[floor]`; every
    /// estimate has that entry, 0 if one did not).
    pub fn floor_probability(&self) -> f64 {
        self.floor_probabilities
            .get(self.floor)
            .copied()
            .unwrap_or(0.0)
    }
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

/// The cells whose offset `(dx, dy)` from a centre cell satisfies `dx² + dy² ≤ r²`, in whole
/// cells, so every backend selects exactly the same cells (no float comparison at the rim).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Disc {
    /// ⌊r⌋: the largest |dx| or |dy| in the disc.
    pub reach: usize,
    /// ⌊r²⌋: `dx² + dy² ≤ r²` holds exactly when `dx² + dy² ≤ ⌊r²⌋`.
    pub radius_sq: u64,
}

impl Disc {
    /// The disc of radius `radius_cells` (negative counts as 0).
    pub fn new(radius_cells: f64) -> Self {
        let r = radius_cells.max(0.0);
        Self {
            reach: r.floor() as usize,
            radius_sq: (r * r).floor() as u64,
        }
    }

    /// Whether the offset `(dx, dy)`, in cells, lies in the disc.
    pub fn contains(&self, dx: isize, dy: isize) -> bool {
        (dx * dx + dy * dy) as u64 <= self.radius_sq
    }

    /// The disc's cells around `(cx, cy)`, clipped to the grid, row by row.
    pub fn cells(
        self,
        geom: &GridGeometry,
        cx: usize,
        cy: usize,
    ) -> impl Iterator<Item = (usize, usize)> {
        let ri = self.reach as isize;
        let (nx, ny) = (geom.nx as isize, geom.ny as isize);
        let (cx, cy) = (cx as isize, cy as isize);
        (-ri..=ri).flat_map(move |dy| {
            (-ri..=ri).filter_map(move |dx| {
                let (x, y) = (cx + dx, cy + dy);
                let inside = x >= 0 && y >= 0 && x < nx && y < ny;
                (inside && self.contains(dx, dy)).then_some((x as usize, y as usize))
            })
        })
    }
}

/// The disc in which a mode's mass and Gaussian fit are taken.
pub fn fit_disc(geom: &GridGeometry, params: &ExtractParams) -> Disc {
    Disc::new(params.fit_radius_m / geom.cell_m)
}

/// Sums over one θ channel of the fit disc around a mode, with `(dx, dy)` the offset in
/// cells from the mode's centre cell. Offsets, not absolute cells, keep the second moments
/// small, so a backend may sum them in f32 without cancellation when they are centred.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DiscMoments {
    /// Σ v: the channel's (unnormalised) mass in the disc.
    pub mass: f64,
    /// Σ v·dx, in cells.
    pub sum_dx: f64,
    /// Σ v·dy, in cells.
    pub sum_dy: f64,
    /// Σ v·dx², in cells².
    pub sum_dxx: f64,
    /// Σ v·dx·dy, in cells².
    pub sum_dxy: f64,
    /// Σ v·dy², in cells².
    pub sum_dyy: f64,
}

/// The mode centres (cells of the xy marginal), in the order found: the highest peak, then
/// the highest outside `mode_separation_m` of every earlier one, up to `top_k`. Runs on the
/// marginal alone, so a backend that keeps the volume elsewhere only needs the marginal here.
pub fn mode_centres(
    geom: &GridGeometry,
    params: &ExtractParams,
    marg: &[f32],
) -> Vec<(usize, usize)> {
    let sep = Disc::new(params.mode_separation_m.max(params.fit_radius_m) / geom.cell_m);
    let mut work = marg.to_vec();
    let mut found = Vec::with_capacity(params.top_k);
    for _ in 0..params.top_k.max(1) {
        let (best, &peak) = match work.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) {
            Some(b) => b,
            None => break,
        };
        if peak <= 0.0 {
            break;
        }
        let (cx, cy) = (best % geom.nx, best / geom.nx);
        found.push((cx, cy));
        for (x, y) in sep.cells(geom, cx, cy) {
            work[y * geom.nx + x] = 0.0;
        }
    }
    found
}

/// The disc moments of every channel around `(cx, cy)`, from a volume in host memory;
/// `out` has one entry per channel.
pub fn disc_moments(
    geom: &GridGeometry,
    vol: &[f32],
    disc: Disc,
    cx: usize,
    cy: usize,
    out: &mut [DiscMoments],
) {
    let p = geom.plane_len();
    assert_eq!(out.len(), geom.ntheta);
    let cells: Vec<(usize, usize)> = disc.cells(geom, cx, cy).collect();
    for (c, m) in out.iter_mut().enumerate() {
        *m = DiscMoments::default();
        for &(x, y) in &cells {
            let v = vol[c * p + y * geom.nx + x] as f64;
            let (dx, dy) = (x as f64 - cx as f64, y as f64 - cy as f64);
            m.mass += v;
            m.sum_dx += v * dx;
            m.sum_dy += v * dy;
            m.sum_dxx += v * dx * dx;
            m.sum_dxy += v * dx * dy;
            m.sum_dyy += v * dy * dy;
        }
    }
}

/// Gaussian fit around the mode at `(cx, cy)` from its per-channel disc moments: mean
/// (circular in θ) and covariance. Returns (pose, covariance, mass in the disc as a
/// fraction of `total`, heading concentration).
fn fit_from_moments(
    geom: &GridGeometry,
    cx: usize,
    cy: usize,
    moments: &[DiscMoments],
    total: f64,
) -> (Pose2, [[f64; 3]; 3], f64, f64) {
    let (mut w, mut sdx, mut sdy, mut sc, mut ss) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
    let (mut sxx, mut sxy, mut syy) = (0.0f64, 0.0, 0.0);
    for (c, m) in moments.iter().enumerate() {
        let (s, co) = geom.theta_rad(c).sin_cos();
        w += m.mass;
        sdx += m.sum_dx;
        sdy += m.sum_dy;
        sxx += m.sum_dxx;
        sxy += m.sum_dxy;
        syy += m.sum_dyy;
        sc += m.mass * co;
        ss += m.mass * s;
    }
    if w <= 0.0 {
        let pose = Pose2::new(
            geom.cell_centre_x_m(cx as f64),
            geom.cell_centre_y_m(cy as f64),
            0.0,
        );
        return (pose, [[0.0; 3]; 3], 0.0, 0.0);
    }
    // Mean offset from the centre cell, and the mean heading.
    let (mdx, mdy, mt) = (sdx / w, sdy / w, ss.atan2(sc));
    let cell = geom.cell_m;
    // Σ v·(d − m̄)(e − ē) = Σ v·d·e − m̄_d·Σ v·e, since Σ v·d = m̄_d·w.
    let mut cov = [[0.0f64; 3]; 3];
    cov[0][0] = (sxx - mdx * sdx) * cell * cell;
    cov[0][1] = (sxy - mdx * sdy) * cell * cell;
    cov[1][1] = (syy - mdy * sdy) * cell * cell;
    for (c, m) in moments.iter().enumerate() {
        let dt = wrap_angle(geom.theta_rad(c) - mt);
        cov[0][2] += dt * (m.sum_dx - mdx * m.mass) * cell;
        cov[1][2] += dt * (m.sum_dy - mdy * m.mass) * cell;
        cov[2][2] += dt * dt * m.mass;
    }
    cov[1][0] = cov[0][1];
    cov[2][0] = cov[0][2];
    cov[2][1] = cov[1][2];
    // A cell is an interval, not a point: add the variance of a uniform over one cell (and
    // one channel), so a belief in a single cell still reports its resolution.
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
    let pose = Pose2::new(
        geom.cell_centre_x_m(cx as f64 + mdx),
        geom.cell_centre_y_m(cy as f64 + mdy),
        wrap_angle(mt),
    );
    (pose, cov, w / total, sc.hypot(ss) / w)
}

/// The estimate from the total mass, Σ v·ln v, the mode centres found by [`mode_centres`]
/// and their disc moments (`centres.len() × Θ`, mode-major, as [`disc_moments`] computes
/// them). This is the part of the extraction that every backend shares.
pub fn estimate_from_moments(
    geom: &GridGeometry,
    params: &ExtractParams,
    centres: &[(usize, usize)],
    moments: &[DiscMoments],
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
            floor: 0,
            floor_probabilities: vec![1.0],
        };
    }
    assert_eq!(moments.len(), centres.len() * geom.ntheta);
    // With p = v / S: Σ p ln p = (Σ v ln v)/S − ln S.
    let entropy_nats = (total.ln() - sum_vlnv / total).max(0.0);
    let mut found: Vec<(Mode, [[f64; 3]; 3])> = centres
        .iter()
        .zip(moments.chunks_exact(geom.ntheta))
        .map(|(&(cx, cy), m)| {
            let (pose, cov, mass, heading_concentration) = fit_from_moments(geom, cx, cy, m, total);
            let mode = Mode {
                pose_in_map: pose,
                mass,
                heading_concentration,
                floor: 0,
            };
            (mode, cov)
        })
        .collect();
    // The dominant mode is the one with the most mass, not the highest peak.
    found.sort_by(|a, b| b.0.mass.total_cmp(&a.0.mass));
    let (pose_in_map, mut covariance) = found
        .first()
        .map_or((Pose2::default(), [[0.0; 3]; 3]), |(m, c)| {
            (m.pose_in_map, *c)
        });
    scale_covariance(&mut covariance, params);
    let modes: Vec<Mode> = found.into_iter().map(|(m, _)| m).collect();
    let status = status_of(params, &modes);
    PoseEstimate {
        pose_in_map,
        covariance,
        status,
        entropy_nats,
        modes,
        floor: 0,
        floor_probabilities: vec![1.0],
    }
}

/// Multiplies the fitted covariance by the calibrated scales: x and y by
/// `covariance_scale`, the heading by `heading_covariance_scale`, each cross term by the
/// square root of its two scales' product (`D·C·D` with `D` diagonal, positive definite
/// whenever the fit is). With one scale every entry is multiplied by it, to the bit.
pub fn scale_covariance(covariance: &mut [[f64; 3]; 3], params: &ExtractParams) {
    let s_xy = params.covariance_scale;
    let s_yaw = params.heading_covariance_scale.unwrap_or(s_xy);
    let s_cross = if s_yaw == s_xy {
        s_xy
    } else {
        (s_xy * s_yaw).sqrt()
    };
    let factor = [
        [s_xy, s_xy, s_cross],
        [s_xy, s_xy, s_cross],
        [s_cross, s_cross, s_yaw],
    ];
    for (row, f) in covariance.iter_mut().zip(factor) {
        for (v, f) in row.iter_mut().zip(f) {
            *v *= f;
        }
    }
}

/// The status the modes (strongest first) allow: `lost` below `lost_mass`, `ambiguous`
/// when the runner-up reaches `ambiguous_ratio` of the dominant mode or the dominant
/// mode has less than `ok_mass`, else `ok`.
pub fn status_of(params: &ExtractParams, modes: &[Mode]) -> PoseStatus {
    let m1 = modes.first().map_or(0.0, |m| m.mass);
    let m2 = modes.get(1).map_or(0.0, |m| m.mass);
    if m1 < params.lost_mass {
        PoseStatus::Lost
    } else if m2 >= params.ambiguous_ratio * m1 || m1 < params.ok_mass {
        PoseStatus::Ambiguous
    } else {
        PoseStatus::Ok
    }
}

/// The status a client is told: [`status_of`] the modes, with `ok` demoted to
/// `ambiguous` where the pose's floor holds less than `ok_floor_probability` or where the
/// filter doubts its belief (`doubt`: the relocaliser leads, or the planes stopped
/// supporting it). The filter reports this; a replay of other thresholds on the modes it
/// reported reproduces it.
pub fn reported_status(
    params: &ExtractParams,
    modes: &[Mode],
    floor_probability: f64,
    doubt: bool,
) -> PoseStatus {
    match status_of(params, modes) {
        PoseStatus::Ok if doubt || floor_probability < params.ok_floor_probability => {
            PoseStatus::Ambiguous
        }
        s => s,
    }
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
        return estimate_from_moments(geom, params, &[], &[], total, sum_vlnv);
    }
    let centres = mode_centres(geom, params, marg);
    let disc = fit_disc(geom, params);
    let mut moments = vec![DiscMoments::default(); centres.len() * geom.ntheta];
    for (&(cx, cy), m) in centres.iter().zip(moments.chunks_exact_mut(geom.ntheta)) {
        disc_moments(geom, vol, disc, cx, cy, m);
    }
    estimate_from_moments(geom, params, &centres, &moments, total, sum_vlnv)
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

    /// The moment form of the fit equals the direct two-pass fit (mean, then central
    /// moments over the disc cells) to 1e-12.
    #[test]
    fn moment_fit_matches_direct_fit() {
        let g = GridGeometry::new(0.0, 0.0, 0.5, 23, 17, 8).unwrap();
        let vol = crate::test_uniforms(12345, g.len());
        let (cx, cy, r) = (3usize, 12usize, 4.3);
        let disc = Disc::new(r);
        let mut m = vec![DiscMoments::default(); g.ntheta];
        disc_moments(&g, &vol, disc, cx, cy, &mut m);
        let total: f64 = vol.iter().map(|&v| v as f64).sum();
        let (pose, cov, mass, _) = fit_from_moments(&g, cx, cy, &m, total);
        // Direct form.
        let cells: Vec<(usize, usize)> = disc.cells(&g, cx, cy).collect();
        let val = |c: usize, x: usize, y: usize| vol[g.index(c, y, x)] as f64;
        let (mut w, mut sx, mut sy, mut sc, mut ss) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for c in 0..g.ntheta {
            let (sn, co) = g.theta_rad(c).sin_cos();
            for &(x, y) in &cells {
                let v = val(c, x, y);
                w += v;
                sx += v * x as f64;
                sy += v * y as f64;
                sc += v * co;
                ss += v * sn;
            }
        }
        let (mx, my, mt) = (sx / w, sy / w, ss.atan2(sc));
        let mut direct = [[0.0f64; 3]; 3];
        for c in 0..g.ntheta {
            let dt = wrap_angle(g.theta_rad(c) - mt);
            for &(x, y) in &cells {
                let v = val(c, x, y);
                let d = [(x as f64 - mx) * g.cell_m, (y as f64 - my) * g.cell_m, dt];
                for i in 0..3 {
                    for j in 0..3 {
                        direct[i][j] += v * d[i] * d[j] / w;
                    }
                }
            }
        }
        assert!((pose.x_m - g.cell_centre_x_m(mx)).abs() < 1e-12);
        assert!((pose.y_m - g.cell_centre_y_m(my)).abs() < 1e-12);
        assert!(wrap_angle(pose.yaw_rad - mt).abs() < 1e-12);
        assert!((mass - w / total).abs() < 1e-12);
        let quant = [
            g.cell_m.powi(2) / 12.0,
            g.cell_m.powi(2) / 12.0,
            g.theta_step_rad().powi(2) / 12.0,
        ];
        for i in 0..3 {
            for j in 0..3 {
                let want = direct[i][j] + if i == j { quant[i] } else { 0.0 };
                assert!(
                    (cov[i][j] - want).abs() < 1e-12,
                    "cov[{i}][{j}] {} vs {want}",
                    cov[i][j]
                );
            }
        }
    }

    /// One scale multiplies every entry; two scale the position block, the heading's
    /// variance and their cross terms apart, and the result is still positive definite.
    #[test]
    fn covariance_scales_by_block() {
        let fitted = [[0.9, 0.3, 0.05], [0.3, 0.5, -0.04], [0.05, -0.04, 0.02]];
        let det = |m: &[[f64; 3]; 3]| {
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        };
        let one = ExtractParams {
            covariance_scale: 1.3,
            heading_covariance_scale: None,
            ..ExtractParams::default()
        };
        let mut c = fitted;
        scale_covariance(&mut c, &one);
        for i in 0..3 {
            for j in 0..3 {
                assert_eq!(c[i][j], 1.3 * fitted[i][j], "[{i}][{j}]");
            }
        }
        let two = ExtractParams {
            heading_covariance_scale: Some(0.4),
            ..one
        };
        let mut c = fitted;
        scale_covariance(&mut c, &two);
        assert!((c[0][0] - 1.3 * 0.9).abs() < 1e-15 && (c[0][1] - 1.3 * 0.3).abs() < 1e-15);
        assert!((c[2][2] - 0.4 * 0.02).abs() < 1e-15);
        assert!((c[0][2] - (1.3f64 * 0.4).sqrt() * 0.05).abs() < 1e-15);
        assert!((c[2][1] - (1.3f64 * 0.4).sqrt() * -0.04).abs() < 1e-15);
        // det(D·C·D) = det(C)·det(D)²: the determinant scales by s_xy² · s_yaw.
        assert!(det(&fitted) > 0.0);
        assert!((det(&c) - det(&fitted) * 1.3 * 1.3 * 0.4).abs() < 1e-12);
    }

    #[test]
    fn disc_rim_is_exact() {
        // r = 3/0.35: r² = 73.47, so (8, 3) (73) is in and (7, 5) (74) is out.
        let d = Disc::new(3.0 / 0.35);
        assert_eq!((d.reach, d.radius_sq), (8, 73));
        assert!(d.contains(8, 3) && d.contains(-3, -8) && !d.contains(7, 5));
        assert_eq!(
            Disc::new(-1.0),
            Disc {
                reach: 0,
                radius_sq: 0
            }
        );
    }
}
