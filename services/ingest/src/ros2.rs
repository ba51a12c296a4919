//! `source.kind = "ros2"`: a ROS 2 robot's camera and odometry, live over DDS, onto the
//! iceoryx2 topics. Unlike the planned sources nothing is known in advance: each
//! message is published as it arrives, stamped with its own header's time; a refused
//! message (wrong size, encoding, frame, non-finite) is logged at a limited rate and
//! skipped.

use crate::shell::SourcePorts;
use anyhow::{Context, Result};
use dmloc_config::Config;
use dmloc_msgs::{FrameHeader, Header, Odometry, PixelFormat};
use dmloc_ros2::sensors::Sensors;
use dmloc_runtime::LogLimiter;
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// How often the DDS readers are looked at (they have no iceoryx2 event to wake on).
const POLL: Duration = Duration::from_millis(2);

/// Subscribes, then (unless `check`) publishes until SIGTERM / SIGINT.
pub fn run(cfg: &Config, check: bool) -> Result<()> {
    let sensors = Sensors::open(cfg)?;
    if check {
        return Ok(());
    }
    let frame_bytes = cfg.source.frame_bytes();
    let ports = SourcePorts::open(cfg, frame_bytes)?;
    let [width, height] = cfg.source.frame_size;
    let r = &cfg.ros2;
    info!(
        image = r.image_topic, odometry = r.odom_topic, domain = r.domain_id,
        size = %format!("{width} × {height}"), prefix = ports.topics.prefix(),
        "camera-ingest starting on ROS 2 sensors"
    );
    let mut pixels = vec![0u8; frame_bytes];
    let (mut n_frames, mut n_odometry, mut n_refused) = (0u64, 0u64, 0u64);
    let mut log = LogLimiter::default();
    let mut refuse = |what: &str, why: String, n: &mut u64| {
        *n += 1;
        if let Some(more) = log.allow() {
            warn!("{what}: refused: {why} ({more} more refused since the last report)");
        }
    };
    let start = Instant::now();
    loop {
        while let Some(read) = sensors.next_odometry() {
            match read {
                Ok(o) => {
                    let finite = |v: f64| Some(v).filter(|v| v.is_finite());
                    let msg = Odometry::new(Header::new(n_odometry, o.stamp_ns), o.pose_in_odom)
                        .with_velocities(
                            finite(o.linear_velocity_mps),
                            finite(o.angular_velocity_radps),
                        );
                    ports
                        .odom_pub
                        .send_copy(msg)
                        .context("publishing odometry")?;
                    ports
                        .odom_events
                        .notify()
                        .context("waking odometry subscribers")?;
                    n_odometry += 1;
                }
                Err(why) => refuse(&r.odom_topic, why, &mut n_refused),
            }
        }
        while let Some(read) = sensors.next_image(&mut pixels) {
            match read {
                Ok(stamp_ns) => {
                    let mut sample = ports
                        .frame_pub
                        .loan_slice_uninit(frame_bytes)
                        .context("loaning a frame")?;
                    *sample.user_header_mut() = FrameHeader::packed(
                        Header::new(n_frames, stamp_ns),
                        width,
                        height,
                        PixelFormat::Rgb8,
                        0,
                    );
                    let sample = sample.write_from_slice(&pixels);
                    sample.send().context("publishing a frame")?;
                    ports
                        .frame_events
                        .notify()
                        .context("waking frame subscribers")?;
                    n_frames += 1;
                    if n_frames % 100 == 0 {
                        info!(
                            frames = n_frames,
                            odometry = n_odometry,
                            refused = n_refused,
                            "progress"
                        );
                    }
                }
                Err(why) => refuse(&r.image_topic, why, &mut n_refused),
            }
        }
        if ports.node.wait(POLL).is_err() {
            info!("termination requested: stopping");
            break;
        }
    }
    info!(
        frames = n_frames,
        odometry = n_odometry,
        refused = n_refused,
        wall_s = start.elapsed().as_secs_f64(),
        "camera-ingest done"
    );
    Ok(())
}
