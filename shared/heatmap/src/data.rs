//! Frames in memory at the network's input size, their poses, and augmentation that makes
//! sense for a vehicle camera (brightness, contrast, sensor noise, small shifts).

use crate::HeatmapError;
use dmloc_geometry::Pose2;
use dmloc_world::dataset::Dataset;
use dmloc_world::rng::Rng;
use rayon::prelude::*;
use std::path::Path;

/// Frame sets of a dataset, CHW f32 in [0, 1] at `input` size, with ground truth at each.
pub struct Frames {
    /// Network input `[width, height]`, pixels.
    pub input: [usize; 2],
    /// Views per frame set (a rig's cameras, in `frames.csv` order; 1 for one camera).
    pub cameras: usize,
    /// `len × cameras × 3 × h × w`.
    pub pixels: Vec<f32>,
    /// The pose in the map at each frame.
    pub poses: Vec<Pose2>,
    /// Each frame's stamp, ns.
    pub stamps_ns: Vec<u64>,
    /// The storey the vehicle is on at each frame (its height to the nearest floor; 0 on
    /// one storey).
    pub floors: Vec<u32>,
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

/// The storey at `stamp_ns`: the ground truth's height over the world's storey height,
/// rounded (a ramp's lower half belongs to the floor below), 0 without storeys.
fn floor_at(ds: &Dataset, stamp_ns: u64) -> u32 {
    let Some(world) = ds.spec.as_ref().map(|s| &s.world) else {
        return 0;
    };
    if world.floors < 2 || world.storey_m.is_nan() || world.storey_m <= 0.0 {
        return 0;
    }
    dmloc_eval::nearest(&ds.ground_truth, stamp_ns).map_or(0, |p| {
        ((p.t[2] / world.storey_m).round().max(0.0) as u32).min(world.floors - 1)
    })
}

/// The rig camera looking most nearly straight ahead (0 for one camera or a set without
/// its `world.toml`): where a one-camera model's view is.
pub fn forward_camera(ds: &Dataset) -> usize {
    let Some(cams) = ds.spec.as_ref().map(|s| s.cameras()) else {
        return 0;
    };
    let forward = cams
        .iter()
        .min_by(|a, b| a.camera.yaw_deg.abs().total_cmp(&b.camera.yaw_deg.abs()));
    // By name: `frames.csv`'s column order is what the frames are loaded in.
    forward
        .and_then(|c| ds.cameras.iter().position(|n| *n == c.name))
        .unwrap_or(0)
}

impl Frames {
    /// Loads the first `max_frames` frame sets of the dataset at `dir` (0 = all), every
    /// camera, resampled to `input`, with the ground-truth pose nearest each frame's stamp.
    pub fn load(dir: &Path, input: [usize; 2], max_frames: usize) -> Result<Self, HeatmapError> {
        Self::load_views(dir, input, max_frames, None)
    }

    /// [`Self::load`] of only the cameras `views` (indices in `frames.csv` order; `None`:
    /// all), e.g. a rig's forward camera for a one-camera model.
    pub fn load_views(
        dir: &Path,
        input: [usize; 2],
        max_frames: usize,
        views: Option<&[usize]>,
    ) -> Result<Self, HeatmapError> {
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
        let all: Vec<usize> = (0..ds.cameras.len().max(1)).collect();
        let views = views.unwrap_or(&all);
        if let Some(&k) = views.iter().find(|&&k| k >= all.len()) {
            return Err(HeatmapError::Data(format!(
                "{}: camera {k} asked for, the set has {}",
                dir.display(),
                all.len()
            )));
        }
        let cameras = views.len().max(1);
        let per = 3 * w * h;
        let mut pixels = vec![0.0f32; n * cameras * per];
        pixels
            .par_chunks_mut(per)
            .enumerate()
            .try_for_each(|(k, out)| {
                let rgb = ds
                    .load_camera_frame(k / cameras, views[k % cameras], sw, sh)
                    .map_err(|e| HeatmapError::Data(e.to_string()))?;
                to_input(&rgb, sw as usize, sh as usize, w, h, out);
                Ok::<(), HeatmapError>(())
            })?;
        let stamps_ns: Vec<u64> = ds.frames[..n].iter().map(|f| f.stamp_ns).collect();
        let poses = stamps_ns.iter().map(|&s| pose_at(&ds, s)).collect();
        let floors = stamps_ns.iter().map(|&s| floor_at(&ds, s)).collect();
        Ok(Self {
            input,
            cameras,
            pixels,
            poses,
            stamps_ns,
            floors,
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

    /// Camera `k`'s frames alone (a one-camera view of a rig's sets), copied; `None` for
    /// a camera the sets do not have.
    pub fn view(&self, k: usize) -> Option<Frames> {
        if k >= self.cameras {
            return None;
        }
        let per = 3 * self.input[0] * self.input[1];
        let pixels = self
            .pixels
            .chunks(per * self.cameras.max(1))
            .flat_map(|set| set[k * per..(k + 1) * per].iter().copied())
            .collect();
        Some(Frames {
            input: self.input,
            cameras: 1,
            pixels,
            poses: self.poses.clone(),
            stamps_ns: self.stamps_ns.clone(),
            floors: self.floors.clone(),
        })
    }

    /// Frame set `i`'s pixels, `cameras × 3 × h × w`.
    pub fn frame(&self, i: usize) -> &[f32] {
        let per = self.cameras * 3 * self.input[0] * self.input[1];
        &self.pixels[i * per..(i + 1) * per]
    }
}

/// Augments one CHW frame in place: brightness ×[0.7, 1.3], contrast ×[0.7, 1.3] about
/// the mean, a shift of up to ±`max_shift_px` (edges repeated), Gaussian noise up to
/// σ = 0.03.
pub fn augment(frame: &mut [f32], w: usize, h: usize, max_shift_px: usize, rng: &mut Rng) {
    let brightness = rng.range(0.7, 1.3) as f32;
    let contrast = rng.range(0.7, 1.3) as f32;
    let noise = rng.range(0.0, 0.03) as f32;
    let span = 2 * max_shift_px + 1;
    let m = max_shift_px as isize;
    let (dx, dy) = (rng.below(span) as isize - m, rng.below(span) as isize - m);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Two frame sets of three 2 × 1 views: camera k's view holds its own pixels only.
    #[test]
    fn a_view_is_one_cameras_frames() {
        let per = 3 * 2;
        let pixels: Vec<f32> = (0..2 * 3 * per).map(|i| i as f32).collect();
        let f = Frames {
            input: [2, 1],
            cameras: 3,
            pixels,
            poses: vec![Pose2::new(1.0, 2.0, 0.0), Pose2::new(3.0, 4.0, 0.0)],
            stamps_ns: vec![10, 20],
            floors: vec![0, 1],
        };
        let v = f.view(1).unwrap();
        assert_eq!(v.cameras, 1);
        assert_eq!(v.len(), 2);
        assert_eq!(v.frame(0), &f.frame(0)[per..2 * per]);
        assert_eq!(v.frame(1), &f.frame(1)[per..2 * per]);
        assert_eq!(
            (v.stamps_ns.clone(), v.floors.clone()),
            (vec![10, 20], vec![0, 1])
        );
        assert!(f.view(3).is_none());
    }
}
