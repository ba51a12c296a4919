//! `dmloc evaluate`: the paper's comparison offline — raw odometry, PoseNet, heatmap only
//! (H) and heatmap + odometry (H+O, the Markov filter) on the test trajectories, with
//! plots. Deterministic: no processes, the CPU backend.

use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use clap::Args;
use dmloc_config::Config;
use dmloc_eval::plot::{PALETTE, Rgb, plot_status_errors, plot_trajectories};
use dmloc_eval::{EvalOptions, Evaluation, TumPose, evaluate, nearest, write_tum};
use dmloc_grid::{
    CpuBackend, ExtractParams, Localiser, MarkovFilter, Mode, PlaneView, Pose2, PoseStatus,
    VolumeBackend,
};
use dmloc_heatmap::data::Frames;
use dmloc_heatmap::target::gaussian_target;
use dmloc_heatmap::{MapFrame, PoseRegressor, SensorModel};
use dmloc_supervisor::ConfigArg;
use dmloc_world::dataset::Dataset;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct EvaluateArgs {
    /// The dataset root written by `dmloc simulate` (holds traj1, traj2, …).
    #[arg(long, default_value = "data")]
    data: PathBuf,
    /// Trajectories to evaluate, comma separated: numbers are `trajN`, other names are
    /// directories under --data (e.g. `val`, the held-out drive for tuning).
    #[arg(long, default_value = "2,3", value_delimiter = ',')]
    traj: Vec<String>,
    /// The one-camera heatmap model (on a rig's sets: the one-camera rows, on its forward
    /// camera). Default: a one-camera `--config`'s `[model] path`, else
    /// `models/heatmap.safetensors`.
    #[arg(long)]
    heatmap: Option<PathBuf>,
    /// The rig's heatmap model, for sets of several cameras. Default: the rig config's
    /// `[model] path` (a `--config` of several cameras, or the embedded `config/rig.toml`:
    /// `models/heatmap_rig.safetensors`), else `models/heatmap_rig.safetensors`.
    #[arg(long)]
    rig_heatmap: Option<PathBuf>,
    #[arg(long, default_value = "models/posenet.safetensors")]
    posenet: PathBuf,
    #[command(flatten)]
    config: ConfigArg,
    /// Where the plots go.
    #[arg(long, default_value = "results")]
    out: PathBuf,
    /// Evaluate only the first N frames of each trajectory (0 = all).
    #[arg(long, default_value_t = 0)]
    frames: usize,
    #[arg(long)]
    json: bool,
    /// Kidnapping trials per trajectory: teleports spliced from it, odometry continuous.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(0..=1000))]
    kidnap: u64,
    /// Seed of the kidnapping trials.
    #[arg(long, default_value_t = 1)]
    kidnap_seed: u64,
    /// Keep the heatmaps of each trajectory here and reuse them while the model's weights
    /// and card are unchanged (for tuning the filter: the network is the slow part).
    #[arg(long)]
    plane_cache: Option<PathBuf>,
    /// On a rig's sets, leave out the one-camera rows (the forward camera's network and
    /// filter runs): for tuning the rig's filter.
    #[arg(long)]
    rig_only: bool,
}

/// What identifies a model's planes on a set: weights and card sizes and times, frames.
fn cache_key(heatmap: &Path, frames: usize) -> String {
    let stamp = |p: &Path| {
        std::fs::metadata(p).ok().map_or((0, 0), |m| {
            let t = m
                .modified()
                .ok()
                .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                .map_or(0, |d| d.as_nanos());
            (m.len(), t)
        })
    };
    format!(
        "{:?} {:?} {frames}",
        stamp(heatmap),
        stamp(&dmloc_heatmap::card_path(heatmap))
    )
}

/// `n` cached rows of `row_len` values each, if the file holds them under `key`.
fn load_cached(path: &Path, key: &str, n: usize, row_len: usize) -> Option<Vec<Vec<f32>>> {
    let bytes = std::fs::read(path).ok()?;
    let (head, rest) = bytes.split_at(bytes.iter().position(|&b| b == b'\n')? + 1);
    if std::str::from_utf8(head).ok()?.trim_end() != key || rest.len() != n * row_len * 4 {
        return None;
    }
    let v: Vec<f32> = rest
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Some(v.chunks(row_len).map(<[f32]>::to_vec).collect())
}

fn store_cached(path: &Path, key: &str, planes: &[Vec<f32>]) -> Result<()> {
    let mut out =
        Vec::with_capacity(key.len() + 1 + planes.len() * planes.first().map_or(0, Vec::len) * 4);
    out.extend_from_slice(key.as_bytes());
    out.push(b'\n');
    for p in planes {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, out).with_context(|| format!("writing {}", path.display()))
}

/// One method's row of the comparison table (also `dmloc demo`'s).
#[derive(Serialize, Clone)]
pub(crate) struct Row {
    pub method: String,
    pub rmse_m: f64,
    pub mean_m: f64,
    pub median_m: f64,
    pub std_m: f64,
    pub max_m: f64,
    /// Share of frames with a position error below 1, 3 and 5 m.
    pub recall_1m: f64,
    pub recall_3m: f64,
    pub recall_5m: f64,
    pub frames: usize,
}

/// The table as the paper prints it, with recall: one line per method.
pub(crate) fn print_rows(rows: &[Row]) {
    println!(
        "{:<28} {:>8} {:>8} {:>8} {:>8} {:>8} {:>6} {:>6} {:>6}",
        "method", "RMSE", "mean", "median", "std", "max", "<1m", "<3m", "<5m"
    );
    for r in rows {
        println!(
            "{:<28} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>5.1}% {:>5.1}% {:>5.1}%",
            r.method,
            r.rmse_m,
            r.mean_m,
            r.median_m,
            r.std_m,
            r.max_m,
            100.0 * r.recall_1m,
            100.0 * r.recall_3m,
            100.0 * r.recall_5m
        );
    }
}

fn share(errors: &[f64], below_m: f64) -> f64 {
    if errors.is_empty() {
        return f64::NAN;
    }
    errors.iter().filter(|&&e| e < below_m).count() as f64 / errors.len() as f64
}

pub(crate) fn row(name: &str, e: &Evaluation) -> Row {
    let s = &e.ape;
    let errors: Vec<f64> = e.per_pose.iter().map(|p| p.translation_m).collect();
    Row {
        method: name.into(),
        rmse_m: s.rmse,
        mean_m: s.mean,
        median_m: s.median,
        std_m: s.std,
        max_m: s.max,
        recall_1m: share(&errors, 1.0),
        recall_3m: share(&errors, 3.0),
        recall_5m: share(&errors, 5.0),
        frames: s.count,
    }
}

/// The pose list nearest each stamp (both sorted), re-stamped; empty if `poses` is.
pub(crate) fn at_stamps(poses: &[TumPose], stamps: &[u64]) -> Vec<TumPose> {
    stamps
        .iter()
        .filter_map(|&s| nearest(poses, s).map(|p| TumPose::from_planar(s, &p.to_planar())))
        .collect()
}

/// Frame sets in batches through a network, so inference is not one image at a time.
fn batches(frames: &Frames, size: usize) -> impl Iterator<Item = Result<Tensor>> + '_ {
    let [w, h] = frames.input;
    let per = frames.cameras * 3 * w * h;
    (0..frames.len()).step_by(size).map(move |start| {
        let end = (start + size).min(frames.len());
        let data = frames.pixels[start * per..end * per].to_vec();
        Ok(Tensor::from_vec(
            data,
            ((end - start) * frames.cameras, 3, h, w),
            &Device::Cpu,
        )?)
    })
}

/// What the sensor model said about every frame set of a drive.
struct Sensor {
    /// The plane of each frame set (every floor's, before the floor head).
    planes: Vec<Vec<f32>>,
    /// With a floor head: each frame set's p(floor).
    floor_probs: Option<Vec<Vec<f32>>>,
}

/// Heatmap (colour-mapped, `out` pixels a side) as RGB8.
fn colour_map(plane: &[f32], m: usize, out: usize) -> Vec<u8> {
    let max = plane.iter().cloned().fold(1e-9f32, f32::max);
    let mut img = vec![0u8; out * out * 3];
    for y in 0..out {
        for x in 0..out {
            // Row 0 of the plane is the map's lowest y: draw it at the bottom.
            let (px, py) = (x * m / out, (out - 1 - y) * m / out);
            let v = (plane[py * m + px] / max).clamp(0.0, 1.0);
            let rgb = [
                (255.0 * v.powf(0.6)) as u8,
                (255.0 * v.powf(1.5)) as u8,
                (255.0 * (1.0 - v) * v * 2.0 + 60.0 * (1.0 - v)) as u8,
            ];
            img[(y * out + x) * 3..(y * out + x) * 3 + 3].copy_from_slice(&rgb);
        }
    }
    img
}

/// input | target | predicted, one row per example.
fn heatmap_examples(
    path: &Path,
    ds: &Dataset,
    frames: &Frames,
    planes: &[Vec<f32>],
    model: &SensorModel,
    picks: &[usize],
    camera: usize,
) -> Result<()> {
    let m = model.heatmap_size();
    let side = 128usize;
    let (iw, ih) = image::image_dimensions(&ds.frames[0].path)?;
    let w = iw as usize + 2 * side + 8;
    let h = picks.len() * (side.max(ih as usize) + 4);
    let mut sheet = image::RgbImage::from_pixel(w as u32, h as u32, image::Rgb([255, 255, 255]));
    for (r, &k) in picks.iter().enumerate() {
        let oy = (r * (side.max(ih as usize) + 4)) as u32;
        let rgb = ds.load_camera_frame(k, camera, iw, ih)?;
        for y in 0..ih {
            for x in 0..iw {
                let i = ((y * iw + x) * 3) as usize;
                sheet.put_pixel(x, oy + y, image::Rgb([rgb[i], rgb[i + 1], rgb[i + 2]]));
            }
        }
        let g = frames.poses[k];
        let target = gaussian_target(
            &model.card.map,
            m,
            g.x_m,
            g.y_m,
            model.card.model.target_sigma_m,
        );
        for (col, plane) in [(0usize, &target), (1, &planes[k])] {
            let img = colour_map(plane, m, side);
            let ox = iw as usize + 4 + col * (side + 4);
            for y in 0..side {
                for x in 0..side {
                    let i = (y * side + x) * 3;
                    sheet.put_pixel(
                        (ox + x) as u32,
                        oy + y as u32,
                        image::Rgb([img[i], img[i + 1], img[i + 2]]),
                    );
                }
            }
        }
    }
    sheet
        .save(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn stats(gt: &[TumPose], est: &[TumPose]) -> Result<Evaluation> {
    Ok(evaluate(
        gt,
        est,
        &EvalOptions {
            max_diff_s: 0.001,
            ..EvalOptions::default()
        },
    )?)
}

/// One filter output per frame.
#[derive(Clone)]
struct Step {
    pose: Pose2,
    covariance: [[f64; 3]; 3],
    status: PoseStatus,
    /// The floor of the dominant mode, and how probable the filter holds that floor.
    floor: usize,
    floor_probability: f64,
    /// The three strongest modes, strongest first (`None` where there is none): what a
    /// replay of the status or of mode selection needs.
    modes: [Option<Mode>; 3],
    /// How often the relocaliser had replaced the tracked belief by this step.
    relocalisations: u64,
    /// The relocaliser's lead on this step's plane (nats; NaN without one).
    relocaliser_gain_nats: f64,
    /// Recovery's fast and slow averages of the agreement ratio after this step (NaN
    /// before the first): what the injected share follows.
    agreement_fast: f64,
    agreement_slow: f64,
    /// The plane's support of the belief and its running average (NaN before the first
    /// plane with a peak; `extract.ok_support`).
    support: f64,
    support_average: f64,
    /// The plane's share of its mass near its peak and the floor it was given
    /// (`sensor.confidence`; NaN before the first plane with mass).
    peak_share: f64,
    plane_floor: f64,
    /// Whether the filter doubted its belief (an `ok` pose reported `ambiguous` whatever
    /// its modes: `MarkovFilter::doubts_its_belief`).
    doubt: bool,
    /// The planes' evidence for the belief on this plane and its running average (nats
    /// over a uniform belief; NaN while not scored: `extract.evidence_floor`).
    evidence_nats: f64,
    evidence_average_nats: f64,
}

/// The frames and odometry one filter run is fed: per frame (stamp, plane index), and the
/// odometry readings (stamp, pose in `odom`), both in stamp order.
struct Feed {
    frames: Vec<(u64, usize)>,
    odometry: Vec<(u64, Pose2)>,
}

/// H+O: the Markov filter fed with every odometry reading and every plane, through the same
/// sequencing the markov-grid process uses (`Localiser`), over `cfg`'s floors (one plane
/// for every floor). `start`: the known first pose and its floor.
fn run_filter(
    cfg: &Config,
    sensor: &Sensor,
    plane_geom: (usize, [f64; 2], f64),
    feed: &Feed,
    start: Option<(Pose2, usize)>,
) -> Result<Vec<Step>> {
    let params = cfg.filter_params();
    let floors = cfg.floors();
    let volumes = (0..params.volumes_for(floors.count))
        .map(|_| Ok(Box::new(CpuBackend::new(params.geometry)?) as Box<dyn VolumeBackend>))
        .collect::<Result<Vec<_>>>()?;
    let single = floors.count == 1;
    let floor_count = floors.count;
    let f = MarkovFilter::with_floors(params, volumes, floors)?;
    let mut loc = Localiser::new(f);
    match start {
        Some((p, _)) if single => loc.set_pose(p, cfg.grid.initial_covariance())?,
        Some((p, floor)) => loc.set_pose_on(Some(floor), p, cfg.grid.initial_covariance())?,
        None => loc.relocalise()?,
    }
    let (m, origin, cell_m) = plane_geom;
    // A floor head's planes go one per floor when the filter has those floors.
    let per_floor = sensor
        .floor_probs
        .as_ref()
        .filter(|p| p.first().is_some_and(|r| r.len() == floor_count) && !single);
    let mut floor_planes: Vec<Vec<f32>> = vec![Vec::new(); floor_count];
    let mut out = Vec::with_capacity(feed.frames.len());
    let mut j = 0usize;
    for (k, &(s, pi)) in feed.frames.iter().enumerate() {
        while j < feed.odometry.len() && feed.odometry[j].0 <= s {
            let (st, pose) = feed.odometry[j];
            if let Err(r) = loc.push_odometry(st, pose) {
                bail!("odometry reading {j}: {r:?}");
            }
            j += 1;
        }
        let view = |data| PlaneView {
            width: m,
            height: m,
            origin_x_m: origin[0],
            origin_y_m: origin[1],
            cell_m,
            data,
        };
        let applied = match per_floor {
            Some(probs) => {
                for (fp, &pf) in floor_planes.iter_mut().zip(&probs[pi]) {
                    dmloc_heatmap::model::plane_on_floor(&sensor.planes[pi], pf, fp);
                }
                let views: Vec<PlaneView<'_>> =
                    floor_planes.iter().map(|p| view(p.as_slice())).collect();
                loc.apply_planes(s, &views)?
            }
            None => loc.apply_plane(s, &view(sensor.planes[pi].as_slice()))?,
        };
        let e = match applied {
            Ok(applied) => applied.estimate,
            Err(r) => bail!("frame {k}: {r:?}"),
        };
        let agreement = loc.filter().agreement_averages();
        let support = loc.filter().support();
        let evidence = loc.filter().evidence_nats();
        let plane = loc.filter().plane_peak_share();
        out.push(Step {
            pose: e.pose_in_map,
            covariance: e.covariance,
            status: e.status,
            floor: e.floor,
            floor_probability: e.floor_probability(),
            modes: [0, 1, 2].map(|i| e.modes.get(i).copied()),
            relocalisations: loc.filter().relocalisations(),
            relocaliser_gain_nats: loc.filter().relocaliser_gain_nats().unwrap_or(f64::NAN),
            agreement_fast: agreement.map_or(f64::NAN, |a| a.0),
            agreement_slow: agreement.map_or(f64::NAN, |a| a.1),
            support: support.map_or(f64::NAN, |a| a.0),
            support_average: support.map_or(f64::NAN, |a| a.1),
            peak_share: plane.map_or(f64::NAN, |p| p.0),
            plane_floor: plane.map_or(f64::NAN, |p| f64::from(p.1)),
            doubt: loc.filter().doubts_its_belief(),
            evidence_nats: evidence.map_or(f64::NAN, |a| a.0),
            evidence_average_nats: evidence.map_or(f64::NAN, |a| a.1),
        });
    }
    Ok(out)
}

fn to_tum(stamps: &[u64], steps: &[Step]) -> Vec<TumPose> {
    stamps
        .iter()
        .zip(steps)
        .map(|(&s, st)| TumPose::from_planar(s, &st.pose))
        .collect()
}

/// Every H+O step beside the truth, one CSV row per frame: what the status thresholds
/// (`extract.*`) can be tuned on without running the filter again.
fn write_steps_csv(
    path: &Path,
    stamps: &[u64],
    truth: &[Pose2],
    floors_gt: &[usize],
    steps: &[Step],
) -> Result<()> {
    let mut out = format!("{STEPS_CSV_HEADER}\n");
    steps_csv_rows(
        &mut out,
        &|_| String::new(),
        stamps,
        truth,
        floors_gt,
        steps,
    );
    std::fs::write(path, out).with_context(|| format!("writing {}", path.display()))
}

/// The steps CSV's columns.
const STEPS_CSV_HEADER: &str = "stamp_ns,true_x_m,true_y_m,true_yaw_rad,true_floor,x_m,y_m,yaw_rad,status,floor,floor_probability,mode1_mass,mode2_mass,error_m,nees,relocalisations,relocaliser_gain_nats,agreement_fast,agreement_slow,support,support_average,mode2_x_m,mode2_y_m,mode2_yaw_rad,mode2_floor,mode3_x_m,mode3_y_m,mode3_yaw_rad,mode3_floor,mode3_mass,peak_share,plane_floor,cov_xx_m2,cov_xy_m2,cov_yy_m2,cov_yaw_rad2,cov_x_yaw_m_rad,cov_y_yaw_m_rad,doubt,evidence_nats,evidence_average_nats";

/// One CSV row per step onto `out`, step `k`'s after `lead(k)` (leading columns, each
/// with its comma).
fn steps_csv_rows(
    out: &mut String,
    lead: &dyn Fn(usize) -> String,
    stamps: &[u64],
    truth: &[Pose2],
    floors_gt: &[usize],
    steps: &[Step],
) {
    use std::fmt::Write as _;
    let err = errors(truth, steps);
    let rows = stamps.iter().zip(truth).zip(floors_gt).zip(steps).zip(err);
    for (k, ((((&s, g), &gf), st), e)) in rows.enumerate() {
        let q = nees(g, st).unwrap_or(f64::NAN);
        // A mode's mass (0 where there is none) and its pose and floor (NaN where none).
        let mass = |i: usize| st.modes[i].map_or(0.0, |m| m.mass);
        let place = |i: usize| {
            st.modes[i].map_or_else(
                || "NaN,NaN,NaN,NaN".to_string(),
                |m| {
                    let p = m.pose_in_map;
                    format!("{:.3},{:.3},{:.4},{}", p.x_m, p.y_m, p.yaw_rad, m.floor)
                },
            )
        };
        let _ = writeln!(
            out,
            "{}{s},{:.3},{:.3},{:.4},{gf},{:.3},{:.3},{:.4},{},{},{:.6},{:.6},{:.6},{e:.3},{q:.3},{},{:.4},{:.5},{:.5},{:.5},{:.5},{},{},{:.6},{:.4},{:.4},{:.5},{:.5},{:.5},{:.6},{:.6},{:.6},{},{:.4},{:.4}",
            lead(k),
            g.x_m,
            g.y_m,
            g.yaw_rad,
            st.pose.x_m,
            st.pose.y_m,
            st.pose.yaw_rad,
            st.status.as_str(),
            st.floor,
            st.floor_probability,
            mass(0),
            mass(1),
            st.relocalisations,
            st.relocaliser_gain_nats,
            st.agreement_fast,
            st.agreement_slow,
            st.support,
            st.support_average,
            place(1),
            place(2),
            mass(2),
            st.peak_share,
            st.plane_floor,
            st.covariance[0][0],
            st.covariance[0][1],
            st.covariance[1][1],
            st.covariance[2][2],
            st.covariance[0][2],
            st.covariance[1][2],
            u8::from(st.doubt),
            st.evidence_nats,
            st.evidence_average_nats,
        );
    }
}

/// Position error of each step against ground truth (one pose per step).
fn errors(gt: &[Pose2], steps: &[Step]) -> Vec<f64> {
    gt.iter()
        .zip(steps)
        .map(|(g, s)| (s.pose.x_m - g.x_m).hypot(s.pose.y_m - g.y_m))
        .collect()
}

/// NEES of a step's pose against the ground-truth pose `g`.
fn nees(g: &Pose2, s: &Step) -> Option<f64> {
    dmloc_geometry::nees(&s.pose, g, &s.covariance)
}

/// First frame from which the error stays below `below_m` for `hold` frames.
fn converged_at(errors: &[f64], below_m: f64, hold: usize) -> Option<usize> {
    let mut run = 0usize;
    for (k, &e) in errors.iter().enumerate() {
        if e < below_m {
            run += 1;
            if run >= hold {
                return Some(k + 1 - hold);
            }
        } else {
            run = 0;
        }
    }
    None
}

fn median_of(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// How honest the filter's status and covariance are on one run.
#[derive(Serialize, Clone)]
struct Honesty {
    frames: usize,
    share_ok: f64,
    share_ambiguous: f64,
    share_lost: f64,
    /// Of the `ok` poses, the share more than 3 m off, and their count.
    ok_wrong_share: f64,
    ok_wrong: usize,
    /// NEES over (x, y, yaw) of the `ok` poses: χ²₃ has mean 3 and 90 % below 7.81.
    nees_mean: f64,
    nees_median: f64,
    nees_below_7_81: f64,
    /// Its position part (x, y: χ²₂, mean 2) and heading part (χ²₁, mean 1), means over
    /// the same poses: they say which of the two is too wide or too narrow.
    nees_position_mean: f64,
    nees_heading_mean: f64,
    /// The scales that would bring those means to 2 and 1 on this drive (the config's
    /// times the mean over its χ² mean: each part's NEES is inversely proportional to its
    /// scale), to calibrate `extract.covariance_scale` and
    /// `extract.heading_covariance_scale` on a held-out drive.
    calibrated_covariance_scale: f64,
    calibrated_heading_covariance_scale: f64,
    /// How often the relocaliser replaced the tracked belief over the drive.
    relocalisations: u64,
}

/// A NEES's position and heading parts (`dmloc_geometry::nees_position_heading`).
type NeesParts = (Option<f64>, Option<f64>);

fn honesty(gt: &[Pose2], steps: &[Step], extract: &ExtractParams) -> Honesty {
    let n = steps.len().max(1) as f64;
    let count = |st: PoseStatus| steps.iter().filter(|s| s.status == st).count();
    let ok: Vec<(&Pose2, &Step)> = gt
        .iter()
        .zip(steps)
        .filter(|(_, s)| s.status == PoseStatus::Ok)
        .collect();
    let ok_wrong = ok
        .iter()
        .filter(|(g, s)| (s.pose.x_m - g.x_m).hypot(s.pose.y_m - g.y_m) > 3.0)
        .count();
    // Each NEES with its two parts, over the poses whose whole NEES exists.
    let (mut q, parts): (Vec<f64>, Vec<NeesParts>) = ok
        .iter()
        .filter_map(|(g, s)| {
            let parts = dmloc_geometry::nees_position_heading(&s.pose, g, &s.covariance);
            nees(g, s).map(|q| (q, parts))
        })
        .unzip();
    let below = q.iter().filter(|&&v| v < 7.81).count() as f64 / q.len().max(1) as f64;
    let mean = q.iter().sum::<f64>() / q.len().max(1) as f64;
    let mean_of = |v: Vec<f64>| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let position_mean = mean_of(parts.iter().filter_map(|p| p.0).collect());
    let heading_mean = mean_of(parts.iter().filter_map(|p| p.1).collect());
    let s_xy = extract.covariance_scale;
    let s_yaw = extract.heading_covariance_scale.unwrap_or(s_xy);
    Honesty {
        frames: steps.len(),
        share_ok: share_ok(steps),
        share_ambiguous: count(PoseStatus::Ambiguous) as f64 / n,
        share_lost: count(PoseStatus::Lost) as f64 / n,
        ok_wrong_share: ok_wrong as f64 / ok.len().max(1) as f64,
        ok_wrong,
        nees_mean: if q.is_empty() { f64::NAN } else { mean },
        nees_median: median_of(&mut q),
        nees_below_7_81: if ok.is_empty() { f64::NAN } else { below },
        nees_position_mean: position_mean,
        nees_heading_mean: heading_mean,
        calibrated_covariance_scale: s_xy * position_mean / 2.0,
        calibrated_heading_covariance_scale: s_yaw * heading_mean,
        relocalisations: steps.last().map_or(0, |s| s.relocalisations),
    }
}

/// The `ok_mass` searched by the status rule, highest first.
const STATUS_RULE_OK_MASS: [f64; 12] = [
    0.95, 0.9, 0.85, 0.8, 0.75, 0.7, 0.65, 0.6, 0.55, 0.5, 0.45, 0.4,
];
/// The rule's bars: at most this share of `ok` poses more than 3 m off…
const STATUS_RULE_WRONG: f64 = 0.0025;
/// …and at least this share of them on the right floor.
const STATUS_RULE_FLOOR: f64 = 0.995;

/// The status a run would have reported at other `ok_mass` thresholds, replayed on the
/// modes, floor probabilities and doubt it reported (without the relocaliser the filter
/// does not depend on its status, so the replay equals a run; the relocaliser's hand-over
/// asks for its own `ok`), and the threshold the project's status rule picks
/// on this drive: the lowest of them (whether or not a higher one failed) that says `ok`
/// at all and whose `ok` poses are at most 0.25 % more than 3 m off with their floor right
/// on at least 99.5 %. Run on a held-out drive, it calibrates `extract.ok_mass` for a
/// sensor; what else a choice must not cost (the README's rules also bound the `ok` poses
/// after a kidnapping) is the reader's to check in the same report.
#[derive(Serialize, Clone)]
struct StatusRule {
    /// False with the relocaliser on and handing over: then a run at another `ok_mass`
    /// may differ.
    replay_exact: bool,
    rows: Vec<StatusRuleRow>,
    /// None: no threshold passes.
    recommended_ok_mass: Option<f64>,
}

#[derive(Serialize, Clone, Debug, PartialEq)]
struct StatusRuleRow {
    ok_mass: f64,
    share_ok: f64,
    ok_wrong_share: f64,
    /// Of the `ok` poses, the share on the right floor (1 on one storey).
    floor_right_share: f64,
}

fn status_rule(
    gt: &[Pose2],
    floors_gt: &[usize],
    steps: &[Step],
    extract: &ExtractParams,
    replay_exact: bool,
) -> StatusRule {
    // Per step, once: its modes, whether it is more than 3 m off, whether its floor is right.
    let n_steps = steps.len().min(gt.len());
    let per_step: Vec<(Vec<Mode>, bool, bool)> = steps[..n_steps]
        .iter()
        .zip(gt)
        .enumerate()
        .map(|(k, (s, g))| {
            let wrong = (s.pose.x_m - g.x_m).hypot(s.pose.y_m - g.y_m) > 3.0;
            let floor_right = floors_gt.get(k).is_none_or(|&f| f == s.floor);
            (step_modes(s), wrong, floor_right)
        })
        .collect();
    let rows: Vec<StatusRuleRow> = STATUS_RULE_OK_MASS
        .iter()
        .filter(|&&m| m >= extract.lost_mass)
        .map(|&ok_mass| {
            let params = ExtractParams {
                ok_mass,
                ..*extract
            };
            let (mut ok, mut wrong, mut floor_right) = (0usize, 0usize, 0usize);
            for (s, (modes, w, f)) in steps.iter().zip(&per_step) {
                let status = dmloc_grid::extract::reported_status(
                    &params,
                    modes,
                    s.floor_probability,
                    s.doubt,
                );
                if status == PoseStatus::Ok {
                    ok += 1;
                    wrong += usize::from(*w);
                    floor_right += usize::from(*f);
                }
            }
            let n = ok.max(1) as f64;
            StatusRuleRow {
                ok_mass,
                share_ok: ok as f64 / steps.len().max(1) as f64,
                ok_wrong_share: wrong as f64 / n,
                floor_right_share: if ok == 0 {
                    f64::NAN
                } else {
                    floor_right as f64 / n
                },
            }
        })
        .collect();
    let recommended_ok_mass = rows
        .iter()
        .filter(|r| {
            r.share_ok > 0.0
                && r.ok_wrong_share <= STATUS_RULE_WRONG
                && r.floor_right_share >= STATUS_RULE_FLOOR
        })
        .map(|r| r.ok_mass)
        .min_by(f64::total_cmp);
    StatusRule {
        replay_exact,
        rows,
        recommended_ok_mass,
    }
}

/// A step's modes as the extraction gave them, strongest first (its top three: all the
/// status reads).
fn step_modes(s: &Step) -> Vec<Mode> {
    s.modes.iter().flatten().copied().collect()
}

/// Kidnapping trials of one trajectory.
#[derive(Serialize, Clone)]
struct Kidnap {
    trials: usize,
    /// Frames after the jump until the error stays < 2 m for 10 frames (None: not within
    /// the frames after the jump).
    recovery_frames: Vec<Option<usize>>,
    recovered_within_20: f64,
    recovered: f64,
    median_frames: f64,
    max_frames: Option<usize>,
    /// Of the frames after each jump, the share reported `ok` while more than 3 m off.
    ok_wrong_share_after: f64,
}

/// Per frame after a jump: (seconds since it, error in m, status class).
type StatusCurve = Vec<(f64, f64, usize)>;

/// Frames before and after each teleport.
const KIDNAP_BEFORE: usize = 100;
const KIDNAP_AFTER: usize = 150;

/// `trials` teleports spliced from one trajectory: drive frames `a .. a + 100` from a known
/// start, then continue from frame `b`, at least 15 m away, for 150 frames; odometry stays
/// continuous across the jump (the readings after it are moved onto the last pose before
/// it), as when a vehicle is towed or a wheel slips for good.
#[allow(clippy::too_many_arguments)]
fn kidnap(
    cfg: &Config,
    sensor: &Sensor,
    plane_geom: (usize, [f64; 2], f64),
    stamps: &[u64],
    gt: &[Pose2],
    floors_gt: &[usize],
    odom_all: &[TumPose],
    trials: usize,
    seed: u64,
    csv: &mut String,
) -> Result<(Kidnap, Vec<StatusCurve>)> {
    let n = stamps.len();
    let mut rec = Vec::new();
    let mut curves = Vec::new();
    let (mut after_ok, mut after_ok_wrong) = (0usize, 0usize);
    if n < KIDNAP_BEFORE + KIDNAP_AFTER + 2 || trials == 0 {
        return Ok((
            Kidnap {
                trials: 0,
                recovery_frames: Vec::new(),
                recovered_within_20: f64::NAN,
                recovered: f64::NAN,
                median_frames: f64::NAN,
                max_frames: None,
                ok_wrong_share_after: f64::NAN,
            },
            curves,
        ));
    }
    let mut rng = dmloc_world::rng::Rng::derive(seed, 0x41D);
    for _ in 0..trials {
        let a = rng.below(n - KIDNAP_BEFORE - KIDNAP_AFTER);
        let jump = a + KIDNAP_BEFORE;
        let last = gt[jump - 1];
        let mut b = 1 + rng.below(n - KIDNAP_AFTER - 1);
        for _ in 0..1000 {
            if (gt[b].x_m - last.x_m).hypot(gt[b].y_m - last.y_m) > 15.0 {
                break;
            }
            b = 1 + rng.below(n - KIDNAP_AFTER - 1);
        }
        // Odometry: as recorded up to the jump, then the readings after frame b − 1 moved
        // (in time and space) onto the reading at the last frame before the jump.
        let o_last = nearest(odom_all, stamps[jump - 1])
            .map(TumPose::to_planar)
            .unwrap_or_default();
        let o_anchor = nearest(odom_all, stamps[b - 1])
            .map(TumPose::to_planar)
            .unwrap_or_default();
        let dt = stamps[jump - 1] as i128 - stamps[b - 1] as i128;
        let mut odometry: Vec<(u64, Pose2)> = odom_all
            .iter()
            .filter(|o| {
                o.stamp_ns() > stamps[a].saturating_sub(1) && o.stamp_ns() <= stamps[jump - 1]
            })
            .map(|o| (o.stamp_ns(), o.to_planar()))
            .collect();
        let end = stamps[b + KIDNAP_AFTER - 1];
        odometry.extend(
            odom_all
                .iter()
                .filter(|o| o.stamp_ns() > stamps[b - 1] && o.stamp_ns() <= end)
                .map(|o| {
                    let moved = o_last.compose(&o_anchor.between(&o.to_planar()));
                    ((o.stamp_ns() as i128 + dt) as u64, moved)
                }),
        );
        let mut frames: Vec<(u64, usize)> = (a..jump).map(|k| (stamps[k], k)).collect();
        frames.extend((b..b + KIDNAP_AFTER).map(|k| ((stamps[k] as i128 + dt) as u64, k)));
        let trial_stamps: Vec<u64> = frames.iter().map(|f| f.0).collect();
        let truth: Vec<Pose2> = (a..jump)
            .chain(b..b + KIDNAP_AFTER)
            .map(|k| gt[k])
            .collect();
        let start = (gt[a], floors_gt.get(a).copied().unwrap_or(0));
        let steps = run_filter(
            cfg,
            sensor,
            plane_geom,
            &Feed { frames, odometry },
            Some(start),
        )?;
        let trial_floors: Vec<usize> = (a..jump)
            .chain(b..b + KIDNAP_AFTER)
            .map(|k| floors_gt.get(k).copied().unwrap_or(0))
            .collect();
        let trial = rec.len();
        let lead = |k: usize| format!("{trial},{},", k as i64 - KIDNAP_BEFORE as i64);
        steps_csv_rows(csv, &lead, &trial_stamps, &truth, &trial_floors, &steps);
        let err = errors(&truth, &steps);
        let after = &err[KIDNAP_BEFORE..];
        rec.push(converged_at(after, 2.0, 10));
        for (e, s) in after.iter().zip(&steps[KIDNAP_BEFORE..]) {
            if s.status == PoseStatus::Ok {
                after_ok += 1;
                if *e > 3.0 {
                    after_ok_wrong += 1;
                }
            }
        }
        curves.push(
            after
                .iter()
                .zip(&steps[KIDNAP_BEFORE..])
                .enumerate()
                .map(|(k, (&e, s))| (k as f64 / 10.0, e, status_class(s.status)))
                .collect(),
        );
    }
    let mut got: Vec<f64> = rec.iter().flatten().map(|&k| k as f64).collect();
    let t = rec.len() as f64;
    Ok((
        Kidnap {
            trials: rec.len(),
            recovered_within_20: rec.iter().filter(|r| r.is_some_and(|k| k <= 20)).count() as f64
                / t,
            recovered: got.len() as f64 / t,
            median_frames: median_of(&mut got),
            max_frames: rec.iter().flatten().copied().max(),
            recovery_frames: rec,
            ok_wrong_share_after: after_ok_wrong as f64 / after_ok.max(1) as f64,
        },
        curves,
    ))
}

fn status_class(s: PoseStatus) -> usize {
    match s {
        PoseStatus::Ok => 0,
        PoseStatus::Ambiguous => 1,
        PoseStatus::Lost => 2,
    }
}

const STATUS_CLASSES: [(&str, Rgb); 3] = [
    ("ok", Rgb(44, 160, 44)),
    ("ambiguous", Rgb(255, 127, 14)),
    ("lost", Rgb(214, 39, 40)),
];

#[derive(Serialize)]
struct TrajReport {
    trajectory: String,
    rows: Vec<Row>,
    /// H+O from the known first pose, and from an unknown start.
    honesty: Honesty,
    honesty_unknown_start: Honesty,
    /// Unknown start: first frame from which the error stays < 2 m for 10 frames.
    unknown_start_converged_frame: Option<usize>,
    kidnap: Kidnap,
    /// H+O from the known start at other `ok_mass` thresholds, and the status rule's pick.
    status_rule: StatusRule,
    plot: String,
    error_plot: String,
    kidnap_plot: Option<String>,
    /// On a car park of several storeys: how well the floor is known.
    #[serde(skip_serializing_if = "Option::is_none")]
    floors: Option<FloorReport>,
    /// On several storeys: each floor's part of the drive, one PNG per floor.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    floor_plots: Vec<String>,
    /// On a rig's set: its forward camera alone (the one-camera model) against the rig.
    #[serde(skip_serializing_if = "Option::is_none")]
    cameras: Option<CameraComparison>,
}

/// One camera against the rig on the same drive, the same filter and config.
#[derive(Serialize)]
struct CameraComparison {
    /// The rig's cameras.
    rig_cameras: usize,
    /// H and H+O (known start) of the one-camera model on the forward camera.
    one_camera: Vec<Row>,
    /// The same of the rig's model.
    rig: Vec<Row>,
    /// Share of frames whose H+O floor is right, one camera / rig (multi-storey sets).
    floor_correct_one_camera: f64,
    floor_correct_rig: f64,
    /// The same among `ok` poses.
    floor_correct_ok_one_camera: f64,
    floor_correct_ok_rig: f64,
    /// Share of frames whose H+O status is `ok`, one camera / rig.
    share_ok_one_camera: f64,
    share_ok_rig: f64,
}

/// The floor-aware filter on a multi-storey drive (one plane for every floor: the sensor
/// model does not tell floors apart, so the floor is carried by the ramps' geometry and
/// odometry from the known start).
#[derive(Serialize)]
struct FloorReport {
    floors: usize,
    /// Share of frames whose estimated floor is the true one (known start, unknown start).
    floor_correct: f64,
    floor_correct_unknown_start: f64,
    /// The same among `ok` poses (the target: ≥ 99 %).
    floor_correct_ok: f64,
    /// Mean probability the filter gives the floor it reports.
    floor_probability_mean: f64,
    /// H+O position error per true floor (known start).
    per_floor: Vec<Row>,
    /// H+O on a floor-collapsed grid (the paper's planar belief), the same drive.
    collapsed: Row,
}

/// The floor-aware filter's figures on one drive.
fn floor_report(
    floors: usize,
    truth: &[Pose2],
    floors_gt: &[usize],
    known: &[Step],
    unknown: &[Step],
    collapsed: &[Step],
) -> FloorReport {
    let share = |steps: &[Step], only_ok: bool| floor_share(steps, floors_gt, only_ok);
    let err = errors(truth, known);
    let per_floor = (0..floors)
        .filter_map(|f| {
            let e: Vec<f64> = err
                .iter()
                .zip(floors_gt)
                .filter(|(_, g)| **g == f)
                .map(|(e, _)| *e)
                .collect();
            (!e.is_empty()).then(|| error_row(&format!("H+O on floor {}", f + 1), &e))
        })
        .collect();
    FloorReport {
        floors,
        floor_correct: share(known, false),
        floor_correct_unknown_start: share(unknown, false),
        floor_correct_ok: share(known, true),
        floor_probability_mean: known.iter().map(|s| s.floor_probability).sum::<f64>()
            / known.len().max(1) as f64,
        per_floor,
        collapsed: error_row("H+O, floors collapsed", &errors(truth, collapsed)),
    }
}

/// A table row from per-frame position errors.
fn error_row(name: &str, e: &[f64]) -> Row {
    let st = dmloc_eval::ErrorStats::from_errors(e);
    let get = |f: fn(&dmloc_eval::ErrorStats) -> f64| st.as_ref().map_or(f64::NAN, f);
    Row {
        method: name.to_string(),
        rmse_m: get(|s| s.rmse),
        mean_m: get(|s| s.mean),
        median_m: get(|s| s.median),
        std_m: get(|s| s.std),
        max_m: get(|s| s.max),
        recall_1m: share(e, 1.0),
        recall_3m: share(e, 3.0),
        recall_5m: share(e, 5.0),
        frames: e.len(),
    }
}

/// `2` → `traj2`; any other name is a directory under --data (e.g. `val`).
fn set_dir(data: &Path, name: &str) -> PathBuf {
    if name.chars().all(|c| c.is_ascii_digit()) {
        data.join(format!("traj{name}"))
    } else {
        data.join(name)
    }
}

/// The sensor model's planes for `frames`, in batches, or from `--plane-cache` when it
/// holds them for this model and frame count (and stored there when it does not).
fn sensor_planes(
    args: &EvaluateArgs,
    label: &str,
    frames: &Frames,
    heatmap: &SensorModel,
    weights: &Path,
) -> Result<Sensor> {
    let (m, n) = (heatmap.heatmap_size(), frames.len());
    let floors = heatmap.floors();
    // The sensor model, in batches (or from the cache): planes and, with a floor head,
    // each frame set's floor probabilities.
    let key = cache_key(weights, n);
    let file = weights
        .file_stem()
        .map_or_else(|| "heatmap".into(), |s| s.to_string_lossy().into_owned());
    let cached = |what: &str| {
        args.plane_cache
            .as_ref()
            .map(|d| d.join(format!("{label}.{file}.{what}")))
    };
    let (plane_file, floor_file) = (cached("planes"), cached("floors"));
    let planes = plane_file
        .as_ref()
        .and_then(|p| load_cached(p, &key, n, m * m));
    let floor_probs = floor_file
        .as_ref()
        .filter(|_| floors > 1)
        .and_then(|p| load_cached(p, &key, n, floors));
    if let Some(planes) = planes
        && (floors == 1 || floor_probs.is_some())
    {
        return Ok(Sensor {
            planes,
            floor_probs,
        });
    }
    let mut sensor = Sensor {
        planes: Vec::with_capacity(n),
        floor_probs: (floors > 1).then(|| Vec::with_capacity(n)),
    };
    for x in batches(frames, 32) {
        let (p, f) = heatmap.outputs_from_input(&x?)?;
        sensor.planes.extend(p);
        if let (Some(all), Some(f)) = (sensor.floor_probs.as_mut(), f) {
            all.extend(f);
        }
        eprint!("\r{label}: heatmaps {} / {n}", sensor.planes.len());
    }
    eprintln!();
    if let Some(p) = &plane_file {
        if let Some(d) = p.parent() {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        store_cached(p, &key, &sensor.planes)?;
        if let (Some(f), Some(probs)) = (&floor_file, &sensor.floor_probs) {
            store_cached(f, &key, probs)?;
        }
    }
    Ok(sensor)
}

/// The PoseNet baseline's pose for every frame (its own input size if it differs).
fn posenet_estimates(
    dir: &Path,
    posenet: &PoseRegressor,
    frames: &Frames,
    max_frames: usize,
    camera: usize,
) -> Result<Vec<TumPose>> {
    let stamps = &frames.stamps_ns;
    let pn_frames;
    let pn_src = if posenet.card.model.input == frames.input && frames.cameras == 1 {
        frames
    } else {
        pn_frames = Frames::load_views(dir, posenet.card.model.input, max_frames, Some(&[camera]))?;
        &pn_frames
    };
    let mut posenet_poses = Vec::with_capacity(frames.len());
    for x in batches(pn_src, 64) {
        posenet_poses.extend(posenet.poses_from_input(&x?)?);
    }
    let posenet_est: Vec<TumPose> = stamps
        .iter()
        .zip(&posenet_poses)
        .map(|(&s, p)| TumPose::from_planar(s, p))
        .collect();
    Ok(posenet_est)
}

/// H, the heatmap alone: each plane's most likely cell (heading unknown: 0).
fn dominant_modes(stamps: &[u64], planes: &[Vec<f32>], map: &MapFrame, m: usize) -> Vec<TumPose> {
    // H: the plane's dominant mode.
    stamps
        .iter()
        .zip(planes)
        .map(|(&s, p)| {
            let (k, _) = p
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .unwrap_or((0, &0.0));
            let (x, y) = map.cell_centre(m, (k % m) as f64, (k / m) as f64);
            TumPose::from_planar(s, &Pose2::new(x, y, 0.0))
        })
        .collect()
}

/// `cfg` with the storeys and ramps of the simulated building `layout`: one ramp between
/// each pair of consecutive floors, over its lane of the scissor pair.
fn storeys_config(cfg: &Config, layout: &dmloc_world::Layout) -> Config {
    let mut c = cfg.clone();
    c.map.floors = layout.floors() as usize;
    c.map.ramps = (0..layout.floors() - 1)
        .map(|j| {
            let lane = layout.ramp_lane(j);
            dmloc_config::RampConfig {
                lower: j as usize,
                min_m: lane.rect.min,
                max_m: lane.rect.max,
                uphill: if lane.rises_east {
                    dmloc_config::Uphill::PlusX
                } else {
                    dmloc_config::Uphill::MinusX
                },
            }
        })
        .collect();
    c
}

/// `cfg` on one level (the paper's planar grid): for one-storey sets and the
/// floor-collapsed row, whatever floors the config file gives the daemon.
fn flat_config(cfg: &Config) -> Config {
    let mut c = cfg.clone();
    c.map.floors = 1;
    c.map.ramps.clear();
    c
}

/// One trajectory's results as text.
fn print_report(r: &TrajReport) {
    println!(
        "\n{} — position error (m), per frame, not aligned",
        r.trajectory
    );
    print_rows(&r.rows);
    for (name, h) in [
        ("H+O", &r.honesty),
        ("H+O, unknown start", &r.honesty_unknown_start),
    ] {
        println!(
            "{name}: status ok {:.1} % / ambiguous {:.1} % / lost {:.1} %; ok but > 3 m off {:.2} % ({} poses); NEES of ok poses mean {:.2}, median {:.2}, {:.1} % below 7.81 (position part mean {:.2}, heading {:.2}: the scales for 2 and 1 here {:.3} and {:.3}); relocalised {} times",
            100.0 * h.share_ok,
            100.0 * h.share_ambiguous,
            100.0 * h.share_lost,
            100.0 * h.ok_wrong_share,
            h.ok_wrong,
            h.nees_mean,
            h.nees_median,
            100.0 * h.nees_below_7_81,
            h.nees_position_mean,
            h.nees_heading_mean,
            h.calibrated_covariance_scale,
            h.calibrated_heading_covariance_scale,
            h.relocalisations
        );
    }
    let rule = &r.status_rule;
    let rows: Vec<String> = rule
        .rows
        .iter()
        .map(|x| {
            format!(
                "{:.2}: {:.1} % ok, {:.2} % > 3 m",
                x.ok_mass,
                100.0 * x.share_ok,
                100.0 * x.ok_wrong_share
            )
        })
        .collect();
    println!(
        "status rule (the lowest ok_mass with <= 0.25 % of ok poses > 3 m off, floor right on >= 99.5 %): {}{}; {}",
        rule.recommended_ok_mass
            .map_or("none passes".to_string(), |m| format!("{m:.2}")),
        if rule.replay_exact {
            ""
        } else {
            " (replayed with the relocaliser on: approximate)"
        },
        rows.join(", ")
    );
    println!(
        "unknown start: error < 2 m (for 10 frames) from frame {}",
        r.unknown_start_converged_frame
            .map_or("never".to_string(), |k| k.to_string())
    );
    let k = &r.kidnap;
    if k.trials > 0 {
        println!(
            "kidnapping: {} trials; recovered (< 2 m for 10 frames) within 20 frames {:.0} %, at all {:.0} %; median {:.0} frames, max {}; ok but > 3 m off after the jump {:.2} %",
            k.trials,
            100.0 * k.recovered_within_20,
            100.0 * k.recovered,
            k.median_frames,
            k.max_frames.map_or("-".to_string(), |v| v.to_string()),
            100.0 * k.ok_wrong_share_after
        );
    }
    if let Some(c) = &r.cameras {
        println!(
            "one camera against {} cameras (same drive, filter and config): floor right {:.1} % → {:.1} % of frames, {:.1} % → {:.1} % of ok poses; ok {:.1} % → {:.1} % of frames",
            c.rig_cameras,
            100.0 * c.floor_correct_one_camera,
            100.0 * c.floor_correct_rig,
            100.0 * c.floor_correct_ok_one_camera,
            100.0 * c.floor_correct_ok_rig,
            100.0 * c.share_ok_one_camera,
            100.0 * c.share_ok_rig
        );
        let mut rows = c.one_camera.clone();
        rows.extend(c.rig.iter().cloned());
        print_rows(&rows);
    }
    if let Some(f) = &r.floors {
        println!(
            "floors ({}): estimated floor right on {:.1} % of frames ({:.1} % of ok poses), {:.1} % from an unknown start; mean probability of the floor reported {:.2}",
            f.floors,
            100.0 * f.floor_correct,
            100.0 * f.floor_correct_ok,
            100.0 * f.floor_correct_unknown_start,
            f.floor_probability_mean
        );
        let mut rows = f.per_floor.clone();
        rows.push(f.collapsed.clone());
        print_rows(&rows);
    }
    println!(
        "plots: {}, {}{}{}",
        r.plot,
        r.error_plot,
        r.kidnap_plot
            .as_ref()
            .map_or(String::new(), |p| format!(", {p}")),
        r.floor_plots
            .iter()
            .map(|p| format!(", {p}"))
            .collect::<String>()
    );
}

/// Share of `steps` (only `ok` ones with `only_ok`) whose floor is the true one.
/// Share of steps whose status is `ok`.
fn share_ok(steps: &[Step]) -> f64 {
    steps.iter().filter(|s| s.status == PoseStatus::Ok).count() as f64 / steps.len().max(1) as f64
}

fn floor_share(steps: &[Step], floors_gt: &[usize], only_ok: bool) -> f64 {
    let picked: Vec<bool> = steps
        .iter()
        .zip(floors_gt)
        .filter(|(s, _)| !only_ok || s.status == PoseStatus::Ok)
        .map(|(s, &f)| s.floor == f)
        .collect();
    if picked.is_empty() {
        return f64::NAN;
    }
    picked.iter().filter(|c| **c).count() as f64 / picked.len() as f64
}

/// The one-camera and the rig's heatmap models: the flags, else the config's own
/// `[model] path` where the config is of that kind (so `--config` naming a model of its
/// own evaluates that model, as `dmloc run` with it would), else the committed models.
fn model_paths(args: &EvaluateArgs, cfg: &Config, rig_cfg: &Config) -> (PathBuf, PathBuf) {
    let one = args.heatmap.clone().unwrap_or_else(|| {
        if cfg.source.cameras <= 1 {
            cfg.model.path.clone()
        } else {
            PathBuf::from("models/heatmap.safetensors")
        }
    });
    let rig = args.rig_heatmap.clone().unwrap_or_else(|| {
        if rig_cfg.source.cameras > 1 {
            rig_cfg.model.path.clone()
        } else {
            PathBuf::from("models/heatmap_rig.safetensors")
        }
    });
    (one, rig)
}

pub fn run(args: &EvaluateArgs) -> Result<()> {
    let (cfg, _) = args.config.load()?;
    // Without --config a rig's sets take the embedded rig's filter (config/rig.toml, as
    // `dmloc demo` and `dmloc run` do), one camera's the embedded default's.
    let (rig_cfg, _) = args.config.load_or_rig()?;
    let (one_path, rig_path) = model_paths(args, &cfg, &rig_cfg);
    let map = dmloc_inference::map_frame(&cfg);
    // The heatmap models as the inference process loads them: --heatmap (one camera) and,
    // for a rig's sets, --rig-heatmap.
    // The checks of the daemon's preflight, on the rig and the floors of the set at hand.
    let load = |path: &Path, cameras: usize, floors: usize| {
        let mut model_cfg = cfg.clone();
        model_cfg.model.path = path.to_path_buf();
        model_cfg.source.cameras = cameras as u32;
        model_cfg.map.floors = floors;
        dmloc_inference::load_model(&model_cfg)
    };
    // Loaded for each set's storeys (a one-camera model may have a floor head too).
    let load_one = |floors: usize| -> Result<SensorModel> {
        let m = load(&one_path, 1, floors)
            .with_context(|| format!("--heatmap {}", one_path.display()))?;
        if m.cameras() != 1 {
            bail!(
                "--heatmap {}: a model of {} cameras; the rig's goes in --rig-heatmap",
                one_path.display(),
                m.cameras()
            );
        }
        Ok(m)
    };
    let mut rig_model: Option<SensorModel> = None;
    // The one-camera model, loaded again only for a set of other storeys.
    let mut one_cache: Option<(usize, SensorModel)> = None;
    let posenet = PoseRegressor::load(&args.posenet, Some(&map))?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut reports = Vec::new();
    for (ti, t) in args.traj.iter().enumerate() {
        let dir = set_dir(&args.data, t);
        let label = dir
            .file_name()
            .map_or_else(|| t.clone(), |n| n.to_string_lossy().into_owned());
        let ds = Dataset::open(&dir).with_context(|| format!("trajectory {t}"))?;
        let rig = ds.cameras.len() > 1;
        let forward = dmloc_heatmap::data::forward_camera(&ds);
        let set_floors = ds.spec.as_ref().map_or(1, |s| s.world.floors.max(1)) as usize;
        if one_cache.as_ref().is_none_or(|(f, _)| *f != set_floors) {
            one_cache = Some((set_floors, load_one(set_floors)?));
        }
        let one_model = match &one_cache {
            Some((_, m)) => m,
            None => bail!("--heatmap {}: not loaded", one_path.display()),
        };
        if rig && rig_model.is_none() {
            let r = load(&rig_path, ds.cameras.len(), set_floors)
                .with_context(|| format!("{label} is a rig's set: --rig-heatmap"))?;
            rig_model = Some(r);
        }
        if let Some(r) = rig_model.as_ref().filter(|r| rig && r.floors() > 1)
            && r.floors() != set_floors
        {
            bail!(
                "{}: {set_floors} storeys, {} tells {} floors apart",
                dir.display(),
                rig_path.display(),
                r.floors()
            );
        }
        let (heatmap, weights) = match rig_model.as_ref().filter(|_| rig) {
            Some(r) => (r, rig_path.as_path()),
            None => (one_model, one_path.as_path()),
        };
        if heatmap.cameras() != ds.cameras.len() {
            bail!(
                "{}: frame sets of {} cameras, {} takes {}",
                dir.display(),
                ds.cameras.len(),
                weights.display(),
                heatmap.cameras()
            );
        }
        // The rig's frame sets, and the forward camera's frames taken from them when the
        // one-camera model has the same input (each image decoded once).
        let rig_frames = if rig {
            Some(Frames::load(&dir, heatmap.card.model.input, args.frames)?)
        } else {
            None
        };
        let one_frames = match rig_frames
            .as_ref()
            .filter(|f| f.input == one_model.card.model.input)
            .and_then(|f| f.view(forward))
        {
            Some(view) => view,
            None => Frames::load_views(
                &dir,
                one_model.card.model.input,
                args.frames,
                Some(&[forward]),
            )?,
        };
        let frames: &Frames = rig_frames.as_ref().unwrap_or(&one_frames);
        let m = heatmap.heatmap_size();
        let plane_geom = (m, map.origin_m, map.extent_m[0] / m as f64);
        if frames.is_empty() {
            bail!("{}: no frames", dir.display());
        }
        eprintln!("{label}: {} frames", frames.len());
        let stamps = &frames.stamps_ns;
        let gt: Vec<TumPose> = stamps
            .iter()
            .zip(&frames.poses)
            .map(|(&s, p)| TumPose::from_planar(s, p))
            .collect();
        let odom_all: Vec<TumPose> = ds.odometry.clone();
        let odom = at_stamps(&odom_all, stamps);
        let sensor = sensor_planes(args, &label, frames, heatmap, weights)?;
        let planes = &sensor.planes;
        let posenet_est = posenet_estimates(&dir, &posenet, &one_frames, args.frames, forward)?;
        let h_est = dominant_modes(stamps, planes, &map, m);
        let feed = Feed {
            frames: stamps.iter().enumerate().map(|(k, &s)| (s, k)).collect(),
            odometry: odom_all
                .iter()
                .map(|o| (o.stamp_ns(), o.to_planar()))
                .collect(),
        };
        // A multi-storey drive: the filter gets the building's floors and ramps, and each
        // frame's true floor comes from the ground truth's height.
        let storeys = ds
            .spec
            .as_ref()
            .filter(|s| s.world.floors >= 2)
            .map(|s| dmloc_world::Layout::generate(&s.world));
        let set_cfg = if rig { &rig_cfg } else { &cfg };
        let flat = flat_config(set_cfg);
        let cfg_t = match &storeys {
            Some(layout) => storeys_config(set_cfg, layout),
            None => flat.clone(),
        };
        let floors_gt: Vec<usize> = match &storeys {
            Some(layout) => stamps
                .iter()
                .map(|&s| {
                    nearest(&ds.ground_truth, s).map_or(0, |p| layout.floor_of_z(p.t[2]) as usize)
                })
                .collect(),
            None => vec![0; stamps.len()],
        };
        let start = (gt[0].to_planar(), floors_gt[0]);
        eprintln!("{label}: H+O from the known start and from an unknown start");
        let ho_steps = run_filter(&cfg_t, &sensor, plane_geom, &feed, Some(start))?;
        let global_steps = run_filter(&cfg_t, &sensor, plane_geom, &feed, None)?;
        let floors = match &storeys {
            Some(layout) => {
                eprintln!("{label}: H+O on a floor-collapsed grid");
                let collapsed = run_filter(&flat, &sensor, plane_geom, &feed, Some(start))?;
                Some(floor_report(
                    layout.floors() as usize,
                    &frames.poses,
                    &floors_gt,
                    &ho_steps,
                    &global_steps,
                    &collapsed,
                ))
            }
            None => None,
        };
        let ho = to_tum(stamps, &ho_steps);
        let ho_global = to_tum(stamps, &global_steps);
        let truth = &frames.poses;
        write_steps_csv(
            &args.out.join(format!("{label}_ho_steps.csv")),
            stamps,
            truth,
            &floors_gt,
            &ho_steps,
        )?;
        write_steps_csv(
            &args.out.join(format!("{label}_ho_unknown_start_steps.csv")),
            stamps,
            truth,
            &floors_gt,
            &global_steps,
        )?;
        let cameras = if rig && !args.rig_only {
            eprintln!("{label}: the forward camera alone (one-camera model), H+O");
            let one = sensor_planes(args, &label, &one_frames, one_model, &one_path)?;
            let m1 = one_model.heatmap_size();
            let geom1 = (m1, map.origin_m, map.extent_m[0] / m1 as f64);
            let one_steps = run_filter(&cfg_t, &one, geom1, &feed, Some(start))?;
            let one_h = dominant_modes(stamps, &one.planes, &map, m1);
            let one_ho = to_tum(stamps, &one_steps);
            Some(CameraComparison {
                rig_cameras: ds.cameras.len(),
                one_camera: vec![
                    row("one camera: H", &stats(&gt, &one_h)?),
                    row("one camera: H+O", &stats(&gt, &one_ho)?),
                ],
                rig: vec![
                    row(
                        &format!("{} cameras: H", ds.cameras.len()),
                        &stats(&gt, &h_est)?,
                    ),
                    row(
                        &format!("{} cameras: H+O", ds.cameras.len()),
                        &stats(&gt, &ho)?,
                    ),
                ],
                floor_correct_one_camera: floor_share(&one_steps, &floors_gt, false),
                floor_correct_rig: floor_share(&ho_steps, &floors_gt, false),
                floor_correct_ok_one_camera: floor_share(&one_steps, &floors_gt, true),
                floor_correct_ok_rig: floor_share(&ho_steps, &floors_gt, true),
                share_ok_one_camera: share_ok(&one_steps),
                share_ok_rig: share_ok(&ho_steps),
            })
        } else {
            None
        };
        for (name, series) in [
            ("odometry", &odom),
            ("posenet", &posenet_est),
            ("heatmap", &h_est),
            ("ho", &ho),
            ("ho_unknown_start", &ho_global),
        ] {
            write_tum(args.out.join(format!("{label}_{name}.tum")), series)?;
        }
        let rows = vec![
            row("Raw odometry", &stats(&gt, &odom)?),
            row("PoseNet", &stats(&gt, &posenet_est)?),
            row("Heatmap only (H)", &stats(&gt, &h_est)?),
            row("Heatmap + odometry (H+O)", &stats(&gt, &ho)?),
            row("H+O, unknown start", &stats(&gt, &ho_global)?),
        ];
        let ho_err = errors(truth, &ho_steps);
        let global_err = errors(truth, &global_steps);
        eprintln!("{label}: {} kidnappings", args.kidnap);
        let mut kidnap_csv = format!("trial,frames_after_jump,{STEPS_CSV_HEADER}\n");
        let (kid, curves) = kidnap(
            &cfg_t,
            &sensor,
            plane_geom,
            stamps,
            truth,
            &floors_gt,
            &odom_all,
            args.kidnap as usize,
            args.kidnap_seed.wrapping_add(ti as u64),
            &mut kidnap_csv,
        )?;
        if args.kidnap > 0 {
            let path = args.out.join(format!("{label}_kidnap_steps.csv"));
            std::fs::write(&path, kidnap_csv)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        // On several storeys: one picture per floor, the frames the vehicle spent there.
        let mut floor_plots = Vec::new();
        if let Some(layout) = &storeys {
            for f in 0..layout.floors() as usize {
                let pick = |series: &[TumPose]| -> Vec<TumPose> {
                    series
                        .iter()
                        .zip(&floors_gt)
                        .filter(|(_, g)| **g == f)
                        .map(|(p, _)| *p)
                        .collect()
                };
                let gt_f = pick(&gt);
                if gt_f.is_empty() {
                    continue;
                }
                let p = args.out.join(format!("{label}_floor{}.png", f + 1));
                plot_trajectories(
                    &p,
                    &[
                        ("ground truth", &gt_f, Rgb::GROUND_TRUTH),
                        ("H", &pick(&h_est), PALETTE[3]),
                        ("H+O", &pick(&ho), PALETTE[0]),
                    ],
                    &format!("{label}: floor {} ({} frames on it)", f + 1, gt_f.len()),
                )?;
                floor_plots.push(p.display().to_string());
            }
        }
        let plot = args.out.join(format!("{label}_trajectories.png"));
        plot_trajectories(
            &plot,
            &[
                ("ground truth", &gt, Rgb::GROUND_TRUTH),
                ("raw odometry", &odom, PALETTE[1]),
                ("PoseNet", &posenet_est, PALETTE[2]),
                ("H", &h_est, PALETTE[3]),
                ("H+O", &ho, PALETTE[0]),
            ],
            &format!("{label}: estimates over ground truth"),
        )?;
        let series = |err: &[f64], steps: &[Step]| -> Vec<(f64, f64, usize)> {
            stamps
                .iter()
                .zip(err)
                .zip(steps)
                .map(|((&s, &e), st)| ((s - stamps[0]) as f64 * 1e-9, e, status_class(st.status)))
                .collect()
        };
        let (known_pts, global_pts) = (
            series(&ho_err, &ho_steps),
            series(&global_err, &global_steps),
        );
        let error_plot = args.out.join(format!("{label}_errors.png"));
        let t1 = format!("{label}: H+O from the known start — error by status");
        let t2 = format!("{label}: H+O from an unknown start");
        plot_status_errors(
            &error_plot,
            &[
                (t1.as_str(), known_pts.as_slice()),
                (t2.as_str(), global_pts.as_slice()),
            ],
            &STATUS_CLASSES,
            "position error [m]",
            10.0,
        )?;
        let kidnap_plot = if curves.is_empty() {
            None
        } else {
            let p = args.out.join(format!("{label}_kidnap.png"));
            let all: Vec<(f64, f64, usize)> = curves.into_iter().flatten().collect();
            let title = format!(
                "{label}: {} kidnappings — error after the jump, by status",
                kid.trials
            );
            plot_status_errors(
                &p,
                &[(title.as_str(), all.as_slice())],
                &STATUS_CLASSES,
                "position error [m]",
                20.0,
            )?;
            Some(p.display().to_string())
        };
        if reports.is_empty() {
            let n = frames.len();
            let picks: Vec<usize> = (0..4).map(|k| (k * n / 4 + n / 8).min(n - 1)).collect();
            heatmap_examples(
                &args.out.join("heatmap_examples.png"),
                &ds,
                frames,
                planes,
                heatmap,
                &picks,
                forward,
            )?;
        }
        reports.push(TrajReport {
            trajectory: label,
            rows,
            honesty: honesty(truth, &ho_steps, &cfg_t.extract),
            honesty_unknown_start: honesty(truth, &global_steps, &cfg_t.extract),
            status_rule: status_rule(
                truth,
                &floors_gt,
                &ho_steps,
                &cfg_t.extract,
                cfg_t.recovery.relocaliser.sensor_floor == 0.0
                    || !cfg_t.recovery.relocaliser.hand_over,
            ),
            unknown_start_converged_frame: converged_at(&global_err, 2.0, 10),
            kidnap: kid,
            plot: plot.display().to_string(),
            error_plot: error_plot.display().to_string(),
            kidnap_plot,
            floors,
            floor_plots,
            cameras,
        });
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({ "trajectories": reports }))?
        );
    } else {
        for r in &reports {
            print_report(r);
        }
        println!(
            "heatmap examples: {}",
            args.out.join("heatmap_examples.png").display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--config` with a model of its own evaluates that model on the sets of its kind;
    /// the flags win; with neither, the committed models (the embedded rig's by its path).
    #[test]
    fn the_models_are_the_flags_else_the_configs_own() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            args: EvaluateArgs,
        }
        let parse = |argv: &[&str]| {
            <Cli as clap::Parser>::try_parse_from(
                std::iter::once("evaluate").chain(argv.iter().copied()),
            )
            .unwrap()
            .args
        };
        let one_cfg = Config::from_toml_str_in(
            "[model]\npath = \"mine.safetensors\"\n",
            "one.toml",
            Path::new("cfg"),
        )
        .unwrap();
        let rig_text = include_str!("../../../config/rig.toml")
            .replace("../models/heatmap_rig.safetensors", "rig_mine.safetensors");
        let rig_cfg = Config::from_toml_str_in(&rig_text, "rig.toml", Path::new("cfg")).unwrap();
        let embedded = (
            Config::embedded_default().unwrap(),
            Config::embedded_rig().unwrap(),
        );
        let none = parse(&[]);
        assert_eq!(
            model_paths(&none, &embedded.0, &embedded.1),
            (
                PathBuf::from("models/heatmap.safetensors"),
                PathBuf::from("config/../models/heatmap_rig.safetensors")
            )
        );
        // A one-camera config: its model for the one-camera rows, the committed rig's.
        assert_eq!(
            model_paths(&none, &one_cfg, &one_cfg),
            (
                PathBuf::from("cfg/mine.safetensors"),
                PathBuf::from("models/heatmap_rig.safetensors")
            )
        );
        // A rig's config: its model for the rig, the committed one-camera model beside it.
        assert_eq!(
            model_paths(&none, &rig_cfg, &rig_cfg),
            (
                PathBuf::from("models/heatmap.safetensors"),
                PathBuf::from("cfg/rig_mine.safetensors")
            )
        );
        let flags = parse(&[
            "--heatmap",
            "a.safetensors",
            "--rig-heatmap",
            "b.safetensors",
        ]);
        assert_eq!(
            model_paths(&flags, &rig_cfg, &rig_cfg),
            (
                PathBuf::from("a.safetensors"),
                PathBuf::from("b.safetensors")
            )
        );
    }

    /// A drive around a circle with exact odometry and a perfect sensor (a plane peaked at
    /// the true position), 128 × 128 over the 80 m map.
    type Drive = (Vec<u64>, Vec<Pose2>, Vec<TumPose>, Vec<Vec<f32>>);

    /// `config/storeys.toml` describes the simulated three-storey building's ramps.
    #[test]
    fn the_storeys_example_has_the_simulated_buildings_ramps() {
        let file =
            Config::from_toml_str(include_str!("../../../config/storeys.toml"), "storeys.toml")
                .unwrap();
        let world = dmloc_world::WorldParams {
            floors: 3,
            ..Default::default()
        };
        let derived = storeys_config(
            &Config::embedded_default().unwrap(),
            &dmloc_world::Layout::generate(&world),
        );
        assert_eq!(file.map.floors, derived.map.floors);
        assert_eq!(file.map.ramps.len(), derived.map.ramps.len());
        for (a, b) in file.map.ramps.iter().zip(&derived.map.ramps) {
            assert_eq!((a.lower, a.uphill), (b.lower, b.uphill));
            for k in 0..2 {
                assert!(
                    (a.min_m[k] - b.min_m[k]).abs() < 1e-9,
                    "{:?} vs {:?}",
                    a.min_m,
                    b.min_m
                );
                assert!(
                    (a.max_m[k] - b.max_m[k]).abs() < 1e-9,
                    "{:?} vs {:?}",
                    a.max_m,
                    b.max_m
                );
            }
        }
    }

    /// An `m × m` plane over the 80 m map peaked at (x, y) (σ = 2 m).
    fn peaked_plane(m: usize, x: f64, y: f64) -> Vec<f32> {
        let cell = 80.0 / m as f64;
        let mut p = vec![0.0f32; m * m];
        for j in 0..m {
            for i in 0..m {
                let d2 =
                    ((i as f64 + 0.5) * cell - x).powi(2) + ((j as f64 + 0.5) * cell - y).powi(2);
                p[j * m + i] = (-0.5 * d2 / 4.0).exp() as f32;
            }
        }
        p
    }

    fn circle(n: usize) -> Drive {
        let m = 128usize;
        let mut stamps = Vec::new();
        let mut gt = Vec::new();
        let mut odom = Vec::new();
        let mut planes = Vec::new();
        for k in 0..n {
            let a = k as f64 * 0.3 / 25.0; // 3 m/s on a 25 m circle, 10 Hz
            let (x, y, yaw) = (
                40.0 + 25.0 * a.cos(),
                40.0 + 25.0 * a.sin(),
                dmloc_geometry::wrap_angle(a + FRAC_PI_2),
            );
            let s = 1_000_000_000 + k as u64 * 100_000_000;
            stamps.push(s);
            gt.push(Pose2::new(x, y, yaw));
            odom.push(TumPose::from_planar(s, &Pose2::new(x, y, yaw)));
            planes.push(peaked_plane(m, x, y));
        }
        (stamps, gt, odom, planes)
    }
    use std::f64::consts::FRAC_PI_2;

    /// The floor is carried up the ramp: a drive east along the ramp lane from the ground
    /// floor, planes peaked at the true position (the same on every floor), reports floor 0
    /// before the ramp's midpoint and floor 1 after it.
    #[test]
    fn the_floor_report_follows_a_drive_up_the_ramp() {
        let world = dmloc_world::WorldParams {
            floors: 3,
            ..Default::default()
        };
        let layout = dmloc_world::Layout::generate(&world);
        let cfg = storeys_config(&Config::embedded_default().unwrap(), &layout);
        cfg.validate().unwrap();
        assert_eq!(cfg.floors().count, 3);
        assert_eq!(cfg.floors().ramps.len(), 2);
        let lane = layout.ramp_lane(0).rect;
        let y = 0.5 * (lane.min[1] + lane.max[1]);
        let m = 128usize;
        let (mut stamps, mut truth, mut odom, mut planes, mut floors_gt) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for k in 0..170 {
            let x = 20.0 + 0.3 * k as f64;
            let s = 1_000_000_000 + k as u64 * 100_000_000;
            stamps.push(s);
            truth.push(Pose2::new(x, y, 0.0));
            odom.push(TumPose::from_planar(s, &Pose2::new(x, y, 0.0)));
            floors_gt.push(layout.floor_of_z(layout.ramp_rise_m(0, x)) as usize);
            planes.push(peaked_plane(m, x, y));
        }
        assert!(floors_gt.contains(&0) && floors_gt.contains(&1));
        let feed = Feed {
            frames: stamps.iter().enumerate().map(|(k, &s)| (s, k)).collect(),
            odometry: odom.iter().map(|o| (o.stamp_ns(), o.to_planar())).collect(),
        };
        let geom = (m, [0.0, 0.0], 80.0 / m as f64);
        // A floor head that names the true floor with p = 0.7: from an unknown start the
        // floor is then found, which one plane for every floor cannot do.
        let told = Sensor {
            planes: planes.clone(),
            floor_probs: Some(
                floors_gt
                    .iter()
                    .map(|&f| (0..3).map(|g| if g == f { 0.7 } else { 0.15 }).collect())
                    .collect(),
            ),
        };
        let planes = Sensor {
            planes,
            floor_probs: None,
        };
        let told_unknown = run_filter(&cfg, &told, geom, &feed, None).unwrap();
        let told_share = floor_share(&told_unknown[20..], &floors_gt[20..], false);
        assert!(told_share > 0.95, "{told_share}");
        let known = run_filter(&cfg, &planes, geom, &feed, Some((truth[0], 0))).unwrap();
        let unknown = run_filter(&cfg, &planes, geom, &feed, None).unwrap();
        let flat = Config::embedded_default().unwrap();
        let collapsed = run_filter(&flat, &planes, geom, &feed, Some((truth[0], 0))).unwrap();
        let r = floor_report(3, &truth, &floors_gt, &known, &unknown, &collapsed);
        assert!(r.floor_correct > 0.95, "{}", r.floor_correct);
        assert!(
            r.floor_probability_mean > 0.95,
            "{}",
            r.floor_probability_mean
        );
        // From an unknown start one plane for every floor cannot tell them apart: only
        // the ramp's geometry narrows them (2 of 3 floors have mass on its lane), and the
        // filter says so.
        let p_unknown =
            unknown.iter().map(|s| s.floor_probability).sum::<f64>() / unknown.len() as f64;
        assert!(p_unknown < 0.8, "{p_unknown}");
        assert_eq!(r.per_floor.iter().map(|row| row.frames).sum::<usize>(), 170);
        assert!(r.per_floor[0].median_m < 1.0, "{}", r.per_floor[0].median_m);
        assert_eq!(r.collapsed.frames, 170);
        // The status rule's replay of other thresholds on one run's modes, floors and
        // doubt equals runs at those thresholds (the relocaliser is off): on three floors
        // with the floor head unsure (the floor's condition), on one level from an unknown
        // start (the dominant mode's mass grows frame by frame), and on one level with the
        // planes' support asked for (the filter's doubt).
        let level = vec![0; truth.len()];
        let mut doubting = flat.clone();
        doubting.extract.ok_support = 0.5;
        let cases = [
            (&cfg, &told, &floors_gt),
            (&flat, &planes, &level),
            (&doubting, &planes, &level),
        ];
        let (mut rules, mut firsts) = (Vec::new(), Vec::new());
        for (case, (c0, sensor, floors)) in cases.into_iter().enumerate() {
            let first = run_filter(c0, sensor, geom, &feed, None).unwrap();
            let rule = status_rule(&truth, floors, &first, &c0.extract, true);
            assert_eq!(rule.rows.len(), STATUS_RULE_OK_MASS.len());
            // Three of the thresholds run (0.95, 0.75, 0.55), to keep the test short.
            for row in rule.rows.iter().step_by(4) {
                let mut c = c0.clone();
                c.extract.ok_mass = row.ok_mass;
                let run = run_filter(&c, sensor, geom, &feed, None).unwrap();
                let share = run.iter().filter(|s| s.status == PoseStatus::Ok).count() as f64
                    / run.len() as f64;
                assert_eq!(share, row.share_ok, "case {case}, ok_mass {}", row.ok_mass);
                // Step by step: the first run's modes, floor and doubt, given this
                // threshold, say what this run reported.
                for (k, (a, b)) in first.iter().zip(&run).enumerate() {
                    let replayed = dmloc_grid::extract::reported_status(
                        &c.extract,
                        &step_modes(a),
                        a.floor_probability,
                        a.doubt,
                    );
                    assert_eq!(
                        replayed, b.status,
                        "case {case}, ok_mass {}, step {k}",
                        row.ok_mass
                    );
                }
                let replayed = status_rule(&truth, floors, &run, &c.extract, true);
                assert_eq!(
                    replayed.rows, rule.rows,
                    "case {case}, ok_mass {}",
                    row.ok_mass
                );
            }
            rules.push(rule);
            firsts.push(first);
        }
        // Case 0 is demoted by its floor (sure positions on an unsure floor), case 2 by
        // its doubt: each condition of the replay is exercised.
        let demoted_by = |steps: &[Step], c: &Config| {
            steps
                .iter()
                .filter(|s| {
                    dmloc_grid::extract::status_of(&c.extract, &step_modes(s)) == PoseStatus::Ok
                        && s.status != PoseStatus::Ok
                })
                .count()
        };
        assert!(demoted_by(&firsts[0], &cfg) > 0);
        assert!(firsts[0].iter().all(|s| !s.doubt));
        assert!(demoted_by(&firsts[2], &doubting) > 0 && firsts[2].iter().any(|s| s.doubt));
        // One level: the thresholds matter (a lower one says `ok` at least as often), and
        // with every found pose within 3 m the rule picks the lowest; asking for support
        // says `ok` less often.
        let shares: Vec<f64> = rules[1].rows.iter().map(|r| r.share_ok).collect();
        assert!(shares.windows(2).all(|w| w[0] <= w[1]), "{shares:?}");
        assert!(shares[0] < shares[shares.len() - 1], "{shares:?}");
        let rule = &rules[1];
        assert_eq!(rule.recommended_ok_mass, Some(0.4), "{:?}", rule.rows);
        assert!(
            rules[2].rows[0].share_ok < rules[1].rows[0].share_ok,
            "{:?}",
            rules[2].rows
        );
    }

    #[test]
    fn kidnapping_trials_splice_continuous_odometry_and_recovery_shows() {
        let (stamps, gt, odom, planes) = circle(400);
        let planes = Sensor {
            planes,
            floor_probs: None,
        };
        let geom = (128usize, [0.0, 0.0], 80.0 / 128.0);
        let cfg = Config::embedded_default().unwrap();
        let floors = vec![0; gt.len()];
        let mut csv = String::new();
        let (k, curves) = kidnap(
            &cfg, &planes, geom, &stamps, &gt, &floors, &odom, 4, 3, &mut csv,
        )
        .unwrap();
        assert_eq!(k.trials, 4);
        // Every trial's frames in the CSV, numbered from its jump.
        assert_eq!(csv.lines().count(), 4 * (KIDNAP_BEFORE + KIDNAP_AFTER));
        assert!(
            csv.lines()
                .next()
                .unwrap()
                .starts_with(&format!("0,-{KIDNAP_BEFORE},"))
        );
        assert!(
            csv.lines()
                .last()
                .unwrap()
                .starts_with(&format!("3,{},", KIDNAP_AFTER - 1))
        );
        assert_eq!(curves.len(), 4);
        assert!(curves.iter().all(|c| c.len() == KIDNAP_AFTER));
        // Every jump is at least 15 m: the first frame after it is far off.
        assert!(
            curves.iter().all(|c| c[0].1 > 10.0),
            "{:?}",
            curves.iter().map(|c| c[0].1).collect::<Vec<_>>()
        );
        // With a perfect sensor and the embedded recovery weights the filter finds the new
        // pose within a few seconds (25 frames at the tuned floor of 0.5)…
        assert_eq!(k.recovered, 1.0, "{:?}", k.recovery_frames);
        assert!(k.max_frames.unwrap() <= 40, "{:?}", k.recovery_frames);
        // …and without recovery it cannot (far cells underflowed to zero).
        let mut off = cfg.clone();
        off.recovery.base_weight = 0.0;
        off.recovery.max_weight = 0.0;
        let (k_off, _) = kidnap(
            &off, &planes, geom, &stamps, &gt, &floors, &odom, 4, 3, &mut csv,
        )
        .unwrap();
        assert!(k_off.recovered < 1.0, "{:?}", k_off.recovery_frames);
    }

    #[test]
    fn the_plane_cache_gives_back_what_it_stored_under_its_key() {
        let dir = std::env::temp_dir().join(format!("dmloc-cache-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("val.m.floors");
        let rows = vec![vec![0.25f32, 0.5, 0.25], vec![0.1, 0.2, 0.7]];
        store_cached(&path, "key 1", &rows).unwrap();
        assert_eq!(load_cached(&path, "key 1", 2, 3), Some(rows));
        // Another model or frame count, or rows of another length: not these.
        assert_eq!(load_cached(&path, "key 2", 2, 3), None);
        assert_eq!(load_cached(&path, "key 1", 3, 3), None);
        assert_eq!(load_cached(&path, "key 1", 2, 4), None);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn convergence_and_nees_are_what_they_say() {
        assert_eq!(
            converged_at(&[5.0, 1.0, 1.0, 3.0, 1.0, 1.0, 1.0], 2.0, 3),
            Some(4)
        );
        assert_eq!(converged_at(&[5.0, 1.0, 1.0], 2.0, 3), None);
        let mode = |mass| {
            Some(Mode {
                pose_in_map: Pose2::new(10.0, 20.0, 0.5),
                mass,
                heading_concentration: 1.0,
                floor: 1,
            })
        };
        let s = Step {
            pose: Pose2::new(1.0, 2.0, 0.1),
            covariance: [[4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.01]],
            status: PoseStatus::Ok,
            floor: 0,
            floor_probability: 1.0,
            modes: [mode(0.9), mode(0.05), None],
            relocalisations: 0,
            relocaliser_gain_nats: f64::NAN,
            agreement_fast: 0.9,
            agreement_slow: 1.1,
            support: 0.5,
            support_average: 0.4,
            peak_share: 0.7,
            plane_floor: 0.8,
            doubt: false,
            evidence_nats: f64::NAN,
            evidence_average_nats: f64::NAN,
        };
        // (2/2)² + (1/1)² + (0.1/0.1)² = 3
        let q = nees(&Pose2::new(-1.0, 1.0, 0.0), &s).unwrap();
        assert!((q - 3.0).abs() < 1e-9, "{q}");
        // Its position part is 2 (χ²₂'s mean) and its heading part 1 (χ²₁'s): the scales
        // that calibrate them are the config's. Twice the heading error: heading part 4,
        // so the heading scale that calibrates it is four times the config's.
        let truth = [Pose2::new(-1.0, 1.0, 0.0), Pose2::new(-1.0, 1.0, -0.1)];
        let extract = ExtractParams {
            covariance_scale: 1.5,
            heading_covariance_scale: Some(0.5),
            ..ExtractParams::default()
        };
        let h = honesty(&truth[..1], std::slice::from_ref(&s), &extract);
        assert!((h.nees_position_mean - 2.0).abs() < 1e-9);
        assert!((h.nees_heading_mean - 1.0).abs() < 1e-9);
        assert!((h.calibrated_covariance_scale - 1.5).abs() < 1e-9);
        assert!((h.calibrated_heading_covariance_scale - 0.5).abs() < 1e-9);
        let h = honesty(&truth[1..], std::slice::from_ref(&s), &extract);
        assert!((h.nees_heading_mean - 4.0).abs() < 1e-9);
        assert!((h.calibrated_heading_covariance_scale - 2.0).abs() < 1e-9);
        assert!((h.calibrated_covariance_scale - 1.5).abs() < 1e-9);
        // The per-frame CSV carries the same error and NEES.
        let dir = std::env::temp_dir().join(format!("dmloc-steps-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("steps.csv");
        write_steps_csv(&path, &[7], &[Pose2::new(-1.0, 1.0, 0.0)], &[2], &[s]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        let cols: Vec<&str> = lines[0].split(',').collect();
        let row: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(cols.len(), row.len(), "one value per column");
        let at = |name: &str| row[cols.iter().position(|c| *c == name).unwrap()];
        assert_eq!(at("stamp_ns"), "7");
        assert_eq!(at("true_floor"), "2");
        assert_eq!(at("status"), "ok");
        assert_eq!(at("mode1_mass"), "0.900000");
        assert_eq!((at("mode2_x_m"), at("mode2_floor")), ("10.000", "1"));
        assert_eq!(at("mode3_x_m"), "NaN");
        assert_eq!((at("peak_share"), at("plane_floor")), ("0.7000", "0.8000"));
        assert_eq!(
            (at("cov_xx_m2"), at("cov_yaw_rad2")),
            ("4.00000", "0.010000")
        );
        assert_eq!(
            (at("cov_x_yaw_m_rad"), at("cov_y_yaw_m_rad")),
            ("0.000000", "0.000000")
        );
        assert!((at("error_m").parse::<f64>().unwrap() - 5f64.sqrt()).abs() < 1e-3);
        assert!((at("nees").parse::<f64>().unwrap() - 3.0).abs() < 1e-3);
    }
}
