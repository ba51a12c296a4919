//! The client examples of `dmloc-msgs` (`shared/msgs/examples`) against a running graph:
//! what the README tells a client author to start from must work.

// kill(2) on the daemon this test spawned.
#![allow(unsafe_code)]

use dmloc_tests::{bin, example, fixture, unique_prefix, workspace_root};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs an example on `prefix` with a deadline; returns (success, stdout, stderr).
fn run_example(name: &str, args: &[&str], prefix: &str) -> (bool, String, String) {
    let mut child = Command::new(example(name))
        .args(args)
        .env("DMLOC_PREFIX", prefix)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("running example {name}: {e}"));
    let until = Instant::now() + Duration::from_secs(60);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > until {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn pose_listener_set_pose_and_health_monitor_work_against_the_graph() {
    let f = fixture();
    let prefix = unique_prefix("examples");
    let cfg = f.root.join("examples.toml");
    std::fs::write(
        &cfg,
        format!(
            "[model]\npath = {:?}\n\n[grid]\nbackend = \"cpu\"\ninitial_pose = [70.95, 9.55, 3.14159]\n\n\
             [source]\nkind = \"sim\"\ntrajectory = 2\nreal_time_factor = 1.0\n\n\
             [supervisor]\nready_timeout_s = 120.0\n",
            f.model.display().to_string()
        ),
    )
    .unwrap();
    // Built before the graph starts, so the graph's clock is not spent on a build.
    for name in ["pose_listener", "set_pose", "health_monitor"] {
        assert!(example(name).is_file(), "{name} not built");
    }
    let log = f.root.join("examples.log");
    let mut run = Command::new(bin("dmloc"))
        .current_dir(workspace_root())
        .args(["run", "--config", cfg.to_str().unwrap()])
        .env("DMLOC_PREFIX", &prefix)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let log_text = || std::fs::read_to_string(&log).unwrap_or_default();

    // Five poses, in order.
    let (ok, out, err) = run_example("pose_listener", &["5"], &prefix);
    assert!(ok, "{err}\n{}", log_text());
    let seqs: Vec<u64> = out
        .lines()
        .filter(|l| l.starts_with("seq "))
        .map(|l| l.split_whitespace().nth(1).unwrap().parse().unwrap())
        .collect();
    assert_eq!(seqs.len(), 5, "{out}");
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{out}");

    // The grid takes the pose, and the next poses are there.
    let (ok, out, err) = run_example("set_pose", &["30.0", "50.0", "0.0"], &prefix);
    assert!(ok && out.starts_with("ok true"), "{out}{err}");
    let (ok, out, err) = run_example("pose_listener", &["3"], &prefix);
    assert!(ok, "{err}");
    let last = out.lines().last().unwrap();
    // "seq … x 30.00 m, y 50.00 m, …"
    let field = |name: &str| -> f64 {
        let w: Vec<&str> = last.split_whitespace().collect();
        let i = w.iter().position(|x| *x == name).unwrap();
        w[i + 1].parse().unwrap()
    };
    assert!((field("x") - 30.0).hypot(field("y") - 50.0) < 5.0, "{last}");
    // A bad request is refused with a message, not a crash.
    let (ok, _, err) = run_example("set_pose", &["1.0"], &prefix);
    assert!(!ok && err.contains("usage"), "{err}");

    // One health report: every service running.
    let (ok, out, err) = run_example("health_monitor", &["1"], &prefix);
    assert!(ok, "{err}");
    for name in ["grid", "inference", "ingest"] {
        assert!(
            out.lines()
                .any(|l| l.contains(&format!("service {name} state Running"))),
            "{name}: {out}"
        );
    }

    // SAFETY: SIGTERM to the `dmloc run` this test spawned.
    unsafe {
        libc::kill(run.id() as libc::pid_t, libc::SIGTERM);
    }
    assert!(run.wait().unwrap().success(), "{}", log_text());
}
