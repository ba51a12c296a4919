//! `dmloc bench render`: the camera renderer's frame rate at the configured image size.

use anyhow::Result;
use clap::Args;
use dmloc_world::dataset::DatasetSpec;
use dmloc_world::{Layout, Scene};
use rayon::prelude::*;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Frames to render along trajectory 2.
    #[arg(long, default_value_t = 500, allow_hyphen_values = true,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=1_000_000))]
    frames: usize,
    /// Image width and height (default: the dataset camera's, 128 × 96), 8 to 4096 px each.
    #[arg(long, num_args = 2, value_names = ["WIDTH", "HEIGHT"], allow_hyphen_values = true,
          value_parser = clap::builder::RangedU64ValueParser::<u32>::new().range(8..=4096))]
    size: Option<Vec<u32>>,
    /// Storeys of the car park (trajectory 2 then crosses floors and ramps).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=12))]
    floors: u32,
    #[arg(long)]
    json: bool,
}

pub fn run(args: &RenderArgs) -> Result<()> {
    let mut spec = DatasetSpec::default_set().remove(1);
    if let Some(s) = &args.size {
        spec.camera.width_px = s[0];
        spec.camera.height_px = s[1];
    }
    spec.world.floors = args.floors;
    let layout = Layout::generate(&spec.world);
    let scene = Scene::new(&layout, &spec.day);
    let gt = spec.ground_truth(&scene, None)?;
    let poses: Vec<_> = gt
        .iter()
        .step_by(5)
        .cycle()
        .take(args.frames.max(1))
        .copied()
        .collect();
    let cam = &spec.camera;
    let mut buf = Vec::new();
    let t = Instant::now();
    for (k, p) in poses.iter().enumerate() {
        scene.render_at(cam, [p.x_m, p.y_m, p.z_m], p.yaw_rad, k as u64, &mut buf);
    }
    let one = poses.len() as f64 / t.elapsed().as_secs_f64();
    let t = Instant::now();
    poses
        .par_iter()
        .enumerate()
        .for_each_init(Vec::new, |b, (k, p)| {
            scene.render_at(cam, [p.x_m, p.y_m, p.z_m], p.yaw_rad, k as u64, b)
        });
    let all = poses.len() as f64 / t.elapsed().as_secs_f64();
    let threads = rayon::current_num_threads();
    if args.json {
        println!(
            "{}",
            serde_json::json!({"width_px": cam.width_px, "height_px": cam.height_px, "floors": args.floors, "frames": poses.len(),
                "frames_per_s_one_core": one, "frames_per_s_all_cores": all, "threads": threads})
        );
    } else {
        println!(
            "dmloc bench render — {} × {} px, {} frames along trajectory 2, {} floor(s)",
            cam.width_px,
            cam.height_px,
            poses.len(),
            args.floors
        );
        println!("one core:        {one:8.1} frames/s");
        println!("{threads} threads:      {all:8.1} frames/s");
    }
    Ok(())
}
