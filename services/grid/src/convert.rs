//! Between the grid library's types and the wire payloads.

use dmloc_msgs::{Mode, PoseEstimate, PoseStatus};

pub fn matrix(c: &[f64; 9]) -> [[f64; 3]; 3] {
    [[c[0], c[1], c[2]], [c[3], c[4], c[5]], [c[6], c[7], c[8]]]
}

fn status(s: dmloc_grid::PoseStatus) -> PoseStatus {
    match s {
        dmloc_grid::PoseStatus::Ok => PoseStatus::Ok,
        dmloc_grid::PoseStatus::Ambiguous => PoseStatus::Ambiguous,
        dmloc_grid::PoseStatus::Lost => PoseStatus::Lost,
    }
}

/// The payload for an estimate; `known` false (no plane since the belief was reset to
/// uniform) reports `Unknown` whatever the shape of the belief.
pub fn estimate(e: &dmloc_grid::PoseEstimate, known: bool) -> PoseEstimate {
    let c = &e.covariance;
    let mut out = PoseEstimate {
        pose_in_map: e.pose_in_map.into(),
        covariance: [
            c[0][0], c[0][1], c[0][2], c[1][0], c[1][1], c[1][2], c[2][0], c[2][1], c[2][2],
        ],
        status: if known {
            status(e.status)
        } else {
            PoseStatus::Unknown
        }
        .code(),
        entropy_nats: e.entropy_nats,
        floor: e.floor as u32,
        floor_count: e.floor_probabilities.len().max(1) as u32,
        floor_probability: e.floor_probability(),
        ..PoseEstimate::default()
    };
    let modes: Vec<Mode> = e
        .modes
        .iter()
        .map(|m| Mode {
            x_m: m.pose_in_map.x_m,
            y_m: m.pose_in_map.y_m,
            yaw_rad: m.pose_in_map.yaw_rad,
            mass: m.mass,
            floor: m.floor as u32,
            _pad: 0,
        })
        .collect();
    out.set_modes(&modes);
    out
}
