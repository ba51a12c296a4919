//! `dmloc calibrate`: fits the sensor plane's calibration on held-out days and writes it
//! into the model card, so inference publishes a likelihood rather than a score.

use anyhow::{Context, Result, bail};
use clap::Args;
use dmloc_heatmap::calibrate::{Calibration, fit, fit_floor};
use dmloc_heatmap::data::Frames;
use dmloc_heatmap::{ModelCard, SensorModel};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// The heatmap model (safetensors; its card beside it is updated).
    #[arg(long, default_value = "models/heatmap.safetensors")]
    model: PathBuf,
    /// Held-out data: days the model was not trained on (e.g. data/val).
    #[arg(long)]
    data: PathBuf,
    /// Calibrate on this one camera of a rig's sets (its name in frames.csv), for a
    /// one-camera model of the rig's drive.
    #[arg(long)]
    camera: Option<String>,
    /// Use every N-th frame.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=1000))]
    stride: u64,
}

pub fn run(args: &CalibrateArgs) -> Result<()> {
    let mut model = SensorModel::load(&args.model, None)?;
    // Fit on the raw score, whatever the card held before.
    model.card.calibration = None;
    let m = model.heatmap_size();
    let views = match &args.camera {
        None => None,
        Some(name) => {
            let ds = dmloc_world::dataset::Dataset::open(&args.data)
                .with_context(|| format!("opening {}", args.data.display()))?;
            Some(vec![ds.camera_index(name).context("--camera")?])
        }
    };
    let frames = Frames::load_views(&args.data, model.card.model.input, 0, views.as_deref())
        .with_context(|| format!("loading {}", args.data.display()))?;
    if frames.cameras != model.cameras() {
        bail!(
            "{}: frame sets of {} camera(s), the model takes {}",
            args.data.display(),
            frames.cameras,
            model.cameras()
        );
    }
    let idx: Vec<usize> = (0..frames.len()).step_by(args.stride as usize).collect();
    if idx.is_empty() {
        bail!("{}: no frames", args.data.display());
    }
    let [w, h] = frames.input;
    let per = frames.cameras * 3 * w * h;
    let mut planes = Vec::with_capacity(idx.len());
    // ln p(floor): softmax(ln p / T) is softmax(logits / T), so the fit needs no logits.
    let mut floor_logits = Vec::new();
    let mut floor_truths = Vec::new();
    let mut cells = Vec::with_capacity(idx.len());
    let map = model.card.map;
    for chunk in idx.chunks(32) {
        let mut data = Vec::with_capacity(chunk.len() * per);
        for &i in chunk {
            data.extend_from_slice(frames.frame(i));
        }
        let x = candle_core::Tensor::from_vec(
            data,
            (chunk.len() * frames.cameras, 3, h, w),
            &candle_core::Device::Cpu,
        )?;
        let (p, floors) = model.outputs_from_input(&x)?;
        planes.extend(p);
        if let Some(fp) = floors {
            for (row, &i) in fp.into_iter().zip(chunk) {
                floor_logits.push(row.iter().map(|v| v.max(1e-30).ln()).collect());
                floor_truths.push(frames.floors[i]);
            }
        }
        for &i in chunk {
            let p = frames.poses[i];
            let (u, v) = map.to_cell(m, p.x_m, p.y_m);
            let (u, v) = (u.round(), v.round());
            cells.push(
                if u >= 0.0 && v >= 0.0 && (u as usize) < m && (v as usize) < m {
                    v as usize * m + u as usize
                } else {
                    usize::MAX
                },
            );
        }
        eprint!("\rcalibrate: {} / {} frames", planes.len(), idx.len());
    }
    eprintln!();
    let (exponent, epsilon, raw, gain) = fit(&planes, &cells);
    let floor_fit = (!floor_logits.is_empty()).then(|| fit_floor(&floor_logits, &floor_truths));
    let calibration = Calibration {
        exponent,
        epsilon,
        raw_gain_nats: raw,
        gain_nats: gain,
        data: args.data.display().to_string(),
        frames: idx.len(),
        command: format!(
            "dmloc calibrate --model {} --data {} --stride {}{}",
            args.model.display(),
            args.data.display(),
            args.stride,
            args.camera
                .as_ref()
                .map_or(String::new(), |c| format!(" --camera {c}"))
        ),
        floor_temperature: floor_fit.map_or(1.0, |f| f.0),
        floor_mix: floor_fit.map_or(0.0, |f| f.1),
        floor_log_prob: floor_fit.map(|f| f.3),
    };
    let mut card = ModelCard::load(&args.model)?;
    card.calibration = Some(calibration);
    card.save(&args.model)?;
    println!(
        "{}: l = (p + {epsilon})^{exponent}; log-likelihood of the true cell over a uniform plane {raw:.2} → {gain:.2} nats ({} frames of {})",
        args.model.display(),
        idx.len(),
        args.data.display()
    );
    if let Some((t, mix, raw, cal)) = floor_fit {
        println!(
            "floor head: temperature {t}, even share {mix}; mean ln p(true floor) {raw:.3} → {cal:.3}"
        );
    }
    Ok(())
}
