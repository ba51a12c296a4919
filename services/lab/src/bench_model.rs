//! `dmloc bench model`: batch-1 latency of the sensor model, the rig's (per frame set, one
//! plane per floor) and PoseNet; the sensor models also through the network's own forward,
//! the reference their inference forward is tested against.

use anyhow::Result;
use clap::Args;
use dmloc_heatmap::{PoseRegressor, SensorModel};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct ModelArgs {
    #[arg(long, default_value = "models/heatmap.safetensors")]
    heatmap: PathBuf,
    #[arg(long, default_value = "models/posenet.safetensors")]
    posenet: PathBuf,
    /// The rig's model (per frame set); skipped when the file is missing.
    #[arg(long, default_value = "models/heatmap_rig.safetensors")]
    rig_heatmap: PathBuf,
    #[arg(long, default_value_t = 50, allow_hyphen_values = true,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=100_000))]
    iters: usize,
    #[arg(long)]
    json: bool,
}

fn time(iters: usize, mut f: impl FnMut() -> Result<()>) -> Result<(f64, f64)> {
    for _ in 0..3 {
        f()?;
    }
    let mut ms = Vec::with_capacity(iters);
    for _ in 0..iters.max(1) {
        let t = Instant::now();
        f()?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    Ok((ms[ms.len() / 2], ms[(ms.len() * 9 / 10).min(ms.len() - 1)]))
}

pub fn run(args: &ModelArgs) -> Result<()> {
    let heatmap = SensorModel::load(&args.heatmap, None)?;
    let posenet = PoseRegressor::load(&args.posenet, None)?;
    // A camera frame at the dataset size; the model resamples it to its input.
    let (w, h) = (128usize, 96usize);
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37) % 251) as u8).collect();
    let (hm_med, hm_p90) = time(args.iters, || {
        heatmap.plane(&rgb, w, h).map(|_| ()).map_err(Into::into)
    })?;
    // The same through the network's own forward (the reference the inference forward is
    // tested against), in this run: the speed-up is this ratio.
    let reference = |model: &SensorModel, views: &[(&[u8], usize, usize)]| -> Result<()> {
        let x = model.input_batch(views)?;
        model.reference_outputs_from_input(&x)?;
        Ok(())
    };
    let (hm_ref, _) = time(args.iters, || reference(&heatmap, &[(&rgb, w, h)]))?;
    let (pn_med, pn_p90) = time(args.iters, || {
        posenet.pose(&rgb, w, h).map(|_| ()).map_err(Into::into)
    })?;
    let rig = if args.rig_heatmap.is_file() {
        let model = SensorModel::load(&args.rig_heatmap, None)?;
        let set: Vec<(&[u8], usize, usize)> = (0..model.cameras())
            .map(|_| (rgb.as_slice(), w, h))
            .collect();
        let (med, p90) = time(args.iters, || {
            model.floor_planes(&set).map(|_| ()).map_err(Into::into)
        })?;
        let (med_ref, _) = time(args.iters, || reference(&model, &set))?;
        Some((model, med, p90, med_ref))
    } else {
        None
    };
    let threads = rayon::current_num_threads();
    if args.json {
        println!(
            "{}",
            serde_json::json!({"threads": threads, "image": [w, h],
                "heatmap": {"input": heatmap.card.model.input, "heatmap_size": heatmap.heatmap_size(), "median_ms": hm_med, "p90_ms": hm_p90, "reference_median_ms": hm_ref},
                "posenet": {"input": posenet.card.model.input, "median_ms": pn_med, "p90_ms": pn_p90},
                "rig": rig.as_ref().map(|(m, med, p90, med_ref)| serde_json::json!({
                    "cameras": m.cameras(), "floors": m.floors(), "input": m.card.model.input,
                    "heatmap_size": m.heatmap_size(), "median_ms": med, "p90_ms": p90,
                    "reference_median_ms": med_ref}))})
        );
    } else {
        println!("dmloc bench model — batch 1, {w} × {h} RGB frame, {threads} threads");
        println!(
            "{:<44} {:>10} {:>10} {:>14}",
            "model", "median ms", "p90 ms", "reference ms"
        );
        let [iw, ih] = heatmap.card.model.input;
        let m = heatmap.heatmap_size();
        println!(
            "{:<44} {:>10.2} {:>10.2} {:>14}",
            format!("heatmap regressor ({iw}×{ih} → {m}×{m} plane)"),
            hm_med,
            hm_p90,
            format!("{hm_ref:.2} ({:.2} ×)", hm_ref / hm_med)
        );
        if let Some((m, med, p90, med_ref)) = &rig {
            let [iw, ih] = m.card.model.input;
            println!(
                "{:<44} {:>10.2} {:>10.2} {:>14}",
                format!(
                    "rig: {} views {iw}×{ih} → {} planes, per set",
                    m.cameras(),
                    m.floors()
                ),
                med,
                p90,
                format!("{med_ref:.2} ({:.2} ×)", med_ref / med)
            );
        }
        println!("{:<44} {:>10.2} {:>10.2}", "PoseNet", pn_med, pn_p90);
        println!(
            "reference: the same through the network's own forward (batch norms unfolded), \
             this run; × is its time over the inference forward's"
        );
    }
    Ok(())
}
