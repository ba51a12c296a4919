//! The one TOML file that describes a whole dmloc graph: map geometry, motion noise, sensor
//! floor, backends, the sensor source, the model and the supervisor's restart policies.
//!
//! Every table has defaults and refuses unknown keys; [`Config::validate`] names the key
//! and the bad value of the first problem it finds.

#![warn(missing_docs)]

use dmloc_grid::{
    BackendChoice, CellRect, ConfidenceParams, ExtractParams, FilterParams, Floors, GridGeometry,
    KernelLimits, MotionNoise, Ramp, RecoveryParams,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Longest duration any `*_s` key accepts: a day.
const MAX_DURATION_S: f64 = 86_400.0;
/// The same, for `*_ms` keys.
const MAX_DURATION_MS: u64 = 86_400_000;
/// The most storeys a belief may have.
const MAX_FLOORS: usize = 64;
/// The most storeys the simulated car park builds.
const MAX_SIM_FLOORS: u32 = 12;
/// The most cameras a rig may have (one frame set carries them all).
const MAX_CAMERAS: u32 = 8;
/// Bounds of the map: a cell from a millimetre to 100 m, at most 65536 cells a side,
/// 720 heading bins, corners within ±10 000 km.
const MIN_CELL_M: f64 = 1e-3;
const MAX_CELL_M: f64 = 100.0;
const MAX_SIZE_CELLS: usize = 1 << 16;
const MAX_THETA_BINS: usize = 720;
const MAX_COORDINATE_M: f64 = 1e7;
/// Largest motion kernel side, and largest odometry noise coefficient.
const MAX_KERNEL: usize = 255;
const MAX_ALPHA: f64 = 100.0;
/// Most modes extracted, and most likelihood bands summed.
const MAX_TOP_K: usize = 64;
const MAX_TOP_BANDS: usize = 64;
/// 1 TiB.
const MAX_MEMORY_BUDGET_MIB: usize = 1 << 20;
/// Sensor rates, and the plausibility limits' own upper bounds.
const MAX_RATE_HZ: f64 = 1000.0;
const MAX_SPEED_MPS: f64 = 1000.0;
const MAX_YAW_RATE_RADPS: f64 = 100.0;
/// A real-time factor other than 0 (as fast as possible) lies in this range.
pub const REAL_TIME_FACTOR_RANGE: (f64, f64) = (1e-3, 1e3);

/// `v` is finite and in `[lo, hi]`.
fn in_range(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(invalid(key, v, format!("must be in [{lo}, {hi}]")))
    }
}

/// A topic prefix as the topics code takes it: printable ASCII without spaces, ≤ 200
/// bytes, no leading, trailing or doubled '/', not iceoryx2's reserved `iox2://`.
pub fn check_prefix(key: &str, p: &str) -> Result<(), ConfigError> {
    let bad = |reason: &str| Err(invalid(key, format!("{p:?}"), reason.to_owned()));
    if p.is_empty() || p.len() > 200 {
        return bad("must be 1 to 200 bytes long");
    }
    if !p.chars().all(|c| c.is_ascii_graphic()) {
        return bad("must be printable ASCII without spaces");
    }
    if p.starts_with('/') || p.ends_with('/') || p.contains("//") {
        return bad("must not start or end with '/' nor contain '//'");
    }
    if p.starts_with("iox2://") {
        return bad("the 'iox2://' prefix is reserved by iceoryx2");
    }
    Ok(())
}

/// Why a real-time factor is refused: it must be 0 (as fast as possible) or within
/// [`REAL_TIME_FACTOR_RANGE`].
fn real_time_factor_problem(v: f64) -> Option<String> {
    let (lo, hi) = REAL_TIME_FACTOR_RANGE;
    let ok = v == 0.0 || (v.is_finite() && (lo..=hi).contains(&v));
    (!ok).then(|| format!("must be 0 (as fast as possible) or in [{lo}, {hi}]"))
}

/// A real-time factor from the command line (`key` names the flag), by the rule of
/// `source.real_time_factor`.
pub fn check_real_time_factor(key: &str, v: f64) -> Result<(), ConfigError> {
    match real_time_factor_problem(v) {
        None => Ok(()),
        Some(reason) => Err(bad_value(key, v, reason)),
    }
}

/// A duration in seconds from a command line or a file, named by `key`: finite, ≥ 0 and
/// at most a day, so that it converts to a `Duration` and adds to an `Instant` safely.
pub fn duration_s(key: &str, v: f64) -> Result<std::time::Duration, ConfigError> {
    if v.is_finite() && (0.0..=MAX_DURATION_S).contains(&v) {
        Ok(std::time::Duration::from_secs_f64(v))
    } else {
        Err(bad_value(
            key,
            v,
            "must be a number of seconds in [0, 86400] (a day)",
        ))
    }
}

/// The embedded demo configuration (`config/default.toml`).
pub const DEFAULT_TOML: &str = include_str!("../../../config/default.toml");
/// The paper's setting (`config/rig.toml`): three storeys, the three-camera rig and its
/// model; what `dmloc demo` runs when given no config.
pub const RIG_TOML: &str = include_str!("../../../config/rig.toml");

pub mod files;
mod ros2;
pub use files::{random_u64, read_bytes_limited, read_limited, write_replacing};
pub use ros2::{Durability, Reliability, Ros2, Ros2Qos, ServiceMapping, is_ros2_topic_name};

/// `path` against `base` when it is relative (an empty base leaves it as it is).
fn resolve(base: &Path, path: &Path) -> PathBuf {
    if path.is_relative() && !base.as_os_str().is_empty() {
        base.join(path)
    } else {
        path.to_path_buf()
    }
}

/// Environment variable that overrides `topics.prefix`.
pub const PREFIX_ENV: &str = "DMLOC_PREFIX";

/// Why a config could not be loaded, or which value was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    // The cause is part of the message, not a `source`: a chain printed with `{:#}`
    // would say it twice.
    /// The file could not be read: missing, not a regular file, over
    /// [`files::CONFIG_MAX_BYTES`] or not UTF-8.
    #[error("cannot read config file {path}: {error}")]
    Read {
        /// The file asked for.
        path: PathBuf,
        /// What the read failed with.
        error: std::io::Error,
    },
    /// The text is not TOML, or does not fit the schema (an unknown key, a wrong type).
    #[error("config file {path}: {message}")]
    Parse {
        /// Where the text came from: a file's path or `<embedded default>`.
        path: String,
        /// The TOML parser's message.
        message: String,
    },
    /// A parsed value that [`Config::validate`] refuses.
    #[error("config{}: `{key}` = {value}: {reason}", if origin.is_empty() { String::new() } else { format!(" {origin}") })]
    Invalid {
        /// Where the text came from ([`Config::from_toml_str`]'s `origin`); empty when
        /// [`Config::validate`] is called directly.
        origin: String,
        /// The dotted key, e.g. `map.cell_m`.
        key: String,
        /// The refused value, as the message shows it.
        value: String,
        /// What the value must be.
        reason: String,
    },
    /// A value from the command line (`key` names the flag).
    #[error("`{key}` = {value}: {reason}")]
    Value {
        /// The flag's name, e.g. `--timeout-s`.
        key: String,
        /// The refused value, as the message shows it.
        value: String,
        /// What the value must be.
        reason: String,
    },
}

/// A value as an error shows it: a number that `Display` writes out at length (1e-300 is
/// 300 zeros) in its short form.
fn shown(value: impl std::fmt::Display) -> String {
    let text = value.to_string();
    match text.parse::<f64>() {
        Ok(v) if text.len() > 24 => format!("{v:?}"),
        _ => text,
    }
}

/// A command-line value's error, naming the flag.
fn bad_value(key: &str, value: impl std::fmt::Display, reason: impl Into<String>) -> ConfigError {
    ConfigError::Value {
        key: key.into(),
        value: shown(value),
        reason: reason.into(),
    }
}

fn invalid(key: &str, value: impl std::fmt::Display, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        origin: String::new(),
        key: key.into(),
        value: shown(value),
        reason: reason.into(),
    }
}

/// A whole dmloc graph's configuration, one field per TOML table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `[topics]`: where the services live.
    pub topics: Topics,
    /// `[map]`: the belief grid's extent and resolution.
    pub map: Map,
    /// `[motion]`: odometry noise and the motion kernel.
    pub motion: Motion,
    /// `[sensor]`: the likelihood floor.
    pub sensor: Sensor,
    /// `[extract]`: how the published pose is read off the belief.
    pub extract: ExtractParams,
    /// `[recovery]`: uniform mass injected to recover from a wrong belief.
    pub recovery: RecoveryParams,
    /// `[grid]`: the grid service (backend, start pose, pose file, odometry checks).
    pub grid: Grid,
    /// `[source]`: the ingest service's frames and odometry.
    pub source: Source,
    /// `[model]`: the heatmap network the inference service runs.
    pub model: Model,
    /// `[supervisor]`: shutdown, readiness, metrics and restart policies.
    pub supervisor: Supervisor,
    /// `[ros2]`: the optional ROS 2 bridge.
    pub ros2: Ros2,
}

/// Names of the shared-memory topics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Topics {
    /// All services live under `{prefix}/…`; `DMLOC_PREFIX` overrides it.
    pub prefix: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            prefix: "dmloc".into(),
        }
    }
}

/// The belief grid's place in the `map` frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Map {
    /// Map-frame position of the outer corner of cell (0, 0), metres.
    pub origin_m: [f64; 2],
    /// Side of one square cell, metres.
    pub cell_m: f64,
    /// Cells along x and y.
    pub size_cells: [usize; 2],
    /// Heading channels Θ over 360°.
    pub theta_bins: usize,
    /// Storeys on the same structural grid (1: a single level). The belief holds one
    /// `[Θ × Y × X]` volume per floor.
    pub floors: usize,
    /// The ramps between consecutive floors.
    pub ramps: Vec<RampConfig>,
}

/// Which way a ramp climbs, in the map frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Uphill {
    /// Toward +x.
    #[serde(rename = "+x")]
    PlusX,
    /// Toward −x.
    #[serde(rename = "-x")]
    MinusX,
    /// Toward +y.
    #[serde(rename = "+y")]
    PlusY,
    /// Toward −y.
    #[serde(rename = "-y")]
    MinusY,
}

/// One ramp: its footprint in the map frame (the same on both floors), the floor at its
/// foot and the way up. On it the floor is a function of the position: past the
/// midpoint toward the top, the upper floor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RampConfig {
    /// The floor at its foot (0 = the lowest); it climbs to `lower + 1`.
    pub lower: usize,
    /// The footprint's corner with the smallest x and y, m.
    pub min_m: [f64; 2],
    /// The opposite corner, m.
    pub max_m: [f64; 2],
    /// `"+x"`, `"-x"`, `"+y"` or `"-y"`.
    pub uphill: Uphill,
}

impl Default for Map {
    fn default() -> Self {
        Self {
            origin_m: [0.0, 0.0],
            cell_m: 0.5,
            size_cells: [160, 160],
            theta_bins: 36,
            floors: 1,
            ramps: Vec::new(),
        }
    }
}

/// Odometry noise and the motion kernel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Motion {
    /// α1..α4 of Thrun's odometry model, variance form (nav2's alpha1..alpha4).
    pub alpha: [f64; 4],
    /// Largest kernel `[θ, y, x]`, odd sizes (the paper: 15 × 21 × 21).
    pub kernel: [usize; 3],
    /// The exact discrete motion (a turn below one channel steers the drive after it and
    /// turns the reported yaw; sub-cell remainders move with their channel's mass). Off:
    /// the paper's T_t, each channel along its own heading. Off by default (README).
    pub exact_turns: bool,
}

impl Default for Motion {
    fn default() -> Self {
        // The embedded default's calibrated values (see config/default.toml).
        Self {
            alpha: [0.05, 0.002, 0.05, 0.005],
            kernel: [7, 15, 15],
            exact_turns: false,
        }
    }
}

/// The sensor update's use of the likelihood plane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sensor {
    /// Lower bound of the likelihood plane, in (0, 1].
    pub floor: f32,
    /// With one plane per floor: 0 floors each as it comes; in (0, 1] the planes' sum is
    /// floored once and each floor weighted by its plane's mass relative to the likeliest
    /// floor's, never below this (the floor head's evidence bounded apart from the
    /// position's).
    pub floor_evidence: f32,
    /// The plane raised to this power before the floor, in (0, 1]; 1: as it is.
    pub exponent: f32,
    /// `[sensor.confidence]`: planes whose mass is spread over several places are floored
    /// higher (off by default).
    pub confidence: ConfidenceParams,
}

impl Default for Sensor {
    fn default() -> Self {
        Self {
            floor: 0.5,
            floor_evidence: 0.0,
            exponent: 1.0,
            confidence: ConfidenceParams::OFF,
        }
    }
}

/// The grid service: backend, start pose, pose file and odometry plausibility limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Grid {
    /// Which backend holds the belief volume.
    pub backend: BackendChoice,
    /// Upper bound for the belief volume and its scratch copy, MiB.
    pub memory_budget_mib: usize,
    /// Start pose `[x_m, y_m, yaw_rad]` in the map; absent = unknown (uniform belief)
    /// until a client sets one. A warm restart starts from the last published pose instead.
    pub initial_pose: Option<[f64; 3]>,
    /// The floor of `initial_pose` (0 = the lowest); absent: the same pose on every floor.
    pub initial_floor: Option<usize>,
    /// Standard deviation of an initial or set pose in x and y, m.
    pub initial_sigma_m: f64,
    /// Standard deviation of an initial or set pose in heading, rad.
    pub initial_sigma_yaw_rad: f64,
    /// The `belief` topic carries the xy marginal downsampled by this factor per axis.
    pub belief_downsample: usize,
    /// A plane waits at most this long for the odometry up to its stamp, ms; then it is
    /// applied with the odometry there is (and `odom_age_ns` says how old it is).
    pub odometry_wait_ms: u64,
    /// Where the grid keeps its last known pose (rewritten once a second and on stop), so
    /// that the next start of the daemon resumes there; it takes precedence over
    /// `initial_pose`. Absent: nothing is saved.
    pub pose_file: Option<PathBuf>,
    /// Fastest plausible vehicle, m/s: an odometry reading that moves faster than this
    /// since the previous one is refused (counted, never fatal).
    pub max_speed_mps: f64,
    /// Fastest plausible turn, rad/s, likewise.
    pub max_yaw_rate_radps: f64,
}

impl Default for Grid {
    fn default() -> Self {
        Self {
            backend: BackendChoice::Auto,
            memory_budget_mib: 512,
            initial_pose: None,
            initial_floor: None,
            initial_sigma_m: 1.0,
            initial_sigma_yaw_rad: 0.173_205_080_756_887_72, // variance 0.03 rad²
            belief_downsample: 4,
            odometry_wait_ms: 200,
            pose_file: None,
            max_speed_mps: 30.0,
            max_yaw_rate_radps: 3.0,
        }
    }
}

impl Grid {
    /// Covariance of an initial or set pose over (x, y, yaw).
    pub fn initial_covariance(&self) -> [[f64; 3]; 3] {
        let (s, t) = (self.initial_sigma_m, self.initial_sigma_yaw_rad);
        [[s * s, 0.0, 0.0], [0.0, s * s, 0.0], [0.0, 0.0, t * t]]
    }
}

/// Where the ingest service's frames and odometry come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    /// Renders the synthetic car park live along a trajectory.
    Sim,
    /// Replays a dataset directory.
    Replay,
    /// A ROS 2 robot's own sensors: `ros2.image_topic` (`sensor_msgs/msg/Image`) and
    /// `ros2.odom_topic` (`nav_msgs/msg/Odometry`), live over DDS.
    Ros2,
}

/// The sensor source: what the ingest service publishes, and how fast.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Source {
    /// Rendered live or replayed from disk.
    pub kind: SourceKind,
    /// Dataset directory for `replay`.
    pub dataset: Option<PathBuf>,
    /// Which trajectory to drive or replay (1 trains, 2 and 3 test).
    pub trajectory: u32,
    /// 1.0 = sensor rate, 0 = as fast as consumers allow.
    pub real_time_factor: f64,
    /// Camera image `[width, height]`, pixels.
    pub frame_size: [u32; 2],
    /// Camera frames per second.
    pub frame_rate_hz: f64,
    /// Odometry readings per second.
    pub odometry_rate_hz: f64,
    /// Seed of the simulated odometry noise (sim only); absent = the trajectory's own,
    /// so a live run reproduces `dmloc simulate`'s dataset.
    pub seed: Option<u64>,
    /// Stop after this many frames (0 = the whole trajectory).
    pub max_frames: usize,
    /// At `real_time_factor = 0`, after each frame wait until a `likelihood` plane derived
    /// from it is published, so the pipeline sets the pace and no frame is dropped.
    pub wait_for_likelihood: bool,
    /// At `real_time_factor = 0`, after each frame wait until the `pose` derived from it
    /// is published: the whole graph sets the pace (lossless end to end).
    pub wait_for_pose: bool,
    /// Longest wait for that plane before going on (with a warning), seconds.
    pub ack_timeout_s: f64,
    /// Storeys of the simulated car park (sim only; 1 ..= 12): its drives cross floors
    /// over the scissor ramps, so with 2 or more `map.floors` must be the same and
    /// `map.ramps` hold its ramps (`config/storeys.toml`); a one-storey simulation runs
    /// under any `map.floors` (the extra floors keep their share).
    pub floors: u32,
    /// Cameras of the rig, each frame set one sample of `cameras` images of
    /// `frame_size`: 1 (the front camera) or, simulated, 3 (the paper's left, centre and
    /// right front cameras); a replayed set must have this many; `ros2` takes 1.
    pub cameras: u32,
}

impl Source {
    /// Bytes of one RGB8 camera image of `frame_size`.
    pub fn image_bytes(&self) -> usize {
        self.frame_size[0] as usize * self.frame_size[1] as usize * 3
    }

    /// Bytes of one frame set: `cameras` images of `frame_size`.
    pub fn frame_bytes(&self) -> usize {
        self.image_bytes() * self.cameras.max(1) as usize
    }
}

impl Default for Source {
    fn default() -> Self {
        Self {
            kind: SourceKind::Sim,
            dataset: None,
            trajectory: 2,
            real_time_factor: 1.0,
            frame_size: [128, 96],
            frame_rate_hz: 10.0,
            odometry_rate_hz: 50.0,
            seed: None,
            max_frames: 0,
            wait_for_likelihood: false,
            wait_for_pose: false,
            ack_timeout_s: 5.0,
            floors: 1,
            cameras: 1,
        }
    }
}

/// The heatmap sensor model the inference service runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Model {
    /// Weights of the heatmap network; the model card sits beside it.
    pub path: PathBuf,
    /// Likelihood bands summed into the plane (the top n of N).
    pub top_bands: usize,
}

impl Default for Model {
    fn default() -> Self {
        Self {
            path: PathBuf::from("models/heatmap.safetensors"),
            top_bands: 2,
        }
    }
}

/// When the supervisor restarts a service that has exited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never: the service stays stopped or failed.
    Never,
    /// When it failed: a non-zero exit, or any exit of a service other than ingest (only
    /// the source may finish).
    OnFailure,
    /// After every exit, clean ones included.
    Always,
}

/// How the supervisor keeps one service alive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServicePolicy {
    /// When the service is restarted.
    pub restart: RestartPolicy,
    /// At most this many restarts within `window_s`, then the service is failed.
    pub max_restarts: u32,
    /// Length of the window in which `max_restarts` are counted, seconds.
    pub window_s: f64,
    /// First restart delay; doubles per restart up to `max_delay_ms`.
    pub delay_ms: u64,
    /// Longest restart delay, ms.
    pub max_delay_ms: u64,
    /// A running service that publishes nothing for this long is restarted.
    pub progress_deadline_s: f64,
    /// A service that had been publishing for this long before it died was healthy: it
    /// is restarted at once, its delay starts again from `delay_ms`, and the death does
    /// not count toward `max_restarts` (which limits crash loops, not independent
    /// failures).
    pub healthy_after_s: f64,
}

impl Default for ServicePolicy {
    fn default() -> Self {
        Self {
            restart: RestartPolicy::OnFailure,
            max_restarts: 5,
            window_s: 60.0,
            delay_ms: 200,
            max_delay_ms: 5000,
            progress_deadline_s: 10.0,
            healthy_after_s: 3.0,
        }
    }
}

/// The supervisor: shutdown, readiness, metrics, and one restart policy per service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Supervisor {
    /// Time a child gets after SIGTERM before SIGKILL.
    pub grace_s: f64,
    /// Time allowed for the pose stream to come up.
    pub ready_timeout_s: f64,
    /// Serve metrics in the Prometheus text format (`GET /metrics`) on this address,
    /// e.g. "127.0.0.1:9464"; absent: no metrics endpoint. Bind a loopback address unless
    /// the network in between is trusted: the endpoint has no authentication.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub metrics_addr: Option<String>,
    /// Restart policy of the ingest service.
    pub ingest: ServicePolicy,
    /// Restart policy of the inference service.
    pub inference: ServicePolicy,
    /// Restart policy of the grid service.
    pub grid: ServicePolicy,
    /// Restart policy of the ROS 2 bridge (when `ros2.enabled`).
    pub ros2: ServicePolicy,
}

impl Default for Supervisor {
    fn default() -> Self {
        Self {
            grace_s: 3.0,
            ready_timeout_s: 60.0,
            metrics_addr: None,
            ingest: ServicePolicy::default(),
            inference: ServicePolicy::default(),
            grid: ServicePolicy::default(),
            ros2: ServicePolicy::default(),
        }
    }
}

impl Config {
    /// The embedded demo configuration.
    pub fn embedded_default() -> Result<Self, ConfigError> {
        Self::from_toml_str(DEFAULT_TOML, "<embedded default>")
    }

    /// `config/rig.toml` as embedded: the three-storey car park seen by the three-camera
    /// rig, its paths resolved as the file's (against `config/` in the working directory).
    pub fn embedded_rig() -> Result<Self, ConfigError> {
        Self::from_toml_str_in(RIG_TOML, "<embedded config/rig.toml>", Path::new("config"))
    }

    /// Parses and validates; `origin` names the text's source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        cfg.validate().map_err(|e| match e {
            ConfigError::Invalid {
                key, value, reason, ..
            } => ConfigError::Invalid {
                origin: origin.into(),
                key,
                value,
                reason,
            },
            other => other,
        })?;
        Ok(cfg)
    }

    /// Reads, parses and validates the file at `path`. Relative paths written in it
    /// (`model.path`, `source.dataset`, `grid.pose_file`) resolve against the file's own
    /// directory, so a config and the files it names move together; values the file does
    /// not set keep the defaults, which are relative to the working directory like the
    /// embedded default's.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text =
            read_limited(path, files::CONFIG_MAX_BYTES).map_err(|error| ConfigError::Read {
                path: path.into(),
                error,
            })?;
        Self::from_toml_str_in(
            &text,
            &path.display().to_string(),
            path.parent().unwrap_or(Path::new("")),
        )
    }

    /// [`Self::from_toml_str`], with the relative paths the text writes resolved against
    /// `base` (a config file's directory).
    pub fn from_toml_str_in(text: &str, origin: &str, base: &Path) -> Result<Self, ConfigError> {
        let mut cfg = Self::from_toml_str(text, origin)?;
        // The text parsed above, so it parses as a table too.
        let table: toml::Table = toml::from_str(text).unwrap_or_default();
        let written = |section: &str, key: &str| {
            table
                .get(section)
                .and_then(|s| s.as_table())
                .is_some_and(|s| s.contains_key(key))
        };
        if written("model", "path") {
            cfg.model.path = resolve(base, &cfg.model.path);
        }
        if written("source", "dataset")
            && let Some(d) = &cfg.source.dataset
        {
            cfg.source.dataset = Some(resolve(base, d));
        }
        if written("grid", "pose_file")
            && let Some(f) = &cfg.grid.pose_file
        {
            cfg.grid.pose_file = Some(resolve(base, f));
        }
        Ok(cfg)
    }

    /// Makes every relative path absolute against `dir` (the supervisor does this with its
    /// working directory before it hands the config to its children, whose config file
    /// is a descriptor and has no directory of its own).
    pub fn absolute_paths(&mut self, dir: &Path) {
        self.model.path = resolve(dir, &self.model.path);
        if let Some(d) = &self.source.dataset {
            self.source.dataset = Some(resolve(dir, d));
        }
        if let Some(f) = &self.grid.pose_file {
            self.grid.pose_file = Some(resolve(dir, f));
        }
    }

    /// The topic prefix after the `DMLOC_PREFIX` override.
    pub fn effective_prefix(&self) -> String {
        std::env::var(PREFIX_ENV)
            .ok()
            .filter(|p| !p.is_empty())
            .unwrap_or_else(|| self.topics.prefix.clone())
    }

    /// The belief grid's geometry, from `[map]`.
    pub fn geometry(&self) -> GridGeometry {
        let m = &self.map;
        GridGeometry {
            origin_x_m: m.origin_m[0],
            origin_y_m: m.origin_m[1],
            cell_m: m.cell_m,
            nx: m.size_cells[0],
            ny: m.size_cells[1],
            ntheta: m.theta_bins,
        }
    }

    /// The storeys and their ramps in grid cells: each ramp's footprint covers the
    /// cells whose centres lie inside it.
    pub fn floors(&self) -> Floors {
        let g = self.geometry();
        let to_cells = |lo: f64, hi: f64, origin: f64, n: usize| {
            let a = ((lo - origin) / g.cell_m - 0.5).ceil().max(0.0) as usize;
            let b = (((hi - origin) / g.cell_m - 0.5).floor() + 1.0).clamp(0.0, n as f64) as usize;
            (a.min(n), b)
        };
        let ramps = self
            .map
            .ramps
            .iter()
            .map(|r| {
                let (ix0, ix1) = to_cells(r.min_m[0], r.max_m[0], g.origin_x_m, g.nx);
                let (iy0, iy1) = to_cells(r.min_m[1], r.max_m[1], g.origin_y_m, g.ny);
                Ramp {
                    lower: r.lower,
                    region: CellRect { ix0, ix1, iy0, iy1 },
                    uphill: match r.uphill {
                        Uphill::PlusX => dmloc_grid::Uphill::PlusX,
                        Uphill::MinusX => dmloc_grid::Uphill::MinusX,
                        Uphill::PlusY => dmloc_grid::Uphill::PlusY,
                        Uphill::MinusY => dmloc_grid::Uphill::MinusY,
                    },
                }
            })
            .collect();
        Floors {
            count: self.map.floors,
            ramps,
        }
    }

    /// Everything the Markov filter needs, from `[map]`, `[motion]`, `[sensor]`, `[extract]`
    /// and `[recovery]`.
    pub fn filter_params(&self) -> FilterParams {
        let a = self.motion.alpha;
        let [kt, ky, kx] = self.motion.kernel;
        FilterParams {
            geometry: self.geometry(),
            noise: MotionNoise {
                alpha1: a[0],
                alpha2: a[1],
                alpha3: a[2],
                alpha4: a[3],
            },
            kernel: KernelLimits {
                theta: kt,
                y: ky,
                x: kx,
            },
            sensor_floor: self.sensor.floor,
            floor_evidence: self.sensor.floor_evidence,
            sensor_exponent: self.sensor.exponent,
            confidence: self.sensor.confidence,
            extract: self.extract,
            recovery: self.recovery,
            exact_turns: self.motion.exact_turns,
        }
    }

    /// Checks every value a parse cannot; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_map()?;
        self.validate_motion()?;
        self.validate_sensor()?;
        self.validate_grid()?;
        self.validate_source()?;
        self.validate_supervisor()?;
        self.ros2.validate()?;
        self.validate_library()?;
        Ok(())
    }

    /// The map's larger side, m: no radius or spread may exceed it.
    fn map_side_m(&self) -> f64 {
        let m = &self.map;
        m.size_cells[0].max(m.size_cells[1]) as f64 * m.cell_m
    }

    /// `[topics]` and `[map]`, and the belief's memory against `grid.memory_budget_mib`.
    fn validate_map(&self) -> Result<(), ConfigError> {
        check_prefix("topics.prefix", &self.topics.prefix)?;
        let m = &self.map;
        if !(m.cell_m.is_finite() && m.cell_m > 0.0) {
            return Err(invalid("map.cell_m", m.cell_m, "must be > 0"));
        }
        in_range("map.cell_m", m.cell_m, MIN_CELL_M, MAX_CELL_M)?;
        if m.origin_m.iter().any(|v| !v.is_finite()) {
            return Err(invalid(
                "map.origin_m",
                format!("{:?}", m.origin_m),
                "must be finite",
            ));
        }
        if m.origin_m.iter().any(|v| v.abs() > MAX_COORDINATE_M) {
            return Err(invalid(
                "map.origin_m",
                format!("{:?}", m.origin_m),
                format!("must be within ±{MAX_COORDINATE_M} m"),
            ));
        }
        if m.size_cells.contains(&0) {
            return Err(invalid(
                "map.size_cells",
                format!("{:?}", m.size_cells),
                "both sizes must be ≥ 1",
            ));
        }
        if m.size_cells.iter().any(|&n| n > MAX_SIZE_CELLS) {
            return Err(invalid(
                "map.size_cells",
                format!("{:?}", m.size_cells),
                format!("both sizes must be at most {MAX_SIZE_CELLS}"),
            ));
        }
        if m.theta_bins < 4 {
            return Err(invalid("map.theta_bins", m.theta_bins, "must be ≥ 4"));
        }
        if m.theta_bins > MAX_THETA_BINS {
            return Err(invalid(
                "map.theta_bins",
                m.theta_bins,
                format!("must be at most {MAX_THETA_BINS}"),
            ));
        }
        // The belief and its scratch copy, with checked arithmetic (a product that
        // overflows is as refused as one over the budget).
        if !(1..=MAX_FLOORS).contains(&m.floors) {
            return Err(invalid(
                "map.floors",
                m.floors,
                format!("must be 1..={MAX_FLOORS}"),
            ));
        }
        let need_bytes = m.size_cells[0]
            .checked_mul(m.size_cells[1])
            .and_then(|n| n.checked_mul(m.theta_bins))
            .and_then(|n| n.checked_mul(m.floors))
            .and_then(|n| n.checked_mul(2 * std::mem::size_of::<f32>()));
        let budget_bytes = self.grid.memory_budget_mib.saturating_mul(1 << 20);
        if need_bytes.is_none_or(|b| b > budget_bytes) {
            let need = need_bytes.map_or_else(
                || "more than the address space".to_owned(),
                |b| format!("{} MiB", b.div_ceil(1 << 20)),
            );
            return Err(invalid(
                "map.size_cells",
                format!(
                    "{:?} × {} bins × {} floors",
                    m.size_cells, m.theta_bins, m.floors
                ),
                format!(
                    "the belief and its scratch copy need {need}, over grid.memory_budget_mib = {}",
                    self.grid.memory_budget_mib
                ),
            ));
        }
        let (w_m, h_m) = self.geometry().extent_m();
        let (x0, y0) = (m.origin_m[0], m.origin_m[1]);
        for (k, r) in m.ramps.iter().enumerate() {
            let finite = r.min_m.iter().chain(&r.max_m).all(|v| v.is_finite());
            if !finite || r.min_m[0] >= r.max_m[0] || r.min_m[1] >= r.max_m[1] {
                return Err(invalid(
                    &format!("map.ramps[{k}]"),
                    format!("min_m {:?}, max_m {:?}", r.min_m, r.max_m),
                    "min_m must be below max_m in x and y, both finite",
                ));
            }
            let inside = r.min_m[0] >= x0
                && r.min_m[1] >= y0
                && r.max_m[0] <= x0 + w_m
                && r.max_m[1] <= y0 + h_m;
            if !inside {
                return Err(invalid(
                    &format!("map.ramps[{k}]"),
                    format!("min_m {:?}, max_m {:?}", r.min_m, r.max_m),
                    format!(
                        "must lie inside the map, [{x0}, {}] × [{y0}, {}] m",
                        x0 + w_m,
                        y0 + h_m
                    ),
                ));
            }
        }
        self.floors()
            .validate(&self.geometry())
            .map_err(|e| invalid("map.ramps", m.ramps.len(), e.to_string()))?;
        Ok(())
    }

    /// `[motion]`: the noise α and the kernel sizes.
    fn validate_motion(&self) -> Result<(), ConfigError> {
        let m = &self.map;
        for (i, a) in self.motion.alpha.iter().enumerate() {
            if !(a.is_finite() && *a >= 0.0) {
                return Err(invalid(
                    &format!("motion.alpha[{i}]"),
                    a,
                    "must be finite and ≥ 0",
                ));
            }
            in_range(&format!("motion.alpha[{i}]"), *a, 0.0, MAX_ALPHA)?;
        }
        for (k, name) in self.motion.kernel.iter().zip(["theta", "y", "x"]) {
            if k % 2 == 0 {
                return Err(invalid(
                    "motion.kernel",
                    format!("{:?}", self.motion.kernel),
                    format!("the {name} size must be odd"),
                ));
            }
        }
        for (k, (name, cells)) in self.motion.kernel.iter().zip([
            ("theta", m.theta_bins),
            ("y", m.size_cells[1]),
            ("x", m.size_cells[0]),
        ]) {
            // A kernel wider than twice the map (plus the centre) only blurs outside it.
            if *k > MAX_KERNEL || *k > 2 * cells + 1 {
                return Err(invalid(
                    "motion.kernel",
                    format!("{:?}", self.motion.kernel),
                    format!(
                        "the {name} size must be at most {MAX_KERNEL} and at most 2 × the map's {cells} cells + 1"
                    ),
                ));
            }
        }
        if self.motion.kernel[0] > m.theta_bins {
            return Err(invalid(
                "motion.kernel",
                format!("{:?}", self.motion.kernel),
                format!(
                    "the theta size must not exceed map.theta_bins ({})",
                    m.theta_bins
                ),
            ));
        }
        Ok(())
    }

    /// `[sensor]`, `[extract]` and `[recovery]`.
    fn validate_sensor(&self) -> Result<(), ConfigError> {
        let map_m = self.map_side_m();
        let f = self.sensor.floor;
        if !(f > 0.0 && f <= 1.0) {
            return Err(invalid("sensor.floor", f, "must be in (0, 1]"));
        }
        let fe = self.sensor.floor_evidence;
        if !(0.0..=1.0).contains(&fe) {
            return Err(invalid("sensor.floor_evidence", fe, "must be in [0, 1]"));
        }
        let x = self.sensor.exponent;
        if !(x > 0.0 && x <= 1.0) {
            return Err(invalid("sensor.exponent", x, "must be in (0, 1]"));
        }
        let c = &self.sensor.confidence;
        if !(c.radius_m.is_finite() && c.radius_m > 0.0 && c.radius_m <= map_m) {
            return Err(invalid(
                "sensor.confidence.radius_m",
                c.radius_m,
                format!("must be > 0 and no larger than the map ({map_m} m)"),
            ));
        }
        if !(0.0..=1.0).contains(&c.full_above) {
            return Err(invalid(
                "sensor.confidence.full_above",
                c.full_above,
                "must be in [0, 1] (0: off)",
            ));
        }
        if c.is_on() && !(0.0 <= c.none_below && c.none_below < c.full_above) {
            return Err(invalid(
                "sensor.confidence.none_below",
                c.none_below,
                format!("must be in [0, full_above = {})", c.full_above),
            ));
        }
        let e = &self.extract;
        for (key, v) in [
            ("extract.fit_radius_m", e.fit_radius_m),
            ("extract.mode_separation_m", e.mode_separation_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(key, v, "must be > 0"));
            }
            if v > map_m {
                return Err(invalid(
                    key,
                    v,
                    format!("must be no larger than the map ({map_m} m)"),
                ));
            }
        }
        if e.top_k == 0 {
            return Err(invalid("extract.top_k", 0, "must be ≥ 1"));
        }
        if e.top_k > MAX_TOP_K {
            return Err(invalid(
                "extract.top_k",
                e.top_k,
                format!("must be at most {MAX_TOP_K}"),
            ));
        }
        for (key, v) in [
            ("extract.lost_mass", e.lost_mass),
            ("extract.ambiguous_ratio", e.ambiguous_ratio),
            ("extract.ok_mass", e.ok_mass),
            ("extract.ok_floor_probability", e.ok_floor_probability),
            ("extract.ok_support", e.ok_support),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(key, v, "must be in [0, 1]"));
            }
        }
        if !(e.support_alpha > 0.0 && e.support_alpha <= 1.0) {
            return Err(invalid(
                "extract.support_alpha",
                e.support_alpha,
                "must be in (0, 1]",
            ));
        }
        if !(0.0..=1.0).contains(&e.evidence_floor) {
            return Err(invalid(
                "extract.evidence_floor",
                e.evidence_floor,
                "must be in [0, 1] (0: not scored)",
            ));
        }
        if !(e.evidence_alpha > 0.0 && e.evidence_alpha <= 1.0) {
            return Err(invalid(
                "extract.evidence_alpha",
                e.evidence_alpha,
                "must be in (0, 1]",
            ));
        }
        if let Some(n) = e.ok_evidence_nats
            && !(n.is_finite() && (-100.0..=100.0).contains(&n))
        {
            return Err(invalid(
                "extract.ok_evidence_nats",
                n,
                "must be in [-100, 100] nats",
            ));
        }
        if let Some(n) = e.ok_evidence_nats
            && e.evidence_floor == 0.0
        {
            return Err(invalid(
                "extract.ok_evidence_nats",
                n,
                "needs extract.evidence_floor > 0 (the evidence is not scored without it)",
            ));
        }
        if e.ok_mass < e.lost_mass {
            return Err(invalid(
                "extract.ok_mass",
                e.ok_mass,
                format!("must be ≥ extract.lost_mass ({})", e.lost_mass),
            ));
        }
        if !(e.covariance_scale.is_finite() && (0.01..=1e4).contains(&e.covariance_scale)) {
            return Err(invalid(
                "extract.covariance_scale",
                e.covariance_scale,
                "must be in [0.01, 10000]",
            ));
        }
        if let Some(h) = e.heading_covariance_scale
            && !(h.is_finite() && (0.01..=1e4).contains(&h))
        {
            return Err(invalid(
                "extract.heading_covariance_scale",
                h,
                "must be in [0.01, 10000]",
            ));
        }
        let r = &self.recovery;
        for (key, v) in [
            ("recovery.base_weight", r.base_weight),
            ("recovery.max_weight", r.max_weight),
            ("recovery.unsupported_weight", r.unsupported_weight),
        ] {
            if !(0.0..=0.5).contains(&v) {
                return Err(invalid(key, v, "must be in [0, 0.5]"));
            }
        }
        if !(r.alpha_slow > 0.0 && r.alpha_slow < r.alpha_fast && r.alpha_fast <= 1.0) {
            return Err(invalid(
                "recovery.alpha_slow",
                format!("{} (alpha_fast {})", r.alpha_slow, r.alpha_fast),
                "need 0 < alpha_slow < alpha_fast ≤ 1",
            ));
        }
        for (key, v) in [
            ("recovery.from_plane", r.from_plane),
            ("recovery.unsupported_below", r.unsupported_below),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(key, v, "must be in [0, 1]"));
            }
        }
        let s = &r.relocaliser;
        if !(0.0..=1.0).contains(&s.sensor_floor) {
            return Err(invalid(
                "recovery.relocaliser.sensor_floor",
                s.sensor_floor,
                "must be in [0, 1] (0: off)",
            ));
        }
        if !(0.0..=0.5).contains(&s.base_weight) {
            return Err(invalid(
                "recovery.relocaliser.base_weight",
                s.base_weight,
                "must be in [0, 0.5]",
            ));
        }
        if !(s.switch_nats.is_finite() && s.switch_nats > 0.0 && s.switch_nats <= 1e4) {
            return Err(invalid(
                "recovery.relocaliser.switch_nats",
                s.switch_nats,
                "must be in (0, 10000]",
            ));
        }
        if !(s.doubt_nats.is_finite() && (0.0..=1e4).contains(&s.doubt_nats)) {
            return Err(invalid(
                "recovery.relocaliser.doubt_nats",
                s.doubt_nats,
                "must be in [0, 10000] (0: never)",
            ));
        }
        if !(s.drift_nats.is_finite() && (0.0..=100.0).contains(&s.drift_nats)) {
            return Err(invalid(
                "recovery.relocaliser.drift_nats",
                s.drift_nats,
                "must be in [0, 100]",
            ));
        }
        if !(0.0..=1.0).contains(&s.from_plane) {
            return Err(invalid(
                "recovery.relocaliser.from_plane",
                s.from_plane,
                "must be in [0, 1]",
            ));
        }
        if !(0.0..=1.0).contains(&s.score_floor) {
            return Err(invalid(
                "recovery.relocaliser.score_floor",
                s.score_floor,
                "must be in [0, 1] (0: the tracked belief's floor)",
            ));
        }
        Ok(())
    }

    /// `[grid]`: start pose and its spread, downsampling, odometry limits.
    fn validate_grid(&self) -> Result<(), ConfigError> {
        let m = &self.map;
        let map_m = self.map_side_m();
        let geom = self.geometry();
        let g = &self.grid;
        for (key, v) in [
            ("grid.initial_sigma_m", g.initial_sigma_m),
            ("grid.initial_sigma_yaw_rad", g.initial_sigma_yaw_rad),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(key, v, "must be > 0"));
            }
        }
        in_range("grid.initial_sigma_m", g.initial_sigma_m, 0.0, map_m)?;
        in_range(
            "grid.initial_sigma_yaw_rad",
            g.initial_sigma_yaw_rad,
            0.0,
            std::f64::consts::TAU,
        )?;
        if g.memory_budget_mib > MAX_MEMORY_BUDGET_MIB {
            return Err(invalid(
                "grid.memory_budget_mib",
                g.memory_budget_mib,
                format!("must be at most {MAX_MEMORY_BUDGET_MIB}"),
            ));
        }
        if g.odometry_wait_ms > MAX_DURATION_MS {
            return Err(invalid(
                "grid.odometry_wait_ms",
                g.odometry_wait_ms,
                "must be at most a day (86400000)",
            ));
        }
        for (key, v, hi) in [
            ("grid.max_speed_mps", g.max_speed_mps, MAX_SPEED_MPS),
            (
                "grid.max_yaw_rate_radps",
                g.max_yaw_rate_radps,
                MAX_YAW_RATE_RADPS,
            ),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= hi) {
                return Err(invalid(key, v, format!("must be > 0 and at most {hi}")));
            }
        }
        if let Some(p) = g.initial_pose {
            let (w_m, h_m) = geom.extent_m();
            let inside = p.iter().all(|v| v.is_finite())
                && (geom.origin_x_m..=geom.origin_x_m + w_m).contains(&p[0])
                && (geom.origin_y_m..=geom.origin_y_m + h_m).contains(&p[1]);
            if !inside {
                return Err(invalid(
                    "grid.initial_pose",
                    format!("{p:?}"),
                    "must be finite and inside the map",
                ));
            }
        }
        if let Some(f) = g.initial_floor
            && f >= m.floors
        {
            return Err(invalid(
                "grid.initial_floor",
                f,
                format!(
                    "the map has {} floors (map.floors), 0 is the lowest",
                    m.floors
                ),
            ));
        }
        if g.belief_downsample == 0 || g.belief_downsample > m.size_cells[0].min(m.size_cells[1]) {
            return Err(invalid(
                "grid.belief_downsample",
                g.belief_downsample,
                "must be ≥ 1 and at most the map's smaller size in cells",
            ));
        }
        Ok(())
    }

    /// `[source]` and `[model]`.
    fn validate_source(&self) -> Result<(), ConfigError> {
        let s = &self.source;
        if s.kind == SourceKind::Replay && s.dataset.is_none() {
            return Err(invalid(
                "source.dataset",
                "(missing)",
                "required when source.kind = \"replay\"",
            ));
        }
        if s.kind == SourceKind::Ros2 && self.ros2.image_topic.is_empty() {
            return Err(invalid(
                "ros2.image_topic",
                "\"\"",
                "required when source.kind = \"ros2\"",
            ));
        }
        if let Some(reason) = real_time_factor_problem(s.real_time_factor) {
            return Err(invalid(
                "source.real_time_factor",
                s.real_time_factor,
                reason,
            ));
        }
        if !(s.ack_timeout_s.is_finite()
            && s.ack_timeout_s > 0.0
            && s.ack_timeout_s <= MAX_DURATION_S)
        {
            return Err(invalid(
                "source.ack_timeout_s",
                s.ack_timeout_s,
                "must be > 0 and at most a day (86400)",
            ));
        }
        if s.frame_size.contains(&0) || s.frame_size.iter().any(|&v| v > 8192) {
            return Err(invalid(
                "source.frame_size",
                format!("{:?}", s.frame_size),
                "both sizes must be in 1..=8192",
            ));
        }
        for (key, v) in [
            ("source.frame_rate_hz", s.frame_rate_hz),
            ("source.odometry_rate_hz", s.odometry_rate_hz),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= MAX_RATE_HZ) {
                return Err(invalid(
                    key,
                    v,
                    format!("must be > 0 and at most {MAX_RATE_HZ} Hz"),
                ));
            }
        }
        if !(1..=MAX_SIM_FLOORS).contains(&s.floors) {
            return Err(invalid(
                "source.floors",
                s.floors,
                format!("must be in 1..={MAX_SIM_FLOORS}"),
            ));
        }
        if !(1..=MAX_CAMERAS).contains(&s.cameras) {
            return Err(invalid(
                "source.cameras",
                s.cameras,
                format!("must be in 1..={MAX_CAMERAS}"),
            ));
        }
        if s.kind == SourceKind::Sim && !matches!(s.cameras, 1 | 3) {
            return Err(invalid(
                "source.cameras",
                s.cameras,
                "the simulated vehicle has 1 front camera or the 3-camera front rig",
            ));
        }
        if s.kind == SourceKind::Ros2 && s.cameras != 1 {
            return Err(invalid(
                "source.cameras",
                s.cameras,
                "the ROS 2 source takes one camera (ros2.image_topic)",
            ));
        }
        // (A belief over more floors than a one-storey simulation is harmless: they keep
        // their equal share. A multi-storey one needs its floors in the belief.)
        if s.kind == SourceKind::Sim && s.floors >= 2 && s.floors as usize != self.map.floors {
            return Err(invalid(
                "source.floors",
                s.floors,
                format!(
                    "the simulated car park has {} storeys but map.floors = {}: the belief needs one volume per floor (config/storeys.toml has both)",
                    s.floors, self.map.floors
                ),
            ));
        }
        if s.kind == SourceKind::Sim && s.floors >= 2 && self.map.ramps.len() + 1 < self.map.floors
        {
            return Err(invalid(
                "map.ramps",
                self.map.ramps.len(),
                format!(
                    "the simulated car park of {} storeys has {} ramps; give each (config/storeys.toml)",
                    s.floors,
                    s.floors - 1
                ),
            ));
        }
        if self.model.top_bands == 0 {
            return Err(invalid("model.top_bands", 0, "must be ≥ 1"));
        }
        if self.model.top_bands > MAX_TOP_BANDS {
            return Err(invalid(
                "model.top_bands",
                self.model.top_bands,
                format!("must be at most {MAX_TOP_BANDS}"),
            ));
        }
        Ok(())
    }

    /// `[supervisor]`: timeouts, metrics address, restart policies.
    fn validate_supervisor(&self) -> Result<(), ConfigError> {
        let sup = &self.supervisor;
        for (key, v) in [
            ("supervisor.grace_s", sup.grace_s),
            ("supervisor.ready_timeout_s", sup.ready_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= MAX_DURATION_S) {
                return Err(invalid(key, v, "must be > 0 and at most a day (86400)"));
            }
        }
        if let Some(addr) = &sup.metrics_addr
            && addr.parse::<std::net::SocketAddr>().is_err()
        {
            return Err(invalid(
                "supervisor.metrics_addr",
                addr,
                "must be an IP address and port, e.g. \"127.0.0.1:9464\"",
            ));
        }
        for (name, pol) in [
            ("ingest", &sup.ingest),
            ("inference", &sup.inference),
            ("grid", &sup.grid),
            ("ros2", &sup.ros2),
        ] {
            if !(pol.window_s.is_finite() && pol.window_s > 0.0 && pol.window_s <= MAX_DURATION_S) {
                return Err(invalid(
                    &format!("supervisor.{name}.window_s"),
                    pol.window_s,
                    "must be > 0 and at most a day (86400)",
                ));
            }
            if !(pol.progress_deadline_s.is_finite()
                && pol.progress_deadline_s > 0.0
                && pol.progress_deadline_s <= MAX_DURATION_S)
            {
                return Err(invalid(
                    &format!("supervisor.{name}.progress_deadline_s"),
                    pol.progress_deadline_s,
                    "must be > 0 and at most a day (86400)",
                ));
            }
            if !(pol.healthy_after_s.is_finite()
                && pol.healthy_after_s > 0.0
                && pol.healthy_after_s <= MAX_DURATION_S)
            {
                return Err(invalid(
                    &format!("supervisor.{name}.healthy_after_s"),
                    pol.healthy_after_s,
                    "must be > 0 and at most a day (86400)",
                ));
            }
            if pol.delay_ms > MAX_DURATION_MS {
                return Err(invalid(
                    &format!("supervisor.{name}.delay_ms"),
                    pol.delay_ms,
                    "must be at most a day (86400000)",
                ));
            }
            if pol.max_delay_ms > MAX_DURATION_MS {
                return Err(invalid(
                    &format!("supervisor.{name}.max_delay_ms"),
                    pol.max_delay_ms,
                    "must be at most a day (86400000)",
                ));
            }
            if pol.max_delay_ms < pol.delay_ms {
                return Err(invalid(
                    &format!("supervisor.{name}.max_delay_ms"),
                    pol.max_delay_ms,
                    format!("must be ≥ delay_ms ({})", pol.delay_ms),
                ));
            }
        }
        Ok(())
    }

    /// What the filter library itself refuses, under the config's key names.
    fn validate_library(&self) -> Result<(), ConfigError> {
        // Whatever the grid library itself refuses, with the config's key names.
        self.filter_params()
            .validate()
            .map_err(|e| invalid("map/motion/sensor/extract", "", e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err_of(text: &str) -> String {
        Config::from_toml_str(text, "test.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn paths_written_in_a_file_resolve_against_its_directory() {
        let dir = std::env::temp_dir().join(format!("dmloc-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("vehicle.toml");
        std::fs::write(
            &file,
            "[model]\npath = \"m/heatmap.safetensors\"\n[source]\ndataset = \"/abs/data\"\n\
             [grid]\npose_file = \"state/pose\"\n",
        )
        .unwrap();
        let c = Config::load(&file).unwrap();
        assert_eq!(c.model.path, dir.join("m/heatmap.safetensors"));
        assert_eq!(c.source.dataset.as_deref(), Some(Path::new("/abs/data")));
        assert_eq!(c.grid.pose_file, Some(dir.join("state/pose")));
        // What the file does not set keeps the default, relative to the working directory.
        std::fs::write(&file, "[grid]\nbackend = \"cpu\"\n").unwrap();
        let c = Config::load(&file).unwrap();
        assert_eq!(c.model.path, Model::default().path);
        let mut c = c;
        c.absolute_paths(Path::new("/run/dmloc"));
        assert_eq!(
            c.model.path,
            Path::new("/run/dmloc/models/heatmap.safetensors")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The exact discrete motion is off unless asked for, and reaches the filter when it is.
    #[test]
    fn exact_turns_is_off_by_default_and_reaches_the_filter() {
        assert!(
            !Config::embedded_default()
                .unwrap()
                .filter_params()
                .exact_turns
        );
        assert!(!Config::embedded_rig().unwrap().filter_params().exact_turns);
        let c = Config::from_toml_str("[motion]\nexact_turns = true\n", "test.toml").unwrap();
        assert!(c.filter_params().exact_turns);
        assert!(err_of("[motion]\nexact_turns = 1\n").contains("exact_turns"));
    }

    #[test]
    fn embedded_default_is_valid() {
        let c = Config::embedded_default().unwrap();
        assert!(c.geometry().validate().is_ok());
    }

    /// The demo's default, the paper's setting: three storeys, the rig, its model, the
    /// path resolved as the file's own.
    #[test]
    fn the_embedded_rig_is_the_papers_setting() {
        let c = Config::embedded_rig().unwrap();
        assert_eq!((c.map.floors, c.source.floors, c.source.cameras), (3, 3, 3));
        assert_eq!(c.map.ramps.len(), 2);
        assert_eq!(
            c.model.path,
            Path::new("config/../models/heatmap_rig.safetensors")
        );
        assert_eq!(c.source.frame_bytes(), 3 * c.source.image_bytes());
        // The rig's own sensor floor (tuned on its validation drive), one camera's beside it.
        let d = Config::embedded_default().unwrap();
        assert_eq!(c.sensor.floor, 0.75);
        assert_eq!((c.sensor.exponent, d.sensor.exponent), (1.0, 1.0));
        assert_eq!(d.sensor.floor, 0.5);
        assert_eq!(c.sensor.floor_evidence, 0.9);
        assert_eq!(d.sensor.floor_evidence, 0.0);
        // Its heading channels, covariance scale and ok_mass likewise (chosen on the same
        // drive), and the other extraction keys still the default's.
        assert_eq!((c.map.theta_bins, d.map.theta_bins), (72, 36));
        assert_eq!(c.extract.covariance_scale, 1.07);
        assert_eq!(c.extract.heading_covariance_scale, Some(0.39));
        assert_eq!(d.extract.covariance_scale, 1.7);
        assert_eq!(d.extract.heading_covariance_scale, None);
        assert_eq!(c.extract.ok_mass, 0.40);
        assert_eq!(d.extract.ok_mass, 0.8);
        assert_eq!(c.extract.lost_mass, d.extract.lost_mass);
        // A rig the simulated vehicle does not have is refused, naming the key.
        let e = Config::from_toml_str("[source]\ncameras = 2\n", "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("source.cameras"), "{e}");
        let e = Config::from_toml_str("[grid]\ninitial_floor = 1\n", "x")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("grid.initial_floor") && e.contains("map.floors"),
            "{e}"
        );
    }

    #[test]
    fn shipped_configs_are_valid() {
        for f in ["default.toml", "paper.toml", "storeys.toml", "rig.toml"] {
            let p = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../config")
                .join(f);
            Config::load(&p).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
        let paper =
            Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper.toml"))
                .unwrap();
        let g = paper.geometry();
        assert_eq!((g.ntheta, g.ny, g.nx), (72, 256, 256));
        assert_eq!(paper.motion.kernel, [15, 21, 21]);
    }

    /// One source of defaults: a key a user leaves out gets exactly what the embedded
    /// default file says, because the code's defaults are that file's values.
    #[test]
    fn code_defaults_are_the_embedded_default_file() {
        let file = Config::embedded_default().unwrap();
        let code = Config::default();
        if file != code {
            panic!(
                "config/default.toml and the code's defaults differ:\n--- file\n{}\n--- code\n{}",
                toml::to_string(&file).unwrap(),
                toml::to_string(&code).unwrap()
            );
        }
        // A partial config overlays the embedded default key by key.
        let partial = Config::from_toml_str("[sensor]\nfloor = 0.3\n", "x").unwrap();
        assert_eq!(partial.motion, file.motion);
        assert_eq!(partial.sensor.floor, 0.3);
    }

    /// The three-storey example validates, and a simulated building whose storeys the
    /// belief does not have is refused with both keys named.
    #[test]
    fn storeys_example_validates_and_a_floor_mismatch_names_both_keys() {
        let text = include_str!("../../../config/storeys.toml");
        let cfg = Config::from_toml_str(text, "storeys.toml").unwrap();
        cfg.validate().unwrap();
        assert_eq!((cfg.map.floors, cfg.source.floors), (3, 3));
        assert_eq!(cfg.floors().ramps.len(), 2);
        let e = err_of("[source]\nfloors = 3\n");
        assert!(
            e.contains("source.floors") && e.contains("map.floors"),
            "{e}"
        );
        let e = err_of("[source]\nfloors = 3\n[map]\nfloors = 3\n");
        assert!(e.contains("map.ramps") && e.contains("2 ramps"), "{e}");
        let e = err_of("[source]\nfloors = 13\n");
        assert!(e.contains("source.floors") && e.contains("1..=12"), "{e}");
    }

    #[test]
    fn empty_file_gives_defaults() {
        assert_eq!(Config::from_toml_str("", "x").unwrap(), Config::default());
    }

    #[test]
    fn errors_name_key_and_value() {
        let e = err_of("[map]\ntheta_bins = 3\n");
        assert!(
            e.contains("map.theta_bins") && e.contains("= 3") && e.contains("test.toml"),
            "{e}"
        );
        let e = err_of("[map]\ncell_m = 0.0\n");
        assert!(e.contains("map.cell_m") && e.contains("must be > 0"), "{e}");
        let e = err_of("[motion]\nkernel = [15, 20, 21]\n");
        assert!(e.contains("motion.kernel") && e.contains("odd"), "{e}");
        let e = err_of("[sensor]\nfloor = 0.0\n");
        assert!(e.contains("sensor.floor"), "{e}");
        let e = err_of("[sensor.confidence]\nnone_below = 0.9\nfull_above = 0.8\n");
        assert!(
            e.contains("sensor.confidence.none_below") && e.contains("0.8"),
            "{e}"
        );
        let e = err_of("[sensor.confidence]\nradius_m = -1.0\n");
        assert!(e.contains("sensor.confidence.radius_m"), "{e}");
        let e = err_of("[sensor.confidence]\nfull_above = 2.0\n");
        assert!(e.contains("sensor.confidence.full_above"), "{e}");
        let e = err_of("[map]\nsize_cells = [4096, 4096]\ntheta_bins = 72\n");
        assert!(e.contains("memory_budget_mib") && e.contains("MiB"), "{e}");
        let e = err_of("[source]\nkind = \"replay\"\n");
        assert!(e.contains("source.dataset"), "{e}");
        let e = err_of("[motion]\nalpha = [0.1, -0.2, 0.1, 0.1]\n");
        assert!(e.contains("motion.alpha[1]"), "{e}");
        let e = err_of("[supervisor.grid]\ndelay_ms = 900\nmax_delay_ms = 100\n");
        assert!(e.contains("supervisor.grid.max_delay_ms"), "{e}");
        let e = err_of("[topics]\nprefix = \"/bad\"\n");
        assert!(e.contains("topics.prefix"), "{e}");
    }

    #[test]
    fn every_size_rate_and_duration_is_bounded() {
        for (text, key) in [
            (
                "[map]\nsize_cells = [2147483648, 2147483648]\n",
                "map.size_cells",
            ),
            (
                "[map]\nsize_cells = [65536, 65536]\ntheta_bins = 720\n[grid]\nmemory_budget_mib = 1048576\n",
                "map.size_cells",
            ),
            ("[map]\ncell_m = 1e-300\n", "map.cell_m"),
            ("[map]\ntheta_bins = 100000\n", "map.theta_bins"),
            ("[map]\norigin_m = [1.7e308, 0.0]\n", "map.origin_m"),
            ("[motion]\nkernel = [7, 15, 1001]\n", "motion.kernel"),
            (
                "[motion]\nalpha = [1e300, 0.0, 0.0, 0.0]\n",
                "motion.alpha[0]",
            ),
            ("[extract]\ntop_k = 9223372036854775807\n", "extract.top_k"),
            ("[extract]\ntop_k = 65\n", "extract.top_k"),
            ("[extract]\nfit_radius_m = 1e5\n", "extract.fit_radius_m"),
            (
                "[extract]\nmode_separation_m = 81.0\n",
                "extract.mode_separation_m",
            ),
            ("[source]\nframe_rate_hz = 1e9\n", "source.frame_rate_hz"),
            (
                "[source]\nodometry_rate_hz = 1001.0\n",
                "source.odometry_rate_hz",
            ),
            (
                "[source]\nreal_time_factor = 1e-300\n",
                "source.real_time_factor",
            ),
            (
                "[source]\nreal_time_factor = 1e4\n",
                "source.real_time_factor",
            ),
            (
                "[source]\nreal_time_factor = -1.0\n",
                "source.real_time_factor",
            ),
            (
                "[source]\nreal_time_factor = nan\n",
                "source.real_time_factor",
            ),
            ("[source]\nack_timeout_s = inf\n", "source.ack_timeout_s"),
            ("[supervisor]\ngrace_s = 1e10\n", "supervisor.grace_s"),
            (
                "[supervisor]\nready_timeout_s = nan\n",
                "supervisor.ready_timeout_s",
            ),
            (
                "[supervisor.grid]\nmax_delay_ms = 18446744073709551615\n",
                "supervisor.grid.max_delay_ms",
            ),
            (
                "[supervisor.ingest]\nhealthy_after_s = 0.0\n",
                "supervisor.ingest.healthy_after_s",
            ),
            (
                "[supervisor.inference]\nwindow_s = 1e30\n",
                "supervisor.inference.window_s",
            ),
            (
                "[grid]\nodometry_wait_ms = 18446744073709551615\n",
                "grid.odometry_wait_ms",
            ),
            (
                "[grid]\nmemory_budget_mib = 18446744073709551615\n",
                "grid.memory_budget_mib",
            ),
            ("[grid]\nmax_speed_mps = 1e308\n", "grid.max_speed_mps"),
            (
                "[grid]\nmax_yaw_rate_radps = 0.0\n",
                "grid.max_yaw_rate_radps",
            ),
            ("[grid]\ninitial_sigma_m = 1e9\n", "grid.initial_sigma_m"),
            ("[model]\ntop_bands = 1000000\n", "model.top_bands"),
            ("[topics]\nprefix = \"a b\"\n", "topics.prefix"),
            ("[topics]\nprefix = \"a//b\"\n", "topics.prefix"),
            ("[topics]\nprefix = \"iox2://x\"\n", "topics.prefix"),
        ] {
            let e = err_of(text);
            assert!(e.contains(&format!("`{key}`")), "{text}: {e}");
        }
        // The edges themselves are accepted.
        for text in [
            "[source]\nreal_time_factor = 0.0\n",
            "[source]\nreal_time_factor = 0.001\n",
            "[source]\nreal_time_factor = 1000.0\nframe_rate_hz = 1000.0\n",
            "[extract]\ntop_k = 64\nfit_radius_m = 80.0\n",
        ] {
            Config::from_toml_str(text, "edge.toml").unwrap_or_else(|e| panic!("{text}: {e}"));
        }
    }

    #[test]
    fn command_line_values_are_checked_by_the_same_rules() {
        for v in [1.8e19, f64::NAN, f64::INFINITY, -1.0, 86_400.5] {
            let e = duration_s("--timeout-s", v).unwrap_err().to_string();
            assert!(e.contains("`--timeout-s`"), "{v}: {e}");
        }
        assert_eq!(
            duration_s("--timeout-s", 1.5).unwrap(),
            std::time::Duration::from_millis(1500)
        );
        assert!(duration_s("--timeout-s", 0.0).is_ok());
        let e = check_real_time_factor("--rtf", 1e-300)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("`--rtf` = ") && e.contains("[0.001, 1000]"),
            "{e}"
        );
        assert!(check_real_time_factor("--rtf", 0.0).is_ok());
    }

    #[test]
    fn unknown_keys_and_bad_types_are_refused() {
        let e = err_of("[map]\ncel_m = 0.5\n");
        assert!(e.contains("cel_m") && e.contains("test.toml"), "{e}");
        let e = err_of("[grid]\nbackend = \"cuda\"\n");
        assert!(e.contains("backend") || e.contains("cuda"), "{e}");
        let e = err_of("[supervisor.ingest]\nrestart = \"sometimes\"\n");
        assert!(e.contains("sometimes"), "{e}");
        let e = err_of("[map\n");
        assert!(e.contains("test.toml"), "{e}");
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = Config::load(Path::new("no/such/dmloc.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no/such/dmloc.toml"), "{e}");
    }

    #[test]
    fn floors_and_ramps_parse_into_cells_and_bad_ones_name_their_key() {
        let cfg = Config::from_toml_str(
            "[map]\nfloors = 3\nramps = [{ lower = 0, min_m = [30.0, 0.0], max_m = [50.0, 6.0], uphill = \"+x\" },\n\
             { lower = 1, min_m = [30.0, 74.0], max_m = [50.0, 80.0], uphill = \"-x\" }]\n",
            "t",
        )
        .unwrap();
        let f = cfg.floors();
        assert_eq!(f.count, 3);
        // 0.5 m cells: centres 30.25 .. 49.75 m → columns 60..100; 0.25 .. 5.75 → rows 0..12.
        assert_eq!(
            f.ramps[0].region,
            CellRect {
                ix0: 60,
                ix1: 100,
                iy0: 0,
                iy1: 12
            }
        );
        assert_eq!(f.ramps[1].uphill, dmloc_grid::Uphill::MinusX);
        for (text, key) in [
            ("[map]\nfloors = 0\n", "map.floors"),
            (
                "[map]\nfloors = 2\nramps = [{ lower = 1, min_m = [0.0, 0.0], max_m = [5.0, 5.0], uphill = \"+y\" }]\n",
                "map.ramps",
            ),
            (
                "[map]\nfloors = 2\nramps = [{ lower = 0, min_m = [5.0, 0.0], max_m = [1.0, 5.0], uphill = \"+y\" }]\n",
                "map.ramps[0]",
            ),
        ] {
            let e = Config::from_toml_str(text, "t").unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        }
        let e = Config::from_toml_str("[map]\nramps = [{ lower = 0, min_m = [0.0, 0.0], max_m = [5.0, 5.0], uphill = \"up\" }]\n", "t").unwrap_err().to_string();
        assert!(e.contains("unknown variant") && e.contains("+x"), "{e}");
    }
}
