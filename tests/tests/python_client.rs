//! The shipped Python client (`shared/msgs/bindings/python/dmloc_msgs.py`, on PyPI
//! `iceoryx2` 0.10) against a running graph: it reads poses, sets the pose, and draws the
//! belief. Needs Python 3 with `iceoryx2` (`DMLOC_PYTHON`, else `python3`; `.ci/run` sets
//! one up); fails without it unless `DMLOC_SKIP_PYTHON_TESTS=1`.

use dmloc_tests::{Daemon, fixture, unique_prefix, workspace_root};
use std::process::Command;

fn client(python: &str, args: &[&str], prefix: &str) -> (bool, String, String) {
    let module = workspace_root().join("shared/msgs/bindings/python/dmloc_msgs.py");
    dmloc_tests::output(
        Command::new(python)
            .arg(module)
            .args(args)
            .env("DMLOC_PREFIX", prefix)
            .current_dir(std::env::temp_dir()),
    )
}

#[test]
fn the_python_client_reads_poses_sets_the_pose_and_draws_the_belief() {
    let Some(python) = dmloc_tests::python_with("iceoryx2", "iceoryx2==0.10.0") else {
        return;
    };
    let f = fixture();
    let prefix = unique_prefix("python");
    let daemon = Daemon::start("python", &prefix);
    let log_text = || daemon.log();

    let (ok, out, err) = client(&python, &["poses", "-n", "5"], &prefix);
    assert!(ok, "{err}\n{}", log_text());
    let seqs: Vec<u64> = out
        .lines()
        .map(|l| l.split_whitespace().nth(1).unwrap().parse().unwrap())
        .collect();
    assert_eq!(seqs.len(), 5, "{out}");
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{out}");

    let (ok, out, err) = client(&python, &["set-pose", "30.0", "50.0", "0.0"], &prefix);
    assert!(ok && out.starts_with("ok True"), "{out}{err}");
    let (ok, out, err) = client(&python, &["poses", "-n", "3"], &prefix);
    assert!(ok, "{err}");
    let last: Vec<&str> = out.lines().last().unwrap().split_whitespace().collect();
    let at = |k: &str| -> f64 {
        let i = last.iter().position(|w| *w == k).unwrap();
        last[i + 1].parse().unwrap()
    };
    assert!((at("x_m") - 30.0).hypot(at("y_m") - 50.0) < 5.0, "{last:?}");

    let pgm = f.root.join("belief.pgm");
    let (ok, out, err) = client(
        &python,
        &["belief", "--out", pgm.to_str().unwrap()],
        &prefix,
    );
    assert!(ok, "{err}");
    assert!(out.contains("belief 40 x 40"), "{out}");
    let bytes = std::fs::read(&pgm).unwrap();
    assert!(bytes.starts_with(b"P5 40 40 255\n"));
    assert_eq!(bytes.len(), "P5 40 40 255\n".len() + 40 * 40);
    assert!(
        bytes.iter().skip(13).any(|&b| b == 255),
        "the peak is drawn"
    );

    assert!(daemon.stop(), "dmloc run did not stop cleanly");
}
