//! The daemon on the three-storey car park (`config/storeys.toml`: the simulated building's
//! storeys and scissor ramps, the belief over its floors) runs the real graph, and every
//! pose says how many floors its belief spans and how sure it is of the one it names. The
//! one-storey network cannot tell floors apart and the drive starts far from the ramps, so
//! from a start pose without a floor the floors keep their equal share (1/3 each).

// kill(2) on the grid, to see it resume on its floor.
#![allow(unsafe_code)]

use dmloc_tests::{Daemon, unique_prefix};

#[test]
fn poses_carry_the_floor_and_its_probability() {
    let prefix = unique_prefix("floors");
    // The example's [map] here, its [source] storeys in the test's own [source].
    let storeys = include_str!("../../config/storeys.toml");
    let map = storeys.split("[source]").next().unwrap();
    assert!(map.contains("[map]") && map.contains("floors = 3"), "{map}");
    let daemon = Daemon::start_source(
        "floors",
        &prefix,
        "kind = \"sim\"\ntrajectory = 2\nreal_time_factor = 1.0\nfloors = 3\n",
        &format!("\n{map}"),
    );
    let (ok, out, err) = dmloc_tests::output(
        std::process::Command::new(dmloc_tests::bin("dmloc"))
            .args(["echo", "pose", "-n", "5", "--idle-timeout-s", "30"])
            .env("DMLOC_PREFIX", &prefix),
    );
    assert!(ok, "{err}\n{}", daemon.log());
    for line in out.lines() {
        let p: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(p["floor_count"], 3, "{line}");
        let prob = p["floor_probability"].as_f64().unwrap();
        assert!((prob - 1.0 / 3.0).abs() < 0.02, "{line}");
        assert!(p["floor"].as_u64().unwrap() < 3, "{line}");
        assert!(p["modes"][0]["floor"].as_u64().is_some(), "{line}");
    }
    assert_eq!(out.lines().count(), 5, "{out}");

    // Told the floor, the belief is on it alone; a floor the map lacks is refused.
    let dmloc = |args: &[&str]| {
        dmloc_tests::output(
            std::process::Command::new(dmloc_tests::bin("dmloc"))
                .args(args)
                .env("DMLOC_PREFIX", &prefix),
        )
    };
    let cfg = daemon.config_path();
    let cfg = cfg.to_str().unwrap();
    let (ok, out, err) = dmloc(&[
        "set-pose", "70.9", "9.5", "3.1416", "--floor", "2", "--config", cfg,
    ]);
    assert!(ok && out.contains("on floor 2"), "{out}{err}");
    let (ok, out, err) = dmloc(&["echo", "pose", "-n", "3", "--idle-timeout-s", "30"]);
    assert!(ok, "{err}");
    let last: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(last["floor"], 2, "{last}");
    assert!(last["floor_probability"].as_f64().unwrap() > 0.99, "{last}");
    let (ok, _, err) = dmloc(&[
        "set-pose", "70.9", "9.5", "3.1416", "--floor", "3", "--config", cfg,
    ]);
    assert!(
        !ok && err.contains("floor 3") && err.contains("map.floors"),
        "{err}"
    );

    // A crashed grid resumes on the floor it knew (the warm start carries it).
    let grid = daemon.children_named("dmloc-markov-grid");
    assert_eq!(grid.len(), 1, "{grid:?}");
    // SAFETY: kill(2) on the grid that the daemon this test started has spawned.
    unsafe {
        libc::kill(grid[0] as libc::pid_t, libc::SIGKILL);
    }
    let until = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while daemon
        .log()
        .matches("resuming from the last published pose")
        .count()
        < 1
    {
        assert!(
            std::time::Instant::now() < until,
            "no warm start:\n{}",
            daemon.log()
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let (ok, out, err) = dmloc(&["echo", "pose", "-n", "3", "--idle-timeout-s", "30"]);
    assert!(ok, "{err}");
    let last: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(last["floor"], 2, "{last}");
    assert!(last["floor_probability"].as_f64().unwrap() > 0.99, "{last}");
    assert!(daemon.stop(), "dmloc run did not stop cleanly");
}
