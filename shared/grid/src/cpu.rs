//! The CPU volume backend: plain Rust over rayon, the reference for other backends and the
//! fallback where no GPU exists.

use crate::extract::{self, ExtractParams, PoseEstimate};
use crate::filter::VolumeBackend;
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
    tmp: Vec<f32>,
    marg: Vec<f32>,
    scale: f32,
}

impl CpuBackend {
    /// Allocates the volume (and one scratch volume) once; nothing is reallocated per cycle.
    pub fn new(geom: GridGeometry) -> Result<Self, GridError> {
        geom.validate()?;
        let n = geom.len();
        let v = 1.0 / n as f32;
        Ok(Self {
            geom,
            vol: vec![v; n],
            tmp: vec![0.0; n],
            marg: vec![0.0; geom.plane_len()],
            scale: 1.0,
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
        Ok(())
    }

    fn motion(&mut self, step: &MotionStep) -> Result<(), GridError> {
        motion::apply_separable(&self.geom, step, &mut self.vol, &mut self.tmp, self.scale);
        self.scale = 1.0;
        Ok(())
    }

    fn correct(&mut self, likelihood_xy: &[f32], uniform_weight: f32) -> Result<f64, GridError> {
        let p = self.geom.plane_len();
        if likelihood_xy.len() != p {
            return Err(GridError::Plane(format!(
                "resampled plane has {} cells, the grid has {p}",
                likelihood_xy.len()
            )));
        }
        let scale = self.scale;
        let w = uniform_weight.clamp(0.0, 1.0);
        let (keep, add) = (1.0 - w, w / self.vol.len() as f32);
        let mass: f64 = self
            .vol
            .par_chunks_mut(p)
            .map(|plane| multiply_plane(plane, likelihood_xy, scale, keep, add))
            .sum();
        if mass.is_finite() && mass > 0.0 {
            self.scale = (1.0 / mass) as f32;
        }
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

/// `plane = (plane · scale · keep + add) · lik`, written as `v·l·scale·keep + add·l` in the
/// GPU kernel's order; returns the plane's new sum. Not dispatched to AVX2: measured 5×
/// slower there than the baseline build of the same loop (0.5 ms vs 2.8 ms at 72 × 256²).
fn multiply_plane(
    plane: &mut [f32],
    likelihood_xy: &[f32],
    scale: f32,
    keep: f32,
    add: f32,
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
                let v = v8[k] * l8[k] * scale * keep + add * l8[k];
                v8[k] = if v < FLUSH_BELOW { 0.0 } else { v };
                lanes[k] += v8[k];
            }
        }
        for (v, &l) in rc.into_remainder().iter_mut().zip(lc.remainder()) {
            let p = *v * l * scale * keep + add * l;
            *v = if p < FLUSH_BELOW { 0.0 } else { p };
            lanes[0] += *v;
        }
        total += lanes.iter().map(|&l| l as f64).sum::<f64>();
    }
    total
}
