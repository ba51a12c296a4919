//! The markov-grid's logic without its ports: what to do with each odometry reading,
//! likelihood plane and control request, and what to publish. The process shell
//! (`main.rs`) receives from and sends to iceoryx2; this core is tested in-process.

use crate::convert;
use anyhow::{Context, Result};
use dmloc_config::Config;
use dmloc_grid::{GridError, Localiser, PlaneView, Pose2, Rejected};
use dmloc_msgs::{
    ControlKind, ControlRequest, ControlResponse, Header, LikelihoodHeader, Odometry, PoseEstimate,
    Stamped,
};
use dmloc_runtime::{LogLimiter, WarmStart};
use std::time::Duration;
use tracing::{info, warn};

/// What a held plane asks of the shell.
#[derive(Debug)]
// Returned once per plane and matched at once: boxing would allocate per pose.
#[allow(clippy::large_enum_variant)]
pub enum PlaneStep {
    /// Keep it: the odometry up to its stamp may still come (within `grid.odometry_wait_ms`).
    Wait,
    /// Done with it; publish this pose, if any.
    Done(Option<PoseEstimate>),
}

/// The grid's state between inputs.
pub struct GridNode {
    loc: Localiser,
    cfg: Config,
    /// Whether the belief holds a pose (set, resumed or localised) rather than "unknown".
    known: bool,
    /// `seq` of the next published pose.
    seq: u64,
    last_estimate: PoseEstimate,
    last_plane_seq: Option<u64>,
    /// Inputs lost on the way (seq gaps) or refused before the localiser saw them.
    gaps: u64,
    /// Inputs refused before the localiser saw them (its own counters hold the rest).
    rejected: u64,
    /// The newest odometry stamp when the last wait for odometry timed out.
    odom_stalled_at: Option<u64>,
    odom_wait: Duration,
    odometry_log: LogLimiter,
    plane_log: LogLimiter,
    stale_log: LogLimiter,
}

impl GridNode {
    /// A node over `loc`, whose belief is already initialised (`known` as
    /// [`initial_belief`] says); poses are numbered from `first_seq`.
    pub fn new(mut loc: Localiser, cfg: Config, known: bool, first_seq: u64) -> Result<Self> {
        // What a status request answers before the first plane.
        let last_estimate = estimate_now(&mut loc, known, &PoseEstimate::default())?;
        let odom_wait = Duration::from_millis(cfg.grid.odometry_wait_ms);
        Ok(Self {
            loc,
            cfg,
            known,
            seq: first_seq,
            last_estimate,
            last_plane_seq: None,
            gaps: 0,
            rejected: 0,
            odom_stalled_at: None,
            odom_wait,
            odometry_log: LogLimiter::default(),
            plane_log: LogLimiter::default(),
            stale_log: LogLimiter::default(),
        })
    }

    /// How long a plane waits for its odometry.
    pub fn odom_wait(&self) -> Duration {
        self.odom_wait
    }

    /// The last published (or answered) estimate.
    pub fn last_estimate(&self) -> &PoseEstimate {
        &self.last_estimate
    }

    /// Poses published so far plus the first seq.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Whether the belief holds a pose.
    pub fn known(&self) -> bool {
        self.known
    }

    /// Inputs lost or unusable, all counted.
    pub fn drops(&self) -> u64 {
        self.loc.drops().total().saturating_add(self.gaps)
    }

    /// Inputs refused as malformed or foreign, all counted.
    pub fn rejected(&self) -> u64 {
        self.loc.drops().rejected().saturating_add(self.rejected)
    }

    /// The localiser, for the belief marginal.
    pub fn localiser_mut(&mut self) -> &mut Localiser {
        &mut self.loc
    }

    /// A sample the shell refused before looking at it (a second publisher).
    pub fn refuse_foreign(&mut self) {
        self.rejected = self.rejected.saturating_add(1);
    }

    /// One odometry reading: checked, then queued for the next plane; a source that
    /// started over (stamps jumped back) is followed from here.
    pub fn on_odometry(&mut self, o: &Odometry) {
        if self
            .loc
            .newest_odom_ns()
            .is_some_and(|t| o.header.stamp_ns.saturating_add(STREAM_RESTART_NS) < t)
        {
            if let Some(more) = self.odometry_log.allow() {
                warn!(
                    stamp_ns = o.header.stamp_ns,
                    "odometry stamps jumped back: the source restarted, following it from here ({more} more since the last report)"
                );
            }
            self.loc.restart_stream();
            self.last_plane_seq = None;
        }
        let valid = o.validate();
        let rejected_why = match &valid {
            Err(e) => Some(e.to_string()),
            Ok(()) => self
                .loc
                .push_odometry(o.header.stamp_ns, o.pose_in_odom.into())
                .err()
                .map(|r| format!("{r:?} at stamp {} ns", o.header.stamp_ns)),
        };
        if let Some(why) = rejected_why {
            if let Some(more) = self.odometry_log.allow() {
                warn!(
                    seq = o.header.seq,
                    "odometry refused: {why} ({more} more refused since the last report)"
                );
            }
            if valid.is_err() {
                // Refused before the localiser saw it, so not in its counters.
                self.gaps = self.gaps.saturating_add(1);
                self.rejected = self.rejected.saturating_add(1);
            }
        }
    }

    /// One control request: the answer, and the pose to publish at once when the belief
    /// changed (so clients and a warm restart see it).
    pub fn on_control(
        &mut self,
        req: &ControlRequest,
    ) -> Result<(Option<PoseEstimate>, ControlResponse)> {
        let (ok, message) = match handle_control(&mut self.loc, &self.cfg, req) {
            Ok(m) => (true, m),
            Err(e) => (false, format!("{e:#}")),
        };
        let mut publish = None;
        if ok && !matches!(req.kind(), Ok(ControlKind::Status)) {
            self.known = matches!(req.kind(), Ok(ControlKind::SetPose));
            let mut est = estimate_now(&mut self.loc, self.known, &self.last_estimate)?;
            est.header = Header {
                seq: self.seq,
                ..self.last_estimate.header
            };
            self.seq = self.seq.saturating_add(1);
            self.last_estimate = est;
            publish = Some(est);
        }
        let response = ControlResponse::new(
            Header::derived(req.header.seq, req.header.stamp_ns, &req.header),
            ok,
            &self.last_estimate,
            &message,
        );
        info!(kind = ?req.kind(), ok, "control: {message}");
        Ok((publish, response))
    }

    /// The plane `h` + `data`, held for `waited` so far: wait for its odometry (bounded;
    /// no wait for a vehicle without odometry, nor while the odometry is stalled), then
    /// check it and apply it. Malformed, stale and unusable planes are counted, logged at
    /// a limited rate and dropped.
    pub fn on_plane(
        &mut self,
        h: &LikelihoodHeader,
        data: &[f32],
        waited: Duration,
    ) -> Result<PlaneStep> {
        let loc = &mut self.loc;
        let stamp_ns = h.header.stamp_ns;
        let waiting = loc.newest_odom_ns().is_some()
            && loc.newest_odom_ns() != self.odom_stalled_at
            && !loc.odometry_covers(stamp_ns)
            && waited < self.odom_wait;
        if waiting {
            return Ok(PlaneStep::Wait);
        }
        self.odom_stalled_at = (!loc.odometry_covers(stamp_ns))
            .then(|| loc.newest_odom_ns())
            .flatten();
        // Planes lost on the way show up as gaps in seq (a restarted inference starts
        // again at 0).
        if let Some(last) = self.last_plane_seq
            && h.header.seq > last
        {
            self.gaps = self.gaps.saturating_add(h.header.seq - last - 1);
        }
        self.last_plane_seq = Some(h.header.seq);
        // Shared memory is input: geometry and every likelihood are checked first.
        if let Err(e) = h
            .validate(data.len())
            .and_then(|()| dmloc_msgs::check_likelihoods(data))
        {
            self.refuse_plane(h.header.seq, &e.to_string());
            return Ok(PlaneStep::Done(None));
        }
        // Far older than the newest applied plane: the source started over, or that
        // newest one was stamped in the future. Either way, follow the stream from here
        // rather than drop every plane from now on.
        if loc
            .newest_plane_ns()
            .is_some_and(|t| stamp_ns.saturating_add(STREAM_RESTART_NS) < t)
        {
            if let Some(more) = self.plane_log.allow() {
                warn!(
                    stamp_ns,
                    "likelihood stamps jumped back: following the planes from here ({more} more since the last report)"
                );
            }
            loc.restart_planes();
        }
        let floors = loc.filter().floors().count;
        let planes = h.planes() as usize;
        if planes != 1 && planes != floors {
            self.refuse_plane(
                h.header.seq,
                &format!(
                    "{planes} planes in one sample, the belief has {floors} floors (map.floors): one plane, or one per floor"
                ),
            );
            return Ok(PlaneStep::Done(None));
        }
        let views: Vec<PlaneView<'_>> = data
            .chunks(h.cell_count().max(1))
            .map(|plane| PlaneView {
                width: h.width as usize,
                height: h.height as usize,
                origin_x_m: h.origin_x_m,
                origin_y_m: h.origin_y_m,
                cell_m: h.cell_m,
                data: plane,
            })
            .collect();
        let relocalisations = loc.filter().relocalisations();
        let outcome = match loc.apply_planes(stamp_ns, &views) {
            Ok(o) => o,
            // A plane the grid cannot use is the sender's fault: refuse it and go on.
            Err(GridError::Plane(why)) => {
                self.refuse_plane(h.header.seq, &why);
                return Ok(PlaneStep::Done(None));
            }
            Err(e) => return Err(e.into()),
        };
        let applied = match outcome {
            Ok(a) => a,
            Err(Rejected::StalePlane) => {
                if let Some(more) = self.stale_log.allow() {
                    warn!(
                        seq = h.header.seq,
                        "likelihood plane older than the newest applied: dropped ({more} more since the last report)"
                    );
                }
                return Ok(PlaneStep::Done(None));
            }
            Err(other) => {
                if let Some(more) = self.plane_log.allow() {
                    warn!("plane not applied: {other:?} ({more} more since the last report)");
                }
                return Ok(PlaneStep::Done(None));
            }
        };
        self.known = true;
        if loc.filter().relocalisations() > relocalisations {
            let p = applied.estimate.pose_in_map;
            info!(
                seq = h.header.seq,
                "relocalised: the global belief explained the planes better; now at ({:.1}, {:.1}) m on floor {}",
                p.x_m,
                p.y_m,
                applied.estimate.floor
            );
        }
        let mut est = convert::estimate(&applied.estimate, self.known);
        est.header = Header::derived(self.seq, stamp_ns, &h.header);
        if let Some((odom_ns, odom_pose)) = applied.odom {
            est.odom_age_ns = stamp_ns.saturating_sub(odom_ns);
            let p = applied.estimate.pose_in_map;
            let m2o = p.compose(&odom_pose.between(&Pose2::default()));
            est.map_to_odom = m2o.into();
        }
        est.inputs_dropped = self.drops();
        est.inputs_rejected = self.rejected();
        self.last_estimate = est;
        self.seq = self.seq.saturating_add(1);
        Ok(PlaneStep::Done(Some(est)))
    }

    fn refuse_plane(&mut self, seq: u64, why: &str) {
        if let Some(more) = self.plane_log.allow() {
            warn!(
                seq,
                "refusing a likelihood plane: {why} ({more} more refused since the last report)"
            );
        }
        self.gaps = self.gaps.saturating_add(1);
        self.rejected = self.rejected.saturating_add(1);
    }
}

/// Sets up the belief: a warm start (the last published pose, widened a little; global
/// localisation if that pose was not known), else `grid.initial_pose`, else a uniform
/// belief. True when the belief holds a pose.
pub fn initial_belief(loc: &mut Localiser, cfg: &Config, warm: Option<&WarmStart>) -> Result<bool> {
    if let Some(w) = warm.filter(|w| !w.is_known()) {
        loc.relocalise()?;
        info!(
            seq = w.seq,
            "warm start: the last published pose was not known: global localisation"
        );
        return Ok(false);
    }
    if let Some(w) = warm {
        let [x, y, yaw] = w.pose_in_map;
        // The published covariance, widened by a cell and a heading bin so that a very
        // sure pose still gives a volume that can move.
        let g = cfg.geometry();
        let mut cov = convert::matrix(&w.covariance);
        cov[0][0] += g.cell_m * g.cell_m;
        cov[1][1] += g.cell_m * g.cell_m;
        cov[2][2] += g.theta_step_rad() * g.theta_step_rad();
        let pose = Pose2::new(x, y, yaw);
        // The floor it was known to be on, if this map has it; else every floor.
        let floor = w.floor.map(|f| f as usize).filter(|&f| f < cfg.map.floors);
        if loc.set_pose_on(floor, pose, cov).is_err() {
            // Not positive definite (a hand-edited argument): the configured spread.
            loc.set_pose_on(floor, pose, cfg.grid.initial_covariance())?;
        }
        info!(
            x_m = x,
            y_m = y,
            yaw_rad = yaw,
            floor = ?floor,
            seq = w.seq,
            stamp_ns = w.stamp_ns,
            "resuming from the last published pose"
        );
        return Ok(true);
    }
    if let Some([x, y, yaw]) = cfg.grid.initial_pose {
        let pose = Pose2::new(x, y, yaw);
        match cfg.grid.initial_floor {
            Some(f) => loc.set_pose_on(Some(f), pose, cfg.grid.initial_covariance()),
            None => loc.set_pose(pose, cfg.grid.initial_covariance()),
        }
        .context("grid.initial_pose")?;
        info!(
            x_m = x,
            y_m = y,
            yaw_rad = yaw,
            floor = ?cfg.grid.initial_floor,
            "start from grid.initial_pose"
        );
        return Ok(true);
    }
    loc.relocalise()?;
    info!("no initial pose: global localisation (uniform belief)");
    Ok(false)
}

/// Applies one control request; the message says what was done.
pub fn handle_control(loc: &mut Localiser, cfg: &Config, req: &ControlRequest) -> Result<String> {
    req.check_version()?;
    match req.kind()? {
        ControlKind::SetPose => {
            let p = req.pose_in_map;
            if !p.is_finite() {
                anyhow::bail!("set_pose: pose_in_map {p:?} is not finite");
            }
            let g = cfg.geometry();
            let (w, h) = g.extent_m();
            if !((g.origin_x_m..=g.origin_x_m + w).contains(&p.x_m)
                && (g.origin_y_m..=g.origin_y_m + h).contains(&p.y_m))
            {
                anyhow::bail!("set_pose: ({}, {}) is outside the map", p.x_m, p.y_m);
            }
            // An all-zero covariance means "the configured spread".
            let cov = if req.covariance.iter().all(|v| *v == 0.0) {
                cfg.grid.initial_covariance()
            } else {
                convert::matrix(&req.covariance)
            };
            let floors = cfg.map.floors;
            let on = if req.floor == dmloc_msgs::ANY_FLOOR {
                None
            } else if (req.floor as usize) < floors {
                Some(req.floor as usize)
            } else {
                anyhow::bail!(
                    "set_pose: floor {}: the map has {floors} (map.floors)",
                    req.floor
                );
            };
            loc.set_pose_on(on, p.into(), cov)
                .context("set_pose: the covariance must be symmetric positive definite")?;
            let floor = on.map_or_else(|| "any floor".to_string(), |f| format!("floor {f}"));
            Ok(format!(
                "pose set to ({:.2}, {:.2}, {:.3}) on {floor}",
                p.x_m, p.y_m, p.yaw_rad
            ))
        }
        ControlKind::Relocalise => {
            loc.relocalise()?;
            Ok("global re-localisation: the belief is uniform".into())
        }
        ControlKind::Status => Ok("status".into()),
    }
}

/// The estimate after a control request (no new plane): stamp and source of the last.
pub fn estimate_now(loc: &mut Localiser, known: bool, last: &PoseEstimate) -> Result<PoseEstimate> {
    let e = loc.estimate()?;
    let mut est = convert::estimate(&e, known);
    est.header = last.header;
    est.inputs_dropped = last.inputs_dropped;
    Ok(est)
}

/// Odometry stamps going back by more than this mean the source started over.
pub const STREAM_RESTART_NS: u64 = 1_000_000_000;

#[cfg(test)]
mod tests {
    use super::*;
    use dmloc_grid::{CpuBackend, MarkovFilter, OdometryLimits};
    use dmloc_msgs::PoseStatus;

    /// A 20 m × 20 m map of 0.5 m cells, 8 headings, the CPU backend; odometry waits 50 ms.
    fn node_with(initial_pose: Option<[f64; 3]>) -> GridNode {
        let mut text = String::from(
            "[map]\nsize_cells = [40, 40]\ntheta_bins = 8\ncell_m = 0.5\n[motion]\nkernel = [3, 5, 5]\n\
             [grid]\nbackend = \"cpu\"\nodometry_wait_ms = 50\n",
        );
        if let Some([x, y, t]) = initial_pose {
            text += &format!("initial_pose = [{x}, {y}, {t}]\n");
        }
        let cfg = Config::from_toml_str(&text, "test").unwrap();
        let params = cfg.filter_params();
        let backend = CpuBackend::new(params.geometry).unwrap();
        let filter = MarkovFilter::new(params, Box::new(backend)).unwrap();
        let mut loc = Localiser::with_limits(
            filter,
            OdometryLimits::new(cfg.grid.max_speed_mps, cfg.grid.max_yaw_rate_radps),
        );
        let known = initial_belief(&mut loc, &cfg, None).unwrap();
        GridNode::new(loc, cfg, known, 0).unwrap()
    }

    fn odom(seq: u64, stamp_ms: u64, x: f64) -> Odometry {
        Odometry::new(
            Header::new(seq, stamp_ms * 1_000_000),
            dmloc_msgs::Pose2::new(x, 0.0, 0.0),
        )
    }

    /// A 20 × 20 plane of 1 m cells over the map with a peak at (10.5 m, 10.5 m).
    fn plane(seq: u64, stamp_ms: u64) -> (LikelihoodHeader, Vec<f32>) {
        let h = LikelihoodHeader {
            header: Header::new(seq, stamp_ms * 1_000_000),
            width: 20,
            height: 20,
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            cell_m: 1.0,
            frames_dropped: 0,
            frames_rejected: 0,
            plane_count: 1,
            _pad: 0,
        };
        let data = (0..400)
            .map(|k| if k == 10 * 20 + 10 { 1.0 } else { 0.05 })
            .collect();
        (h, data)
    }

    fn done(step: PlaneStep) -> Option<PoseEstimate> {
        match step {
            PlaneStep::Done(e) => e,
            PlaneStep::Wait => panic!("the plane was held"),
        }
    }

    #[test]
    fn nan_odometry_is_refused_and_counted_and_the_stream_goes_on() {
        let mut n = node_with(Some([10.0, 10.0, 0.0]));
        n.on_odometry(&odom(0, 0, 10.0));
        n.on_odometry(&odom(1, 20, f64::NAN));
        n.on_odometry(&odom(2, 40, 10.01));
        assert_eq!((n.drops(), n.rejected()), (1, 1));
        let (h, d) = plane(0, 40);
        let est = done(n.on_plane(&h, &d, Duration::ZERO).unwrap()).unwrap();
        assert!(est.pose_in_map.is_finite());
        assert_eq!(est.inputs_dropped, 1);
        assert_eq!(est.header.source_seq, 0);
    }

    #[test]
    fn a_plane_waits_for_its_odometry_but_not_forever_nor_again_while_it_is_stalled() {
        let mut n = node_with(Some([10.0, 10.0, 0.0]));
        n.on_odometry(&odom(0, 0, 10.0));
        n.on_odometry(&odom(1, 100, 10.1));
        let (h, d) = plane(0, 200);
        // Odometry only up to 100 ms: held while the wait lasts.
        assert!(matches!(
            n.on_plane(&h, &d, Duration::from_millis(10)).unwrap(),
            PlaneStep::Wait
        ));
        // The wait is over: applied without it.
        assert!(done(n.on_plane(&h, &d, n.odom_wait()).unwrap()).is_some());
        // Nothing new since: the next plane does not wait again.
        let (h, d) = plane(1, 300);
        assert!(done(n.on_plane(&h, &d, Duration::ZERO).unwrap()).is_some());
        // Odometry resumed past the next plane: no wait either.
        n.on_odometry(&odom(2, 500, 10.2));
        let (h, d) = plane(2, 400);
        assert!(done(n.on_plane(&h, &d, Duration::ZERO).unwrap()).is_some());
    }

    #[test]
    fn stale_malformed_and_lost_planes_are_counted_not_applied() {
        let mut n = node_with(Some([10.0, 10.0, 0.0]));
        let (h, d) = plane(0, 200);
        let first = done(n.on_plane(&h, &d, Duration::ZERO).unwrap()).unwrap();
        assert_eq!(first.header.seq, 0);
        // Older than the newest applied (within a second): dropped.
        let (h, d) = plane(1, 150);
        assert!(done(n.on_plane(&h, &d, Duration::ZERO).unwrap()).is_none());
        // Header and payload disagree: refused.
        let (h, d) = plane(2, 250);
        assert!(done(n.on_plane(&h, &d[..10], Duration::ZERO).unwrap()).is_none());
        // A NaN likelihood: refused.
        let (h, mut d) = plane(3, 260);
        d[5] = f32::NAN;
        assert!(done(n.on_plane(&h, &d, Duration::ZERO).unwrap()).is_none());
        // Seq 4 and 5 never came.
        let (h, d) = plane(6, 300);
        let est = done(n.on_plane(&h, &d, Duration::ZERO).unwrap()).unwrap();
        assert_eq!(est.header.seq, 1, "poses are numbered without gaps");
        assert_eq!(est.inputs_rejected, 2, "{est:?}");
        // Stale 1, malformed 2 and 3, lost 4 and 5.
        assert_eq!(est.inputs_dropped, 5, "{est:?}");
    }

    #[test]
    fn control_sets_the_pose_relocalises_and_answers_status() {
        let mut n = node_with(None);
        assert!(!n.known());
        let req = |kind: ControlKind, x: f64, y: f64| {
            let mut r = ControlRequest::status(Header::new(7, 9));
            r.kind = kind.code();
            r.pose_in_map = dmloc_msgs::Pose2::new(x, y, 0.5);
            r
        };
        let (publish, answer) = n.on_control(&req(ControlKind::SetPose, 5.0, 15.0)).unwrap();
        let est = publish.expect("a set pose is published at once");
        assert!(answer.is_ok() && n.known());
        assert!(
            (est.pose_in_map.x_m - 5.0).abs() < 0.5 && (est.pose_in_map.y_m - 15.0).abs() < 0.5
        );
        assert_eq!(est.status(), Ok(PoseStatus::Ok));
        assert_eq!(answer.header.source_seq, 7);
        // Outside the map: refused, nothing published, the belief unchanged.
        let (publish, answer) = n.on_control(&req(ControlKind::SetPose, 50.0, 5.0)).unwrap();
        assert!(publish.is_none() && !answer.is_ok());
        assert!(
            answer.message().contains("outside the map"),
            "{}",
            answer.message()
        );
        // Status: answered, not published.
        let (publish, answer) = n.on_control(&req(ControlKind::Status, 0.0, 0.0)).unwrap();
        assert!(publish.is_none() && answer.is_ok());
        assert!((answer.pose_in_map.x_m - 5.0).abs() < 0.5);
        // Relocalise: uniform again, "unknown".
        let (publish, _) = n
            .on_control(&req(ControlKind::Relocalise, 0.0, 0.0))
            .unwrap();
        let est = publish.unwrap();
        assert_eq!(est.status(), Ok(PoseStatus::Unknown));
        assert!((est.entropy_nats - (8.0f64 * 40.0 * 40.0).ln()).abs() < 1e-3);
        assert_eq!(est.header.seq, 1, "seq counts published poses");
    }

    #[test]
    fn a_warm_start_resumes_there_and_an_unknown_one_localises_globally() {
        let cfg = Config::from_toml_str(
            "[map]\nsize_cells = [40, 40]\ntheta_bins = 8\ncell_m = 0.5\n[motion]\nkernel = [3, 5, 5]\n[grid]\nbackend = \"cpu\"\n",
            "test",
        )
        .unwrap();
        let fresh = || {
            let params = cfg.filter_params();
            let filter =
                MarkovFilter::new(params, Box::new(CpuBackend::new(params.geometry).unwrap()))
                    .unwrap();
            Localiser::with_limits(filter, OdometryLimits::new(30.0, 3.0))
        };
        let mut last = PoseEstimate {
            pose_in_map: dmloc_msgs::Pose2::new(15.0, 4.0, 1.0),
            status: PoseStatus::Ok.code(),
            covariance: [0.04, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0, 0.0, 0.01],
            ..PoseEstimate::default()
        };
        last.header.seq = 41;
        let warm = WarmStart::from_pose(&last);
        let mut loc = fresh();
        assert!(initial_belief(&mut loc, &cfg, Some(&warm)).unwrap());
        let e = loc.estimate().unwrap();
        assert!((e.pose_in_map.x_m - 15.0).abs() < 0.5 && (e.pose_in_map.y_m - 4.0).abs() < 0.5);
        // The last pose was "lost": no pose to resume, so a uniform belief.
        last.status = PoseStatus::Lost.code();
        let mut loc = fresh();
        assert!(!initial_belief(&mut loc, &cfg, Some(&WarmStart::from_pose(&last))).unwrap());
        let e = loc.estimate().unwrap();
        assert!((e.entropy_nats - (8.0f64 * 40.0 * 40.0).ln()).abs() < 1e-3);
    }
}
