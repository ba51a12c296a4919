//! `dmloc record`: every topic of a running graph into one MCAP file, in Foxglove's
//! well-known JSON schemas where one fits (camera frames as `foxglove.RawImage`, the
//! likelihood plane and the belief marginal as `foxglove.Grid`, poses as
//! `foxglove.PoseInFrame`, the `map → odom` correction as `foxglove.FrameTransform`) and
//! dmloc's own where none does (the full estimate with covariance, status and modes;
//! health). Foxglove, `mcap` tools and `dmloc-ingest` (an MCAP recording as a replay
//! source) read the file. A recorder is a subscriber like any client: the graph never
//! waits for it.

use crate::ConfigArg;
use anyhow::{Context, Result};
use base64::Engine;
use clap::Args;
use dmloc_msgs::Stamped;
use dmloc_msgs::iceoryx2::prelude::ipc;
use dmloc_msgs::{
    Topic, Topics, create_node, open_belief, open_frames, open_ground_truth, open_health,
    open_likelihood, open_odometry, open_pose,
};
use dmloc_runtime::Wake;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// `dmloc record`.
#[derive(Args, Debug)]
pub struct RecordArgs {
    #[command(flatten)]
    config: ConfigArg,
    /// The MCAP file to write (replaced if it exists).
    #[arg(long, required_unless_present = "live")]
    out: Option<PathBuf>,
    /// Also serve every channel live over the Foxglove WebSocket protocol at this
    /// address (e.g. 127.0.0.1:8765; Foxglove: open connection → ws://127.0.0.1:8765).
    #[arg(long)]
    live: Option<String>,
    /// Stop after this many seconds (0: until SIGINT / SIGTERM).
    #[arg(long, default_value_t = 0.0)]
    duration_s: f64,
    /// Stop once nothing has arrived for this many seconds, after the first sample
    /// (0: never).
    #[arg(long, default_value_t = 0.0)]
    idle_stop_s: f64,
}

/// The channels of a recording: topic, schema name, and whether the schema is one of
/// Foxglove's well-known ones.
pub const CHANNELS: [(&str, &str); 9] = [
    ("/camera/image", "foxglove.RawImage"),
    ("/likelihood", "foxglove.Grid"),
    ("/belief", "foxglove.Grid"),
    ("/pose", "foxglove.PoseInFrame"),
    ("/pose_estimate", "dmloc.PoseEstimate"),
    ("/odom", "foxglove.PoseInFrame"),
    ("/ground_truth", "foxglove.PoseInFrame"),
    ("/tf", "foxglove.FrameTransform"),
    ("/health", "dmloc.Health"),
];

/// The JSON schema of `name` (draft 2020-12 subset: what Foxglove reads to lay out a
/// message; every field it needs is `required`).
pub fn schema(name: &str) -> Value {
    let time = json!({
        "type": "object", "required": ["sec", "nsec"],
        "properties": {"sec": {"type": "integer", "minimum": 0},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}
    });
    let vec3 = json!({"type": "object", "required": ["x", "y", "z"],
        "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
    let quat = json!({"type": "object", "required": ["x", "y", "z", "w"],
        "properties": {"x": {"type": "number"}, "y": {"type": "number"},
                       "z": {"type": "number"}, "w": {"type": "number"}}});
    let pose = json!({"type": "object", "required": ["position", "orientation"],
        "properties": {"position": vec3, "orientation": quat}});
    let bytes = json!({"type": "string", "contentEncoding": "base64"});
    let object = |title: &str, props: Value| {
        let required: Vec<&String> = props.as_object().map_or(Vec::new(), |o| o.keys().collect());
        json!({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
               "type": "object", "required": required, "properties": props})
    };
    match name {
        "foxglove.RawImage" => object(
            name,
            json!({"timestamp": time, "frame_id": {"type": "string"},
                   "width": {"type": "integer"}, "height": {"type": "integer"},
                   "encoding": {"type": "string"}, "step": {"type": "integer"}, "data": bytes}),
        ),
        "foxglove.Grid" => object(
            name,
            json!({"timestamp": time, "frame_id": {"type": "string"}, "pose": pose,
                   "column_count": {"type": "integer"},
                   "cell_size": {"type": "object", "required": ["x", "y"],
                       "properties": {"x": {"type": "number"}, "y": {"type": "number"}}},
                   "row_stride": {"type": "integer"}, "cell_stride": {"type": "integer"},
                   "fields": {"type": "array", "items": {"type": "object",
                       "required": ["name", "offset", "type"],
                       "properties": {"name": {"type": "string"}, "offset": {"type": "integer"},
                                      "type": {"type": "integer"}}}},
                   "data": bytes}),
        ),
        "foxglove.PoseInFrame" => object(
            name,
            json!({"timestamp": time, "frame_id": {"type": "string"}, "pose": pose}),
        ),
        "foxglove.FrameTransform" => object(
            name,
            json!({"timestamp": time, "parent_frame_id": {"type": "string"},
                   "child_frame_id": {"type": "string"}, "translation": vec3, "rotation": quat}),
        ),
        "dmloc.PoseEstimate" => object(
            name,
            json!({"seq": {"type": "integer"}, "stamp_ns": {"type": "integer"},
                   "x_m": {"type": "number"}, "y_m": {"type": "number"},
                   "yaw_rad": {"type": "number"},
                   "covariance": {"type": "array", "items": {"type": "number"},
                                  "minItems": 9, "maxItems": 9},
                   "status": {"type": "string"}, "entropy_nats": {"type": "number"},
                   "floor": {"type": "integer", "minimum": 0},
                   "floor_count": {"type": "integer", "minimum": 1},
                   "floor_probability": {"type": "number"},
                   "modes": {"type": "array"}}),
        ),
        _ => object(
            "dmloc.Health",
            json!({"seq": {"type": "integer"}, "stamp_ns": {"type": "integer"},
                   "services": {"type": "array"}}),
        ),
    }
}

fn time(stamp_ns: u64) -> Value {
    json!({"sec": stamp_ns / 1_000_000_000, "nsec": stamp_ns % 1_000_000_000})
}

/// A heading as a rotation about +z (unit quaternion).
fn yaw_quaternion(yaw_rad: f64) -> Value {
    let (s, c) = (0.5 * yaw_rad).sin_cos();
    json!({"x": 0.0, "y": 0.0, "z": s, "w": c})
}

/// A planar pose as Foxglove's 3-D pose (z = 0, yaw about +z).
fn pose3(x_m: f64, y_m: f64, yaw_rad: f64) -> Value {
    json!({"position": {"x": x_m, "y": y_m, "z": 0.0}, "orientation": yaw_quaternion(yaw_rad)})
}

/// A `foxglove.PoseInFrame` of a wire pose stamped `stamp_ns` in `frame_id`.
fn pose_in_frame(stamp_ns: u64, frame_id: &str, p: &dmloc_msgs::Pose2) -> Value {
    json!({"timestamp": time(stamp_ns), "frame_id": frame_id,
           "pose": pose3(p.x_m, p.y_m, p.yaw_rad)})
}

fn b64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// A row-major f32 plane over the map as a `foxglove.Grid` (row 0 at the plane's origin,
/// columns along +x, rows along +y, as dmloc lays them out).
fn grid_json(stamp_ns: u64, g: &dmloc_msgs::PlaneGeometry, data: &[f32]) -> Value {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    json!({
        "timestamp": time(stamp_ns), "frame_id": "map",
        "pose": pose3(g.origin_x_m, g.origin_y_m, 0.0),
        "column_count": g.width,
        "cell_size": {"x": g.cell_m, "y": g.cell_m},
        "row_stride": g.width * 4, "cell_stride": 4,
        // Foxglove's NumericType: 7 = FLOAT32.
        "fields": [{"name": "value", "offset": 0, "type": 7}],
        "data": b64(&bytes),
    })
}

/// What a recording held, per channel, for the closing line (and the tests).
pub type Counts = BTreeMap<String, u64>;

/// An MCAP file being written and its channel ids by topic.
struct McapFile {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    channels: BTreeMap<&'static str, u16>,
}

impl McapFile {
    /// Starts `out` with every schema and channel of [`CHANNELS`].
    fn create(out: &std::path::Path) -> Result<Self> {
        let file =
            std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("dmloc ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .context("starting the MCAP file")?;
        let mut channels = BTreeMap::new();
        let mut schemas: BTreeMap<&str, u16> = BTreeMap::new();
        for (topic, name) in CHANNELS {
            let id = match schemas.get(name) {
                Some(&id) => id,
                None => {
                    let text = serde_json::to_vec(&schema(name))?;
                    let id = writer
                        .add_schema(name, "jsonschema", &text)
                        .context("writing a schema")?;
                    schemas.insert(name, id);
                    id
                }
            };
            let ch = writer
                .add_channel(id, topic, "json", &BTreeMap::new())
                .with_context(|| format!("adding channel {topic}"))?;
            channels.insert(topic, ch);
        }
        Ok(Self { writer, channels })
    }
}

/// Where the messages go: the MCAP file, the live viewers, or both.
struct Sink {
    file: Option<McapFile>,
    live: Option<crate::live::Live>,
    counts: Counts,
    /// Messages the recorder never saw, per topic: gaps in a publisher's `seq` between
    /// well-formed samples (the graph never waits for a recorder, so one that falls behind
    /// loses the oldest; a malformed sample's `seq` is not trusted and counts as lost).
    lost: Counts,
    last_seq: BTreeMap<&'static str, u64>,
}

impl Sink {
    fn new(out: Option<&std::path::Path>, live: Option<crate::live::Live>) -> Result<Self> {
        Ok(Self {
            file: out.map(McapFile::create).transpose()?,
            live,
            counts: CHANNELS.iter().map(|(t, _)| (t.to_string(), 0)).collect(),
            lost: Counts::new(),
            last_seq: BTreeMap::new(),
        })
    }

    /// Notes message `seq` on `topic`: a step of more than one is that many lost; a step
    /// back is a restarted publisher (its numbering starts anywhere), not a loss.
    fn saw(&mut self, topic: &'static str, seq: u64) {
        if let Some(&last) = self.last_seq.get(topic)
            && seq > last.saturating_add(1)
        {
            *self.lost.entry(topic.to_string()).or_default() += seq - last - 1;
        }
        self.last_seq.insert(topic, seq);
    }

    /// Writes `msg` on `topic`, logged at the wall time it arrived and published at its
    /// own stamp.
    fn write(&mut self, topic: &'static str, stamp_ns: u64, msg: &Value) -> Result<()> {
        let log_time = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let count = self.counts.entry(topic.to_string()).or_default();
        let data = serde_json::to_vec(msg)?;
        if let Some(file) = &mut self.file {
            let header = mcap::records::MessageHeader {
                channel_id: file.channels[topic],
                sequence: *count as u32,
                log_time,
                publish_time: stamp_ns,
            };
            file.writer
                .write_to_known_channel(&header, &data)
                .with_context(|| format!("writing a message on {topic}"))?;
        }
        if let Some(live) = &self.live
            && let Some(k) = CHANNELS.iter().position(|(t, _)| *t == topic)
        {
            live.publish(k, log_time, data);
        }
        *count += 1;
        Ok(())
    }
}

/// Records until a signal, `--duration-s` or `--idle-stop-s`; prints the message count
/// per channel as one JSON object, and on stderr what each topic lost (`lost=N on T`).
pub fn record(args: &RecordArgs) -> Result<()> {
    let duration = dmloc_config::duration_s("--duration-s", args.duration_s)?;
    let idle_stop = dmloc_config::duration_s("--idle-stop-s", args.idle_stop_s)?;
    let (cfg, _) = args.config.load()?;
    let topics = Topics::new(cfg.effective_prefix())?;
    let node = create_node(&format!("dmloc-record-{}", std::process::id()))?;
    let g = cfg.geometry();
    let frames = open_frames(&node, &topics, cfg.source.frame_bytes())?.subscriber()?;
    let planes = open_likelihood(&node, &topics, g.plane_len())?.subscriber()?;
    let belief = open_belief(&node, &topics, g.plane_len())?.subscriber()?;
    let poses = open_pose(&node, &topics)?.subscriber()?;
    let odometry = open_odometry(&node, &topics)?.subscriber()?;
    let truth = open_ground_truth(&node, &topics)?.subscriber()?;
    let health = open_health(&node, &topics)?.subscriber()?;
    let listeners = dmloc_msgs::open_listeners(
        &node,
        &topics,
        &[
            Topic::Frames,
            Topic::Likelihood,
            Topic::Pose,
            Topic::Odometry,
            Topic::Health,
        ],
    )?;
    let refs: Vec<_> = listeners.iter().collect();
    let waitset = dmloc_runtime::waitset()?;
    let waker = dmloc_runtime::Waker::attach(&waitset, &refs)?;
    let live = args
        .live
        .as_deref()
        .map(crate::live::Live::serve)
        .transpose()?;
    let live_addr = live.as_ref().map(|l| l.addr());
    let mut mcap = Sink::new(args.out.as_deref(), live)?;
    eprintln!(
        "dmloc record: {} → {}{}",
        topics.prefix(),
        args.out
            .as_ref()
            .map_or("(no file)".to_string(), |p| p.display().to_string()),
        live_addr.map_or(String::new(), |a| format!(", live at ws://{a}"))
    );
    let started = Instant::now();
    let mut last: Option<Instant> = None;
    loop {
        let before: u64 = mcap.counts.values().sum();
        drain(
            &mut mcap,
            &Subs {
                frames: &frames,
                planes: &planes,
                belief: &belief,
                poses: &poses,
                odometry: &odometry,
                truth: &truth,
                health: &health,
            },
        )?;
        if mcap.counts.values().sum::<u64>() > before {
            last = Some(Instant::now());
        }
        if !duration.is_zero() && started.elapsed() >= duration {
            break;
        }
        if !idle_stop.is_zero() && last.is_some_and(|t| t.elapsed() >= idle_stop) {
            break;
        }
        if waker.wait(Duration::from_millis(20))? == Wake::Stop {
            break;
        }
    }
    if let Some(f) = &mut mcap.file {
        f.writer.finish().context("finishing the MCAP file")?;
    }
    for (topic, n) in &mcap.lost {
        eprintln!("dmloc record: lost={n} on {topic} (the recorder fell behind its queue)");
    }
    println!("{}", serde_json::to_string(&mcap.counts)?);
    Ok(())
}

type Sub<P> = dmloc_msgs::iceoryx2::port::subscriber::Subscriber<ipc::Service, P, ()>;
type SliceSub<H> = dmloc_msgs::iceoryx2::port::subscriber::Subscriber<ipc::Service, [f32], H>;

struct Subs<'a> {
    frames: &'a dmloc_msgs::iceoryx2::port::subscriber::Subscriber<
        ipc::Service,
        [u8],
        dmloc_msgs::FrameHeader,
    >,
    planes: &'a SliceSub<dmloc_msgs::LikelihoodHeader>,
    belief: &'a SliceSub<dmloc_msgs::BeliefHeader>,
    poses: &'a Sub<dmloc_msgs::PoseEstimate>,
    odometry: &'a Sub<dmloc_msgs::Odometry>,
    truth: &'a Sub<dmloc_msgs::GroundTruth>,
    health: &'a Sub<dmloc_msgs::Health>,
}

/// Everything waiting on every topic, into the file. Malformed samples are skipped (a
/// recorder must not stop on another process's bad output).
fn drain(mcap: &mut Sink, s: &Subs) -> Result<()> {
    while let Some(f) = s.frames.receive().context("receiving a frame")? {
        let h = *f.user_header();
        let Ok(format) = h.validate(f.payload().len()) else {
            continue;
        };
        mcap.saw("/camera/image", h.header.seq);
        let encoding = match format {
            dmloc_msgs::PixelFormat::Rgb8 => "rgb8",
            dmloc_msgs::PixelFormat::Gray8 => "mono8",
        };
        // A rig's frame set: its first camera (the forward one in the simulated rig).
        let msg = json!({
            "timestamp": time(h.header.stamp_ns), "frame_id": "camera",
            "width": h.width, "height": h.height, "encoding": encoding,
            "step": h.stride_bytes, "data": b64(&f.payload()[..h.image_len()]),
        });
        mcap.write("/camera/image", h.header.stamp_ns, &msg)?;
    }
    while let Some(p) = s.planes.receive().context("receiving a plane")? {
        let h = *p.user_header();
        if h.validate(p.payload().len()).is_err() {
            continue;
        }
        mcap.saw("/likelihood", h.header.seq);
        // One plane per floor: their sum, the likelihood of the place on any floor.
        let msg = grid_json(
            h.header.stamp_ns,
            &h.geometry(),
            &h.summed_plane(p.payload()),
        );
        mcap.write("/likelihood", h.header.stamp_ns, &msg)?;
    }
    while let Some(b) = s.belief.receive().context("receiving a belief")? {
        let h = *b.user_header();
        if h.validate(b.payload().len()).is_err() {
            continue;
        }
        mcap.saw("/belief", h.header.seq);
        let msg = grid_json(h.header.stamp_ns, &h.geometry(), b.payload());
        mcap.write("/belief", h.header.stamp_ns, &msg)?;
    }
    while let Some(p) = s.poses.receive().context("receiving a pose")? {
        let p = *p.payload();
        if p.check_version().is_err() {
            continue;
        }
        mcap.saw("/pose", p.header.seq);
        let t = p.header.stamp_ns;
        mcap.write("/pose", t, &pose_in_frame(t, "map", &p.pose_in_map))?;
        mcap.write("/pose_estimate", t, &crate::client::pose_json(&p))?;
        let c = p.map_to_odom;
        mcap.write(
            "/tf",
            t,
            &json!({"timestamp": time(t), "parent_frame_id": "map", "child_frame_id": "odom",
                    "translation": {"x": c.x_m, "y": c.y_m, "z": 0.0},
                    "rotation": yaw_quaternion(c.yaw_rad)}),
        )?;
    }
    while let Some(o) = s.odometry.receive().context("receiving odometry")? {
        let o = *o.payload();
        if o.validate().is_err() {
            continue;
        }
        mcap.saw("/odom", o.header.seq);
        let t = o.header.stamp_ns;
        mcap.write("/odom", t, &pose_in_frame(t, "odom", &o.pose_in_odom))?;
    }
    while let Some(g) = s.truth.receive().context("receiving ground truth")? {
        let g = *g.payload();
        if g.check_version().is_err() {
            continue;
        }
        mcap.saw("/ground_truth", g.header.seq);
        let t = g.header.stamp_ns;
        mcap.write("/ground_truth", t, &pose_in_frame(t, "map", &g.pose_in_map))?;
    }
    while let Some(h) = s.health.receive().context("receiving health")? {
        let h = *h.payload();
        if h.check_version().is_err() {
            continue;
        }
        mcap.saw("/health", h.header.seq);
        mcap.write(
            "/health",
            h.header.stamp_ns,
            &crate::client::health_json(&h),
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seq_gaps_count_as_lost_and_a_restart_does_not() {
        let mut sink = Sink::new(None, None).unwrap();
        for seq in [5, 6, 9, 10] {
            sink.saw("/likelihood", seq);
        }
        // A restarted publisher numbers from anywhere: a step back is no loss.
        for seq in [0, 1, 3] {
            sink.saw("/likelihood", seq);
        }
        sink.saw("/pose", 7);
        sink.saw("/pose", 8);
        assert_eq!(sink.lost.get("/likelihood"), Some(&3));
        assert_eq!(sink.lost.get("/pose"), None);
    }

    #[test]
    fn every_schema_requires_what_its_messages_carry() {
        let g = dmloc_msgs::PlaneGeometry {
            width: 2,
            height: 1,
            origin_x_m: -1.0,
            origin_y_m: 3.0,
            cell_m: 0.5,
        };
        let grid = grid_json(1_500_000_000, &g, &[0.25, 1.0]);
        for key in schema("foxglove.Grid")["required"].as_array().unwrap() {
            assert!(
                grid.get(key.as_str().unwrap()).is_some(),
                "grid lacks {key}"
            );
        }
        assert_eq!(grid["timestamp"], json!({"sec": 1, "nsec": 500_000_000}));
        // 0.25 and 1.0 as little-endian f32.
        let data = base64::engine::general_purpose::STANDARD
            .decode(grid["data"].as_str().unwrap())
            .unwrap();
        assert_eq!(data, [0, 0, 128, 62, 0, 0, 128, 63]);
        // A quarter turn about +z.
        let p = pose3(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let (z, w) = (
            p["orientation"]["z"].as_f64().unwrap(),
            p["orientation"]["w"].as_f64().unwrap(),
        );
        assert!((z - w).abs() < 1e-12 && (z * z + w * w - 1.0).abs() < 1e-12);
        for (_, name) in CHANNELS {
            assert_eq!(schema(name)["title"], name);
        }
    }
}
