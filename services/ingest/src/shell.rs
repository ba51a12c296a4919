//! The ports shell: the command line, iceoryx2 ports and files around the pure core.

use crate::pacing;
use crate::source::{Event, Source};
use anyhow::{Context, Result};
use clap::Parser;
use dmloc_config::{Config, SourceKind};
use dmloc_msgs::iceoryx2::node::Node;
use dmloc_msgs::iceoryx2::port::publisher::Publisher;
use dmloc_msgs::iceoryx2::port::subscriber::Subscriber;
use dmloc_msgs::iceoryx2::prelude::ipc;
use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_msgs::{
    FrameHeader, GroundTruth, Header, Odometry, PixelFormat, Pose2, Topic, open_events,
    open_frames, open_ground_truth, open_odometry,
};
use dmloc_msgs::{LikelihoodHeader, PoseEstimate, open_likelihood, open_pose};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tracing::{info, warn};

#[derive(Parser, Debug)]
#[command(
    name = "dmloc-ingest",
    about = "camera-ingest: frames, odometry and ground truth onto the dmloc topics"
)]
struct Cli {
    /// Config file (default: the embedded demo configuration).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Override source.kind.
    #[arg(long, value_parser = ["sim", "replay", "ros2"])]
    source: Option<String>,
    /// Override source.dataset (implies replay).
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Override source.trajectory.
    #[arg(long)]
    trajectory: Option<u32>,
    /// Override source.real_time_factor (1 = sensor rate, 0 = as fast as possible).
    #[arg(long)]
    rtf: Option<f64>,
    /// Override source.max_frames.
    #[arg(long, allow_hyphen_values = true)]
    frames: Option<usize>,
    /// Set source.wait_for_likelihood: at --rtf 0, wait for each frame's likelihood plane.
    #[arg(long)]
    wait_for_likelihood: bool,
    /// Set source.wait_for_pose: at --rtf 0, wait for the pose derived from each frame.
    #[arg(long)]
    wait_for_pose: bool,
    /// Resume: publish only what is stamped after this (ns). The supervisor passes the
    /// last frame it saw when it restarts a crashed ingest, so the stream goes on.
    #[arg(long, allow_hyphen_values = true)]
    start_after_ns: Option<u64>,
    /// Load the config and open the source as a start would, then exit (0: this would
    /// start); touches no shared memory. The supervisor's preflight runs it.
    #[arg(long)]
    check: bool,
}

/// Whose output paces a lossless run.
enum Acks {
    Likelihood(Subscriber<ipc::Service, [f32], LikelihoodHeader>),
    Pose(Subscriber<ipc::Service, PoseEstimate, ()>),
}

impl Acks {
    fn what(&self) -> &'static str {
        match self {
            Acks::Likelihood(_) => "likelihood plane",
            Acks::Pose(_) => "pose",
        }
    }

    /// The newest acknowledged source frame seq: `acked` or one read since, at most
    /// `upto` (larger ones are a previous incarnation's, in the pose history).
    fn drain(&self, acked: Option<u64>, upto: u64) -> Result<Option<u64>> {
        let mut seen = Vec::new();
        match self {
            Acks::Likelihood(sub) => {
                while let Some(s) = sub.receive().context("reading likelihood acks")? {
                    seen.push(s.user_header().header.source_seq);
                }
            }
            Acks::Pose(sub) => {
                while let Some(s) = sub.receive().context("reading pose acks")? {
                    seen.push(s.payload().header.source_seq);
                }
            }
        }
        Ok(pacing::newest_ack(acked, seen, upto))
    }
}

/// Waits until `frame` is acknowledged (or `timeout` passes, with a warning); false on
/// SIGTERM/SIGINT.
fn wait_for_ack(
    node: &Node<ipc::Service>,
    sub: &Acks,
    frame: u64,
    acked: &mut Option<u64>,
    timeout: Duration,
) -> Result<bool> {
    let since = Instant::now();
    loop {
        *acked = sub.drain(*acked, frame)?;
        if acked.is_some_and(|a| a >= frame) {
            return Ok(true);
        }
        if since.elapsed() > timeout {
            warn!(
                "no {} for frame {frame} within {timeout:?}: going on",
                sub.what()
            );
            return Ok(true);
        }
        if node.wait(Duration::from_millis(1)).is_err() {
            return Ok(false);
        }
    }
}

fn load_config(cli: &Cli) -> Result<Config> {
    let mut cfg = dmloc_runtime::load_config(cli.config.as_deref())?;
    if let Some(s) = &cli.source {
        cfg.source.kind = match s.as_str() {
            "replay" => SourceKind::Replay,
            "ros2" => SourceKind::Ros2,
            _ => SourceKind::Sim,
        };
    }
    if let Some(d) = &cli.dataset {
        cfg.source.kind = SourceKind::Replay;
        cfg.source.dataset = Some(d.clone());
    }
    if let Some(t) = cli.trajectory {
        cfg.source.trajectory = t;
    }
    if let Some(r) = cli.rtf {
        dmloc_config::check_real_time_factor("--rtf", r)?;
        cfg.source.real_time_factor = r;
    }
    if let Some(n) = cli.frames {
        cfg.source.max_frames = n;
    }
    if cli.wait_for_likelihood {
        cfg.source.wait_for_likelihood = true;
    }
    if cli.wait_for_pose {
        cfg.source.wait_for_pose = true;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// The process: parse the command line, run, and turn the outcome into an exit code.
pub fn main() -> std::process::ExitCode {
    dmloc_runtime::init_logging();
    // `{:#}` keeps anyhow's chain of causes on one line.
    dmloc_runtime::exit_code(run(&Cli::parse()).map_err(|e| format!("{e:#}")))
}

type Notifier = dmloc_msgs::iceoryx2::port::notifier::Notifier<ipc::Service>;

/// The ports every source publishes on: frames and odometry, and their events; the
/// node is refused when another camera-ingest already publishes frames on the prefix.
pub(crate) struct SourcePorts {
    pub node: Node<ipc::Service>,
    pub topics: dmloc_msgs::Topics,
    pub frame_pub: Publisher<ipc::Service, [u8], FrameHeader>,
    pub odom_pub: Publisher<ipc::Service, Odometry, ()>,
    pub frame_events: Notifier,
    pub odom_events: Notifier,
}

impl SourcePorts {
    pub fn open(cfg: &Config, frame_bytes: usize) -> Result<Self> {
        let (node, topics) = dmloc_runtime::start_node("dmloc-ingest", cfg)?;
        let frames = open_frames(&node, &topics, frame_bytes)?;
        dmloc_runtime::refuse_second_instance(
            "camera-ingest",
            frames.name(),
            frames.service().dynamic_config().number_of_publishers(),
        )?;
        let frame_pub = frames.publisher()?;
        let odom_pub = open_odometry(&node, &topics)?.publisher()?;
        let frame_events = open_events(&node, &topics, Topic::Frames)?.notifier()?;
        let odom_events = open_events(&node, &topics, Topic::Odometry)?.notifier()?;
        Ok(Self {
            node,
            topics,
            frame_pub,
            odom_pub,
            frame_events,
            odom_events,
        })
    }
}

/// What the run did, for the closing log line.
#[derive(Debug, Default)]
struct Counters {
    frames: u64,
    frames_failed: u64,
    odometry: u64,
    ground_truth: u64,
}

fn run(cli: &Cli) -> Result<()> {
    let cfg = load_config(cli)?;
    if cfg.source.kind == SourceKind::Ros2 {
        return crate::ros2::run(&cfg, cli.check);
    }
    let source = Source::from_config(&cfg)?;
    if cli.check {
        return Ok(());
    }
    let SourcePorts {
        node,
        topics,
        frame_pub,
        odom_pub,
        frame_events,
        odom_events,
    } = SourcePorts::open(&cfg, source.frame_bytes())?;
    let gt_pub = open_ground_truth(&node, &topics)?.publisher()?;
    let rtf = cfg.source.real_time_factor;
    // Lossless pacing: the consumer's planes (or the grid's poses) say how far it has got.
    let acks = if rtf == 0.0 && cfg.source.wait_for_pose {
        Some(Acks::Pose(open_pose(&node, &topics)?.subscriber()?))
    } else if rtf == 0.0 && cfg.source.wait_for_likelihood {
        let g = cfg.geometry();
        Some(Acks::Likelihood(
            open_likelihood(&node, &topics, g.plane_len().max(256 * 256))?.subscriber()?,
        ))
    } else {
        None
    };
    let ack_timeout = Duration::from_secs_f64(cfg.source.ack_timeout_s);
    let mut acked: Option<u64> = None;
    info!(
        source = %source.name, frames = source.frames.len(), odometry = source.odometry.len(),
        size = %format!("{} × {}", source.width, source.height), rtf, prefix = topics.prefix(),
        "camera-ingest starting"
    );
    let mut events = source.events();
    if let Some(after) = cli.start_after_ns {
        pacing::resume(&mut events, after);
        info!(
            start_after_ns = after,
            remaining = events.len(),
            "resuming after the last published frame"
        );
    }
    let pacer = pacing::Pacer::new(events.first().map_or(0, |e| e.0), rtf);
    let start = Instant::now();
    let mut n = Counters::default();
    let mut gate = pacing::AckGate::default();
    for (k, &(stamp_ns, event)) in events.iter().enumerate() {
        // Pacing, and SIGTERM/SIGINT: the node's wait returns an error on either.
        let wait = pacer.wait(stamp_ns, start.elapsed());
        if (!wait.is_zero() || k % 64 == 0) && node.wait(wait).is_err() {
            info!("termination requested: stopping");
            break;
        }
        if let Some(sub) = &acks
            && let Some(frame) = gate.before_next(matches!(event, Event::Frame(_)))
            && !wait_for_ack(&node, sub, frame, &mut acked, ack_timeout)?
        {
            info!("termination requested: stopping");
            break;
        }
        match event {
            Event::Odometry(i) => {
                let o = &source.odometry[i];
                let msg = Odometry::new(
                    Header::new(i as u64, o.stamp_ns),
                    Pose2::new(o.x_m, o.y_m, o.yaw_rad),
                );
                odom_pub.send_copy(msg).context("publishing odometry")?;
                odom_events
                    .notify()
                    .context("waking odometry subscribers")?;
                n.odometry += 1;
                gate.on_odometry(o.stamp_ns);
            }
            Event::GroundTruth(i) => {
                let g = &source.ground_truth[i];
                let msg = GroundTruth {
                    header: Header::new(i as u64, g.stamp_ns),
                    pose_in_map: Pose2::new(g.x_m, g.y_m, g.yaw_rad),
                };
                gt_pub.send_copy(msg).context("publishing ground truth")?;
                n.ground_truth += 1;
            }
            Event::Frame(i) => {
                let mut sample = frame_pub
                    .loan_slice_uninit(source.frame_bytes())
                    .context("loaning a frame")?;
                *sample.user_header_mut() = FrameHeader::packed(
                    Header::new(i as u64, stamp_ns),
                    source.width,
                    source.height,
                    PixelFormat::Rgb8,
                    0,
                )
                .with_cameras(source.cameras);
                let mut sample = sample.write_from_fn(|_| 0u8);
                if let Err(e) = source.fill_frame(i, sample.payload_mut()) {
                    // A bad frame is logged and skipped; the stream goes on.
                    warn!("skipping frame {i}: {e:#}");
                    n.frames_failed += 1;
                    continue;
                }
                sample.send().context("publishing a frame")?;
                frame_events.notify().context("waking frame subscribers")?;
                n.frames += 1;
                gate.on_frame(i as u64, stamp_ns);
                if n.frames % 100 == 0 {
                    info!(
                        frames = n.frames,
                        failed = n.frames_failed,
                        stamp_s = stamp_ns as f64 * 1e-9,
                        "progress"
                    );
                }
            }
        }
    }
    if let Some(sub) = &acks
        && let Some(frame) = gate.finish()
    {
        wait_for_ack(&node, sub, frame, &mut acked, ack_timeout)?;
    }
    info!(
        frames = n.frames,
        frames_failed = n.frames_failed,
        odometry = n.odometry,
        ground_truth = n.ground_truth,
        wall_s = start.elapsed().as_secs_f64(),
        "camera-ingest done"
    );
    Ok(())
}
