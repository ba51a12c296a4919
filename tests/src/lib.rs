//! Helpers for the integration tests (the root package's): the binaries' paths, the
//! tiny dataset and model they share, a running daemon.

// kill(2) on the daemon a test started.
#![allow(unsafe_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// Where cargo put the binaries for the running test: the profile directory above the
/// test executable (`target/<profile>/deps/<test>`). The tests belong to the root
/// package, which owns the binaries, so cargo builds them first (and names them in
/// `CARGO_BIN_EXE_*`; `cli.rs` checks the two agree).
fn profile_dir() -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let exe = std::env::current_exe().expect("the test executable's path");
        exe.parent()
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_else(|| panic!("unexpected test binary location {}", exe.display()))
    })
    .clone()
}

/// Path of a binary of the workspace (`dmloc`, `dmloc-lab`, the three services), built
/// by cargo before the tests with the tests' profile.
pub fn bin(name: &str) -> PathBuf {
    let p = profile_dir().join(name);
    assert!(
        p.is_file(),
        "{} not found: run the tests through `cargo test`, which builds the binaries first",
        p.display()
    );
    p
}

/// Path of a client example (`pose_listener`, `set_pose`, `health_monitor`), built by
/// cargo before the tests.
pub fn example(name: &str) -> PathBuf {
    let p = profile_dir().join("examples").join(name);
    assert!(
        p.is_file(),
        "{} not found: run the tests through `cargo test`, which builds the examples first",
        p.display()
    );
    p
}

/// A Python (`DMLOC_PYTHON`, else `python3`) that can import `module`, or None when
/// `DMLOC_SKIP_PYTHON_TESTS=1` lets a test go without one; otherwise the test fails,
/// saying what to install.
pub fn python_with(module: &str, install: &str) -> Option<String> {
    let python = std::env::var("DMLOC_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&python)
        .args(["-c", &format!("import {module}")])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(python);
    }
    let skip = std::env::var("DMLOC_SKIP_PYTHON_TESTS").is_ok_and(|v| v == "1");
    assert!(
        skip,
        "{python} cannot import {module}: `pip install {install}` (or set DMLOC_PYTHON), or DMLOC_SKIP_PYTHON_TESTS=1 to skip"
    );
    eprintln!("SKIPPED (DMLOC_SKIP_PYTHON_TESTS=1): no Python with {module}");
    None
}

/// Runs `cmd` to the end; returns (success, stdout, stderr).
pub fn output(cmd: &mut Command) -> (bool, String, String) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("running {cmd:?}: {e}"));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs `dmloc` with `args` from the workspace root; returns (success, stdout, stderr).
pub fn dmloc(args: &[&str]) -> (bool, String, String) {
    output(
        Command::new(bin("dmloc"))
            .current_dir(workspace_root())
            .args(args),
    )
}

/// A topic prefix no other test or running instance uses.
pub fn unique_prefix(test: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!(
        "dmloc_test_{test}_{}_{}_{nanos}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// Simulates a tiny dataset (`frames` per trajectory) into `data`.
pub fn simulate_tiny(data: &Path, frames: usize) {
    let frames = frames.to_string();
    let (ok, _, err) = dmloc(&[
        "simulate",
        "--out",
        &data.to_string_lossy(),
        "--frames",
        &frames,
    ]);
    assert!(ok, "dmloc simulate: {err}");
}

/// Trains a tiny `arch` model (heatmap | posenet) for one epoch on `traj_dir`; returns
/// `dmloc train`'s stdout.
pub fn train_tiny(traj_dir: &Path, out: &Path, arch: &str) -> String {
    let (ok, stdout, err) = dmloc(&[
        "train",
        "--data",
        &traj_dir.to_string_lossy(),
        "--out",
        &out.to_string_lossy(),
        "--arch",
        arch,
        "--preset",
        "tiny",
        "--epochs",
        "1",
        "--batch",
        "8",
    ]);
    assert!(ok, "dmloc train --arch {arch}: {err}");
    stdout
}

/// A tiny simulated dataset (30 frames per trajectory) and a heatmap model trained on it
/// for one epoch, made once per test binary: the fixture of the process-graph tests.
pub struct Fixture {
    _dir: tempfile::TempDir,
    /// A temporary directory with the dataset (`data/`), the model, and each daemon's
    /// `NAME.toml` and `NAME.log`.
    pub root: PathBuf,
    /// The trained model's weights, `heatmap.safetensors` (its card beside it).
    pub model: PathBuf,
}

/// The fixture, simulated and trained on the first call; later calls share it.
pub fn fixture() -> &'static Fixture {
    static F: std::sync::OnceLock<Fixture> = std::sync::OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let data = root.join("data");
        simulate_tiny(&data, 30);
        let model = root.join("heatmap.safetensors");
        train_tiny(&data.join("traj1"), &model, "heatmap");
        Fixture {
            _dir: dir,
            root,
            model,
        }
    })
}

/// `dmloc run` on the fixture's model, the CPU grid and the live simulation of trajectory 2
/// at sensor rate, from a known start; its log in the fixture's directory as `NAME.log`.
pub struct Daemon {
    child: std::process::Child,
    log: PathBuf,
}

impl Daemon {
    /// Starts the daemon with config `NAME.toml` on topic prefix `prefix`.
    pub fn start(name: &str, prefix: &str) -> Self {
        Self::start_with(name, prefix, "")
    }

    /// As [`Daemon::start`], with `supervisor` appended to the `[supervisor]` table.
    pub fn start_with(name: &str, prefix: &str, supervisor: &str) -> Self {
        Self::start_source(
            name,
            prefix,
            "kind = \"sim\"\ntrajectory = 2\nreal_time_factor = 1.0\n",
            supervisor,
        )
    }

    /// As [`Daemon::start_with`], with `source` as the `[source]` table's body.
    pub fn start_source(name: &str, prefix: &str, source: &str, supervisor: &str) -> Self {
        let f = fixture();
        Self::start_file(
            name,
            prefix,
            &format!(
                "[model]\npath = {:?}\n\n[grid]\nbackend = \"cpu\"\ninitial_pose = [70.95, 9.55, 3.14159]\n\n\
                 [source]\n{source}\n\
                 [supervisor]\nready_timeout_s = 120.0\n{supervisor}\n",
                f.model.display().to_string()
            ),
        )
    }

    /// Starts the daemon on the config `toml` (written as `NAME.toml`) on topic prefix
    /// `prefix`.
    pub fn start_file(name: &str, prefix: &str, toml: &str) -> Self {
        let f = fixture();
        let cfg = f.root.join(format!("{name}.toml"));
        std::fs::write(&cfg, toml).unwrap();
        let log = f.root.join(format!("{name}.log"));
        let child = Command::new(bin("dmloc"))
            .current_dir(workspace_root())
            .args(["run", "--config", cfg.to_str().unwrap()])
            .env("DMLOC_PREFIX", prefix)
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let mut daemon = Self { child, log };
        daemon.wait_ready();
        daemon
    }

    /// Until the daemon says its pose stream is live (clients started before that would
    /// find no topics); panics with the log if it exits or takes over 180 s.
    fn wait_ready(&mut self) {
        let until = std::time::Instant::now() + std::time::Duration::from_secs(180);
        while !self.log().contains("ready: the pose stream is live") {
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!(
                    "dmloc run exited with {status} before ready:\n{}",
                    self.log()
                );
            }
            assert!(
                std::time::Instant::now() < until,
                "dmloc run not ready within 180 s:\n{}",
                self.log()
            );
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    /// The config file it runs on.
    pub fn config_path(&self) -> PathBuf {
        self.log.with_extension("toml")
    }

    /// The supervisor's PID.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The PIDs of the supervisor's children running `binary` (`/proc`'s comm, 15
    /// bytes at most).
    pub fn children_named(&self, binary: &str) -> Vec<u32> {
        let comm: String = binary.chars().take(15).collect();
        let tasks = std::fs::read_dir(format!("/proc/{}/task", self.pid()))
            .map(|d| d.flatten().map(|e| e.path()).collect::<Vec<_>>())
            .unwrap_or_default();
        tasks
            .iter()
            .filter_map(|t| std::fs::read_to_string(t.join("children")).ok())
            .flat_map(|c| {
                c.split_whitespace()
                    .filter_map(|p| p.parse::<u32>().ok())
                    .collect::<Vec<_>>()
            })
            .filter(|p| {
                std::fs::read_to_string(format!("/proc/{p}/comm")).is_ok_and(|c| c.trim() == comm)
            })
            .collect()
    }

    /// Its log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// SIGTERM, then whether it exited cleanly.
    pub fn stop(mut self) -> bool {
        // SAFETY: kill(2) on the PID of the child this helper spawned and has not reaped.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        self.child.wait().is_ok_and(|s| s.success())
    }
}

/// A test that fails before [`Daemon::stop`] must not leave the graph running: SIGTERM
/// (the supervisor stops its children), then SIGKILL after 10 s.
impl Drop for Daemon {
    fn drop(&mut self) {
        if !matches!(self.child.try_wait(), Ok(None)) {
            return;
        }
        // SAFETY: kill(2) on the PID of the child this helper spawned and has not reaped.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let until = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while matches!(self.child.try_wait(), Ok(None)) {
            if std::time::Instant::now() > until {
                let _ = self.child.kill();
                let _ = self.child.wait();
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
}

/// A child process a test started, killed (SIGKILL) and reaped if the test ends, or
/// fails, while it still runs.
pub struct Reaped(pub std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}
