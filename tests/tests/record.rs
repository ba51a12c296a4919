//! `dmloc record` against the real graph: a lossless demo is recorded into MCAP; the file
//! holds every channel with as many messages as the services published less what the
//! recorder reports lost (none unless the machine is loaded), an independent
//! reader (PyPI `mcap`, `DMLOC_PYTHON` else `python3`) finds every channel, schema and
//! count; and the recording replayed through `dmloc-ingest` re-localises to the very same
//! trajectory. The Python check fails without `mcap` unless `DMLOC_SKIP_PYTHON_TESTS=1`.

// kill(2) on the recorder this test started.
#![allow(unsafe_code)]

use dmloc_tests::{bin, fixture, unique_prefix, workspace_root};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

/// The value of `key=N` in the last log line that contains `marker`.
fn logged(log: &str, marker: &str, key: &str) -> u64 {
    let line = log
        .lines()
        .rfind(|l| l.contains(marker))
        .unwrap_or_else(|| panic!("no `{marker}` in the log:\n{log}"));
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(&format!("{key}=")))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no {key}= in {line}"))
}

fn demo(cfg: &Path, out: &Path, prefix: &str) -> (String, String) {
    let (ok, stdout, stderr) = dmloc_tests::output(
        Command::new(bin("dmloc"))
            .current_dir(workspace_root())
            .args(["demo", "--rtf", "0", "--json", "--config"])
            .arg(cfg)
            .arg("--out")
            .arg(out)
            .env("DMLOC_PREFIX", prefix),
    );
    assert!(ok, "{stderr}");
    (stdout, stderr)
}

/// What PyPI's reader makes of the file: per channel its schema, encoding and count;
/// every message parsed as JSON and holding what its schema requires.
const READER: &str = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    summary = r.get_summary()
    out = {c.topic: {"schema": summary.schemas[c.schema_id].name,
                     "schema_encoding": summary.schemas[c.schema_id].encoding,
                     "encoding": c.message_encoding, "count": 0}
           for c in summary.channels.values()}
    for schema, channel, message in r.iter_messages():
        body = json.loads(message.data)
        spec = json.loads(schema.data)
        assert spec["type"] == "object" and spec["title"] == schema.name
        missing = [k for k in spec["required"] if k not in body]
        assert not missing, (channel.topic, missing)
        out[channel.topic]["count"] += 1
print(json.dumps(out))
"#;

#[test]
fn a_recorded_demo_has_every_channel_and_replays_to_the_same_trajectory() {
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mcap = d.join("run.mcap");
    let cfg = |name: &str, dataset: &Path| {
        let p = d.join(name);
        std::fs::write(
            &p,
            format!(
                "[model]\npath = {:?}\n[grid]\nbackend = \"cpu\"\n[source]\nkind = \"replay\"\n\
                 dataset = {:?}\nack_timeout_s = 120.0\n[supervisor]\nready_timeout_s = 120.0\n",
                f.model.display().to_string(),
                dataset.display().to_string()
            ),
        )
        .unwrap();
        p
    };
    let live_cfg = cfg("live.toml", &f.root.join("data/traj2"));
    let prefix = unique_prefix("record");

    let mut recorder = dmloc_tests::Reaped(
        Command::new(bin("dmloc"))
            .args(["record", "--idle-stop-s", "3", "--config"])
            .arg(&live_cfg)
            .arg("--out")
            .arg(&mcap)
            .env("DMLOC_PREFIX", &prefix)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Subscribed once it says where it records.
    // (The reader stays open until the recorder exits: it may still write there.)
    let mut stderr = BufReader::new(recorder.0.stderr.take().unwrap());
    let mut line = String::new();
    stderr.read_line(&mut line).unwrap();
    assert!(line.contains("dmloc record"), "{line}");

    let (summary, log) = demo(&live_cfg, &d.join("live"), &prefix);
    let mut stdout = recorder.0.stdout.take().unwrap();
    let status = recorder.0.wait().unwrap();
    let (mut rest, mut out) = (String::new(), String::new());
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    std::io::Read::read_to_string(&mut stdout, &mut out).unwrap();
    assert!(status.success(), "{rest}");
    let counts: serde_json::Value = serde_json::from_str(&out).unwrap();
    let summary: serde_json::Value = serde_json::from_str(&summary).unwrap();
    let poses = summary["poses"].as_u64().unwrap();
    assert_eq!(poses, 30, "{summary}");
    // As many messages as the services published, channel by channel, less what the
    // recorder says it lost (it falls behind only on a loaded machine: the graph never
    // waits for it); a pose lost is lost on its three channels.
    let lost = |topic: &str| -> u64 {
        // `dmloc record: lost=N on TOPIC (…)`
        rest.lines()
            .filter_map(|l| match l.split_whitespace().collect::<Vec<_>>()[..] {
                ["dmloc", "record:", n, "on", t, ..] if t == topic => n.strip_prefix("lost="),
                _ => None,
            })
            .filter_map(|v| v.parse::<u64>().ok())
            .sum()
    };
    for (channel, published) in [
        (
            "/camera/image",
            logged(&log, "camera-ingest done", "frames"),
        ),
        ("/odom", logged(&log, "camera-ingest done", "odometry")),
        (
            "/ground_truth",
            logged(&log, "camera-ingest done", "ground_truth"),
        ),
        (
            "/likelihood",
            logged(&log, "heatmap-inference done", "planes"),
        ),
        ("/pose", poses),
        ("/pose_estimate", poses),
        ("/tf", poses),
        ("/belief", poses),
    ] {
        let topic = match channel {
            "/pose_estimate" | "/tf" => "/pose",
            c => c,
        };
        let recorded = counts[channel].as_u64().unwrap();
        assert_eq!(
            recorded + lost(topic),
            published,
            "{channel}: {counts}\n{rest}"
        );
    }
    assert!(counts["/health"].as_u64().unwrap() > 0, "{counts}");

    if let Some(python) = dmloc_tests::python_with("mcap", "mcap==1.6.0") {
        let out = Command::new(python)
            .args(["-c", READER])
            .arg(&mcap)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let read: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        for (topic, schema) in [
            ("/camera/image", "foxglove.RawImage"),
            ("/likelihood", "foxglove.Grid"),
            ("/belief", "foxglove.Grid"),
            ("/pose", "foxglove.PoseInFrame"),
            ("/odom", "foxglove.PoseInFrame"),
            ("/ground_truth", "foxglove.PoseInFrame"),
            ("/tf", "foxglove.FrameTransform"),
            ("/pose_estimate", "dmloc.PoseEstimate"),
            ("/health", "dmloc.Health"),
        ] {
            let c = &read[topic];
            assert_eq!(c["schema"], schema, "{read}");
            assert_eq!(c["schema_encoding"], "jsonschema", "{read}");
            assert_eq!(c["encoding"], "json", "{read}");
            assert_eq!(c["count"], counts[topic], "{topic}: {read}");
        }
    }

    // The recording as the source: the same frames, odometry and start give the same
    // estimate, pose for pose. A recorder that fell behind on a loaded machine (it says
    // so, counted above) holds fewer frames or readings, and a replay of less input
    // cannot give the same trajectory: then only as many poses as frames recorded.
    let replay_cfg = cfg("replay.toml", &mcap);
    demo(&replay_cfg, &d.join("replay"), &unique_prefix("replay"));
    let live = std::fs::read_to_string(d.join("live/estimate.tum")).unwrap();
    let replay = std::fs::read_to_string(d.join("replay/estimate.tum")).unwrap();
    assert_eq!(live.lines().count(), poses as usize + 1);
    let input_lost = lost("/camera/image") + lost("/odom");
    if input_lost > 0 {
        let frames = counts["/camera/image"].as_u64().unwrap() as usize;
        assert_eq!(replay.lines().count(), frames + 1, "{rest}");
        eprintln!("the recorder lost {input_lost} input messages: poses not compared");
        return;
    }
    assert_eq!(
        live, replay,
        "the replayed recording re-localised differently; the recorder said:\n{rest}"
    );
}

/// `dmloc record --live` speaks Foxglove's WebSocket protocol to a running daemon's
/// topics: a viewer offered `foxglove.websocket.v1` gets it back, then `serverInfo` and
/// the advertisement of every channel; subscribed to `/pose` and `/camera/image`, it
/// receives their messages as binary frames under its subscription ids.
#[test]
fn a_live_viewer_gets_the_channels_and_the_messages_it_subscribes_to() {
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest;
    let prefix = unique_prefix("live");
    let daemon = dmloc_tests::Daemon::start("live", &prefix);
    let mut recorder = dmloc_tests::Reaped(
        Command::new(bin("dmloc"))
            .args(["record", "--live", "127.0.0.1:0", "--duration-s", "120"])
            .env("DMLOC_PREFIX", &prefix)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut stderr = BufReader::new(recorder.0.stderr.take().unwrap());
    let addr = loop {
        let mut line = String::new();
        assert!(
            stderr.read_line(&mut line).unwrap() > 0,
            "the recorder ended"
        );
        if let Some(a) = line.split("live at ws://").nth(1) {
            break a.trim().to_string();
        }
    };
    let mut req = format!("ws://{addr}").into_client_request().unwrap();
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.websocket.v1".parse().unwrap(),
    );
    let (mut ws, resp) = tungstenite::connect(req).unwrap();
    assert_eq!(
        resp.headers()["Sec-WebSocket-Protocol"],
        "foxglove.websocket.v1"
    );
    let text = |ws: &mut tungstenite::WebSocket<_>| -> serde_json::Value {
        match ws.read().unwrap() {
            Message::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
            other => panic!("expected text, got {other:?}"),
        }
    };
    let info = text(&mut ws);
    assert_eq!(info["op"], "serverInfo", "{info}");
    let ad = text(&mut ws);
    assert_eq!(ad["op"], "advertise", "{ad}");
    let id_of = |topic: &str| {
        ad["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic} not advertised: {ad}"))["id"]
            .as_u64()
            .unwrap()
    };
    for c in ad["channels"].as_array().unwrap() {
        let schema: serde_json::Value =
            serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
        assert_eq!(schema["title"], c["schemaName"], "{c}");
    }
    let sub = serde_json::json!({"op": "subscribe", "subscriptions": [
        {"id": 11, "channelId": id_of("/pose")},
        {"id": 12, "channelId": id_of("/camera/image")},
    ]});
    ws.send(Message::text(sub.to_string())).unwrap();
    let (mut poses, mut images) = (0, 0);
    while poses < 5 || images < 1 {
        let Message::Binary(b) = ws.read().unwrap() else {
            continue;
        };
        assert_eq!(b[0], 1, "message data opcode");
        let id = u32::from_le_bytes(b[1..5].try_into().unwrap());
        let body: serde_json::Value = serde_json::from_slice(&b[13..]).unwrap();
        match id {
            11 => {
                assert_eq!(body["frame_id"], "map", "{body}");
                assert!(body["pose"]["position"]["x"].is_f64(), "{body}");
                poses += 1;
            }
            12 => {
                assert_eq!(body["encoding"], "rgb8");
                images += 1;
            }
            other => panic!("subscription {other} was never asked for"),
        }
    }
    // SAFETY: the PID of a child this test spawned and has not reaped.
    unsafe {
        libc::kill(recorder.0.id() as libc::pid_t, libc::SIGTERM);
    }
    assert!(recorder.0.wait().unwrap().success());
    assert!(daemon.stop());
}
