//! Training targets and the loss: a Gaussian heatmap around the true position, discretised
//! into N likelihood bands; per supervised scale, cross-entropy over the bands plus
//! ω · MSE of the expected heatmap value (ω = 0.1, the paper's).

use candle_core::{D, DType, Device, Result, Tensor};
use candle_nn::ops::{log_softmax, softmax};

/// The paper's weight of the MSE term.
pub const OMEGA: f64 = 0.1;

/// Where a heatmap lies in the map: square cells over `[origin, origin + extent)`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapFrame {
    /// Map-frame position of the heatmap's corner (cell (0, 0)'s outer corner), metres.
    pub origin_m: [f64; 2],
    /// Size of the region along x and y, metres.
    pub extent_m: [f64; 2],
}

impl MapFrame {
    /// Continuous heatmap coordinates (cell centres on integers) of a map position.
    pub fn to_cell(&self, size: usize, x_m: f64, y_m: f64) -> (f64, f64) {
        (
            (x_m - self.origin_m[0]) / self.extent_m[0] * size as f64 - 0.5,
            (y_m - self.origin_m[1]) / self.extent_m[1] * size as f64 - 0.5,
        )
    }

    /// Map position of heatmap cell `(col, row)`'s centre.
    pub fn cell_centre(&self, size: usize, col: f64, row: f64) -> (f64, f64) {
        (
            self.origin_m[0] + (col + 0.5) / size as f64 * self.extent_m[0],
            self.origin_m[1] + (row + 0.5) / size as f64 * self.extent_m[1],
        )
    }
}

/// A `size × size` Gaussian (peak 1 at the true position), row 0 at the map's origin y.
pub fn gaussian_target(
    frame: &MapFrame,
    size: usize,
    x_m: f64,
    y_m: f64,
    sigma_m: f64,
) -> Vec<f32> {
    let (cx, cy) = frame.to_cell(size, x_m, y_m);
    let (sx, sy) = (
        sigma_m / frame.extent_m[0] * size as f64,
        sigma_m / frame.extent_m[1] * size as f64,
    );
    let mut out = vec![0.0f32; size * size];
    for r in 0..size {
        for c in 0..size {
            let d = ((c as f64 - cx) / sx).powi(2) + ((r as f64 - cy) / sy).powi(2);
            out[r * size + c] = (-0.5 * d).exp() as f32;
        }
    }
    out
}

/// The band of a heatmap value in [0, 1]: band k holds [k/N, (k+1)/N).
pub fn band_of(value: f32, bands: usize) -> u32 {
    ((value.clamp(0.0, 1.0) * bands as f32) as usize).min(bands - 1) as u32
}

/// Loss of one head: `logits` `[B, N, S, S]`, `bands` `[B, S, S]` (u32), `values` `[B, S, S]`.
///
/// Computed with the bands last, one row per cell: the softmax's reductions then run along
/// a contiguous last dimension and the expected value is one matrix product, where along
/// the band axis of `[B, N, S, S]` every reduction is strided (the reference below).
pub fn head_loss(logits: &Tensor, bands: &Tensor, values: &Tensor) -> Result<Tensor> {
    let (b, n, s, _) = logits.dims4()?;
    let cells = b * s * s;
    let rows = logits
        .permute((0, 2, 3, 1))?
        .contiguous()?
        .reshape((cells, n))?;
    // The shift only keeps exp finite; it cancels in both terms, so no gradient flows in it.
    let shifted = rows.broadcast_sub(&rows.max_keepdim(1)?.detach())?;
    let e = shifted.exp()?;
    let z = e.sum_keepdim(1)?;
    let ce = shifted
        .broadcast_sub(&z.log()?)?
        .gather(&bands.reshape((cells, 1))?, 1)?
        .neg()?
        .mean_all()?;
    let centres: Vec<f32> = (0..n).map(|k| (k as f32 + 0.5) / n as f32).collect();
    let centres = Tensor::from_vec(centres, (n, 1), logits.device())?;
    let expected = e.broadcast_div(&z)?.matmul(&centres)?.reshape((b, s, s))?;
    let mse = (expected - values)?.sqr()?.mean_all()?;
    ce + (mse * OMEGA)?
}

/// [`head_loss`] written along the band axis as the paper states it: the reference the
/// fast form is tested against.
pub fn head_loss_reference(logits: &Tensor, bands: &Tensor, values: &Tensor) -> Result<Tensor> {
    let n = logits.dim(1)?;
    let ce = log_softmax(logits, 1)?
        .gather(&bands.unsqueeze(1)?, 1)?
        .neg()?
        .mean_all()?;
    let centres: Vec<f32> = (0..n).map(|k| (k as f32 + 0.5) / n as f32).collect();
    let centres = Tensor::from_vec(centres, (1, n, 1, 1), logits.device())?;
    let expected = softmax(logits, 1)?.broadcast_mul(&centres)?.sum(1)?;
    let mse = (expected - values)?.sqr()?.mean_all()?;
    ce + (mse * OMEGA)?
}

/// Targets of a batch at every supervised size: (bands `[B, S, S]` u32, values `[B, S, S]`).
pub fn batch_targets(
    frame: &MapFrame,
    sizes: &[usize],
    positions: &[(f64, f64)],
    sigma_m: f64,
    bands: usize,
    device: &Device,
) -> Result<Vec<(Tensor, Tensor)>> {
    sizes
        .iter()
        .map(|&s| {
            let mut vals = Vec::with_capacity(positions.len() * s * s);
            for &(x, y) in positions {
                vals.extend(gaussian_target(frame, s, x, y, sigma_m));
            }
            let idx: Vec<u32> = vals.iter().map(|&v| band_of(v, bands)).collect();
            let b = positions.len();
            Ok((
                Tensor::from_vec(idx, (b, s, s), device)?,
                Tensor::from_vec(vals, (b, s, s), device)?,
            ))
        })
        .collect()
}

/// The sensor plane from a head's logits `[B, N, S, S]`: softmax over bands, the
/// probability of the top `top` bands. Returns `[B, S, S]` in [0, 1].
pub fn plane_from_logits(logits: &Tensor, top: usize) -> Result<Tensor> {
    let n = logits.dim(1)?;
    let p = softmax(logits, 1)?;
    p.narrow(1, n - top, top)?.sum(1)?.to_dtype(DType::F32)
}

/// Index of the largest value per row of `[B, K]` (argmax of a flattened plane).
pub fn argmax_rows(t: &Tensor) -> Result<Vec<u32>> {
    t.argmax(D::Minus1)?.to_vec1::<u32>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_peak_is_at_the_ground_truth_cell() {
        let f = MapFrame {
            origin_m: [0.0, 0.0],
            extent_m: [80.0, 80.0],
        };
        for (x, y) in [(10.3, 70.9), (40.0, 40.0), (0.2, 79.7), (63.1, 5.5)] {
            let t = gaussian_target(&f, 64, x, y, 2.0);
            let (best, _) = t
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .unwrap();
            let (col, row) = (best % 64, best / 64);
            let (cx, cy) = f.to_cell(64, x, y);
            assert_eq!(
                (col, row),
                (cx.round() as usize, cy.round() as usize),
                "({x}, {y})"
            );
            // Within half a cell (0.9 m) of the true position, σ = 2 m: the top band.
            assert_eq!(band_of(t[best], 8), 7, "peak value {}", t[best]);
        }
        assert_eq!(band_of(0.0, 8), 0);
        assert_eq!(band_of(1.0, 8), 7);
        assert_eq!(band_of(0.5, 8), 4);
    }
}
