//! What the daemon reads cannot crash it, hang it or mislead it: a hostile publisher on
//! the same prefix, files that are not what they should be, children's config that never
//! touches the disk, and (ignored by default: minutes long) the chaos run.
//!
//! Fixture (built once per test binary): a tiny simulated dataset and a tiny heatmap
//! model trained on it by `dmloc train`.

// kill(2) and friends on the processes these tests spawn.
#![allow(unsafe_code)]

use dmloc_msgs::{
    Header, Health, LikelihoodHeader, Odometry, Pose2, PoseEstimate, PoseStatus, ServiceState,
    Topic, Topics, create_node, open_events, open_health, open_likelihood, open_odometry,
    open_pose,
};
use dmloc_tests::{bin, fixture, unique_prefix, workspace_root};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A config for the fixture's model, the CPU grid and the live simulation at sensor
/// rate; `grid` goes into `[grid]`, `extra` after everything.
fn write_config(dir: &Path, name: &str, grid: &str, extra: &str) -> PathBuf {
    let text = format!(
        "[model]\npath = {:?}\n\n[grid]\nbackend = \"cpu\"\n{grid}\n\n[source]\nkind = \"sim\"\n\
         trajectory = 2\nreal_time_factor = 1.0\n\n[supervisor]\nready_timeout_s = 120.0\n\
         grace_s = 5.0\n{extra}\n",
        fixture().model.display().to_string()
    );
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// `dmloc run` in the background, its log in a file; SIGTERM (then SIGKILL) on drop.
struct Run {
    child: Child,
    log: PathBuf,
}

impl Run {
    fn start(config: &Path, prefix: &str, log: PathBuf) -> Self {
        let child = Command::new(bin("dmloc"))
            .current_dir(workspace_root())
            .args(["run", "--config", config.to_str().unwrap()])
            .env("DMLOC_PREFIX", prefix)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        Self { child, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            signal(self.child.id(), libc::SIGTERM);
            let until = Instant::now() + Duration::from_secs(10);
            while self.child.try_wait().ok().flatten().is_none() && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a PID this test spawned or the supervisor reported for its child.
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

fn alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    pid != 0 && unsafe { libc::kill(pid as libc::pid_t, 0) } == 0
}

type Ipc = dmloc_msgs::iceoryx2::prelude::ipc::Service;

/// In-process subscribers to `pose` and `health`; each pose with the time it arrived.
struct Watch {
    _node: dmloc_msgs::iceoryx2::node::Node<Ipc>,
    pose: dmloc_msgs::iceoryx2::port::subscriber::Subscriber<Ipc, PoseEstimate, ()>,
    health: dmloc_msgs::iceoryx2::port::subscriber::Subscriber<Ipc, Health, ()>,
    poses: Vec<(Instant, PoseEstimate)>,
    last_health: Option<Health>,
}

impl Watch {
    fn new(prefix: &str) -> Self {
        let topics = Topics::new(prefix).unwrap();
        let node = create_node(&format!("hardening_watch_{}", std::process::id())).unwrap();
        let pose = open_pose(&node, &topics).unwrap().subscriber().unwrap();
        let health = open_health(&node, &topics).unwrap().subscriber().unwrap();
        Self {
            _node: node,
            pose,
            health,
            poses: Vec::new(),
            last_health: None,
        }
    }

    fn poll(&mut self) {
        while let Some(s) = self.pose.receive().unwrap() {
            self.poses.push((Instant::now(), *s.payload()));
        }
        while let Some(s) = self.health.receive().unwrap() {
            self.last_health = Some(*s.payload());
        }
    }

    fn until(
        &mut self,
        timeout_s: u64,
        what: &str,
        run: &Run,
        mut done: impl FnMut(&Self) -> bool,
    ) {
        let until = Instant::now() + Duration::from_secs(timeout_s);
        loop {
            self.poll();
            if done(self) {
                return;
            }
            assert!(Instant::now() < until, "{what}: timed out\n{}", run.log());
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// (pid, state, restarts, rejected) of one service from the newest health report.
    fn service(&self, name: &str) -> Option<(u32, ServiceState, u32, u64)> {
        let h = self.last_health.as_ref()?;
        h.services().iter().find(|s| s.name() == name).map(|s| {
            (
                s.pid,
                s.state().unwrap_or(ServiceState::Unknown),
                s.restarts,
                s.rejected,
            )
        })
    }
}

/// Regular files in the temp dir whose names start with `prefix`.
fn temp_files_starting(prefix: &str) -> Vec<String> {
    std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
}

/// The children read their config from an inherited sealed memfd: no file in the temp
/// dir while the daemon runs, and nothing left behind when the supervisor is SIGKILLed.
#[test]
fn the_children_config_never_touches_the_disk() {
    let f = fixture();
    let prefix = unique_prefix("hard_memfd");
    let cfg = write_config(&f.root, "memfd.toml", "", "");
    let mut watch = Watch::new(&prefix);
    let mut run = Run::start(&cfg, &prefix, f.root.join("memfd.log"));
    watch.until(120, "ready", &run, |w| {
        w.poses.len() >= 3 && w.service("grid").is_some()
    });
    let run_pid = run.child.id();
    let mut pids = Vec::new();
    for name in ["grid", "inference", "ingest"] {
        let (pid, _, _, _) = watch.service(name).unwrap();
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap();
        let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        assert!(
            cmdline.contains("--config /proc/self/fd/"),
            "{name}: {cmdline}"
        );
        pids.push(pid);
    }
    assert_eq!(
        temp_files_starting(&format!("dmloc-{run_pid}-")),
        Vec::<String>::new()
    );
    signal(run_pid, libc::SIGKILL);
    let _ = run.child.wait();
    // The children follow their parent (PR_SET_PDEATHSIG).
    let until = Instant::now() + Duration::from_secs(30);
    while pids.iter().any(|&p| alive(p)) {
        assert!(
            Instant::now() < until,
            "children outlived the supervisor: {pids:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(
        temp_files_starting(&format!("dmloc-{run_pid}-")),
        Vec::<String>::new()
    );
}

/// `grid.pose_file` at a symlink: refused (once in the log), the link and its target left
/// alone, the grid keeps running. At a FIFO: the grid starts (no blocking read) and
/// leaves it a FIFO.
#[test]
fn the_pose_file_never_replaces_anything_but_a_regular_file() {
    use std::os::unix::fs::FileTypeExt;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let target = d.join("precious");
    std::fs::write(&target, "do not touch").unwrap();
    let link = d.join("last_pose_link");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let fifo = d.join("last_pose_fifo");
    let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path; mkfifo only creates a file.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    for (name, path) in [("link", &link), ("fifo", &fifo)] {
        let prefix = unique_prefix(&format!("hard_posefile_{name}"));
        let cfg = write_config(
            d,
            &format!("{name}.toml"),
            &format!(
                "initial_pose = [70.95, 9.55, 3.14159]\npose_file = {:?}",
                path.display().to_string()
            ),
            "",
        );
        let mut watch = Watch::new(&prefix);
        let mut run = Run::start(&cfg, &prefix, d.join(format!("{name}.log")));
        // Several seconds of poses: several save attempts.
        watch.until(120, "ready", &run, |w| !w.poses.is_empty());
        let n = watch.poses.len();
        watch.until(60, "poses", &run, |w| w.poses.len() >= n + 30);
        assert!(run.alive(), "{}", run.log());
        assert_eq!(watch.service("grid").unwrap().2, 0, "the grid restarted");
        drop(run);
        let log = std::fs::read_to_string(d.join(format!("{name}.log"))).unwrap();
        assert_eq!(
            log.matches("not a regular file").count(),
            if name == "link" { 1 } else { 2 },
            "{name}: refused once per reason (the read at start, the saves):\n{log}"
        );
    }
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "do not touch");
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert!(
        std::fs::symlink_metadata(&fifo)
            .unwrap()
            .file_type()
            .is_fifo()
    );
    // No temporary file left beside them.
    let names: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert_eq!(names, Vec::<String>::new());
}

/// A process on the same prefix publishes NaN, huge, malformed and out-of-order planes,
/// odometry and poses while the real graph runs. The graph goes on publishing finite
/// poses, the rejects are counted in `health`, and a restarted grid resumes from its own
/// last pose, not from a forged one.
#[test]
fn a_hostile_publisher_is_counted_and_changes_nothing() {
    let f = fixture();
    let prefix = unique_prefix("hard_hostile");
    let cfg = write_config(
        &f.root,
        "hostile.toml",
        "initial_pose = [70.95, 9.55, 3.14159]",
        "",
    );
    let mut watch = Watch::new(&prefix);
    let run = Run::start(&cfg, &prefix, f.root.join("hostile.log"));
    watch.until(120, "ready", &run, |w| w.poses.len() >= 5);
    let (grid_pid, _, _, _) = watch.service("grid").unwrap();
    let from_grid = |p: &PoseEstimate| p.pose_in_map.is_finite();
    let before = watch.poses.last().unwrap().1;

    {
        let topics = Topics::new(prefix.as_str()).unwrap();
        let node = create_node("hostile_publisher").unwrap();
        let odom_pub = open_odometry(&node, &topics).unwrap().publisher().unwrap();
        let planes = open_likelihood(&node, &topics, 64 * 64).unwrap();
        let plane_pub = planes.publisher().unwrap();
        let pose_pub = open_pose(&node, &topics).unwrap().publisher().unwrap();
        let wake = |t: Topic| open_events(&node, &topics, t).unwrap().notifier().unwrap();
        let (odom_events, plane_events, pose_events) = (
            wake(Topic::Odometry),
            wake(Topic::Likelihood),
            wake(Topic::Pose),
        );
        let now_ns = || {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as u64
        };
        let plane = |seq: u64, stamp_ns: u64, cell_m: f64, width: u32, value: f32| {
            let cells = (width as usize * 64).min(64 * 64);
            let mut s = plane_pub.loan_slice_uninit(cells).unwrap();
            *s.user_header_mut() = LikelihoodHeader {
                header: Header::new(seq, stamp_ns),
                width,
                height: 64,
                origin_x_m: 0.0,
                origin_y_m: 0.0,
                cell_m,
                frames_dropped: u64::MAX,
                frames_rejected: u64::MAX,
                plane_count: 1,
                _pad: 0,
            };
            s.write_from_fn(|k| if k % 7 == 0 { value } else { 0.5 })
                .send()
                .unwrap();
            plane_events.notify().unwrap();
        };
        let until = Instant::now() + Duration::from_secs(5);
        let mut k = 0u64;
        while Instant::now() < until {
            k += 1;
            // Odometry: NaN, finite but huge, an impossible jump, far future and far past.
            for (stamp, x) in [
                (now_ns(), f64::NAN),
                (now_ns(), 1.7e308),
                (now_ns(), -1.7e308),
                (k, 5e6),
                (u64::MAX - k, 1.0),
                (0, 1.0),
            ] {
                odom_pub
                    .send_copy(Odometry::new(
                        Header::new(u64::MAX - k, stamp),
                        Pose2::new(x, x, 0.0),
                    ))
                    .unwrap();
                odom_events.notify().unwrap();
            }
            // Planes: NaN, huge and negative likelihoods, absurd cells, a width that
            // does not match the payload, seq and stamps at the edges.
            plane(u64::MAX, now_ns(), 1.25, 64, f32::NAN);
            plane(k, now_ns(), 1.25, 64, 3e38);
            plane(k, u64::MAX, 1.25, 64, -1.0);
            plane(0, 0, 1e-300, 64, 0.5);
            plane(k, now_ns(), 1e300, 64, 0.5);
            plane(k, now_ns(), 1.25, 100_000, 0.5);
            // Poses: NaN, a forged "ok" outside the map, a forged "ok" inside it.
            for p in [
                Pose2::new(f64::NAN, f64::NAN, f64::NAN),
                Pose2::new(1.7e308, -1.7e308, 0.0),
                Pose2::new(10.0, 70.0, 1.0),
            ] {
                let forged = PoseEstimate {
                    header: Header::new(u64::MAX, u64::MAX),
                    pose_in_map: p,
                    status: PoseStatus::Ok.code(),
                    covariance: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001],
                    ..PoseEstimate::default()
                };
                pose_pub.send_copy(forged).unwrap();
                pose_events.notify().unwrap();
            }
            watch.poll();
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    // The graph goes on: fresh finite poses from the grid, nobody restarted.
    let n = watch.poses.len();
    watch.until(60, "poses after the hostile publisher", &run, |w| {
        w.poses[n..].iter().filter(|(_, p)| from_grid(p)).count() >= 20
    });
    let last = watch.poses.last().unwrap().1;
    assert!(
        last.pose_in_map.is_finite() && last.status().is_ok(),
        "{last:?}"
    );
    for name in ["grid", "inference", "ingest"] {
        let (pid, state, restarts, _) = watch.service(name).unwrap();
        assert!(
            alive(pid) && state == ServiceState::Running,
            "{name}\n{}",
            run.log()
        );
        assert_eq!(restarts, 0, "{name} was restarted\n{}", run.log());
    }
    assert_eq!(watch.service("grid").unwrap().0, grid_pid);
    // The rejects are counted: the grid's own (odometry, planes) and the supervisor's
    // (foreign poses and planes).
    watch.until(10, "rejects in health", &run, |w| {
        w.service("grid").is_some_and(|s| s.3 > 100)
            && w.service("inference").is_some_and(|s| s.3 > 10)
    });
    let log = run.log();
    // The grid takes each stream from one publisher: the hostile one is refused before
    // its values are looked at (what the values checks do is tested in-process).
    assert!(
        log.contains("odometry from a second publisher refused")
            && log.contains("likelihood plane from a second publisher refused"),
        "{log}"
    );
    assert!(log.contains("not markov-grid"), "{log}");
    // Logged at a limited rate, not per sample (hundreds were sent).
    let lines = log.matches("from a second publisher refused").count();
    assert!(lines <= 20, "{lines} lines about refused samples");

    // A restarted grid starts from its own last pose (or, if that was lost, from a
    // uniform belief), never from a forged one: the supervisor refused those.
    let mine = watch
        .poses
        .iter()
        .rev()
        .find(|(_, p)| from_grid(p))
        .unwrap()
        .1;
    let mine_known = matches!(mine.status(), Ok(PoseStatus::Ok | PoseStatus::Ambiguous));
    signal(grid_pid, libc::SIGKILL);
    watch.until(60, "grid restarted", &run, |w| {
        w.service("grid")
            .is_some_and(|(p, s, r, _)| p != grid_pid && s == ServiceState::Running && r == 1)
    });
    let n = watch.poses.len();
    watch.until(60, "poses after the restart", &run, |w| w.poses.len() > n);
    let after = watch.poses[n].1;
    assert!(after.pose_in_map.is_finite(), "{after:?}");
    let log = run.log();
    if mine_known {
        let moved = (after.pose_in_map.x_m - mine.pose_in_map.x_m)
            .hypot(after.pose_in_map.y_m - mine.pose_in_map.y_m);
        assert!(
            moved < 5.0,
            "restarted {moved:.1} m away: {after:?} vs {mine:?} (before: {before:?})"
        );
        assert!(
            log.contains("resuming from the last published pose"),
            "{log}"
        );
    } else {
        // The forged odometry left the belief lost: the restart localises globally.
        assert!(log.contains("global localisation"), "{log}");
    }
    let forged = (after.pose_in_map.x_m - 10.0).hypot(after.pose_in_map.y_m - 70.0) < 3.0;
    assert!(
        !(forged && after.status() == Ok(PoseStatus::Ok)),
        "restarted at the forged pose: {after:?}"
    );
    assert!(log_contains(
        &run,
        "a pose from a publisher that is not markov-grid"
    ));
}

/// A second publisher on `pose` while the grid is down (another instance on this prefix,
/// or a forger): the restart waits for it, says why in health, spends none of the
/// restart budget, and happens as soon as the other publisher goes.
#[test]
fn a_foreign_pose_publisher_holds_back_the_grid_restart_until_it_goes() {
    let f = fixture();
    let prefix = unique_prefix("hard_foreign");
    // A crash loop would give up after one restart: the wait must not count as one.
    let cfg = write_config(
        &f.root,
        "foreign.toml",
        "initial_pose = [70.95, 9.55, 3.14159]",
        "[supervisor.grid]\nmax_restarts = 1\n",
    );
    let mut watch = Watch::new(&prefix);
    let mut run = Run::start(&cfg, &prefix, f.root.join("foreign.log"));
    watch.until(120, "ready", &run, |w| w.poses.len() >= 3);
    let (grid_pid, _, _, _) = watch.service("grid").unwrap();
    let last_error = |w: &Watch| {
        w.last_health
            .as_ref()
            .and_then(|h| h.services().iter().find(|s| s.name() == "grid"))
            .map(|s| s.last_error().to_owned())
            .unwrap_or_default()
    };
    {
        let topics = Topics::new(prefix.as_str()).unwrap();
        let node = create_node("foreign_pose_publisher").unwrap();
        let _pose_pub = open_pose(&node, &topics).unwrap().publisher().unwrap();
        signal(grid_pid, libc::SIGKILL);
        let me = std::process::id().to_string();
        watch.until(60, "the held-back restart in health", &run, |w| {
            let e = last_error(w);
            e.contains("publishes on") && e.contains("pose") && e.contains(&me)
        });
        // Held back for a while: not started, not failed, no restart counted.
        let until = Instant::now() + Duration::from_secs(3);
        while Instant::now() < until {
            watch.poll();
            let (_, state, restarts, _) = watch.service("grid").unwrap();
            assert_eq!(state, ServiceState::Restarting, "{}", run.log());
            assert_eq!(restarts, 0, "{}", run.log());
            std::thread::sleep(Duration::from_millis(50));
        }
        assert!(run.alive(), "{}", run.log());
    }
    // The other publisher is gone: the grid comes back and poses flow again.
    watch.until(60, "grid restarted", &run, |w| {
        w.service("grid")
            .is_some_and(|(p, s, r, _)| p != grid_pid && s == ServiceState::Running && r == 1)
    });
    let n = watch.poses.len();
    watch.until(60, "poses after the restart", &run, |w| {
        w.poses.len() >= n + 3
    });
    assert!(run.alive(), "{}", run.log());
}

fn log_contains(run: &Run, text: &str) -> bool {
    run.log().contains(text)
}

/// The chaos run: a random service SIGKILLed every 5 s for 5 minutes. The daemon never
/// gives up and no gap in the pose stream exceeds a second. Minutes long, so ignored by
/// default: `cargo test --release -p dmloc --test hardening -- --ignored chaos`.
/// `deploy/chaos.sh` does the same against any build and config.
#[test]
#[ignore]
fn chaos_a_random_kill_every_5_s_never_stops_the_pose_stream() {
    let f = fixture();
    let prefix = unique_prefix("hard_chaos");
    let cfg = write_config(&f.root, "chaos.toml", "", "");
    let mut watch = Watch::new(&prefix);
    let mut run = Run::start(&cfg, &prefix, f.root.join("chaos.log"));
    watch.until(120, "ready", &run, |w| {
        w.poses.len() >= 5 && w.service("ingest").is_some()
    });
    let minutes: u64 = std::env::var("DMLOC_CHAOS_MINUTES")
        .ok()
        .and_then(|m| m.parse().ok())
        .unwrap_or(5);
    let start = Instant::now();
    let from = watch.poses.len() - 1;
    let mut kills = 0;
    let mut seed = 0x9E37_79B9_7F4A_7C15u64;
    while start.elapsed() < Duration::from_secs(60 * minutes) {
        let next = Instant::now() + Duration::from_secs(5);
        while Instant::now() < next {
            watch.poll();
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(
            run.alive(),
            "the daemon gave up after {kills} kills:\n{}",
            run.log()
        );
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let name = ["grid", "inference", "ingest"][(seed % 3) as usize];
        if let Some((pid, ServiceState::Running, _, _)) = watch.service(name) {
            signal(pid, libc::SIGKILL);
            kills += 1;
        }
    }
    let settle = Instant::now() + Duration::from_secs(2);
    while Instant::now() < settle {
        watch.poll();
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(run.alive(), "the daemon gave up:\n{}", run.log());
    let gaps: Vec<Duration> = watch.poses[from..]
        .windows(2)
        .map(|w| w[1].0.duration_since(w[0].0))
        .collect();
    let worst = gaps.iter().max().copied().unwrap_or_default();
    let restarts: Vec<(String, u32)> = ["grid", "inference", "ingest"]
        .iter()
        .map(|n| (n.to_string(), watch.service(n).unwrap().2))
        .collect();
    eprintln!(
        "chaos: {kills} kills, restarts {restarts:?}, {} poses, max gap {:.3} s",
        gaps.len() + 1,
        worst.as_secs_f64()
    );
    assert!(!run.log().contains("giving up"), "{}", run.log());
    assert!(worst <= Duration::from_secs(1), "a pose gap of {worst:?}");
}

/// Without `XDG_RUNTIME_DIR` (a root shell, a container, a system unit) the grid starts
/// without printing libwayland's "XDG_RUNTIME_DIR is invalid or not set" from the GPU
/// probe: nothing is wrong, so nothing may look like an error. (The probe only reaches
/// libwayland where a Vulkan driver is installed, as in CI.)
#[test]
fn the_grid_starts_quietly_without_a_runtime_dir() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("grid.toml");
    std::fs::write(&cfg, "[grid]\nbackend = \"auto\"\n").unwrap();
    let log = dir.path().join("grid.log");
    let prefix = unique_prefix("hard_xdg");
    let mut child = Command::new(bin("dmloc-markov-grid"))
        .args(["--config", cfg.to_str().unwrap()])
        .env("DMLOC_PREFIX", &prefix)
        .env_remove("XDG_RUNTIME_DIR")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let until = Instant::now() + Duration::from_secs(60);
    let text = loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if text.contains("markov-grid ready") || child.try_wait().unwrap().is_some() {
            break text;
        }
        assert!(Instant::now() < until, "the grid did not start:\n{text}");
        std::thread::sleep(Duration::from_millis(20));
    };
    signal(child.id(), libc::SIGTERM);
    let status = child.wait().unwrap();
    assert!(text.contains("markov-grid ready"), "{text}");
    assert!(status.success(), "{status}: {text}");
    assert!(!text.contains("XDG_RUNTIME_DIR"), "{text}");
    assert!(!text.to_lowercase().contains("error"), "{text}");
}

/// Durations, rates and sizes from the command line or a config file: a clear error
/// naming the flag or key, never a panic or a hang.
#[test]
fn bad_numbers_on_the_command_line_and_in_configs_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = unique_prefix("hard_cli");
    let run = |name: &str, args: &[&str]| {
        let out = Command::new(bin(name))
            .current_dir(workspace_root())
            .args(args)
            .env("DMLOC_PREFIX", &prefix)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!out.status.success(), "{name} {args:?} succeeded: {err}");
        assert!(!err.contains("panicked"), "{name} {args:?}: {err}");
        err
    };
    for (args, key) in [
        (&["status", "--timeout-s", "1.8e19"][..], "`--timeout-s`"),
        (&["status", "--timeout-s", "nan"][..], "`--timeout-s`"),
        (&["relocalise", "--timeout-s=-1"][..], "`--timeout-s`"),
        (
            &["echo", "pose", "--idle-timeout-s", "nan"][..],
            "`--idle-timeout-s`",
        ),
        (
            &["echo", "pose", "--idle-timeout-s", "1e300"][..],
            "`--idle-timeout-s`",
        ),
    ] {
        let err = run("dmloc", args);
        assert!(err.contains(key), "{args:?}: {err}");
    }
    let err = run("dmloc-ingest", &["--rtf", "1e-300"]);
    assert!(err.contains("`--rtf`"), "{err}");
    for (text, key) in [
        (
            "[map]\nsize_cells = [2147483648, 2147483648]\n",
            "map.size_cells",
        ),
        (
            "[source]\nreal_time_factor = 1e-300\n",
            "source.real_time_factor",
        ),
        ("[extract]\ntop_k = 9223372036854775807\n", "extract.top_k"),
        ("[extract]\nfit_radius_m = 1e5\n", "extract.fit_radius_m"),
        (
            "[source]\nodometry_rate_hz = 1e9\n",
            "source.odometry_rate_hz",
        ),
    ] {
        let f = d.join("bad.toml");
        std::fs::write(&f, text).unwrap();
        let err = run("dmloc", &["config", "check", f.to_str().unwrap()]);
        assert!(err.contains(&format!("`{key}`")), "{text}: {err}");
        // The process that would run it refuses it the same way.
        let err = run("dmloc-markov-grid", &["--config", f.to_str().unwrap()]);
        assert!(err.contains(&format!("`{key}`")), "grid, {text}: {err}");
    }
    // A FIFO as the config: refused at once, not waited on.
    let fifo = d.join("fifo.toml");
    let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path; mkfifo only creates a file.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let err = run("dmloc", &["config", "check", fifo.to_str().unwrap()]);
    assert!(err.contains("not a regular file"), "{err}");
}
