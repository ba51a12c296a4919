//! The ramps' transfer between floors on the device: the belief is normalised by the
//! sensor update's own kernel (a plane of ones), only the rectangle's rows travel to the
//! host and back, and zeroing it is the same kernel with a mask. Exact as the trait's
//! reference (through read / load), without moving the volume.

use super::*;
use dmloc_grid::CellRect;

impl WgpuBackend {
    /// The rectangle's cells, every channel, as offsets into the volume: one run per
    /// (channel, row).
    fn rect_runs(&self, rect: &CellRect) -> Result<Vec<u64>, GridError> {
        let g = &self.geom;
        if rect.ix0 > rect.ix1 || rect.iy0 > rect.iy1 || rect.ix1 > g.nx || rect.iy1 > g.ny {
            return Err(GridError::Floors(format!(
                "cells {rect:?} are not inside the {} × {} grid",
                g.nx, g.ny
            )));
        }
        let mut runs = Vec::with_capacity(g.ntheta * rect.height());
        for c in 0..g.ntheta {
            for iy in rect.iy0..rect.iy1 {
                runs.push((g.index(c, iy, rect.ix0) * 4) as u64);
            }
        }
        Ok(runs)
    }

    /// Folds the pending normalisation into the stored values and returns their total:
    /// the stored values ÷ the total are then the belief.
    pub(super) fn fold_scale(&mut self) -> Result<f64, GridError> {
        let ones = vec![1.0f32; self.geom.plane_len()];
        self.correct_pass(&ones, &Mix::uniform(0.0, 1.0))
    }

    /// The stored values of the rectangle.
    fn read_rect(&mut self, runs: &[u64], width: usize) -> Result<Vec<f32>, GridError> {
        let run_bytes = (width * 4) as u64;
        let mut enc = self.encoder();
        for (k, &off) in runs.iter().enumerate() {
            enc.copy_buffer_to_buffer(
                &self.vols[self.cur],
                off,
                &self.readback,
                k as u64 * run_bytes,
                run_bytes,
            );
        }
        self.submit(enc)?;
        let mut out = vec![0.0f32; runs.len() * width];
        let bytes = out.len() as u64 * 4;
        if bytes > 0 {
            read_back_with(&self.ctx, &self.readback, bytes, &mut |b| {
                decode_f32(b, &mut out)
            })?;
        }
        Ok(out)
    }

    pub(super) fn take_region_pass(&mut self, rect: &CellRect) -> Result<Vec<f32>, GridError> {
        self.ctx.check()?;
        let runs = self.rect_runs(rect)?;
        let total = self.fold_scale()?;
        if !(total.is_finite() && total > 0.0) {
            // As the CPU backend: nothing to take, the floor restarts uniform.
            let g = self.geom;
            self.load(&vec![1.0; g.len()])?;
            return Ok(vec![0.0; rect.plane_len() * g.ntheta]);
        }
        let mut out = self.read_rect(&runs, rect.width())?;
        let mut taken = 0.0f64;
        for v in &mut out {
            *v = (f64::from(*v) / total) as f32;
            taken += f64::from(*v);
        }
        // Zero the rectangle: the sensor kernel with a mask; it renormalises the rest.
        let g = self.geom;
        let mut mask = vec![1.0f32; g.plane_len()];
        for iy in rect.iy0..rect.iy1 {
            mask[iy * g.nx + rect.ix0..iy * g.nx + rect.ix1].fill(0.0);
        }
        if 1.0 - taken > 1e-12 {
            self.correct_pass(&mask, &Mix::uniform(0.0, 1.0))?;
        } else {
            self.load(&vec![1.0; g.len()])?;
        }
        Ok(out)
    }

    pub(super) fn add_region_pass(
        &mut self,
        rect: &CellRect,
        values: &[f32],
        keep: f32,
    ) -> Result<(), GridError> {
        self.ctx.check()?;
        let runs = self.rect_runs(rect)?;
        let w = rect.width();
        if values.len() != runs.len() * w {
            return Err(GridError::BeliefSize {
                got: values.len(),
                want: runs.len() * w,
            });
        }
        let added: f64 = values.iter().map(|&v| f64::from(v)).sum();
        let total = self.fold_scale()?;
        let kept = if total > 0.0 {
            f64::from(keep) / total
        } else {
            0.0
        };
        let sum = if total > 0.0 { f64::from(keep) } else { 0.0 } + added;
        if !(sum.is_finite() && sum > 0.0) {
            return Err(GridError::InitialPose(format!("belief sums to {sum}")));
        }
        // New stored values v' with v' · s' = (keep · belief + values) / sum: the stored
        // values stay, the rectangle gains values / kept, s' = kept / sum — unless
        // nothing is kept: then the volume is zeroed and holds the values alone.
        let (inv_kept, scale, old) = if kept > 1e-30 {
            (1.0 / kept, kept / sum, self.read_rect(&runs, w)?)
        } else {
            self.correct_pass(&vec![0.0; self.geom.plane_len()], &Mix::uniform(0.0, 1.0))?;
            (1.0, 1.0 / sum, vec![0.0; values.len()])
        };
        let q = &self.ctx.queue;
        for (k, &off) in runs.iter().enumerate() {
            let row: Vec<f32> = (0..w)
                .map(|i| old[k * w + i] + (f64::from(values[k * w + i]) * inv_kept) as f32)
                .collect();
            q.write_buffer(&self.vols[self.cur], off, bytemuck::cast_slice(&row));
        }
        q.write_buffer(&self.state, 0, bytemuck::bytes_of(&(scale as f32)));
        self.ctx.check()
    }
}
