//! `dmloc bench grid`: timings of the Markov grid at the configured size.

use anyhow::Result;
use clap::Args;
use dmloc_grid::motion::{StackedKernel, apply_dense, apply_separable};
use dmloc_grid::{
    CellRect, FilterParams, Floors, GridGeometry, Kernel1d, MarkovFilter, MotionStep,
    OdometryDelta, PlaneView, Pose2, Ramp, Uphill,
};
use dmloc_grid_wgpu::{BackendChoice, GpuContext, device_type_name, open_volumes};
use dmloc_supervisor::ConfigArg;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct GridArgs {
    #[command(flatten)]
    config: ConfigArg,
    /// Backend to measure (default: the config's `grid.backend`).
    #[arg(long, value_parser = ["auto", "cpu", "wgpu"])]
    backend: Option<String>,
    /// Timed repetitions per row (after two warm-up runs).
    #[arg(long, default_value_t = 30, allow_hyphen_values = true,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=100_000))]
    iters: usize,
    /// Also time the full cycle on 1..=N floors (one volume each, a ramp between
    /// consecutive floors), to show the cost per floor.
    #[arg(long, default_value_t = 1,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=16))]
    floors: usize,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

/// The full cycle on several floors.
#[derive(Serialize)]
struct FloorRow {
    floors: usize,
    ramps: usize,
    cycle_median_ms: f64,
    /// This cycle ÷ the one-floor cycle.
    ratio: f64,
}

#[derive(Serialize)]
struct Row {
    name: String,
    median_ms: f64,
    p90_ms: f64,
}

#[derive(Serialize)]
struct Report {
    config: String,
    backend: String,
    /// The wgpu adapter the rows ran on (null for the CPU backend).
    adapter: Option<Adapter>,
    threads: usize,
    volume: [usize; 3],
    volume_mib: f64,
    motion: String,
    rows: Vec<Row>,
    /// Whether `correct` also reads the pose (so `extract` returns the pose it read).
    pose_read_at_correct: bool,
    dense_vs_separable: DenseComparison,
    memory: Memory,
    /// `--floors`: the full cycle per number of floors.
    floors: Vec<FloorRow>,
}

#[derive(Serialize)]
struct Adapter {
    name: String,
    device_type: String,
    api: String,
    driver: String,
}

impl Adapter {
    fn of(ctx: &GpuContext) -> Self {
        let i = ctx.info();
        Self {
            name: i.name.clone(),
            device_type: device_type_name(i.device_type).into(),
            api: format!("{:?}", i.backend),
            driver: format!("{} {}", i.driver, i.driver_info).trim().to_string(),
        }
    }
}

#[derive(Serialize)]
struct DenseComparison {
    volume: [usize; 3],
    stacked_kernel: [usize; 3],
    dense_median_ms: f64,
    separable_median_ms: f64,
    ratio: f64,
    dense_multiply_adds: usize,
    max_abs_diff: f32,
}

#[derive(Serialize)]
struct Memory {
    copy_gb_per_s: f64,
    /// One read + write of the volume at that bandwidth.
    volume_pass_ms: f64,
    /// Full cycle ÷ one volume pass.
    cycle_in_passes: f64,
}

/// Median and p90 of `iters` timed calls of `f` (after two untimed ones).
fn time<F: FnMut()>(iters: usize, f: F) -> (f64, f64) {
    let mut ms = samples(iters, f);
    ms.sort_by(f64::total_cmp);
    (ms[ms.len() / 2], ms[(ms.len() * 9 / 10).min(ms.len() - 1)])
}

/// `iters` (at least 1) timed calls of `f` in ms, after two untimed ones (warm caches).
fn samples<F: FnMut()>(iters: usize, mut f: F) -> Vec<f64> {
    for _ in 0..2 {
        f();
    }
    (0..iters.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect()
}

/// A plane with a few bumps, as the sensor model produces, at 64 × 64 over the map.
fn synthetic_plane(geom: &GridGeometry) -> Vec<f32> {
    let m = 64usize;
    (0..m * m)
        .map(|i| {
            let (x, y) = ((i % m) as f32 / m as f32, (i / m) as f32 / m as f32);
            let bump = |cx: f32, cy: f32| (-((x - cx).powi(2) + (y - cy).powi(2)) * 200.0).exp();
            0.05 + bump(0.5, 0.5)
                + 0.6 * bump(0.2, 0.7)
                + 0.4 * bump(0.8, 0.3)
                + 0.0 * geom.cell_m as f32
        })
        .collect()
}

/// Measured host memory bandwidth: parallel copies of a 256 MiB buffer (beyond any cache).
fn copy_bandwidth_gb_s() -> f64 {
    let n = 64 << 20; // f32s
    let src = vec![1.0f32; n];
    let mut dst = vec![0.0f32; n];
    let (med, _) = time(5, || {
        dst.par_chunks_mut(1 << 16)
            .zip(src.par_chunks(1 << 16))
            .for_each(|(d, s)| d.copy_from_slice(s));
    });
    std::hint::black_box(&dst);
    // A copy reads and writes every byte.
    (2 * n * 4) as f64 / (med * 1e-3) / 1e9
}

pub fn grid(args: &GridArgs) -> Result<()> {
    let (cfg, origin) = args.config.load()?;
    let backend = match args.backend.as_deref() {
        Some("cpu") => BackendChoice::Cpu,
        Some("wgpu") => BackendChoice::Wgpu,
        Some(_) => BackendChoice::Auto,
        None => cfg.grid.backend,
    };
    let params: FilterParams = cfg.filter_params();
    let geom = params.geometry;
    // As the daemon runs it: with the relocaliser's second belief when the config has one.
    let (volumes, gpu) = open_volumes(backend, &params, params.volumes_for(1))?;
    let mut filter = MarkovFilter::with_floors(params, volumes, Floors::single())?;
    let backend_name = filter.backend_name();
    // GPU passes are queued, not run, when a call returns: a timer must wait for them.
    let sync = || gpu.as_ref().map_or(Ok(()), GpuContext::wait);
    let (w_m, h_m) = geom.extent_m();
    let centre = Pose2::new(
        geom.origin_x_m + 0.5 * w_m,
        geom.origin_y_m + 0.5 * h_m,
        0.3,
    );
    filter.init_gaussian(centre, [[4.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 0.5]])?;
    let plane_data = synthetic_plane(&geom);
    let plane = PlaneView::covering(&geom, 64, 64, &plane_data);
    filter.correct(&plane)?;
    // One camera frame at 10 Hz of a car at 3 m/s turning gently.
    let delta = OdometryDelta {
        rot1_rad: 0.01,
        trans_m: 0.3,
        rot2_rad: 0.025,
    };
    let motion = "0.3 m forward, 2° turn (one 10 Hz frame at 3 m/s)".to_string();

    let mut rows = Vec::new();
    let mut row = |name: &str, (median_ms, p90_ms): (f64, f64)| {
        rows.push(Row {
            name: name.into(),
            median_ms,
            p90_ms,
        });
        median_ms
    };
    let mut err = None;
    let mut check = |r: Result<(), dmloc_grid::GridError>| {
        if let Err(e) = r {
            err.get_or_insert(e);
        }
    };
    row(
        "predict (separable)",
        time(args.iters, || {
            check(filter.predict(&delta));
            check(filter.apply_motion().map(|_| ()));
            check(sync());
        }),
    );
    // A backend that reads the pose floor by floor does it in the sensor update, while
    // the volume is in cache; the pose asked for after it is then the one already read.
    let pose_read_at_correct = filter.reads_pose_on_correct();
    row(
        "correct",
        time(args.iters, || check(filter.correct(&plane).map(|_| ()))),
    );
    row(
        "extract",
        time(args.iters, || check(filter.extract().map(|_| ()))),
    );
    let cycle_ms = row(
        "full cycle",
        time(args.iters, || {
            check(filter.predict(&delta));
            check(filter.correct(&plane).map(|_| ()));
            check(filter.extract().map(|_| ()));
        }),
    );
    if let Some(e) = err {
        return Err(e.into());
    }
    let floors = floor_rows(backend, &params, args.floors, args.iters)?;
    let dense = dense_comparison(&cfg.filter_params(), args.iters.min(5));
    let bw = copy_bandwidth_gb_s();
    let pass_ms = (2 * geom.volume_bytes()) as f64 / (bw * 1e9) * 1e3;
    let report = Report {
        config: origin,
        backend: backend_name.into(),
        adapter: gpu.as_ref().map(Adapter::of),
        threads: rayon::current_num_threads(),
        volume: [geom.ntheta, geom.ny, geom.nx],
        volume_mib: geom.volume_bytes() as f64 / (1 << 20) as f64,
        motion,
        rows,
        pose_read_at_correct,
        dense_vs_separable: dense,
        memory: Memory {
            copy_gb_per_s: bw,
            volume_pass_ms: pass_ms,
            cycle_in_passes: cycle_ms / pass_ms,
        },
        floors,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    Ok(())
}

/// Ramps between consecutive floors of a bench grid: a fifth of the map long in x, an
/// eighth wide, at alternating sides (as a car park's ramps alternate ends).
fn bench_ramps(geom: &GridGeometry, floors: usize) -> Vec<Ramp> {
    let (x0, x1) = (geom.nx * 2 / 5, geom.nx * 3 / 5);
    let band = (geom.ny / 8).max(1);
    (0..floors.saturating_sub(1))
        .map(|k| Ramp {
            lower: k,
            region: if k % 2 == 0 {
                CellRect {
                    ix0: x0,
                    ix1: x1,
                    iy0: 0,
                    iy1: band,
                }
            } else {
                CellRect {
                    ix0: x0,
                    ix1: x1,
                    iy0: geom.ny - band,
                    iy1: geom.ny,
                }
            },
            uphill: if k % 2 == 0 {
                Uphill::PlusX
            } else {
                Uphill::MinusX
            },
        })
        .collect()
}

/// The full cycle (predict, correct with a plane per floor, extract) on 1 and on
/// `max_floors` floors (every count in between up to 4). The counts take turns in blocks
/// of iterations (each block after two untimed cycles, so its volumes are warm as in a
/// run of its own): a machine whose speed drifts during the run slows every count alike,
/// and the ratio to one floor keeps less of the drift than counts timed one after another.
fn floor_rows(
    backend: BackendChoice,
    params: &FilterParams,
    max_floors: usize,
    iters: usize,
) -> Result<Vec<FloorRow>> {
    const BLOCKS: usize = 10;
    if max_floors < 2 {
        return Ok(Vec::new());
    }
    let geom = params.geometry;
    let plane_data = synthetic_plane(&geom);
    let plane = PlaneView::covering(&geom, 64, 64, &plane_data);
    let delta = OdometryDelta {
        rot1_rad: 0.01,
        trans_m: 0.3,
        rot2_rad: 0.025,
    };
    let (w_m, h_m) = geom.extent_m();
    let centre = Pose2::new(
        geom.origin_x_m + 0.5 * w_m,
        geom.origin_y_m + 0.5 * h_m,
        0.3,
    );
    let counts: Vec<usize> = (1..=max_floors)
        .filter(|&f| f <= 4 || f == max_floors)
        .collect();
    struct Setup {
        floors: usize,
        ramps: usize,
        filter: MarkovFilter,
        gpu: Option<GpuContext>,
        ms: Vec<f64>,
    }
    let mut setups = Vec::with_capacity(counts.len());
    for n in counts {
        // As the daemon opens them: every floor's volume on one GPU context.
        let (volumes, gpu) = open_volumes(backend, params, params.volumes_for(n))?;
        let ramps = bench_ramps(&geom, n);
        let nramps = ramps.len();
        let mut filter = MarkovFilter::with_floors(*params, volumes, Floors { count: n, ramps })?;
        filter.init_gaussian(centre, [[4.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 0.5]])?;
        setups.push(Setup {
            floors: n,
            ramps: nramps,
            filter,
            gpu,
            ms: Vec::with_capacity(iters),
        });
    }
    let per_block = iters.max(1).div_ceil(BLOCKS);
    let mut err = None;
    for _ in 0..BLOCKS {
        for s in &mut setups {
            let planes = vec![plane; s.floors];
            let block = samples(per_block, || {
                let r = s
                    .filter
                    .predict(&delta)
                    .and_then(|()| s.filter.correct_floors(&planes).map(|_| ()))
                    .and_then(|()| s.filter.extract().map(|_| ()))
                    .and_then(|()| s.gpu.as_ref().map_or(Ok(()), GpuContext::wait));
                if let Err(e) = r {
                    err.get_or_insert(e);
                }
            });
            s.ms.extend(block);
        }
        if let Some(e) = err {
            return Err(e.into());
        }
    }
    let mut rows: Vec<FloorRow> = Vec::new();
    for s in &mut setups {
        s.ms.sort_by(f64::total_cmp);
        let median = s.ms[s.ms.len() / 2];
        let one = rows.first().map_or(median, |r| r.cycle_median_ms);
        rows.push(FloorRow {
            floors: s.floors,
            ramps: s.ramps,
            cycle_median_ms: median,
            ratio: median / one,
        });
    }
    Ok(rows)
}

/// Dense (the paper's single stacked-kernel convolution) against the separable form at a
/// small size, with every per-channel kernel at the configured maximum size.
fn dense_comparison(params: &FilterParams, iters: usize) -> DenseComparison {
    let g = GridGeometry {
        nx: 48,
        ny: 48,
        ntheta: params.geometry.ntheta.min(16),
        ..params.geometry
    };
    let k = params.kernel;
    let (rt, ry, rx) = ((k.theta / 2).min((g.ntheta - 1) / 2), k.y / 2, k.x / 2);
    // Gaussians that fill the kernel (σ = radius / 4) around a shift of one cell.
    let mut step = MotionStep::identity(g.ntheta);
    for c in 0..g.ntheta {
        step.kernel_x[c] =
            Kernel1d::gaussian(rx.saturating_sub(1) as f64 / 4.0, rx.saturating_sub(1));
        step.kernel_y[c] =
            Kernel1d::gaussian(ry.saturating_sub(1) as f64 / 4.0, ry.saturating_sub(1));
        step.shift_x[c] = 1;
        step.shift_y[c] = -1;
    }
    step.kernel_theta = Kernel1d::gaussian(
        rt.saturating_sub(1).max(1) as f64 / 4.0,
        rt.saturating_sub(1).max(1),
    );
    step.shift_theta = 1;
    let src: Vec<f32> = (0..g.len())
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
        .collect();
    let stacked = StackedKernel::build(&step);
    let mut out = Vec::new();
    let (dense_ms, _) = time(iters, || out = apply_dense(&g, &step, &src, 1.0));
    let mut v = src.clone();
    let mut tmp = vec![0.0; g.len()];
    let (sep_ms, _) = time(iters * 20, || {
        v.copy_from_slice(&src);
        apply_separable(&g, &step, &mut v, &mut tmp, 1.0);
    });
    let max_abs_diff = out
        .iter()
        .zip(&v)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    DenseComparison {
        volume: [g.ntheta, g.ny, g.nx],
        stacked_kernel: [
            2 * stacked.radius_theta + 1,
            2 * stacked.radius_y + 1,
            2 * stacked.radius_x + 1,
        ],
        dense_median_ms: dense_ms,
        separable_median_ms: sep_ms,
        ratio: dense_ms / sep_ms,
        dense_multiply_adds: stacked.ops(&g),
        max_abs_diff,
    }
}

fn print_table(r: &Report) {
    println!(
        "dmloc bench grid — {} — backend {}, {} threads — volume {} × {} × {} ({:.1} MiB f32)",
        r.config, r.backend, r.threads, r.volume[0], r.volume[1], r.volume[2], r.volume_mib
    );
    if let Some(a) = &r.adapter {
        println!(
            "adapter: {} ({}, {}, driver {})",
            a.name, a.device_type, a.api, a.driver
        );
    }
    println!("motion per cycle: {}", r.motion);
    println!();
    println!("{:<34} {:>10} {:>10}", "step", "median ms", "p90 ms");
    for row in &r.rows {
        println!(
            "{:<34} {:>10.3} {:>10.3}",
            row.name, row.median_ms, row.p90_ms
        );
    }
    if r.pose_read_at_correct {
        println!(
            "(correct reads the pose too, each floor while it is in cache; extract returns it)"
        );
    }
    let d = &r.dense_vs_separable;
    if r.backend != "cpu" {
        println!("(the dense-vs-separable rows are the CPU reference forms)");
    }
    let size = format!("{} × {} × {}", d.volume[0], d.volume[1], d.volume[2]);
    let k = format!(
        "{} × {} × {}",
        d.stacked_kernel[0], d.stacked_kernel[1], d.stacked_kernel[2]
    );
    println!(
        "{:<34} {:>10.3}",
        format!("dense {size}, kernel {k}"),
        d.dense_median_ms
    );
    println!(
        "{:<34} {:>10.3}",
        format!("separable {size}"),
        d.separable_median_ms
    );
    println!(
        "{:<34} {:>10.1}×   (max |dense − separable| = {:.1e})",
        "dense ÷ separable", d.ratio, d.max_abs_diff
    );
    println!();
    let m = &r.memory;
    // The bandwidth is the host's: against a GPU's cycle it is no yardstick.
    let host = if r.backend == "cpu" {
        ""
    } else {
        " (host, not the GPU)"
    };
    println!(
        "memory{host}: copy {:.1} GB/s → one read+write pass over the volume {:.2} ms; full cycle = {:.1} passes",
        m.copy_gb_per_s, m.volume_pass_ms, m.cycle_in_passes
    );
    if !r.floors.is_empty() {
        println!();
        println!(
            "{:<34} {:>10} {:>10}",
            "full cycle on floors (ramps)", "median ms", "÷ 1 floor"
        );
        for f in &r.floors {
            println!(
                "{:<34} {:>10.3} {:>10.2}",
                format!("{} floors ({} ramps)", f.floors, f.ramps),
                f.cycle_median_ms,
                f.ratio
            );
        }
    }
}
