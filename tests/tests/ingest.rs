//! camera-ingest as a real process: it publishes a dataset's frames, odometry and ground
//! truth through shared memory to a subscriber in this (another) process.

use dmloc_msgs::{Topics, create_node, open_frames, open_ground_truth, open_odometry};
use dmloc_tests::{bin, unique_prefix};
use dmloc_world::dataset::{DatasetSpec, write_dataset};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn tiny_dataset(frames: usize) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = DatasetSpec::default_set().remove(1);
    spec.max_frames = frames;
    write_dataset(dir.path(), &spec, &|_, _| {}).unwrap();
    dir
}

fn ingest(prefix: &str, args: &[&str]) -> Child {
    Command::new(bin("dmloc-ingest"))
        .args(args)
        .env("DMLOC_PREFIX", prefix)
        .env("DMLOC_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning dmloc-ingest")
}

fn stderr_of(child: Child) -> (bool, String) {
    let out = child.wait_with_output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Calls `poll` (true when it received something) until the child has exited and nothing
/// more arrives; fails after a minute.
fn poll_until_exit(child: &mut Child, mut poll: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let idle = !poll();
        if idle && child.try_wait().unwrap().is_some() {
            return;
        }
        assert!(Instant::now() < deadline, "ingest did not finish");
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// A PNG's pixels as packed RGB8, the frames topic's layout.
fn png_rgb(path: &std::path::Path) -> Vec<u8> {
    image::open(path).unwrap().to_rgb8().into_raw()
}

#[test]
fn replays_a_dataset_in_order_with_sizes_and_stamps() {
    let data = tiny_dataset(10);
    let ds = dmloc_world::dataset::Dataset::open(data.path()).unwrap();
    let prefix = unique_prefix("replay");
    let topics = Topics::new(prefix.clone()).unwrap();
    let node = create_node("ingest_test").unwrap();
    let frame_bytes = 128 * 96 * 3;
    let frames = open_frames(&node, &topics, frame_bytes)
        .unwrap()
        .subscriber()
        .unwrap();
    let odom = open_odometry(&node, &topics).unwrap().subscriber().unwrap();
    let gt = open_ground_truth(&node, &topics)
        .unwrap()
        .subscriber()
        .unwrap();

    let mut child = ingest(
        &prefix,
        &["--dataset", data.path().to_str().unwrap(), "--rtf", "2"],
    );
    let mut got = Vec::new();
    let (mut odom_stamps, mut gt_n) = (Vec::new(), 0usize);
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let mut idle = true;
        while let Some(s) = frames.receive().unwrap() {
            let h = *s.user_header();
            got.push((
                h.header.seq,
                h.header.stamp_ns,
                h.width,
                h.height,
                s.payload().to_vec(),
            ));
            idle = false;
        }
        while let Some(s) = odom.receive().unwrap() {
            odom_stamps.push(s.payload().header.stamp_ns);
            idle = false;
        }
        while gt.receive().unwrap().is_some() {
            gt_n += 1;
            idle = false;
        }
        if idle && child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(Instant::now() < deadline, "ingest did not finish");
        std::thread::sleep(Duration::from_millis(2));
    }
    let (ok, log) = stderr_of(child);
    assert!(ok, "{log}");
    assert_eq!(got.len(), 10, "{log}");
    for (k, (seq, stamp, w, h, pixels)) in got.iter().enumerate() {
        assert_eq!(*seq, k as u64);
        assert_eq!(*stamp, ds.frames[k].stamp_ns);
        assert_eq!((*w, *h), (128, 96));
        let want = png_rgb(&ds.frames[k].path);
        assert!(pixels == &want, "frame {k} pixels differ from its PNG");
    }
    assert_eq!(odom_stamps.len(), ds.odometry.len());
    assert!(odom_stamps.windows(2).all(|w| w[0] < w[1]));
    assert_eq!(gt_n, ds.ground_truth.len());
}

#[test]
fn bad_inputs_stop_it_with_a_message_naming_the_file() {
    let data = tiny_dataset(3);
    let prefix = unique_prefix("bad");
    // A missing frame.
    std::fs::remove_file(data.path().join("frames/000001.png")).unwrap();
    let (ok, log) = stderr_of(ingest(
        &prefix,
        &["--dataset", data.path().to_str().unwrap()],
    ));
    assert!(!ok && log.contains("000001.png"), "{log}");
    // A malformed TUM line: file and line number.
    let data = tiny_dataset(3);
    let tum = data.path().join("odometry.tum");
    let text = std::fs::read_to_string(&tum).unwrap();
    std::fs::write(&tum, format!("{text}1.5 0 0 nonsense\n")).unwrap();
    let lines = text.lines().count() + 1;
    let (ok, log) = stderr_of(ingest(
        &prefix,
        &["--dataset", data.path().to_str().unwrap()],
    ));
    assert!(
        !ok && log.contains(&format!("odometry.tum:{lines}")),
        "{log}"
    );
    // Frames of another size than the configuration.
    let data = tiny_dataset(3);
    let cfg = data.path().join("other_size.toml");
    std::fs::write(&cfg, "[source]\nframe_size = [64, 48]\n").unwrap();
    let (ok, log) = stderr_of(ingest(
        &prefix,
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--dataset",
            data.path().to_str().unwrap(),
        ],
    ));
    assert!(
        !ok && log.contains("000000.png") && log.contains("frame_size"),
        "{log}"
    );
}

#[test]
fn sigterm_stops_it_cleanly_and_a_second_instance_is_refused() {
    let prefix = unique_prefix("term");
    let mut first = ingest(
        &prefix,
        &["--source", "sim", "--trajectory", "2", "--rtf", "1"],
    );
    // Wait until it publishes, so it owns the topics.
    let topics = Topics::new(prefix.clone()).unwrap();
    let node = create_node("ingest_term_test").unwrap();
    let frames = open_frames(&node, &topics, 128 * 96 * 3)
        .unwrap()
        .subscriber()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while frames.receive().unwrap().is_none() {
        assert!(Instant::now() < deadline, "no frame arrived");
        assert!(first.try_wait().unwrap().is_none(), "ingest exited early");
        std::thread::sleep(Duration::from_millis(5));
    }
    let (ok, log) = stderr_of(ingest(&prefix, &["--source", "sim", "--rtf", "1"]));
    assert!(
        !ok && log.contains("frames") && log.contains(&prefix),
        "{log}"
    );
    let status = Command::new("kill")
        .args(["-TERM", &first.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let deadline = Instant::now() + Duration::from_secs(30);
    while first.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "ingest ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(10));
    }
    let (ok, log) = stderr_of(first);
    assert!(ok && log.contains("termination requested"), "{log}");
}

#[test]
fn at_rtf_0_it_waits_for_each_frames_likelihood_and_drops_nothing() {
    use dmloc_msgs::{Header, LikelihoodHeader, open_likelihood};
    let data = tiny_dataset(15);
    let prefix = unique_prefix("lossless");
    let topics = Topics::new(prefix.clone()).unwrap();
    let node = create_node("ingest_ack_test").unwrap();
    let frames = open_frames(&node, &topics, 128 * 96 * 3)
        .unwrap()
        .subscriber()
        .unwrap();
    let planes = open_likelihood(&node, &topics, 4)
        .unwrap()
        .publisher()
        .unwrap();
    let mut child = ingest(
        &prefix,
        &[
            "--dataset",
            data.path().to_str().unwrap(),
            "--rtf",
            "0",
            "--wait-for-likelihood",
        ],
    );
    // A slow consumer: 30 ms per frame, far slower than an unpaced replay.
    let mut seqs = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "ingest did not finish");
        if let Some(s) = frames.receive().unwrap() {
            let h = s.user_header().header;
            seqs.push(h.seq);
            drop(s);
            std::thread::sleep(Duration::from_millis(30));
            let mut plane = planes.loan_slice_uninit(4).unwrap();
            *plane.user_header_mut() = LikelihoodHeader {
                header: Header::derived(h.seq, h.stamp_ns, &h),
                width: 2,
                height: 2,
                origin_x_m: 0.0,
                origin_y_m: 0.0,
                cell_m: 40.0,
                frames_dropped: 0,
                frames_rejected: 0,
                plane_count: 1,
                _pad: 0,
            };
            plane.write_from_fn(|_| 0.5).send().unwrap();
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    while let Some(s) = frames.receive().unwrap() {
        seqs.push(s.user_header().header.seq);
    }
    let (ok, log) = stderr_of(child);
    assert!(ok, "{log}");
    assert_eq!(seqs, (0..15).collect::<Vec<u64>>(), "{log}");
    assert!(!log.contains("going on"), "an ack timed out: {log}");
}

/// The live simulation renders exactly the frames `dmloc simulate` writes as PNGs (same
/// trajectory, day, camera and stamps), so the offline comparison and the online graph
/// see the same images.
#[test]
fn live_rendering_equals_the_pngs_simulate_writes() {
    let data = tiny_dataset(6);
    let ds = dmloc_world::dataset::Dataset::open(data.path()).unwrap();
    let cfg = data.path().join("live.toml");
    std::fs::write(
        &cfg,
        "[source]\nkind = \"sim\"\ntrajectory = 2\nmax_frames = 6\nreal_time_factor = 2.0\n",
    )
    .unwrap();
    let prefix = unique_prefix("live_png");
    let topics = Topics::new(prefix.clone()).unwrap();
    let node = create_node("ingest_live_test").unwrap();
    let frames = open_frames(&node, &topics, 128 * 96 * 3)
        .unwrap()
        .subscriber()
        .unwrap();
    let mut child = ingest(&prefix, &["--config", cfg.to_str().unwrap()]);
    let mut got = Vec::new();
    poll_until_exit(&mut child, || {
        let mut any = false;
        while let Some(s) = frames.receive().unwrap() {
            got.push((s.user_header().header.stamp_ns, s.payload().to_vec()));
            any = true;
        }
        any
    });
    let (ok, log) = stderr_of(child);
    assert!(ok, "{log}");
    assert_eq!(got.len(), 6, "{log}");
    for (k, (stamp, pixels)) in got.iter().enumerate() {
        assert_eq!(*stamp, ds.frames[k].stamp_ns, "frame {k}");
        let want = png_rgb(&ds.frames[k].path);
        let differ = pixels.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(differ, 0, "frame {k}: {differ} bytes differ from its PNG");
    }
}
