//! The ports: iceoryx2 (pose, belief, control) on one side, DDS on the other.

use crate::convert;
use crate::dds::{self, DIAGNOSTIC_ARRAY, EMPTY, OCCUPANCY_GRID, POSE_WITH_COVARIANCE, TF_MESSAGE};
use crate::msgs::{DiagnosticArray, Empty, OccupancyGrid, PoseWithCovarianceStamped, TfMessage};
use anyhow::{Context as _, Result};
use clap::Parser;
use dmloc_config::Config;
use dmloc_msgs::iceoryx2::pending_response::PendingResponse;
use dmloc_msgs::iceoryx2::port::client::Client as ControlClient;
use dmloc_msgs::iceoryx2::prelude::ipc;
use dmloc_msgs::{
    ControlRequest, ControlResponse, Header, Stamped, Topic, open_belief, open_control,
    open_events, open_pose,
};
use dmloc_runtime::{LogLimiter, Wake, Waker, init_logging, load_config, start_node};
use ros2_client::{
    Context, Node, Publisher, RmwRequestId, Server, ServiceMapping, ServiceTypeName, Subscription,
};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tracing::{info, warn};

#[derive(Parser, Debug)]
#[command(
    name = "dmloc-ros2",
    about = "The ROS 2 bridge: pose, map → odom, belief and status out on DDS; initial pose and re-localisation in"
)]
struct Cli {
    /// Config file (default: the embedded demo configuration); `[ros2]` is read.
    #[arg(long, short)]
    config: Option<PathBuf>,
}

/// The process: parse the command line, run, and turn the outcome into an exit code.
pub fn main() -> std::process::ExitCode {
    init_logging();
    dmloc_runtime::exit_code(run(&Cli::parse()).map_err(|e| format!("{e:#}")))
}

/// How long a request to the grid may go unanswered before the bridge gives up on it.
const CONTROL_TIMEOUT: Duration = Duration::from_secs(5);

/// The DDS side: one node, its publishers, subscriptions and the service, each present
/// when its name is configured (not "").
struct Dds {
    _context: Context,
    node: Node,
    pose: Option<Publisher<PoseWithCovarianceStamped>>,
    tf: Option<Publisher<TfMessage>>,
    belief: Option<Publisher<OccupancyGrid>>,
    status: Option<Publisher<DiagnosticArray>>,
    initial_pose: Option<Subscription<PoseWithCovarianceStamped>>,
    relocalise: Option<Subscription<Empty>>,
    relocalise_service: Option<Server<Empty, Empty>>,
}

impl Dds {
    fn open(cfg: &Config) -> Result<Self> {
        let r = &cfg.ros2;
        let (context, mut node) = dds::join(r)?;
        macro_rules! publisher {
            ($key:literal, $topic:expr, $ty:expr, $qos:expr) => {
                dds::topic(&node, $key, &$topic, $ty, &$qos)?
                    .map(|t| node.create_publisher(&t, None))
                    .transpose()
                    .with_context(|| format!("{} {}", $key, $topic))?
            };
        }
        macro_rules! subscription {
            ($key:literal, $topic:expr, $ty:expr, $qos:expr) => {
                dds::topic(&node, $key, &$topic, $ty, &$qos)?
                    .map(|t| node.create_subscription(&t, None))
                    .transpose()
                    .with_context(|| format!("{} {}", $key, $topic))?
            };
        }
        let pose = publisher!(
            "ros2.pose_topic",
            r.pose_topic,
            POSE_WITH_COVARIANCE,
            r.pose_qos
        );
        let tf = publisher!("ros2.tf_topic", r.tf_topic, TF_MESSAGE, r.tf_qos);
        let belief = publisher!(
            "ros2.belief_topic",
            r.belief_topic,
            OCCUPANCY_GRID,
            r.belief_qos
        );
        let status = publisher!(
            "ros2.status_topic",
            r.status_topic,
            DIAGNOSTIC_ARRAY,
            r.status_qos
        );
        let initial_pose = subscription!(
            "ros2.initial_pose_topic",
            r.initial_pose_topic,
            POSE_WITH_COVARIANCE,
            r.input_qos
        );
        let relocalise = subscription!(
            "ros2.relocalise_topic",
            r.relocalise_topic,
            EMPTY,
            r.input_qos
        );
        let relocalise_service = if r.relocalise_service.is_empty() {
            None
        } else {
            let q = dds::qos(&r.input_qos);
            let mapping = match r.service_mapping {
                dmloc_config::ServiceMapping::Enhanced => ServiceMapping::Enhanced,
                dmloc_config::ServiceMapping::Cyclone => ServiceMapping::Cyclone,
                dmloc_config::ServiceMapping::Basic => ServiceMapping::Basic,
            };
            Some(
                node.create_server(
                    mapping,
                    &dds::name("ros2.relocalise_service", &r.relocalise_service)?,
                    &ServiceTypeName::new("std_srvs", "Empty"),
                    q.clone(),
                    q,
                )
                .with_context(|| format!("ros2.relocalise_service {}", r.relocalise_service))?,
            )
        };
        Ok(Self {
            _context: context,
            node,
            pose,
            tf,
            belief,
            status,
            initial_pose,
            relocalise,
            relocalise_service,
        })
    }
}

type Pending = PendingResponse<ipc::Service, ControlRequest, (), ControlResponse, ()>;

/// A request to the grid in flight, and the ROS 2 service calls waiting for it.
struct InFlight {
    what: &'static str,
    pending: Pending,
    sent: Instant,
    reply_to: Vec<RmwRequestId>,
}

/// Requests to the grid waiting for an answer at once: a peer flooding the inputs gets
/// the rest dropped (and its service calls answered), not an unbounded queue.
const MAX_IN_FLIGHT: usize = 16;

/// Answers the service calls `ids` (`std_srvs/Empty` carries nothing back).
fn answer(dds: &Dds, ids: &[RmwRequestId], service: &str) {
    if let Some(server) = &dds.relocalise_service {
        for &id in ids {
            if let Err(e) = server.send_response(id, Empty::default()) {
                warn!("{service}: answering the service call: {e:?}");
            }
        }
    }
}

/// Publishing failures are logged at a limited rate: DDS going away (no network) must
/// not fill the log, nor stop the bridge.
fn published<E: std::fmt::Debug>(what: &str, r: Result<(), E>, log: &mut LogLimiter) {
    if let Err(e) = r
        && let Some(more) = log.allow()
    {
        warn!("publishing {what} on DDS: {e:?} ({more} more failures since the last report)");
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn run(cli: &Cli) -> Result<()> {
    let cfg = load_config(cli.config.as_deref())?;
    let r = cfg.ros2.clone();
    let (node, topics) = start_node("dmloc-ros2", &cfg)?;
    let poses = open_pose(&node, &topics)?.subscriber()?;
    let beliefs = open_belief(&node, &topics, cfg.geometry().plane_len())?.subscriber()?;
    let control = open_control(&node, &topics)?;
    let client: ControlClient<ipc::Service, ControlRequest, (), ControlResponse, ()> =
        control.client()?;
    let wake_grid = open_events(&node, &topics, Topic::Control)?.notifier()?;
    let listeners = dmloc_msgs::open_listeners(&node, &topics, &[Topic::Pose])?;
    let refs: Vec<_> = listeners.iter().collect();
    let waitset = dmloc_runtime::waitset()?;
    let waker = Waker::attach(&waitset, &refs)?;

    let mut dds = Dds::open(&cfg)?;
    // The spinner answers ROS 2's graph queries (the node in `ros2 node list`).
    let spinner = dds.node.spinner().context("starting the ROS 2 spinner")?;
    std::thread::Builder::new()
        .name("ros2-spinner".into())
        .spawn(move || {
            if let Err(e) = futures::executor::block_on(spinner.spin()) {
                warn!("the ROS 2 spinner stopped: {e:?}");
            }
        })
        .context("starting the ROS 2 spinner thread")?;
    info!(
        domain = r.domain_id,
        node = r.node_name,
        "ros2 bridge up: {} {} {} {}",
        r.pose_topic,
        r.tf_topic,
        r.belief_topic,
        r.status_topic
    );

    let tolerance_ns = (r.transform_tolerance_s * 1e9) as u64;
    let belief_period = Duration::from_secs_f64(r.belief_period_s);
    let mut last_belief: Option<Instant> = None;
    let mut in_flight: Vec<InFlight> = Vec::new();
    let mut publish_log = LogLimiter::default();
    let mut input_log = LogLimiter::default();
    let mut request_log = LogLimiter::default();
    let mut seq = 0u64;
    loop {
        // Out: every new pose; the newest belief at most once per period.
        while let Some(sample) = poses.receive().context("reading poses")? {
            let est = *sample.payload();
            if est.check_version().is_err() || !est.pose_in_map.is_finite() {
                continue;
            }
            // Status first (it says why the rest is missing); no pose and no map → odom
            // until the filter has one (as amcl, which publishes nothing uninitialised).
            if let Some(p) = &dds.status {
                published(
                    "the status",
                    p.publish(convert::diagnostics(&est, &r.node_name)),
                    &mut publish_log,
                );
            }
            if est.status() == Ok(dmloc_msgs::PoseStatus::Unknown) {
                continue;
            }
            if let Some(p) = &dds.pose {
                published(
                    "the pose",
                    p.publish(convert::pose_message(&est, &r.map_frame)),
                    &mut publish_log,
                );
            }
            if let Some(p) = &dds.tf {
                let tf = convert::tf_message(&est, &r.map_frame, &r.odom_frame, tolerance_ns);
                published("map → odom", p.publish(tf), &mut publish_log);
            }
        }
        let mut newest = None;
        while let Some(sample) = beliefs.receive().context("reading the belief")? {
            newest = Some(sample);
        }
        if let (Some(sample), Some(p)) = (newest, &dds.belief)
            && last_belief.is_none_or(|t| t.elapsed() >= belief_period)
        {
            let h = *sample.user_header();
            let cells = sample.payload();
            if h.check_version().is_ok() && cells.len() == h.width as usize * h.height as usize {
                published(
                    "the belief",
                    p.publish(convert::belief_grid(&h, cells, &r.map_frame)),
                    &mut publish_log,
                );
                last_belief = Some(Instant::now());
            }
        }

        // In: initial poses and re-localisation requests, to the grid. Every
        // re-localisation asked for in one look (topic and service) is one request.
        let mut requests: Vec<(&'static str, ControlRequest)> = Vec::new();
        let mut relocalise_calls: Vec<RmwRequestId> = Vec::new();
        let mut relocalise = false;
        if let Some(sub) = &dds.initial_pose {
            while let Some((msg, _)) = take_logged(sub, "an initial pose", &mut input_log) {
                match convert::initial_pose(&msg, &r.map_frame) {
                    Ok((pose, cov)) => {
                        seq += 1;
                        let h = Header::new(seq, now_ns());
                        requests.push(("set pose", ControlRequest::set_pose(h, pose, cov)));
                    }
                    Err(e) => {
                        if let Some(more) = input_log.allow() {
                            warn!(
                                "{}: refused: {e} ({more} more refused since the last report)",
                                r.initial_pose_topic
                            );
                        }
                    }
                }
            }
        }
        if let Some(sub) = &dds.relocalise {
            while take_logged(sub, "a re-localisation", &mut input_log).is_some() {
                relocalise = true;
            }
        }
        if let Some(server) = &dds.relocalise_service {
            loop {
                match server.receive_request() {
                    Ok(Some((id, _))) => relocalise_calls.push(id),
                    Ok(None) => break,
                    Err(e) => {
                        if let Some(more) = input_log.allow() {
                            warn!(
                                "{}: {e:?} ({more} more since the last report)",
                                r.relocalise_service
                            );
                        }
                        break;
                    }
                }
            }
        }
        if relocalise || !relocalise_calls.is_empty() {
            seq += 1;
            requests.push((
                "re-localise",
                ControlRequest::relocalise(Header::new(seq, now_ns())),
            ));
        }
        for (what, req) in requests {
            let reply_to = if req.kind == dmloc_msgs::ControlKind::Relocalise.code() {
                std::mem::take(&mut relocalise_calls)
            } else {
                Vec::new()
            };
            if in_flight.len() >= MAX_IN_FLIGHT {
                if let Some(more) = request_log.allow() {
                    warn!(
                        "{what}: {MAX_IN_FLIGHT} requests already wait for the grid: dropped ({more} more since the last report)"
                    );
                }
                answer(&dds, &reply_to, &r.relocalise_service);
                continue;
            }
            if let Some(more) = request_log.allow() {
                info!("{what} from ROS 2 ({more} more requests since the last report)");
            }
            match client.send_copy(req) {
                Ok(pending) => {
                    let _ = wake_grid.notify();
                    in_flight.push(InFlight {
                        what,
                        pending,
                        sent: Instant::now(),
                        reply_to,
                    });
                }
                Err(e) => {
                    warn!("{what}: sending to the grid's control service: {e}");
                    answer(&dds, &reply_to, &r.relocalise_service);
                }
            }
        }
        // Answers: logged; a service call is answered once the grid has acted (or given
        // up on: a ROS 2 caller must never wait forever).
        in_flight.retain(|f| {
            let done = match f.pending.receive() {
                Ok(Some(answer)) => {
                    let a = answer.payload();
                    if a.is_ok() {
                        info!("{}: {}", f.what, a.message());
                    } else {
                        warn!("{}: the grid refused: {}", f.what, a.message());
                    }
                    true
                }
                Ok(None) if f.sent.elapsed() < CONTROL_TIMEOUT => false,
                Ok(None) => {
                    warn!(
                        "{}: no answer from the grid within {} s",
                        f.what,
                        CONTROL_TIMEOUT.as_secs()
                    );
                    true
                }
                Err(e) => {
                    warn!("{}: reading the grid's answer: {e}", f.what);
                    true
                }
            };
            if done {
                answer(&dds, &f.reply_to, &r.relocalise_service);
            }
            !done
        });
        // DDS has no iceoryx2 event to wake on: its inputs are looked at every 10 ms,
        // poses are forwarded as soon as they are published.
        if waker.wait(Duration::from_millis(10))? == Wake::Stop {
            break;
        }
    }
    info!("ros2 bridge stopping");
    Ok(())
}

/// The next message of `sub`; a malformed one is logged (rate-limited) and skipped.
fn take_logged<M: serde::de::DeserializeOwned + 'static>(
    sub: &Subscription<M>,
    what: &str,
    log: &mut LogLimiter,
) -> Option<(M, ros2_client::MessageInfo)> {
    match sub.take() {
        Ok(m) => m,
        Err(e) => {
            if let Some(more) = log.allow() {
                warn!("{what}: unreadable message: {e:?} ({more} more since the last report)");
            }
            None
        }
    }
}
