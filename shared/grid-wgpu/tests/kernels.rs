//! Every GPU kernel against the CPU reference on random inputs at small sizes (Θ 8..12,
//! 20..40 cells a side), with lopsided as well as Gaussian kernels so that a tap applied
//! the wrong way round cannot hide.
//!
//! Tolerances: volumes agree to 1e-6 of the volume's largest value. The motion passes run
//! the same taps in the same order with multiply-adds; what differs is rounding (fused or
//! not, per driver) and the pending normalisation, an f32 tree sum on the GPU against an
//! f64 sum on the CPU. Measured on lavapipe: ≤ 2.5e-7. The dense form accumulates in f32
//! on the GPU and in f64 on the CPU: 2e-6 (measured ≤ 5.1e-7). The product's mass agrees
//! to 1e-5 relative; estimates as `common::assert_same_estimate` states. Flushed cells
//! (below `FLUSH_BELOW`) must be zero exactly where the CPU's are.

mod common;

use common::*;
use dmloc_grid::extract::{extract_from, marginal_and_entropy_terms};
use dmloc_grid::motion::apply_dense;
use dmloc_grid::{
    CpuBackend, ExtractParams, GridError, GridGeometry, KernelLimits, Mix, MotionStep,
    VolumeBackend,
};
use dmloc_grid_wgpu::{GpuContext, Preference, WgpuBackend};

fn pair(ctx: &GpuContext, g: GridGeometry, vol: &[f32]) -> (WgpuBackend, CpuBackend) {
    let mut gpu = WgpuBackend::new(ctx, g, KernelLimits::default()).expect("backend");
    let mut cpu = CpuBackend::new(g).expect("cpu backend");
    gpu.load(vol).expect("gpu load");
    cpu.load(vol).expect("cpu load");
    (gpu, cpu)
}

#[test]
fn separable_motion_matches_cpu() {
    let Some(ctx) = gpu() else { return };
    let mut rng = Rng::new(1);
    for round in 0..4 {
        let g = random_geometry(&mut rng);
        let vol = random_volume(&mut rng, g.len());
        let (mut gpu, mut cpu) = pair(&ctx, g, &vol);
        // Three steps in a row: the pending normalisation, the alternating buffers and
        // the flush all take part.
        for k in 0..3 {
            let step = random_step(&mut rng, g.ntheta);
            gpu.motion(&step).unwrap();
            cpu.motion(&step).unwrap();
            let what = format!(
                "round {round} step {k} ({} × {} × {})",
                g.ntheta, g.ny, g.nx
            );
            assert_close(&gpu.read().unwrap(), &cpu.read().unwrap(), 1e-6, &what);
        }
    }
}

#[test]
fn dense_motion_matches_cpu_dense_and_separable() {
    let Some(ctx) = gpu() else { return };
    let mut rng = Rng::new(2);
    for round in 0..3 {
        let g = random_geometry(&mut rng);
        let vol = random_volume(&mut rng, g.len());
        let step = random_step(&mut rng, g.ntheta);
        let mut gpu = WgpuBackend::new(&ctx, g, KernelLimits::default()).unwrap();
        gpu.load(&vol).unwrap();
        gpu.dense_motion(&step).unwrap();
        let dense_gpu = gpu.read().unwrap();
        // The CPU reference, normalised the same way (load folds 1/Σ into the pass).
        let sum: f64 = vol.iter().map(|&v| v as f64).sum();
        let flushed: Vec<f32> = vol
            .iter()
            .map(|&v| if v < dmloc_grid::FLUSH_BELOW { 0.0 } else { v })
            .collect();
        let dense_cpu = apply_dense(&g, &step, &flushed, (1.0 / sum) as f32);
        let s: f64 = dense_cpu.iter().map(|&v| v as f64).sum();
        let dense_cpu: Vec<f32> = dense_cpu.iter().map(|&v| v * (1.0 / s) as f32).collect();
        assert_close(
            &dense_gpu,
            &dense_cpu,
            2e-6,
            &format!("dense, round {round}"),
        );
        // And the GPU's two forms agree with each other.
        gpu.load(&vol).unwrap();
        gpu.motion(&step).unwrap();
        assert_close(
            &gpu.read().unwrap(),
            &dense_cpu,
            2e-6,
            &format!("separable vs dense, round {round}"),
        );
    }
}

#[test]
fn correct_matches_cpu() {
    let Some(ctx) = gpu() else { return };
    let mut rng = Rng::new(3);
    for round in 0..3 {
        let g = random_geometry(&mut rng);
        let vol = random_volume(&mut rng, g.len());
        let (mut gpu, mut cpu) = pair(&ctx, g, &vol);
        for k in 0..3 {
            // A floored plane, as the filter passes it; also after a motion step, where
            // the pending normalisation is 1.
            let lik: Vec<f32> = (0..g.plane_len())
                .map(|_| rng.range(0.05, 1.0) as f32)
                .collect();
            if k == 1 {
                let step = random_step(&mut rng, g.ntheta);
                gpu.motion(&step).unwrap();
                cpu.motion(&step).unwrap();
            }
            // Steps 1 and 2 also mix in uniform mass (recovery), as the filter does, and
            // step 2 mass drawn from the plane above a floor.
            let w = [0.0, 0.01, 0.3][k];
            let mut mix = Mix::uniform(w, g.len() as f32);
            if k == 2 {
                mix.keep -= 0.2;
                mix.from_plane = 0.2 / (g.ntheta as f32 * g.plane_len() as f32 * 0.2);
                mix.plane_floor = 0.6;
            }
            let mg = gpu.correct_mixed(&lik, &mix).unwrap();
            let mc = cpu.correct_mixed(&lik, &mix).unwrap();
            assert!(
                rel_diff(mg, mc) < 1e-5,
                "round {round} step {k}: mass {mg} vs {mc}"
            );
            let what = format!("round {round} step {k}");
            assert_close(&gpu.read().unwrap(), &cpu.read().unwrap(), 1e-6, &what);
        }
        assert!(
            gpu.correct(&[1.0; 3], 0.0).is_err(),
            "a wrong-size plane is refused"
        );
    }
}

/// A few Gaussian blobs at random poses over a small floor: modes to find.
fn blob_volume(rng: &mut Rng, g: &GridGeometry) -> Vec<f32> {
    let blobs: Vec<(f64, f64, f64, f64, f64)> = (0..3)
        .map(|_| {
            (
                rng.range(0.0, g.nx as f64),
                rng.range(0.0, g.ny as f64),
                rng.range(0.0, g.ntheta as f64),
                rng.range(1.0, 3.0),
                rng.range(0.3, 1.0),
            )
        })
        .collect();
    let mut v = vec![0.0f32; g.len()];
    for c in 0..g.ntheta {
        for y in 0..g.ny {
            for x in 0..g.nx {
                let mut s = 1e-4 * rng.unit();
                for &(bx, by, bt, w, a) in &blobs {
                    let dt = (c as f64 - bt).rem_euclid(g.ntheta as f64);
                    let dt = dt.min(g.ntheta as f64 - dt);
                    let d2 = ((x as f64 - bx).powi(2) + (y as f64 - by).powi(2)) / (w * w)
                        + dt * dt / 2.0;
                    s += a * (-0.5 * d2).exp();
                }
                v[g.index(c, y, x)] = s as f32;
            }
        }
    }
    v
}

#[test]
fn extract_and_marginal_match_cpu() {
    let Some(ctx) = gpu() else { return };
    let mut rng = Rng::new(4);
    let params = [
        ExtractParams::default(),
        ExtractParams {
            fit_radius_m: 1.7,
            mode_separation_m: 2.5,
            top_k: 12,
            ..ExtractParams::default()
        },
    ];
    for round in 0..4 {
        let g = random_geometry(&mut rng);
        let vol = blob_volume(&mut rng, &g);
        let (mut gpu, mut cpu) = pair(&ctx, g, &vol);
        for (k, p) in params.iter().enumerate() {
            let what = format!("round {round} params {k}");
            let eg = gpu.extract(p).unwrap();
            let ec = cpu.extract(p).unwrap();
            assert!(!ec.modes.is_empty());
            assert_same_estimate(&eg, &ec, &g, &what);
        }
        assert_close(
            &gpu.xy_marginal().unwrap(),
            &cpu.xy_marginal().unwrap(),
            1e-6,
            &format!("marginal, round {round}"),
        );
        // The raw sums the estimate is built from, against the CPU pass.
        let stored = gpu.read().unwrap();
        let mut marg = vec![0.0; g.plane_len()];
        let (total, vlnv) = marginal_and_entropy_terms(&g, &stored, &mut marg);
        let e = extract_from(&g, &params[0], &stored, &marg, total, vlnv);
        assert_same_estimate(&gpu.extract(&params[0]).unwrap(), &e, &g, "normalised");
    }
}

#[test]
fn growing_kernels_and_modes_reallocate_once_and_still_match() {
    let Some(ctx) = gpu() else { return };
    let mut rng = Rng::new(5);
    let g = GridGeometry::new(0.0, 0.0, 0.5, 30, 26, 8).unwrap();
    let vol = blob_volume(&mut rng, &g);
    let small = KernelLimits {
        theta: 1,
        y: 1,
        x: 1,
    };
    let mut gpu = WgpuBackend::new(&ctx, g, small).unwrap();
    let mut cpu = CpuBackend::new(g).unwrap();
    gpu.load(&vol).unwrap();
    cpu.load(&vol).unwrap();
    let step = random_step(&mut rng, g.ntheta);
    gpu.motion(&step).unwrap();
    cpu.motion(&step).unwrap();
    assert_close(
        &gpu.read().unwrap(),
        &cpu.read().unwrap(),
        1e-6,
        "grown taps",
    );
    let p = ExtractParams {
        fit_radius_m: 0.6,
        mode_separation_m: 0.6,
        top_k: 40,
        ..ExtractParams::default()
    };
    let (eg, ec) = (gpu.extract(&p).unwrap(), cpu.extract(&p).unwrap());
    assert!(ec.modes.len() > 8, "enough modes to grow the buffers");
    assert_same_estimate(&eg, &ec, &g, "grown modes");
}

#[test]
fn empty_and_collapsed_beliefs_behave_like_the_cpu() {
    let Some(ctx) = gpu() else { return };
    let g = GridGeometry::new(0.0, 0.0, 0.5, 21, 23, 8).unwrap();
    let mut delta = vec![0.0f32; g.len()];
    delta[g.index(3, 11, 10)] = 1.0;
    let (mut gpu, mut cpu) = pair(&ctx, g, &delta);
    let p = ExtractParams::default();
    assert_same_estimate(
        &gpu.extract(&p).unwrap(),
        &cpu.extract(&p).unwrap(),
        &g,
        "delta",
    );
    // Everything moved off the map: no mass left, the estimate is `lost`.
    let mut step = MotionStep::identity(g.ntheta);
    step.shift_x.iter_mut().for_each(|s| *s = 1000);
    gpu.motion(&step).unwrap();
    cpu.motion(&step).unwrap();
    let (eg, ec) = (gpu.extract(&p).unwrap(), cpu.extract(&p).unwrap());
    assert_eq!(eg.status, ec.status);
    assert!(eg.modes.is_empty() && ec.modes.is_empty());
    let (mg, mc) = (
        gpu.correct(&vec![0.5; g.plane_len()], 0.0).unwrap(),
        cpu.correct(&vec![0.5; g.plane_len()], 0.0).unwrap(),
    );
    assert_eq!((mg, mc), (0.0, 0.0));
    assert!(gpu.read().unwrap().iter().all(|&v| v == 0.0));
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let Some(ctx) = gpu() else { return };
    let g = GridGeometry::new(0.0, 0.0, 0.5, 20, 20, 8).unwrap();
    let mut gpu = WgpuBackend::new(&ctx, g, KernelLimits::default()).unwrap();
    assert!(matches!(
        gpu.load(&[1.0; 5]),
        Err(GridError::BeliefSize { got: 5, .. })
    ));
    assert!(matches!(
        gpu.load(&vec![0.0; g.len()]),
        Err(GridError::InitialPose(_))
    ));
    assert!(matches!(
        gpu.motion(&MotionStep::identity(5)),
        Err(GridError::Kernel(_))
    ));
    // Nothing above touched the belief: still uniform.
    let v = gpu.read().unwrap();
    assert!(v.iter().all(|&x| (x - 1.0 / g.len() as f32).abs() < 1e-9));
}

#[test]
fn device_errors_surface_on_the_next_call() {
    let Some(ctx) = gpu() else { return };
    let g = GridGeometry::new(0.0, 0.0, 0.5, 20, 20, 8).unwrap();
    let mut gpu = WgpuBackend::new(&ctx, g, KernelLimits::default()).unwrap();
    gpu.extract(&ExtractParams::default()).unwrap();
    // An invalid request on the shared device: reported asynchronously by wgpu.
    let _bad = ctx
        .device()
        .create_buffer(&dmloc_grid_wgpu::wgpu::BufferDescriptor {
            label: Some("invalid on purpose"),
            size: 16,
            usage: dmloc_grid_wgpu::wgpu::BufferUsages::MAP_READ
                | dmloc_grid_wgpu::wgpu::BufferUsages::MAP_WRITE,
            mapped_at_creation: false,
        });
    let e = gpu.correct(&vec![0.5; g.plane_len()], 0.0).unwrap_err();
    assert!(
        matches!(
            &e,
            GridError::Backend {
                backend: "wgpu",
                ..
            }
        ),
        "{e}"
    );
    // And it stays failed: a service exits rather than computing on a broken device.
    assert!(gpu.extract(&ExtractParams::default()).is_err());
}

#[test]
fn a_lost_device_is_an_error() {
    let Some(ctx) = gpu() else { return };
    let g = GridGeometry::new(0.0, 0.0, 0.5, 20, 20, 8).unwrap();
    let mut gpu = WgpuBackend::new(&ctx, g, KernelLimits::default()).unwrap();
    ctx.device().destroy();
    let e = gpu
        .motion(&MotionStep::identity(8))
        .and_then(|_| gpu.finish());
    let e = match e {
        Err(e) => e,
        Ok(()) => gpu.read().map(|_| ()).unwrap_err(),
    };
    assert!(
        matches!(
            &e,
            GridError::Backend {
                backend: "wgpu",
                ..
            }
        ),
        "{e}"
    );
    eprintln!("lost device reported as: {e}");
}

#[test]
fn auto_takes_only_a_real_gpu() {
    let Some(any) = gpu() else { return };
    eprintln!("adapter for the tests: {}", any.describe());
    match GpuContext::open(Preference::Auto).expect("auto never fails") {
        Some(ctx) => assert!(ctx.is_real_gpu(), "{}", ctx.describe()),
        None => assert!(!any.is_real_gpu(), "a real GPU exists: {}", any.describe()),
    }
}

/// Values below `FLUSH_BELOW` become exactly zero where the CPU makes them zero: on load,
/// after the sensor product and after the θ pass. Exact: the test values sit decades away
/// from the threshold.
#[test]
fn subnormal_flush_matches_cpu() {
    let Some(ctx) = gpu() else { return };
    let g = GridGeometry::new(0.0, 0.0, 0.5, 24, 20, 8).unwrap();
    let mut rng = Rng::new(6);
    // Mostly 1 (Σ ≈ 3800, so the pending normalisation is ≈ 2.6e-4), some 1e-33 (flushed on
    // load), some 1e-28 (kept on load, ≈ 1e-33 after the product: flushed), some 1e-20
    // (kept).
    let vol: Vec<f32> = (0..g.len())
        .map(|_| match rng.int(0, 3) {
            0 => 1e-33,
            1 => 1e-28,
            2 => 1e-20,
            _ => 1.0,
        })
        .collect();
    let (mut gpu, mut cpu) = pair(&ctx, g, &vol);
    let zeros = |v: &[f32]| v.iter().filter(|&&x| x == 0.0).count();
    let (a, b) = (gpu.read().unwrap(), cpu.read().unwrap());
    assert_eq!(zeros(&a), zeros(&b));
    assert!(zeros(&b) > 0, "load flushes");
    let lik = vec![0.05f32; g.plane_len()];
    gpu.correct(&lik, 0.0).unwrap();
    cpu.correct(&lik, 0.0).unwrap();
    let (a, b) = (gpu.read().unwrap(), cpu.read().unwrap());
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(*x == 0.0, *y == 0.0, "cell {i}: {x:e} vs {y:e}");
    }
    assert!(
        zeros(&b)
            > zeros(
                &vol.iter()
                    .map(|&v| if v < 1e-30 { 0.0 } else { v })
                    .collect::<Vec<_>>()
            )
    );
    // A step that moves channel c's mass into channel c + 1: cells fed only by tiny values
    // stay tiny and are flushed by the θ pass.
    let mut step = MotionStep::identity(g.ntheta);
    step.shift_theta = 1;
    gpu.motion(&step).unwrap();
    cpu.motion(&step).unwrap();
    let (a, b) = (gpu.read().unwrap(), cpu.read().unwrap());
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(
            *x == 0.0,
            *y == 0.0,
            "after motion, cell {i}: {x:e} vs {y:e}"
        );
    }
}
