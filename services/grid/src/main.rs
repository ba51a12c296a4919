//! markov-grid: owns the belief volume. Applies odometry up to each likelihood plane's
//! stamp, then the plane; publishes the pose (and, for viewers, the belief's xy
//! marginal); answers control requests (set pose, re-localise, status). Started with
//! `--warm-start`, it resumes from the last published pose instead of from scratch.

mod convert;

use anyhow::{Context, Result, anyhow};
use clap::Parser;
use dmloc_config::{Backend, Config};
use dmloc_grid::{GridError, Localiser, MarkovFilter, OdometryLimits, PlaneView, Pose2, Rejected};
use dmloc_grid_wgpu::{BackendChoice, open_volume};
use dmloc_msgs::iceoryx2::identifiers::UniquePublisherId;
use dmloc_msgs::iceoryx2::prelude::WaitSetBuilder;
use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_msgs::{
    BeliefHeader, ControlKind, ControlRequest, ControlResponse, Header, LikelihoodHeader,
    PoseEstimate, Stamped, Topic, open_belief, open_control, open_events, open_likelihood,
    open_odometry, open_pose,
};
use dmloc_runtime::{
    Admit, LogLimiter, SourcePin, Wake, WarmStart, init_logging, load_config,
    refuse_second_instance, start_node,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tracing::{info, warn};

#[derive(Parser, Debug)]
#[command(
    name = "dmloc-markov-grid",
    about = "markov-grid: odometry and likelihood planes in, pose out, on the dmloc topics"
)]
struct Cli {
    /// Config file (default: the embedded demo configuration).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Resume from a published pose: `seq,stamp_ns,x,y,yaw,` + 9 covariance values (the
    /// supervisor passes the last pose it saw when it restarts the grid).
    #[arg(long, value_parser = WarmStart::parse, allow_hyphen_values = true)]
    warm_start: Option<WarmStart>,
}

fn main() -> std::process::ExitCode {
    quiet_display_probe();
    init_logging();
    // `{:#}` keeps anyhow's chain of causes on one line.
    dmloc_runtime::exit_code(run(&Cli::parse()).map_err(|e| format!("{e:#}")))
}

/// The GPU probe (wgpu's instance) asks libwayland for a display, and libwayland prints
/// "error: XDG_RUNTIME_DIR is invalid or not set in the environment." when there is no
/// runtime directory (root shells, containers, a system unit) although the grid needs no
/// display. A random absolute path that does not exist makes that probe fail quietly;
/// nothing else in the grid uses the variable.
#[allow(unsafe_code)] // set_var before any thread exists (see the SAFETY comment)
fn quiet_display_probe() {
    let set =
        std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_absolute());
    if !set {
        let none = std::env::temp_dir().join(format!(
            "dmloc-no-runtime-dir-{:016x}",
            dmloc_config::random_u64()
        ));
        // SAFETY: the first thing main does, while the process has a single thread, so
        // nothing reads the environment concurrently.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", none) };
    }
}

/// The largest pose file read (one line of 15 numbers).
const POSE_FILE_MAX_BYTES: u64 = 4096;

/// The pose saved in `grid.pose_file` by an earlier run, if any, readable and inside
/// the map.
fn saved_pose(cfg: &Config) -> Option<WarmStart> {
    let path = cfg.grid.pose_file.as_ref()?;
    // Size-limited, regular files only: a FIFO or a device there cannot hang the start.
    let text = match dmloc_config::read_limited(path, POSE_FILE_MAX_BYTES) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return None,
        Err(e) => {
            warn!(
                "grid.pose_file {}: {e}: not resuming from it",
                path.display()
            );
            return None;
        }
    };
    match WarmStart::parse(text.trim()).and_then(|w| w.check(cfg).map(|()| w)) {
        Ok(w) => Some(w),
        Err(e) => {
            warn!(
                "grid.pose_file {}: {e}: not resuming from it",
                path.display()
            );
            None
        }
    }
}

/// Saves the pose for the next start: a new file beside it renamed over it, so a crash
/// mid-write leaves the previous pose; only ever replaces a regular file.
fn save_pose(path: &std::path::Path, pose: &PoseEstimate) -> std::io::Result<()> {
    dmloc_config::write_replacing(path, WarmStart::from_pose(pose).to_arg().as_bytes())
}

/// [`save_pose`], failures logged: the first of a run, then one a minute at most (the
/// grid goes on without saving).
fn save_pose_logged(path: &std::path::Path, pose: &PoseEstimate, log: &mut LogLimiter) {
    if let Err(e) = save_pose(path, pose)
        && let Some(more) = log.allow()
    {
        warn!(
            "grid.pose_file {}: {e}: the pose is not saved ({more} more failures since the last report)",
            path.display()
        );
    }
}

fn initial_belief(loc: &mut Localiser, cfg: &Config, warm: Option<&WarmStart>) -> Result<bool> {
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
        if loc.set_pose(pose, cov).is_err() {
            // Not positive definite (a hand-edited argument): the configured spread.
            loc.set_pose(pose, cfg.grid.initial_covariance())?;
        }
        info!(
            x_m = x,
            y_m = y,
            yaw_rad = yaw,
            seq = w.seq,
            stamp_ns = w.stamp_ns,
            "resuming from the last published pose"
        );
        return Ok(true);
    }
    if let Some([x, y, yaw]) = cfg.grid.initial_pose {
        loc.set_pose(Pose2::new(x, y, yaw), cfg.grid.initial_covariance())
            .context("grid.initial_pose")?;
        info!(
            x_m = x,
            y_m = y,
            yaw_rad = yaw,
            "start from grid.initial_pose"
        );
        return Ok(true);
    }
    loc.relocalise()?;
    info!("no initial pose: global localisation (uniform belief)");
    Ok(false)
}

fn run(cli: &Cli) -> Result<()> {
    let cfg = load_config(cli.config.as_deref())?;
    let params = cfg.filter_params();
    let geom = params.geometry;
    let choice = match cfg.grid.backend {
        Backend::Auto => BackendChoice::Auto,
        Backend::Wgpu => BackendChoice::Wgpu,
        Backend::Cpu => BackendChoice::Cpu,
    };
    let (backend, _ctx) = open_volume(choice, &params).context("grid.backend")?;
    let filter = MarkovFilter::new(params, backend)?;
    info!(
        backend = filter.backend_name(),
        "belief volume {} × {} × {}", geom.ntheta, geom.ny, geom.nx
    );
    let mut loc = Localiser::with_limits(
        filter,
        OdometryLimits::new(cfg.grid.max_speed_mps, cfg.grid.max_yaw_rate_radps),
    );
    // A supervisor's hand-over first, else what the last run saved; either only if it
    // lies in the map.
    let handed = cli.warm_start.filter(|w| match w.check(&cfg) {
        Ok(()) => true,
        Err(e) => {
            warn!("--warm-start: {e}: not resuming from it");
            false
        }
    });
    let warm = handed.or_else(|| saved_pose(&cfg));
    let mut known = initial_belief(&mut loc, &cfg, warm.as_ref())?;

    let (node, topics) = start_node("dmloc-markov-grid", &cfg)?;
    let pose_service = open_pose(&node, &topics)?;
    refuse_second_instance(
        "markov-grid",
        pose_service.name(),
        pose_service
            .service()
            .dynamic_config()
            .number_of_publishers(),
    )?;
    let down = cfg.grid.belief_downsample;
    let (bw, bh) = (geom.nx.div_ceil(down), geom.ny.div_ceil(down));
    let belief_service = open_belief(&node, &topics, bw * bh)?;
    let planes = open_likelihood(&node, &topics, geom.plane_len())?;
    let plane_sub = planes.subscriber()?;
    let odom_service = open_odometry(&node, &topics)?;
    let odom_sub = odom_service.subscriber()?;
    // Each input stream is taken from one publisher at a time (see `SourcePin`).
    let mut odom_source = Pinned::new("odometry");
    let mut plane_source = Pinned::new("likelihood plane");
    let control = open_control(&node, &topics)?.server()?;
    let pose_pub = pose_service.publisher()?;
    let belief_pub = belief_service.publisher()?;
    let pose_events = open_events(&node, &topics, Topic::Pose)?.notifier()?;
    let plane_listener = open_events(&node, &topics, Topic::Likelihood)?.listener()?;
    let odom_listener = open_events(&node, &topics, Topic::Odometry)?.listener()?;
    let control_listener = open_events(&node, &topics, Topic::Control)?.listener()?;
    let waitset = WaitSetBuilder::new()
        .create()
        .map_err(|e| anyhow!("creating a waitset: {e:?}"))?;
    let mut _guards = Vec::new();
    for l in [&plane_listener, &odom_listener, &control_listener] {
        _guards.push(
            waitset
                .attach_notification(l)
                .map_err(|e| anyhow!("attaching a listener: {e:?}"))?,
        );
    }
    // One short wait before saying ready: iceoryx2 installs its SIGTERM/SIGINT handler on
    // the first wait, and a supervisor may send SIGTERM as soon as it reads "ready".
    if dmloc_runtime::wait(
        &waitset,
        &[&plane_listener, &odom_listener, &control_listener],
        Duration::from_millis(1),
    )? == Wake::Stop
    {
        info!("termination requested before ready: stopping");
        return Ok(());
    }
    info!(prefix = topics.prefix(), "markov-grid ready");

    let mut seq = handed.map_or(0, |w| w.seq.saturating_add(1));
    let mut saved_at: Option<Instant> = None;
    // What a status request answers before the first plane.
    let mut last_estimate = estimate_now(&mut loc, known, &PoseEstimate::default())?;
    let mut last_plane_seq: Option<u64> = None;
    let mut gaps = 0u64;
    let mut held: Option<(PlaneSample, Instant)> = None;
    let mut odom_stalled_at: Option<u64> = None;
    let odom_wait = Duration::from_millis(cfg.grid.odometry_wait_ms);
    let mut odometry_log = LogLimiter::default();
    let mut plane_log = LogLimiter::default();
    let mut stale_log = LogLimiter::default();
    let mut pose_file_log = LogLimiter::with_burst(Duration::from_secs(60), 1);
    // Inputs refused before the localiser saw them (its own counters hold the rest).
    let mut rejected = 0u64;
    let started = Instant::now();
    let mut grid_busy = Duration::ZERO;
    loop {
        let timeout = match &held {
            Some((_, since)) => odom_wait
                .saturating_sub(since.elapsed())
                .max(Duration::from_millis(1)),
            None => Duration::from_millis(100),
        };
        if dmloc_runtime::wait(
            &waitset,
            &[&plane_listener, &odom_listener, &control_listener],
            timeout,
        )? == Wake::Stop
        {
            info!("termination requested: stopping");
            break;
        }
        // Odometry first: a plane needs the motion up to its stamp.
        while let Some(s) = odom_sub.receive().context("receiving odometry")? {
            let o = *s.payload();
            if !odom_source.take(s.header().publisher_id(), |c| {
                odom_service.has_publisher(*c)
            }) {
                rejected = rejected.saturating_add(1);
                continue;
            }
            // A source that started over (a replay from its beginning) is followed again.
            if loc
                .newest_odom_ns()
                .is_some_and(|t| o.header.stamp_ns.saturating_add(STREAM_RESTART_NS) < t)
            {
                if let Some(more) = odometry_log.allow() {
                    warn!(
                        stamp_ns = o.header.stamp_ns,
                        "odometry stamps jumped back: the source restarted, following it from here ({more} more since the last report)"
                    );
                }
                loc.restart_stream();
                last_plane_seq = None;
            }
            let rejected_why = match o.validate() {
                Err(e) => Some(e.to_string()),
                Ok(()) => loc
                    .push_odometry(o.header.stamp_ns, convert::pose(&o.pose_in_odom))
                    .err()
                    .map(|r| format!("{r:?} at stamp {} ns", o.header.stamp_ns)),
            };
            if let Some(why) = rejected_why {
                if let Some(more) = odometry_log.allow() {
                    warn!(
                        seq = o.header.seq,
                        "odometry refused: {why} ({more} more refused since the last report)"
                    );
                }
                if o.validate().is_err() {
                    // Refused before the localiser saw it, so not in its counters.
                    gaps = gaps.saturating_add(1);
                    rejected = rejected.saturating_add(1);
                }
            }
        }
        // Control requests.
        while let Some(request) = control.receive().context("receiving a control request")? {
            let req = *request.payload();
            let (ok, message) = match handle_control(&mut loc, &cfg, &req) {
                Ok(m) => (true, m),
                Err(e) => (false, format!("{e:#}")),
            };
            if ok && req.kind() != Ok(ControlKind::Status) {
                known = req.kind() == Ok(ControlKind::SetPose);
                // Published at once, so clients (and a warm restart) see the new belief.
                let mut est = estimate_now(&mut loc, known, &last_estimate)?;
                est.header = Header {
                    seq,
                    ..last_estimate.header
                };
                pose_pub.send_copy(est).context("publishing the pose")?;
                pose_events.notify().context("waking pose subscribers")?;
                seq = seq.saturating_add(1);
                last_estimate = est;
            }
            let response = ControlResponse::new(
                Header::derived(req.header.seq, req.header.stamp_ns, &req.header),
                ok,
                &last_estimate,
                &message,
            );
            if let Err(e) = request.send_copy(response) {
                warn!("answering a control request: {e:?}");
            }
            info!(kind = ?req.kind(), ok, "control: {message}");
        }
        // Planes, in order; each waits (a bounded time) for its odometry.
        loop {
            if held.is_none() {
                match plane_sub
                    .receive()
                    .context("receiving a likelihood plane")?
                {
                    Some(s) => {
                        if !plane_source
                            .take(s.header().publisher_id(), |c| planes.has_publisher(*c))
                        {
                            rejected = rejected.saturating_add(1);
                            continue;
                        }
                        held = Some((s, Instant::now()));
                    }
                    None => break,
                }
            }
            let Some((sample, since)) = &held else { break };
            let h = *sample.user_header();
            // Wait (bounded) for the odometry up to the plane's stamp. No wait for a
            // vehicle that has sent no odometry at all (heatmap-only), nor while the
            // odometry is stalled (the last wait timed out and nothing came since).
            let waiting = loc.newest_odom_ns().is_some()
                && loc.newest_odom_ns() != odom_stalled_at
                && !loc.odometry_covers(h.header.stamp_ns)
                && since.elapsed() < odom_wait;
            if waiting {
                break;
            }
            odom_stalled_at = (!loc.odometry_covers(h.header.stamp_ns))
                .then(|| loc.newest_odom_ns())
                .flatten();
            // Planes lost on the way show up as gaps in seq (a restarted inference
            // starts again at 0).
            if let Some(last) = last_plane_seq
                && h.header.seq > last
            {
                gaps = gaps.saturating_add(h.header.seq - last - 1);
            }
            last_plane_seq = Some(h.header.seq);
            // Shared memory is input: geometry and every likelihood are checked before
            // the plane is used.
            if let Err(e) = h
                .validate(sample.payload().len())
                .and_then(|()| dmloc_msgs::check_likelihoods(sample.payload()))
            {
                if let Some(more) = plane_log.allow() {
                    warn!(
                        seq = h.header.seq,
                        "refusing a likelihood plane: {e} ({more} more refused since the last report)"
                    );
                }
                gaps = gaps.saturating_add(1);
                rejected = rejected.saturating_add(1);
                held = None;
                continue;
            }
            // Far older than the newest applied plane: the source started over, or that
            // newest one was stamped in the future. Either way, follow the stream from
            // here rather than drop every plane from now on.
            if loc
                .newest_plane_ns()
                .is_some_and(|t| h.header.stamp_ns.saturating_add(STREAM_RESTART_NS) < t)
            {
                if let Some(more) = plane_log.allow() {
                    warn!(
                        stamp_ns = h.header.stamp_ns,
                        "likelihood stamps jumped back: following the planes from here ({more} more since the last report)"
                    );
                }
                loc.restart_planes();
            }
            let t0 = Instant::now();
            let view = PlaneView {
                width: h.width as usize,
                height: h.height as usize,
                origin_x_m: h.origin_x_m,
                origin_y_m: h.origin_y_m,
                cell_m: h.cell_m,
                data: sample.payload(),
            };
            let outcome = match loc.apply_plane(h.header.stamp_ns, &view) {
                Ok(o) => o,
                // A plane the grid cannot use is the sender's fault: refuse it and go on.
                Err(GridError::Plane(why)) => {
                    if let Some(more) = plane_log.allow() {
                        warn!(
                            seq = h.header.seq,
                            "refusing a likelihood plane: {why} ({more} more refused since the last report)"
                        );
                    }
                    gaps = gaps.saturating_add(1);
                    rejected = rejected.saturating_add(1);
                    held = None;
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            match outcome {
                Err(Rejected::StalePlane) => {
                    if let Some(more) = stale_log.allow() {
                        warn!(
                            seq = h.header.seq,
                            "likelihood plane older than the newest applied: dropped ({more} more since the last report)"
                        );
                    }
                }
                Err(other) => {
                    if let Some(more) = plane_log.allow() {
                        warn!("plane not applied: {other:?} ({more} more since the last report)");
                    }
                }
                Ok(applied) => {
                    known = true;
                    let drops = loc.drops().total().saturating_add(gaps);
                    let mut est = convert::estimate(&applied.estimate, known);
                    est.header = Header::derived(seq, h.header.stamp_ns, &h.header);
                    if let Some((odom_ns, odom_pose)) = applied.odom {
                        est.odom_age_ns = h.header.stamp_ns.saturating_sub(odom_ns);
                        let p = applied.estimate.pose_in_map;
                        let m2o = p.compose(&odom_pose.between(&Pose2::default()));
                        est.map_to_odom = dmloc_msgs::Pose2::new(m2o.x_m, m2o.y_m, m2o.yaw_rad);
                    }
                    est.inputs_dropped = drops;
                    est.inputs_rejected = loc.drops().rejected().saturating_add(rejected);
                    pose_pub.send_copy(est).context("publishing the pose")?;
                    pose_events.notify().context("waking pose subscribers")?;
                    last_estimate = est;
                    seq = seq.saturating_add(1);
                    if let Some(path) = &cfg.grid.pose_file
                        && known
                        && saved_at.is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
                    {
                        save_pose_logged(path, &est, &mut pose_file_log);
                        saved_at = Some(Instant::now());
                    }
                    if belief_service
                        .service()
                        .dynamic_config()
                        .number_of_subscribers()
                        > 0
                    {
                        publish_belief(&mut loc, &belief_pub, &est.header, down, bw, bh)?;
                    }
                    grid_busy += t0.elapsed();
                    if seq.is_multiple_of(100) {
                        info!(
                            poses = seq,
                            dropped = drops,
                            status = ?est.status(),
                            mean_ms = grid_busy.as_secs_f64() * 1e3 / seq.max(1) as f64,
                            "progress"
                        );
                    }
                }
            }
            held = None;
        }
    }
    if let Some(path) = &cfg.grid.pose_file
        && saved_at.is_some()
    {
        save_pose_logged(path, &last_estimate, &mut pose_file_log);
    }
    info!(
        poses = seq,
        dropped = loc.drops().total().saturating_add(gaps),
        rejected = loc.drops().rejected().saturating_add(rejected),
        wall_s = started.elapsed().as_secs_f64(),
        "markov-grid done"
    );
    Ok(())
}

/// Applies one control request; the message says what was done.
fn handle_control(loc: &mut Localiser, cfg: &Config, req: &ControlRequest) -> Result<String> {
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
            loc.set_pose(convert::pose(&p), cov)
                .context("set_pose: the covariance must be symmetric positive definite")?;
            Ok(format!(
                "pose set to ({:.2}, {:.2}, {:.3})",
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
fn estimate_now(loc: &mut Localiser, known: bool, last: &PoseEstimate) -> Result<PoseEstimate> {
    let e = loc.estimate()?;
    let mut est = convert::estimate(&e, known);
    est.header = last.header;
    est.inputs_dropped = last.inputs_dropped;
    Ok(est)
}

fn publish_belief(
    loc: &mut Localiser,
    publisher: &dmloc_msgs::iceoryx2::port::publisher::Publisher<
        dmloc_msgs::iceoryx2::prelude::ipc::Service,
        [f32],
        BeliefHeader,
    >,
    header: &Header,
    down: usize,
    bw: usize,
    bh: usize,
) -> Result<()> {
    let g = loc.filter().params().geometry;
    let xy = loc.filter_mut().xy_marginal()?;
    let mut sample = publisher
        .loan_slice_uninit(bw * bh)
        .context("loaning a belief plane")?;
    *sample.user_header_mut() = BeliefHeader {
        header: *header,
        width: bw as u32,
        height: bh as u32,
        origin_x_m: g.origin_x_m,
        origin_y_m: g.origin_y_m,
        cell_m: g.cell_m * down as f64,
    };
    let sample = sample.write_from_fn(|k| {
        let (bx, by) = (k % bw, k / bw);
        let mut sum = 0.0f32;
        for y in by * down..((by + 1) * down).min(g.ny) {
            for x in bx * down..((bx + 1) * down).min(g.nx) {
                sum += xy[y * g.nx + x];
            }
        }
        sum
    });
    sample.send().context("publishing the belief")?;
    Ok(())
}

/// One input stream's pinned publisher (see `SourcePin`), with its own log limit.
struct Pinned {
    pin: SourcePin<UniquePublisherId>,
    log: LogLimiter,
    what: &'static str,
}

impl Pinned {
    fn new(what: &'static str) -> Self {
        Self {
            pin: SourcePin::new(),
            log: LogLimiter::default(),
            what,
        }
    }

    /// Whether a sample from `from` is taken; a refusal is logged at a limited rate.
    fn take(
        &mut self,
        from: UniquePublisherId,
        alive: impl FnOnce(&UniquePublisherId) -> bool,
    ) -> bool {
        match self.pin.admit(from, alive) {
            Admit::Current => true,
            Admit::Adopted => {
                info!("{}: following a new publisher", self.what);
                true
            }
            Admit::Foreign => {
                if let Some(more) = self.log.allow() {
                    warn!(
                        "{} from a second publisher refused while the first still publishes ({more} more refused since the last report)",
                        self.what
                    );
                }
                false
            }
        }
    }
}

/// Odometry stamps going back by more than this mean the source started over.
const STREAM_RESTART_NS: u64 = 1_000_000_000;

type PlaneSample = dmloc_msgs::iceoryx2::sample::Sample<
    dmloc_msgs::iceoryx2::prelude::ipc::Service,
    [f32],
    LikelihoodHeader,
>;
