//! Odometry → grid motion: Thrun's decomposition, the variance-form noise model, the
//! per-channel accumulation of the paper (T_t), and the 1-D kernels both motion forms use.

use crate::GridError;
use crate::geometry::GridGeometry;
pub use dmloc_geometry::{MotionNoise, OdometryDelta};

/// Largest kernel sizes (odd, in cells/channels) the motion update may use, as the paper's
/// `K_θ × K_y × K_x`. A Gaussian wider than this is truncated and renormalised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KernelLimits {
    /// K_θ, in channels (≤ Θ).
    pub theta: usize,
    /// K_y, in cells.
    pub y: usize,
    /// K_x, in cells.
    pub x: usize,
}

impl Default for KernelLimits {
    fn default() -> Self {
        Self {
            theta: 15,
            y: 21,
            x: 21,
        }
    }
}

impl KernelLimits {
    /// Checks that every size is odd and that `theta` does not exceed the channels of `geom`.
    pub fn validate(&self, geom: &GridGeometry) -> Result<(), GridError> {
        for (name, k) in [("theta", self.theta), ("y", self.y), ("x", self.x)] {
            if k % 2 == 0 || k == 0 {
                return Err(GridError::Kernel(format!(
                    "kernel size {name} must be odd, got {k}"
                )));
            }
        }
        if self.theta > geom.ntheta {
            return Err(GridError::Kernel(format!(
                "kernel size theta ({}) exceeds the number of channels ({})",
                self.theta, geom.ntheta
            )));
        }
        Ok(())
    }
}

/// A normalised, centred, odd-length 1-D kernel: `taps[r + k]` is the weight of offset `k`.
#[derive(Debug, Clone, PartialEq)]
pub struct Kernel1d {
    /// The `2r + 1` weights, offset `−r` first; they sum to one (except after
    /// [`Kernel1d::scaled`]).
    pub taps: Vec<f32>,
}

impl Kernel1d {
    /// The one-tap kernel `[1]`: no blur.
    pub fn identity() -> Self {
        Self { taps: vec![1.0] }
    }

    /// r: the largest offset with a tap, in cells or channels.
    pub fn radius(&self) -> usize {
        self.taps.len() / 2
    }

    /// A discrete Gaussian of standard deviation `sigma` (in cells) whose variance is
    /// `sigma²`, truncated to `max_radius`.
    ///
    /// Sampling the density at integers underestimates the variance for σ < 0.8 (σ = 0.5
    /// gives 0.21 instead of 0.25), which would make small motions too confident; there
    /// the three-tap kernel `[σ²/2, 1 − σ², σ²/2]` has exactly the right variance.
    pub fn gaussian(sigma: f64, max_radius: usize) -> Self {
        if !(sigma.is_finite() && sigma > 1e-6) || max_radius == 0 {
            return Self::identity();
        }
        if sigma < 0.8 {
            let w = sigma * sigma / 2.0;
            return Self {
                taps: vec![w as f32, (1.0 - 2.0 * w) as f32, w as f32],
            };
        }
        let radius = ((4.0 * sigma).ceil() as usize).clamp(1, max_radius);
        let inv = -0.5 / (sigma * sigma);
        let raw: Vec<f64> = (0..=2 * radius)
            .map(|i| ((i as f64 - radius as f64).powi(2) * inv).exp())
            .collect();
        let sum: f64 = raw.iter().sum();
        Self {
            taps: raw.iter().map(|w| (w / sum) as f32).collect(),
        }
    }

    /// Variance of the kernel in cells².
    pub fn variance(&self) -> f64 {
        let r = self.radius() as f64;
        self.taps
            .iter()
            .enumerate()
            .map(|(i, &w)| w as f64 * (i as f64 - r).powi(2))
            .sum()
    }

    /// Scales every tap (used to fold a pending normalisation into a pass).
    pub fn scaled(&self, s: f32) -> Self {
        Self {
            taps: self.taps.iter().map(|w| w * s).collect(),
        }
    }
}

/// One application of motion to the volume: whole-cell shifts and blur kernels.
///
/// Mass in source channel `c` at cell `(ix, iy)` moves to `(ix + shift_x[c], iy +
/// shift_y[c])`, blurred by `kernel_x[c] ⊗ kernel_y[c]`, then to channel `c + shift_theta`
/// (circular), blurred by `kernel_theta`.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionStep {
    /// Whole-cell shift in x per source channel, in cells.
    pub shift_x: Vec<i32>,
    /// Whole-cell shift in y per source channel, in cells.
    pub shift_y: Vec<i32>,
    /// Shift across channels, the same for every channel, in channels.
    pub shift_theta: i32,
    /// Blur in x per source channel.
    pub kernel_x: Vec<Kernel1d>,
    /// Blur in y per source channel.
    pub kernel_y: Vec<Kernel1d>,
    /// Circular blur across channels.
    pub kernel_theta: Kernel1d,
}

impl MotionStep {
    /// No motion, no diffusion.
    pub fn identity(ntheta: usize) -> Self {
        Self {
            shift_x: vec![0; ntheta],
            shift_y: vec![0; ntheta],
            shift_theta: 0,
            kernel_x: vec![Kernel1d::identity(); ntheta],
            kernel_y: vec![Kernel1d::identity(); ntheta],
            kernel_theta: Kernel1d::identity(),
        }
    }

    /// Number of channels (Θ) the step was built for.
    pub fn ntheta(&self) -> usize {
        self.shift_x.len()
    }

    /// True when applying this step would leave the volume unchanged.
    pub fn is_identity(&self) -> bool {
        self.shift_theta == 0
            && self.kernel_theta.taps.len() == 1
            && self.shift_x.iter().all(|&s| s == 0)
            && self.shift_y.iter().all(|&s| s == 0)
            && self.kernel_x.iter().all(|k| k.taps.len() == 1)
            && self.kernel_y.iter().all(|k| k.taps.len() == 1)
    }

    /// Largest per-axis extent `|shift| + radius` over the channels: (θ, y, x).
    pub fn reach(&self) -> (usize, usize, usize) {
        let ry = (0..self.ntheta())
            .map(|c| self.shift_y[c].unsigned_abs() as usize + self.kernel_y[c].radius())
            .max()
            .unwrap_or(0);
        let rx = (0..self.ntheta())
            .map(|c| self.shift_x[c].unsigned_abs() as usize + self.kernel_x[c].radius())
            .max()
            .unwrap_or(0);
        (
            self.shift_theta.unsigned_abs() as usize + self.kernel_theta.radius(),
            ry,
            rx,
        )
    }
}

/// The paper's accumulator T: per channel, the rotated motion in cells (and the common
/// rotation in channels) summed over time; only whole cells are applied and the remainder
/// carries over, so motions shorter than a cell are not lost.
///
/// The whole part is taken by rounding to the nearest integer, leaving a remainder in
/// [-½, ½). The paper's floor leaves [0, 1), which biases the belief by half a cell
/// towards −x/−y whatever the direction of travel; rounding has no bias.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionAccumulator {
    rem_x: Vec<f64>,
    rem_y: Vec<f64>,
    rem_theta: f64,
    exact: bool,
}

impl MotionAccumulator {
    /// An accumulator for `ntheta` channels with nothing carried over.
    pub fn new(ntheta: usize) -> Self {
        Self {
            rem_x: vec![0.0; ntheta],
            rem_y: vec![0.0; ntheta],
            rem_theta: 0.0,
            exact: false,
        }
    }

    /// With `exact`, the rotation held back (below half a channel) is part of every
    /// channel's heading: it steers the translation and [`Self::heading_offset_rad`] reports
    /// it; and when channels shift, their sub-cell remainders go with their mass. Without,
    /// channel c drives along θ_c and keeps its own remainders whatever mass it holds: after
    /// a turn each channel's mass drives up to half a channel off the heading it was turned
    /// to, and sits up to a cell off along each axis, until the planes move the belief to
    /// the channel and cells that drive right.
    pub fn exact(mut self, exact: bool) -> Self {
        self.exact = exact;
        self
    }

    /// Drops the carried-over remainders (when the belief is re-initialised).
    pub fn reset(&mut self) {
        self.rem_x.iter_mut().for_each(|r| *r = 0.0);
        self.rem_y.iter_mut().for_each(|r| *r = 0.0);
        self.rem_theta = 0.0;
    }

    /// The carried-over remainders `(x[c], y[c], θ)` in cells and channels.
    pub fn remainders(&self) -> (&[f64], &[f64], f64) {
        (&self.rem_x, &self.rem_y, self.rem_theta)
    }

    /// With [`Self::exact`], the rotation held back (less than half a channel), in radians:
    /// the mass in channel c has heading θ_c plus this, so it is added to every reported
    /// yaw. Otherwise 0.
    pub fn heading_offset_rad(&self, geom: &GridGeometry) -> f64 {
        if self.exact {
            self.rem_theta * geom.theta_step_rad()
        } else {
            0.0
        }
    }

    /// Adds `delta` and returns the whole-cell step to apply now, with its diffusion.
    ///
    /// Per channel c with heading θ_c, the vehicle rotates by δrot1 and translates by
    /// δtrans along φ = θ_c + ρ + δrot1 (the paper's `R_c S_t`; ρ the rotation held back
    /// with [`Self::exact`], else 0). The noise of the
    /// decomposition becomes an along-track variance var(δtrans) and a cross-track one
    /// δtrans²·var(δrot1), rotated by φ; the kernel is axis-aligned (the paper's product
    /// of 1-D Gaussians), so it keeps the diagonal of that covariance.
    pub fn step(
        &mut self,
        geom: &GridGeometry,
        noise: &MotionNoise,
        limits: &KernelLimits,
        delta: &OdometryDelta,
    ) -> MotionStep {
        let n = geom.ntheta;
        debug_assert_eq!(self.rem_x.len(), n);
        let (var_rot1, var_trans, var_rot2) = noise.variances(delta);
        let var_along = var_trans;
        let var_cross = delta.trans_m * delta.trans_m * var_rot1;
        let inv_cell2 = 1.0 / (geom.cell_m * geom.cell_m);
        let r_theta = geom.theta_step_rad();
        // Exact: channel c's mass points at θ_c plus the rotation held back so far, and
        // drives that way.
        let held_rad = self.heading_offset_rad(geom);
        let mut step = MotionStep::identity(n);
        for c in 0..n {
            let phi = geom.theta_rad(c) + held_rad + delta.rot1_rad;
            let (s, co) = phi.sin_cos();
            let tx = self.rem_x[c] + delta.trans_m * co / geom.cell_m;
            let ty = self.rem_y[c] + delta.trans_m * s / geom.cell_m;
            let wx = tx.round();
            let wy = ty.round();
            self.rem_x[c] = tx - wx;
            self.rem_y[c] = ty - wy;
            step.shift_x[c] = wx as i32;
            step.shift_y[c] = wy as i32;
            let vx = (var_along * co * co + var_cross * s * s) * inv_cell2;
            let vy = (var_along * s * s + var_cross * co * co) * inv_cell2;
            step.kernel_x[c] = Kernel1d::gaussian(vx.sqrt(), limits.x / 2);
            step.kernel_y[c] = Kernel1d::gaussian(vy.sqrt(), limits.y / 2);
        }
        let t = self.rem_theta + (delta.rot1_rad + delta.rot2_rad) / r_theta;
        let w = t.round();
        self.rem_theta = t - w;
        step.shift_theta = w as i32;
        // Exact: the sub-cell remainders belong to the mass, which moves from channel c to
        // c + shift_theta, and go with it.
        if self.exact {
            let k = (step.shift_theta as i64).rem_euclid(n as i64) as usize;
            self.rem_x.rotate_right(k);
            self.rem_y.rotate_right(k);
        }
        step.kernel_theta =
            Kernel1d::gaussian((var_rot1 + var_rot2).sqrt() / r_theta, limits.theta / 2);
        step
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose2;

    fn geom() -> GridGeometry {
        GridGeometry::new(0.0, 0.0, 0.5, 32, 32, 8).unwrap()
    }

    /// Motion without noise, and a move straight ahead or a turn on the spot.
    fn noiseless() -> (MotionNoise, KernelLimits) {
        let zero = MotionNoise {
            alpha1: 0.0,
            alpha2: 0.0,
            alpha3: 0.0,
            alpha4: 0.0,
        };
        (zero, KernelLimits::default())
    }

    fn ahead(trans_m: f64) -> OdometryDelta {
        OdometryDelta {
            rot1_rad: 0.0,
            trans_m,
            rot2_rad: 0.0,
        }
    }

    fn turn(deg: f64) -> OdometryDelta {
        OdometryDelta {
            rot1_rad: 0.0,
            trans_m: 0.0,
            rot2_rad: deg.to_radians(),
        }
    }

    #[test]
    fn nan_odometry_is_an_error() {
        let r = OdometryDelta::between(&Pose2::new(f64::NAN, 0.0, 0.0), &Pose2::default());
        assert!(matches!(
            r.map_err(GridError::from),
            Err(GridError::NonFiniteOdometry)
        ));
    }

    #[test]
    fn gaussian_kernel_has_requested_variance() {
        for sigma in [0.05, 0.3, 0.5, 0.79, 0.8, 1.0, 2.0, 3.3] {
            let k = Kernel1d::gaussian(sigma, 20);
            let sum: f64 = k.taps.iter().map(|&w| w as f64).sum();
            assert!((sum - 1.0).abs() < 1e-6);
            let v = k.variance();
            assert!(
                (v - sigma * sigma).abs() < 0.01 * sigma * sigma + 1e-6,
                "σ={sigma}: {v}"
            );
        }
        assert_eq!(Kernel1d::gaussian(5.0, 2).taps.len(), 5);
        assert_eq!(Kernel1d::gaussian(0.0, 5), Kernel1d::identity());
    }

    #[test]
    fn sub_cell_motion_accumulates() {
        let g = geom();
        let (noise, limits) = noiseless();
        let mut acc = MotionAccumulator::new(g.ntheta);
        let d = ahead(0.1); // 0.2 cells
        let mut total = 0;
        for _ in 0..50 {
            total += acc.step(&g, &noise, &limits, &d).shift_x[0];
        }
        // 50 × 0.2 cells = 10 cells in channel 0 (heading +x), none lost.
        assert_eq!(total, 10);
        assert!(acc.remainders().0[0].abs() < 1e-9);
    }

    /// A turn of less than half a channel is held back, not lost: with `exact` the mass
    /// keeps its channel but drives along the turned heading, and the yaw reported with it
    /// is turned; without, it drives along the channel's heading.
    #[test]
    fn a_turn_held_back_steers_the_translation() {
        let g = geom(); // r_θ = 45°, 0.5 m cells
        let (noise, limits) = noiseless();
        // 10 m along 20° from channel 0 (+x): 18.79 cells along x, 6.84 along y; along the
        // channel's heading 20 and 0.
        for (exact, want) in [(true, (19, 7)), (false, (20, 0))] {
            let mut acc = MotionAccumulator::new(g.ntheta).exact(exact);
            assert_eq!(acc.step(&g, &noise, &limits, &turn(20.0)).shift_theta, 0);
            let held = if exact { 20f64.to_radians() } else { 0.0 };
            assert!((acc.heading_offset_rad(&g) - held).abs() < 1e-12);
            let (mut x, mut y) = (0, 0);
            for _ in 0..40 {
                let s = acc.step(&g, &noise, &limits, &ahead(0.25));
                x += s.shift_x[0];
                y += s.shift_y[0];
            }
            assert_eq!((x, y), want, "exact {exact}");
        }
    }

    /// With `exact` the sub-cell remainders move with the mass they belong to when
    /// channels shift.
    #[test]
    fn remainders_travel_with_their_channel() {
        let g = geom();
        let (noise, limits) = noiseless();
        let mut acc = MotionAccumulator::new(g.ntheta).exact(true);
        acc.step(&g, &noise, &limits, &ahead(0.15));
        let (x0, y0) = (acc.remainders().0.to_vec(), acc.remainders().1.to_vec());
        assert_eq!(acc.step(&g, &noise, &limits, &turn(90.0)).shift_theta, 2);
        for c in 0..g.ntheta {
            let to = (c + 2) % g.ntheta;
            let moved = (acc.remainders().0[to], acc.remainders().1[to]);
            assert_eq!(moved, (x0[c], y0[c]), "channel {c}");
        }
    }

    #[test]
    fn channels_move_along_their_heading() {
        let g = geom();
        let (noise, limits) = noiseless();
        let mut acc = MotionAccumulator::new(g.ntheta);
        let d = ahead(2.0); // 4 cells
        let s = acc.step(&g, &noise, &limits, &d);
        assert_eq!((s.shift_x[0], s.shift_y[0]), (4, 0));
        assert_eq!((s.shift_x[2], s.shift_y[2]), (0, 4));
        assert_eq!((s.shift_x[4], s.shift_y[4]), (-4, 0));
        assert_eq!((s.shift_x[6], s.shift_y[6]), (0, -4));
        assert_eq!((s.shift_x[1], s.shift_y[1]), (3, 3));
        assert_eq!(s.shift_theta, 0);
        assert!(!s.is_identity());
    }

    #[test]
    fn rotation_shifts_channels_with_remainder() {
        let g = geom(); // r_θ = 45°
        let (noise, limits) = noiseless();
        let mut acc = MotionAccumulator::new(g.ntheta);
        let d = turn(30.0);
        let shifts: Vec<i32> = (0..3)
            .map(|_| acc.step(&g, &noise, &limits, &d).shift_theta)
            .collect();
        // 30°, 60°, 90° accumulated → 0.67, 1.33, 2 channels → applied 1, 0, 1.
        assert_eq!(shifts, vec![1, 0, 1]);
        assert!(acc.remainders().2.abs() < 1e-9);
    }

    #[test]
    fn noise_follows_direction_of_travel() {
        let g = geom();
        let noise = MotionNoise {
            alpha1: 0.0,
            alpha2: 0.0,
            alpha3: 0.5,
            alpha4: 0.0,
        };
        let mut acc = MotionAccumulator::new(g.ntheta);
        let s = acc.step(&g, &noise, &KernelLimits::default(), &ahead(2.0));
        // Along-track variance only: channel 0 blurs in x, channel 2 in y.
        let expect = 0.5 * 4.0 / (0.5 * 0.5);
        assert!((s.kernel_x[0].variance() - expect).abs() < 0.02 * expect);
        assert_eq!(s.kernel_y[0], Kernel1d::identity());
        assert!((s.kernel_y[2].variance() - expect).abs() < 0.02 * expect);
    }
}
