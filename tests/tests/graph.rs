//! The process graph end to end: `dmloc run` and `dmloc demo` spawn the real services,
//! which talk through iceoryx2 shared memory; each test has its own topic prefix.
//!
//! Fixture (built once per test binary): a tiny simulated dataset and a tiny heatmap
//! model trained on it by `dmloc train`.

// kill(2) and friends on the processes these tests spawn.
#![allow(unsafe_code)]

use dmloc_msgs::{Health, PoseEstimate, ServiceState, Topics, create_node, open_health, open_pose};
use dmloc_tests::{bin, dmloc, fixture, unique_prefix, workspace_root};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A config for this fixture: `source` is a TOML `[source]` body.
fn write_config(dir: &Path, name: &str, source: &str, extra: &str) -> PathBuf {
    let f = fixture();
    let text = format!(
        "[model]\npath = {:?}\n\n[grid]\nbackend = \"cpu\"\n{extra}\n\n[source]\n{source}\n\n\
         [supervisor]\nready_timeout_s = 120.0\ngrace_s = 5.0\n",
        f.model.display().to_string()
    );
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// `dmloc run` in the background, its log in a file.
struct Run {
    child: Child,
    log: PathBuf,
}

impl Run {
    fn start(config: &Path, prefix: &str, log: PathBuf) -> Self {
        Self::start_with_env(config, prefix, log, &[])
    }

    fn start_with_env(config: &Path, prefix: &str, log: PathBuf, env: &[(&str, &str)]) -> Self {
        let child = Command::new(bin("dmloc"))
            .current_dir(workspace_root())
            .args(["run", "--config", config.to_str().unwrap()])
            .env("DMLOC_PREFIX", prefix)
            .envs(env.iter().copied())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        Self { child, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn signal(&self, sig: i32) {
        // SAFETY: the PID of a child this test spawned and has not reaped.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, sig);
        }
    }

    /// SIGTERM, then the exit status (the test fails if it takes longer than a minute).
    fn stop(mut self) -> std::process::ExitStatus {
        self.signal(libc::SIGTERM);
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                if !s.success() {
                    eprintln!("dmloc run exited with {s}:\n{}", self.log());
                }
                return s;
            }
            if Instant::now() > until {
                let _ = self.child.kill();
                panic!("dmloc run ignored SIGTERM:\n{}", self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            self.signal(libc::SIGTERM);
            std::thread::sleep(Duration::from_secs(2));
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// In-process subscribers to `pose` and `health`.
struct Watch {
    _node: dmloc_msgs::iceoryx2::node::Node<dmloc_msgs::iceoryx2::prelude::ipc::Service>,
    pose: dmloc_msgs::iceoryx2::port::subscriber::Subscriber<
        dmloc_msgs::iceoryx2::prelude::ipc::Service,
        PoseEstimate,
        (),
    >,
    health: dmloc_msgs::iceoryx2::port::subscriber::Subscriber<
        dmloc_msgs::iceoryx2::prelude::ipc::Service,
        Health,
        (),
    >,
    poses: Vec<PoseEstimate>,
    last_health: Option<Health>,
}

impl Watch {
    fn new(prefix: &str) -> Self {
        let topics = Topics::new(prefix).unwrap();
        let node = create_node(&format!("watch_{}", std::process::id())).unwrap();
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
            self.poses.push(*s.payload());
        }
        while let Some(s) = self.health.receive().unwrap() {
            self.last_health = Some(*s.payload());
        }
    }

    /// Polls until `done` holds; panics with `what` and the log after `timeout_s`.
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

    /// (pid, state, restarts) of one service from the newest health report.
    fn service(&self, name: &str) -> Option<(u32, ServiceState, u32)> {
        let h = self.last_health.as_ref()?;
        h.services().iter().find(|s| s.name() == name).map(|s| {
            (
                s.pid,
                s.state().unwrap_or(ServiceState::Unknown),
                s.restarts,
            )
        })
    }
}

fn alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    pid != 0 && unsafe { libc::kill(pid as libc::pid_t, 0) } == 0
}

fn sim_source(rtf: f64) -> String {
    format!("kind = \"sim\"\ntrajectory = 2\nreal_time_factor = {rtf}\n")
}

#[test]
fn poses_arrive_in_order_and_sigterm_leaves_nothing_behind() {
    let f = fixture();
    let prefix = unique_prefix("graph_up");
    let cfg = write_config(&f.root, "up.toml", &sim_source(1.0), "");
    for round in 0..2 {
        // The second round proves the first left no stale resources on the prefix.
        let mut watch = Watch::new(&prefix);
        // systemd's side of Type=notify: a datagram socket named by NOTIFY_SOCKET.
        let sock_path = f.root.join(format!("notify{round}.sock"));
        let _ = std::fs::remove_file(&sock_path);
        let notify = std::os::unix::net::UnixDatagram::bind(&sock_path).unwrap();
        notify.set_nonblocking(true).unwrap();
        let run = Run::start_with_env(
            &cfg,
            &prefix,
            f.root.join(format!("up{round}.log")),
            &[
                ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
                ("WATCHDOG_USEC", "200000"),
            ],
        );
        watch.until(120, "ready", &run, |w| w.poses.len() >= 20);
        let mut told = String::new();
        let mut buf = [0u8; 256];
        while let Ok(n) = notify.recv(&mut buf) {
            told.push_str(&String::from_utf8_lossy(&buf[..n]));
            told.push('\n');
        }
        assert!(
            told.contains("READY=1") && told.contains("WATCHDOG=1"),
            "{told}"
        );
        if round == 0 {
            // Clients: JSON lines from the live topics, and a status request.
            for (topic, key) in [
                ("pose", "\"status\""),
                ("belief", "\"width\":40"),
                ("health", "\"services\""),
            ] {
                let (ok, out, err) = dmloc_with_prefix(
                    &["echo", topic, "-n", "2", "--idle-timeout-s", "30"],
                    &prefix,
                );
                assert!(
                    ok && out.lines().count() == 2 && out.contains(key),
                    "{topic}: {out}{err}"
                );
                for line in out.lines() {
                    serde_json::from_str::<serde_json::Value>(line).unwrap();
                }
            }
            let (ok, out, err) = dmloc_with_prefix(&["status"], &prefix);
            assert!(ok && out.contains("\"ok\":true"), "{out}{err}");
        }
        // A second daemon on the same prefix is refused, naming the topic.
        let (ok, _, err) = dmloc_with_prefix(&["run", "--config", cfg.to_str().unwrap()], &prefix);
        assert!(
            !ok && err.contains("already publishing") && err.contains("/health"),
            "{err}"
        );
        let seqs: Vec<u64> = watch.poses.iter().map(|p| p.header.seq).collect();
        assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");
        let sources: Vec<u64> = watch.poses.iter().map(|p| p.header.source_seq).collect();
        assert!(sources.windows(2).all(|w| w[1] > w[0]), "{sources:?}");
        assert!(
            run.log().contains("ready: the pose stream is live"),
            "{}",
            run.log()
        );
        let pids: Vec<u32> = ["grid", "inference", "ingest"]
            .iter()
            .map(|n| watch.service(n).unwrap().0)
            .collect();
        assert!(pids.iter().all(|&p| alive(p)), "{pids:?}");
        let status = run.stop();
        assert!(status.success(), "round {round}: {status}");
        for p in pids {
            assert!(!alive(p), "child {p} outlived dmloc run");
        }
    }
}

#[test]
fn each_killed_service_is_restarted_and_the_grid_resumes_from_its_last_pose() {
    let f = fixture();
    let prefix = unique_prefix("graph_restart");
    let cfg = write_config(
        &f.root,
        "restart.toml",
        &sim_source(1.0),
        "initial_pose = [70.95, 9.55, 3.14159]",
    );
    let mut watch = Watch::new(&prefix);
    let run = Run::start(&cfg, &prefix, f.root.join("restart.log"));
    watch.until(120, "ready", &run, |w| w.poses.len() >= 5);
    for name in ["inference", "ingest"] {
        let (pid, _, restarts) = watch.service(name).unwrap();
        // SAFETY: a PID the supervisor reported for its own child, alive right now.
        unsafe {
            libc::kill(pid as libc::pid_t, libc::SIGKILL);
        }
        watch.until(60, &format!("{name} restarted"), &run, |w| {
            w.service(name).is_some_and(|(p, s, r)| {
                p != pid && s == ServiceState::Running && r == restarts + 1
            })
        });
        let n = watch.poses.len();
        watch.until(60, &format!("poses after {name} restart"), &run, |w| {
            w.poses.len() >= n + 5
        });
        // The stream resumed without the grid's help: it was not restarted too, and a
        // restarted source goes on where it stopped (frame stamps never go back; the
        // frame in flight at the kill may come again).
        assert_eq!(
            watch.service("grid").unwrap().2,
            0,
            "{name}: the grid was restarted"
        );
        let stamps: Vec<u64> = watch.poses.iter().map(|p| p.header.stamp_ns).collect();
        assert!(
            stamps.windows(2).all(|w| w[1] >= w[0]),
            "{name}: {stamps:?}"
        );
    }

    // Move the belief far from the configured start, then kill the grid: a warm restart
    // resumes there, a cold one would go back to grid.initial_pose.
    let (ok, out, err) = dmloc_with_prefix(&["set-pose", "30.0", "50.0", "0.0"], &prefix);
    assert!(ok && out.contains("\"ok\":true"), "{out}{err}");
    let n = watch.poses.len();
    watch.until(60, "poses after set-pose", &run, |w| w.poses.len() >= n + 3);
    let before = *watch.poses.last().unwrap();
    assert!(
        (before.pose_in_map.x_m - 30.0).hypot(before.pose_in_map.y_m - 50.0) < 5.0,
        "{before:?}"
    );
    let (pid, _, restarts) = watch.service("grid").unwrap();
    // SAFETY: as above.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGKILL);
    }
    watch.until(60, "grid restarted", &run, |w| {
        w.service("grid")
            .is_some_and(|(p, s, r)| p != pid && s == ServiceState::Running && r == restarts + 1)
    });
    let n = watch.poses.len();
    watch.until(60, "poses after the grid restart", &run, |w| {
        w.poses.len() > n
    });
    let after = watch.poses[n];
    assert!(
        after.header.seq > before.header.seq,
        "{after:?} vs {before:?}"
    );
    let moved = (after.pose_in_map.x_m - before.pose_in_map.x_m)
        .hypot(after.pose_in_map.y_m - before.pose_in_map.y_m);
    eprintln!("grid restarted {moved:.2} m from its last pose");
    assert!(
        moved < 5.0,
        "restarted {moved:.1} m away: {after:?} vs {before:?}"
    );

    // Global re-localisation: the grid forgets the pose.
    let (ok, out, err) = dmloc_with_prefix(&["relocalise"], &prefix);
    assert!(ok && out.contains("\"status\":\"unknown\""), "{out}{err}");
    // The belief itself is uniform again: its entropy is ln(Θ·X·Y) of the default grid
    // (36 × 160 × 160), not the few nats of a tracked pose.
    let answer: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON object");
    let entropy = answer["entropy_nats"].as_f64().unwrap();
    let uniform = (36.0f64 * 160.0 * 160.0).ln();
    assert!(
        (entropy - uniform).abs() < 1e-4 * uniform,
        "entropy {entropy} nats after relocalise, uniform is {uniform}"
    );
    assert!(run.stop().success());
}

/// `grid.pose_file`: a restart of the whole daemon resumes from the last known pose
/// (here one set by a client), not from `grid.initial_pose`.
#[test]
fn the_next_start_resumes_from_the_saved_pose() {
    let dir = tempfile::tempdir().unwrap();
    let pose_file = dir.path().join("last_pose");
    let prefix = unique_prefix("graph_saved");
    let cfg = write_config(
        dir.path(),
        "saved.toml",
        &sim_source(1.0),
        &format!(
            "initial_pose = [70.95, 9.55, 3.14159]\npose_file = {:?}",
            pose_file.display().to_string()
        ),
    );
    {
        let mut watch = Watch::new(&prefix);
        let run = Run::start(&cfg, &prefix, dir.path().join("saved1.log"));
        watch.until(120, "ready", &run, |w| w.poses.len() >= 3);
        let (ok, out, err) = dmloc_with_prefix(&["set-pose", "30.0", "50.0", "0.0"], &prefix);
        assert!(ok, "{out}{err}");
        let n = watch.poses.len();
        watch.until(60, "poses after set-pose", &run, |w| {
            w.poses.len() >= n + 15
        });
        assert!(run.stop().success());
    }
    assert!(pose_file.is_file());
    let mut watch = Watch::new(&prefix);
    let run = Run::start(&cfg, &prefix, dir.path().join("saved2.log"));
    watch.until(120, "ready", &run, |w| !w.poses.is_empty());
    let p = watch.poses[0].pose_in_map;
    assert!(
        (p.x_m - 30.0).hypot(p.y_m - 50.0) < 5.0,
        "started at {p:?}, not the saved pose\n{}",
        run.log()
    );
    assert!(run.stop().success());
}

/// Restart policy as data: with `restart = "never"` a killed service is not restarted
/// and the daemon stops with an error naming it (systemd then decides).
#[test]
fn a_service_that_must_not_restart_stops_the_daemon() {
    let f = fixture();
    let prefix = unique_prefix("graph_never");
    let cfg = write_config(
        &f.root,
        "never.toml",
        &sim_source(1.0),
        "\n[supervisor.inference]\nrestart = \"never\"",
    );
    let mut watch = Watch::new(&prefix);
    let mut run = Run::start(&cfg, &prefix, f.root.join("never.log"));
    watch.until(120, "ready", &run, |w| w.poses.len() >= 3);
    let pids: Vec<u32> = ["grid", "inference", "ingest"]
        .iter()
        .map(|n| watch.service(n).unwrap().0)
        .collect();
    // SAFETY: the PID the supervisor reported for its own child.
    unsafe {
        libc::kill(pids[1] as libc::pid_t, libc::SIGKILL);
    }
    let until = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = run.child.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < until,
            "dmloc run kept going:\n{}",
            run.log()
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(!status.success());
    let log = run.log();
    assert!(
        log.contains("inference failed") && log.contains("supervisor.inference.restart"),
        "{log}"
    );
    for p in pids {
        assert!(!alive(p), "child {p} outlived dmloc run");
    }
}

/// Watching progress, not only PIDs: a service that is alive but stops publishing while
/// its input keeps coming is killed and restarted.
#[test]
fn a_stalled_service_is_restarted() {
    let f = fixture();
    let prefix = unique_prefix("graph_stall");
    let cfg = write_config(
        &f.root,
        "stall.toml",
        &sim_source(1.0),
        "\n[supervisor.inference]\nprogress_deadline_s = 2.0",
    );
    let mut watch = Watch::new(&prefix);
    let run = Run::start(&cfg, &prefix, f.root.join("stall.log"));
    watch.until(120, "ready", &run, |w| w.poses.len() >= 3);
    let (pid, _, _) = watch.service("inference").unwrap();
    // SAFETY: the PID the supervisor reported for its own child.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGSTOP);
    }
    // At least once: on a loaded machine the successor may miss the short deadline too.
    watch.until(60, "stalled inference restarted", &run, |w| {
        w.service("inference")
            .is_some_and(|(p, s, r)| p != pid && s == ServiceState::Running && r >= 1)
    });
    let h = watch.last_health.unwrap();
    let entry = h
        .services()
        .iter()
        .find(|s| s.name() == "inference")
        .unwrap();
    assert!(
        entry.last_error().contains("progress_deadline_s"),
        "{}",
        entry.last_error()
    );
    let n = watch.poses.len();
    watch.until(60, "poses after the restart", &run, |w| {
        w.poses.len() >= n + 3
    });
    assert!(!alive(pid));
    assert!(run.stop().success());
}

fn dmloc_with_prefix(args: &[&str], prefix: &str) -> (bool, String, String) {
    dmloc_tests::output(
        Command::new(bin("dmloc"))
            .current_dir(workspace_root())
            .args(args)
            .env("DMLOC_PREFIX", prefix),
    )
}

#[test]
fn bad_config_missing_model_and_mismatched_card_stop_run_before_anything_starts() {
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = unique_prefix("graph_bad");
    let run_once = |cfg: &Path| {
        let (ok, _, err) = dmloc_with_prefix(&["run", "--config", cfg.to_str().unwrap()], &prefix);
        assert!(!ok, "{err}");
        assert!(!err.contains("started"), "a service started:\n{err}");
        err
    };
    let bad = d.join("bad.toml");
    std::fs::write(&bad, "[grid]\nbackend = \"cpu\"\nspeed = 3\n").unwrap();
    let err = run_once(&bad);
    assert!(err.contains("bad.toml") && err.contains("speed"), "{err}");

    let missing = d.join("missing.toml");
    std::fs::write(&missing, "[model]\npath = \"no/such/model.safetensors\"\n").unwrap();
    let err = run_once(&missing);
    assert!(err.contains("no/such/model"), "{err}");

    for ext in ["safetensors", "card.json"] {
        std::fs::copy(
            f.root.join(format!("heatmap.{ext}")),
            d.join(format!("other.{ext}")),
        )
        .unwrap();
    }
    let card = d.join("other.card.json");
    let text = std::fs::read_to_string(&card)
        .unwrap()
        .replace("80.0", "120.0");
    std::fs::write(&card, text).unwrap();
    let mismatched = d.join("mismatched.toml");
    std::fs::write(
        &mismatched,
        format!(
            "[model]\npath = {:?}\n",
            d.join("other.safetensors").display().to_string()
        ),
    )
    .unwrap();
    let err = run_once(&mismatched);
    assert!(
        err.contains("other.card.json") && err.contains("extent"),
        "{err}"
    );
}

/// A recorded run: `--exit-when-done` stops the daemon cleanly once the replay has
/// finished and its last pose is out.
#[test]
fn run_exits_by_itself_when_a_replay_is_done() {
    let f = fixture();
    let source = format!(
        "kind = \"replay\"\ndataset = {:?}\nreal_time_factor = 0.0\nwait_for_pose = true\n",
        f.root.join("data").join("traj3").display().to_string()
    );
    let cfg = write_config(&f.root, "replay_done.toml", &source, "");
    let prefix = unique_prefix("graph_done");
    let mut watch = Watch::new(&prefix);
    let mut child = Command::new(bin("dmloc"))
        .current_dir(workspace_root())
        .args(["run", "--config", cfg.to_str().unwrap(), "--exit-when-done"])
        .env("DMLOC_PREFIX", &prefix)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(f.root.join("done.log")).unwrap())
        .spawn()
        .unwrap();
    let until = Instant::now() + Duration::from_secs(120);
    let status = loop {
        watch.poll();
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > until {
            let _ = child.kill();
            panic!("did not exit by itself");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let err = std::fs::read_to_string(f.root.join("done.log")).unwrap();
    assert!(status.success(), "{err}");
    assert!(err.contains("the source has finished"), "{err}");
    assert_eq!(watch.poses.len(), 30, "every frame gave a pose");
}

/// The online graph, run lossless, gives the offline `dmloc evaluate` H+O trajectory.
#[test]
fn online_graph_equals_offline_evaluation() {
    let f = fixture();
    let data = f.root.join("data");
    let source = format!(
        // A generous ack timeout: on a loaded machine a slow pose must not be skipped.
        "kind = \"replay\"\ndataset = {:?}\nreal_time_factor = 0.0\nack_timeout_s = 120.0\n",
        data.join("traj2").display().to_string()
    );
    let cfg = write_config(&f.root, "consistency.toml", &source, "");
    let online = f.root.join("online");
    let (ok, out, err) = dmloc_with_prefix(
        &[
            "demo",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            online.to_str().unwrap(),
            "--json",
        ],
        &unique_prefix("graph_consistency"),
    );
    assert!(ok, "{err}");
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["poses"], 30, "{summary}");
    assert_eq!(summary["frames_dropped_by_inference"], 0, "{summary}");
    assert_eq!(summary["inputs_dropped_by_grid"], 0, "{summary}");
    assert_eq!(summary["poses_out_of_order"], 0, "{summary}");

    let offline = f.root.join("offline");
    let (ok, _, err) = dmloc(&[
        "evaluate",
        "--config",
        cfg.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--traj",
        "2",
        "--heatmap",
        f.model.to_str().unwrap(),
        "--out",
        offline.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let a = dmloc_eval::read_tum(online.join("estimate.tum")).unwrap();
    let b = dmloc_eval::read_tum(offline.join("traj2_ho.tum")).unwrap();
    assert_eq!(a.len(), b.len());
    let mut worst = 0.0f64;
    for (p, q) in a.iter().zip(&b) {
        assert_eq!(p.stamp_ns(), q.stamp_ns());
        let (pp, qp) = (p.to_planar(), q.to_planar());
        worst = worst
            .max((pp.x_m - qp.x_m).abs())
            .max((pp.y_m - qp.y_m).abs())
            .max(dmloc_grid_angle(pp.yaw_rad - qp.yaw_rad).abs());
    }
    // Same inputs, same order, same code: only float summation order in the network's
    // batched vs single-image forward pass may differ.
    eprintln!("online vs offline: worst difference {worst:e}");
    assert!(worst <= 1e-3, "online and offline differ by {worst}");
}

fn dmloc_grid_angle(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}
