//! heatmap-inference and markov-grid alone, as real processes, fed bad input through
//! shared memory by this test: they log it, count it, never panic, and go on.

// kill(2) and friends on the processes these tests spawn.
#![allow(unsafe_code)]

use dmloc_msgs::iceoryx2::service::port_factory::PortFactory;
use dmloc_msgs::{
    FrameHeader, Header, LikelihoodHeader, Odometry, PixelFormat, Pose2, Topic, Topics,
    create_node, open_events, open_frames, open_likelihood, open_odometry, open_pose,
};
use dmloc_tests::{bin, unique_prefix, workspace_root};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A service process, killed if the test fails before stopping it.
struct Proc(Option<Child>);

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn spawn(binary: &str, config: &Path, prefix: &str, log: &Path) -> Proc {
    Proc(Some(
        Command::new(bin(binary))
            .current_dir(workspace_root())
            .args(["--config", config.to_str().unwrap()])
            .env("DMLOC_PREFIX", prefix)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .unwrap(),
    ))
}

/// SIGTERM and the exit status.
fn stop(mut proc: Proc) -> std::process::ExitStatus {
    let Some(mut child) = proc.0.take() else {
        panic!("already stopped");
    };
    // SAFETY: the PID of a child this test spawned and has not reaped.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() > until {
            let _ = child.kill();
            panic!("ignored SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn wait_for(timeout_s: u64, what: &str, log: &Path, mut done: impl FnMut() -> bool) {
    let until = Instant::now() + Duration::from_secs(timeout_s);
    while !done() {
        assert!(
            Instant::now() < until,
            "{what}: timed out\n{}",
            std::fs::read_to_string(log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn config(dir: &Path, extra: &str) -> std::path::PathBuf {
    let p = dir.join("service.toml");
    std::fs::write(&p, format!("[grid]\nbackend = \"cpu\"\n{extra}\n")).unwrap();
    p
}

#[test]
fn inference_refuses_frames_of_the_wrong_size_or_format_and_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("svc_inference");
    let log = dir.path().join("inference.log");
    let topics = Topics::new(prefix.as_str()).unwrap();
    let node = create_node("svc_inference_test").unwrap();
    let frames = open_frames(&node, &topics, 128 * 96 * 3).unwrap();
    let frame_pub = frames.publisher().unwrap();
    let frame_events = open_events(&node, &topics, Topic::Frames)
        .unwrap()
        .notifier()
        .unwrap();
    let planes = open_likelihood(&node, &topics, 64 * 64).unwrap();
    let plane_sub = planes.subscriber().unwrap();
    let child = spawn("dmloc-inference", &config(dir.path(), ""), &prefix, &log);
    wait_for(60, "inference up", &log, || {
        planes.service().dynamic_config().number_of_publishers() > 0
            && frames.service().dynamic_config().number_of_subscribers() > 0
    });
    let send = |seq: u64, w: u32, h: u32, format: PixelFormat| {
        let bytes = (w * h * format.bytes_per_pixel()) as usize;
        let mut s = frame_pub.loan_slice_uninit(bytes).unwrap();
        *s.user_header_mut() =
            FrameHeader::packed(Header::new(seq, seq * 100_000_000), w, h, format, 0);
        s.write_from_fn(|i| (i % 251) as u8).send().unwrap();
        frame_events.notify().unwrap();
    };
    // Each refusal is awaited in the log before the next frame, so none is skipped as
    // "older than the newest".
    let refusals = || {
        std::fs::read_to_string(&log)
            .unwrap_or_default()
            .matches("refusing frame")
            .count()
    };
    send(0, 64, 48, PixelFormat::Rgb8); // wrong size
    wait_for(30, "first refusal", &log, || refusals() == 1);
    send(1, 128, 96, PixelFormat::Gray8); // wrong format
    wait_for(30, "second refusal", &log, || refusals() == 2);
    send(2, 128, 96, PixelFormat::Rgb8); // fine
    let mut got = Vec::new();
    wait_for(30, "a plane", &log, || {
        while let Some(s) = plane_sub.receive().unwrap() {
            let h = *s.user_header();
            h.validate(s.payload().len()).unwrap();
            assert!(s.payload().iter().all(|v| v.is_finite() && *v >= 0.0));
            got.push(h);
        }
        !got.is_empty()
    });
    assert_eq!(got.len(), 1, "{got:?}");
    assert_eq!(got[0].header.source_seq, 2);
    assert_eq!(got[0].header.source_stamp_ns, 200_000_000);
    assert_eq!((got[0].width, got[0].height), (64, 64));
    assert_eq!(got[0].frames_dropped, 2);
    assert!(stop(child).success());
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.contains("source.frame_size") && text.contains("Gray8"),
        "{text}"
    );
}

#[test]
fn grid_counts_nan_odometry_stale_and_malformed_planes_and_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("svc_grid");
    let log = dir.path().join("grid.log");
    let topics = Topics::new(prefix.as_str()).unwrap();
    let node = create_node("svc_grid_test").unwrap();
    let odom_pub = open_odometry(&node, &topics).unwrap().publisher().unwrap();
    let planes = open_likelihood(&node, &topics, 64 * 64).unwrap();
    let plane_pub = planes.publisher().unwrap();
    let pose = open_pose(&node, &topics).unwrap();
    let pose_sub = pose.subscriber().unwrap();
    let wake = |t: Topic| open_events(&node, &topics, t).unwrap().notifier().unwrap();
    let (odom_events, plane_events) = (wake(Topic::Odometry), wake(Topic::Likelihood));
    let cfg = config(dir.path(), "initial_pose = [40.0, 40.0, 0.0]");
    let child = spawn("dmloc-markov-grid", &cfg, &prefix, &log);
    wait_for(60, "grid up", &log, || {
        pose.service().dynamic_config().number_of_publishers() > 0
            && planes.service().dynamic_config().number_of_subscribers() > 0
    });
    let odom = |seq: u64, stamp_ms: u64, x: f64| {
        let o = Odometry::new(
            Header::new(seq, stamp_ms * 1_000_000),
            Pose2::new(x, 0.0, 0.0),
        );
        odom_pub.send_copy(o).unwrap();
        odom_events.notify().unwrap();
    };
    let plane = |seq: u64, stamp_ms: u64, cells: usize| {
        let mut s = plane_pub.loan_slice_uninit(cells).unwrap();
        let frame = Header::new(seq, stamp_ms * 1_000_000);
        *s.user_header_mut() = LikelihoodHeader {
            header: Header::derived(seq, stamp_ms * 1_000_000, &frame),
            width: 64,
            height: 64,
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            cell_m: 1.25,
            frames_dropped: 0,
            frames_rejected: 0,
            plane_count: 1,
            _pad: 0,
        };
        // A peak at (40 m, 40 m): cell (32, 32).
        s.write_from_fn(|k| if k == 32 * 64 + 32 { 1.0 } else { 0.1 })
            .send()
            .unwrap();
        plane_events.notify().unwrap();
    };
    let mut poses = Vec::new();
    let collect = |n: usize, poses: &mut Vec<dmloc_msgs::PoseEstimate>| {
        wait_for(30, &format!("{n} poses"), &log, || {
            while let Some(s) = pose_sub.receive().unwrap() {
                poses.push(*s.payload());
            }
            poses.len() >= n
        });
    };
    odom(0, 0, 0.0);
    odom(1, 20, 0.01);
    odom(2, 40, f64::NAN); // refused, counted
    odom(3, 60, 0.02);
    odom(4, 100, 0.03);
    plane(0, 100, 64 * 64);
    collect(1, &mut poses);
    assert_eq!(poses[0].header.source_seq, 0);
    assert_eq!(poses[0].header.stamp_ns, 100_000_000);
    assert!(poses[0].pose_in_map.is_finite());
    assert!(
        (poses[0].pose_in_map.x_m - 40.0).abs() < 2.0,
        "{:?}",
        poses[0]
    );
    assert_eq!(poses[0].inputs_dropped, 1);
    plane(1, 50, 64 * 64); // older than the newest applied: dropped
    plane(2, 150, 10); // header and payload disagree: refused
    odom(5, 200, 0.04);
    plane(3, 200, 64 * 64);
    collect(2, &mut poses);
    // Poses come in order, so the one for plane 3 being second means planes 1 and 2
    // gave none.
    assert_eq!(poses[1].header.source_seq, 3, "{poses:?}");
    assert!(poses[1].header.seq > poses[0].header.seq);
    // NaN odometry, the stale plane, the malformed plane: each counted once.
    assert_eq!(poses[1].inputs_dropped, 3, "{:?}", poses[1]);
    assert!(stop(child).success());
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.contains("odometry refused") && text.contains("older than the newest"),
        "{text}"
    );
}
