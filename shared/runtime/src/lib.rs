//! The start-up every dmloc process shares, so the four binaries behave alike: logging to
//! stderr filtered by `DMLOC_LOG`, the config (a file or the embedded default), an
//! iceoryx2 node created after dead nodes' resources are reclaimed, and a refusal to run
//! a second publisher on a topic that already has one.

#![warn(missing_docs)]

use std::path::Path;

use dmloc_config::{Config, ConfigError};
use dmloc_msgs::iceoryx2::node::Node;
use dmloc_msgs::iceoryx2::prelude::ipc;
use dmloc_msgs::{MsgError, PREFIX_ENV, Topics, cleanup_dead_nodes, create_node, default_config};
use tracing::info;

/// Environment variable with the log filter (`tracing_subscriber::EnvFilter` syntax).
pub const LOG_ENV: &str = "DMLOC_LOG";

/// Why a process could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The config could not be loaded or was refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The topic names, the dead-node cleanup or the iceoryx2 node failed.
    #[error(transparent)]
    Msg(#[from] MsgError),
    /// Another instance already publishes on a topic this one would publish on.
    #[error(
        "another {process} is already publishing on {service}: stop it, or give this instance its own prefix ({PREFIX_ENV} or topics.prefix)"
    )]
    SecondInstance {
        /// The process that already publishes, e.g. `camera-ingest`.
        process: String,
        /// The service that already has a publisher.
        service: String,
    },
}

/// Logs to stderr at `info` unless `DMLOC_LOG` says otherwise (the DDS stack of the ROS
/// 2 bridge at `warn`: its `info` is per socket and per discovered peer). Call once,
/// first.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_env(LOG_ENV).unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new("info,rustdds=warn,ros2_client=warn")
    });
    // A second call (tests) keeps the first subscriber.
    // Colour only on a terminal: the supervisor reads its children's logs through a pipe.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi)
        .with_writer(std::io::stderr)
        .try_init();
}

/// The exit code for a process's outcome; a failure is reported once, as the last line
/// on stderr (`error: …`), where a supervisor or a user sees it.
pub fn exit_code<E: std::fmt::Display>(outcome: Result<(), E>) -> std::process::ExitCode {
    match outcome {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// The config at `path`, or the embedded default.
pub fn load_config(path: Option<&Path>) -> Result<Config, ConfigError> {
    match path {
        Some(p) => Config::load(p),
        None => Config::embedded_default(),
    }
}

/// The topics under the config's effective prefix and a node named `name`, after the
/// resources of dead nodes (a SIGKILLed predecessor) are removed so that their port
/// slots are free.
pub fn start_node(name: &str, cfg: &Config) -> Result<(Node<ipc::Service>, Topics), StartError> {
    let topics = Topics::new(cfg.effective_prefix())?;
    let cleaned = cleanup_dead_nodes(&default_config())?;
    if cleaned.cleaned > 0 {
        info!(
            cleaned = cleaned.cleaned,
            "removed the shared-memory resources of dead nodes"
        );
    }
    let node = create_node(name)?;
    Ok((node, topics))
}

/// Fails when `publishers` (the count on `service` before this process adds its own) is
/// not zero: two instances on one prefix would interleave their streams.
pub fn refuse_second_instance(
    process: &str,
    service: &impl std::fmt::Display,
    publishers: usize,
) -> Result<(), StartError> {
    if publishers > 0 {
        return Err(StartError::SecondInstance {
            process: process.to_owned(),
            service: service.to_string(),
        });
    }
    Ok(())
}

/// The one publisher a stream is taken from. Several may publish on a topic (a restarted
/// source overlaps its dead predecessor; a second instance or a forger may join), but
/// interleaving two streams corrupts what is derived from them (odometry increments,
/// plane order), so samples are taken from the first publisher seen until it is gone.
#[derive(Debug, Clone, Copy, Default)]
pub struct SourcePin<T> {
    current: Option<T>,
}

/// What [`SourcePin::admit`] decided about one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    /// From the pinned publisher.
    Current,
    /// From a new publisher, pinned from now on: the previous one is gone (or there was
    /// none).
    Adopted,
    /// From another publisher while the pinned one still publishes: refuse it.
    Foreign,
}

impl<T: Copy + PartialEq> SourcePin<T> {
    /// No publisher pinned yet.
    pub const fn new() -> Self {
        Self { current: None }
    }

    /// Decides about a sample from `id`; `alive` says whether a publisher still exists
    /// (asked only when `id` is not the pinned one).
    pub fn admit(&mut self, id: T, alive: impl FnOnce(&T) -> bool) -> Admit {
        match self.current {
            Some(c) if c == id => Admit::Current,
            Some(c) if alive(&c) => Admit::Foreign,
            _ => {
                self.current = Some(id);
                Admit::Adopted
            }
        }
    }

    /// The pinned publisher.
    pub fn current(&self) -> Option<T> {
        self.current
    }
}

/// What a service loop does after [`Waker::wait`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Something arrived, or the timeout passed: look at the subscribers.
    Work,
    /// SIGTERM or SIGINT: stop.
    Stop,
}

type Listener = dmloc_msgs::iceoryx2::port::listener::Listener<ipc::Service>;
type WaitSet = dmloc_msgs::iceoryx2::waitset::WaitSet<ipc::Service>;

/// A new waitset for [`Waker::attach`] (the caller owns it: the attachments borrow it).
pub fn waitset() -> Result<WaitSet, WaitError> {
    dmloc_msgs::iceoryx2::prelude::WaitSetBuilder::new()
        .create()
        .map_err(WaitError::Create)
}

/// A service loop's sleep: event listeners attached to one waitset. [`Waker::wait`]
/// returns when one is notified, a timeout passes or a signal arrives, and drains every
/// listener so the next wait blocks again. What every process did by hand, once.
pub struct Waker<'w> {
    waitset: &'w WaitSet,
    listeners: Vec<&'w Listener>,
    _guards: Vec<dmloc_msgs::iceoryx2::waitset::WaitSetGuard<'w, 'w, ipc::Service>>,
}

impl<'w> Waker<'w> {
    /// Attaches `listeners` to `waitset`.
    pub fn attach(waitset: &'w WaitSet, listeners: &[&'w Listener]) -> Result<Self, WaitError> {
        let mut guards = Vec::with_capacity(listeners.len());
        for l in listeners {
            guards.push(waitset.attach_notification(*l).map_err(WaitError::Attach)?);
        }
        Ok(Self {
            waitset,
            listeners: listeners.to_vec(),
            _guards: guards,
        })
    }

    /// Sleeps until a listener is notified or `timeout` passes ([`Wake::Work`]), or
    /// SIGTERM / SIGINT arrives ([`Wake::Stop`]).
    pub fn wait(&self, timeout: std::time::Duration) -> Result<Wake, WaitError> {
        use dmloc_msgs::iceoryx2::prelude::CallbackProgression;
        use dmloc_msgs::iceoryx2::waitset::WaitSetRunResult;
        let result = self
            .waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(WaitError::Run)?;
        for l in &self.listeners {
            l.try_wait(|_| {}).map_err(WaitError::Drain)?;
        }
        Ok(match result {
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => Wake::Stop,
            _ => Wake::Work,
        })
    }
}

/// Waiting for events failed (a signal is not a failure: it is [`Wake::Stop`]).
#[derive(Debug, thiserror::Error)]
pub enum WaitError {
    /// The waitset could not be created.
    #[error("creating a waitset")]
    Create(#[source] dmloc_msgs::iceoryx2::waitset::WaitSetCreateError),
    /// A listener could not be attached (the waitset's capacity, or the OS).
    #[error("attaching a listener to the waitset")]
    Attach(#[source] dmloc_msgs::iceoryx2::waitset::WaitSetAttachmentError),
    /// The wait itself failed.
    #[error("waiting for events")]
    Run(#[source] dmloc_msgs::iceoryx2::waitset::WaitSetRunError),
    /// Reading a listener's pending notifications failed.
    #[error("draining a listener")]
    Drain(#[source] dmloc_msgs::iceoryx2::port::listener::ListenerWaitError),
}

/// Logging of bad inputs at a limited rate: a hostile or broken publisher must not fill
/// the log (or the disk). The first [`LogLimiter::BURST`] events are logged, then at
/// most one per period; [`LogLimiter::allow`] says whether to log this one, and how
/// many were left unlogged since the last that was.
#[derive(Debug, Clone)]
pub struct LogLimiter {
    period: std::time::Duration,
    last: Option<std::time::Instant>,
    burst: u64,
    logged: u64,
    suppressed: u64,
}

impl LogLimiter {
    /// Events logged before the rate limit applies.
    pub const BURST: u64 = 5;

    /// At most one line per `period` after the first [`LogLimiter::BURST`].
    pub const fn new(period: std::time::Duration) -> Self {
        Self::with_burst(period, Self::BURST)
    }

    /// At most one line per `period` after the first `burst`.
    pub const fn with_burst(period: std::time::Duration, burst: u64) -> Self {
        Self {
            period,
            last: None,
            burst,
            logged: 0,
            suppressed: 0,
        }
    }

    /// `Some(suppressed)` when this event may be logged, `None` when it must not.
    pub fn allow(&mut self) -> Option<u64> {
        self.allow_at(std::time::Instant::now())
    }

    fn allow_at(&mut self, now: std::time::Instant) -> Option<u64> {
        if self.logged >= self.burst
            && self
                .last
                .is_some_and(|t| now.saturating_duration_since(t) < self.period)
        {
            self.suppressed = self.suppressed.saturating_add(1);
            return None;
        }
        self.last = Some(now);
        self.logged = self.logged.saturating_add(1);
        Some(std::mem::take(&mut self.suppressed))
    }
}

impl Default for LogLimiter {
    /// One line a second.
    fn default() -> Self {
        Self::new(std::time::Duration::from_secs(1))
    }
}

/// The last published pose, handed to a restarted markov-grid (`--warm-start`): its
/// belief starts as a Gaussian there and its pose sequence goes on from `seq`.
///
/// iceoryx2 keeps a topic's history in the publisher, so the history dies with the grid;
/// the supervisor, which subscribes to the pose stream anyway, keeps the last one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarmStart {
    /// `seq` of the last published pose.
    pub seq: u64,
    /// Its stamp, ns.
    pub stamp_ns: u64,
    /// Its `PoseStatus` code: only an `ok` or `ambiguous` pose is worth resuming from.
    pub status: u32,
    /// `[x_m, y_m, yaw_rad]` in the map.
    pub pose_in_map: [f64; 3],
    /// Row-major covariance over (x, y, yaw).
    pub covariance: [f64; 9],
    /// The floor, when the pose's floor was known (probability ≥
    /// [`WarmStart::FLOOR_KNOWN`] on a belief over several floors); None: every floor.
    pub floor: Option<u32>,
}

impl WarmStart {
    /// A floor this probable is resumed on alone; a less certain one, on every floor.
    pub const FLOOR_KNOWN: f64 = 0.9;

    /// From a pose sample.
    pub fn from_pose(p: &dmloc_msgs::PoseEstimate) -> Self {
        Self {
            seq: p.header.seq,
            stamp_ns: p.header.stamp_ns,
            status: p.status,
            pose_in_map: [p.pose_in_map.x_m, p.pose_in_map.y_m, p.pose_in_map.yaw_rad],
            covariance: p.covariance,
            floor: (p.floor_count > 1 && p.floor_probability >= Self::FLOOR_KNOWN)
                .then_some(p.floor),
        }
    }

    /// Whether this can seed a belief over `cfg`'s map: a finite pose inside it, a
    /// finite covariance and a known status code; the error says what is wrong.
    pub fn check(&self, cfg: &Config) -> Result<(), String> {
        let geometry = cfg.geometry();
        let [x, y, yaw] = self.pose_in_map;
        if !(self.pose_in_map.iter().all(|v| v.is_finite()) && yaw.abs() <= 1e3) {
            return Err(format!("pose {:?} is not finite", self.pose_in_map));
        }
        let (w, h) = geometry.extent_m();
        let inside = (geometry.origin_x_m..=geometry.origin_x_m + w).contains(&x)
            && (geometry.origin_y_m..=geometry.origin_y_m + h).contains(&y);
        if !inside {
            return Err(format!("({x}, {y}) is outside the map"));
        }
        if !self.covariance.iter().all(|v| v.is_finite()) {
            return Err(format!("covariance {:?} is not finite", self.covariance));
        }
        // A covariance: variances > 0 on the diagonal, and no correlation beyond ±1.
        let c = &self.covariance;
        let var = [c[0], c[4], c[8]];
        if var.iter().any(|&v| v <= 0.0) {
            return Err(format!(
                "covariance {c:?}: the variances (diagonal) {var:?} must be > 0"
            ));
        }
        for (i, j) in [(0, 1), (0, 2), (1, 2)] {
            let (a, b) = (c[i * 3 + j], c[j * 3 + i]);
            let bound = (var[i] * var[j]).sqrt() * (1.0 + 1e-9);
            if a.abs() > bound || b.abs() > bound {
                return Err(format!(
                    "covariance {c:?}: element ({i}, {j}) exceeds the product of the standard deviations"
                ));
            }
        }
        dmloc_msgs::PoseStatus::try_from(self.status).map_err(|e| e.to_string())?;
        Ok(())
    }

    /// Whether the pose was known (status `ok` or `ambiguous`) rather than lost/unknown.
    pub fn is_known(&self) -> bool {
        matches!(
            dmloc_msgs::PoseStatus::try_from(self.status),
            Ok(dmloc_msgs::PoseStatus::Ok | dmloc_msgs::PoseStatus::Ambiguous)
        )
    }

    /// The command-line form: 15 comma-separated numbers (seq, stamp, status, pose,
    /// covariance), and a 16th, the floor, when it is known; floats in Rust's shortest
    /// round-trip form, so nothing is lost.
    pub fn to_arg(&self) -> String {
        let mut parts = vec![
            self.seq.to_string(),
            self.stamp_ns.to_string(),
            self.status.to_string(),
        ];
        parts.extend(self.pose_in_map.iter().map(|v| format!("{v:?}")));
        parts.extend(self.covariance.iter().map(|v| format!("{v:?}")));
        parts.extend(self.floor.map(|f| f.to_string()));
        parts.join(",")
    }

    /// Parses [`WarmStart::to_arg`]'s form; the error says which element is wrong.
    pub fn parse(arg: &str) -> Result<Self, String> {
        let parts: Vec<&str> = arg.split(',').map(str::trim).collect();
        if parts.len() != 15 && parts.len() != 16 {
            return Err(format!(
                "expected 15 comma-separated numbers (seq, stamp_ns, status, x, y, yaw, 9 covariance) and perhaps the floor, got {}",
                parts.len()
            ));
        }
        let int = |i: usize, name: &str| {
            parts[i]
                .parse::<u64>()
                .map_err(|e| format!("{name} = {:?}: {e}", parts[i]))
        };
        let mut floats = [0.0f64; 12];
        for (k, v) in floats.iter_mut().enumerate() {
            let s = parts[k + 3];
            *v = s
                .parse::<f64>()
                .map_err(|e| format!("element {} = {s:?}: {e}", k + 3))?;
            if !v.is_finite() {
                return Err(format!("element {} = {s:?} is not finite", k + 3));
            }
        }
        let mut covariance = [0.0; 9];
        covariance.copy_from_slice(&floats[3..]);
        let status = u32::try_from(int(2, "status")?).map_err(|e| format!("status: {e}"))?;
        let floor = if parts.len() == 16 {
            Some(u32::try_from(int(15, "floor")?).map_err(|e| format!("floor: {e}"))?)
        } else {
            None
        };
        Ok(Self {
            seq: int(0, "seq")?,
            stamp_ns: int(1, "stamp_ns")?,
            status,
            pose_in_map: [floats[0], floats[1], floats[2]],
            covariance,
            floor,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stream_is_taken_from_one_publisher_until_it_is_gone() {
        let mut pin = SourcePin::new();
        assert_eq!(pin.admit(1, |_| unreachable!()), Admit::Adopted);
        assert_eq!(pin.admit(1, |_| unreachable!()), Admit::Current);
        // A second publisher while the first lives: refused, the pin stays.
        assert_eq!(pin.admit(2, |c| *c == 1), Admit::Foreign);
        assert_eq!(pin.current(), Some(1));
        assert_eq!(pin.admit(1, |_| unreachable!()), Admit::Current);
        // The first is gone (a restarted source): the next publisher is adopted.
        assert_eq!(pin.admit(3, |_| false), Admit::Adopted);
        assert_eq!(pin.admit(1, |c| *c == 3), Admit::Foreign);
        assert_eq!(pin.current(), Some(3));
    }

    #[test]
    fn bad_inputs_are_logged_at_a_limited_rate() {
        let mut l = LogLimiter::new(std::time::Duration::from_secs(1));
        let t0 = std::time::Instant::now();
        for _ in 0..LogLimiter::BURST {
            assert_eq!(l.allow_at(t0), Some(0));
        }
        for k in 1..=99 {
            assert_eq!(l.allow_at(t0 + std::time::Duration::from_millis(k)), None);
        }
        assert_eq!(l.allow_at(t0 + std::time::Duration::from_secs(1)), Some(99));
    }

    #[test]
    fn a_warm_start_must_lie_in_the_map() {
        let g = Config::default();
        let ok = WarmStart {
            seq: 1,
            stamp_ns: 2,
            status: dmloc_msgs::PoseStatus::Ok.code(),
            pose_in_map: [10.0, 20.0, 0.5],
            covariance: [0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.01],
            floor: None,
        };
        assert_eq!(ok.check(&g), Ok(()));
        let outside = WarmStart {
            pose_in_map: [1e300, 20.0, 0.5],
            ..ok
        };
        assert!(outside.check(&g).unwrap_err().contains("outside the map"));
        let nan = WarmStart {
            pose_in_map: [f64::NAN, 20.0, 0.5],
            ..ok
        };
        assert!(nan.check(&g).unwrap_err().contains("not finite"));
        let status = WarmStart { status: 77, ..ok };
        assert!(status.check(&g).is_err());
    }

    #[test]
    fn warm_start_round_trips_exactly_and_names_bad_elements() {
        let w = WarmStart {
            seq: 41,
            stamp_ns: 1_234_567_890_123,
            status: dmloc_msgs::PoseStatus::Ambiguous.code(),
            pose_in_map: [12.345678901234567, -0.1, std::f64::consts::PI],
            covariance: [0.1, 1e-9, 0.0, 1e-9, 0.2, 0.0, 0.0, 0.0, 0.03],
            floor: None,
        };
        assert_eq!(WarmStart::parse(&w.to_arg()), Ok(w));
        assert!(w.is_known());
        // On a known floor the 16th number carries it; a pose file without it still reads.
        let on = WarmStart {
            floor: Some(2),
            ..w
        };
        assert_eq!(on.to_arg().split(',').count(), 16);
        assert_eq!(WarmStart::parse(&on.to_arg()), Ok(on));
        let mut p = dmloc_msgs::PoseEstimate {
            floor: 2,
            floor_count: 3,
            floor_probability: 0.95,
            ..Default::default()
        };
        assert_eq!(WarmStart::from_pose(&p).floor, Some(2));
        p.floor_probability = 0.6;
        assert_eq!(
            WarmStart::from_pose(&p).floor,
            None,
            "an unsure floor: every floor"
        );
        p.floor_count = 1;
        p.floor_probability = 1.0;
        assert_eq!(
            WarmStart::from_pose(&p).floor,
            None,
            "a single level has no floor to carry"
        );
        assert!(WarmStart::parse("1,2,3").unwrap_err().contains("15"));
        let bad = w.to_arg().replacen("-0.1", "NaN", 1);
        assert!(WarmStart::parse(&bad).unwrap_err().contains("element 4"));
    }
}
