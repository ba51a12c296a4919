//! heatmap-inference: subscribes to camera frames, runs the sensor model on the newest one
//! (older ones are dropped and counted) and publishes its likelihood plane, written in
//! place into a loaned shared-memory slice, stamped with the frame's seq and stamp.

use anyhow::{Context, Result, bail};
use clap::Parser;
use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_msgs::{FrameHeader, Header, LikelihoodHeader, PixelFormat, Topic};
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

fn main() -> std::process::ExitCode {
    init_logging();
    // `{:#}` keeps anyhow's chain of causes on one line.
    dmloc_runtime::exit_code(run(&Cli::parse()).map_err(|e| format!("{e:#}")))
}

/// A frame the model cannot take, named for the log.
fn check_frame(h: &FrameHeader, payload_len: usize, want: [u32; 2]) -> Result<()> {
    let format = h.validate(payload_len)?;
    if format != PixelFormat::Rgb8 {
        bail!("pixel format {format:?}, the model takes Rgb8");
    }
    if [h.width, h.height] != want {
        bail!(
            "{} × {} pixels, the camera is configured as {} × {} (source.frame_size)",
            h.width,
            h.height,
            want[0],
            want[1]
        );
    }
    Ok(())
}

fn run(cli: &Cli) -> Result<()> {
    let cfg = load_config(cli.config.as_deref())?;
    let map = dmloc_inference::map_frame(&cfg);
    let model = dmloc_inference::load_model(&cfg)?;
    if cli.check {
        return Ok(());
    }
    let m = model.heatmap_size();
    let cell_m = map.extent_m[0] / m as f64;

    let (node, topics) = start_node("dmloc-inference", &cfg)?;
    let [fw, fh] = cfg.source.frame_size;
    let frames = dmloc_msgs::open_frames(&node, &topics, cfg.source.frame_bytes())?;
    let planes = dmloc_msgs::open_likelihood(&node, &topics, m * m)?;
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
        model = %cfg.model.path.display(), heatmap = m, prefix = topics.prefix(),
        "heatmap-inference ready"
    );

    let mut seq = 0u64;
    let mut dropped = 0u64;
    let mut rejected = 0u64;
    let mut frame_log = LogLimiter::default();
    let mut last_frame_seq: Option<u64> = None;
    let mut busy = Duration::ZERO;
    let started = Instant::now();
    let mut packed = Vec::new();
    loop {
        if waker.wait(Duration::from_millis(500))? == Wake::Stop {
            info!("termination requested: stopping");
            break;
        }
        // Newest frame wins: drain the queue, keep the last.
        let mut newest = None;
        let mut skipped = 0u64;
        while let Some(sample) = frame_sub.receive().context("receiving a frame")? {
            if newest.is_some() {
                skipped += 1;
            }
            newest = Some(sample);
        }
        let Some(frame) = newest else { continue };
        let fhdr = *frame.user_header();
        // Frames skipped here and frames lost to the queue's overflow both show up as the
        // gap in seq since the last frame taken (a restarted source starts again at 0).
        dropped = dropped.saturating_add(match last_frame_seq {
            Some(last) if fhdr.header.seq > last => fhdr.header.seq - last - 1,
            _ => skipped,
        });
        last_frame_seq = Some(fhdr.header.seq);
        if let Err(e) = check_frame(&fhdr, frame.payload().len(), [fw, fh]) {
            dropped = dropped.saturating_add(1);
            rejected = rejected.saturating_add(1);
            if let Some(more) = frame_log.allow() {
                warn!(
                    seq = fhdr.header.seq,
                    "refusing frame: {e:#} ({more} more refused since the last report)"
                );
            }
            continue;
        }
        let t0 = Instant::now();
        // Read in place; only a padded stride needs repacking.
        let row = fhdr.width as usize * 3;
        let rgb: &[u8] = if fhdr.stride_bytes as usize == row {
            frame.payload()
        } else {
            packed.clear();
            for r in frame.payload().chunks(fhdr.stride_bytes as usize) {
                packed.extend_from_slice(&r[..row]);
            }
            &packed
        };
        let plane = match model.plane(rgb, fhdr.width as usize, fhdr.height as usize) {
            Ok(p) => p,
            Err(e) => {
                dropped = dropped.saturating_add(1);
                if let Some(more) = frame_log.allow() {
                    warn!(
                        seq = fhdr.header.seq,
                        "inference failed: {e:#} ({more} more since the last report)"
                    );
                }
                continue;
            }
        };
        drop(frame);
        let mut sample = plane_pub
            .loan_slice_uninit(m * m)
            .context("loaning a likelihood plane")?;
        *sample.user_header_mut() = LikelihoodHeader {
            header: Header::derived(seq, fhdr.header.stamp_ns, &fhdr.header),
            width: m as u32,
            height: m as u32,
            origin_x_m: map.origin_m[0],
            origin_y_m: map.origin_m[1],
            cell_m,
            frames_dropped: dropped,
            frames_rejected: rejected,
        };
        sample
            .write_from_slice(&plane)
            .send()
            .context("publishing a likelihood plane")?;
        plane_events
            .notify()
            .context("waking likelihood subscribers")?;
        busy += t0.elapsed();
        seq = seq.saturating_add(1);
        if seq.is_multiple_of(100) {
            info!(
                planes = seq,
                dropped,
                mean_ms = busy.as_secs_f64() * 1e3 / seq as f64,
                "progress"
            );
        }
    }
    info!(
        planes = seq,
        dropped,
        wall_s = started.elapsed().as_secs_f64(),
        "heatmap-inference done"
    );
    Ok(())
}
