//! The CPU volume backend: plain Rust over rayon, the reference for other backends and the
//! fallback where no GPU exists.

use crate::extract::{self, ExtractParams, PoseEstimate};
use crate::filter::{Mix, VolumeBackend};
use crate::floors::CellRect;
use crate::geometry::GridGeometry;
use crate::motion;
use crate::odometry::MotionStep;
use crate::{FLUSH_BELOW, GridError};
use rayon::prelude::*;

/// The belief volume in host memory. Normalisation is deferred: the stored values times
/// `scale` are the belief, and the next pass that touches every cell folds `scale` in, so
/// normalising never costs a pass of its own.
pub struct CpuBackend {
    geom: GridGeometry,
    vol: Vec<f32>,
    marg: Vec<f32>,
    scale: f32,
    /// Σ stored × scale when known (1 after a transfer; what motion summed as it wrote);
    /// unknown after a load or a correction (the f32 scale rounds) until a transfer sums
    /// it.
    held: Option<f64>,
}

impl CpuBackend {
    /// Allocates the volume once (motion runs in place: no second volume); nothing is
    /// reallocated per cycle.
    pub fn new(geom: GridGeometry) -> Result<Self, GridError> {
        geom.validate()?;
        let n = geom.len();
        let v = 1.0 / n as f32;
        Ok(Self {
            geom,
            vol: vec![v; n],
            marg: vec![0.0; geom.plane_len()],
            scale: 1.0,
            held: Some(1.0),
        })
    }
}

impl VolumeBackend for CpuBackend {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn geometry(&self) -> &GridGeometry {
        &self.geom
    }

    // Several floors' volumes (7 MiB each at 72 × 160 × 160) soon overflow the last-level
    // cache; one floor's motion, correction and pose back to back reuse what the previous
    // pass left there.
    fn floor_by_floor(&self) -> bool {
        true
    }

    fn load(&mut self, values: &[f32]) -> Result<(), GridError> {
        if values.len() != self.vol.len() {
            return Err(GridError::BeliefSize {
                got: values.len(),
                want: self.vol.len(),
            });
        }
        let sum: f64 = values.par_iter().map(|&v| v as f64).sum();
        if !(sum.is_finite() && sum > 0.0) {
            return Err(GridError::InitialPose(format!("belief sums to {sum}")));
        }
        self.vol
            .par_iter_mut()
            .zip(values.par_iter())
            .for_each(|(d, &v)| {
                *d = if v < FLUSH_BELOW { 0.0 } else { v };
            });
        self.scale = (1.0 / sum) as f32;
        self.held = None;
        Ok(())
    }

    fn motion(&mut self, step: &MotionStep) -> Result<(), GridError> {
        let sum = motion::apply_separable_in_place(&self.geom, step, &mut self.vol, self.scale);
        self.scale = 1.0;
        // Summed as the motion wrote it, so a ramp's transfer needs no pass of its own.
        self.held = Some(sum);
        Ok(())
    }

    fn correct_mixed(&mut self, likelihood_xy: &[f32], mix: &Mix) -> Result<f64, GridError> {
        let p = self.geom.plane_len();
        if likelihood_xy.len() != p {
            return Err(GridError::Plane(format!(
                "resampled plane has {} cells, the grid has {p}",
                likelihood_xy.len()
            )));
        }
        let scale = self.scale;
        let mix = *mix;
        let mass: f64 = self
            .vol
            .par_chunks_mut(p)
            .map(|plane| multiply_plane(plane, likelihood_xy, scale, &mix))
            .sum();
        if mass.is_finite() && mass > 0.0 {
            self.scale = (1.0 / mass) as f32;
        }
        // The f32 scale rounds: the exact total is summed when a transfer needs it.
        self.held = None;
        Ok(mass)
    }

    fn extract(&mut self, params: &ExtractParams) -> Result<PoseEstimate, GridError> {
        let (total, vlnv) =
            extract::marginal_and_entropy_terms(&self.geom, &self.vol, &mut self.marg);
        Ok(extract::extract_from(
            &self.geom, params, &self.vol, &self.marg, total, vlnv,
        ))
    }

    fn read(&mut self) -> Result<Vec<f32>, GridError> {
        let sum: f64 = self.vol.par_iter().map(|&v| v as f64).sum();
        let s = if sum > 0.0 { (1.0 / sum) as f32 } else { 0.0 };
        Ok(self.vol.par_iter().map(|&v| v * s).collect())
    }

    // The ramps' transfer, in place: only the rectangle is touched, the rest keeps its
    // values and the deferred scale absorbs the renormalisation (one sum to know the
    // belief's total exactly, as the default through read / load does).
    fn held_mass(&mut self) -> Result<f64, GridError> {
        Ok(self.held_total())
    }

    fn take_region(&mut self, rect: &CellRect) -> Result<Vec<f32>, GridError> {
        check_rect(&self.geom, rect)?;
        let total = self.held_total();
        let g = self.geom;
        if !(total.is_finite() && total > 0.0) {
            // Every bit of the floor's mass has left the map: nothing to take; the floor
            // restarts uniform (its weight is the filter's to keep or drop).
            self.load(&vec![1.0; g.len()])?;
            return Ok(vec![0.0; rect.plane_len() * g.ntheta]);
        }
        let norm = (f64::from(self.scale) / total) as f32;
        let mut out = Vec::with_capacity(rect.plane_len() * g.ntheta);
        let mut taken = 0.0f64;
        for c in 0..g.ntheta {
            for iy in rect.iy0..rect.iy1 {
                let row = g.index(c, iy, 0);
                for v in &mut self.vol[row + rect.ix0..row + rect.ix1] {
                    let b = *v * norm;
                    taken += f64::from(b);
                    out.push(b);
                    *v = 0.0;
                }
            }
        }
        let left = 1.0 - taken;
        if left > 1e-12 {
            self.scale = (f64::from(norm) / left) as f32;
            // Σ stored·norm = 1 − taken: now 1, up to the f32 rounding of the scale.
            self.held = Some(f64::from(self.scale) * (left / f64::from(norm)));
        } else {
            self.load(&vec![1.0; g.len()])?;
        }
        Ok(out)
    }

    fn add_region(&mut self, rect: &CellRect, values: &[f32], keep: f32) -> Result<(), GridError> {
        check_rect(&self.geom, rect)?;
        let g = self.geom;
        if values.len() != rect.plane_len() * g.ntheta {
            return Err(GridError::BeliefSize {
                got: values.len(),
                want: rect.plane_len() * g.ntheta,
            });
        }
        let added: f64 = values.iter().map(|&v| f64::from(v)).sum();
        let total = self.held_total();
        // Stored values × norm = the normalised belief; × keep, plus the values.
        let norm = if total > 0.0 {
            f64::from(self.scale) / total
        } else {
            0.0
        };
        let kept = f64::from(keep) * norm;
        let sum = f64::from(keep) * f64::from(total > 0.0) + added;
        if !(sum.is_finite() && sum > 0.0) {
            return Err(GridError::InitialPose(format!("belief sums to {sum}")));
        }
        // New stored values v' with v'·s' = (keep·b + values) / sum: keep the stored
        // values (s' = kept / sum) and add values / kept, unless nothing is kept.
        let (inv_kept, scale) = if kept > 1e-30 {
            (1.0 / kept, kept / sum)
        } else {
            self.vol.par_iter_mut().for_each(|v| *v = 0.0);
            (1.0, 1.0 / sum)
        };
        let mut k = 0;
        for c in 0..g.ntheta {
            for iy in rect.iy0..rect.iy1 {
                let row = g.index(c, iy, 0);
                for v in &mut self.vol[row + rect.ix0..row + rect.ix1] {
                    *v += (f64::from(values[k]) * inv_kept) as f32;
                    k += 1;
                }
            }
        }
        self.scale = scale as f32;
        self.held = Some(f64::from(self.scale) / scale);
        Ok(())
    }

    fn xy_marginal(&mut self) -> Result<Vec<f32>, GridError> {
        let (total, _) = extract::marginal_and_entropy_terms(&self.geom, &self.vol, &mut self.marg);
        let s = if total > 0.0 {
            (1.0 / total) as f32
        } else {
            0.0
        };
        Ok(self.marg.iter().map(|&v| v * s).collect())
    }
}

impl CpuBackend {
    /// Σ stored value × scale: the belief's total as held (1 after a load or a
    /// correction, less what motion carried off the map since).
    fn held_total(&mut self) -> f64 {
        if let Some(t) = self.held {
            return t;
        }
        let sum: f64 = self.vol.par_chunks(1 << 14).map(sum_lanes).sum();
        let t = sum * f64::from(self.scale);
        self.held = Some(t);
        t
    }
}

/// Σ values: eight f32 lanes per 1024 values (so the loop vectorises), f64 across.
fn sum_lanes(values: &[f32]) -> f64 {
    values
        .chunks(1024)
        .map(|block| {
            let mut lanes = [0.0f32; 8];
            let mut c = block.chunks_exact(8);
            for v8 in &mut c {
                for k in 0..8 {
                    lanes[k] += v8[k];
                }
            }
            let rest: f32 = c.remainder().iter().sum();
            lanes.iter().map(|&l| f64::from(l)).sum::<f64>() + f64::from(rest)
        })
        .sum()
}

/// A rectangle inside the grid, or the error.
fn check_rect(g: &GridGeometry, r: &CellRect) -> Result<(), GridError> {
    if r.ix0 > r.ix1 || r.iy0 > r.iy1 || r.ix1 > g.nx || r.iy1 > g.ny {
        return Err(GridError::Floors(format!(
            "cells {r:?} are not inside the {} × {} grid",
            g.nx, g.ny
        )));
    }
    Ok(())
}

/// `plane = (plane · scale · keep + add) · lik`, written as `v·l·scale·keep + add·l` in the
/// GPU kernel's order; returns the plane's new sum. Not dispatched to AVX2: measured 5×
/// slower there than the baseline build of the same loop (0.5 ms vs 2.8 ms at 72 × 256²).
fn multiply_plane(plane: &mut [f32], likelihood_xy: &[f32], scale: f32, mix: &Mix) -> f64 {
    let Mix {
        keep,
        uniform,
        from_plane,
        plane_floor,
    } = *mix;
    // What the mix adds before the product, for likelihood l: a constant unless mass is
    // drawn from the plane (each case its own loop, so the usual one does no more work).
    if from_plane == 0.0 {
        multiply_plane_with(plane, likelihood_xy, scale, keep, |_| uniform)
    } else {
        multiply_plane_with(plane, likelihood_xy, scale, keep, |l| {
            uniform + from_plane * (l - plane_floor).max(0.0)
        })
    }
}

fn multiply_plane_with(
    plane: &mut [f32],
    likelihood_xy: &[f32],
    scale: f32,
    keep: f32,
    add: impl Fn(f32) -> f32,
) -> f64 {
    let mut total = 0.0f64;
    for (row, lik) in plane.chunks_mut(1024).zip(likelihood_xy.chunks(1024)) {
        // Eight lanes so the sum vectorises (see extract); fixed-size arrays so the
        // compiler sees no bounds to check.
        let mut lanes = [0.0f32; 8];
        let mut rc = row.chunks_exact_mut(8);
        let mut lc = lik.chunks_exact(8);
        for (v8, l8) in (&mut rc).zip(&mut lc) {
            let v8: &mut [f32; 8] = v8.try_into().expect("chunks of 8");
            let l8: &[f32; 8] = l8.try_into().expect("chunks of 8");
            for k in 0..8 {
                let v = v8[k] * l8[k] * scale * keep + add(l8[k]) * l8[k];
                v8[k] = if v < FLUSH_BELOW { 0.0 } else { v };
                lanes[k] += v8[k];
            }
        }
        for (v, &l) in rc.into_remainder().iter_mut().zip(lc.remainder()) {
            let p = *v * l * scale * keep + add(l) * l;
            *v = if p < FLUSH_BELOW { 0.0 } else { p };
            lanes[0] += *v;
        }
        total += lanes.iter().map(|&l| l as f64).sum::<f64>();
    }
    total
}
