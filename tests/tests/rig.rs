//! The paper's setting through the real graph: the three-storey car park seen by the
//! three-camera front rig. camera-ingest renders each time step's three views into one
//! `frames` sample, heatmap-inference runs the committed rig model on it and publishes one
//! likelihood plane per floor in one sample, and markov-grid takes them per floor.

use dmloc_tests::{Daemon, unique_prefix, workspace_root};

#[test]
fn the_rig_reaches_the_grid_as_one_frame_set_and_one_plane_per_floor() {
    let prefix = unique_prefix("rig");
    let storeys = include_str!("../../config/storeys.toml");
    let map = storeys.split("[source]").next().unwrap();
    assert!(map.contains("[map]") && map.contains("floors = 3"), "{map}");
    let model = workspace_root().join("models/heatmap_rig.safetensors");
    let daemon = Daemon::start_file(
        "rig",
        &prefix,
        &format!(
            "{map}\n[model]\npath = {:?}\n\n[grid]\nbackend = \"cpu\"\n\
             initial_pose = [70.95, 9.55, 3.14159]\ninitial_floor = 1\n\n\
             [source]\nkind = \"sim\"\ntrajectory = 2\nreal_time_factor = 1.0\nfloors = 3\ncameras = 3\n\n\
             [supervisor]\nready_timeout_s = 120.0\n",
            model.display().to_string()
        ),
    );
    let dmloc = |args: &[&str]| {
        dmloc_tests::output(
            std::process::Command::new(dmloc_tests::bin("dmloc"))
                .args(args)
                .env("DMLOC_PREFIX", &prefix),
        )
    };
    // Every likelihood sample holds three planes; the start floor's (floor 1) is the
    // strongest on most of them (the floor head sees floor 1's colour band and numbers).
    let (ok, out, err) = dmloc(&["echo", "likelihood", "-n", "10", "--idle-timeout-s", "30"]);
    assert!(ok, "{err}\n{}", daemon.log());
    let mut floor1_strongest = 0;
    for line in out.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["plane_count"], 3, "{line}");
        let peaks: Vec<f64> = v["plane_max"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p.as_f64().unwrap())
            .collect();
        assert_eq!(peaks.len(), 3, "{line}");
        if peaks[1] >= peaks[0] && peaks[1] >= peaks[2] {
            floor1_strongest += 1;
        }
    }
    assert_eq!(out.lines().count(), 10, "{out}");
    assert!(
        floor1_strongest >= 6,
        "floor 1 strongest on {floor1_strongest} of 10\n{out}"
    );
    // The poses: on floor 1, near the start, the belief over three floors.
    let (ok, out, err) = dmloc(&["echo", "pose", "-n", "5", "--idle-timeout-s", "30"]);
    assert!(ok, "{err}");
    for line in out.lines() {
        let p: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(p["floor_count"], 3, "{line}");
        assert_eq!(p["floor"], 1, "{line}");
        assert!(p["floor_probability"].as_f64().unwrap() > 0.9, "{line}");
    }
    assert!(
        !daemon.log().contains("refusing"),
        "a frame set or a plane was refused:\n{}",
        daemon.log()
    );
    assert!(daemon.stop(), "dmloc run did not stop cleanly");
}
