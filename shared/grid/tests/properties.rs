//! Property tests on random inputs: the separable motion equals the paper's dense stacked
//! kernel, and a whole filter on the fast path equals one built on the references, its
//! extraction checked against one written out plainly (`reference_extract`).
//!
//! Tolerances: the in-place separable motion equals the two-volume one to the bit; motion,
//! max |separable − dense| ≤ 2e-5 · max(dense) (f32 sums of ≤ 3 × 41
//! terms against f64); the whole cycle, volumes within 1e-4 of the largest value, poses
//! within 1e-3 m, headings within 1e-4 / R rad where the heading is defined (mean
//! resultant length R > 0.05), mode masses within 1e-4.

use dmloc_grid::extract::{extract_from, marginal_and_entropy_terms};
use dmloc_grid::motion::{apply_dense, apply_separable, apply_separable_in_place};
use dmloc_grid::*;
use proptest::prelude::*;

mod common;
use common::Rng;

fn random_volume(g: &GridGeometry, seed: u64) -> Vec<f32> {
    let mut r = Rng(seed | 1);
    (0..g.len()).map(|_| r.next_f32()).collect()
}

fn odd(k: usize) -> usize {
    2 * k + 1
}

prop_compose! {
    fn geometry()(nx in 6usize..20, ny in 6usize..20, nt in 4usize..13, cell in 0.2f64..1.0) -> GridGeometry {
        GridGeometry::new(-3.0, 1.0, cell, nx, ny, nt).unwrap()
    }
}

prop_compose! {
    fn delta()(rot1 in -1.5f64..1.5, trans in -3.0f64..3.0, rot2 in -3.0f64..3.0) -> OdometryDelta {
        OdometryDelta { rot1_rad: rot1, trans_m: trans, rot2_rad: rot2 }
    }
}

prop_compose! {
    fn noise()(a in proptest::array::uniform4(0.0f64..0.5)) -> MotionNoise {
        MotionNoise { alpha1: a[0], alpha2: a[1], alpha3: a[2], alpha4: a[3] }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn separable_equals_dense(
        g in geometry(), d in delta(), n in noise(), seed in any::<u64>(),
        kt in 1usize..3, ky in 1usize..5, kx in 1usize..5, scale in 0.5f32..2.0,
    ) {
        let limits = KernelLimits { theta: odd(kt).min(if g.ntheta % 2 == 0 { g.ntheta - 1 } else { g.ntheta }), y: odd(ky), x: odd(kx) };
        let mut acc = MotionAccumulator::new(g.ntheta);
        // A first step leaves remainders, so the second exercises the carried-over part.
        let _ = acc.step(&g, &n, &limits, &d);
        let step = acc.step(&g, &n, &limits, &d);
        let src = random_volume(&g, seed);
        let dense = apply_dense(&g, &step, &src, scale);
        let mut fast = src.clone();
        let mut tmp = vec![0.0; g.len()];
        apply_separable(&g, &step, &mut fast, &mut tmp, scale);
        let peak = dense.iter().cloned().fold(0.0f32, f32::max);
        let worst = dense.iter().zip(&fast).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        prop_assert!(worst <= 2e-5 * peak.max(1e-12), "max diff {worst}, peak {peak}, step {step:?}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// The backend's in-place motion against the two-volume form, on planes of several θ
    /// blocks (1024 cells each, the last one partial) and up to 72 channels: the same
    /// values, bit for bit (and so within the dense reference's tolerance above).
    #[test]
    fn in_place_separable_equals_two_volume(
        nx in 30usize..70, ny in 30usize..60, nt in 4usize..73, d in delta(), n in noise(),
        seed in any::<u64>(), ky in 1usize..8, kx in 1usize..8, scale in 0.5f32..2.0,
    ) {
        let g = GridGeometry::new(-3.0, 1.0, 0.5, nx, ny, nt).unwrap();
        let limits = KernelLimits { theta: if nt % 2 == 0 { nt - 1 } else { nt }.min(7), y: odd(ky), x: odd(kx) };
        let mut acc = MotionAccumulator::new(g.ntheta);
        let _ = acc.step(&g, &n, &limits, &d);
        let step = acc.step(&g, &n, &limits, &d);
        let src = random_volume(&g, seed);
        let mut two = src.clone();
        let mut tmp = vec![0.0; g.len()];
        apply_separable(&g, &step, &mut two, &mut tmp, scale);
        let mut one = src;
        let sum = apply_separable_in_place(&g, &step, &mut one, scale);
        let differ = two.iter().zip(&one).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        prop_assert_eq!(differ, 0, "{} of {} cells differ, step {:?}", differ, g.len(), step);
        // The sum it returns is the moved volume's, to f32 lane rounding (1e-6 relative).
        let exact: f64 = one.iter().map(|&v| f64::from(v)).sum();
        prop_assert!((sum - exact).abs() <= 1e-6 * exact, "sum {sum}, volume's {exact}");
    }
}

/// The references only: dense stacked-kernel motion, f64 sensor product, normalised
/// every step.
struct ReferenceBackend {
    geom: GridGeometry,
    vol: Vec<f32>,
}

impl VolumeBackend for ReferenceBackend {
    fn name(&self) -> &'static str {
        "reference"
    }
    fn geometry(&self) -> &GridGeometry {
        &self.geom
    }
    fn load(&mut self, values: &[f32]) -> Result<(), GridError> {
        let s: f64 = values.iter().map(|&v| v as f64).sum();
        self.vol = values.iter().map(|&v| (v as f64 / s) as f32).collect();
        Ok(())
    }
    fn motion(&mut self, step: &MotionStep) -> Result<(), GridError> {
        self.vol = apply_dense(&self.geom, step, &self.vol, 1.0);
        Ok(())
    }
    fn correct_mixed(&mut self, lik: &[f32], mix: &Mix) -> Result<f64, GridError> {
        let p = self.geom.plane_len();
        // The belief as held: normalised at the last load or correction, less the mass that
        // has left the map since (backends do not renormalise after a motion step).
        let (keep, uniform) = (f64::from(mix.keep), f64::from(mix.uniform));
        let (from_plane, floor) = (f64::from(mix.from_plane), f64::from(mix.plane_floor));
        let prod: Vec<f64> = self
            .vol
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let l = f64::from(lik[i % p]);
                (keep * f64::from(v) + uniform + from_plane * (l - floor).max(0.0)) * l
            })
            .collect();
        let s: f64 = prod.iter().sum();
        let before = 1.0;
        self.vol = prod.iter().map(|&v| (v / s) as f32).collect();
        Ok(s / before)
    }
    fn extract(&mut self, params: &ExtractParams) -> Result<PoseEstimate, GridError> {
        let mut marg = vec![0.0; self.geom.plane_len()];
        let (t, e) = marginal_and_entropy_terms(&self.geom, &self.vol, &mut marg);
        Ok(extract_from(&self.geom, params, &self.vol, &marg, t, e))
    }
    fn read(&mut self) -> Result<Vec<f32>, GridError> {
        Ok(self.vol.clone())
    }
    fn xy_marginal(&mut self) -> Result<Vec<f32>, GridError> {
        unimplemented!("not used by these tests")
    }
}

/// One mode as the brute-force reference finds it: (mass share, x_m, y_m, yaw_rad, mean
/// resultant length of the heading).
type RefMode = (f64, f64, f64, f64, f64);

/// Extraction written out plainly in f64, sharing no code with `extract`: the xy
/// marginal, then up to `top_k` times the marginal's largest cell, every cell within
/// max(mode_separation, fit_radius) of it suppressed; each mode fitted over the cells within
/// `fit_radius` of its centre (mass, mean position of cell centres, circular mean
/// heading), listed by mass; and the volume's entropy Σ −p ln p.
fn reference_extract(g: &GridGeometry, params: &ExtractParams, vol: &[f32]) -> (Vec<RefMode>, f64) {
    let total: f64 = vol.iter().map(|&v| v as f64).sum();
    let mut marg = vec![0.0f64; g.nx * g.ny];
    for c in 0..g.ntheta {
        for y in 0..g.ny {
            for x in 0..g.nx {
                marg[y * g.nx + x] += vol[g.index(c, y, x)] as f64;
            }
        }
    }
    let within = |r_m: f64, (ax, ay): (usize, usize), (bx, by): (usize, usize)| {
        let (dx, dy) = (ax as f64 - bx as f64, ay as f64 - by as f64);
        dx * dx + dy * dy <= (r_m / g.cell_m).powi(2)
    };
    let sep_m = params.mode_separation_m.max(params.fit_radius_m);
    let mut modes = Vec::new();
    for _ in 0..params.top_k.max(1) {
        let mut best = None::<(usize, f64)>;
        for (i, &m) in marg.iter().enumerate() {
            if m > 0.0 && best.is_none_or(|(_, b)| m > b) {
                best = Some((i, m));
            }
        }
        let Some((i, _)) = best else { break };
        let centre = (i % g.nx, i / g.nx);
        let (mut w, mut sx, mut sy, mut sc, mut ss) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for c in 0..g.ntheta {
            let (sn, co) = g.theta_rad(c).sin_cos();
            for y in 0..g.ny {
                for x in 0..g.nx {
                    if within(params.fit_radius_m, (x, y), centre) {
                        let v = vol[g.index(c, y, x)] as f64;
                        w += v;
                        sx += v * g.cell_centre_x_m(x as f64);
                        sy += v * g.cell_centre_y_m(y as f64);
                        sc += v * co;
                        ss += v * sn;
                    }
                }
            }
        }
        modes.push((w / total, sx / w, sy / w, ss.atan2(sc), sc.hypot(ss) / w));
        for y in 0..g.ny {
            for x in 0..g.nx {
                if within(sep_m, (x, y), centre) {
                    marg[y * g.nx + x] = 0.0;
                }
            }
        }
    }
    // Reported by mass, the dominant mode first (not by peak height).
    modes.sort_by(|a, b| b.0.total_cmp(&a.0));
    let entropy = vol
        .iter()
        .map(|&v| v as f64 / total)
        .filter(|&p| p > 0.0)
        .map(|p| -p * p.ln())
        .sum();
    (modes, entropy)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn whole_cycle_matches_reference(
        g in geometry(), n in noise(), seed in any::<u64>(),
        deltas in proptest::collection::vec(delta(), 1..6),
        x0 in 0.2f64..0.8, y0 in 0.2f64..0.8, yaw0 in -3.0f64..3.0, exact_turns in any::<bool>(),
    ) {
        let params = FilterParams {
            geometry: g,
            noise: n,
            kernel: KernelLimits { theta: 3, y: 7, x: 7 },
            sensor_floor: 0.05,
            floor_evidence: 0.0,
            sensor_exponent: 1.0,
            confidence: dmloc_grid::ConfidenceParams::OFF,
            extract: ExtractParams { fit_radius_m: 2.0, mode_separation_m: 3.0, ..ExtractParams::default() },
            // Strong enough that the uniform mix shows in every cell, and half of the
            // adaptive part drawn from the plane.
            recovery: RecoveryParams { base_weight: 0.05, max_weight: 0.2, from_plane: 0.5, ..RecoveryParams::default() },
            // Both forms of the discrete motion; the reference gets the same steps.
            exact_turns,
        };
        let mut fast = MarkovFilter::new(params, Box::new(CpuBackend::new(g).unwrap())).unwrap();
        let mut reference = MarkovFilter::new(params, Box::new(ReferenceBackend { geom: g, vol: vec![] })).unwrap();
        let (w, h) = g.extent_m();
        let start = Pose2::new(g.origin_x_m + x0 * w, g.origin_y_m + y0 * h, yaw0);
        let cov = [[0.5, 0.1, 0.0], [0.1, 0.4, 0.0], [0.0, 0.0, 0.3]];
        fast.init_gaussian(start, cov).unwrap();
        reference.init_gaussian(start, cov).unwrap();
        let mut rng = Rng(seed | 1);
        let (m, cell) = (8usize, w.max(h) / 8.0);
        for d in &deltas {
            let data: Vec<f32> = (0..m * m).map(|_| rng.next_f32()).collect();
            let plane = PlaneView { width: m, height: m, origin_x_m: g.origin_x_m, origin_y_m: g.origin_y_m, cell_m: cell, data: &data };
            // Odometry arrives in two halves, as a stream would deliver it.
            let half = OdometryDelta { rot1_rad: d.rot1_rad, trans_m: d.trans_m / 2.0, rot2_rad: 0.0 };
            let rest = OdometryDelta { rot1_rad: 0.0, trans_m: d.trans_m / 2.0, rot2_rad: d.rot2_rad };
            for f in [&mut fast, &mut reference] {
                f.predict(&half).unwrap();
                f.predict(&rest).unwrap();
                f.correct(&plane).unwrap();
            }
        }
        let a = fast.belief().unwrap();
        let b = reference.belief().unwrap();
        let peak = b.iter().cloned().fold(0.0f32, f32::max);
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        prop_assert!(worst <= 1e-4 * peak, "volume diff {worst} of peak {peak}");
        let ea = fast.extract().unwrap();
        let eb = reference.extract().unwrap();
        prop_assert_eq!(ea.modes.len(), eb.modes.len());
        for (ma, mb) in ea.modes.iter().zip(&eb.modes) {
            prop_assert!((ma.mass - mb.mass).abs() < 1e-4, "{:?} vs {:?}", ma, mb);
            prop_assert!((ma.pose_in_map.x_m - mb.pose_in_map.x_m).abs() < 1e-3);
            prop_assert!((ma.pose_in_map.y_m - mb.pose_in_map.y_m).abs() < 1e-3);
            // The circular mean amplifies value differences by 1/R (R: resultant length).
            let r = mb.heading_concentration;
            prop_assert!((ma.heading_concentration - r).abs() < 1e-4);
            if r > 0.05 {
                let tol = 1e-4 / r;
                prop_assert!(wrap_angle(ma.pose_in_map.yaw_rad - mb.pose_in_map.yaw_rad).abs() < tol);
            }
        }
        // Terms with the heading inherit the circular mean's 1/R sensitivity.
        let r = eb.modes.first().map_or(0.0, |m| m.heading_concentration);
        for i in 0..3 {
            for j in 0..3 {
                let s = (eb.covariance[i][i] * eb.covariance[j][j]).sqrt();
                let heading = i == 2 || j == 2;
                if heading && r <= 0.05 {
                    continue;
                }
                let tol = if heading { 1e-3 / r } else { 1e-3 };
                let diff = (ea.covariance[i][j] - eb.covariance[i][j]).abs();
                prop_assert!(diff < tol * s.max(1e-9), "cov[{}][{}] differs by {} (R = {})", i, j, diff, r);
            }
        }
        prop_assert!((ea.entropy_nats - eb.entropy_nats).abs() < 1e-3);
        // And the fast path's extraction against the plain one on the reference volume
        // (whose channels' headings leave out the rotation the motion holds back).
        let (modes, entropy) = reference_extract(&g, &params.extract, &b);
        let held = fast.heading_held_rad();
        prop_assert_eq!(ea.modes.len(), modes.len());
        for (ma, &(mass, x, y, yaw, r)) in ea.modes.iter().zip(&modes) {
            prop_assert!((ma.mass - mass).abs() < 1e-4, "{:?} vs {:?}", ma, (mass, x, y, yaw, r));
            prop_assert!((ma.pose_in_map.x_m - x).abs() < 1e-3, "{:?} vs x {}", ma, x);
            prop_assert!((ma.pose_in_map.y_m - y).abs() < 1e-3, "{:?} vs y {}", ma, y);
            prop_assert!((ma.heading_concentration - r).abs() < 1e-4);
            if r > 0.05 {
                prop_assert!(wrap_angle(ma.pose_in_map.yaw_rad - held - yaw).abs() < 1e-4 / r);
            }
        }
        prop_assert!((ea.entropy_nats - entropy).abs() < 1e-3, "entropy {} vs {}", ea.entropy_nats, entropy);
    }
}
