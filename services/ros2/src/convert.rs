//! dmloc's payloads ↔ ROS 2 messages: pure functions, tested here; the shell only moves
//! them between iceoryx2 and DDS.

use crate::msgs::{
    Covariance6, DiagnosticArray, DiagnosticStatus, Header, KeyValue, MapMetaData, OccupancyGrid,
    Point, Pose, PoseWithCovariance, PoseWithCovarianceStamped, Quaternion, TfMessage, Time,
    Transform, TransformStamped,
};
use dmloc_msgs::{BeliefHeader, Covariance3, PoseEstimate, PoseStatus};

/// Where the 3 × 3 (x, y, yaw) covariance sits in ROS 2's 6 × 6 (x, y, z, roll, pitch,
/// yaw): rows and columns 0, 1 and 5.
const AXES: [usize; 3] = [0, 1, 5];

/// The 6 × 6 covariance holding `c` (row-major 3 × 3 over x, y, yaw) at x, y and yaw;
/// z, roll and pitch are left 0, as amcl leaves them (the vehicle is on the floor).
pub fn covariance6(c: &Covariance3) -> Covariance6 {
    let mut out = [0.0; 36];
    for (i, &r) in AXES.iter().enumerate() {
        for (j, &col) in AXES.iter().enumerate() {
            out[r * 6 + col] = c[i * 3 + j];
        }
    }
    Covariance6(out)
}

/// The (x, y, yaw) block of a 6 × 6 covariance.
pub fn covariance3(c: &Covariance6) -> Covariance3 {
    let mut out = [0.0; 9];
    for (i, &r) in AXES.iter().enumerate() {
        for (j, &col) in AXES.iter().enumerate() {
            out[i * 3 + j] = c.0[r * 6 + col];
        }
    }
    out
}

fn pose_of(x_m: f64, y_m: f64, yaw_rad: f64) -> Pose {
    Pose {
        position: Point {
            x: x_m,
            y: y_m,
            z: 0.0,
        },
        orientation: Quaternion::from_yaw(yaw_rad),
    }
}

/// `/amcl_pose`: the estimate in `map_frame`, stamped with the estimate's time.
pub fn pose_message(est: &PoseEstimate, map_frame: &str) -> PoseWithCovarianceStamped {
    let p = est.pose_in_map;
    PoseWithCovarianceStamped {
        header: Header {
            stamp: Time::from_ns(est.header.stamp_ns),
            frame_id: map_frame.into(),
        },
        pose: PoseWithCovariance {
            pose: pose_of(p.x_m, p.y_m, p.yaw_rad),
            covariance: covariance6(&est.covariance),
        },
    }
}

/// `/tf`: `map → odom` from the estimate, stamped `tolerance_ns` after it (amcl's
/// `transform_tolerance`: a consumer may use it until the next estimate arrives).
pub fn tf_message(
    est: &PoseEstimate,
    map_frame: &str,
    odom_frame: &str,
    tolerance_ns: u64,
) -> TfMessage {
    let m = est.map_to_odom;
    TfMessage {
        transforms: vec![TransformStamped {
            header: Header {
                stamp: Time::from_ns(est.header.stamp_ns.saturating_add(tolerance_ns)),
                frame_id: map_frame.into(),
            },
            child_frame_id: odom_frame.into(),
            transform: Transform {
                translation: Point {
                    x: m.x_m,
                    y: m.y_m,
                    z: 0.0,
                },
                rotation: Quaternion::from_yaw(m.yaw_rad),
            },
        }],
    }
}

/// The belief's xy marginal as an occupancy grid: each cell 0..=100 in proportion to
/// its probability, the most probable cell 100 (non-finite or negative cells 0; a
/// belief with no mass, all 0). Same cell convention as dmloc's planes: row-major, rows
/// along +y, the corner of cell (0, 0) at the origin.
pub fn belief_grid(h: &BeliefHeader, cells: &[f32], map_frame: &str) -> OccupancyGrid {
    let peak = cells
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0f32, f32::max);
    let data = cells
        .iter()
        .map(|&v| {
            if peak > 0.0 && v.is_finite() && v > 0.0 {
                (100.0 * v / peak).round().clamp(0.0, 100.0) as i8
            } else {
                0
            }
        })
        .collect();
    let stamp = Time::from_ns(h.header.stamp_ns);
    OccupancyGrid {
        header: Header {
            stamp,
            frame_id: map_frame.into(),
        },
        info: MapMetaData {
            map_load_time: stamp,
            resolution: h.cell_m as f32,
            width: h.width,
            height: h.height,
            origin: pose_of(h.origin_x_m, h.origin_y_m, 0.0),
        },
        data,
    }
}

/// The status as `diagnostic_msgs`: level OK for `ok`, WARN for `ambiguous` and
/// `unknown`, ERROR for `lost`; the message is the status word; the values are the
/// figures a user acts on (documented in the README).
pub fn diagnostics(est: &PoseEstimate, hardware_id: &str) -> DiagnosticArray {
    let status = est.status().unwrap_or(PoseStatus::Unknown);
    let (level, word) = match status {
        PoseStatus::Ok => (0, "ok"),
        PoseStatus::Ambiguous => (1, "ambiguous"),
        PoseStatus::Unknown => (1, "unknown"),
        PoseStatus::Lost => (2, "lost"),
    };
    let p = est.pose_in_map;
    let kv = |key: &str, value: String| KeyValue {
        key: key.into(),
        value,
    };
    let mut values = vec![
        kv("status", word.into()),
        kv("entropy_nats", format!("{:.4}", est.entropy_nats)),
        kv("x_m", format!("{:.3}", p.x_m)),
        kv("y_m", format!("{:.3}", p.y_m)),
        kv("yaw_rad", format!("{:.4}", p.yaw_rad)),
        kv("floor", est.floor.to_string()),
        kv("floor_probability", format!("{:.4}", est.floor_probability)),
        kv("mode_count", est.modes().len().to_string()),
    ];
    for (k, m) in est.modes().iter().enumerate() {
        values.push(kv(
            &format!("mode_{k}"),
            format!(
                "{:.3} {:.3} {:.4} {:.4} {}",
                m.x_m, m.y_m, m.yaw_rad, m.mass, m.floor
            ),
        ));
    }
    values.extend([
        kv(
            "odom_age_s",
            format!("{:.3}", est.odom_age_ns as f64 * 1e-9),
        ),
        kv("inputs_dropped", est.inputs_dropped.to_string()),
        kv("inputs_rejected", est.inputs_rejected.to_string()),
        kv("seq", est.header.seq.to_string()),
    ]);
    DiagnosticArray {
        header: Header {
            stamp: Time::from_ns(est.header.stamp_ns),
            frame_id: String::new(),
        },
        status: vec![DiagnosticStatus {
            level,
            name: "dmloc: localisation".into(),
            message: word.into(),
            hardware_id: hardware_id.into(),
            values,
        }],
    }
}

/// A 3-D pose as a planar one (x, y and the heading about +z); refused when the
/// orientation is no rotation or the position is not finite.
fn planar(p: &Pose) -> Result<dmloc_msgs::Pose2, String> {
    let yaw = p
        .orientation
        .yaw_rad()
        .ok_or_else(|| format!("orientation {:?} is not a rotation", p.orientation))?;
    let q = p.position;
    if !(q.x.is_finite() && q.y.is_finite()) {
        return Err(format!("position ({}, {}) is not finite", q.x, q.y));
    }
    Ok(dmloc_msgs::Pose2::new(q.x, q.y, yaw))
}

/// An `/initialpose` as the grid's set-pose: the pose and its (x, y, yaw) covariance.
/// Refused (with the reason) when it is in another frame (the bridge does not look up
/// transforms; RViz publishes in the fixed frame, `map`) or its pose is not finite; the
/// grid checks the rest (inside the map, covariance positive definite) and answers.
pub fn initial_pose(
    msg: &PoseWithCovarianceStamped,
    map_frame: &str,
) -> Result<(dmloc_msgs::Pose2, Covariance3), String> {
    // tf2 ignores a leading '/' (ROS 1 habit); so does the bridge.
    let frame = msg.header.frame_id.trim_start_matches('/');
    if frame != map_frame {
        return Err(format!(
            "frame_id {:?} is not the map frame {map_frame:?} (ros2.map_frame)",
            msg.header.frame_id
        ));
    }
    let pose = planar(&msg.pose.pose)?;
    let cov = covariance3(&msg.pose.covariance);
    if cov.iter().any(|v| !v.is_finite()) {
        return Err("the covariance is not finite".into());
    }
    Ok((pose, cov))
}

/// One odometry reading as camera-ingest publishes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryReading {
    /// The message's stamp, ns.
    pub stamp_ns: u64,
    /// The vehicle in the odometry frame.
    pub pose_in_odom: dmloc_msgs::Pose2,
    /// Forward speed, m/s (twist.linear.x).
    pub linear_velocity_mps: f64,
    /// Yaw rate, rad/s (twist.angular.z).
    pub angular_velocity_radps: f64,
}

/// A `nav_msgs/msg/Odometry` as a planar reading; refused (with the reason) in other
/// frames than the configured ones, with a bad stamp or a non-finite pose.
pub fn odometry_reading(
    msg: &crate::msgs::NavOdometry,
    odom_frame: &str,
    base_frame: &str,
) -> Result<OdometryReading, String> {
    let frame = msg.header.frame_id.trim_start_matches('/');
    let child = msg.child_frame_id.trim_start_matches('/');
    if frame != odom_frame || child != base_frame {
        return Err(format!(
            "frames {:?} → {:?}, not {odom_frame:?} → {base_frame:?} (ros2.odom_frame, ros2.base_frame)",
            msg.header.frame_id, msg.child_frame_id
        ));
    }
    let stamp_ns = msg
        .header
        .stamp
        .to_ns()
        .ok_or_else(|| format!("stamp {:?} is not a time", msg.header.stamp))?;
    let pose = planar(&msg.pose.pose)?;
    Ok(OdometryReading {
        stamp_ns,
        pose_in_odom: pose,
        linear_velocity_mps: msg.twist.twist.linear.x,
        angular_velocity_radps: msg.twist.twist.angular.z,
    })
}

/// A `sensor_msgs/msg/Image` of `width × height` as packed RGB8 into `out` (exactly
/// `width · height · 3` bytes), from `rgb8`, `bgr8`, `rgba8`, `bgra8` or `mono8`; refused
/// (with the reason) at another size or encoding, or with too little data for its rows.
/// Returns the image's stamp, ns.
pub fn image_rgb8(
    msg: &crate::msgs::Image,
    width: u32,
    height: u32,
    out: &mut [u8],
) -> Result<u64, String> {
    if (msg.width, msg.height) != (width, height) {
        return Err(format!(
            "{} × {} pixels, the model takes {width} × {height} (source.frame_size)",
            msg.width, msg.height
        ));
    }
    // (bytes per pixel, where R, G and B are in a pixel)
    let (bpp, rgb): (usize, [usize; 3]) = match msg.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" => (1, [0, 0, 0]),
        other => {
            return Err(format!(
                "encoding {other:?}: rgb8, bgr8, rgba8, bgra8 or mono8 are taken"
            ));
        }
    };
    let (w, h) = (width as usize, height as usize);
    let step = msg.step as usize;
    if step < w * bpp || msg.data.len() < step * h.saturating_sub(1) + w * bpp {
        return Err(format!(
            "step {} and {} bytes do not hold {h} rows of {w} {} pixels",
            msg.step,
            msg.data.len(),
            msg.encoding
        ));
    }
    if out.len() != w * h * 3 {
        return Err(format!(
            "the frame buffer holds {} bytes, not {}",
            out.len(),
            w * h * 3
        ));
    }
    let stamp_ns = msg
        .header
        .stamp
        .to_ns()
        .ok_or_else(|| format!("stamp {:?} is not a time", msg.header.stamp))?;
    for (r, dst) in out.chunks_exact_mut(w * 3).enumerate() {
        let row = &msg.data[r * step..r * step + w * bpp];
        for (px, d) in row.chunks_exact(bpp).zip(dst.chunks_exact_mut(3)) {
            d[0] = px[rgb[0]];
            d[1] = px[rgb[1]];
            d[2] = px[rgb[2]];
        }
    }
    Ok(stamp_ns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dmloc_msgs::{Mode, Pose2};

    fn estimate() -> PoseEstimate {
        let mut est = PoseEstimate {
            pose_in_map: Pose2::new(12.5, -3.25, 2.0),
            covariance: [0.04, 0.01, 0.002, 0.01, 0.09, 0.003, 0.002, 0.003, 0.0025],
            status: PoseStatus::Ambiguous.code(),
            entropy_nats: 4.5,
            map_to_odom: Pose2::new(1.0, 2.0, -0.5),
            ..PoseEstimate::default()
        };
        est.header.stamp_ns = 3_500_000_000;
        est.set_modes(&[
            Mode {
                x_m: 12.5,
                y_m: -3.25,
                yaw_rad: 2.0,
                mass: 0.6,
                ..Mode::default()
            },
            Mode {
                x_m: 40.0,
                y_m: 8.0,
                yaw_rad: -1.0,
                mass: 0.3,
                floor: 2,
                _pad: 0,
            },
        ]);
        est
    }

    #[test]
    fn the_covariance_block_lands_on_x_y_and_yaw_and_comes_back() {
        let c = estimate().covariance;
        let c6 = covariance6(&c);
        assert_eq!(c6.0[0], c[0]);
        assert_eq!(c6.0[1], c[1]);
        assert_eq!(c6.0[5], c[2]);
        assert_eq!(c6.0[6 + 1], c[4]);
        assert_eq!(c6.0[6 + 5], c[5]);
        assert_eq!(c6.0[30], c[6]);
        assert_eq!(c6.0[35], c[8]);
        let others: f64 = [2, 3, 4, 8, 9, 10, 12, 14, 21, 28]
            .iter()
            .map(|&i| c6.0[i].abs())
            .sum();
        assert_eq!(others, 0.0);
        assert_eq!(covariance3(&c6), c);
    }

    #[test]
    fn the_pose_message_is_the_estimate_in_the_map_frame() {
        let est = estimate();
        let m = pose_message(&est, "map");
        assert_eq!(m.header.frame_id, "map");
        assert_eq!(
            (m.header.stamp.sec, m.header.stamp.nanosec),
            (3, 500_000_000)
        );
        assert_eq!(m.pose.pose.position.x, 12.5);
        assert_eq!(m.pose.pose.position.y, -3.25);
        assert!((m.pose.pose.orientation.yaw_rad().unwrap() - 2.0).abs() < 1e-12);
        // The same message, read back as an initial pose, is the same pose.
        let (p, cov) = initial_pose(&m, "map").unwrap();
        assert!((p.x_m - 12.5).abs() < 1e-12 && (p.yaw_rad - 2.0).abs() < 1e-12);
        assert_eq!(cov, est.covariance);
    }

    #[test]
    fn the_transform_is_map_to_odom_future_dated() {
        let est = estimate();
        let tf = tf_message(&est, "map", "odom", 100_000_000);
        let t = &tf.transforms[0];
        assert_eq!(
            (t.header.frame_id.as_str(), t.child_frame_id.as_str()),
            ("map", "odom")
        );
        assert_eq!(t.header.stamp.to_ns(), Some(3_600_000_000));
        assert_eq!(t.transform.translation.x, 1.0);
        assert!((t.transform.rotation.yaw_rad().unwrap() + 0.5).abs() < 1e-12);
    }

    #[test]
    fn the_belief_grid_scales_the_peak_to_100() {
        let h = BeliefHeader {
            width: 3,
            height: 2,
            origin_x_m: -5.0,
            origin_y_m: 1.0,
            cell_m: 2.0,
            ..BeliefHeader::default()
        };
        let g = belief_grid(&h, &[0.0, 0.1, 0.4, f32::NAN, -1.0, 0.2], "map");
        assert_eq!(g.data, vec![0, 25, 100, 0, 0, 50]);
        assert_eq!(
            (g.info.width, g.info.height, g.info.resolution),
            (3, 2, 2.0)
        );
        assert_eq!(g.info.origin.position.x, -5.0);
        let empty = belief_grid(&h, &[0.0; 6], "map");
        assert!(empty.data.iter().all(|&v| v == 0));
    }

    #[test]
    fn diagnostics_carry_the_status_and_the_modes() {
        let d = diagnostics(&estimate(), "dmloc");
        let s = &d.status[0];
        assert_eq!((s.level, s.message.as_str()), (1, "ambiguous"));
        let get = |k: &str| {
            s.values
                .iter()
                .find(|v| v.key == k)
                .map(|v| v.value.clone())
        };
        assert_eq!(get("mode_count").as_deref(), Some("2"));
        assert_eq!(
            get("mode_1").as_deref(),
            Some("40.000 8.000 -1.0000 0.3000 2")
        );
        assert_eq!(get("entropy_nats").as_deref(), Some("4.5000"));
    }

    #[test]
    fn an_initial_pose_in_another_frame_or_not_finite_is_refused() {
        let mut m = pose_message(&estimate(), "odom");
        let e = initial_pose(&m, "map").unwrap_err();
        assert!(
            e.contains("\"odom\"") && e.contains("ros2.map_frame"),
            "{e}"
        );
        m.header.frame_id = "/map".into();
        assert!(
            initial_pose(&m, "map").is_ok(),
            "a leading slash is accepted"
        );
        m.pose.pose.position.x = f64::NAN;
        assert!(initial_pose(&m, "map").unwrap_err().contains("not finite"));
        m.pose.pose.position.x = 1.0;
        m.pose.pose.orientation.w = f64::INFINITY;
        assert!(initial_pose(&m, "map").unwrap_err().contains("orientation"));
    }

    fn image(encoding: &str, bpp: usize, pad: usize) -> crate::msgs::Image {
        // 3 × 2 pixels; pixel k has channels (10k, 10k+1, 10k+2[, 10k+3]).
        let step = 3 * bpp + pad;
        let mut data = vec![0u8; step * 2];
        for r in 0..2 {
            for c in 0..3 {
                let k = (r * 3 + c) as u8;
                for ch in 0..bpp {
                    data[r * step + c * bpp + ch] = 10 * k + ch as u8;
                }
            }
        }
        crate::msgs::Image {
            header: Header {
                stamp: Time { sec: 2, nanosec: 5 },
                frame_id: "camera".into(),
            },
            height: 2,
            width: 3,
            encoding: encoding.into(),
            is_bigendian: 0,
            step: step as u32,
            data,
        }
    }

    #[test]
    fn images_of_every_taken_encoding_become_packed_rgb() {
        let mut out = [0u8; 18];
        for (enc, bpp, first) in [
            ("rgb8", 3, [0, 1, 2]),
            ("bgr8", 3, [2, 1, 0]),
            ("rgba8", 4, [0, 1, 2]),
            ("bgra8", 4, [2, 1, 0]),
            ("mono8", 1, [0, 0, 0]),
        ] {
            for pad in [0, 5] {
                let stamp = image_rgb8(&image(enc, bpp, pad), 3, 2, &mut out).unwrap();
                assert_eq!(stamp, 2_000_000_005);
                for k in 0..6u8 {
                    let px = &out[k as usize * 3..k as usize * 3 + 3];
                    let want: Vec<u8> = first.iter().map(|&ch| 10 * k + ch).collect();
                    assert_eq!(px, &want[..], "{enc} pad {pad} pixel {k}");
                }
            }
        }
    }

    #[test]
    fn images_of_another_size_encoding_or_too_short_are_refused() {
        let mut out = [0u8; 18];
        let e = image_rgb8(&image("rgb8", 3, 0), 4, 2, &mut out).unwrap_err();
        assert!(e.contains("source.frame_size"), "{e}");
        let e = image_rgb8(&image("yuv422", 2, 0), 3, 2, &mut out).unwrap_err();
        assert!(e.contains("\"yuv422\""), "{e}");
        let mut short = image("rgb8", 3, 0);
        short.data.truncate(10);
        assert!(
            image_rgb8(&short, 3, 2, &mut out)
                .unwrap_err()
                .contains("rows")
        );
        let mut lying = image("rgb8", 3, 0);
        lying.step = 2;
        assert!(image_rgb8(&lying, 3, 2, &mut out).is_err());
    }

    #[test]
    fn odometry_in_the_configured_frames_is_a_planar_reading() {
        let mut m = crate::msgs::NavOdometry {
            header: Header {
                stamp: Time { sec: 1, nanosec: 0 },
                frame_id: "odom".into(),
            },
            child_frame_id: "base_link".into(),
            ..Default::default()
        };
        m.pose.pose = pose_of(3.0, -4.0, 0.7);
        m.twist.twist.linear.x = 1.5;
        m.twist.twist.angular.z = -0.2;
        let r = odometry_reading(&m, "odom", "base_link").unwrap();
        assert_eq!(r.stamp_ns, 1_000_000_000);
        assert!((r.pose_in_odom.yaw_rad - 0.7).abs() < 1e-12 && r.pose_in_odom.x_m == 3.0);
        assert_eq!(
            (r.linear_velocity_mps, r.angular_velocity_radps),
            (1.5, -0.2)
        );
        let e = odometry_reading(&m, "odom", "base_footprint").unwrap_err();
        assert!(e.contains("ros2.base_frame"), "{e}");
        m.header.stamp.sec = -3;
        assert!(
            odometry_reading(&m, "odom", "base_link")
                .unwrap_err()
                .contains("stamp")
        );
    }
}
