//! Frames in memory at the network's input size, their poses, and augmentation that makes
//! sense for a vehicle camera (brightness, contrast, sensor noise, small shifts).

use crate::HeatmapError;
use dmloc_geometry::Pose2;
use dmloc_world::dataset::Dataset;
use dmloc_world::rng::Rng;
use rayon::prelude::*;
use std::path::Path;

/// Frames of a dataset, CHW f32 in [0, 1] at `input` size, with ground truth at each frame.
pub struct Frames {
    /// Network input `[width, height]`, pixels.
    pub input: [usize; 2],
    /// `len × 3 × h × w`.
    pub pixels: Vec<f32>,
    /// The pose in the map at each frame.
    pub poses: Vec<Pose2>,
    /// Each frame's stamp, ns.
    pub stamps_ns: Vec<u64>,
}

/// Box-downsamples (or nearest-samples) an RGB8 image to `w × h`, CHW f32 in [0, 1].
pub fn to_input(rgb: &[u8], src_w: usize, src_h: usize, w: usize, h: usize, out: &mut [f32]) {
    let (fx, fy) = (src_w as f64 / w as f64, src_h as f64 / h as f64);
    for y in 0..h {
        let y0 = (y as f64 * fy) as usize;
        let y1 = (((y + 1) as f64 * fy) as usize).clamp(y0 + 1, src_h);
        for x in 0..w {
            let x0 = (x as f64 * fx) as usize;
            let x1 = (((x + 1) as f64 * fx) as usize).clamp(x0 + 1, src_w);
            let mut acc = [0.0f32; 3];
            for sy in y0..y1 {
                for sx in x0..x1 {
                    let i = (sy * src_w + sx) * 3;
                    for c in 0..3 {
                        acc[c] += rgb[i + c] as f32;
                    }
                }
            }
            let n = ((y1 - y0) * (x1 - x0)) as f32 * 255.0;
            for c in 0..3 {
                out[(c * h + y) * w + x] = acc[c] / n;
            }
        }
    }
}

/// The ground-truth pose nearest in time to `stamp_ns`.
fn pose_at(ds: &Dataset, stamp_ns: u64) -> Pose2 {
    dmloc_eval::nearest(&ds.ground_truth, stamp_ns)
        .map_or(Pose2::new(f64::NAN, f64::NAN, f64::NAN), |p| p.to_planar())
}

impl Frames {
    /// Loads the first `max_frames` frames of the dataset at `dir` (0 = all), resampled to
    /// `input`, with the ground-truth pose nearest each frame's stamp.
    pub fn load(dir: &Path, input: [usize; 2], max_frames: usize) -> Result<Self, HeatmapError> {
        let ds = Dataset::open(dir).map_err(|e| HeatmapError::Data(e.to_string()))?;
        if ds.ground_truth.is_empty() {
            return Err(HeatmapError::Data(format!(
                "{}: groundtruth.tum is empty",
                dir.display()
            )));
        }
        let n = if max_frames > 0 {
            ds.frames.len().min(max_frames)
        } else {
            ds.frames.len()
        };
        let (w, h) = (input[0], input[1]);
        let first = ds
            .frames
            .first()
            .ok_or_else(|| HeatmapError::Data(format!("{}: no frames", dir.display())))?;
        let (sw, sh) = image::image_dimensions(&first.path)
            .map_err(|e| HeatmapError::Data(format!("{}: {e}", first.path.display())))?;
        let per = 3 * w * h;
        let mut pixels = vec![0.0f32; n * per];
        pixels
            .par_chunks_mut(per)
            .enumerate()
            .try_for_each(|(i, out)| {
                let rgb = ds
                    .load_frame(i, sw, sh)
                    .map_err(|e| HeatmapError::Data(e.to_string()))?;
                to_input(&rgb, sw as usize, sh as usize, w, h, out);
                Ok::<(), HeatmapError>(())
            })?;
        let stamps_ns: Vec<u64> = ds.frames[..n].iter().map(|f| f.stamp_ns).collect();
        let poses = stamps_ns.iter().map(|&s| pose_at(&ds, s)).collect();
        Ok(Self {
            input,
            pixels,
            poses,
            stamps_ns,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True when no frame was loaded.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Frame `i`'s pixels, `3 × h × w`.
    pub fn frame(&self, i: usize) -> &[f32] {
        let per = 3 * self.input[0] * self.input[1];
        &self.pixels[i * per..(i + 1) * per]
    }
}

/// Augments one CHW frame in place: brightness ×[0.7, 1.3], contrast ×[0.7, 1.3] about
/// the mean, a shift of up to ±2 px (edges repeated), Gaussian noise up to σ = 0.03.
pub fn augment(frame: &mut [f32], w: usize, h: usize, rng: &mut Rng) {
    let brightness = rng.range(0.7, 1.3) as f32;
    let contrast = rng.range(0.7, 1.3) as f32;
    let noise = rng.range(0.0, 0.03) as f32;
    let (dx, dy) = (rng.below(5) as isize - 2, rng.below(5) as isize - 2);
    let mean = frame.iter().sum::<f32>() / frame.len() as f32;
    let src = frame.to_vec();
    for c in 0..3 {
        for y in 0..h {
            let sy = (y as isize - dy).clamp(0, h as isize - 1) as usize;
            for x in 0..w {
                let sx = (x as isize - dx).clamp(0, w as isize - 1) as usize;
                let v = src[(c * h + sy) * w + sx];
                let v = ((v - mean) * contrast + mean) * brightness + noise * rng.normal() as f32;
                frame[(c * h + y) * w + x] = v.clamp(0.0, 1.0);
            }
        }
    }
}
