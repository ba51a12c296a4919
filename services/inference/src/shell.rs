//! The ports shell: the command line and the iceoryx2 ports around the pure core.

use crate::node::{InferenceNode, Outcome, newest};
use anyhow::{Context, Result};
use clap::Parser;
use dmloc_msgs::Topic;
use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_runtime::{
    LogLimiter, Wake, Waker, init_logging, load_config, refuse_second_instance, start_node,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tracing::{info, warn};

#[derive(Parser, Debug)]
#[command(
    name = "dmloc-inference",
    about = "heatmap-inference: camera frames → likelihood planes on the dmloc topics"
)]
struct Cli {
    /// Config file (default: the embedded demo configuration).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Load the config and the model as a start would, then exit (0: this would start);
    /// touches no shared memory. The supervisor's preflight runs it.
    #[arg(long)]
    check: bool,
}

/// The process: parse the command line, run, and turn the outcome into an exit code.
pub fn main() -> std::process::ExitCode {
    init_logging();
    // `{:#}` keeps anyhow's chain of causes on one line.
    dmloc_runtime::exit_code(run(&Cli::parse()).map_err(|e| format!("{e:#}")))
}

fn run(cli: &Cli) -> Result<()> {
    let cfg = load_config(cli.config.as_deref())?;
    let map = crate::map_frame(&cfg);
    let model = crate::load_model(&cfg)?;
    if cli.check {
        return Ok(());
    }
    let m = model.heatmap_size();

    let (node, topics) = start_node("dmloc-inference", &cfg)?;
    let frames = dmloc_msgs::open_frames(&node, &topics, cfg.source.frame_bytes())?;
    // A floor head publishes one plane per floor in each sample.
    let planes_per_sample = model.floors();
    let planes = dmloc_msgs::open_likelihood(&node, &topics, m * m * planes_per_sample)?;
    refuse_second_instance(
        "heatmap-inference",
        planes.name(),
        planes.service().dynamic_config().number_of_publishers(),
    )?;
    let frame_sub = frames.subscriber()?;
    let frame_listener = dmloc_msgs::open_events(&node, &topics, Topic::Frames)?.listener()?;
    let plane_pub = planes.publisher()?;
    let plane_events = dmloc_msgs::open_events(&node, &topics, Topic::Likelihood)?.notifier()?;
    let waitset = dmloc_runtime::waitset()?;
    let waker = Waker::attach(&waitset, &[&frame_listener])?;
    info!(
        model = %cfg.model.path.display(), heatmap = m, cameras = cfg.source.cameras,
        planes = planes_per_sample, prefix = topics.prefix(),
        "heatmap-inference ready"
    );

    let mut core = InferenceNode::new(cfg.source.frame_size, map).with_cameras(cfg.source.cameras);
    let mut frame_log = LogLimiter::default();
    let mut busy = Duration::ZERO;
    let started = Instant::now();
    loop {
        if waker.wait(Duration::from_millis(500))? == Wake::Stop {
            info!("termination requested: stopping");
            break;
        }
        // Newest frame wins: drain the queue, keeping only the last (each older sample
        // is released as the next arrives, within the subscriber's borrow limit).
        let mut failed = None;
        let queue = std::iter::from_fn(|| {
            frame_sub.receive().unwrap_or_else(|e| {
                failed = Some(e);
                None
            })
        });
        let taken = newest(queue);
        if let Some(e) = failed {
            return Err(e).context("receiving a frame");
        }
        let Some((frame, skipped)) = taken else {
            continue;
        };
        let fhdr = *frame.user_header();
        let t0 = Instant::now();
        let (header, plane) = match core.on_frame(&fhdr, frame.payload(), skipped, &model) {
            Outcome::Publish { header, plane } => (header, plane),
            Outcome::Refused(why) => {
                if let Some(more) = frame_log.allow() {
                    warn!(
                        seq = fhdr.header.seq,
                        "refusing frame: {why} ({more} more refused since the last report)"
                    );
                }
                continue;
            }
            Outcome::Failed(why) => {
                if let Some(more) = frame_log.allow() {
                    warn!(
                        seq = fhdr.header.seq,
                        "inference failed: {why} ({more} more since the last report)"
                    );
                }
                continue;
            }
        };
        drop(frame);
        let mut sample = plane_pub
            .loan_slice_uninit(plane.len())
            .context("loaning a likelihood plane")?;
        *sample.user_header_mut() = header;
        sample
            .write_from_slice(&plane)
            .send()
            .context("publishing a likelihood plane")?;
        plane_events
            .notify()
            .context("waking likelihood subscribers")?;
        busy += t0.elapsed();
        if core.seq.is_multiple_of(100) {
            info!(
                planes = core.seq,
                dropped = core.dropped,
                mean_ms = busy.as_secs_f64() * 1e3 / core.seq as f64,
                "progress"
            );
        }
    }
    info!(
        planes = core.seq,
        dropped = core.dropped,
        wall_s = started.elapsed().as_secs_f64(),
        "heatmap-inference done"
    );
    Ok(())
}
