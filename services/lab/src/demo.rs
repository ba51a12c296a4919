//! `dmloc demo`: the whole graph on the synthetic car park. camera-ingest renders a test
//! trajectory live, heatmap-inference and markov-grid localise, and this process watches
//! the topics like any client: live progress (frames, error against ground truth,
//! latency, drops), then the online run's row of the comparison table, the trajectory as
//! TUM and a PNG of it over the ground truth.

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use dmloc_config::{Config, SourceKind};
use dmloc_eval::plot::{PALETTE, Rgb, plot_trajectories};
use dmloc_eval::{EvalOptions, TumPose, evaluate, nearest, write_tum};
use dmloc_msgs::{
    PREFIX_ENV, Topic, Topics, create_node, open_frames, open_ground_truth, open_likelihood,
    open_odometry,
};
use dmloc_runtime::Wake;
use dmloc_world::dataset::{Dataset, DatasetSpec};
use dmloc_world::{Layout, Scene};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::evaluate_cmd::{Row, at_stamps, print_rows, row};
use dmloc_supervisor::ConfigArg;
use dmloc_supervisor::graph::Graph;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Config file (default: the paper's setting, `config/rig.toml` as embedded: the
    /// three-storey car park, the three-camera rig and its model).
    #[command(flatten)]
    config: ConfigArg,
    /// The simulated trajectory to drive (2 and 3 are the test trajectories).
    #[arg(long, default_value_t = 2)]
    trajectory: u32,
    /// Stop after this many frames (0 = the whole trajectory). Absent: the whole
    /// trajectory with --config, its first DEFAULT_RIG_FRAMES frame sets on the embedded
    /// rig (about a minute on 2 cores).
    #[arg(long, allow_hyphen_values = true,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=100_000_000))]
    frames: Option<usize>,
    /// Real-time factor: 0 = lossless, as fast as the slowest service; 1 = sensor rate.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    rtf: f64,
    /// Do not give the grid the start pose: global localisation from a uniform belief.
    #[arg(long)]
    unknown_start: bool,
    /// Where the trajectory, plot and summary go.
    #[arg(long, default_value = "results/demo")]
    out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// Frame sets the demo drives on the embedded rig unless told otherwise: the whole of
/// trajectory 2 is 4837 sets of three views, minutes on 2 cores.
const DEFAULT_RIG_FRAMES: usize = 1000;

#[derive(Serialize, Default)]
struct Latency {
    samples: usize,
    end_to_end_p50_ms: f64,
    end_to_end_p99_ms: f64,
    inference_p50_ms: f64,
    inference_p99_ms: f64,
    grid_p50_ms: f64,
    grid_p99_ms: f64,
}

#[derive(Serialize)]
struct Summary {
    trajectory: String,
    real_time_factor: f64,
    frames_seen: usize,
    poses: usize,
    frames_dropped_by_inference: u64,
    inputs_dropped_by_grid: u64,
    poses_out_of_order: usize,
    wall_s: f64,
    rows: Vec<Row>,
    latency: Latency,
    estimate_tum: String,
    plot: String,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

fn tum(stamp_ns: u64, p: &dmloc_msgs::Pose2) -> TumPose {
    TumPose::from_planar(stamp_ns, &dmloc_geometry::Pose2::from(*p))
}

/// Where the vehicle starts: what a user would give as the initial pose, and its floor
/// on a simulated car park of several storeys.
fn start_pose(cfg: &dmloc_config::Config) -> Result<([f64; 3], Option<usize>)> {
    match cfg.source.kind {
        SourceKind::Sim => {
            let mut spec = DatasetSpec::default_set()
                .into_iter()
                .find(|d| d.trajectory_id == cfg.source.trajectory)
                .ok_or_else(|| {
                    anyhow!(
                        "--trajectory {}: the car park has trajectories 1, 2 and 3",
                        cfg.source.trajectory
                    )
                })?;
            spec.world.floors = cfg.source.floors;
            let layout = Layout::generate(&spec.world);
            let scene = Scene::new(&layout, &spec.day);
            let gt = spec.ground_truth(&scene, None)?;
            let first = gt.first().context("the trajectory is empty")?;
            let floor = (layout.floors() >= 2).then(|| layout.floor_of_z(first.z_m) as usize);
            Ok(([first.x_m, first.y_m, first.yaw_rad], floor))
        }
        SourceKind::Replay => {
            let dir = cfg
                .source
                .dataset
                .as_ref()
                .context("source.dataset is required for replay")?;
            if dmloc_world::recording::is_recording(dir) {
                let g = dmloc_world::recording::start_pose(dir)?
                    .context("the recording has no ground truth")?;
                return Ok(([g.x_m, g.y_m, g.yaw_rad], None));
            }
            let ds = Dataset::open(dir).with_context(|| format!("opening {}", dir.display()))?;
            let frame = ds.frames.first().context("the dataset has no frames")?;
            let p = nearest(&ds.ground_truth, frame.stamp_ns)
                .context("the dataset has no ground truth")?;
            let floor = ds
                .spec
                .as_ref()
                .filter(|s| s.world.floors >= 2)
                .map(|s| Layout::generate(&s.world).floor_of_z(p.t[2]) as usize);
            Ok((p.to_planar().to_array(), floor))
        }
        SourceKind::Ros2 => {
            bail!("a ROS 2 source has no known start: give grid.initial_pose, or --unknown-start")
        }
    }
}

/// The config a demo runs: the file or the embedded default, with the demo's flags
/// applied (trajectory, frames, real-time factor, start pose) and its own topic prefix.
fn demo_config(args: &DemoArgs) -> Result<Config> {
    dmloc_config::check_real_time_factor("--rtf", args.rtf)?;
    let mut cfg = args.config.load_or_rig()?.0;
    if cfg.source.kind == SourceKind::Sim {
        cfg.source.trajectory = args.trajectory;
    }
    let frames = args.frames.unwrap_or(if args.config.config.is_none() {
        DEFAULT_RIG_FRAMES
    } else {
        0
    });
    if frames > 0 {
        cfg.source.max_frames = frames;
    }
    cfg.source.real_time_factor = args.rtf;
    cfg.source.wait_for_pose = args.rtf == 0.0;
    if args.unknown_start {
        cfg.grid.initial_pose = None;
    } else if cfg.grid.initial_pose.is_none() {
        let (pose, floor) = start_pose(&cfg)?;
        cfg.grid.initial_pose = Some(pose);
        if cfg.grid.initial_floor.is_none() && cfg.map.floors > 1 {
            cfg.grid.initial_floor = floor;
        }
    }
    // Its own prefix, so a demo never meets a running daemon.
    if std::env::var_os(PREFIX_ENV).is_none() {
        cfg.topics.prefix = format!("dmloc-demo-{}", std::process::id());
    }
    cfg.validate()?;
    Ok(cfg)
}

/// The source as the demo's output names it.
fn source_name(cfg: &Config) -> String {
    match cfg.source.kind {
        SourceKind::Sim => format!("sim trajectory {}", cfg.source.trajectory),
        SourceKind::Ros2 => format!("ROS 2 sensors on {}", cfg.ros2.image_topic),
        SourceKind::Replay => format!(
            "replay of {}",
            cfg.source
                .dataset
                .as_ref()
                .map_or(String::new(), |d| d.display().to_string())
        ),
    }
}

/// Frame → plane → pose latencies, matched by the source frame's seq.
#[derive(Debug, Default)]
struct Latencies {
    frame_at: HashMap<u64, Instant>,
    plane_at: HashMap<u64, Instant>,
    /// Frame published → pose published, ms.
    e2e_ms: Vec<f64>,
    /// Frame published → plane published, ms.
    inference_ms: Vec<f64>,
    /// Plane published → pose published, ms.
    grid_ms: Vec<f64>,
}

impl Latencies {
    /// How many unmatched frames are kept: older ones never gave a pose (dropped).
    const WINDOW: u64 = 256;

    fn frame(&mut self, seq: u64, at: Instant) {
        self.frame_at.insert(seq, at);
    }

    fn plane(&mut self, source_seq: u64, at: Instant) {
        self.plane_at.insert(source_seq, at);
    }

    /// A pose derived from frame `source_seq` was seen at `at`.
    fn pose(&mut self, source_seq: u64, at: Instant) {
        if self.frame_at.len() as u64 > Self::WINDOW {
            self.frame_at.retain(|&k, _| k + Self::WINDOW > source_seq);
            self.plane_at.retain(|&k, _| k + Self::WINDOW > source_seq);
        }
        if let Some(tf) = self.frame_at.remove(&source_seq) {
            self.e2e_ms.push(at.duration_since(tf).as_secs_f64() * 1e3);
            if let Some(tp) = self.plane_at.remove(&source_seq) {
                self.inference_ms
                    .push(tp.duration_since(tf).as_secs_f64() * 1e3);
                self.grid_ms.push(at.duration_since(tp).as_secs_f64() * 1e3);
            }
        }
    }
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let cfg = demo_config(args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;

    // Subscribe before anything publishes.
    let topics = Topics::new(cfg.effective_prefix())?;
    let node = create_node(&format!("dmloc-demo-{}", std::process::id()))?;
    let g = cfg.geometry();
    let frame_sub = open_frames(&node, &topics, cfg.source.frame_bytes())?.subscriber()?;
    let plane_sub = open_likelihood(&node, &topics, g.plane_len())?.subscriber()?;
    let gt_sub = open_ground_truth(&node, &topics)?.subscriber()?;
    let odom_sub = open_odometry(&node, &topics)?.subscriber()?;
    let listeners = dmloc_msgs::open_listeners(
        &node,
        &topics,
        &[
            Topic::Frames,
            Topic::Likelihood,
            Topic::Pose,
            Topic::Odometry,
        ],
    )?;
    let waitset = dmloc_runtime::waitset()?;
    let listener_refs: Vec<_> = listeners.iter().collect();
    let waker = dmloc_runtime::Waker::attach(&waitset, &listener_refs)?;

    let what = source_name(&cfg);
    eprintln!(
        "dmloc demo: {what}, real-time factor {}{}, prefix {}",
        args.rtf,
        if args.rtf == 0.0 { " (lossless)" } else { "" },
        topics.prefix()
    );
    let started = Instant::now();
    let mut graph = Graph::start(&cfg)?;

    let bar = ProgressBar::new(if cfg.source.max_frames > 0 {
        cfg.source.max_frames as u64
    } else {
        0
    });
    bar.set_style(
        ProgressStyle::with_template("{spinner} {elapsed_precise} {pos} frames {msg}")
            .map_err(|e| anyhow!("progress style: {e}"))?,
    );
    let mut lat = Latencies::default();
    let mut gt: Vec<TumPose> = Vec::new();
    let mut odom: Vec<TumPose> = Vec::new();
    let mut est: Vec<TumPose> = Vec::new();
    let (mut frames_seen, mut frames_dropped, mut grid_dropped) = (0usize, 0u64, 0u64);
    let mut last_seq: Option<u64> = None;
    let mut out_of_order = 0usize;
    let mut last_pose_at = Instant::now();
    let mut interrupted = false;
    loop {
        let now = Instant::now();
        while let Some(s) = frame_sub.receive()? {
            lat.frame(s.user_header().header.seq, now);
            frames_seen += 1;
        }
        while let Some(s) = plane_sub.receive()? {
            let h = s.user_header();
            lat.plane(h.header.source_seq, now);
            frames_dropped = h.frames_dropped;
        }
        while let Some(s) = gt_sub.receive()? {
            gt.push(tum(s.payload().header.stamp_ns, &s.payload().pose_in_map));
        }
        while let Some(s) = odom_sub.receive()? {
            odom.push(tum(s.payload().header.stamp_ns, &s.payload().pose_in_odom));
        }
        // The supervisor reads the pose stream anyway: its tick hands over the new poses.
        let tick = graph.tick()?;
        if let Some(why) = tick.failed {
            bar.abandon();
            graph.shutdown();
            bail!("{why}");
        }
        for p in tick.poses {
            last_pose_at = now;
            if last_seq.is_some_and(|q| p.header.seq <= q) {
                out_of_order += 1;
            }
            last_seq = Some(p.header.seq);
            grid_dropped = p.inputs_dropped;
            lat.pose(p.header.source_seq, now);
            let e = tum(p.header.stamp_ns, &p.pose_in_map);
            let err = nearest(&gt, p.header.stamp_ns).map(|g| {
                let q = g.to_planar();
                (q.x_m - p.pose_in_map.x_m).hypot(q.y_m - p.pose_in_map.y_m)
            });
            est.push(e);
            bar.set_position(frames_seen as u64);
            let mut sorted = lat.e2e_ms.clone();
            sorted.sort_by(f64::total_cmp);
            bar.set_message(format!(
                "| error {} | latency p50 {:.1} ms | status {} | drops {}",
                err.map_or("?".into(), |e| format!("{e:5.2} m")),
                percentile(&sorted, 0.5),
                p.status()
                    .map_or_else(|e| e.to_string(), |s| format!("{s:?}").to_lowercase()),
                frames_dropped + grid_dropped,
            ));
        }
        if graph.source_finished() && last_pose_at.elapsed() > Duration::from_millis(1500) {
            break;
        }
        if waker.wait(Duration::from_millis(50))? == Wake::Stop {
            interrupted = true;
            break;
        }
    }
    bar.finish_and_clear();
    graph.shutdown();
    let wall_s = started.elapsed().as_secs_f64();
    if est.is_empty() {
        bail!("no pose was published");
    }

    // Results.
    let opts = EvalOptions {
        max_diff_s: 0.001,
        ..EvalOptions::default()
    };
    let stamps: Vec<u64> = est.iter().map(TumPose::stamp_ns).collect();
    let odom_at = at_stamps(&odom, &stamps);
    let mut rows = Vec::new();
    for (name, series) in [
        ("Raw odometry", &odom_at),
        ("H+O online (dmloc demo)", &est),
    ] {
        rows.push(row(name, &evaluate(&gt, series, &opts)?));
    }
    let est_path = args.out.join("estimate.tum");
    write_tum(&est_path, &est)?;
    write_tum(args.out.join("groundtruth.tum"), &gt)?;
    let plot = args.out.join("trajectory.png");
    let gt_at = at_stamps(&gt, &stamps);
    plot_trajectories(
        &plot,
        &[
            ("ground truth", &gt_at, Rgb::GROUND_TRUTH),
            ("raw odometry", &odom_at, PALETTE[1]),
            ("H+O online", &est, PALETTE[0]),
        ],
        &format!("dmloc demo: {what}, online estimate over ground truth"),
    )?;
    let sorted = |v: &Vec<f64>| {
        let mut v = v.clone();
        v.sort_by(f64::total_cmp);
        v
    };
    let (se, si, sg) = (
        sorted(&lat.e2e_ms),
        sorted(&lat.inference_ms),
        sorted(&lat.grid_ms),
    );
    let summary = Summary {
        trajectory: what,
        real_time_factor: args.rtf,
        frames_seen,
        poses: est.len(),
        frames_dropped_by_inference: frames_dropped,
        inputs_dropped_by_grid: grid_dropped,
        poses_out_of_order: out_of_order,
        wall_s,
        rows,
        latency: Latency {
            samples: se.len(),
            end_to_end_p50_ms: percentile(&se, 0.5),
            end_to_end_p99_ms: percentile(&se, 0.99),
            inference_p50_ms: percentile(&si, 0.5),
            inference_p99_ms: percentile(&si, 0.99),
            grid_p50_ms: percentile(&sg, 0.5),
            grid_p99_ms: percentile(&sg, 0.99),
        },
        estimate_tum: est_path.display().to_string(),
        plot: plot.display().to_string(),
    };
    std::fs::write(
        args.out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )
    .context("writing summary.json")?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_summary(&summary);
    }
    if interrupted {
        eprintln!("(interrupted: the results cover the frames up to the stop)");
    }
    Ok(())
}

fn print_summary(s: &Summary) {
    println!(
        "\n{}: {} frames, {} poses in {:.1} s; dropped: {} frames (inference), {} inputs (grid)",
        s.trajectory,
        s.frames_seen,
        s.poses,
        s.wall_s,
        s.frames_dropped_by_inference,
        s.inputs_dropped_by_grid
    );
    println!("position error (m), per frame, not aligned");
    print_rows(&s.rows);
    let l = &s.latency;
    println!(
        "latency, frame seen → pose seen (ms): p50 {:.2}, p99 {:.2}; of it inference p50 {:.2}, grid p50 {:.2}",
        l.end_to_end_p50_ms, l.end_to_end_p99_ms, l.inference_p50_ms, l.grid_p50_ms
    );
    println!("trajectory: {}\nplot: {}", s.estimate_tum, s.plot);
}
