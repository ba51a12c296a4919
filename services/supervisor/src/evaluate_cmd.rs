//! `dmloc evaluate`: the paper's comparison offline — raw odometry, PoseNet, heatmap only
//! (H) and heatmap + odometry (H+O, the Markov filter) on the test trajectories, with
//! plots. Deterministic: no processes, the CPU backend.

use crate::ConfigArg;
use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use clap::Args;
use dmloc_eval::plot::{PALETTE, Rgb, plot_trajectories};
use dmloc_eval::{ErrorStats, EvalOptions, TumPose, evaluate, nearest, write_tum};
use dmloc_grid::{CpuBackend, Localiser, MarkovFilter, PlaneView, Pose2};
use dmloc_heatmap::data::Frames;
use dmloc_heatmap::target::gaussian_target;
use dmloc_heatmap::{PoseRegressor, SensorModel};
use dmloc_world::dataset::Dataset;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct EvaluateArgs {
    /// The dataset root written by `dmloc simulate` (holds traj1, traj2, …).
    #[arg(long, default_value = "data")]
    data: PathBuf,
    /// Trajectories to evaluate, comma separated.
    #[arg(long, default_value = "2,3", value_delimiter = ',')]
    traj: Vec<u32>,
    #[arg(long, default_value = "models/heatmap.safetensors")]
    heatmap: PathBuf,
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
}

/// One method's row of the comparison table (also `dmloc demo`'s).
#[derive(Serialize)]
pub(crate) struct Row {
    pub method: String,
    pub rmse_m: f64,
    pub mean_m: f64,
    pub median_m: f64,
    pub std_m: f64,
    pub max_m: f64,
    pub frames: usize,
}

#[derive(Serialize)]
struct TrajReport {
    trajectory: u32,
    rows: Vec<Row>,
    plot: String,
}

/// The table as the paper prints it: one line per method.
pub(crate) fn print_rows(rows: &[Row]) {
    println!(
        "{:<28} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "method", "RMSE", "mean", "median", "std", "max"
    );
    for r in rows {
        println!(
            "{:<28} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
            r.method, r.rmse_m, r.mean_m, r.median_m, r.std_m, r.max_m
        );
    }
}

pub(crate) fn row(name: &str, s: &ErrorStats) -> Row {
    Row {
        method: name.into(),
        rmse_m: s.rmse,
        mean_m: s.mean,
        median_m: s.median,
        std_m: s.std,
        max_m: s.max,
        frames: s.count,
    }
}

/// The pose list nearest each stamp (both sorted), re-stamped; empty if `poses` is.
pub(crate) fn at_stamps(poses: &[TumPose], stamps: &[u64]) -> Vec<TumPose> {
    stamps
        .iter()
        .filter_map(|&s| {
            nearest(poses, s).map(|p| {
                let (x, y, yaw) = p.to_planar();
                TumPose::from_planar(s, x, y, yaw)
            })
        })
        .collect()
}

/// Frames in batches through a network, so inference is not one image at a time.
fn batches(frames: &Frames, size: usize) -> impl Iterator<Item = Result<Tensor>> + '_ {
    let [w, h] = frames.input;
    let per = 3 * w * h;
    (0..frames.len()).step_by(size).map(move |start| {
        let end = (start + size).min(frames.len());
        let data = frames.pixels[start * per..end * per].to_vec();
        Ok(Tensor::from_vec(
            data,
            (end - start, 3, h, w),
            &Device::Cpu,
        )?)
    })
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
) -> Result<()> {
    let m = model.heatmap_size();
    let side = 128usize;
    let (iw, ih) = image::image_dimensions(&ds.frames[0].path)?;
    let w = iw as usize + 2 * side + 8;
    let h = picks.len() * (side.max(ih as usize) + 4);
    let mut sheet = image::RgbImage::from_pixel(w as u32, h as u32, image::Rgb([255, 255, 255]));
    for (r, &k) in picks.iter().enumerate() {
        let oy = (r * (side.max(ih as usize) + 4)) as u32;
        let rgb = ds.load_frame(k, iw, ih)?;
        for y in 0..ih {
            for x in 0..iw {
                let i = ((y * iw + x) * 3) as usize;
                sheet.put_pixel(x, oy + y, image::Rgb([rgb[i], rgb[i + 1], rgb[i + 2]]));
            }
        }
        let (gx, gy, _) = frames.poses[k];
        let target = gaussian_target(&model.card.map, m, gx, gy, model.card.model.target_sigma_m);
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

fn stats(gt: &[TumPose], est: &[TumPose]) -> Result<ErrorStats> {
    Ok(evaluate(
        gt,
        est,
        &EvalOptions {
            max_diff_s: 0.001,
            ..EvalOptions::default()
        },
    )?
    .ape)
}

pub fn run(args: &EvaluateArgs) -> Result<()> {
    let (cfg, _) = args.config.load()?;
    let map = dmloc_inference::map_frame(&cfg);
    // The heatmap model as the inference process loads it, from --heatmap.
    let mut model_cfg = cfg.clone();
    model_cfg.model.path = args.heatmap.clone();
    let heatmap = dmloc_inference::load_model(&model_cfg)?;
    let posenet = PoseRegressor::load(&args.posenet, Some(&map))?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let m = heatmap.heatmap_size();
    let mut reports = Vec::new();
    for &t in &args.traj {
        let dir = args.data.join(format!("traj{t}"));
        let ds = Dataset::open(&dir).with_context(|| format!("trajectory {t}"))?;
        let frames = Frames::load(&dir, heatmap.card.model.input, args.frames)?;
        if frames.is_empty() {
            bail!("{}: no frames", dir.display());
        }
        eprintln!("trajectory {t}: {} frames", frames.len());
        let stamps = &frames.stamps_ns;
        let gt: Vec<TumPose> = stamps
            .iter()
            .zip(&frames.poses)
            .map(|(&s, p)| TumPose::from_planar(s, p.0, p.1, p.2))
            .collect();
        let odom_all: Vec<TumPose> = ds.odometry.clone();
        let odom = at_stamps(&odom_all, stamps);
        // The sensor model, in batches.
        let mut planes = Vec::with_capacity(frames.len());
        for x in batches(&frames, 32) {
            planes.extend(heatmap.planes_from_input(&x?)?);
        }
        let pn_frames;
        let pn_src = if posenet.card.model.input == heatmap.card.model.input {
            &frames
        } else {
            pn_frames = Frames::load(&dir, posenet.card.model.input, args.frames)?;
            &pn_frames
        };
        let mut posenet_poses = Vec::with_capacity(frames.len());
        for x in batches(pn_src, 64) {
            posenet_poses.extend(posenet.poses_from_input(&x?)?);
        }
        let posenet_est: Vec<TumPose> = stamps
            .iter()
            .zip(&posenet_poses)
            .map(|(&s, p)| TumPose::from_planar(s, p.0, p.1, p.2))
            .collect();
        // H: the plane's dominant mode.
        let h_est: Vec<TumPose> = stamps
            .iter()
            .zip(&planes)
            .map(|(&s, p)| {
                let (k, _) = p
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .unwrap_or((0, &0.0));
                let (x, y) = map.cell_centre(m, (k % m) as f64, (k / m) as f64);
                TumPose::from_planar(s, x, y, 0.0)
            })
            .collect();
        // H+O: the Markov filter fed with every odometry reading and every plane, through
        // the same sequencing the markov-grid process uses.
        let run_filter = |known_start: bool| -> Result<Vec<TumPose>> {
            let params = cfg.filter_params();
            let f = MarkovFilter::new(params, Box::new(CpuBackend::new(params.geometry)?))?;
            let mut loc = Localiser::new(f);
            if known_start {
                let (x, y, yaw) = gt[0].to_planar();
                loc.set_pose(Pose2::new(x, y, yaw), cfg.grid.initial_covariance())?;
            } else {
                loc.relocalise()?;
            }
            let mut out = Vec::with_capacity(stamps.len());
            let mut j = 0usize;
            for (k, &s) in stamps.iter().enumerate() {
                while j < odom_all.len() && odom_all[j].stamp_ns() <= s {
                    let (x, y, yaw) = odom_all[j].to_planar();
                    if let Err(r) = loc.push_odometry(odom_all[j].stamp_ns(), Pose2::new(x, y, yaw))
                    {
                        bail!("odometry reading {j} of trajectory {t}: {r:?}");
                    }
                    j += 1;
                }
                let plane = PlaneView {
                    width: m,
                    height: m,
                    origin_x_m: map.origin_m[0],
                    origin_y_m: map.origin_m[1],
                    cell_m: map.extent_m[0] / m as f64,
                    data: &planes[k],
                };
                let e = match loc.apply_plane(s, &plane)? {
                    Ok(applied) => applied.estimate,
                    Err(r) => bail!("frame {k} of trajectory {t}: {r:?}"),
                };
                out.push(TumPose::from_planar(
                    s,
                    e.pose_in_map.x_m,
                    e.pose_in_map.y_m,
                    e.pose_in_map.yaw_rad,
                ));
            }
            Ok(out)
        };
        let ho = run_filter(true)?;
        let ho_global = run_filter(false)?;
        for (name, series) in [
            ("odometry", &odom),
            ("posenet", &posenet_est),
            ("heatmap", &h_est),
            ("ho", &ho),
            ("ho_unknown_start", &ho_global),
        ] {
            write_tum(args.out.join(format!("traj{t}_{name}.tum")), series)?;
        }
        let rows = vec![
            row("Raw odometry", &stats(&gt, &odom)?),
            row("PoseNet", &stats(&gt, &posenet_est)?),
            row("Heatmap only (H)", &stats(&gt, &h_est)?),
            row("Heatmap + odometry (H+O)", &stats(&gt, &ho)?),
            row("H+O, unknown start", &stats(&gt, &ho_global)?),
        ];
        let plot = args.out.join(format!("traj{t}_trajectories.png"));
        plot_trajectories(
            &plot,
            &[
                ("ground truth", &gt, Rgb::GROUND_TRUTH),
                ("raw odometry", &odom, PALETTE[1]),
                ("PoseNet", &posenet_est, PALETTE[2]),
                ("H", &h_est, PALETTE[3]),
                ("H+O", &ho, PALETTE[0]),
            ],
            &format!("trajectory {t}: estimates over ground truth"),
        )?;
        if reports.is_empty() {
            let n = frames.len();
            let picks: Vec<usize> = (0..4).map(|k| (k * n / 4 + n / 8).min(n - 1)).collect();
            heatmap_examples(
                &args.out.join("heatmap_examples.png"),
                &ds,
                &frames,
                &planes,
                &heatmap,
                &picks,
            )?;
        }
        reports.push(TrajReport {
            trajectory: t,
            rows,
            plot: plot.display().to_string(),
        });
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({ "trajectories": reports }))?
        );
    } else {
        for r in &reports {
            println!(
                "\ntrajectory {} — position error (m), per frame, not aligned",
                r.trajectory
            );
            print_rows(&r.rows);
            println!("plot: {}", r.plot);
        }
        println!(
            "heatmap examples: {}",
            args.out.join("heatmap_examples.png").display()
        );
    }
    Ok(())
}
