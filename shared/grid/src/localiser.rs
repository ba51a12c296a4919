//! The markov-grid's sequencing rules, independent of any transport: odometry is applied
//! up to a likelihood plane's stamp before the plane, a plane older than the newest
//! applied one is dropped and counted, and bad odometry is refused without touching the
//! belief.
//!
//! The online grid process and the offline evaluation both drive a [`Localiser`], so the
//! only thing that can make their trajectories differ is what the transport delivers.

use std::collections::VecDeque;

use crate::{GridError, MarkovFilter, PlaneView, Pose2, PoseEstimate, wrap_angle};

/// Most odometry readings kept waiting for a plane (≈ 80 s at 50 Hz).
pub const MAX_PENDING_ODOMETRY: usize = 4096;

/// Why an input was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejected {
    /// A plane stamped before the newest applied one.
    StalePlane,
    /// An odometry reading stamped at or before the previous one.
    StaleOdometry,
    /// An odometry reading with a NaN, infinite or huge pose.
    NonFiniteOdometry,
    /// An odometry reading that moves faster than [`OdometryLimits`] allow since the
    /// previous accepted one.
    ImplausibleOdometry,
}

/// Counters of inputs that were not used (saturating).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Drops {
    /// Planes stamped before the newest applied one ([`Rejected::StalePlane`]).
    pub stale_planes: u64,
    /// Odometry readings stamped at or before the previous one ([`Rejected::StaleOdometry`]).
    pub stale_odometry: u64,
    /// Odometry readings with a NaN, infinite or huge pose ([`Rejected::NonFiniteOdometry`]).
    pub non_finite_odometry: u64,
    /// Odometry readings faster than the [`OdometryLimits`] allow
    /// ([`Rejected::ImplausibleOdometry`]).
    pub implausible_odometry: u64,
}

impl Drops {
    /// Every input not used, late or refused (saturating).
    pub fn total(&self) -> u64 {
        self.stale_planes
            .saturating_add(self.stale_odometry)
            .saturating_add(self.non_finite_odometry)
            .saturating_add(self.implausible_odometry)
    }

    /// The inputs refused for their values (not for arriving late).
    pub fn rejected(&self) -> u64 {
        self.non_finite_odometry
            .saturating_add(self.implausible_odometry)
    }
}

/// Odometry positions beyond this are not a vehicle's (and would overflow the motion).
pub const MAX_ODOMETRY_COORDINATE_M: f64 = 1e7;

/// How fast a vehicle can plausibly move between two odometry readings; a reading that
/// implies more is refused. The slack absorbs stamp jitter between close readings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryLimits {
    /// Largest plausible planar speed, m/s.
    pub max_speed_mps: f64,
    /// Largest plausible yaw rate, rad/s.
    pub max_yaw_rate_radps: f64,
    /// Distance allowed on top of `max_speed_mps · dt`, m.
    pub slack_m: f64,
    /// Turn allowed on top of `max_yaw_rate_radps · dt`, rad.
    pub slack_rad: f64,
}

impl OdometryLimits {
    /// No limit on speed (coordinates are still bounded).
    pub const NONE: Self = Self {
        max_speed_mps: f64::INFINITY,
        max_yaw_rate_radps: f64::INFINITY,
        slack_m: 0.0,
        slack_rad: 0.0,
    };

    /// `max_speed_mps` and `max_yaw_rate_radps` with a slack of 0.5 m and 0.2 rad.
    pub fn new(max_speed_mps: f64, max_yaw_rate_radps: f64) -> Self {
        Self {
            max_speed_mps,
            max_yaw_rate_radps,
            slack_m: 0.5,
            slack_rad: 0.2,
        }
    }

    /// Whether moving from `from` to `to` in `dt_ns` is plausible.
    pub fn allows(&self, from: &Pose2, to: &Pose2, dt_ns: u64) -> bool {
        let dt_s = dt_ns as f64 * 1e-9;
        let dist = (to.x_m - from.x_m).hypot(to.y_m - from.y_m);
        let turn = wrap_angle(to.yaw_rad - from.yaw_rad).abs();
        dist <= self.max_speed_mps * dt_s + self.slack_m
            && turn <= self.max_yaw_rate_radps * dt_s + self.slack_rad
    }
}

/// The result of applying one plane.
#[derive(Debug, Clone)]
pub struct Applied {
    /// The pose extracted right after the plane's sensor update.
    pub estimate: PoseEstimate,
    /// The newest odometry reading applied before the plane, if any: stamp and pose in
    /// `odom`, for the `map → odom` correction.
    pub odom: Option<(u64, Pose2)>,
}

/// A [`MarkovFilter`] fed in stamp order.
pub struct Localiser {
    filter: MarkovFilter,
    /// The reading the next motion starts from.
    last_applied_odom: Option<(u64, Pose2)>,
    /// Readings received but not yet applied (stamps increasing).
    pending: VecDeque<(u64, Pose2)>,
    newest_odom_ns: Option<u64>,
    newest_plane_ns: Option<u64>,
    drops: Drops,
    limits: OdometryLimits,
}

impl Localiser {
    /// A localiser without a speed limit on odometry (see [`Localiser::with_limits`]).
    pub fn new(filter: MarkovFilter) -> Self {
        Self::with_limits(filter, OdometryLimits::NONE)
    }

    /// A localiser that refuses odometry moving faster than `limits`.
    pub fn with_limits(filter: MarkovFilter, limits: OdometryLimits) -> Self {
        Self {
            filter,
            last_applied_odom: None,
            pending: VecDeque::new(),
            newest_odom_ns: None,
            newest_plane_ns: None,
            drops: Drops::default(),
            limits,
        }
    }

    /// The filter being driven.
    pub fn filter(&self) -> &MarkovFilter {
        &self.filter
    }

    /// The filter, mutably (e.g. to read the belief); bypasses the stamp bookkeeping.
    pub fn filter_mut(&mut self) -> &mut MarkovFilter {
        &mut self.filter
    }

    /// The inputs dropped so far, by reason.
    pub fn drops(&self) -> Drops {
        self.drops
    }

    /// Stamp of the newest odometry reading received.
    pub fn newest_odom_ns(&self) -> Option<u64> {
        self.newest_odom_ns
    }

    /// Stamp of the newest plane applied.
    pub fn newest_plane_ns(&self) -> Option<u64> {
        self.newest_plane_ns
    }

    /// Queues one odometry reading (pose of the vehicle in `odom`). Readings must come in
    /// stamp order; a stale or non-finite one is counted and refused. At most
    /// [`MAX_PENDING_ODOMETRY`] wait for a plane: older ones are folded into the filter's
    /// pending motion, so a long gap in planes costs no memory.
    pub fn push_odometry(&mut self, stamp_ns: u64, pose_in_odom: Pose2) -> Result<(), Rejected> {
        let finite = pose_in_odom.x_m.is_finite()
            && pose_in_odom.y_m.is_finite()
            && pose_in_odom.yaw_rad.is_finite()
            && pose_in_odom.x_m.abs() <= MAX_ODOMETRY_COORDINATE_M
            && pose_in_odom.y_m.abs() <= MAX_ODOMETRY_COORDINATE_M
            && pose_in_odom.yaw_rad.abs() <= 1e6;
        if !finite {
            self.drops.non_finite_odometry = self.drops.non_finite_odometry.saturating_add(1);
            return Err(Rejected::NonFiniteOdometry);
        }
        if self.newest_odom_ns.is_some_and(|t| stamp_ns <= t) {
            self.drops.stale_odometry = self.drops.stale_odometry.saturating_add(1);
            return Err(Rejected::StaleOdometry);
        }
        // Against the newest accepted reading (a refused one is never a reference).
        let previous = self.pending.back().or(self.last_applied_odom.as_ref());
        if let Some(&(t, from)) = previous
            && !self
                .limits
                .allows(&from, &pose_in_odom, stamp_ns.saturating_sub(t))
        {
            self.drops.implausible_odometry = self.drops.implausible_odometry.saturating_add(1);
            return Err(Rejected::ImplausibleOdometry);
        }
        self.newest_odom_ns = Some(stamp_ns);
        self.pending.push_back((stamp_ns, pose_in_odom));
        if self.pending.len() > MAX_PENDING_ODOMETRY
            && let Some((t, pose)) = self.pending.pop_front()
        {
            // Composing odometry cannot fail for finite poses; a failure would only lose
            // this one increment.
            if let Some((_, from)) = self.last_applied_odom {
                let _ = self.filter.predict_between(&from, &pose);
            }
            self.last_applied_odom = Some((t, pose));
        }
        Ok(())
    }

    /// The source started over (its stamps jumped back, e.g. a replay restarted): the
    /// belief stays, the stream's bookkeeping starts again from the next reading.
    pub fn restart_stream(&mut self) {
        self.last_applied_odom = None;
        self.pending.clear();
        self.newest_odom_ns = None;
        self.newest_plane_ns = None;
    }

    /// The plane stream started over, or the newest plane's stamp was bogus (far in the
    /// future): planes are taken again from the next one; odometry is kept.
    pub fn restart_planes(&mut self) {
        self.newest_plane_ns = None;
    }

    /// Whether every odometry reading up to `stamp_ns` has arrived (one at or after it
    /// has), so a plane at that stamp can be applied without missing motion.
    pub fn odometry_covers(&self, stamp_ns: u64) -> bool {
        self.newest_odom_ns.is_some_and(|t| t >= stamp_ns)
    }

    /// Whether a plane at `stamp_ns` would be dropped as stale.
    pub fn is_stale(&self, stamp_ns: u64) -> bool {
        self.newest_plane_ns.is_some_and(|t| stamp_ns < t)
    }

    /// Applies the queued odometry up to `stamp_ns`, then the plane, and extracts the pose.
    /// `Ok(Err(StalePlane))` (counted) when the plane is older than the newest applied.
    pub fn apply_plane(
        &mut self,
        stamp_ns: u64,
        plane: &PlaneView<'_>,
    ) -> Result<Result<Applied, Rejected>, GridError> {
        self.apply_planes(stamp_ns, std::slice::from_ref(plane))
    }

    /// [`Self::apply_plane`] with one plane per floor (or one for every floor), as
    /// [`MarkovFilter::correct_floors`] takes them.
    pub fn apply_planes(
        &mut self,
        stamp_ns: u64,
        planes: &[PlaneView<'_>],
    ) -> Result<Result<Applied, Rejected>, GridError> {
        if self.is_stale(stamp_ns) {
            self.drops.stale_planes = self.drops.stale_planes.saturating_add(1);
            return Ok(Err(Rejected::StalePlane));
        }
        self.advance_odometry(stamp_ns)?;
        self.filter.correct_floors(planes)?;
        let estimate = self.filter.extract()?;
        self.newest_plane_ns = Some(stamp_ns);
        Ok(Ok(Applied {
            estimate,
            odom: self.last_applied_odom,
        }))
    }

    /// Moves the belief with every queued reading stamped at or before `stamp_ns`.
    pub fn advance_odometry(&mut self, stamp_ns: u64) -> Result<(), GridError> {
        while let Some(&(t, pose)) = self.pending.front() {
            if t > stamp_ns {
                break;
            }
            self.pending.pop_front();
            if let Some((_, from)) = self.last_applied_odom {
                self.filter.predict_between(&from, &pose)?;
            }
            self.last_applied_odom = Some((t, pose));
        }
        Ok(())
    }

    /// Resets the belief to a Gaussian: the vehicle is there now, so motion received so
    /// far is not applied on top (the newest reading becomes the base of the next motion).
    pub fn set_pose(
        &mut self,
        pose_in_map: Pose2,
        covariance: [[f64; 3]; 3],
    ) -> Result<(), GridError> {
        self.filter.init_gaussian(pose_in_map, covariance)?;
        self.rebase_odometry();
        Ok(())
    }

    /// As [`Self::set_pose`], on floor `floor` only (None: every floor alike).
    pub fn set_pose_on(
        &mut self,
        floor: Option<usize>,
        pose_in_map: Pose2,
        covariance: [[f64; 3]; 3],
    ) -> Result<(), GridError> {
        match floor {
            None => self.filter.init_gaussian(pose_in_map, covariance)?,
            Some(f) => self
                .filter
                .init_gaussian_on_floor(f, pose_in_map, covariance)?,
        }
        self.rebase_odometry();
        Ok(())
    }

    /// Global re-localisation: a uniform belief (motion so far dropped, as for `set_pose`).
    pub fn relocalise(&mut self) -> Result<(), GridError> {
        self.filter.init_uniform()?;
        self.rebase_odometry();
        Ok(())
    }

    fn rebase_odometry(&mut self) {
        if let Some(newest) = self.pending.pop_back() {
            self.last_applied_odom = Some(newest);
        }
        self.pending.clear();
    }

    /// The current estimate (motion applied up to the last plane; queued readings wait).
    pub fn estimate(&mut self) -> Result<PoseEstimate, GridError> {
        self.filter.extract()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CpuBackend, ExtractParams, FilterParams, GridGeometry, KernelLimits, MotionNoise};

    fn filter() -> MarkovFilter {
        let geometry = GridGeometry {
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            cell_m: 0.5,
            nx: 40,
            ny: 32,
            ntheta: 12,
        };
        let params = FilterParams {
            geometry,
            noise: MotionNoise {
                alpha1: 0.05,
                alpha2: 0.002,
                alpha3: 0.05,
                alpha4: 0.005,
            },
            kernel: KernelLimits {
                theta: 5,
                y: 9,
                x: 9,
            },
            sensor_floor: 0.2,
            floor_evidence: 0.0,
            sensor_exponent: 1.0,
            confidence: crate::ConfidenceParams::OFF,
            extract: ExtractParams::default(),
            recovery: crate::RecoveryParams::OFF,
            exact_turns: false,
        };
        MarkovFilter::new(params, Box::new(CpuBackend::new(geometry).unwrap())).unwrap()
    }

    fn plane(seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..20 * 16)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect()
    }

    fn view(data: &[f32]) -> PlaneView<'_> {
        PlaneView {
            width: 20,
            height: 16,
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            cell_m: 1.0,
            data,
        }
    }

    /// The localiser equals the plain loop it replaces: odometry pairs up to each stamp,
    /// then the plane.
    #[test]
    fn matches_the_plain_loop_on_random_inputs() {
        let odom: Vec<(u64, Pose2)> = (0..60)
            .map(|i| {
                let t = i as f64 * 0.02;
                (
                    i * 20_000_000,
                    Pose2::new(5.0 + 2.0 * t, 6.0 + t * t, 0.3 * t),
                )
            })
            .collect();
        let planes: Vec<(u64, Vec<f32>)> =
            (0..12).map(|k| (k * 100_000_000, plane(k + 1))).collect();

        let mut reference = filter();
        reference
            .init_gaussian(
                Pose2::new(5.0, 6.0, 0.0),
                [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.03]],
            )
            .unwrap();
        let mut j = 0;
        let mut want = Vec::new();
        for (s, p) in &planes {
            while j + 1 < odom.len() && odom[j + 1].0 <= *s {
                reference
                    .predict_between(&odom[j].1, &odom[j + 1].1)
                    .unwrap();
                j += 1;
            }
            reference.correct(&view(p)).unwrap();
            want.push(reference.extract().unwrap());
        }

        let mut loc = Localiser::new(filter());
        loc.set_pose(
            Pose2::new(5.0, 6.0, 0.0),
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.03]],
        )
        .unwrap();
        let mut next = 0;
        for (s, p) in &planes {
            while next < odom.len() && odom[next].0 <= *s {
                loc.push_odometry(odom[next].0, odom[next].1).unwrap();
                next += 1;
            }
            assert!(loc.odometry_covers(*s));
            let got = loc.apply_plane(*s, &view(p)).unwrap().unwrap();
            let w = &want[planes.iter().position(|q| q.0 == *s).unwrap()];
            assert_eq!(got.estimate.pose_in_map, w.pose_in_map);
            assert_eq!(got.estimate.status, w.status);
        }
        assert_eq!(loc.drops(), Drops::default());
    }

    #[test]
    fn set_pose_drops_motion_received_before_it_and_the_backlog_is_bounded() {
        let mut loc = Localiser::new(filter());
        loc.push_odometry(0, Pose2::new(0.0, 0.0, 0.0)).unwrap();
        loc.push_odometry(10, Pose2::new(5.0, 0.0, 0.0)).unwrap();
        let cov = [[0.25, 0.0, 0.0], [0.0, 0.25, 0.0], [0.0, 0.0, 0.03]];
        loc.set_pose(Pose2::new(10.0, 8.0, 0.0), cov).unwrap();
        let p = plane(5);
        let flat = vec![1.0f32; p.len()];
        let got = loc.apply_plane(20, &view(&flat)).unwrap().unwrap();
        // The 5 m of motion before the request is not applied on top of it.
        assert!((got.estimate.pose_in_map.x_m - 10.0).abs() < 0.5, "{got:?}");
        for k in 0..(MAX_PENDING_ODOMETRY as u64 + 10) {
            loc.push_odometry(100 + k, Pose2::new(10.0, 8.0, 0.0))
                .unwrap();
        }
        assert_eq!(loc.pending.len(), MAX_PENDING_ODOMETRY);
        // A source that starts over is followed again from its next reading.
        loc.restart_stream();
        loc.push_odometry(0, Pose2::new(1.0, 1.0, 0.0)).unwrap();
        assert!(loc.apply_plane(0, &view(&flat)).unwrap().is_ok());
    }

    #[test]
    fn stale_and_bad_inputs_are_counted_and_leave_the_belief_alone() {
        let mut loc = Localiser::new(filter());
        loc.push_odometry(100, Pose2::new(1.0, 1.0, 0.0)).unwrap();
        assert_eq!(
            loc.push_odometry(100, Pose2::new(1.0, 1.0, 0.0)),
            Err(Rejected::StaleOdometry)
        );
        assert_eq!(
            loc.push_odometry(200, Pose2::new(f64::NAN, 1.0, 0.0)),
            Err(Rejected::NonFiniteOdometry)
        );
        assert!(!loc.odometry_covers(150));
        let p = plane(3);
        loc.apply_plane(500, &view(&p)).unwrap().unwrap();
        let before = loc.filter_mut().belief().unwrap();
        assert_eq!(
            loc.apply_plane(400, &view(&p)).unwrap().unwrap_err(),
            Rejected::StalePlane
        );
        assert_eq!(loc.filter_mut().belief().unwrap(), before);
        // A plane at the same stamp as the newest is not stale (two cameras, one instant).
        assert!(!loc.is_stale(500));
        let d = loc.drops();
        assert_eq!(
            (d.stale_planes, d.stale_odometry, d.non_finite_odometry),
            (1, 1, 1)
        );
        assert_eq!(d.total(), 3);
    }

    #[test]
    fn huge_and_impossible_odometry_is_refused_and_never_a_reference() {
        let mut loc = Localiser::with_limits(filter(), OdometryLimits::new(30.0, 3.0));
        let s = 1_000_000_000u64;
        loc.push_odometry(s, Pose2::new(1.0, 1.0, 0.0)).unwrap();
        // Finite but huge: refused before any arithmetic can overflow.
        for v in [1.7e308, -1.7e308, 1e8] {
            assert_eq!(
                loc.push_odometry(2 * s, Pose2::new(v, 1.0, 0.0)),
                Err(Rejected::NonFiniteOdometry)
            );
        }
        // 100 m in 20 ms, and a half turn in 20 ms.
        let step = 20_000_000;
        assert_eq!(
            loc.push_odometry(s + step, Pose2::new(101.0, 1.0, 0.0)),
            Err(Rejected::ImplausibleOdometry)
        );
        assert_eq!(
            loc.push_odometry(s + 2 * step, Pose2::new(1.0, 1.0, 3.0)),
            Err(Rejected::ImplausibleOdometry)
        );
        // The next real reading is compared with the last accepted one, not the refused.
        loc.push_odometry(s + 3 * step, Pose2::new(1.5, 1.0, 0.05))
            .unwrap();
        let p = plane(5);
        let applied = loc.apply_plane(s + 3 * step, &view(&p)).unwrap().unwrap();
        assert!(applied.estimate.pose_in_map.x_m.is_finite());
        let d = loc.drops();
        assert_eq!((d.non_finite_odometry, d.implausible_odometry), (3, 2));
        assert_eq!(d.rejected(), 5);
        // A long pause makes a long way plausible.
        loc.push_odometry(s + 3 * step + 10 * s, Pose2::new(200.0, 1.0, 0.0))
            .unwrap();
        // Counters saturate.
        let mut d = Drops {
            stale_planes: u64::MAX,
            ..Drops::default()
        };
        d.stale_odometry = 5;
        assert_eq!(d.total(), u64::MAX);
    }
}
