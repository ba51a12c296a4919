//! The motion update on the CPU, in the paper's dense stacked-kernel form (the reference)
//! and as shift + separable blur (the fast path). Both scatter the same kernels, so they
//! agree up to float rounding. x and y are bounded (mass leaving the map is lost); θ is
//! circular.

// The θ pass writes disjoint blocks of one output from several threads.
#![allow(unsafe_code)]

use crate::FLUSH_BELOW;
use crate::geometry::GridGeometry;
use crate::odometry::{Kernel1d, MotionStep};
use crate::simd::{Madd, simd_fn};
use rayon::prelude::*;

/// `dst[x] += w · src[x − offset]` for every `x` where both indices are in range.
#[inline(always)]
fn axpy_shifted<M: Madd>(dst: &mut [f32], src: &[f32], w: f32, offset: isize) {
    let n = dst.len() as isize;
    let lo = offset.max(0);
    let hi = (n + offset).min(n);
    if lo >= hi {
        return;
    }
    let (lo, hi) = (lo as usize, hi as usize);
    let s0 = (lo as isize - offset) as usize;
    let src = &src[s0..s0 + (hi - lo)];
    for (d, &s) in dst[lo..hi].iter_mut().zip(src) {
        *d = M::madd(w, s, *d);
    }
}

/// Applies one shift + 1-D blur along a row: `dst = Σ_i taps[i] · src[· − shift − (i − r)]`.
#[inline(always)]
fn shift_blur_row<M: Madd>(
    dst: &mut [f32],
    src: &[f32],
    shift: i32,
    kernel: &Kernel1d,
    scale: f32,
) {
    dst.fill(0.0);
    let r = kernel.radius() as isize;
    for (i, &w) in kernel.taps.iter().enumerate() {
        axpy_shifted::<M>(dst, src, w * scale, shift as isize + i as isize - r);
    }
}

simd_fn! {
/// The x pass of one θ plane: each row of `src` shifted and blurred into `scratch`.
fn shift_blur_x(geom: &GridGeometry, src: &[f32], scratch: &mut [f32], c: usize, step: &MotionStep, scale: f32) {
    let nx = geom.nx;
    let (sx, kx) = (step.shift_x[c], &step.kernel_x[c]);
    for (d, s) in scratch.chunks_exact_mut(nx).zip(src.chunks_exact(nx)) {
        shift_blur_row::<M>(d, s, sx, kx, scale);
    }
}
}

simd_fn! {
/// The y pass of one θ plane: the rows of `scratch` shifted and blurred into `out`.
fn shift_blur_y(geom: &GridGeometry, scratch: &[f32], out: &mut [f32], c: usize, step: &MotionStep) {
    let nx = geom.nx;
    let (sy, ky) = (step.shift_y[c], &step.kernel_y[c]);
    out.fill(0.0);
    let ny = geom.ny as isize;
    let r = ky.radius() as isize;
    for (i, &w) in ky.taps.iter().enumerate() {
        let offset = sy as isize + i as isize - r;
        // Row y of `out` gains w · row (y − offset) of `scratch`.
        let lo = offset.max(0);
        let hi = (ny + offset).min(ny);
        for y in lo..hi {
            let ys = (y - offset) as usize;
            let y = y as usize;
            let dst_row = &mut out[y * nx..(y + 1) * nx];
            let src_row = &scratch[ys * nx..(ys + 1) * nx];
            for (d, &s) in dst_row.iter_mut().zip(src_row) {
                *d = M::madd(w, s, *d);
            }
        }
    }
}
}

/// Fast path: per channel shift + blur in x and y (`vol` → `tmp`), then shift + circular
/// blur across channels (`tmp` → `vol`). `scale` multiplies every value on the way (a
/// pending normalisation folded in for free). Work: (k_x + k_y + k_θ) multiply-adds per cell,
/// against k_θ · K_y · K_x for the dense form.
pub fn apply_separable(
    geom: &GridGeometry,
    step: &MotionStep,
    vol: &mut [f32],
    tmp: &mut [f32],
    scale: f32,
) {
    let p = geom.plane_len();
    assert_eq!(vol.len(), geom.len());
    assert_eq!(tmp.len(), geom.len());
    assert_eq!(step.ntheta(), geom.ntheta);
    tmp.par_chunks_mut(p)
        .zip(vol.par_chunks(p))
        .enumerate()
        .for_each_init(
            || vec![0.0f32; p],
            |scratch, (c, (out, src))| {
                shift_blur_x(geom, src, scratch, c, step, scale);
                shift_blur_y(geom, scratch, out, c, step);
            },
        );
    theta_pass(geom, step, Some(tmp), vol);
}

/// [`apply_separable`] without a second volume: each θ plane's x pass goes to a per-thread
/// plane and its y pass back into the plane, and the θ pass copies each xy block's Θ rows
/// before writing them. The same operations in the same order, so the same values to the
/// bit (tested); one volume instead of two in memory, which is what lets several floors'
/// volumes share the cache. Returns the moved volume's sum (f64 over f32 lanes), taken as
/// the θ pass writes each cell: the ramps' transfer needs each floor's total after motion,
/// and summing it here spares a pass over the volume per floor.
pub fn apply_separable_in_place(
    geom: &GridGeometry,
    step: &MotionStep,
    vol: &mut [f32],
    scale: f32,
) -> f64 {
    let p = geom.plane_len();
    assert_eq!(vol.len(), geom.len());
    assert_eq!(step.ntheta(), geom.ntheta);
    vol.par_chunks_mut(p).enumerate().for_each_init(
        || vec![0.0f32; p],
        |scratch, (c, plane)| {
            shift_blur_x(geom, plane, scratch, c, step, scale);
            shift_blur_y(geom, scratch, plane, c, step);
        },
    );
    theta_pass(geom, step, None, vol)
}

/// Raw pointer to the output volume, shared by the workers of the θ pass.
#[derive(Clone, Copy)]
struct SharedOut(*mut f32);
// SAFETY: every worker reads and writes only the cells of its own xy block (see
// `theta_pass`), so no two threads touch the same cell, and the borrow of the slice
// outlives the scope.
unsafe impl Send for SharedOut {}
// SAFETY: as for Send: shared between the workers, each writes only its own cells.
unsafe impl Sync for SharedOut {}

/// Shift + circular blur across channels, `tmp` → `vol` (or `vol` → `vol` without `tmp`),
/// block by block over xy: the block's Θ source rows stay in cache while every output
/// channel reads its k_θ of them, instead of streaming k_θ whole planes per output plane
/// from memory. In place, each block's Θ rows are copied first (Θ × 1024 values per
/// worker), since every output channel reads several source channels of the same cells.
/// Returns the sum of what it wrote.
fn theta_pass(geom: &GridGeometry, step: &MotionStep, tmp: Option<&[f32]>, vol: &mut [f32]) -> f64 {
    const BLOCK: usize = 1024;
    let p = geom.plane_len();
    let out = SharedOut(vol.as_mut_ptr());
    let blocks = p.div_ceil(BLOCK);
    match tmp {
        Some(tmp) => (0..blocks)
            .into_par_iter()
            .map(|b| {
                let rows = Rows {
                    src: tmp,
                    stride: p,
                    first: b * BLOCK,
                };
                theta_block(geom, step, rows, out, b, BLOCK)
            })
            .sum(),
        None => (0..blocks)
            .into_par_iter()
            .map_init(
                || vec![0.0f32; geom.ntheta * BLOCK],
                |rows, b| {
                    let (j0, len) = (b * BLOCK, BLOCK.min(p - b * BLOCK));
                    for c in 0..geom.ntheta {
                        // SAFETY: cells [c·p + j0, c·p + j0 + len) belong to block b alone (no
                        // other worker reads or writes them) and lie inside the volume.
                        let src = unsafe { std::slice::from_raw_parts(out.0.add(c * p + j0), len) };
                        rows[c * len..(c + 1) * len].copy_from_slice(src);
                    }
                    let rows = Rows {
                        src: &rows[..geom.ntheta * len],
                        stride: len,
                        first: 0,
                    };
                    theta_block(geom, step, rows, out, b, BLOCK)
                },
            )
            .sum(),
    }
}

/// Where one xy block's source rows lie: channel c's at `src[c · stride + first ..]`, the
/// block's length each.
#[derive(Clone, Copy)]
struct Rows<'a> {
    src: &'a [f32],
    stride: usize,
    first: usize,
}

simd_fn! {
/// One xy block of the θ pass, all output channels; returns the block's sum.
fn theta_block(geom: &GridGeometry, step: &MotionStep, rows: Rows<'_>, out: SharedOut, b: usize, block: usize) -> f64 {
    let p = geom.plane_len();
    let n = geom.ntheta as isize;
    let kt = &step.kernel_theta;
    let r = kt.radius() as isize;
    let j0 = b * block;
    let len = block.min(p - j0);
    let mut total = 0.0f64;
    for c_out in 0..geom.ntheta {
        // SAFETY: cells [c_out·p + j0, c_out·p + j0 + len) belong to block b alone, and
        // lie inside the output volume (j0 + len ≤ p, c_out < Θ).
        let dst = unsafe { std::slice::from_raw_parts_mut(out.0.add(c_out * p + j0), len) };
        dst.fill(0.0);
        for (i, &w) in kt.taps.iter().enumerate() {
            let c_src = (c_out as isize - step.shift_theta as isize - (i as isize - r)).rem_euclid(n) as usize;
            let at = c_src * rows.stride + rows.first;
            let row = &rows.src[at..at + len];
            for (d, &s) in dst.iter_mut().zip(row) {
                *d = M::madd(w, s, *d);
            }
        }
        // Eight lanes so the sum vectorises with the flush (see `extract`).
        let mut lanes = [0.0f32; 8];
        let mut dc = dst.chunks_exact_mut(8);
        for d8 in &mut dc {
            for k in 0..8 {
                d8[k] = if d8[k] < FLUSH_BELOW { 0.0 } else { d8[k] };
                lanes[k] += d8[k];
            }
        }
        for d in dc.into_remainder() {
            *d = if *d < FLUSH_BELOW { 0.0 } else { *d };
            lanes[0] += *d;
        }
        total += lanes.iter().map(|&l| f64::from(l)).sum::<f64>();
    }
    total
}
}

/// The stacked kernel of the paper: for every source channel c, a 3-D kernel
/// `K_c[a][b][d]` of size `(2R_θ+1) × (2R_y+1) × (2R_x+1)` that holds the Gaussian
/// around that channel's shift; all Θ kernels together form the single convolution.
#[derive(Debug, Clone)]
pub struct StackedKernel {
    /// R_θ: `|shift_theta|` + the θ kernel's radius, in channels.
    pub radius_theta: usize,
    /// R_y: largest |shift| + radius in y over the channels, in cells.
    pub radius_y: usize,
    /// R_x: largest |shift| + radius in x over the channels, in cells.
    pub radius_x: usize,
    /// `[Θ][K_θ][K_y][K_x]`, f64.
    pub weights: Vec<f64>,
}

impl StackedKernel {
    /// The stacked kernel of `step`: each channel's shifts and 1-D kernels multiplied out
    /// into one 3-D kernel, sized by [`MotionStep::reach`].
    pub fn build(step: &MotionStep) -> Self {
        let (rt, ry, rx) = step.reach();
        let (kt, ky, kx) = (2 * rt + 1, 2 * ry + 1, 2 * rx + 1);
        let n = step.ntheta();
        let mut weights = vec![0.0f64; n * kt * ky * kx];
        let tap = |k: &Kernel1d, offset: isize| -> f64 {
            let i = offset + k.radius() as isize;
            if i < 0 || i >= k.taps.len() as isize {
                0.0
            } else {
                k.taps[i as usize] as f64
            }
        };
        for c in 0..n {
            for a in 0..kt {
                let wt = tap(
                    &step.kernel_theta,
                    a as isize - rt as isize - step.shift_theta as isize,
                );
                if wt == 0.0 {
                    continue;
                }
                for b in 0..ky {
                    let wy = tap(
                        &step.kernel_y[c],
                        b as isize - ry as isize - step.shift_y[c] as isize,
                    );
                    for d in 0..kx {
                        let wx = tap(
                            &step.kernel_x[c],
                            d as isize - rx as isize - step.shift_x[c] as isize,
                        );
                        weights[((c * kt + a) * ky + b) * kx + d] = wt * wy * wx;
                    }
                }
            }
        }
        Self {
            radius_theta: rt,
            radius_y: ry,
            radius_x: rx,
            weights,
        }
    }

    /// Multiply-adds of one application at this geometry.
    pub fn ops(&self, geom: &GridGeometry) -> usize {
        geom.len() * (2 * self.radius_theta + 1) * (2 * self.radius_y + 1) * (2 * self.radius_x + 1)
    }
}

/// Reference: the whole motion update as one dense convolution with the stacked kernel,
/// accumulated in f64. Cost is Θ·X·Y·K_θ·K_y·K_x: use it at small sizes.
pub fn apply_dense(geom: &GridGeometry, step: &MotionStep, src: &[f32], scale: f32) -> Vec<f32> {
    assert_eq!(src.len(), geom.len());
    let k = StackedKernel::build(step);
    let (rt, ry, rx) = (
        k.radius_theta as isize,
        k.radius_y as isize,
        k.radius_x as isize,
    );
    let (kt, ky, kx) = (2 * rt + 1, 2 * ry + 1, 2 * rx + 1);
    let (n, nx, ny) = (geom.ntheta as isize, geom.nx as isize, geom.ny as isize);
    let p = geom.plane_len();
    // Gather form: each output channel sums over every source channel and kernel cell.
    let out: Vec<f64> = (0..geom.ntheta)
        .into_par_iter()
        .flat_map_iter(|c_out| {
            let mut plane = vec![0.0f64; p];
            for c_src in 0..n {
                for a in 0..kt {
                    if (c_src + a - rt).rem_euclid(n) != c_out as isize {
                        continue;
                    }
                    let kbase = ((c_src * kt + a) * ky * kx) as usize;
                    for b in 0..ky {
                        for d in 0..kx {
                            let w = k.weights[kbase + (b * kx + d) as usize];
                            if w == 0.0 {
                                continue;
                            }
                            let (oy, ox) = (b - ry, d - rx);
                            for y in 0.max(oy)..ny.min(ny + oy) {
                                for x in 0.max(ox)..nx.min(nx + ox) {
                                    let s = src[(c_src as usize * p)
                                        + ((y - oy) * nx + (x - ox)) as usize];
                                    plane[(y * nx + x) as usize] += w * s as f64;
                                }
                            }
                        }
                    }
                }
            }
            plane
        })
        .collect();
    out.into_iter().map(|v| (v * scale as f64) as f32).collect()
}
