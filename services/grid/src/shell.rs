//! The ports shell: the command line, iceoryx2 ports and files around the pure core.

use crate::node::{self, GridNode, PlaneStep};
use anyhow::{Context, Result};
use clap::Parser;
use dmloc_config::Config;
use dmloc_grid::{Localiser, MarkovFilter, OdometryLimits};
use dmloc_grid_wgpu::open_volumes;
use dmloc_msgs::iceoryx2::identifiers::UniquePublisherId;
use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_msgs::{
    BeliefHeader, Header, LikelihoodHeader, PoseEstimate, Topic, open_belief, open_control,
    open_events, open_likelihood, open_odometry, open_pose,
};
use dmloc_runtime::{
    Admit, LogLimiter, SourcePin, Wake, Waker, WarmStart, init_logging, load_config,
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

/// The process: parse the command line, run, and turn the outcome into an exit code.
pub fn main() -> std::process::ExitCode {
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

fn run(cli: &Cli) -> Result<()> {
    let cfg = load_config(cli.config.as_deref())?;
    let params = cfg.filter_params();
    let geom = params.geometry;
    let floors = cfg.floors();
    let (volumes, _ctx) = open_volumes(cfg.grid.backend, &params, params.volumes_for(floors.count))
        .context("grid.backend")?;
    let filter = MarkovFilter::with_floors(params, volumes, floors)?;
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
    let known = node::initial_belief(&mut loc, &cfg, warm.as_ref())?;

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
    let waitset = dmloc_runtime::waitset()?;
    let waker = Waker::attach(
        &waitset,
        &[&plane_listener, &odom_listener, &control_listener],
    )?;
    // One short wait before saying ready: iceoryx2 installs its SIGTERM/SIGINT handler on
    // the first wait, and a supervisor may send SIGTERM as soon as it reads "ready".
    if waker.wait(Duration::from_millis(1))? == Wake::Stop {
        info!("termination requested before ready: stopping");
        return Ok(());
    }
    info!(prefix = topics.prefix(), "markov-grid ready");

    let mut node = GridNode::new(
        loc,
        cfg.clone(),
        known,
        handed.map_or(0, |w| w.seq.saturating_add(1)),
    )?;
    let odom_wait = node.odom_wait();
    let mut saved_at: Option<Instant> = None;
    let mut held: Option<(PlaneSample, Instant)> = None;
    let mut pose_file_log = LogLimiter::with_burst(Duration::from_secs(60), 1);
    let started = Instant::now();
    let mut grid_busy = Duration::ZERO;
    let publish = |est: &PoseEstimate| -> Result<()> {
        pose_pub.send_copy(*est).context("publishing the pose")?;
        pose_events.notify().context("waking pose subscribers")?;
        Ok(())
    };
    loop {
        let timeout = match &held {
            Some((_, since)) => odom_wait
                .saturating_sub(since.elapsed())
                .max(Duration::from_millis(1)),
            None => Duration::from_millis(100),
        };
        if waker.wait(timeout)? == Wake::Stop {
            info!("termination requested: stopping");
            break;
        }
        // Odometry first: a plane needs the motion up to its stamp.
        while let Some(s) = odom_sub.receive().context("receiving odometry")? {
            if odom_source.take(s.header().publisher_id(), |c| {
                odom_service.has_publisher(*c)
            }) {
                node.on_odometry(s.payload());
            } else {
                node.refuse_foreign();
            }
        }
        // Control requests.
        while let Some(request) = control.receive().context("receiving a control request")? {
            let (est, response) = node.on_control(request.payload())?;
            if let Some(est) = est {
                publish(&est)?;
            }
            if let Err(e) = request.send_copy(response) {
                warn!("answering a control request: {e}");
            }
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
                            node.refuse_foreign();
                            continue;
                        }
                        held = Some((s, Instant::now()));
                    }
                    None => break,
                }
            }
            let Some((sample, since)) = &held else { break };
            let t0 = Instant::now();
            let step = node.on_plane(sample.user_header(), sample.payload(), since.elapsed())?;
            let est = match step {
                PlaneStep::Wait => break,
                PlaneStep::Done(est) => est,
            };
            held = None;
            let Some(est) = est else { continue };
            publish(&est)?;
            if let Some(path) = &cfg.grid.pose_file
                && node.known()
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
                publish_belief(node.localiser_mut(), &belief_pub, &est.header, down, bw, bh)?;
            }
            grid_busy += t0.elapsed();
            let seq = node.seq();
            if seq.is_multiple_of(100) {
                info!(
                    poses = seq,
                    dropped = node.drops(),
                    status = ?est.status(),
                    mean_ms = grid_busy.as_secs_f64() * 1e3 / seq.max(1) as f64,
                    "progress"
                );
            }
        }
    }
    if let Some(path) = &cfg.grid.pose_file
        && saved_at.is_some()
    {
        save_pose_logged(path, node.last_estimate(), &mut pose_file_log);
    }
    info!(
        poses = node.seq(),
        dropped = node.drops(),
        rejected = node.rejected(),
        wall_s = started.elapsed().as_secs_f64(),
        "markov-grid done"
    );
    Ok(())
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

type PlaneSample = dmloc_msgs::iceoryx2::sample::Sample<
    dmloc_msgs::iceoryx2::prelude::ipc::Service,
    [f32],
    LikelihoodHeader,
>;
