//! The ROS 2 bridge against an independent DDS implementation: `dmloc run` with
//! `ros2.enabled` starts `dmloc-ros2` (RustDDS) under the supervisor; a peer on PyPI
//! `cyclonedds` (Eclipse Cyclone DDS, `tests/python/ros2_peer.py`) declares ROS 2's type
//! names itself, reads `/amcl_pose`, `/tf`, the belief grid and the status while the
//! graph runs, times each pose from iceoryx2 to DDS, publishes an `/initialpose` that
//! moves the estimate, and calls the re-localisation service as rmw_cyclonedds does.
//! Needs Python with `cyclonedds` and `iceoryx2` (`DMLOC_PYTHON`; `.ci/run` sets one
//! up); fails without it unless `DMLOC_SKIP_PYTHON_TESTS=1`. Killed, the bridge is
//! restarted by the supervisor and the poses flow again.

// kill(2) on the bridge, to see the supervisor restart it.
#![allow(unsafe_code)]

use dmloc_tests::{Daemon, unique_prefix, workspace_root};
use std::process::Command;

/// Python with the independent DDS (PyPI Cyclone DDS) and dmloc's binding's iceoryx2.
fn cyclone_python() -> Option<String> {
    dmloc_tests::python_with(
        "cyclonedds, iceoryx2",
        "cyclonedds==11.0.1 iceoryx2==0.10.0",
    )
}

#[test]
fn a_cyclone_dds_peer_reads_the_pose_and_moves_it_with_an_initial_pose() {
    let Some(python) = cyclone_python() else {
        return;
    };
    let prefix = unique_prefix("ros2");
    // A domain of its own: parallel runs of this test on one network do not mix.
    let domain = 1 + std::process::id() % 200;
    let daemon = Daemon::start_with(
        "ros2",
        &prefix,
        &format!(
            "\n[ros2]\nenabled = true\ndomain_id = {domain}\nservice_mapping = \"cyclone\"\nbelief_period_s = 0.2\n"
        ),
    );
    let peer = workspace_root().join("tests/python/ros2_peer.py");
    let (ok, out, err) = dmloc_tests::output(
        Command::new(&python)
            .arg(&peer)
            .args(["--domain", &domain.to_string(), "--poses", "40"])
            .args(["--initial-pose", "30.0", "50.0", "0.0", "--timeout-s", "90"])
            .env("DMLOC_PREFIX", &prefix),
    );
    println!("{out}");
    assert!(ok && out.contains("\nOK"), "{out}\n{err}\n{}", daemon.log());
    let line = |key: &str| {
        out.lines()
            .find(|l| l.starts_with(key))
            .unwrap_or_else(|| panic!("no {key} in {out}"))
            .to_string()
    };
    // The pose is in the map frame with the filter's covariance on x, y and yaw.
    let summary = line("amcl_pose_summary");
    assert!(summary.contains("frame map"), "{summary}");
    let field = |l: &str, k: &str| -> f64 {
        let w: Vec<&str> = l.split_whitespace().collect();
        let i = w.iter().position(|x| *x == k).unwrap();
        w[i + 1].parse().unwrap()
    };
    assert!(
        field(&summary, "var_x") > 0.0 && field(&summary, "var_yaw") > 0.0,
        "{summary}"
    );
    let tf = line("tf ");
    assert!(tf.starts_with("tf map -> odom"), "{tf}");
    let grid = line("grid ");
    assert!(grid.contains("peak 100"), "{grid}");
    assert!(line("status level").contains("status="), "{out}");
    let moved: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("initialpose_moved"))
        .collect();
    assert_eq!(moved.len(), 2, "{out}");
    assert!(
        (field(moved[0], "x") - 30.0).hypot(field(moved[0], "y") - 50.0) < 5.0,
        "{out}"
    );
    assert!(
        (field(moved[1], "x") - 40.0).hypot(field(moved[1], "y") - 40.0) < 5.0,
        "{out}"
    );
    assert!(
        line("relocalise_topic_status").ends_with("unknown"),
        "{out}"
    );
    assert!(
        line("relocalise_service_status").ends_with("unknown"),
        "{out}"
    );
    assert!(
        daemon.log().contains("[ros2]"),
        "the bridge runs under the supervisor"
    );

    // Supervised like the others: killed, it is restarted and the poses flow again.
    let bridge = daemon.children_named("dmloc-ros2");
    assert_eq!(
        bridge.len(),
        1,
        "one bridge under the supervisor: {bridge:?}"
    );
    // SAFETY: kill(2) on the bridge that the daemon this test started has spawned.
    unsafe {
        libc::kill(bridge[0] as libc::pid_t, libc::SIGKILL);
    }
    let until = std::time::Instant::now() + std::time::Duration::from_secs(30);
    loop {
        let now = daemon.children_named("dmloc-ros2");
        if !now.is_empty() && !now.contains(&bridge[0]) {
            break;
        }
        assert!(
            std::time::Instant::now() < until,
            "the bridge was not restarted:\n{}",
            daemon.log()
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let (ok, out, err) = dmloc_tests::output(
        Command::new(&python)
            .arg(&peer)
            .args([
                "--domain",
                &domain.to_string(),
                "--poses",
                "10",
                "--only-poses",
            ])
            .args(["--initial-pose", "30.0", "50.0", "0.0", "--timeout-s", "60"])
            .env("DMLOC_PREFIX", &prefix),
    );
    assert!(
        ok && out.contains("\nOK"),
        "after the restart: {out}\n{err}\n{}",
        daemon.log()
    );
    assert!(
        daemon.log().contains("service=\"ros2\"")
            && daemon.log().matches("started service=\"ros2\"").count() >= 2,
        "the supervisor logged the restart:\n{}",
        daemon.log()
    );
    assert!(daemon.stop(), "dmloc run did not stop cleanly");
}

/// The robot's own sensors over ROS 2: a Cyclone DDS peer publishes the fixture's test
/// drive as `/odom` and `/camera/image_raw` (`bgr8`), camera-ingest takes them
/// (`source.kind = "ros2"`), and the bridge answers each frame with an `/amcl_pose`
/// stamped with it, on the drive.
#[test]
fn the_graph_localises_on_ros2_odometry_and_camera_images() {
    let Some(python) = cyclone_python() else {
        return;
    };
    let f = dmloc_tests::fixture();
    let data = f.root.join("data/traj2");
    let ds = dmloc_world::dataset::Dataset::open(&data).unwrap();
    let first = image::open(&ds.frames[0].path).unwrap().to_rgb8();
    let (width, height) = first.dimensions();
    let mut raw = Vec::new();
    for e in &ds.frames {
        raw.extend_from_slice(image::open(&e.path).unwrap().to_rgb8().as_raw());
    }
    let raw_path = f.root.join("traj2.rgb");
    std::fs::write(&raw_path, &raw).unwrap();

    let prefix = unique_prefix("ros2_sensors");
    let domain = 1 + (std::process::id() + 101) % 200;
    // The peer first: the daemon is ready once the first frame came through.
    let peer_err = f.root.join("ros2_sensors_peer.log");
    let mut peer = dmloc_tests::Reaped(
        Command::new(&python)
            .arg(workspace_root().join("tests/python/ros2_sensors.py"))
            .args(["--domain", &domain.to_string(), "--dataset"])
            .arg(&data)
            .arg("--frames-rgb")
            .arg(&raw_path)
            .args([
                "--width",
                &width.to_string(),
                "--height",
                &height.to_string(),
            ])
            .stdout(std::process::Stdio::piped())
            .stderr(std::fs::File::create(&peer_err).unwrap())
            .spawn()
            .unwrap(),
    );
    let daemon = Daemon::start_source(
        "ros2_sensors",
        &prefix,
        &format!("kind = \"ros2\"\nframe_size = [{width}, {height}]\n"),
        &format!("\n[ros2]\nenabled = true\ndomain_id = {domain}\n"),
    );
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut peer.0.stdout.take().unwrap(), &mut stdout).unwrap();
    let status = peer.0.wait().unwrap();
    assert!(
        status.success() && stdout.contains("\nOK"),
        "{stdout}\n{}\n{}",
        std::fs::read_to_string(&peer_err).unwrap_or_default(),
        daemon.log()
    );
    // A pose for (nearly) every frame, stamped with it, near the ground truth there.
    let poses: Vec<(u64, f64, f64)> = stdout
        .lines()
        .filter_map(|l| l.strip_prefix("pose "))
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            (
                w[0].parse().unwrap(),
                w[1].parse().unwrap(),
                w[2].parse().unwrap(),
            )
        })
        .collect();
    let frames: Vec<u64> = ds.frames.iter().map(|e| e.stamp_ns).collect();
    let on_frames = poses.iter().filter(|p| frames.contains(&p.0)).count();
    assert!(
        on_frames * 10 >= frames.len() * 9,
        "{on_frames} of {} frames answered:\n{stdout}",
        frames.len()
    );
    let mut worst = 0.0f64;
    for &(stamp, x, y) in &poses {
        let gt = ds
            .ground_truth
            .iter()
            .min_by_key(|g| g.stamp_ns().abs_diff(stamp))
            .unwrap()
            .to_planar();
        worst = worst.max((x - gt.x_m).hypot(y - gt.y_m));
    }
    println!(
        "{on_frames} of {} frames answered, worst error {worst:.2} m",
        frames.len()
    );
    // Measured: 30 of 30, worst 0.23 m (the known start and the odometry carry it).
    assert!(worst < 1.5, "off the drive by {worst:.1} m:\n{stdout}");
    assert!(
        daemon
            .log()
            .contains("camera-ingest starting on ROS 2 sensors")
    );
    assert!(daemon.stop(), "dmloc run did not stop cleanly");
}
