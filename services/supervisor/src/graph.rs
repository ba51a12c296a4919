//! The process graph: the three services as child processes, started in order, watched
//! (exit status and progress on their output topics), restarted by policy, stopped with
//! SIGTERM then SIGKILL. `dmloc run` and `dmloc demo` both drive a [`Graph`].

use anyhow::{Context, Result, anyhow, bail};
use dmloc_config::{Config, RestartPolicy, ServicePolicy};
use dmloc_msgs::iceoryx2::node::Node;
use dmloc_msgs::iceoryx2::port::publisher::Publisher;
use dmloc_msgs::iceoryx2::port::subscriber::Subscriber;
use dmloc_msgs::iceoryx2::prelude::ipc;
use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_msgs::{
    FrameHeader, FramesService, Header, Health, LikelihoodHeader, LikelihoodService, PREFIX_ENV,
    PoseEstimate, PoseService, ServiceHealth, ServiceState, Topic, cleanup_dead_nodes,
    default_config, open_events, open_frames, open_health, open_likelihood, open_pose,
};
use dmloc_runtime::{WarmStart, refuse_second_instance, start_node};
use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tracing::{error, info, warn};

/// Environment variable naming the directory of the service binaries (default: beside
/// the running `dmloc`).
pub const BIN_DIR_ENV: &str = "DMLOC_BIN_DIR";

/// The services, in start order: consumers first, so nothing the source publishes is
/// lost to a subscriber that is not there yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Grid,
    Inference,
    Ingest,
}

impl Role {
    pub const START_ORDER: [Role; 3] = [Role::Grid, Role::Inference, Role::Ingest];

    pub fn name(self) -> &'static str {
        match self {
            Role::Grid => "grid",
            Role::Inference => "inference",
            Role::Ingest => "ingest",
        }
    }

    fn binary(self) -> &'static str {
        match self {
            Role::Grid => "dmloc-markov-grid",
            Role::Inference => "dmloc-inference",
            Role::Ingest => "dmloc-ingest",
        }
    }

    fn policy(self, cfg: &Config) -> &ServicePolicy {
        match self {
            Role::Grid => &cfg.supervisor.grid,
            Role::Inference => &cfg.supervisor.inference,
            Role::Ingest => &cfg.supervisor.ingest,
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
    /// Restart times inside the policy's window.
    recent: VecDeque<Instant>,
    restart_at: Option<Instant>,
    spawned_at: Instant,
    last_output: Option<Instant>,
    /// The first input since the last output: the service owes an output from then on.
    owed_since: Option<Instant>,
    /// Drops reported by earlier incarnations, and by the current one.
    drops_base: u64,
    drops_now: u64,
    last_error: Arc<Mutex<String>>,
}

impl Service {
    fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    fn set_error(&self, message: &str) {
        let mut e = self.last_error.lock().unwrap_or_else(|p| p.into_inner());
        *e = message.to_owned();
    }

    fn error(&self) -> String {
        self.last_error
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    fn health(&self) -> ServiceHealth {
        let mut h = ServiceHealth::new(self.role.name(), self.state);
        h.restarts = self.restarts;
        h.drops = self.drops_base + self.drops_now;
        h.pid = self.pid();
        h.set_last_error(&self.error());
        h
    }
}

/// The delay before the next restart, or `None` when the policy's budget is spent:
/// `max_restarts` within `window_s` (restart times in `recent`, pruned here), the delay
/// doubling from `delay_ms` per recent restart up to `max_delay_ms`.
fn restart_delay(
    policy: &ServicePolicy,
    recent: &mut VecDeque<Instant>,
    now: Instant,
) -> Option<Duration> {
    let window = Duration::from_secs_f64(policy.window_s);
    while recent
        .front()
        .is_some_and(|t| now.duration_since(*t) > window)
    {
        recent.pop_front();
    }
    if recent.len() as u32 >= policy.max_restarts {
        return None;
    }
    let n = recent.len() as u32;
    let ms = policy
        .delay_ms
        .saturating_mul(1u64 << n.min(20))
        .min(policy.max_delay_ms);
    Some(Duration::from_millis(ms))
}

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
}

/// The running graph.
pub struct Graph {
    cfg: Config,
    config_file: PathBuf,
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
    /// Poses read while starting, handed out by the first tick.
    early_poses: Vec<PoseEstimate>,
}

/// Checks that would otherwise fail inside a child, after it started: the model file, its
/// card against the map, the service binaries.
pub fn preflight(cfg: &Config) -> Result<PathBuf> {
    dmloc_inference::load_model(cfg)?;
    let bin_dir = match std::env::var_os(BIN_DIR_ENV) {
        Some(d) => PathBuf::from(d),
        None => std::env::current_exe()
            .context("locating the dmloc binary")?
            .parent()
            .map(Path::to_path_buf)
            .ok_or_else(|| anyhow!("the dmloc binary has no parent directory"))?,
    };
    for role in Role::START_ORDER {
        let p = bin_dir.join(role.binary());
        if !p.is_file() {
            bail!(
                "{} not found: build the services (`cargo build --release`) or set {BIN_DIR_ENV}",
                p.display()
            );
        }
    }
    Ok(bin_dir)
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

        let config_file = std::env::temp_dir().join(format!(
            "dmloc-{}-{}.toml",
            std::process::id(),
            prefix.replace(|c: char| !c.is_ascii_alphanumeric(), "_")
        ));
        std::fs::write(
            &config_file,
            toml::to_string_pretty(cfg).context("serialising the effective config")?,
        )
        .with_context(|| format!("writing {}", config_file.display()))?;

        let services = Role::START_ORDER
            .iter()
            .map(|&role| Service {
                role,
                policy: role.policy(cfg).clone(),
                child: None,
                state: ServiceState::Unknown,
                restarts: 0,
                recent: VecDeque::new(),
                restart_at: None,
                spawned_at: Instant::now(),
                last_output: None,
                owed_since: None,
                drops_base: 0,
                drops_now: 0,
                last_error: Arc::new(Mutex::new(String::new())),
            })
            .collect();
        let mut graph = Self {
            cfg: cfg.clone(),
            config_file,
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
                    let s = &self.services[k];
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
            info!(
                service = self.services[k].role.name(),
                pid = self.services[k].pid(),
                "up"
            );
        }
        self.publish_health()?;
        // Ready means the pose stream is live: the whole pipeline works.
        while self.last_pose.is_none() {
            let tick = self.tick()?;
            self.early_poses.extend(tick.poses);
            if let Some(why) = tick.failed {
                bail!("{why}");
            }
            if self.last_pose.is_some() {
                break;
            }
            if Instant::now() > deadline {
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

    fn service_mut(&mut self, role: Role) -> &mut Service {
        // Every role has exactly one entry (built from START_ORDER).
        let k = Role::START_ORDER
            .iter()
            .position(|r| *r == role)
            .unwrap_or(0);
        &mut self.services[k]
    }

    /// Whether a role's ports are in place (its output topic has a publisher).
    fn is_up(&self, role: Role) -> bool {
        let publishers = match role {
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

    fn spawn(&mut self, k: usize) -> Result<()> {
        let warm = self.last_pose;
        // The newest frame seen, or the pose's if that is newer (the supervisor may not
        // have read the last frames before the source died).
        let resume_after_ns = match (self.last_frame_ns, self.last_pose) {
            (Some(f), Some(p)) => Some(f.max(p.header.source_stamp_ns)),
            (f, p) => f.or(p.map(|p| p.header.source_stamp_ns)),
        };
        let s = &mut self.services[k];
        let bin = self.bin_dir.join(s.role.binary());
        let mut cmd = Command::new(&bin);
        cmd.arg("--config")
            .arg(&self.config_file)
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
        // SAFETY: prctl(2) is async-signal-safe and touches only the child's own state.
        // A child must not outlive a supervisor that was SIGKILLed (nothing would stop it).
        unsafe {
            use std::os::unix::process::CommandExt;
            let parent = libc::getpid();
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                // The supervisor may have died between fork and prctl.
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let mut child = cmd
            .spawn()
            .with_context(|| format!("starting {}", bin.display()))?;
        // Forward the child's log, keeping its last error for the health topic.
        if let Some(stderr) = child.stderr.take() {
            let name = s.role.name();
            let last_error = Arc::clone(&s.last_error);
            std::thread::spawn(move || {
                for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                    eprintln!("[{name}] {line}");
                    // The services log their fatal error through tracing before exiting;
                    // other stderr lines (driver probes) are not errors of the service.
                    if let Some((_, msg)) = line.split_once(" ERROR ") {
                        let msg = msg.trim().to_owned();
                        *last_error.lock().unwrap_or_else(|p| p.into_inner()) = msg;
                    }
                }
            });
        }
        s.child = Some(child);
        s.state = ServiceState::Starting;
        s.spawned_at = Instant::now();
        s.last_output = None;
        s.owed_since = None;
        s.drops_base += s.drops_now;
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
        while let Some(f) = self.frame_sub.receive().context("watching frames")? {
            let stamp_ns = f.user_header().header.stamp_ns;
            self.last_frame_ns = Some(self.last_frame_ns.map_or(stamp_ns, |t| t.max(stamp_ns)));
            frames += 1;
        }
        let mut planes = 0;
        while let Some(s) = self.plane_sub.receive().context("watching planes")? {
            self.service_mut(Role::Inference).drops_now = s.user_header().frames_dropped;
            planes += 1;
        }
        while let Some(s) = self.pose_sub.receive().context("watching poses")? {
            let p = *s.payload();
            self.service_mut(Role::Grid).drops_now = p.inputs_dropped;
            tick.poses.push(p);
            self.last_pose = Some(p);
        }
        for s in &mut self.services {
            let (output, input) = match s.role {
                Role::Grid => (!tick.poses.is_empty(), planes > 0),
                Role::Inference => (planes > 0, frames > 0),
                Role::Ingest => (frames > 0, false),
            };
            if output {
                s.last_output = Some(now);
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
        let deadline = Duration::from_secs_f64(self.services[k].policy.progress_deadline_s);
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
                info!(service = s.role.name(), pid = s.pid(), "running again");
                return Ok(true);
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
            }
        }
        let s = &mut self.services[k];
        // A stall: no output since the first unanswered input (ingest: no frame at all).
        if s.state == ServiceState::Running {
            let stalled = match s.role {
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
                s.owed_since = None;
            }
        }
        // Exits.
        let exited: Option<ExitStatus> = match s.child.as_mut() {
            Some(c) => c.try_wait().context("checking a child")?,
            None => None,
        };
        if let Some(status) = exited {
            s.child = None;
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
                    tick.failed = Some(format!(
                        "{} failed ({status}) and supervisor.{}.restart = {:?}: {}",
                        s.role.name(),
                        s.role.name(),
                        s.policy.restart,
                        s.error()
                    ));
                }
                return Ok(true);
            }
            let Some(delay) = restart_delay(&s.policy, &mut s.recent, now) else {
                s.state = ServiceState::Failed;
                let why = format!(
                    "{} restarted {} times within {} s (supervisor.{}.max_restarts): giving up; last error: {}",
                    s.role.name(),
                    s.recent.len(),
                    s.policy.window_s,
                    s.role.name(),
                    s.error()
                );
                error!("{why}");
                tick.failed = Some(why);
                return Ok(true);
            };
            s.state = ServiceState::Restarting;
            s.restart_at = Some(now + delay);
            info!(
                service = s.role.name(),
                delay_ms = delay.as_millis() as u64,
                "restarting"
            );
            return Ok(true);
        }
        if s.state == ServiceState::Restarting && s.restart_at.is_some_and(|t| now >= t) {
            // The dead process's shared-memory resources go before its successor starts.
            match cleanup_dead_nodes(&default_config()) {
                Ok(r) if r.cleaned > 0 => {
                    info!(cleaned = r.cleaned, "removed dead nodes' resources")
                }
                Ok(_) => {}
                Err(e) => warn!("cleaning dead nodes: {e}"),
            }
            let s = &mut self.services[k];
            s.recent.push_back(now);
            s.restarts += 1;
            self.spawn(k)?;
            return Ok(true);
        }
        Ok(false)
    }

    fn publish_health(&mut self) -> Result<()> {
        let mut h = Health::new(Header::new(self.health_seq, now_ns()));
        for s in &self.services {
            h.push(s.health());
        }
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
        let _ = std::fs::remove_file(&self.config_file);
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

#[cfg(test)]
mod tests {
    use super::*;

    fn policy() -> ServicePolicy {
        ServicePolicy {
            restart: RestartPolicy::OnFailure,
            max_restarts: 3,
            window_s: 10.0,
            delay_ms: 200,
            max_delay_ms: 500,
            progress_deadline_s: 5.0,
        }
    }

    #[test]
    fn delay_doubles_up_to_the_cap_and_the_budget_is_per_window() {
        let p = policy();
        let t0 = Instant::now();
        let mut recent = VecDeque::new();
        let mut delays = Vec::new();
        for k in 0..3 {
            let now = t0 + Duration::from_secs(k);
            delays.push(restart_delay(&p, &mut recent, now).unwrap().as_millis());
            recent.push_back(now);
        }
        assert_eq!(delays, [200, 400, 500]);
        // Budget spent inside the window...
        assert_eq!(
            restart_delay(&p, &mut recent, t0 + Duration::from_secs(3)),
            None
        );
        // ...and back once the first restarts leave it.
        let later = t0 + Duration::from_secs(12);
        assert_eq!(
            restart_delay(&p, &mut recent, later),
            Some(Duration::from_millis(200 * 2))
        );
        assert_eq!(recent.len(), 1);
    }
}
