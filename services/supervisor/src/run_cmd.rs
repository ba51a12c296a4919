//! `dmloc run`: the daemon. Starts the graph, reports ready to systemd once the pose
//! stream is live, pings the watchdog while it supervises, and stops every child on
//! SIGTERM or SIGINT.

use anyhow::{Result, bail};
use clap::Args;
use std::time::{Duration, Instant};
use tracing::{info, warn};

use crate::ConfigArg;
use crate::graph::{Graph, Interrupted};
use crate::metrics::{Endpoint, Metrics};

/// The arguments of `dmloc run`.
#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    config: ConfigArg,
    /// Exit (cleanly) once the source has finished and no pose came for a second, instead
    /// of supervising an idle graph: for recorded-data runs.
    #[arg(long)]
    exit_when_done: bool,
}

/// Tells systemd (when it started us with `Type=notify`) how we are doing: one datagram
/// to `NOTIFY_SOCKET`, sent without blocking, so a full or stuck socket can never stall
/// supervision (a failure is logged once).
fn notify(state: &str) {
    use std::os::unix::ffi::OsStrExt;
    use std::os::unix::net::UnixDatagram;
    use std::sync::atomic::{AtomicBool, Ordering};
    static WARNED: AtomicBool = AtomicBool::new(false);
    let Some(path) = std::env::var_os("NOTIFY_SOCKET") else {
        return;
    };
    let sent = UnixDatagram::unbound().and_then(|sock| {
        sock.set_nonblocking(true)?;
        let bytes = path.as_bytes();
        match bytes.strip_prefix(b"@") {
            // Linux abstract socket names start with '@' in the variable.
            Some(name) => {
                use std::os::linux::net::SocketAddrExt;
                let addr = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
                sock.send_to_addr(state.as_bytes(), &addr)
            }
            None => sock.send_to(state.as_bytes(), &path),
        }
    });
    if let Err(e) = sent
        && !WARNED.swap(true, Ordering::Relaxed)
    {
        warn!(
            "notifying systemd ({state}) through {}: {e}",
            path.to_string_lossy()
        );
    }
}

/// Half the watchdog interval systemd asked for (`WATCHDOG_USEC`; when `WATCHDOG_PID` is
/// set it must be this process, libsystemd's rule).
fn watchdog_period() -> Option<Duration> {
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    match std::env::var("WATCHDOG_PID") {
        Ok(pid) if pid.parse::<u32>().ok() != Some(std::process::id()) => None,
        _ => (usec > 0).then(|| Duration::from_micros(usec / 2)),
    }
}

/// Runs the daemon until SIGTERM or SIGINT, a service that fails for good, or (with
/// `--exit-when-done`) the end of the source; every child is stopped before it returns.
pub fn run(args: &RunArgs) -> Result<()> {
    let (cfg, origin) = args.config.load_or_rig()?;
    info!(config = %origin, prefix = %cfg.effective_prefix(), "dmloc run starting");
    let mut graph = match Graph::start(&cfg) {
        Ok(g) => g,
        Err(e) if e.is::<Interrupted>() => {
            info!("stopped while starting, as requested");
            return Ok(());
        }
        Err(e) => return Err(e),
    };
    let endpoint = match &cfg.supervisor.metrics_addr {
        Some(addr) => {
            let e = Endpoint::bind(addr)?;
            info!(addr = %e.local_addr().map_or_else(|| addr.clone(), |a| a.to_string()), "metrics on GET /metrics");
            Some(e)
        }
        None => None,
    };
    let mut metrics = Metrics::default();
    info!("ready: the pose stream is live");
    notify("READY=1");
    let watchdog = watchdog_period();
    let mut last_ping = Instant::now();
    let mut last_pose_at = Instant::now();
    let outcome = loop {
        let tick = match graph.tick() {
            Ok(t) => t,
            Err(e) => break Err(e),
        };
        if !tick.poses.is_empty() {
            last_pose_at = Instant::now();
        }
        if let Some(e) = &endpoint {
            for &l in &tick.frame_to_pose_s {
                metrics.latency.observe(l);
            }
            metrics.poses += tick.poses.len() as u64;
            if let Some(p) = tick.poses.last() {
                metrics.last_pose = Some(*p);
            }
            e.serve(|| metrics.render(&graph.health_report()));
        }
        if let Some(why) = tick.failed {
            break Err(anyhow::anyhow!(why));
        }
        if args.exit_when_done
            && graph.source_finished()
            && last_pose_at.elapsed() > Duration::from_secs(1)
        {
            info!("the source has finished: stopping");
            break Ok(());
        }
        if let Some(period) = watchdog
            && last_ping.elapsed() >= period
        {
            notify("WATCHDOG=1");
            last_ping = Instant::now();
        }
        if graph.node().wait(Duration::from_millis(50)).is_err() {
            info!("termination requested: stopping the services");
            break Ok(());
        }
    };
    notify("STOPPING=1");
    graph.shutdown();
    match outcome {
        Ok(()) => Ok(()),
        Err(e) => bail!("{e:#}"),
    }
}
