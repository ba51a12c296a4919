//! Sensor sources: the simulated car park (rendered live), dataset replay and MCAP
//! recordings (`source.dataset` ending in `.mcap`). All yield one
//! time-ordered stream of events; frames are produced straight into the caller's buffer.

use anyhow::{Context, Result, bail};
use dmloc_config::{Config, SourceKind};
use dmloc_grid::MotionNoise;
use dmloc_world::dataset::{Dataset, DatasetSpec};
use dmloc_world::odometry::noisy_odometry;
use dmloc_world::trajectory::Sample;
use dmloc_world::{CameraParams, Layout, Scene};
use std::io::BufReader;
use std::path::{Path, PathBuf};

/// One thing to publish, in stamp order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// Odometry reading `i` of [`Source::odometry`].
    Odometry(usize),
    /// Ground-truth pose `i` of [`Source::ground_truth`].
    GroundTruth(usize),
    /// Camera frame `i` of [`Source::frames`].
    Frame(usize),
}

/// Where the pixels come from.
enum Pixels {
    Sim {
        scene: Box<Scene>,
        /// The rig's cameras, in frame-set order.
        cameras: Vec<CameraParams>,
    },
    Replay {
        /// Per frame set, each camera's file.
        files: Vec<Vec<PathBuf>>,
    },
    /// Frames read from an MCAP recording, packed RGB8.
    Recorded { frames: Vec<Vec<u8>> },
}

/// A source, fully planned: every pose and stamp is known before the first is published.
pub struct Source {
    /// What it is, for the log ("sim trajectory 2", "replay data/traj2", …).
    pub name: String,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Images per frame set.
    pub cameras: u32,
    /// Odometry poses in the odom frame, in stamp order.
    pub odometry: Vec<Sample>,
    /// Ground-truth poses in the map frame, in stamp order.
    pub ground_truth: Vec<Sample>,
    /// Per frame: (stamp_ns, ground-truth pose at the frame).
    pub frames: Vec<(u64, Sample)>,
    pixels: Pixels,
}

fn planar(p: &dmloc_eval::TumPose) -> Sample {
    let q = p.to_planar();
    Sample {
        stamp_ns: p.stamp_ns(),
        x_m: q.x_m,
        y_m: q.y_m,
        yaw_rad: q.yaw_rad,
        z_m: p.t[2],
    }
}

impl Source {
    /// The source `source.kind` names, opened and checked (trajectory, dataset files,
    /// frame size) before anything is published.
    pub fn from_config(cfg: &Config) -> Result<Self> {
        let s = &cfg.source;
        let [width, height] = s.frame_size;
        let mut src = match s.kind {
            SourceKind::Sim => {
                let mut spec = DatasetSpec::default_set()
                    .into_iter()
                    .find(|d| d.trajectory_id == s.trajectory)
                    .with_context(|| format!("source.trajectory = {}: the simulated car park has trajectories 1, 2 and 3", s.trajectory))?;
                // Live, trajectory 1 is rendered under its planning day only (the training
                // set's many days are for the network, not for a drive).
                spec.day_pool = None;
                spec.camera.width_px = width;
                spec.camera.height_px = height;
                spec.frame_rate_hz = s.frame_rate_hz;
                spec.odometry_rate_hz = s.odometry_rate_hz;
                if let Some(seed) = s.seed {
                    spec.odometry.seed = seed;
                }
                spec.world.floors = s.floors;
                if s.cameras == 3 {
                    spec.rig = dmloc_world::RigCamera::three_front(&spec.camera);
                }
                spec.validate().context("source")?;
                let layout = Layout::generate(&spec.world);
                let scene = Scene::new(&layout, &spec.day);
                let gt = spec.ground_truth(&scene, None)?;
                let a = spec.odometry.alpha;
                let noise = MotionNoise {
                    alpha1: a[0],
                    alpha2: a[1],
                    alpha3: a[2],
                    alpha4: a[3],
                };
                let odom = noisy_odometry(&gt, &noise, spec.odometry.seed);
                let stride = (s.odometry_rate_hz / s.frame_rate_hz).round().max(1.0) as usize;
                let frames = gt
                    .iter()
                    .step_by(stride)
                    .map(|g| (g.stamp_ns, *g))
                    .collect();
                Source {
                    name: format!("sim trajectory {}", s.trajectory),
                    width,
                    height,
                    cameras: s.cameras,
                    odometry: odom,
                    ground_truth: gt,
                    frames,
                    pixels: Pixels::Sim {
                        scene: Box::new(scene),
                        cameras: spec.cameras().into_iter().map(|c| c.camera).collect(),
                    },
                }
            }
            SourceKind::Ros2 => {
                bail!("source.kind = \"ros2\" is a live source, not a planned one")
            }
            SourceKind::Replay => {
                let dir = s
                    .dataset
                    .as_ref()
                    .context("source.dataset is required for replay")?;
                if dmloc_world::recording::is_recording(dir) {
                    if s.cameras != 1 {
                        bail!(
                            "source.cameras = {}: a recording ({}) holds one camera",
                            s.cameras,
                            dir.display()
                        );
                    }
                    Self::from_recording(dir, s.frame_size)?
                } else {
                    Self::from_dataset(dir, s.frame_size, s.cameras)?
                }
            }
        };
        if s.max_frames > 0 && src.frames.len() > s.max_frames {
            src.frames.truncate(s.max_frames);
            let last = src.frames.last().map_or(0, |f| f.0);
            src.odometry.retain(|o| o.stamp_ns <= last);
            src.ground_truth.retain(|g| g.stamp_ns <= last);
        }
        Ok(src)
    }

    /// An MCAP recording (`dmloc record`): its frames, odometry and ground truth.
    fn from_recording(dir: &Path, frame_size: [u32; 2]) -> Result<Self> {
        let [width, height] = frame_size;
        let r = dmloc_world::recording::read(dir, frame_size)
            .with_context(|| format!("source.dataset = {}", dir.display()))?;
        let frames = r
            .frames
            .iter()
            .map(|(t, _)| (*t, nearest(&r.ground_truth, *t)))
            .collect();
        Ok(Source {
            name: format!("recording {}", dir.display()),
            width,
            height,
            cameras: 1,
            odometry: r.odometry,
            ground_truth: r.ground_truth,
            frames,
            pixels: Pixels::Recorded {
                frames: r.frames.into_iter().map(|(_, px)| px).collect(),
            },
        })
    }

    /// A dataset directory: every listed frame present and a PNG, the first of
    /// `frame_size`.
    fn from_dataset(dir: &Path, frame_size: [u32; 2], cameras: u32) -> Result<Self> {
        let [width, height] = frame_size;
        let ds =
            Dataset::open(dir).with_context(|| format!("source.dataset = {}", dir.display()))?;
        if ds.cameras.len() != cameras as usize {
            bail!(
                "source.dataset = {}: frame sets of {} camera(s) ({}), but source.cameras = {cameras}",
                dir.display(),
                ds.cameras.len(),
                ds.cameras.join(", ")
            );
        }
        for f in &ds.frames {
            for path in &f.paths {
                if !path.exists() {
                    bail!(
                        "frame {} listed in {} is missing: {}",
                        f.seq,
                        dir.join("frames.csv").display(),
                        path.display()
                    );
                }
                Dataset::check_frame_file(path).with_context(|| {
                    format!(
                        "frame {} listed in {}",
                        f.seq,
                        dir.join("frames.csv").display()
                    )
                })?;
            }
        }
        // A size mismatch is a configuration error: refuse it before publishing.
        if let Some(first) = ds.frames.first() {
            let (w, h) = image::image_dimensions(&first.path)
                .with_context(|| format!("reading frame {}", first.path.display()))?;
            if (w, h) != (width, height) {
                bail!(
                    "frame {} is {w} × {h}, but source.frame_size is [{width}, {height}]",
                    first.path.display()
                );
            }
        }
        let gt: Vec<Sample> = ds.ground_truth.iter().map(planar).collect();
        let frames = ds
            .frames
            .iter()
            .map(|f| (f.stamp_ns, nearest(&gt, f.stamp_ns)))
            .collect();
        Ok(Source {
            name: format!("replay {}", dir.display()),
            width,
            height,
            cameras,
            odometry: ds.odometry.iter().map(planar).collect(),
            ground_truth: gt,
            frames,
            pixels: Pixels::Replay {
                files: ds.frames.iter().map(|f| f.paths.clone()).collect(),
            },
        })
    }

    /// Bytes of one packed RGB8 image.
    pub fn image_bytes(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }

    /// Bytes of one frame set: `cameras` packed RGB8 images back to back.
    pub fn frame_bytes(&self) -> usize {
        self.image_bytes() * self.cameras as usize
    }

    /// Every event in stamp order; at equal stamps odometry first, so a consumer has the
    /// motion up to a frame before the frame.
    pub fn events(&self) -> Vec<(u64, Event)> {
        let mut ev: Vec<(u64, u8, Event)> =
            Vec::with_capacity(self.odometry.len() + self.ground_truth.len() + self.frames.len());
        ev.extend(
            self.odometry
                .iter()
                .enumerate()
                .map(|(i, o)| (o.stamp_ns, 0, Event::Odometry(i))),
        );
        ev.extend(
            self.ground_truth
                .iter()
                .enumerate()
                .map(|(i, g)| (g.stamp_ns, 1, Event::GroundTruth(i))),
        );
        ev.extend(
            self.frames
                .iter()
                .enumerate()
                .map(|(i, f)| (f.0, 2, Event::Frame(i))),
        );
        ev.sort_by_key(|e| (e.0, e.1));
        ev.into_iter().map(|(t, _, e)| (t, e)).collect()
    }

    /// Writes frame set `i` into `out` (exactly `frame_bytes()` long, each camera's image
    /// after the one before): rendered, or decoded from its files straight into the
    /// buffer. A file that is unreadable or of the wrong size is an error naming the file.
    pub fn fill_frame(&self, i: usize, out: &mut [u8]) -> Result<()> {
        match &self.pixels {
            Pixels::Sim { scene, cameras } => {
                let g = self.frames[i].1;
                for (k, (camera, chunk)) in cameras
                    .iter()
                    .zip(out.chunks_mut(self.image_bytes()))
                    .enumerate()
                {
                    let seed = Scene::frame_noise_seed(i as u64, k);
                    scene.render_at_into(camera, [g.x_m, g.y_m, g.z_m], g.yaw_rad, seed, chunk);
                }
                Ok(())
            }
            Pixels::Recorded { frames } => {
                out.copy_from_slice(&frames[i]);
                Ok(())
            }
            Pixels::Replay { files } => {
                for (path, chunk) in files[i].iter().zip(out.chunks_mut(self.image_bytes())) {
                    self.decode_into(path, chunk)?;
                }
                Ok(())
            }
        }
    }

    /// Decodes one PNG of this source's size into `out`.
    fn decode_into(&self, path: &Path, out: &mut [u8]) -> Result<()> {
        use image::ImageDecoder;
        Dataset::check_frame_file(path)?;
        let file = std::fs::File::open(path)
            .with_context(|| format!("opening frame {}", path.display()))?;
        let decoder = image::codecs::png::PngDecoder::new(BufReader::new(file))
            .with_context(|| format!("reading frame {}", path.display()))?;
        let (w, h) = decoder.dimensions();
        if (w, h) != (self.width, self.height) || decoder.color_type() != image::ColorType::Rgb8 {
            bail!(
                "frame {} is {w} × {h} {:?}, source.frame_size is {} × {} RGB8",
                path.display(),
                decoder.color_type(),
                self.width,
                self.height
            );
        }
        decoder
            .read_image(out)
            .with_context(|| format!("decoding frame {}", path.display()))?;
        Ok(())
    }
}

/// The sample nearest in time (the list is sorted by stamp).
fn nearest(samples: &[Sample], stamp_ns: u64) -> Sample {
    let i = samples.partition_point(|s| s.stamp_ns < stamp_ns);
    let cands = [i.checked_sub(1), Some(i).filter(|&i| i < samples.len())];
    cands
        .into_iter()
        .flatten()
        .map(|k| samples[k])
        .min_by_key(|s| s.stamp_ns.abs_diff(stamp_ns))
        .unwrap_or(Sample {
            stamp_ns,
            x_m: f64::NAN,
            y_m: f64::NAN,
            yaw_rad: f64::NAN,
            z_m: f64::NAN,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A live drive renders the pixels its dataset holds, every camera of the rig (each
    /// camera its own sensor noise in both), so `dmloc demo` on the simulator equals
    /// `dmloc evaluate` on the written set.
    #[test]
    fn the_live_rig_renders_what_its_dataset_holds() {
        let cfg = Config::embedded_rig().unwrap();
        let mut spec = DatasetSpec::default_set()
            .into_iter()
            .find(|d| d.trajectory_id == cfg.source.trajectory)
            .unwrap();
        spec.world.floors = cfg.source.floors;
        spec.rig = dmloc_world::RigCamera::three_front(&spec.camera);
        spec.max_frames = 3;
        let dir = std::env::temp_dir().join(format!("dmloc-live-rig-{}", std::process::id()));
        dmloc_world::dataset::write_dataset(&dir, &spec, &|_, _| {}).unwrap();
        let ds = Dataset::open(&dir).unwrap();
        let src = Source::from_config(&cfg).unwrap();
        assert_eq!(src.cameras, 3);
        let [w, h] = cfg.source.frame_size;
        let mut live = vec![0u8; src.frame_bytes()];
        for i in 0..3 {
            src.fill_frame(i, &mut live).unwrap();
            let written = ds.load_frame_set(i, w, h).unwrap().concat();
            assert_eq!(written.len(), live.len());
            let differ = written.iter().zip(&live).filter(|(a, b)| a != b).count();
            assert_eq!(differ, 0, "frame set {i}: {differ} bytes differ");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
