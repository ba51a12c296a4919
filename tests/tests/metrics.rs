//! The metrics endpoint of a running graph (`supervisor.metrics_addr`), read as Prometheus
//! would: plain HTTP, the text format, every service and the latency histogram.

use dmloc_tests::{Daemon, unique_prefix};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

fn get(addr: &str, path: &str) -> Option<String> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    Some(text)
}

/// The value of the sample line that starts with `series `.
fn value(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.strip_prefix(' '))
        .and_then(|v| v.trim().parse().ok())
}

#[test]
fn the_metrics_endpoint_reports_services_pose_and_latency() {
    // A free port, released just before the daemon binds it.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("127.0.0.1:{port}");
    let prefix = unique_prefix("metrics");
    let daemon = Daemon::start_with("metrics", &prefix, &format!("metrics_addr = {addr:?}"));
    let until = Instant::now() + Duration::from_secs(120);
    let text = loop {
        if let Some(t) = get(&addr, "/metrics")
            && value(&t, "dmloc_frame_to_pose_latency_seconds_count").is_some_and(|n| n >= 10.0)
        {
            break t;
        }
        assert!(
            Instant::now() < until,
            "no metrics with 10 latencies\n{}",
            daemon.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(text.starts_with("HTTP/1.0 200 OK\r\n"), "{text}");
    assert!(
        text.contains("Content-Type: text/plain; version=0.0.4"),
        "{text}"
    );
    for service in ["grid", "inference", "ingest"] {
        assert_eq!(
            value(
                &text,
                &format!("dmloc_service_state{{service=\"{service}\",state=\"running\"}}")
            ),
            Some(1.0),
            "{text}"
        );
        assert_eq!(
            value(
                &text,
                &format!("dmloc_service_restarts_total{{service=\"{service}\"}}")
            ),
            Some(0.0),
            "{text}"
        );
    }
    let poses = value(&text, "dmloc_poses_total").unwrap();
    assert!(poses >= 10.0, "{text}");
    let entropy = value(&text, "dmloc_pose_entropy_nats").unwrap();
    assert!(entropy.is_finite() && entropy >= 0.0, "{text}");
    // The histogram is cumulative and its +Inf bucket is the count.
    let count = value(&text, "dmloc_frame_to_pose_latency_seconds_count").unwrap();
    let buckets: Vec<f64> = ["0.025", "0.05", "0.1", "0.2", "0.5", "1", "2", "5", "+Inf"]
        .iter()
        .map(|b| {
            value(
                &text,
                &format!("dmloc_frame_to_pose_latency_seconds_bucket{{le=\"{b}\"}}"),
            )
            .unwrap()
        })
        .collect();
    assert!(buckets.windows(2).all(|w| w[0] <= w[1]), "{buckets:?}");
    assert_eq!(*buckets.last().unwrap(), count);
    let sum = value(&text, "dmloc_frame_to_pose_latency_seconds_sum").unwrap();
    assert!(
        sum > 0.0 && sum / count < 5.0,
        "mean latency {} s",
        sum / count
    );
    // Anything but GET /metrics is a 404, and the daemon goes on.
    let other = get(&addr, "/").unwrap();
    assert!(other.starts_with("HTTP/1.0 404"), "{other}");
    assert!(get(&addr, "/metrics").unwrap().starts_with("HTTP/1.0 200"));
    assert!(daemon.stop(), "dmloc run did not stop cleanly");
}
