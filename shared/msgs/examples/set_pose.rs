//! A client of a running dmloc: sets the vehicle's pose (nav2's "initial pose") and prints
//! the grid's answer.
//!
//! `cargo run --example set_pose -- X_M Y_M YAW_RAD` (the topic prefix from
//! `DMLOC_PREFIX`, default `dmloc`); σ 1 m in x and y, 0.2 rad in yaw.

use dmloc_msgs::{
    ControlRequest, DEFAULT_PREFIX, Header, Pose2, Stamped, Topic, Topics, create_node,
    open_control, open_events,
};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let v: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse::<f64>())
        .collect::<Result<_, _>>()?;
    let [x_m, y_m, yaw_rad] = v[..] else {
        return Err("usage: set_pose X_M Y_M YAW_RAD".into());
    };
    let topics = Topics::from_env_or(DEFAULT_PREFIX)?;
    let node = create_node(&format!("set-pose-{}", std::process::id()))?;
    let client = open_control(&node, &topics)?.client()?;
    let wake = open_events(&node, &topics, Topic::Control)?.notifier()?;
    let stamp_ns = SystemTime::now().duration_since(UNIX_EPOCH)?.as_nanos() as u64;
    let covariance = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.04];
    let request = ControlRequest::set_pose(
        Header::new(1, stamp_ns),
        Pose2::new(x_m, y_m, yaw_rad),
        covariance,
    );
    let pending = client
        .send_copy(request)
        .map_err(|e| format!("sending the request: {e:?}"))?;
    wake.notify()?;
    let until = Instant::now() + Duration::from_secs(5);
    while Instant::now() < until {
        if let Some(answer) = pending.receive().map_err(|e| format!("{e:?}"))? {
            let r = answer.payload();
            r.check_version()?;
            println!(
                "ok {} x_m {:.3} y_m {:.3} yaw_rad {:.3}: {}",
                r.is_ok(),
                r.pose_in_map.x_m,
                r.pose_in_map.y_m,
                r.pose_in_map.yaw_rad,
                r.message()
            );
            return if r.is_ok() {
                Ok(())
            } else {
                Err("the grid refused the pose".into())
            };
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Err("no answer within 5 s: is dmloc running on this prefix?".into())
}
