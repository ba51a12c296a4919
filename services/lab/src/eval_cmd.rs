//! `dmloc eval`: compare an estimated trajectory with the ground truth (TUM files), with
//! evo's conventions so the numbers can be checked with `evo_ape` / `evo_rpe`.

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use dmloc_eval::{Alignment, ErrorStats, EvalOptions, Evaluation, PALETTE, Rgb};
use std::path::PathBuf;

#[derive(Args, Clone, Debug)]
pub struct EvalArgs {
    /// Ground-truth trajectory (TUM: stamp tx ty tz qx qy qz qw).
    #[arg(long)]
    pub gt: PathBuf,
    /// Estimated trajectory (TUM).
    #[arg(long)]
    pub est: PathBuf,
    /// Fit the estimate to the ground truth first: none, se2 (planar: both dropped onto
    /// the ground plane) or se3 (evo -a).
    #[arg(long, value_enum, default_value_t = AlignArg::None)]
    pub align: AlignArg,
    /// Also fit a scale (evo -s), for estimates whose scale is unknown.
    #[arg(long)]
    pub correct_scale: bool,
    /// Largest stamp difference for two poses to be compared, in seconds (evo --t_max_diff).
    #[arg(long, default_value_t = 0.01)]
    pub max_diff_s: f64,
    /// RPE pose pairs are this many matched poses apart (evo_rpe --delta, unit frames).
    #[arg(long, default_value_t = 1)]
    pub rpe_delta: usize,
    /// Draw the ground truth and the aligned estimate from above into this PNG file.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum AlignArg {
    None,
    Se2,
    Se3,
}

impl From<AlignArg> for Alignment {
    fn from(a: AlignArg) -> Self {
        match a {
            AlignArg::None => Alignment::None,
            AlignArg::Se2 => Alignment::Se2,
            AlignArg::Se3 => Alignment::Se3,
        }
    }
}

pub fn run(args: &EvalArgs) -> Result<()> {
    dmloc_config::duration_s("--max-diff-s", args.max_diff_s)?;
    let gt = dmloc_eval::read_tum(&args.gt).context("reading the ground truth")?;
    let est = dmloc_eval::read_tum(&args.est).context("reading the estimate")?;
    let options = EvalOptions {
        max_diff_s: args.max_diff_s,
        alignment: args.align.into(),
        correct_scale: args.correct_scale,
        rpe_delta: args.rpe_delta,
        rpe_all_pairs: false,
    };
    let ev = dmloc_eval::evaluate(&gt, &est, &options).with_context(|| {
        format!(
            "evaluating {} against {}",
            args.est.display(),
            args.gt.display()
        )
    })?;
    if let Some(path) = &args.plot {
        // The whole of both trajectories, the estimate moved by the fitted transform:
        // poses without a partner are part of the picture too.
        let est_aligned: Vec<_> = est.iter().map(|p| ev.transform.apply_pose(p)).collect();
        // Positions the alignment pushed past what an f64 holds would be left out of the
        // picture without a word: refuse instead.
        if let Some((i, p)) = est_aligned
            .iter()
            .enumerate()
            .find(|(_, p)| !(p.t[0].is_finite() && p.t[1].is_finite()))
        {
            bail!(
                "--plot {}: the aligned estimate's pose {i} (stamp {} s) is not finite ({}, {}) m: nothing sensible to draw",
                path.display(),
                p.stamp_s,
                p.t[0],
                p.t[1]
            );
        }
        let label = file_label(&args.est);
        let title = format!("{label} vs ground truth ({})", method(&options));
        dmloc_eval::plot_trajectories(
            path,
            &[
                ("ground truth", &gt, Rgb::GROUND_TRUTH),
                (&label, &est_aligned, PALETTE[0]),
            ],
            &title,
        )
        .with_context(|| format!("--plot {}", path.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&to_json(args, &ev))?);
    } else {
        print_table(args, &ev);
    }
    Ok(())
}

fn file_label(path: &std::path::Path) -> String {
    path.file_stem().map_or_else(
        || path.display().to_string(),
        |s| s.to_string_lossy().into_owned(),
    )
}

/// The alignment as evo names it in its titles.
fn method(o: &EvalOptions) -> &'static str {
    match (o.alignment, o.correct_scale) {
        (Alignment::None, false) => "not aligned",
        (Alignment::None, true) => "scale corrected",
        (Alignment::Se2, false) => "SE(2) Umeyama alignment",
        (Alignment::Se2, true) => "Sim(2) Umeyama alignment",
        (Alignment::Se3, false) => "SE(3) Umeyama alignment",
        (Alignment::Se3, true) => "Sim(3) Umeyama alignment",
    }
}

fn print_table(args: &EvalArgs, ev: &Evaluation) {
    let o = &ev.options;
    println!(
        "{} vs {}: {} pose pairs matched ({} estimate, {} ground-truth poses, max. Δt {} s)",
        args.est.display(),
        args.gt.display(),
        ev.matched(),
        ev.est_poses,
        ev.gt_poses,
        o.max_diff_s,
    );
    let t = &ev.transform;
    println!(
        "{}: rotation {:.3}°, translation ({:.3}, {:.3}, {:.3}) m, scale {:.6}",
        method(o),
        t.rotation_angle_deg(),
        t.translation.x,
        t.translation.y,
        t.translation.z,
        t.scale,
    );
    println!();
    let rpe_head = format!("RPE (m, Δ {} f)", o.rpe_delta);
    println!(
        "{:>8}  {:>14}  {:>14}  {:>16}",
        "", "APE (m)", "heading (°)", rpe_head
    );
    type Stat = fn(&ErrorStats) -> f64;
    let rows: [(&str, Stat); 7] = [
        ("max", |s| s.max),
        ("mean", |s| s.mean),
        ("median", |s| s.median),
        ("min", |s| s.min),
        ("rmse", |s| s.rmse),
        ("sse", |s| s.sse),
        ("std", |s| s.std),
    ];
    for (name, get) in rows {
        let rpe = ev
            .rpe
            .as_ref()
            .map_or_else(|| "-".to_string(), |s| format!("{:.6}", get(s)));
        println!(
            "{name:>8}  {:>14.6}  {:>14.6}  {rpe:>16}",
            get(&ev.ape),
            get(&ev.heading)
        );
    }
    let rpe_count = ev.rpe.as_ref().map_or(0, |s| s.count);
    println!(
        "{:>8}  {:>14}  {:>14}  {:>16}",
        "count", ev.ape.count, ev.heading.count, rpe_count
    );
    if let Some(p) = &args.plot {
        println!("\nplot: {}", p.display());
    }
}

fn to_json(args: &EvalArgs, ev: &Evaluation) -> serde_json::Value {
    let t = &ev.transform;
    let r = &t.rotation;
    serde_json::json!({
        "gt": args.gt.display().to_string(),
        "est": args.est.display().to_string(),
        "gt_poses": ev.gt_poses,
        "est_poses": ev.est_poses,
        "matched": ev.matched(),
        "options": ev.options,
        "alignment": {
            "method": method(&ev.options),
            "rotation": [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ],
            "translation_m": [t.translation.x, t.translation.y, t.translation.z],
            "scale": t.scale,
        },
        "ape_m": ev.ape,
        "heading_deg": ev.heading,
        "rpe_m": ev.rpe,
        "plot": args.plot.as_ref().map(|p| p.display().to_string()),
    })
}
