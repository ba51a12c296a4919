//! An MCAP recording (`dmloc record`) as a replay source: its camera frames
//! (`/camera/image`, `foxglove.RawImage`), odometry (`/odom`) and ground truth
//! (`/ground_truth`, both `foxglove.PoseInFrame`), so a recorded run can be re-localised
//! offline through the same graph. Everything else in the file (the recorded estimate,
//! planes, health) is what the replay is compared against, not an input.

use crate::trajectory::Sample;
use base64::Engine;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Why a recording cannot be replayed; names the file, and the message where one is at
/// fault.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file cannot be read (missing, not a regular file, too large).
    #[error("reading the recording {path}")]
    Read {
        /// The recording.
        path: PathBuf,
        /// Why.
        #[source]
        error: std::io::Error,
    },
    /// The file is not valid MCAP.
    #[error("{path} is not a readable MCAP file")]
    Mcap {
        /// The recording.
        path: PathBuf,
        /// The reader's reason.
        #[source]
        error: mcap::McapError,
    },
    /// A message the replay needs is malformed.
    #[error("{path}: message {index} on {topic}: {reason}")]
    Message {
        /// The recording.
        path: PathBuf,
        /// The message's position in the file.
        index: usize,
        /// Its channel.
        topic: String,
        /// What is wrong with it.
        reason: String,
    },
    /// No camera frame at all.
    #[error("{path}: no /camera/image frames")]
    NoFrames {
        /// The recording.
        path: PathBuf,
    },
}

/// Largest recording read, bytes: it is read into memory whole.
pub const MAX_RECORDING_BYTES: u64 = 16 << 30;

/// What a replay needs from a recording, each in stamp order.
#[derive(Debug, Default)]
pub struct Recording {
    /// Odometry poses in the odom frame.
    pub odometry: Vec<Sample>,
    /// Ground-truth poses in the map frame.
    pub ground_truth: Vec<Sample>,
    /// Camera frames: stamp and packed RGB8 pixels.
    pub frames: Vec<(u64, Vec<u8>)>,
}

/// Whether `path` names an MCAP recording rather than a dataset directory.
pub fn is_recording(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "mcap")
}

fn stamp_ns(msg: &Value) -> Option<u64> {
    let t = msg.get("timestamp")?;
    Some(t.get("sec")?.as_u64()? * 1_000_000_000 + t.get("nsec")?.as_u64()?)
}

/// x, y and the yaw about +z of a `foxglove.PoseInFrame`.
fn planar(msg: &Value, stamp_ns: u64) -> Option<Sample> {
    let p = msg.get("pose")?;
    let (pos, q) = (p.get("position")?, p.get("orientation")?);
    let (z, w) = (q.get("z")?.as_f64()?, q.get("w")?.as_f64()?);
    Some(Sample {
        stamp_ns,
        x_m: pos.get("x")?.as_f64()?,
        y_m: pos.get("y")?.as_f64()?,
        yaw_rad: dmloc_geometry::wrap_angle(2.0 * z.atan2(w)),
        z_m: pos.get("z").and_then(Value::as_f64).unwrap_or(0.0),
    })
}

/// Reads the recording at `path`; every frame must be `frame_size` RGB8 (the error names
/// the file and the message).
pub fn read(path: &Path, frame_size: [u32; 2]) -> Result<Recording, RecordingError> {
    read_frames(path, Some(frame_size))
}

/// The ground truth nearest the recording's first frame: where a replay starts, read
/// without decoding a single image.
pub fn start_pose(path: &Path) -> Result<Option<Sample>, RecordingError> {
    let r = read_frames(path, None)?;
    let t = r.frames.first().map_or(0, |f| f.0);
    Ok(r.ground_truth
        .iter()
        .min_by_key(|g| g.stamp_ns.abs_diff(t))
        .copied())
}

/// [`read`]; with `frame_size` `None` the frames keep their stamps but no pixels.
fn read_frames(path: &Path, frame_size: Option<[u32; 2]>) -> Result<Recording, RecordingError> {
    let bytes = dmloc_config::read_bytes_limited(path, MAX_RECORDING_BYTES).map_err(|error| {
        RecordingError::Read {
            path: path.into(),
            error,
        }
    })?;
    let mcap_error = |error| RecordingError::Mcap {
        path: path.into(),
        error,
    };
    let mut out = Recording::default();
    for (index, m) in mcap::MessageStream::new(&bytes)
        .map_err(mcap_error)?
        .enumerate()
    {
        let m = m.map_err(mcap_error)?;
        let topic = m.channel.topic.as_str();
        if !matches!(topic, "/camera/image" | "/odom" | "/ground_truth") {
            continue;
        }
        let bad = |reason: String| RecordingError::Message {
            path: path.into(),
            index,
            topic: topic.to_owned(),
            reason,
        };
        let msg: Value =
            serde_json::from_slice(&m.data).map_err(|e| bad(format!("not JSON: {e}")))?;
        let t = stamp_ns(&msg).ok_or_else(|| bad("no timestamp".into()))?;
        match topic {
            "/camera/image" => {
                let pixels = match frame_size {
                    Some(size) => image(&msg, size).map_err(bad)?,
                    None => Vec::new(),
                };
                out.frames.push((t, pixels));
            }
            "/odom" => out
                .odometry
                .push(planar(&msg, t).ok_or_else(|| bad("no pose".into()))?),
            _ => out
                .ground_truth
                .push(planar(&msg, t).ok_or_else(|| bad("no pose".into()))?),
        }
    }
    if out.frames.is_empty() {
        return Err(RecordingError::NoFrames { path: path.into() });
    }
    out.frames.sort_by_key(|f| f.0);
    out.odometry.sort_by_key(|s| s.stamp_ns);
    out.ground_truth.sort_by_key(|s| s.stamp_ns);
    Ok(out)
}

/// The packed RGB8 pixels of a `foxglove.RawImage` of `frame_size`.
fn image(msg: &Value, frame_size: [u32; 2]) -> Result<Vec<u8>, String> {
    let field = |k: &str| msg.get(k).and_then(Value::as_u64).unwrap_or(0);
    let (w, h, step) = (field("width"), field("height"), field("step"));
    let encoding = msg.get("encoding").and_then(Value::as_str).unwrap_or("");
    if [w, h] != [u64::from(frame_size[0]), u64::from(frame_size[1])] || encoding != "rgb8" {
        return Err(format!(
            "a {w} × {h} {encoding} frame, but source.frame_size is [{}, {}] RGB8",
            frame_size[0], frame_size[1]
        ));
    }
    let data = msg.get("data").and_then(Value::as_str).unwrap_or("");
    let raw = base64::engine::general_purpose::STANDARD
        .decode(data)
        .map_err(|e| format!("data is not base64: {e}"))?;
    let row = w as usize * 3;
    if step as usize != row || raw.len() != row * h as usize {
        return Err(format!(
            "{} bytes with step {step}, expected {} packed",
            raw.len(),
            row * h as usize
        ));
    }
    Ok(raw)
}
