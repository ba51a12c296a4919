// `ZeroCopySend::type_name` is an unsafe fn.
#![allow(unsafe_code)]
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::thread::sleep;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use crate::*;

/// A prefix no other test (or concurrent test run) uses.
fn unique_topics(test: &str) -> Topics {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    Topics::new(format!("dmloc_test/{}/{n}/{test}", std::process::id())).unwrap()
}

/// Polls `f` until it yields a value; the bound only stops a broken test from hanging.
fn eventually<T>(mut f: impl FnMut() -> Option<T>) -> T {
    let give_up = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < give_up, "value never arrived");
        sleep(Duration::from_millis(1));
    }
}

fn sample_pose(seq: u64) -> PoseEstimate {
    let mut estimate = PoseEstimate {
        header: Header::new(seq, 1_000 * seq),
        pose_in_map: Pose2::new(1.5, -2.25, 0.75),
        covariance: [0.1, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.03],
        status: PoseStatus::Ambiguous.code(),
        entropy_nats: 3.5,
        map_to_odom: Pose2::new(0.5, 0.25, -0.1),
        odom_age_ns: 42,
        floor: 1,
        floor_count: 3,
        floor_probability: 0.75,
        ..PoseEstimate::default()
    };
    estimate.set_modes(&[
        Mode {
            x_m: 1.5,
            y_m: -2.25,
            yaw_rad: 0.75,
            mass: 0.6,
            ..Mode::default()
        },
        Mode {
            x_m: 40.0,
            y_m: 3.0,
            yaw_rad: -2.0,
            mass: 0.3,
            floor: 1,
            _pad: 0,
        },
    ]);
    estimate
}

#[test]
fn pose_round_trip_between_two_nodes() {
    let topics = unique_topics("pose_round_trip");
    let node_a = create_node("pose-pub").unwrap();
    let node_b = create_node("pose-sub").unwrap();
    let pub_side = open_pose(&node_a, &topics).unwrap();
    let sub_side = open_pose(&node_b, &topics).unwrap();
    assert_eq!(pub_side.name().as_str(), sub_side.name().as_str());

    let subscriber = sub_side.subscriber().unwrap();
    let publisher = pub_side.publisher().unwrap();
    let sent = sample_pose(7);
    publisher.send_copy(sent).unwrap();

    let sample = eventually(|| subscriber.receive().unwrap());
    let got = *sample.payload();
    got.check_version().unwrap();
    assert_eq!(got, sent);
    assert_eq!(got.status().unwrap(), PoseStatus::Ambiguous);
    assert_eq!(got.modes().len(), 2);
    assert_eq!(got.modes()[1].x_m, 40.0);
}

#[test]
fn frame_slice_is_written_in_place_and_received_with_header() {
    let topics = unique_topics("frames");
    let (width, height) = (64u32, 48u32);
    let header = FrameHeader::packed(Header::new(3, 333), width, height, PixelFormat::Rgb8, 2);
    let len = header.payload_len();
    assert_eq!(len, 64 * 48 * 3);

    let node = create_node("frames").unwrap();
    let frames = open_frames(&node, &topics, len).unwrap();
    let subscriber = frames.subscriber().unwrap();
    let publisher = frames.publisher().unwrap();

    let mut sample = publisher.loan_slice_uninit(len).unwrap();
    *sample.user_header_mut() = header;
    let sample = sample.write_from_fn(|i| (i % 251) as u8);
    sample.send().unwrap();

    let got = eventually(|| subscriber.receive().unwrap());
    assert_eq!(*got.user_header(), header);
    assert_eq!(got.user_header().header.source_seq, 3);
    assert_eq!(
        got.user_header().validate(got.payload().len()).unwrap(),
        PixelFormat::Rgb8
    );
    assert!(
        got.payload()
            .iter()
            .enumerate()
            .all(|(i, &b)| b == (i % 251) as u8)
    );
}

#[test]
fn frame_loan_above_configured_size_fails() {
    let topics = unique_topics("frames_too_big");
    let node = create_node("frames-big").unwrap();
    let frames = open_frames(&node, &topics, 1024).unwrap();
    let publisher = frames.publisher().unwrap();
    assert!(publisher.loan_slice_uninit(1024).is_ok());
    assert!(publisher.loan_slice_uninit(1025).is_err());
}

#[test]
fn likelihood_plane_round_trip() {
    let topics = unique_topics("likelihood");
    let frame = Header::new(11, 1_100);
    let header = LikelihoodHeader {
        header: Header::derived(5, 1_150, &frame),
        width: 32,
        height: 32,
        origin_x_m: -10.0,
        origin_y_m: 5.0,
        cell_m: 1.25,
        frames_dropped: 0,
        frames_rejected: 0,
        plane_count: 1,
        _pad: 0,
    };
    let cells = header.cell_count();

    let node = create_node("likelihood").unwrap();
    let planes = open_likelihood(&node, &topics, cells).unwrap();
    let subscriber = planes.subscriber().unwrap();
    let publisher = planes.publisher().unwrap();

    let mut sample = publisher.loan_slice_uninit(cells).unwrap();
    *sample.user_header_mut() = header;
    sample.write_from_fn(|i| i as f32 * 0.5).send().unwrap();

    let got = eventually(|| subscriber.receive().unwrap());
    got.user_header().validate(got.payload().len()).unwrap();
    assert_eq!(*got.user_header(), header);
    assert_eq!(got.user_header().header.source_seq, 11);
    assert_eq!(got.user_header().header.source_stamp_ns, 1_100);
    assert_eq!(got.payload()[cells - 1], (cells - 1) as f32 * 0.5);
}

#[test]
fn belief_plane_round_trip() {
    let topics = unique_topics("belief");
    let header = BeliefHeader {
        header: Header::new(1, 10),
        width: 8,
        height: 4,
        origin_x_m: 0.0,
        origin_y_m: 0.0,
        cell_m: 2.0,
    };
    let node = create_node("belief").unwrap();
    let belief = open_belief(&node, &topics, header.cell_count()).unwrap();
    let subscriber = belief.subscriber().unwrap();
    let publisher = belief.publisher().unwrap();
    let values: Vec<f32> = (0..32).map(|i| i as f32 / 32.0).collect();
    let mut sample = publisher.loan_slice_uninit(values.len()).unwrap();
    *sample.user_header_mut() = header;
    sample.write_from_slice(&values).send().unwrap();

    let got = eventually(|| subscriber.receive().unwrap());
    got.user_header().validate(got.payload().len()).unwrap();
    assert_eq!(got.payload(), values.as_slice());
}

#[test]
fn late_joining_subscriber_receives_last_pose() {
    let topics = unique_topics("late_joiner");
    let node = create_node("late-joiner").unwrap();
    let pose = open_pose(&node, &topics).unwrap();
    let publisher = pose.publisher().unwrap();
    publisher.send_copy(sample_pose(1)).unwrap();
    publisher.send_copy(sample_pose(2)).unwrap();

    let late = create_node("late-joiner-sub").unwrap();
    let subscriber = open_pose(&late, &topics).unwrap().subscriber().unwrap();
    publisher.update_connections().unwrap();

    let got = eventually(|| subscriber.receive().unwrap());
    assert_eq!(got.payload().header.seq, 2);
    assert!(subscriber.receive().unwrap().is_none());
}

#[test]
fn opening_every_topic_twice_is_compatible() {
    let topics = unique_topics("open_twice");
    let a = create_node("open-twice-a").unwrap();
    let b = create_node("open-twice-b").unwrap();
    for node in [&a, &b, &a] {
        open_frames(node, &topics, 4096).unwrap();
        open_odometry(node, &topics).unwrap();
        open_ground_truth(node, &topics).unwrap();
        open_likelihood(node, &topics, 1024).unwrap();
        open_pose(node, &topics).unwrap();
        open_belief(node, &topics, 256).unwrap();
        open_health(node, &topics).unwrap();
        open_control(node, &topics).unwrap();
        for topic in Topic::ALL {
            open_events(node, &topics, topic).unwrap();
        }
    }
}

#[test]
fn opened_services_carry_the_topic_qos() {
    let topics = unique_topics("qos");
    let node = create_node("qos").unwrap();
    let check =
        |topic: Topic, cfg: &iceoryx2::service::static_config::publish_subscribe::StaticConfig| {
            let q = topic.pubsub_qos().unwrap();
            assert_eq!(cfg.has_safe_overflow(), q.safe_overflow, "{topic}");
            assert_eq!(cfg.history_size(), q.history_size, "{topic}");
            assert_eq!(
                cfg.subscriber_max_buffer_size(),
                q.subscriber_max_buffer_size,
                "{topic}"
            );
            assert_eq!(cfg.max_subscribers(), q.max_subscribers, "{topic}");
            assert_eq!(cfg.max_publishers(), q.max_publishers, "{topic}");
            assert_eq!(cfg.max_nodes(), q.max_nodes, "{topic}");
        };
    check(
        Topic::Frames,
        open_frames(&node, &topics, 16)
            .unwrap()
            .service()
            .static_config(),
    );
    check(
        Topic::Odometry,
        open_odometry(&node, &topics)
            .unwrap()
            .service()
            .static_config(),
    );
    check(
        Topic::Pose,
        open_pose(&node, &topics).unwrap().service().static_config(),
    );
    check(
        Topic::Belief,
        open_belief(&node, &topics, 16)
            .unwrap()
            .service()
            .static_config(),
    );
    assert!(Topic::Control.pubsub_qos().is_none());
}

#[test]
fn incompatible_existing_service_is_an_error_naming_the_service() {
    let topics = unique_topics("incompatible");
    let node = create_node("incompatible").unwrap();
    let name = topics.service_name(Topic::Pose);
    let _foreign = node
        .service_builder(&name)
        .publish_subscribe::<PoseEstimate>()
        .enable_safe_overflow(false)
        .history_size(POSE_QOS.history_size)
        .subscriber_max_buffer_size(POSE_QOS.subscriber_max_buffer_size)
        .subscriber_max_borrowed_samples(POSE_QOS.subscriber_max_borrowed_samples)
        .max_publishers(POSE_QOS.max_publishers)
        .max_subscribers(POSE_QOS.max_subscribers)
        .max_nodes(POSE_QOS.max_nodes)
        .create()
        .unwrap();

    let err = open_pose(&node, &topics).unwrap_err();
    assert!(matches!(err, MsgError::Open { .. }), "{err:?}");
    let text = err.to_string();
    assert!(text.contains(name.as_str()), "{text}");
    // iceoryx2's reason is kept as the source, so `{:#}` chains print it once.
    let cause = std::error::Error::source(&err).map(|c| c.to_string());
    assert!(
        cause
            .as_deref()
            .is_some_and(|c| c.contains("IncompatibleOverflowBehavior")),
        "{cause:?}"
    );
}

#[test]
fn topics_validation() {
    let reject = |p: &str| match Topics::new(p) {
        Err(MsgError::InvalidPrefix { prefix, reason }) => {
            assert_eq!(prefix, p);
            reason
        }
        other => panic!("{p:?} accepted: {other:?}"),
    };
    assert!(reject("").contains("empty"));
    assert!(reject("dmlöc").contains("ASCII"));
    assert!(reject("dm loc").contains("ASCII"));
    reject("/dmloc");
    reject("dmloc/");
    reject("dm//loc");
    reject("iox2://x");
    let max = Topics::max_prefix_len();
    assert_eq!(max, 255 - 1 - "ground_truth".len());
    assert!(reject(&"a".repeat(max + 1)).contains("at most"));

    let longest = Topics::new("a".repeat(max)).unwrap();
    assert_eq!(longest.service_name(Topic::GroundTruth).len(), 255);

    let topics = Topics::new("dmloc/car_1").unwrap();
    assert_eq!(topics.prefix(), "dmloc/car_1");
    assert_eq!(
        topics.service_name(Topic::Pose).as_str(),
        "dmloc/car_1/pose"
    );
    assert_eq!(
        topics.service_name(Topic::GroundTruth).as_str(),
        "dmloc/car_1/ground_truth"
    );
    let names: std::collections::HashSet<_> = Topic::ALL.iter().map(|t| t.as_str()).collect();
    assert_eq!(names.len(), Topic::ALL.len());
}

#[test]
fn prefix_override_resolution() {
    let pick = |v: Option<&str>| {
        Topics::resolve(v.map(str::to_owned), DEFAULT_PREFIX).map(|t| t.prefix().to_owned())
    };
    assert_eq!(pick(None).unwrap(), "dmloc");
    assert_eq!(pick(Some("")).unwrap(), "dmloc");
    assert_eq!(pick(Some("other/run_7")).unwrap(), "other/run_7");
    assert!(matches!(
        pick(Some("bad prefix")),
        Err(MsgError::InvalidPrefix { .. })
    ));
    assert!(Topics::resolve(None, "").is_err());
    assert_eq!(PREFIX_ENV, "DMLOC_PREFIX");
    // Reads the real environment without changing it.
    let expected = std::env::var(PREFIX_ENV).ok();
    assert_eq!(
        Topics::from_env_or(DEFAULT_PREFIX).map(|t| t.prefix().to_owned()),
        Topics::resolve(expected, DEFAULT_PREFIX).map(|t| t.prefix().to_owned())
    );
}

#[test]
fn layout_version_mismatch_names_the_topic() {
    let mut pose = sample_pose(1);
    pose.check_version().unwrap();
    pose.header.layout_version = LAYOUT_VERSION + 1;
    let err = pose.check_version().unwrap_err();
    assert!(
        matches!(
            err,
            MsgError::LayoutVersion {
                topic: Topic::Pose,
                found,
                expected: LAYOUT_VERSION,
            } if found == LAYOUT_VERSION + 1
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("'pose'"), "{err}");

    let mut frame = FrameHeader::packed(Header::new(1, 1), 2, 2, PixelFormat::Gray8, 0);
    frame.header.layout_version = 0;
    assert!(matches!(
        frame.validate(4),
        Err(MsgError::LayoutVersion {
            topic: Topic::Frames,
            ..
        })
    ));
    let mut health = Health::new(Header::default());
    health.header.layout_version = 9;
    assert!(
        health
            .check_version()
            .unwrap_err()
            .to_string()
            .contains("'health'")
    );
}

#[test]
fn header_provenance() {
    let frame = Header::new(100, 5_000);
    assert_eq!((frame.source_seq, frame.source_stamp_ns), (100, 5_000));
    let plane = Header::derived(7, 5_100, &frame);
    let pose = Header::derived(3, 5_200, &plane);
    assert_eq!((pose.seq, pose.stamp_ns), (3, 5_200));
    assert_eq!((pose.source_seq, pose.source_stamp_ns), (100, 5_000));
    assert_eq!(Header::default().layout_version, LAYOUT_VERSION);
}

#[test]
fn malformed_values_are_rejected() {
    let frame = FrameHeader::packed(Header::new(1, 1), 4, 3, PixelFormat::Rgb8, 0);
    assert!(frame.validate(36).is_ok());
    let err = frame.validate(35).unwrap_err();
    assert!(
        matches!(
            err,
            MsgError::Malformed {
                topic: Topic::Frames,
                ..
            }
        ),
        "{err:?}"
    );
    let mut narrow = frame;
    narrow.stride_bytes = 11;
    assert!(narrow.validate(33).is_err());
    let mut unknown = frame;
    unknown.pixel_format = 99;
    assert!(unknown.validate(36).unwrap_err().to_string().contains("99"));

    let plane = LikelihoodHeader {
        header: Header::default(),
        width: 4,
        height: 4,
        origin_x_m: 0.0,
        origin_y_m: 0.0,
        cell_m: 0.0,
        frames_dropped: 0,
        frames_rejected: 0,
        plane_count: 1,
        _pad: 0,
    };
    assert!(plane.validate(16).is_err());

    let odom = Odometry::new(Header::new(1, 1), Pose2::new(f64::NAN, 0.0, 0.0));
    assert!(odom.validate().is_err());
    let odom = Odometry::new(Header::new(1, 1), Pose2::default())
        .with_velocities(Some(f64::INFINITY), None);
    assert!(odom.validate().is_err());
    // An unflagged velocity is not data: it is ignored.
    let mut odom = Odometry::new(Header::new(1, 1), Pose2::default());
    odom.angular_velocity_radps = f64::NAN;
    assert!(odom.validate().is_ok());
}

#[test]
fn odometry_optional_velocities() {
    let odom = Odometry::new(Header::new(1, 1), Pose2::new(1.0, 2.0, 3.0))
        .with_velocities(Some(1.5), None);
    assert_eq!(odom.linear_velocity_mps(), Some(1.5));
    assert_eq!(odom.angular_velocity_radps(), None);
    assert!(!odom.is_reset());
    let mut odom = odom.with_velocities(None, Some(-0.5));
    assert_eq!(odom.linear_velocity_mps(), None);
    assert_eq!(odom.angular_velocity_radps(), Some(-0.5));
    odom.set_flag(odometry_flags::RESET, true);
    assert!(odom.is_reset());
}

#[test]
fn code_enums_convert_both_ways() {
    assert_eq!(PixelFormat::try_from(1).unwrap(), PixelFormat::Rgb8);
    assert_eq!(PixelFormat::try_from(2).unwrap(), PixelFormat::Gray8);
    assert_eq!(u32::from(PixelFormat::Gray8), 2);
    assert!(matches!(
        PixelFormat::try_from(0).unwrap_err(),
        MsgError::UnknownCode {
            kind: "pixel format",
            value: 0
        }
    ));
    for (code, status) in [
        (0, PoseStatus::Unknown),
        (1, PoseStatus::Ok),
        (2, PoseStatus::Ambiguous),
        (3, PoseStatus::Lost),
    ] {
        assert_eq!(PoseStatus::try_from(code).unwrap(), status);
        assert_eq!(status.code(), code);
    }
    assert!(PoseStatus::try_from(4).is_err());
    assert_eq!(ControlKind::try_from(1).unwrap(), ControlKind::SetPose);
    assert_eq!(ControlKind::try_from(2).unwrap(), ControlKind::Relocalise);
    assert_eq!(ControlKind::try_from(3).unwrap(), ControlKind::Status);
    assert!(ControlKind::try_from(0).is_err());
    assert_eq!(ServiceState::try_from(3).unwrap(), ServiceState::Restarting);
    assert!(ServiceState::try_from(6).is_err());
}

#[test]
fn fixed_strings_truncate_on_char_boundaries() {
    let mut buf = [0xffu8; 8];
    assert!(write_fixed_str(&mut buf, "abc"));
    assert_eq!(buf, *b"abc\0\0\0\0\0");
    assert_eq!(read_fixed_str(&buf), "abc");

    // 7 usable bytes: "ab" + "é" (2) + "é" (2) = 6, the next "é" would end at byte 8.
    assert!(!write_fixed_str(&mut buf, "abééé"));
    assert_eq!(read_fixed_str(&buf), "abéé");
    assert_eq!(buf[6..], [0, 0]);

    // A 4-byte character that does not fit is dropped whole.
    assert!(!write_fixed_str(&mut buf, "abcdef😀"));
    assert_eq!(read_fixed_str(&buf), "abcdef");

    let mut tiny = [1u8; 1];
    assert!(!write_fixed_str(&mut tiny, "x"));
    assert_eq!(tiny, [0]);
    assert!(write_fixed_str(&mut [], ""));

    // Foreign bytes: stop at the last valid character; no terminator at all is fine.
    assert_eq!(read_fixed_str(&[b'o', b'k', 0xc3, 0x28, 0]), "ok");
    assert_eq!(read_fixed_str(b"full"), "full");

    let mut entry = ServiceHealth::new("markov-grid", ServiceState::Running);
    assert_eq!(entry.name(), "markov-grid");
    assert_eq!(entry.state().unwrap(), ServiceState::Running);
    let long = "ü".repeat(100);
    assert!(!entry.set_last_error(&long));
    assert_eq!(entry.last_error(), "ü".repeat(63));
    assert!(!entry.set_name(&"n".repeat(40)));
    assert_eq!(entry.name().len(), SERVICE_NAME_BYTES - 1);

    let mut health = Health::new(Header::new(1, 1));
    for i in 0..MAX_SERVICES {
        assert!(health.push(ServiceHealth::new(&format!("s{i}"), ServiceState::Starting)));
    }
    assert!(!health.push(ServiceHealth::default()));
    assert_eq!(health.services().len(), MAX_SERVICES);
    assert_eq!(health.services()[7].name(), "s7");
}

#[test]
fn health_round_trip() {
    let topics = unique_topics("health");
    let node = create_node("health").unwrap();
    let health = open_health(&node, &topics).unwrap();
    let publisher = health.publisher().unwrap();
    let mut report = Health::new(Header::new(4, 40));
    let mut grid = ServiceHealth::new("markov-grid", ServiceState::Restarting);
    grid.restarts = 2;
    grid.drops = 17;
    grid.pid = 1234;
    grid.set_last_error("killed by signal 9");
    report.push(grid);
    publisher.send_copy(report).unwrap();

    // History 1: a monitor joining after the report still sees it.
    let subscriber = health.subscriber().unwrap();
    publisher.update_connections().unwrap();
    let got = eventually(|| subscriber.receive().unwrap());
    got.check_version().unwrap();
    assert_eq!(got.services().len(), 1);
    assert_eq!(got.services()[0].last_error(), "killed by signal 9");
    assert_eq!(got.services()[0].restarts, 2);
}

#[test]
fn events_wake_a_listener() {
    let topics = unique_topics("events");
    let node = create_node("events").unwrap();
    let events = open_events(&node, &topics, Topic::Likelihood).unwrap();
    assert_eq!(events.topic(), Topic::Likelihood);
    assert_eq!(
        events.name().as_str(),
        topics.service_name(Topic::Likelihood).as_str()
    );
    // The pub-sub service of the same name coexists with the event service.
    open_likelihood(&node, &topics, 16).unwrap();

    let listener = events.listener().unwrap();
    let notifier = events.notifier().unwrap();
    notifier.notify().unwrap();
    let mut woken = 0;
    listener
        .timed_wait(|_| woken += 1, Duration::from_secs(10))
        .unwrap();
    assert!(woken >= 1);
    // Drained: nothing left.
    let mut again = 0;
    listener.try_wait(|_| again += 1).unwrap();
    assert_eq!(again, 0);
}

#[test]
fn control_request_response_round_trip() {
    let topics = unique_topics("control");
    let grid_node = create_node("control-server").unwrap();
    let client_node = create_node("control-client").unwrap();
    let server = open_control(&grid_node, &topics).unwrap().server().unwrap();
    let client = open_control(&client_node, &topics)
        .unwrap()
        .client()
        .unwrap();

    let covariance = [0.25, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.01];
    let request =
        ControlRequest::set_pose(Header::new(1, 10), Pose2::new(3.0, 4.0, 1.0), covariance);
    let pending = client.send_copy(request).unwrap();

    let active = eventually(|| server.receive().unwrap());
    let got = *active.payload();
    got.check_version().unwrap();
    assert_eq!(got.kind().unwrap(), ControlKind::SetPose);
    assert_eq!(got.pose_in_map, Pose2::new(3.0, 4.0, 1.0));
    assert_eq!(got.covariance, covariance);

    let estimate = PoseEstimate {
        pose_in_map: got.pose_in_map,
        covariance: got.covariance,
        status: PoseStatus::Ok.code(),
        ..PoseEstimate::default()
    };
    let response = ControlResponse::new(
        Header::derived(1, 20, &got.header),
        true,
        &estimate,
        "pose set",
    );
    active.send_copy(response).unwrap();

    let answer = eventually(|| pending.receive().unwrap());
    answer.check_version().unwrap();
    assert!(answer.is_ok());
    assert_eq!(answer.status().unwrap(), PoseStatus::Ok);
    assert_eq!(answer.message(), "pose set");
    assert_eq!(answer.pose_in_map, Pose2::new(3.0, 4.0, 1.0));
    assert_eq!(answer.header.source_seq, 1);

    assert_eq!(
        ControlRequest::relocalise(Header::default())
            .kind()
            .unwrap(),
        ControlKind::Relocalise
    );
    assert_eq!(
        ControlRequest::status(Header::default()).kind().unwrap(),
        ControlKind::Status
    );
}

#[test]
fn stable_type_names() {
    fn name<T: ZeroCopySend>() -> &'static str {
        // SAFETY: `type_name` only returns the derive's string constant.
        unsafe { <T as ZeroCopySend>::type_name() }
    }
    assert_eq!(name::<Header>(), "DmlocHeader");
    assert_eq!(name::<Pose2>(), "DmlocPose2");
    assert_eq!(name::<Mode>(), "DmlocMode");
    assert_eq!(name::<FrameHeader>(), "DmlocFrameHeader");
    assert_eq!(name::<Odometry>(), "DmlocOdometry");
    assert_eq!(name::<GroundTruth>(), "DmlocGroundTruth");
    assert_eq!(name::<LikelihoodHeader>(), "DmlocLikelihoodHeader");
    assert_eq!(name::<PoseEstimate>(), "DmlocPoseEstimate");
    assert_eq!(name::<BeliefHeader>(), "DmlocBeliefHeader");
    assert_eq!(name::<ServiceHealth>(), "DmlocServiceHealth");
    assert_eq!(name::<Health>(), "DmlocHealth");
    assert_eq!(name::<ControlRequest>(), "DmlocControlRequest");
    assert_eq!(name::<ControlResponse>(), "DmlocControlResponse");
}

#[test]
fn node_name_is_validated() {
    let err = create_node(&"n".repeat(1000)).unwrap_err();
    assert!(matches!(err, MsgError::InvalidNodeName { .. }), "{err:?}");
}

/// Env var telling a re-run of this test binary to act as the process that dies; its
/// value is the topic prefix to use.
const CHILD_ENV: &str = "DMLOC_MSGS_TEST_DEAD_CHILD";

/// A configuration whose files are apart from every other test's, so that no other
/// test's node creation cleans the dead node first. The name is fixed (iceoryx2 keeps
/// one small file per namespace), so a concurrent run of this test may share it: the
/// checks below look at this run's child only.
fn isolated_config() -> Config {
    let mut config = default_config();
    config.global.prefix = FileName::new(b"dmloc_msgs_test_").unwrap();
    config
}

/// Not a test on its own: when run as a child by `dead_nodes_are_cleaned`, it opens a
/// topic, reports readiness and waits to be killed. Ignored in normal runs, so it never
/// counts as a passing test.
#[test]
#[ignore = "child process of dead_nodes_are_cleaned"]
fn dead_node_child() {
    let Ok(prefix) = std::env::var(CHILD_ENV) else {
        return;
    };
    let node = create_node_with_config("doomed", &isolated_config()).unwrap();
    let pose = open_pose(&node, &Topics::new(prefix).unwrap()).unwrap();
    let _publisher = pose.publisher().unwrap();
    println!("child-ready");
    loop {
        sleep(Duration::from_millis(50));
    }
}

/// Kills and reaps the child on every path out of the test.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[derive(Debug, PartialEq)]
enum Seen {
    Alive,
    Dead,
    Absent,
}

/// State of the node owned by process `pid` under `config`.
fn node_of(config: &Config, pid: u32) -> Seen {
    let mut seen = Seen::Absent;
    Node::<ipc::Service>::list(config, |state| {
        let (details, state_seen) = match &state {
            NodeState::Alive(v) => (v.details(), Seen::Alive),
            NodeState::Dead(v) => (v.details(), Seen::Dead),
            _ => return CallbackProgression::Continue,
        };
        if details
            .as_ref()
            .is_some_and(|d| d.process_id().value() as u32 == pid)
        {
            seen = state_seen;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    })
    .unwrap();
    seen
}

#[test]
fn dead_nodes_are_cleaned() {
    let config = isolated_config();
    let topics = unique_topics("dead_nodes");
    let mut child = KillOnDrop(
        Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "--ignored",
                "tests::dead_node_child",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD_ENV, topics.prefix())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let pid = child.0.id();
    let stdout = child.0.stdout.take().unwrap();
    let ready = BufReader::new(stdout)
        .lines()
        .map_while(Result::ok)
        .any(|line| line.contains("child-ready"));
    assert!(ready, "child exited before opening its topic");
    assert_eq!(node_of(&config, pid), Seen::Alive);

    child.0.kill().unwrap();
    child.0.wait().unwrap();
    assert_eq!(node_of(&config, pid), Seen::Dead);

    let report = cleanup_dead_nodes(&config).unwrap();
    assert!(report.cleaned >= 1, "{report:?}");
    assert_eq!(report.failed, 0, "{report:?}");
    assert_eq!(node_of(&config, pid), Seen::Absent);
    assert_eq!(cleanup_dead_nodes(&config).unwrap().failed, 0);

    // The dead publisher's service is usable again from a fresh node.
    let node = create_node_with_config("survivor", &config).unwrap();
    let pose = open_pose(&node, &topics).unwrap();
    let publisher = pose.publisher().unwrap();
    let subscriber = pose.subscriber().unwrap();
    publisher.send_copy(sample_pose(9)).unwrap();
    assert_eq!(
        eventually(|| subscriber.receive().unwrap())
            .payload()
            .header
            .seq,
        9
    );
}

#[test]
fn hostile_planes_and_odometry_are_refused_by_their_checks() {
    let good = LikelihoodHeader {
        header: Header::new(1, 2),
        width: 4,
        height: 4,
        origin_x_m: 0.0,
        origin_y_m: 0.0,
        cell_m: 0.5,
        frames_dropped: 0,
        frames_rejected: 0,
        plane_count: 1,
        _pad: 0,
    };
    assert!(good.validate(16).is_ok());
    for bad in [
        LikelihoodHeader {
            cell_m: 1e-300,
            ..good
        },
        LikelihoodHeader {
            cell_m: 1e300,
            ..good
        },
        LikelihoodHeader {
            origin_x_m: 1.7e308,
            ..good
        },
        LikelihoodHeader {
            width: 100_000,
            height: 1,
            ..good
        },
    ] {
        let cells = bad.cell_count();
        assert!(
            matches!(bad.validate(cells), Err(MsgError::Malformed { .. })),
            "{bad:?}"
        );
    }
    assert!(check_likelihoods(&[0.0, 1.0, MAX_LIKELIHOOD]).is_ok());
    for v in [f32::NAN, f32::INFINITY, -0.5, 3e38] {
        let e = check_likelihoods(&[0.5, v]).unwrap_err().to_string();
        assert!(e.contains("cell 1"), "{v}: {e}");
    }
    let ok = Odometry::new(Header::new(1, 2), Pose2::new(10.0, -3.0, 0.2));
    assert!(ok.validate().is_ok());
    for p in [
        Pose2::new(1.7e308, 0.0, 0.0),
        Pose2::new(0.0, -1.7e308, 0.0),
        Pose2::new(0.0, 0.0, 1e300),
        Pose2::new(f64::NAN, 0.0, 0.0),
    ] {
        let o = Odometry::new(Header::new(1, 2), p);
        assert!(o.validate().is_err(), "{p:?}");
    }
}

/// A sample of one plane per floor reads as their sum; one plane reads as itself.
#[test]
fn a_likelihood_samples_planes_sum_to_the_plane_of_any_floor() {
    let mut h = LikelihoodHeader {
        width: 2,
        height: 1,
        cell_m: 1.0,
        plane_count: 3,
        ..Default::default()
    };
    let payload = [1.0f32, 2.0, 10.0, 20.0, 100.0, 200.0];
    h.validate(payload.len()).unwrap();
    assert_eq!(&*h.summed_plane(&payload), &[111.0, 222.0]);
    h.plane_count = 1;
    assert!(h.validate(payload.len()).is_err());
    assert_eq!(&*h.summed_plane(&payload[..2]), &[1.0, 2.0]);
    h.plane_count = 0;
    assert!(h.validate(0).is_err());
}
