//! `dmloc run`: the daemon. Starts the graph, reports ready to systemd once the pose
//! stream is live, pings the watchdog while it supervises, and stops every child on
//! SIGTERM or SIGINT.

use anyhow::{Result, bail};
use clap::Args;
use std::time::{Duration, Instant};
use tracing::{info, warn};

use crate::ConfigArg;
use crate::graph::Graph;

#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    config: ConfigArg,
    /// Exit (cleanly) once the source has finished and no pose came for a second, instead
    /// of supervising an idle graph: for recorded-data runs.
    #[arg(long)]
    exit_when_done: bool,
}

/// Tells systemd (when it started us with `Type=notify`) how we are doing.
fn notify(state: &[sd_notify::NotifyState]) {
    if let Err(e) = sd_notify::notify(false, state) {
        warn!("sd_notify: {e}");
    }
}

pub fn run(args: &RunArgs) -> Result<()> {
    let (cfg, origin) = args.config.load()?;
    info!(config = %origin, prefix = %cfg.effective_prefix(), "dmloc run starting");
    let mut graph = Graph::start(&cfg)?;
    info!("ready: the pose stream is live");
    notify(&[sd_notify::NotifyState::Ready]);
    let mut watchdog_usec = 0u64;
    let watchdog = sd_notify::watchdog_enabled(false, &mut watchdog_usec)
        .then(|| Duration::from_micros(watchdog_usec / 2));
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
            notify(&[sd_notify::NotifyState::Watchdog]);
            last_ping = Instant::now();
        }
        if graph.node().wait(Duration::from_millis(50)).is_err() {
            info!("termination requested: stopping the services");
            break Ok(());
        }
    };
    notify(&[sd_notify::NotifyState::Stopping]);
    graph.shutdown();
    match outcome {
        Ok(()) => Ok(()),
        Err(e) => bail!("{e:#}"),
    }
}
