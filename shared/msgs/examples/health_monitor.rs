//! A client of a running dmloc: prints each health report, one line per service.
//!
//! `cargo run --example health_monitor -- [COUNT]` (the topic prefix from
//! `DMLOC_PREFIX`, default `dmloc`). The supervisor reports once a second and on every
//! change; the topic keeps the last report for a monitor that joins late.

use dmloc_msgs::{DEFAULT_PREFIX, Stamped, Topic, Topics, create_node, open_events, open_health};
use std::time::Duration;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let count: u64 = std::env::args().nth(1).map_or(Ok(0), |a| a.parse())?;
    let topics = Topics::from_env_or(DEFAULT_PREFIX)?;
    let node = create_node(&format!("health-monitor-{}", std::process::id()))?;
    let reports = open_health(&node, &topics)?.subscriber()?;
    let wake = open_events(&node, &topics, Topic::Health)?.listener()?;
    let mut seen = 0u64;
    while count == 0 || seen < count {
        while let Some(sample) = reports.receive()? {
            let h = sample.payload();
            h.check_version()?; // a reader built for another layout must not guess
            for s in h.services() {
                let state = s
                    .state()
                    .map_or_else(|e| e.to_string(), |s| format!("{s:?}"));
                println!(
                    "report {} service {} state {state} pid {} restarts {} drops {} rejected {} last_error {:?}",
                    h.header.seq,
                    s.name(),
                    s.pid,
                    s.restarts,
                    s.drops,
                    s.rejected,
                    s.last_error()
                );
            }
            seen += 1;
            if count != 0 && seen >= count {
                return Ok(());
            }
        }
        wake.timed_wait(|_| {}, Duration::from_secs(1))?;
    }
    Ok(())
}
