//! Clients of a running graph: `dmloc echo` (subscribe, print JSON lines) and the control
//! requests `dmloc set-pose`, `dmloc relocalise`, `dmloc status`.

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use dmloc_config::Config;
use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_msgs::{
    ControlRequest, ControlResponse, GroundTruth, Header, Health, Odometry, PlaneGeometry,
    PoseEstimate, Topic, Topics, create_node, open_belief, open_control, open_events,
    open_ground_truth, open_health, open_likelihood, open_odometry, open_pose,
};
use dmloc_runtime::Wake;
use serde_json::{Value, json};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::ConfigArg;

/// The topics `dmloc echo` can print.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum EchoTopic {
    /// The grid's pose estimates (map frame), with modes and the map → odom correction.
    Pose,
    /// The supervisor's per-service health reports.
    Health,
    /// Vehicle odometry (pose in the odom frame).
    Odometry,
    /// The true pose in the map frame, from the simulator or a recording.
    GroundTruth,
    /// Likelihood planes from inference, summarised (geometry and where the maximum is).
    Likelihood,
    /// The grid's xy belief marginal (downsampled), summarised like a likelihood plane.
    Belief,
}

/// The arguments of `dmloc echo`.
#[derive(Args, Debug)]
pub struct EchoArgs {
    /// The topic to print.
    #[arg(value_enum, default_value = "pose")]
    topic: EchoTopic,
    /// Stop after this many samples (0 = until Ctrl-C).
    #[arg(long, short = 'n', default_value_t = 0, allow_hyphen_values = true)]
    count: u64,
    /// Stop after this many seconds without a sample (0 = never).
    #[arg(long, default_value_t = 0.0)]
    idle_timeout_s: f64,
    #[command(flatten)]
    config: ConfigArg,
}

fn topics_of(config: &ConfigArg) -> Result<(Config, Topics)> {
    let (cfg, _) = config.load()?;
    let topics = Topics::new(cfg.effective_prefix())?;
    Ok((cfg, topics))
}

fn node_name(what: &str) -> String {
    format!("dmloc-{what}-{}", std::process::id())
}

/// A pose estimate as one JSON object: stamps, pose in map (m, rad), covariance, status,
/// entropy, modes, the map → odom correction and the grid's input counters.
pub fn pose_json(p: &PoseEstimate) -> Value {
    json!({
        "seq": p.header.seq,
        "stamp_ns": p.header.stamp_ns,
        "source_seq": p.header.source_seq,
        "source_stamp_ns": p.header.source_stamp_ns,
        "x_m": p.pose_in_map.x_m,
        "y_m": p.pose_in_map.y_m,
        "yaw_rad": p.pose_in_map.yaw_rad,
        "covariance": p.covariance,
        "status": p.status().map_or_else(|e| e.to_string(), |s| format!("{s:?}").to_lowercase()),
        "entropy_nats": p.entropy_nats,
        "floor": p.floor,
        "floor_count": p.floor_count,
        "floor_probability": p.floor_probability,
        "modes": p.modes().iter().map(|m| json!({
            "x_m": m.x_m, "y_m": m.y_m, "yaw_rad": m.yaw_rad, "mass": m.mass, "floor": m.floor
        })).collect::<Vec<_>>(),
        "map_to_odom": {
            "x_m": p.map_to_odom.x_m, "y_m": p.map_to_odom.y_m, "yaw_rad": p.map_to_odom.yaw_rad
        },
        "odom_age_ns": p.odom_age_ns,
        "inputs_dropped": p.inputs_dropped,
        "inputs_rejected": p.inputs_rejected,
    })
}

/// A health report as one JSON object: per service its state, restarts, drops, refused
/// inputs, pid and last error.
pub fn health_json(h: &Health) -> Value {
    json!({
        "seq": h.header.seq,
        "stamp_ns": h.header.stamp_ns,
        "services": h.services().iter().map(|s| json!({
            "name": s.name(),
            "state": s.state().map_or_else(|e| e.to_string(), |v| format!("{v:?}").to_lowercase()),
            "restarts": s.restarts,
            "drops": s.drops,
            "rejected": s.rejected,
            "pid": s.pid,
            "last_error": s.last_error(),
        })).collect::<Vec<_>>(),
    })
}

fn odometry_json(o: &Odometry) -> Value {
    json!({
        "seq": o.header.seq, "stamp_ns": o.header.stamp_ns,
        "x_m": o.pose_in_odom.x_m, "y_m": o.pose_in_odom.y_m, "yaw_rad": o.pose_in_odom.yaw_rad,
    })
}

fn ground_truth_json(g: &GroundTruth) -> Value {
    json!({
        "seq": g.header.seq, "stamp_ns": g.header.stamp_ns,
        "x_m": g.pose_in_map.x_m, "y_m": g.pose_in_map.y_m, "yaw_rad": g.pose_in_map.yaw_rad,
    })
}

/// A plane summarised: its geometry and where its maximum is.
fn plane_json(header: &Header, g: &PlaneGeometry, data: &[f32]) -> Value {
    let (k, max) = data
        .iter()
        .enumerate()
        .fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
    let (x, y) = g.cell_centre_m(k);
    json!({
        "seq": header.seq, "stamp_ns": header.stamp_ns,
        "source_seq": header.source_seq,
        "width": g.width, "height": g.height, "cell_m": g.cell_m,
        "origin_m": [g.origin_x_m, g.origin_y_m],
        "max": max,
        "max_at_m": [x, y],
    })
}

/// Subscribes to one topic and prints each sample as a JSON line on stdout.
pub fn echo(args: &EchoArgs) -> Result<()> {
    let idle_timeout = dmloc_config::duration_s("--idle-timeout-s", args.idle_timeout_s)?;
    let (cfg, topics) = topics_of(&args.config)?;
    let node = create_node(&node_name("echo"))?;
    let topic = match args.topic {
        EchoTopic::Pose => Topic::Pose,
        EchoTopic::Health => Topic::Health,
        EchoTopic::Odometry => Topic::Odometry,
        EchoTopic::GroundTruth => Topic::GroundTruth,
        EchoTopic::Likelihood => Topic::Likelihood,
        EchoTopic::Belief => Topic::Belief,
    };
    let listener = open_events(&node, &topics, topic)?.listener()?;
    let waitset = dmloc_runtime::waitset()?;
    let waker = dmloc_runtime::Waker::attach(&waitset, &[&listener])?;
    let g = cfg.geometry();
    // One receiving closure per payload type, behind one signature.
    let mut next: Box<dyn FnMut() -> Result<Option<Value>>> = match topic {
        Topic::Pose => {
            let sub = open_pose(&node, &topics)?.subscriber()?;
            Box::new(move || Ok(sub.receive()?.map(|s| pose_json(s.payload()))))
        }
        Topic::Health => {
            let sub = open_health(&node, &topics)?.subscriber()?;
            Box::new(move || Ok(sub.receive()?.map(|s| health_json(s.payload()))))
        }
        Topic::Odometry => {
            let sub = open_odometry(&node, &topics)?.subscriber()?;
            Box::new(move || Ok(sub.receive()?.map(|s| odometry_json(s.payload()))))
        }
        Topic::GroundTruth => {
            let sub = open_ground_truth(&node, &topics)?.subscriber()?;
            Box::new(move || Ok(sub.receive()?.map(|s| ground_truth_json(s.payload()))))
        }
        Topic::Likelihood => {
            let sub = open_likelihood(&node, &topics, g.plane_len())?.subscriber()?;
            Box::new(move || {
                Ok(sub.receive()?.map(|s| {
                    let h = s.user_header();
                    let cells = h.cell_count().max(1);
                    // One plane per floor: the place from their sum, each floor's peak.
                    let planes: Vec<&[f32]> = s.payload().chunks(cells).collect();
                    let mut v = plane_json(&h.header, &h.geometry(), &h.summed_plane(s.payload()));
                    v["frames_dropped"] = json!(h.frames_dropped);
                    v["plane_count"] = json!(h.plane_count);
                    v["plane_max"] = json!(
                        planes
                            .iter()
                            .map(|p| p.iter().cloned().fold(0.0f32, f32::max))
                            .collect::<Vec<_>>()
                    );
                    v
                }))
            })
        }
        _ => {
            let sub = open_belief(&node, &topics, g.plane_len())?.subscriber()?;
            Box::new(move || {
                Ok(sub.receive()?.map(|s| {
                    let h = s.user_header();
                    plane_json(&h.header, &h.geometry(), s.payload())
                }))
            })
        }
    };
    let mut printed = 0u64;
    let mut last = Instant::now();
    loop {
        while let Some(mut v) = next()? {
            // When this client got it (wall clock, ns): gaps in a stream are measured
            // from this, not from the stamps, which a resumed source keeps continuous.
            v["received_ns"] = json!(
                SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos() as u64)
            );
            println!("{v}");
            printed += 1;
            last = Instant::now();
            if args.count > 0 && printed >= args.count {
                return Ok(());
            }
        }
        if !idle_timeout.is_zero() && last.elapsed() > idle_timeout {
            bail!(
                "no sample on {} for {} s",
                topics.service_name(topic),
                args.idle_timeout_s
            );
        }
        if waker.wait(Duration::from_millis(200))? == Wake::Stop {
            return Ok(());
        }
    }
}

/// What every request to the running grid needs: the config (for the topic prefix) and
/// how long to wait for the answer.
#[derive(Args, Debug)]
pub struct ControlArgs {
    #[command(flatten)]
    config: ConfigArg,
    /// How long to wait for the grid's answer.
    #[arg(long, default_value_t = 3.0)]
    timeout_s: f64,
}

/// The arguments of `dmloc set-pose`: a pose in the map frame and optional σs.
#[derive(Args, Debug)]
pub struct SetPoseArgs {
    /// x in the map, m.
    #[arg(allow_hyphen_values = true)]
    x_m: f64,
    /// y in the map, m.
    #[arg(allow_hyphen_values = true)]
    y_m: f64,
    /// Heading in the map, rad.
    #[arg(allow_hyphen_values = true)]
    theta_rad: f64,
    /// σ in x and y, m (default: grid.initial_sigma_m).
    #[arg(long, allow_hyphen_values = true)]
    sigma_m: Option<f64>,
    /// σ in heading, rad (default: grid.initial_sigma_yaw_rad).
    #[arg(long, allow_hyphen_values = true)]
    sigma_yaw_rad: Option<f64>,
    /// The floor the vehicle is on (0 = the lowest; default: not known, every floor).
    /// The grid refuses a floor its map lacks.
    #[arg(long)]
    floor: Option<u32>,
    #[command(flatten)]
    control: ControlArgs,
}

fn response_json(r: &ControlResponse) -> Value {
    json!({
        "ok": r.is_ok(),
        "message": r.message(),
        "status": r.status().map_or_else(|e| e.to_string(), |s| format!("{s:?}").to_lowercase()),
        "x_m": r.pose_in_map.x_m,
        "y_m": r.pose_in_map.y_m,
        "yaw_rad": r.pose_in_map.yaw_rad,
        "covariance": r.covariance,
        "entropy_nats": r.entropy_nats,
    })
}

/// Sends one request to the grid and prints its answer as JSON.
fn request(args: &ControlArgs, make: impl FnOnce(Header, &Config) -> ControlRequest) -> Result<()> {
    let wait = dmloc_config::duration_s("--timeout-s", args.timeout_s)?;
    let (cfg, topics) = topics_of(&args.config)?;
    let node = create_node(&node_name("control"))?;
    let control = open_control(&node, &topics)?;
    if control.service().dynamic_config().number_of_servers() == 0 {
        bail!(
            "no markov-grid serves {}: is `dmloc run` up on prefix {:?}?",
            control.name(),
            topics.prefix()
        );
    }
    let client = control.client()?;
    let wake = open_events(&node, &topics, Topic::Control)?.notifier()?;
    let stamp_ns = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let req = make(Header::new(u64::from(std::process::id()), stamp_ns), &cfg);
    let pending = client
        .send_copy(req)
        .with_context(|| format!("sending to {}", control.name()))?;
    wake.notify().context("waking the grid")?;
    let until = Instant::now() + wait;
    loop {
        if let Some(r) = pending.receive().context("reading the answer")? {
            let r = *r.payload();
            println!("{}", response_json(&r));
            if !r.is_ok() {
                bail!("the grid refused the request: {}", r.message());
            }
            return Ok(());
        }
        if Instant::now() > until {
            bail!(
                "no answer from {} within {} s",
                control.name(),
                args.timeout_s
            );
        }
        if node.wait(Duration::from_millis(5)).is_err() {
            bail!("interrupted");
        }
    }
}

/// The pose and σs of `dmloc set-pose`, checked before the grid is asked: a finite pose
/// inside the configured map, σs as `grid.initial_sigma_*` allows them.
fn check_set_pose(args: &SetPoseArgs) -> Result<()> {
    let (cfg, _) = args.control.config.load()?;
    let g = cfg.geometry();
    let (w, h) = g.extent_m();
    for (name, v, lo, hi) in [
        ("x_m", args.x_m, g.origin_x_m, g.origin_x_m + w),
        ("y_m", args.y_m, g.origin_y_m, g.origin_y_m + h),
        ("theta_rad", args.theta_rad, -1e3, 1e3),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            bail!("`{name}` = {v}: must be finite and inside the map, [{lo}, {hi}]");
        }
    }
    let map_m = w.max(h);
    for (flag, v, hi) in [
        ("--sigma-m", args.sigma_m, map_m),
        ("--sigma-yaw-rad", args.sigma_yaw_rad, std::f64::consts::TAU),
    ] {
        if let Some(v) = v
            && !(v.is_finite() && v > 0.0 && v <= hi)
        {
            bail!("`{flag}` = {v}: must be > 0 and at most {hi}");
        }
    }
    Ok(())
}

/// `dmloc set-pose`: checks the pose and σs against the config, then asks the grid to
/// reset its belief to a Gaussian there (diagonal covariance, σs defaulting to
/// `grid.initial_sigma_*`) and prints its answer.
pub fn set_pose(args: &SetPoseArgs) -> Result<()> {
    check_set_pose(args)?;
    request(&args.control, |h, cfg| {
        let s = args.sigma_m.unwrap_or(cfg.grid.initial_sigma_m);
        let t = args.sigma_yaw_rad.unwrap_or(cfg.grid.initial_sigma_yaw_rad);
        ControlRequest::set_pose_on_floor(
            h,
            dmloc_msgs::Pose2::new(args.x_m, args.y_m, args.theta_rad),
            [s * s, 0.0, 0.0, 0.0, s * s, 0.0, 0.0, 0.0, t * t],
            args.floor.unwrap_or(dmloc_msgs::ANY_FLOOR),
        )
    })
}

/// `dmloc relocalise`: asks the grid for a uniform belief and prints its answer.
pub fn relocalise(args: &ControlArgs) -> Result<()> {
    request(args, |h, _| ControlRequest::relocalise(h))
}

/// `dmloc status`: asks the grid for its current estimate and prints it.
pub fn status(args: &ControlArgs) -> Result<()> {
    request(args, |h, _| ControlRequest::status(h))
}
