//! The metrics endpoint: `GET /metrics` in the Prometheus text format (0.0.4) on
//! `supervisor.metrics_addr`, served from the supervision loop without blocking it (a
//! non-blocking listener polled every tick; each request gets a bounded read and write).
//!
//! What it reports: per service state, restarts, drops and refused inputs (the health
//! topic's figures); the last pose's status, entropy and odometry age; and a histogram
//! of the frame → pose latency as the supervisor sees it (frame seen on `frames`, its
//! pose seen on `pose`; both polled every supervision tick, so ±50 ms).

use anyhow::{Context, Result};
use dmloc_msgs::{Health, PoseEstimate, ServiceState};
use std::fmt::Write as _;
use std::io::{Read, Write};
use std::net::TcpListener;
use std::time::Duration;

/// Upper bounds of the latency histogram's buckets, seconds.
pub const LATENCY_BUCKETS_S: [f64; 8] = [0.025, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0];

/// How long one client may take to send its request and read the answer.
pub const CLIENT_TIMEOUT: Duration = Duration::from_millis(200);

/// The cumulative counts of a Prometheus histogram.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Histogram {
    /// Observations ≤ each bound of [`LATENCY_BUCKETS_S`].
    pub le: [u64; LATENCY_BUCKETS_S.len()],
    /// Observations in all (the `+Inf` bucket).
    pub count: u64,
    /// Sum of the observations, seconds.
    pub sum: f64,
}

impl Histogram {
    /// Adds one observation, in seconds; a NaN or infinite value is ignored.
    pub fn observe(&mut self, v: f64) {
        if !v.is_finite() {
            return;
        }
        for (n, bound) in self.le.iter_mut().zip(LATENCY_BUCKETS_S) {
            if v <= bound {
                *n += 1;
            }
        }
        self.count += 1;
        self.sum += v;
    }
}

/// What the endpoint shows, updated by the supervision loop.
#[derive(Debug, Default)]
pub struct Metrics {
    /// Frame → pose latency as the supervisor sees it, seconds.
    pub latency: Histogram,
    /// The newest pose seen on the `pose` topic (none before the first).
    pub last_pose: Option<PoseEstimate>,
    /// Poses seen on the `pose` topic since the daemon started.
    pub poses: u64,
}

impl Metrics {
    /// The exposition text for `health` and what was observed.
    pub fn render(&self, health: &Health) -> String {
        let mut out = String::new();
        let mut family = |name: &str, kind: &str, help: &str| {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
            name.to_owned()
        };
        let state = family(
            "dmloc_service_state",
            "gauge",
            "1 for the service's current state (starting, running, restarting, failed, stopped).",
        );
        let mut lines = String::new();
        for s in health.services() {
            let current = s.state().unwrap_or(ServiceState::Unknown);
            for st in [
                ServiceState::Starting,
                ServiceState::Running,
                ServiceState::Restarting,
                ServiceState::Failed,
                ServiceState::Stopped,
            ] {
                let _ = writeln!(
                    lines,
                    "{state}{{service=\"{}\",state=\"{}\"}} {}",
                    s.name(),
                    format!("{st:?}").to_lowercase(),
                    u8::from(current == st)
                );
            }
        }
        out += &lines;
        for (name, help, get) in [
            (
                "dmloc_service_restarts_total",
                "Restarts of the service since the daemon started.",
                (|s: &dmloc_msgs::ServiceHealth| s.restarts as u64) as fn(&_) -> u64,
            ),
            (
                "dmloc_service_drops_total",
                "Inputs the service dropped (inference: frames skipped for newer ones; grid: inputs lost or unusable).",
                |s| s.drops,
            ),
            (
                "dmloc_service_rejected_total",
                "Inputs refused as malformed or foreign.",
                |s| s.rejected,
            ),
        ] {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} counter");
            for s in health.services() {
                let _ = writeln!(out, "{name}{{service=\"{}\"}} {}", s.name(), get(s));
            }
        }
        let _ = writeln!(
            out,
            "# HELP dmloc_poses_total Poses the grid published.\n# TYPE dmloc_poses_total counter\ndmloc_poses_total {}",
            self.poses
        );
        if let Some(p) = &self.last_pose {
            let status = p.status().map_or_else(
                |_| "invalid".to_owned(),
                |s| format!("{s:?}").to_lowercase(),
            );
            let _ = writeln!(
                out,
                "# HELP dmloc_pose_status 1 for the last pose's status.\n# TYPE dmloc_pose_status gauge"
            );
            for st in ["unknown", "ok", "ambiguous", "lost"] {
                let _ = writeln!(
                    out,
                    "dmloc_pose_status{{status=\"{st}\"}} {}",
                    u8::from(status == st)
                );
            }
            let _ = writeln!(
                out,
                "# HELP dmloc_pose_entropy_nats Entropy of the belief at the last pose.\n# TYPE dmloc_pose_entropy_nats gauge\ndmloc_pose_entropy_nats {}",
                p.entropy_nats
            );
            let _ = writeln!(
                out,
                "# HELP dmloc_odometry_age_seconds Age of the newest odometry the last pose used, at its frame.\n# TYPE dmloc_odometry_age_seconds gauge\ndmloc_odometry_age_seconds {}",
                p.odom_age_ns as f64 * 1e-9
            );
        }
        let name = "dmloc_frame_to_pose_latency_seconds";
        let _ = writeln!(
            out,
            "# HELP {name} From a camera frame on `frames` to its pose on `pose`, as the supervisor sees them.\n# TYPE {name} histogram"
        );
        for (bound, n) in LATENCY_BUCKETS_S.iter().zip(self.latency.le) {
            let _ = writeln!(out, "{name}_bucket{{le=\"{bound}\"}} {n}");
        }
        let _ = writeln!(
            out,
            "{name}_bucket{{le=\"+Inf\"}} {}\n{name}_sum {}\n{name}_count {}",
            self.latency.count, self.latency.sum, self.latency.count
        );
        out
    }
}

/// The listening socket.
pub struct Endpoint {
    listener: TcpListener,
}

impl Endpoint {
    /// Binds `addr` (checked by the config: an IP address and port).
    pub fn bind(addr: &str) -> Result<Self> {
        let listener = TcpListener::bind(addr)
            .with_context(|| format!("supervisor.metrics_addr = {addr:?}: binding"))?;
        listener
            .set_nonblocking(true)
            .context("making the metrics socket non-blocking")?;
        Ok(Self { listener })
    }

    /// Where it listens (with the port the system chose for port 0).
    pub fn local_addr(&self) -> Option<std::net::SocketAddr> {
        self.listener.local_addr().ok()
    }

    /// Answers every waiting request with `body()` (built only if someone asked): 200 for
    /// `GET /metrics`, 404 otherwise. A slow or broken client costs at most
    /// [`CLIENT_TIMEOUT`] and is dropped.
    pub fn serve(&self, body: impl Fn() -> String) {
        while let Ok((mut stream, _)) = self.listener.accept() {
            let _ = stream.set_nonblocking(false);
            let _ = stream.set_read_timeout(Some(CLIENT_TIMEOUT));
            let _ = stream.set_write_timeout(Some(CLIENT_TIMEOUT));
            let mut request = [0u8; 1024];
            let n = stream.read(&mut request).unwrap_or(0);
            let first = String::from_utf8_lossy(&request[..n]);
            let wanted = first.starts_with("GET /metrics ") || first.starts_with("GET /metrics?");
            let (status, text) = if wanted {
                ("200 OK", body())
            } else {
                ("404 Not Found", "only GET /metrics is served\n".to_owned())
            };
            let _ = write!(
                stream,
                "HTTP/1.0 {status}\r\nContent-Type: text/plain; version=0.0.4; charset=utf-8\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{text}",
                text.len()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_histogram_is_cumulative() {
        let mut h = Histogram::default();
        for v in [0.01, 0.04, 0.3, 7.0, f64::NAN] {
            h.observe(v);
        }
        assert_eq!(h.count, 4);
        assert_eq!(h.le, [1, 2, 2, 2, 3, 3, 3, 3]);
        assert!((h.sum - 7.35).abs() < 1e-12);
    }

    #[test]
    fn render_lists_every_service_and_the_histogram() {
        let mut health = Health::new(dmloc_msgs::Header::new(1, 2));
        let mut grid = dmloc_msgs::ServiceHealth::new("grid", ServiceState::Running);
        grid.restarts = 2;
        health.push(grid);
        let mut m = Metrics::default();
        m.latency.observe(0.07);
        let text = m.render(&health);
        assert!(text.contains("dmloc_service_state{service=\"grid\",state=\"running\"} 1"));
        assert!(text.contains("dmloc_service_state{service=\"grid\",state=\"failed\"} 0"));
        assert!(text.contains("dmloc_service_restarts_total{service=\"grid\"} 2"));
        assert!(text.contains("dmloc_frame_to_pose_latency_seconds_bucket{le=\"0.05\"} 0"));
        assert!(text.contains("dmloc_frame_to_pose_latency_seconds_bucket{le=\"0.1\"} 1"));
        assert!(text.contains("dmloc_frame_to_pose_latency_seconds_count 1"));
        // Every sample line belongs to a family declared before it.
        let mut declared = std::collections::HashSet::new();
        for line in text.lines() {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                declared.insert(rest.split_whitespace().next().unwrap().to_owned());
            } else if !line.starts_with('#') {
                let name = line.split(['{', ' ']).next().unwrap();
                let family = ["_bucket", "_sum", "_count"]
                    .iter()
                    .find_map(|s| name.strip_suffix(s))
                    .filter(|f| declared.contains(*f))
                    .unwrap_or(name);
                assert!(declared.contains(family), "{line}");
            }
        }
    }
}
