//! How another program follows dmloc's pose: subscribe to `{prefix}/pose`, sleep on its
//! event service until the grid publishes, print each pose.
//!
//! ```sh
//! cargo run --release --example pose_listener        # prefix from DMLOC_PREFIX or "dmloc"
//! cargo run --release --example pose_listener -- 10  # stop after 10 poses
//! ```

use core::time::Duration;

use dmloc_msgs::iceoryx2::prelude::*;
use dmloc_msgs::iceoryx2::waitset::WaitSetRunResult;
use dmloc_msgs::{
    DEFAULT_PREFIX, PoseStatus, Stamped, Topic, Topics, create_node, open_events, open_pose,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let count: u64 = std::env::args().nth(1).map_or(Ok(0), |a| a.parse())?;
    let mut seen = 0u64;
    let topics = Topics::from_env_or(DEFAULT_PREFIX)?;
    let node = create_node(&format!("pose-listener-{}", std::process::id()))?;
    let poses = open_pose(&node, &topics)?.subscriber()?;
    let wake = open_events(&node, &topics, Topic::Pose)?.listener()?;
    let waitset = WaitSetBuilder::new().create::<ipc::Service>()?;
    let _guard = waitset.attach_notification(&wake)?;
    println!("listening on {}", topics.service_name(Topic::Pose));
    loop {
        let woke = waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_secs(1),
        )?;
        if matches!(
            woke,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
        ) {
            return Ok(());
        }
        wake.try_wait(|_| {})?; // drain, or the waitset keeps waking
        while let Some(sample) = poses.receive()? {
            let p = sample.payload();
            p.check_version()?; // a reader built for another layout must not guess
            let usable = p.status()? == PoseStatus::Ok;
            println!(
                "seq {} frame {} t {:.2} s: x {:.2} m, y {:.2} m, yaw {:.3} rad, σxy {:.2} m, {:?}{}",
                p.header.seq,
                p.header.source_seq,
                p.header.stamp_ns as f64 * 1e-9,
                p.pose_in_map.x_m,
                p.pose_in_map.y_m,
                p.pose_in_map.yaw_rad,
                p.covariance[0].max(p.covariance[4]).sqrt(),
                p.status()?,
                if usable { "" } else { " (do not use)" },
            );
            seen += 1;
            if seen == count {
                return Ok(());
            }
        }
    }
}
