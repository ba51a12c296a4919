//! The process graph: the three services as child processes, started in order, watched
//! (exit status and progress on their output topics), restarted by policy, stopped with
//! SIGTERM then SIGKILL. `dmloc run` and `dmloc demo` both drive a [`Graph`].

// Child processes need libc: memfd_create, fcntl seals, prctl in pre_exec, kill.
#![allow(unsafe_code)]

use crate::child::{
    STDERR_DRAIN, StderrTail, child_config_text, config_memfd, inherit_config_and_die_with_parent,
};
use crate::policy::{Decision, RestartBudget, was_healthy};
use crate::preflight::preflight;
use anyhow::{Context, Result, bail};
use dmloc_config::{Config, RestartPolicy, ServicePolicy};
use dmloc_msgs::Stamped;
use dmloc_msgs::iceoryx2::identifiers::UniquePublisherId;
use dmloc_msgs::iceoryx2::node::Node;
use dmloc_msgs::iceoryx2::port::publisher::Publisher;
use dmloc_msgs::iceoryx2::port::subscriber::Subscriber;
use dmloc_msgs::iceoryx2::prelude::CallbackProgression;
use dmloc_msgs::iceoryx2::prelude::ipc;
use dmloc_msgs::iceoryx2::service::dynamic_config::publish_subscribe::PublisherDetails;
use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_msgs::{
    FrameHeader, FramesService, Header, Health, LikelihoodHeader, LikelihoodService, PREFIX_ENV,
    PoseEstimate, PoseService, ServiceHealth, ServiceState, Topic, cleanup_dead_nodes,
    default_config, open_events, open_frames, open_health, open_likelihood, open_pose,
};
use dmloc_runtime::{LogLimiter, WarmStart, refuse_second_instance, start_node};
use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::os::fd::{AsRawFd, OwnedFd};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tracing::{error, info, warn};

/// Environment variable naming the directory of the service binaries (default: beside
/// the running `dmloc`).
pub const BIN_DIR_ENV: &str = "DMLOC_BIN_DIR";

/// The services, in start order: consumers first, so nothing the source publishes is
/// lost to a subscriber that is not there yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// markov-grid (`dmloc-markov-grid`): odometry and likelihood planes in, poses out.
    Grid,
    /// heatmap-inference (`dmloc-inference`): camera frames in, likelihood planes out.
    Inference,
    /// camera-ingest (`dmloc-ingest`): the source; publishes frames and odometry.
    Ingest,
    /// The ROS 2 bridge (`dmloc-ros2`), when `ros2.enabled`: a client of the pose, the
    /// belief and `control`; its outputs are on DDS, out of the supervisor's sight, so it
    /// is watched as a process (up once it subscribes to the pose), not for progress.
    Bridge,
}

impl Role {
    /// Every role, in the order the graph starts them (the reverse of the data flow; the
    /// bridge right after the grid, so it forwards the first pose).
    pub const START_ORDER: [Role; 4] = [Role::Grid, Role::Bridge, Role::Inference, Role::Ingest];

    /// Whether `cfg` runs this role (every role but the optional bridge always).
    pub fn enabled(self, cfg: &Config) -> bool {
        self != Role::Bridge || cfg.ros2.enabled
    }

    /// The service's name on the health topic, in metrics and in logs.
    pub fn name(self) -> &'static str {
        match self {
            Role::Grid => "grid",
            Role::Inference => "inference",
            Role::Ingest => "ingest",
            Role::Bridge => "ros2",
        }
    }

    pub(crate) fn binary(self) -> &'static str {
        match self {
            Role::Grid => "dmloc-markov-grid",
            Role::Inference => "dmloc-inference",
            Role::Ingest => "dmloc-ingest",
            Role::Bridge => "dmloc-ros2",
        }
    }

    fn policy(self, cfg: &Config) -> &ServicePolicy {
        match self {
            Role::Grid => &cfg.supervisor.grid,
            Role::Inference => &cfg.supervisor.inference,
            Role::Ingest => &cfg.supervisor.ingest,
            Role::Bridge => &cfg.supervisor.ros2,
        }
    }
}

/// One supervised process.
struct Service {
    role: Role,
    policy: ServicePolicy,
    child: Option<Child>,
    state: ServiceState,
    restarts: u32,
    /// Crash-loop restarts and the backoff.
    budget: RestartBudget,
    restart_at: Option<Instant>,
    spawned_at: Instant,
    last_output: Option<Instant>,
    /// The current incarnation's first output: how long it has been healthy.
    first_output: Option<Instant>,
    /// The supervisor killed the current incarnation (a stall, or not up in time): its
    /// death is a failure of the service, whatever it published before.
    killed: bool,
    /// The first input since the last output: the service owes an output from then on.
    owed_since: Option<Instant>,
    /// Drops reported by earlier incarnations, and by the current one.
    drops_base: u64,
    drops_now: u64,
    /// Inputs refused as malformed, likewise; and samples the supervisor refused on the
    /// service's output topic (foreign publishers, unusable poses).
    rejected_base: u64,
    rejected_now: u64,
    refused: u64,
    refuse_log: LogLimiter,
    /// The current child's publisher on its output topic, once seen, and the previous
    /// child's.
    publisher: Option<UniquePublisherId>,
    previous_publisher: Option<UniquePublisherId>,
    /// Why the last incarnation ended (or what the supervisor did to it).
    last_error: String,
    /// The current incarnation's stderr, as the forwarding thread sees it.
    tail: Arc<Mutex<StderrTail>>,
    /// Closed (or sent to) when the forwarding thread has read the child's stderr to the
    /// end.
    stderr_done: Option<mpsc::Receiver<()>>,
}

impl Service {
    fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    fn set_error(&mut self, message: &str) {
        message.clone_into(&mut self.last_error);
    }

    fn error(&self) -> String {
        self.last_error.clone()
    }

    /// Records why the child ended once its stderr is read to the end (bounded: a
    /// grandchild holding the pipe must not stall supervision): the supervisor's own
    /// reason when it killed it, else the exit status and what the child said last (its
    /// panic, its error, or its last lines).
    fn record_exit(&mut self, status: ExitStatus) {
        if let Some(done) = self.stderr_done.take() {
            let _ = done.recv_timeout(STDERR_DRAIN);
        }
        if self.killed {
            return;
        }
        let said = self
            .tail
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .summary();
        self.last_error = match said {
            Some(s) => format!("{status}: {s}"),
            None => status.to_string(),
        };
    }

    /// Whether the current incarnation, dying at `now`, had been healthy.
    fn was_healthy(&self, now: Instant) -> bool {
        !self.killed
            && was_healthy(
                self.first_output,
                now,
                Duration::from_secs_f64(self.policy.healthy_after_s),
            )
    }

    fn health(&self) -> ServiceHealth {
        let mut h = ServiceHealth::new(self.role.name(), self.state);
        h.restarts = self.restarts;
        h.drops = self.drops_base.saturating_add(self.drops_now);
        h.rejected = self
            .rejected_base
            .saturating_add(self.rejected_now)
            .saturating_add(self.refused);
        h.pid = self.pid();
        h.set_last_error(&self.error());
        h
    }
}

/// Frames remembered for the frame → pose latency (seconds of frames at camera rates).
const FRAMES_REMEMBERED: usize = 256;

/// How often a restart held back by a foreign publisher looks again.
const FOREIGN_RECHECK: Duration = Duration::from_millis(500);

/// SIGTERM or SIGINT arrived while the graph was starting: a requested stop, not a
/// failure.
#[derive(Debug, thiserror::Error)]
#[error("termination requested while starting")]
pub struct Interrupted;

/// What one [`Graph::tick`] saw.
#[derive(Debug, Default)]
pub struct Tick {
    /// Poses published since the last tick, oldest first.
    pub poses: Vec<PoseEstimate>,
    /// A service spent its restart budget: the graph cannot go on.
    pub failed: Option<String>,
    /// For poses whose camera frame the supervisor saw: seconds from seeing the frame to
    /// seeing its pose (the whole pipeline's latency, as a client sees it); measured only
    /// when `supervisor.metrics_addr` is set, as nothing else reads it.
    pub frame_to_pose_s: Vec<f64>,
}

/// The running graph.
pub struct Graph {
    cfg: Config,
    /// The effective config, handed to every child (see [`config_memfd`]).
    config_fd: OwnedFd,
    bin_dir: PathBuf,
    prefix: String,
    services: Vec<Service>,
    node: Node<ipc::Service>,
    pose_service: PoseService,
    plane_service: LikelihoodService,
    frame_service: FramesService,
    pose_sub: Subscriber<ipc::Service, PoseEstimate, ()>,
    plane_sub: Subscriber<ipc::Service, [f32], LikelihoodHeader>,
    frame_sub: Subscriber<ipc::Service, [u8], FrameHeader>,
    health_pub: Publisher<ipc::Service, Health, ()>,
    health_events: dmloc_msgs::iceoryx2::port::notifier::Notifier<ipc::Service>,
    health_seq: u64,
    last_health: Instant,
    last_pose: Option<PoseEstimate>,
    /// Stamp of the newest frame seen: where a restarted source resumes.
    last_frame_ns: Option<u64>,
    /// When recent frames were seen, by seq (bounded: frames whose pose never comes age
    /// out); kept only when something reads the latency (`supervisor.metrics_addr`).
    frames_seen: VecDeque<(u64, Instant)>,
    measure_latency: bool,
    /// Poses read while starting, handed out by the first tick.
    early_poses: Vec<PoseEstimate>,
}

/// A service given up on: the daemon stops (`tick.failed`), except for the optional
/// bridge, whose failure leaves the localisation running (logged, `failed` in health).
fn fail_graph(role: Role, why: String, tick: &mut Tick) {
    error!("{why}");
    if role == Role::Bridge {
        warn!("the ROS 2 bridge stays down; localisation goes on without it");
    } else {
        tick.failed = Some(why);
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Graph {
    /// Checks the config, the model and the binaries, makes sure no other instance runs
    /// on this prefix, then starts the services in order and returns once each is up and
    /// the first pose has been published (within `supervisor.ready_timeout_s`).
    pub fn start(cfg: &Config) -> Result<Self> {
        let bin_dir = preflight(cfg)?;
        let prefix = cfg.effective_prefix();
        let (node, topics) = start_node("dmloc-supervisor", cfg)?;
        let health = open_health(&node, &topics)?;
        refuse_second_instance(
            "dmloc run",
            health.name(),
            health.service().dynamic_config().number_of_publishers(),
        )?;
        let pose = open_pose(&node, &topics)?;
        refuse_second_instance(
            "markov-grid",
            pose.name(),
            pose.service().dynamic_config().number_of_publishers(),
        )?;
        let health_pub = health.publisher()?;
        let health_events = open_events(&node, &topics, Topic::Health)?.notifier()?;
        let pose_sub = pose.subscriber()?;
        let g = cfg.geometry();
        let plane_service = open_likelihood(&node, &topics, g.plane_len())?;
        let plane_sub = plane_service.subscriber()?;
        let frame_service = open_frames(&node, &topics, cfg.source.frame_bytes())?;
        let frame_sub = frame_service.subscriber()?;

        let config_fd = config_memfd(&child_config_text(cfg)?)?;

        let services = Role::START_ORDER
            .iter()
            .filter(|r| r.enabled(cfg))
            .map(|&role| Service {
                role,
                policy: role.policy(cfg).clone(),
                child: None,
                state: ServiceState::Unknown,
                restarts: 0,
                budget: RestartBudget::default(),
                restart_at: None,
                spawned_at: Instant::now(),
                last_output: None,
                first_output: None,
                killed: false,
                owed_since: None,
                drops_base: 0,
                drops_now: 0,
                rejected_base: 0,
                rejected_now: 0,
                refused: 0,
                refuse_log: LogLimiter::default(),
                publisher: None,
                previous_publisher: None,
                last_error: String::new(),
                tail: Arc::default(),
                stderr_done: None,
            })
            .collect();
        let mut graph = Self {
            cfg: cfg.clone(),
            config_fd,
            bin_dir,
            prefix,
            services,
            node,
            pose_service: pose,
            plane_service,
            frame_service,
            pose_sub,
            plane_sub,
            frame_sub,
            health_pub,
            health_events,
            health_seq: 0,
            last_health: Instant::now(),
            last_pose: None,
            last_frame_ns: None,
            frames_seen: VecDeque::with_capacity(FRAMES_REMEMBERED),
            measure_latency: cfg.supervisor.metrics_addr.is_some(),
            early_poses: Vec::new(),
        };
        if let Err(e) = graph.bring_up() {
            graph.shutdown();
            return Err(e);
        }
        Ok(graph)
    }

    fn bring_up(&mut self) -> Result<()> {
        let timeout = Duration::from_secs_f64(self.cfg.supervisor.ready_timeout_s);
        let deadline = Instant::now() + timeout;
        for k in 0..self.services.len() {
            self.spawn(k)?;
            self.publish_health()?;
            while !self.is_up(self.services[k].role) {
                if let Some(status) = self.services[k]
                    .child
                    .as_mut()
                    .and_then(|c| c.try_wait().ok().flatten())
                {
                    let s = &mut self.services[k];
                    s.child = None;
                    s.record_exit(status);
                    bail!(
                        "{} exited while starting ({status}): {}",
                        s.role.name(),
                        s.error()
                    );
                }
                if Instant::now() > deadline {
                    bail!(
                        "{} did not come up within supervisor.ready_timeout_s = {} s",
                        self.services[k].role.name(),
                        timeout.as_secs_f64()
                    );
                }
                if self.node.wait(Duration::from_millis(20)).is_err() {
                    return Err(Interrupted.into());
                }
            }
            self.services[k].state = ServiceState::Running;
            if self.services[k].role == Role::Bridge {
                // Its output is out of sight: healthy from when it is up.
                self.services[k].first_output = Some(Instant::now());
            }
            info!(
                service = self.services[k].role.name(),
                pid = self.services[k].pid(),
                "up"
            );
        }
        self.publish_health()?;
        // Ready means the pose stream is live: the whole pipeline works. A live ROS 2
        // camera has no deadline: the robot may not be driving yet.
        let live = self.cfg.source.kind == dmloc_config::SourceKind::Ros2;
        let mut waiting_logged = Instant::now();
        while self.last_pose.is_none() {
            let tick = self.tick()?;
            self.early_poses.extend(tick.poses);
            if let Some(why) = tick.failed {
                bail!("{why}");
            }
            if self.last_pose.is_some() {
                break;
            }
            if live {
                if waiting_logged.elapsed() >= Duration::from_secs(10) {
                    info!(
                        "waiting for the first image on {} (source.kind = \"ros2\")",
                        self.cfg.ros2.image_topic
                    );
                    waiting_logged = Instant::now();
                }
            } else if Instant::now() > deadline {
                bail!(
                    "no pose within supervisor.ready_timeout_s = {} s (is the source publishing?)",
                    timeout.as_secs_f64()
                );
            }
            if self.node.wait(Duration::from_millis(20)).is_err() {
                return Err(Interrupted.into());
            }
        }
        Ok(())
    }

    /// The service name of `role`'s output topic and its publishers, each with the PID of
    /// its node (0 where the node's PID cannot be read).
    fn output_publishers(&self, role: Role) -> (String, Vec<(UniquePublisherId, u32)>) {
        let mut found = Vec::new();
        let mut visit = |d: &PublisherDetails| {
            let pid = d
                .node_id
                .pid::<ipc::Service>()
                .ok()
                .and_then(|p| u32::try_from(p.value()).ok())
                .unwrap_or(0);
            found.push((d.publisher_id, pid));
            CallbackProgression::Continue
        };
        let name = match role {
            Role::Grid => {
                let s = self.pose_service.service();
                s.dynamic_config().list_publishers(&mut visit);
                s.name().to_string()
            }
            Role::Inference => {
                let s = self.plane_service.service();
                s.dynamic_config().list_publishers(&mut visit);
                s.name().to_string()
            }
            Role::Ingest => {
                let s = self.frame_service.service();
                s.dynamic_config().list_publishers(&mut visit);
                s.name().to_string()
            }
            // Its output is on DDS: no iceoryx2 publisher to find or to hold it back.
            Role::Bridge => String::new(),
        };
        (name, found)
    }

    /// The service name of `role`'s output topic and the PIDs of its publishers.
    fn publisher_pids(&self, role: Role) -> (String, Vec<u32>) {
        let (name, publishers) = self.output_publishers(role);
        let mut pids: Vec<u32> = publishers
            .into_iter()
            .map(|(_, pid)| pid)
            .filter(|&pid| pid != 0)
            .collect();
        pids.sort_unstable();
        pids.dedup();
        (name, pids)
    }

    fn service_mut(&mut self, role: Role) -> &mut Service {
        // Every role asked for here (grid, inference, ingest) has exactly one entry.
        let k = self
            .services
            .iter()
            .position(|s| s.role == role)
            .unwrap_or(0);
        &mut self.services[k]
    }

    /// Whether a role's ports are in place (its output topic has a publisher; the
    /// bridge: a node with its PID subscribes to the pose).
    fn is_up(&self, role: Role) -> bool {
        let publishers = match role {
            Role::Bridge => {
                let Some(pid) = self
                    .services
                    .iter()
                    .find(|s| s.role == Role::Bridge)
                    .map(Service::pid)
                    .filter(|&p| p != 0)
                else {
                    return false;
                };
                let mut found = false;
                self.pose_service
                    .service()
                    .dynamic_config()
                    .list_subscribers(|d| {
                        found |= d
                            .node_id
                            .pid::<ipc::Service>()
                            .ok()
                            .is_some_and(|p| u32::try_from(p.value()).ok() == Some(pid));
                        if found {
                            CallbackProgression::Stop
                        } else {
                            CallbackProgression::Continue
                        }
                    });
                usize::from(found)
            }
            Role::Ingest => self
                .frame_service
                .service()
                .dynamic_config()
                .number_of_publishers(),
            Role::Inference => self
                .plane_service
                .service()
                .dynamic_config()
                .number_of_publishers(),
            Role::Grid => self
                .pose_service
                .service()
                .dynamic_config()
                .number_of_publishers(),
        };
        publishers > 0
    }

    /// Whether `id` is the publisher of `role`'s current child (or of the one before it,
    /// whose last samples may still be queued), looked up by the child's PID.
    fn is_own(&mut self, role: Role, id: UniquePublisherId) -> bool {
        let s = self.service_mut(role);
        if s.publisher == Some(id) || s.previous_publisher == Some(id) {
            return true;
        }
        let pid = s.pid();
        if pid == 0 {
            return false;
        }
        let found = self
            .output_publishers(role)
            .1
            .into_iter()
            .find(|&(_, p)| p == pid)
            .map(|(publisher, _)| publisher);
        let s = self.service_mut(role);
        if found.is_some() {
            s.publisher = found;
        }
        found == Some(id)
    }

    /// Counts and logs (at a limited rate) an input the supervisor refused on `role`'s
    /// output topic.
    fn refuse(&mut self, role: Role, what: &str) {
        let s = self.service_mut(role);
        s.refused = s.refused.saturating_add(1);
        if let Some(more) = s.refuse_log.allow() {
            warn!(
                service = role.name(),
                "refused {what} ({more} more refused since the last report)"
            );
        }
    }

    fn spawn(&mut self, k: usize) -> Result<()> {
        let warm = self.last_pose;
        // The newest frame seen, or the pose's if that is newer (the supervisor may not
        // have read the last frames before the source died).
        let resume_after_ns = match (self.last_frame_ns, self.last_pose) {
            (Some(f), Some(p)) => Some(f.max(p.header.source_stamp_ns)),
            (f, p) => f.or(p.map(|p| p.header.source_stamp_ns)),
        };
        let config_fd = self.config_fd.as_raw_fd();
        let s = &mut self.services[k];
        let bin = self.bin_dir.join(s.role.binary());
        let mut cmd = Command::new(&bin);
        cmd.arg("--config")
            .arg(format!("/proc/self/fd/{config_fd}"))
            .env(PREFIX_ENV, &self.prefix)
            // systemd talks to the supervisor only.
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .env_remove("WATCHDOG_PID")
            .stdin(Stdio::null())
            .stdout(Stdio::inherit())
            .stderr(Stdio::piped());
        if s.role == Role::Grid
            && let Some(p) = warm
        {
            cmd.arg("--warm-start")
                .arg(WarmStart::from_pose(&p).to_arg());
        }
        if s.role == Role::Ingest
            && let Some(t) = resume_after_ns
        {
            cmd.arg("--start-after-ns").arg(t.to_string());
        }
        inherit_config_and_die_with_parent(&mut cmd, config_fd);
        let mut child = cmd
            .spawn()
            .with_context(|| format!("starting {}", bin.display()))?;
        // Forward the child's log, keeping what explains its death for the health topic.
        // The thread starts before the child can write much, and the exit handling waits
        // for it to reach the end of the pipe, so a child that dies while starting is
        // still explained.
        let tail = Arc::new(Mutex::new(StderrTail::default()));
        s.stderr_done = None;
        if let Some(stderr) = child.stderr.take() {
            let name = s.role.name();
            let tail = Arc::clone(&tail);
            let (done, done_rx) = mpsc::channel();
            s.stderr_done = Some(done_rx);
            let forward = std::thread::Builder::new().name(format!("{name}-stderr"));
            let spawned = forward.spawn(move || {
                let mut reader = BufReader::new(stderr);
                let mut buf = Vec::new();
                // Lines are read as bytes: a child's non-UTF-8 output must not end the
                // forwarding early.
                while reader.read_until(b'\n', &mut buf).is_ok_and(|n| n > 0) {
                    let line = String::from_utf8_lossy(&buf);
                    let line = line.trim_end_matches(['\n', '\r']);
                    eprintln!("[{name}] {line}");
                    tail.lock().unwrap_or_else(|p| p.into_inner()).push(line);
                    buf.clear();
                }
                let _ = done.send(());
            });
            if let Err(e) = spawned {
                // Its stderr pipe closed with the closure: the child could not log.
                let _ = child.kill();
                let _ = child.wait();
                return Err(e).context(format!("starting the thread that forwards {name}'s log"));
            }
        }
        s.tail = tail;
        s.child = Some(child);
        s.state = ServiceState::Starting;
        s.spawned_at = Instant::now();
        s.last_output = None;
        s.first_output = None;
        s.killed = false;
        s.owed_since = None;
        s.drops_base = s.drops_base.saturating_add(s.drops_now);
        s.rejected_base = s.rejected_base.saturating_add(s.rejected_now);
        s.rejected_now = 0;
        s.previous_publisher = s.publisher.take().or(s.previous_publisher);
        s.drops_now = 0;
        s.restart_at = None;
        info!(service = s.role.name(), pid = s.pid(), "started");
        Ok(())
    }

    /// One supervision step, without blocking: reads the output topics, reaps and
    /// restarts children, enforces progress deadlines, publishes health once a second.
    pub fn tick(&mut self) -> Result<Tick> {
        let mut tick = Tick {
            poses: std::mem::take(&mut self.early_poses),
            ..Tick::default()
        };
        let now = Instant::now();
        // Progress: frames (ingest's output, inference's input), planes, poses.
        let mut frames = 0;
        // Only the supervisor's own children count: a sample from any other publisher on
        // the prefix is refused (counted against the topic's service), so it can neither
        // stand in for a stalled child nor become a restarted child's starting point.
        while let Some(f) = self.frame_sub.receive().context("watching frames")? {
            let h = *f.user_header();
            if !self.is_own(Role::Ingest, f.header().publisher_id()) {
                self.refuse(
                    Role::Ingest,
                    "a frame from a publisher that is not camera-ingest",
                );
                continue;
            }
            if let Err(e) = h.check_version() {
                self.refuse(Role::Ingest, &format!("a frame: {e}"));
                continue;
            }
            let stamp_ns = h.header.stamp_ns;
            self.last_frame_ns = Some(self.last_frame_ns.map_or(stamp_ns, |t| t.max(stamp_ns)));
            if self.measure_latency {
                if self.frames_seen.len() == FRAMES_REMEMBERED {
                    self.frames_seen.pop_front();
                }
                self.frames_seen.push_back((h.header.seq, now));
            }
            frames += 1;
        }
        let mut planes = 0;
        while let Some(s) = self.plane_sub.receive().context("watching planes")? {
            let h = *s.user_header();
            if !self.is_own(Role::Inference, s.header().publisher_id()) {
                self.refuse(
                    Role::Inference,
                    "a likelihood plane from a publisher that is not heatmap-inference",
                );
                continue;
            }
            let inference = self.service_mut(Role::Inference);
            inference.drops_now = h.frames_dropped;
            inference.rejected_now = h.frames_rejected;
            planes += 1;
        }
        while let Some(s) = self.pose_sub.receive().context("watching poses")? {
            let p = *s.payload();
            if !self.is_own(Role::Grid, s.header().publisher_id()) {
                self.refuse(
                    Role::Grid,
                    "a pose from a publisher that is not markov-grid",
                );
                continue;
            }
            let grid = self.service_mut(Role::Grid);
            grid.drops_now = p.inputs_dropped;
            grid.rejected_now = p.inputs_rejected;
            if let Some(&(_, seen)) = self
                .frames_seen
                .iter()
                .find(|(seq, _)| *seq == p.header.source_seq)
            {
                tick.frame_to_pose_s
                    .push(Instant::now().saturating_duration_since(seen).as_secs_f64());
            }
            tick.poses.push(p);
            // What a restarted grid resumes from must be a pose it can take.
            let warm = WarmStart::from_pose(&p);
            match p
                .check_version()
                .map_err(|e| e.to_string())
                .and_then(|()| warm.check(&self.cfg))
            {
                Ok(()) => self.last_pose = Some(p),
                Err(e) => self.refuse(Role::Grid, &format!("a pose as the warm start: {e}")),
            }
        }
        for s in &mut self.services {
            let (output, input) = match s.role {
                Role::Grid => (!tick.poses.is_empty(), planes > 0),
                Role::Inference => (planes > 0, frames > 0),
                Role::Ingest => (frames > 0, false),
                // Nothing owed that the supervisor could see.
                Role::Bridge => (false, false),
            };
            if output {
                s.last_output = Some(now);
                if s.state == ServiceState::Running && s.first_output.is_none() {
                    s.first_output = Some(now);
                }
                s.owed_since = None;
            } else if input && s.state == ServiceState::Running && s.owed_since.is_none() {
                // Owed from the first input it has not answered, once it is up.
                s.owed_since = Some(now);
            }
        }
        let mut changed = false;
        for k in 0..self.services.len() {
            changed |= self.watch(k, now, &mut tick)?;
        }
        if changed || self.last_health.elapsed() >= Duration::from_secs(1) {
            self.publish_health()?;
        }
        Ok(tick)
    }

    /// Exit, stall and restart handling of one service; true when its state changed.
    fn watch(&mut self, k: usize, now: Instant, tick: &mut Tick) -> Result<bool> {
        if self.watch_start(k, now) {
            return Ok(true);
        }
        self.watch_stall(k, now);
        if let Some(changed) = self.watch_exit(k, now, tick)? {
            return Ok(changed);
        }
        self.watch_restart(k, now)
    }

    /// A starting service is running once its output topic has its publisher; one that
    /// is not up within `supervisor.ready_timeout_s` is killed. True when it came up.
    fn watch_start(&mut self, k: usize, now: Instant) -> bool {
        let (role, state, has_child) = {
            let s = &self.services[k];
            (s.role, s.state, s.child.is_some())
        };
        if state == ServiceState::Starting && has_child {
            let up = self.is_up(role);
            let ready_timeout = Duration::from_secs_f64(self.cfg.supervisor.ready_timeout_s);
            let s = &mut self.services[k];
            if up {
                s.state = ServiceState::Running;
                // Progress is owed from now on, not from the spawn (start-up is not a stall).
                s.last_output = Some(now);
                s.owed_since = None;
                // The bridge's output is out of sight: it is healthy from when it is up.
                if role == Role::Bridge {
                    s.first_output = Some(now);
                }
                info!(service = s.role.name(), pid = s.pid(), "running again");
                return true;
            }
            if now.duration_since(s.spawned_at) > ready_timeout
                && let Some(child) = s.child.as_mut()
            {
                let msg = format!(
                    "not up within supervisor.ready_timeout_s = {} s: killed",
                    ready_timeout.as_secs_f64()
                );
                warn!(service = s.role.name(), pid = child.id(), "{msg}");
                let _ = child.kill();
                s.set_error(&msg);
                s.killed = true;
            }
        }
        false
    }

    /// A running service that owes an output for longer than its progress deadline (ingest:
    /// that has published nothing for that long) is killed; its exit is handled next.
    fn watch_stall(&mut self, k: usize, now: Instant) {
        let deadline = Duration::from_secs_f64(self.services[k].policy.progress_deadline_s);
        let s = &mut self.services[k];
        // A stall: no output since the first unanswered input (ingest: no frame at all).
        if s.state == ServiceState::Running {
            let stalled = match s.role {
                // A live ROS 2 camera may be silent (the robot is parked): not a stall.
                Role::Ingest if self.cfg.source.kind == dmloc_config::SourceKind::Ros2 => false,
                Role::Ingest => {
                    now.duration_since(s.last_output.unwrap_or(s.spawned_at)) > deadline
                }
                _ => s
                    .owed_since
                    .is_some_and(|t| now.duration_since(t) > deadline),
            };
            if stalled && let Some(child) = s.child.as_mut() {
                let msg = format!(
                    "no output for {:.1} s (supervisor.{}.progress_deadline_s): killed",
                    deadline.as_secs_f64(),
                    s.role.name()
                );
                warn!(service = s.role.name(), pid = child.id(), "{msg}");
                let _ = child.kill();
                s.set_error(&msg);
                s.killed = true;
                s.owed_since = None;
            }
        }
    }

    /// Reaps an exited child and decides by policy: stopped, failed, or restarting (after
    /// a delay). `Some(changed)` when the caller is done with this service for the tick.
    fn watch_exit(&mut self, k: usize, now: Instant, tick: &mut Tick) -> Result<Option<bool>> {
        let s = &mut self.services[k];
        // Exits.
        let exited: Option<ExitStatus> = match s.child.as_mut() {
            Some(c) => c.try_wait().context("checking a child")?,
            None => None,
        };
        if let Some(status) = exited {
            s.child = None;
            s.record_exit(status);
            let healthy = s.was_healthy(now);
            // Only the source may finish: grid and inference serve until told to stop.
            let failed = !status.success() || s.role != Role::Ingest;
            if status.success() && failed {
                s.set_error("exited while the graph was running");
            }
            let restart = match s.policy.restart {
                RestartPolicy::Never => false,
                RestartPolicy::OnFailure => failed,
                RestartPolicy::Always => true,
            };
            if failed {
                warn!(service = s.role.name(), %status, error = %s.error(), "exited");
            } else {
                info!(service = s.role.name(), "finished");
            }
            if !restart {
                s.state = if failed {
                    ServiceState::Failed
                } else {
                    ServiceState::Stopped
                };
                if failed {
                    let why = format!(
                        "{} failed ({status}) and supervisor.{}.restart = {:?}: {}",
                        s.role.name(),
                        s.role.name(),
                        s.policy.restart,
                        s.error()
                    );
                    fail_graph(s.role, why, tick);
                }
                return Ok(Some(true));
            }
            let delay = match s.budget.on_death(&s.policy, now, healthy) {
                Decision::Restart(d) => d,
                Decision::GiveUp => {
                    s.state = ServiceState::Failed;
                    let why = format!(
                        "{} crashed {} times within {} s, each time less than {} s after its start (supervisor.{}.max_restarts): giving up; last error: {}",
                        s.role.name(),
                        s.budget.crash_loop() + 1,
                        s.policy.window_s,
                        s.policy.healthy_after_s,
                        s.role.name(),
                        s.error()
                    );
                    fail_graph(s.role, why, tick);
                    return Ok(Some(true));
                }
            };
            s.state = ServiceState::Restarting;
            s.restart_at = Some(now + delay);
            info!(
                service = s.role.name(),
                delay_ms = delay.as_millis() as u64,
                healthy,
                crash_loop = s.budget.crash_loop(),
                "restarting"
            );
            if !delay.is_zero() {
                return Ok(Some(true));
            }
        }
        Ok(None)
    }

    /// Starts a restarting service once its delay is over, unless another process holds
    /// its output topic.
    fn watch_restart(&mut self, k: usize, now: Instant) -> Result<bool> {
        let role = self.services[k].role;
        let s = &mut self.services[k];
        if s.state == ServiceState::Restarting && s.restart_at.is_some_and(|t| now >= t) {
            // The dead process's shared-memory resources go before its successor starts.
            match cleanup_dead_nodes(&default_config()) {
                Ok(r) if r.cleaned > 0 => {
                    info!(cleaned = r.cleaned, "removed dead nodes' resources")
                }
                Ok(_) => {}
                Err(e) => warn!("cleaning dead nodes: {e}"),
            }
            // Another process publishing on the role's output topic (a second instance
            // on this prefix, or a forger) would make the child refuse to start: wait for
            // it to go instead of spending the restart budget on a crash loop.
            let (topic, foreign) = self.publisher_pids(role);
            let s = &mut self.services[k];
            if !foreign.is_empty() {
                let msg = format!(
                    "not restarted while another process (pid {}) publishes on {}: stop it, or give one instance its own prefix",
                    foreign
                        .iter()
                        .map(u32::to_string)
                        .collect::<Vec<_>>()
                        .join(", "),
                    topic
                );
                if s.last_error != msg {
                    error!(service = role.name(), "{msg}");
                    s.set_error(&msg);
                    s.restart_at = Some(now + FOREIGN_RECHECK);
                    return Ok(true);
                }
                s.restart_at = Some(now + FOREIGN_RECHECK);
                return Ok(false);
            }
            s.restarts = s.restarts.saturating_add(1);
            self.spawn(k)?;
            return Ok(true);
        }
        Ok(false)
    }

    /// Every service's state, restarts, drops, refusals, PID and last error, now.
    pub fn health_report(&self) -> Health {
        let mut h = Health::new(Header::new(self.health_seq, now_ns()));
        for s in &self.services {
            h.push(s.health());
        }
        h
    }

    fn publish_health(&mut self) -> Result<()> {
        let h = self.health_report();
        self.health_pub.send_copy(h).context("publishing health")?;
        self.health_events
            .notify()
            .context("waking health subscribers")?;
        self.health_seq += 1;
        self.last_health = Instant::now();
        Ok(())
    }

    /// Whether the source finished on its own (ingest exited 0 and is not restarted).
    pub fn source_finished(&self) -> bool {
        self.services
            .iter()
            .any(|s| s.role == Role::Ingest && s.state == ServiceState::Stopped)
    }

    /// The node, for waiting on signals between ticks.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// SIGTERM to every child (source first), SIGKILL after `supervisor.grace_s`, then the
    /// dead nodes' resources are removed and a final health report says "stopped".
    pub fn shutdown(&mut self) {
        let grace = Duration::from_secs_f64(self.cfg.supervisor.grace_s);
        for s in self.services.iter().rev() {
            if let Some(c) = &s.child {
                // SAFETY: kill(2) on the PID of a child this process spawned and has not
                // reaped yet, so the PID cannot belong to another process.
                unsafe {
                    libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
                }
            }
        }
        let until = Instant::now() + grace;
        loop {
            let mut alive = 0;
            for s in &mut self.services {
                if let Some(c) = s.child.as_mut() {
                    match c.try_wait() {
                        Ok(Some(_)) | Err(_) => {
                            s.child = None;
                            s.state = ServiceState::Stopped;
                        }
                        Ok(None) => alive += 1,
                    }
                }
            }
            if alive == 0 {
                break;
            }
            if Instant::now() >= until {
                for s in &mut self.services {
                    if let Some(mut c) = s.child.take() {
                        warn!(
                            service = s.role.name(),
                            pid = c.id(),
                            "no exit within supervisor.grace_s: SIGKILL"
                        );
                        let _ = c.kill();
                        let _ = c.wait();
                        s.state = ServiceState::Stopped;
                    }
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        for s in &mut self.services {
            if s.state != ServiceState::Failed {
                s.state = ServiceState::Stopped;
            }
        }
        let _ = self.publish_health();
        if let Err(e) = cleanup_dead_nodes(&default_config()) {
            warn!("cleaning dead nodes: {e}");
        }
        info!("all services stopped");
    }
}

impl Drop for Graph {
    fn drop(&mut self) {
        if self.services.iter().any(|s| s.child.is_some()) {
            self.shutdown();
        }
    }
}
