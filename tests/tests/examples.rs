//! The client examples of `dmloc-msgs` (`shared/msgs/examples`) against a running graph:
//! what the README tells a client author to start from must work.

use dmloc_tests::{Daemon, example, unique_prefix};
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
    let prefix = unique_prefix("examples");
    // Built before the graph starts, so the graph's clock is not spent on a build.
    for name in ["pose_listener", "set_pose", "health_monitor"] {
        assert!(example(name).is_file(), "{name} not built");
    }
    let daemon = Daemon::start("examples", &prefix);
    let log_text = || daemon.log();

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

    assert!(daemon.stop(), "dmloc run did not stop cleanly");
}
