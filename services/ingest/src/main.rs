//! camera-ingest: publishes camera frames, odometry and ground truth on the dmloc topics,
//! from the simulated car park (rendered live) or a recorded dataset, at a chosen
//! real-time factor. Frames are loaned from shared memory and written in place.

mod source;

use anyhow::{Context, Result, bail};
use clap::Parser;
use dmloc_config::{Config, SourceKind};
use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_msgs::open_likelihood;
use dmloc_msgs::{
    FrameHeader, GroundTruth, Header, Odometry, PixelFormat, Pose2, Topic, Topics,
    cleanup_dead_nodes, create_node, default_config, open_events, open_frames, open_ground_truth,
    open_odometry,
};
use source::{Event, Source};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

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
    #[arg(long, value_parser = ["sim", "replay"])]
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
    #[arg(long)]
    frames: Option<usize>,
    /// Set source.wait_for_likelihood: at --rtf 0, wait for each frame's likelihood plane.
    #[arg(long)]
    wait_for_likelihood: bool,
}

fn load_config(cli: &Cli) -> Result<Config> {
    let mut cfg = match &cli.config {
        Some(p) => Config::load(p)?,
        None => Config::embedded_default()?,
    };
    if let Some(s) = &cli.source {
        cfg.source.kind = if s == "replay" {
            SourceKind::Replay
        } else {
            SourceKind::Sim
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
        cfg.source.real_time_factor = r;
    }
    if let Some(n) = cli.frames {
        cfg.source.max_frames = n;
    }
    if cli.wait_for_likelihood {
        cfg.source.wait_for_likelihood = true;
    }
    cfg.validate()?;
    Ok(cfg)
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("DMLOC_LOG")
                .unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(&Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            error!("{e:#}");
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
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
    let source = Source::from_config(&cfg)?;
    let topics = Topics::new(cfg.effective_prefix())?;
    let cleaned = cleanup_dead_nodes(&default_config())?;
    if cleaned.cleaned > 0 {
        info!(
            cleaned = cleaned.cleaned,
            "removed the shared-memory resources of dead nodes"
        );
    }
    let node = create_node("dmloc-ingest")?;
    let frames = open_frames(&node, &topics, source.frame_bytes())?;
    if frames.service().dynamic_config().number_of_publishers() > 0 {
        bail!(
            "another camera-ingest is already publishing on {}: stop it or use another prefix ({} or topics.prefix)",
            frames.name(),
            dmloc_msgs::PREFIX_ENV
        );
    }
    let frame_pub = frames.publisher()?;
    let odom_pub = open_odometry(&node, &topics)?.publisher()?;
    let gt_pub = open_ground_truth(&node, &topics)?.publisher()?;
    let frame_events = open_events(&node, &topics, Topic::Frames)?.notifier()?;
    let odom_events = open_events(&node, &topics, Topic::Odometry)?.notifier()?;
    let rtf = cfg.source.real_time_factor;
    // Lossless pacing: the consumer's planes say how far it has got.
    let acks = if rtf == 0.0 && cfg.source.wait_for_likelihood {
        let g = cfg.geometry();
        Some(open_likelihood(&node, &topics, g.plane_len().max(256 * 256))?.subscriber()?)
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
    let events = source.events();
    let t0 = events.first().map_or(0, |e| e.0);
    let start = Instant::now();
    let mut n = Counters::default();
    for (k, &(stamp_ns, event)) in events.iter().enumerate() {
        // Pacing, and SIGTERM/SIGINT: the node's wait returns an error on either.
        let wait = if rtf > 0.0 {
            let due = Duration::from_secs_f64((stamp_ns - t0) as f64 * 1e-9 / rtf);
            due.saturating_sub(start.elapsed())
        } else {
            Duration::ZERO
        };
        if (!wait.is_zero() || k % 64 == 0) && node.wait(wait).is_err() {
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
                );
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
                if let Some(sub) = &acks {
                    let since = Instant::now();
                    let mut stop = false;
                    while acked.is_none_or(|a| a < i as u64) {
                        while let Some(s) = sub.receive().context("reading likelihood acks")? {
                            let src = s.user_header().header.source_seq;
                            acked = Some(acked.map_or(src, |a| a.max(src)));
                        }
                        if acked.is_some_and(|a| a >= i as u64) {
                            break;
                        }
                        if since.elapsed() > ack_timeout {
                            warn!(
                                "no likelihood plane for frame {i} within {ack_timeout:?}: going on"
                            );
                            break;
                        }
                        if node.wait(Duration::from_millis(1)).is_err() {
                            stop = true;
                            break;
                        }
                    }
                    if stop {
                        info!("termination requested: stopping");
                        break;
                    }
                }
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
