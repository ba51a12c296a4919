//! The dataset format on disk, written by `dmloc simulate` and read by replay, training and
//! evaluation. A user can bring their own data in the same format.
//!
//! ```text
//! DIR/frames/000000.png …   camera images (RGB8 PNG, all the same size)
//! DIR/frames.csv             seq,stamp_ns,file
//! DIR/groundtruth.tum        stamp tx ty tz qx qy qz qw (map frame; tz the height)
//! DIR/odometry.tum           the same for odometry (odom = map at the first pose, planar)
//! DIR/map.toml               grid geometry: origin_m, cell_m, size_cells, extent_m
//! DIR/world.toml             everything needed to regenerate the data (simulated sets)
//! ```
//!
//! A rig's set has a folder per camera, `DIR/frames/NAME/000000.png`, and `frames.csv`
//! names the cameras in its header (`seq,stamp_ns,centre,left,right`), one file each.

use crate::WorldError;
use crate::layout::Layout;
use crate::odometry::noisy_odometry;
use crate::params::{CameraParams, DayParams, RigCamera, WorldParams};
use crate::render::Scene;
use crate::routes;
use crate::trajectory::Sample;
use dmloc_eval::tum::{TumPose, read_tum, write_tum};
use dmloc_geometry::{MotionNoise, Pose2};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Which drive a simulated dataset follows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Route {
    /// Trajectory 1: every aisle both ways, twice.
    Training,
    /// Trajectory 1 with a lap round each floor's outer aisles, so every cross aisle is
    /// driven end to end (several storeys; one storey: as `Training`).
    TrainingLaps,
    /// Trajectory 2: a new order, parking and reversing.
    TestA,
    /// Trajectory 3: a three-point turn and yet another order.
    TestB,
    /// The validation drive (`valdrive`): a fourth order in its own lane, for tuning.
    Validation,
    /// A path given as a TUM file (stored beside the dataset as `path.tum`).
    File(PathBuf),
}

/// Odometry simulation: Thrun's model, variance form, sampled at every odometry step.
///
/// The default is a good wheel odometry: over trajectory 2 (≈ 500 m) it drifts to an ATE of
/// about 10 m, the order of the paper's raw odometry (5–25 m). nav2's α = 0.2 are a
/// filter's deliberately pessimistic per-update noise; drawn at 50 Hz they drift ≈ 80 m
/// over the same drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometrySim {
    /// α1..α4 of Thrun's odometry model, variance form.
    pub alpha: [f64; 4],
    /// Seed of the noise draws.
    pub seed: u64,
}

impl Default for OdometrySim {
    fn default() -> Self {
        Self {
            alpha: [0.05, 0.002, 0.05, 0.005],
            seed: 1,
        }
    }
}

/// Many days for one drive: each frame is rendered under one of `days` random days
/// ([`DayParams::random`]) with its own camera mounting jitter, so a network trained on
/// the set sees the same path under many cars, lights and mountings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DayPool {
    /// Number of random days (1 ..= 1024).
    pub days: u32,
    /// Seed of the days and of which frame gets which day.
    pub seed: u64,
    /// Camera height jitter per day, ± metres.
    pub height_jitter_m: f64,
    /// Camera pitch jitter per day, ± degrees.
    pub pitch_jitter_deg: f64,
    /// Each frame's viewpoint moved sideways by up to ± this (metres, across the heading),
    /// so the network sees the aisles from off the drive's line (other drives, parking,
    /// turns). The frame's ground truth is the moved pose; the odometry stays the drive's.
    /// Absent in a file: 0.
    #[serde(default)]
    pub lateral_jitter_m: f64,
    /// Each frame's heading turned by up to ± this (degrees), likewise.
    #[serde(default)]
    pub yaw_jitter_deg: f64,
}

impl Default for DayPool {
    fn default() -> Self {
        Self {
            days: 32,
            seed: 100,
            height_jitter_m: 0.08,
            pitch_jitter_deg: 2.0,
            // Off by default: the committed model was trained without it (README).
            lateral_jitter_m: 0.0,
            yaw_jitter_deg: 0.0,
        }
    }
}

impl DayPool {
    /// The most days a pool may have (each is a scene in memory).
    pub const MAX_DAYS: u32 = 1024;

    /// The view jitter of `valview` (and of a training set that asks for it): ± 1.5 m
    /// aside, ± 20° turned.
    pub const VIEW_JITTER: (f64, f64) = (1.5, 20.0);

    /// Day `k` of the pool and its camera.
    pub fn day(&self, k: u32, camera: &CameraParams) -> (DayParams, CameraParams) {
        let seed = self.seed.wrapping_mul(1_000_003).wrapping_add(k as u64);
        (
            DayParams::random(seed),
            camera.jittered(seed, self.height_jitter_m, self.pitch_jitter_deg),
        )
    }

    /// Frame `seq`'s viewpoint: `pose` moved sideways and turned by the pool's view jitter,
    /// shrunk (½, ¼, then none) until `free(x, y)` holds for the vehicle there.
    pub fn jittered_view(&self, seq: usize, pose: Pose2, free: impl Fn(f64, f64) -> bool) -> Pose2 {
        if self.lateral_jitter_m == 0.0 && self.yaw_jitter_deg == 0.0 {
            return pose;
        }
        let mut rng = crate::rng::Rng::derive(self.seed ^ 0x71E7, seq as u64);
        let side = rng.range(-1.0, 1.0) * self.lateral_jitter_m;
        let turn = rng.range(-1.0, 1.0) * self.yaw_jitter_deg.to_radians();
        let Pose2 {
            x_m: x,
            y_m: y,
            yaw_rad: yaw,
        } = pose;
        let (sn, cs) = yaw.sin_cos();
        for scale in [1.0, 0.5, 0.25] {
            let (jx, jy) = (x - sn * side * scale, y + cs * side * scale);
            if free(jx, jy) {
                return Pose2::new(jx, jy, yaw + turn * scale);
            }
        }
        pose
    }

    /// Which day frame `seq` is rendered under.
    pub fn pick(&self, seq: usize) -> u32 {
        crate::rng::Rng::derive(self.seed ^ 0xDA75, seq as u64).below(self.days as usize) as u32
    }
}

/// `world.toml`: everything that defines a simulated dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    /// 1, 2 or 3 for the default set; any number for others.
    pub trajectory_id: u32,
    /// Which drive the dataset follows.
    pub route: Route,
    /// Camera frames per second.
    pub frame_rate_hz: f64,
    /// Ground-truth and odometry samples per second: a whole multiple of `frame_rate_hz`.
    pub odometry_rate_hz: f64,
    /// Cell size of the grid geometry written to `map.toml`.
    pub map_cell_m: f64,
    /// The building.
    #[serde(default)]
    pub world: WorldParams,
    /// The day the drive is planned in, and rendered in without a `day_pool`.
    #[serde(default)]
    pub day: DayParams,
    /// The camera.
    #[serde(default)]
    pub camera: CameraParams,
    /// The simulated odometry's noise.
    #[serde(default)]
    pub odometry: OdometrySim,
    /// Keep only the first this many frames (0 = all): small sets for tests.
    #[serde(default)]
    pub max_frames: usize,
    /// Render every frame under one of many random days instead of `day` (training sets);
    /// the drive itself is planned in `day`'s scene.
    #[serde(default)]
    pub day_pool: Option<DayPool>,
    /// A rig of several cameras instead of `camera` (e.g. [`RigCamera::three_front`]):
    /// every time step is a frame set, one image per camera, in `frames/NAME/`. Empty:
    /// the one `camera`, its frames in `frames/`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rig: Vec<RigCamera>,
}

impl DatasetSpec {
    /// Validation: trajectory 1's path under one held-out random day (a pool of one day
    /// with its own seed) and its own odometry noise, so a model is selected, and the
    /// filter tuned, on a day and a drive nothing was trained on.
    pub fn validation() -> DatasetSpec {
        let mut spec = Self::default_set().remove(0);
        spec.trajectory_id = 4;
        spec.odometry.seed = 14;
        spec.day_pool = Some(DayPool {
            days: 1,
            seed: 900,
            lateral_jitter_m: 0.0,
            yaw_jitter_deg: 0.0,
            ..DayPool::default()
        });
        spec
    }

    /// The network's validation set: the validation drive's frames seen from jittered
    /// viewpoints (as the training set's), on the held-out day, so a model is chosen by
    /// how it sees the car park from off the training line too. Its ground truth jumps
    /// from frame to frame: for single-frame scores, not for a filter.
    pub fn validation_views() -> DatasetSpec {
        let mut spec = Self::validation();
        spec.trajectory_id = 5;
        if let Some(pool) = spec.day_pool.as_mut() {
            (pool.lateral_jitter_m, pool.yaw_jitter_deg) = DayPool::VIEW_JITTER;
        }
        spec
    }

    /// The validation drive (`valdrive`): a path of its own (neither trajectory 1's nor a
    /// test drive's, see [`crate::routes::validation`]) on another held-out day with its
    /// own odometry noise. `val` is trajectory 1's path, and a filter tuned there meets
    /// the network on the views it was trained on; here, as on the test drives, it meets
    /// it off the training line.
    pub fn validation_drive() -> DatasetSpec {
        let mut spec = Self::validation();
        spec.trajectory_id = 6;
        spec.route = Route::Validation;
        spec.odometry.seed = 16;
        if let Some(pool) = spec.day_pool.as_mut() {
            pool.seed = 901;
        }
        spec
    }

    /// The default set: 1 trains (every frame under one of 32 random days), 2 and 3 test,
    /// each on a day of its own: 2 has other parked cars, 3 is another day (other cars,
    /// dimmer and warmer light, more lights off).
    pub fn default_set() -> Vec<DatasetSpec> {
        let base = DatasetSpec {
            trajectory_id: 1,
            route: Route::Training,
            frame_rate_hz: 10.0,
            odometry_rate_hz: 50.0,
            map_cell_m: 0.5,
            world: WorldParams::default(),
            day: DayParams::default(),
            camera: CameraParams::default(),
            odometry: OdometrySim {
                seed: 11,
                ..OdometrySim::default()
            },
            max_frames: 0,
            day_pool: None,
            rig: Vec::new(),
        };
        vec![
            DatasetSpec {
                day_pool: Some(DayPool::default()),
                ..base.clone()
            },
            DatasetSpec {
                trajectory_id: 2,
                route: Route::TestA,
                day: DayParams {
                    seed: 2,
                    ..DayParams::default()
                },
                odometry: OdometrySim {
                    seed: 12,
                    ..OdometrySim::default()
                },
                ..base.clone()
            },
            DatasetSpec {
                trajectory_id: 3,
                route: Route::TestB,
                day: DayParams {
                    seed: 3,
                    occupancy: 0.6,
                    light_gain: 0.75,
                    lights_off: 0.2,
                    tint: [1.05, 0.95, 0.8],
                },
                odometry: OdometrySim {
                    seed: 13,
                    ..OdometrySim::default()
                },
                ..base
            },
        ]
    }

    /// Checks the rates, the map cell, the camera size and the day pool's bounds.
    pub fn validate(&self) -> Result<(), WorldError> {
        let ratio = self.odometry_rate_hz / self.frame_rate_hz;
        if !(self.frame_rate_hz > 0.0 && self.odometry_rate_hz > 0.0)
            || (ratio - ratio.round()).abs() > 1e-9
            || ratio < 1.0
        {
            return Err(WorldError::Invalid(format!(
                "odometry_rate_hz ({}) must be a whole multiple of frame_rate_hz ({})",
                self.odometry_rate_hz, self.frame_rate_hz
            )));
        }
        if self.map_cell_m.is_nan() || self.map_cell_m <= 0.0 {
            return Err(WorldError::Invalid(format!(
                "map_cell_m must be > 0, got {}",
                self.map_cell_m
            )));
        }
        let w = &self.world;
        if !(1..=12).contains(&w.floors) {
            return Err(WorldError::Invalid(format!(
                "world.floors must be in 1 ..= 12, got {}",
                w.floors
            )));
        }
        if w.floors >= 2 && !(w.storey_m.is_finite() && w.storey_m > w.ceiling_m) {
            return Err(WorldError::Invalid(format!(
                "world.storey_m ({}) must be more than world.ceiling_m ({}): the slab between storeys",
                w.storey_m, w.ceiling_m
            )));
        }
        if self.camera.width_px == 0 || self.camera.height_px == 0 {
            return Err(WorldError::Invalid("camera size must be ≥ 1 × 1".into()));
        }
        for (k, c) in self.rig.iter().enumerate() {
            let name_ok = !c.name.is_empty()
                && c.name.len() <= 32
                && c.name
                    .bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_');
            if !name_ok || c.name == "file" {
                return Err(WorldError::Invalid(format!(
                    "rig[{k}].name = {:?}: 1 to 32 of [a-z0-9_], not \"file\"",
                    c.name
                )));
            }
            if self.rig[..k].iter().any(|o| o.name == c.name) {
                return Err(WorldError::Invalid(format!(
                    "rig[{k}].name = {:?} is used twice",
                    c.name
                )));
            }
            let (w, h) = (c.camera.width_px, c.camera.height_px);
            if (w, h) != (self.rig[0].camera.width_px, self.rig[0].camera.height_px)
                || w == 0
                || h == 0
            {
                return Err(WorldError::Invalid(format!(
                    "rig[{k}].camera is {w} × {h}: every camera of a rig has the first one's size (≥ 1 × 1)"
                )));
            }
        }
        if self.rig.len() > Self::MAX_CAMERAS {
            return Err(WorldError::Invalid(format!(
                "rig has {} cameras, at most {}",
                self.rig.len(),
                Self::MAX_CAMERAS
            )));
        }
        if let Some(pool) = &self.day_pool {
            if pool.days == 0 || pool.days > DayPool::MAX_DAYS {
                return Err(WorldError::Invalid(format!(
                    "day_pool.days must be in 1 ..= {}, got {}",
                    DayPool::MAX_DAYS,
                    pool.days
                )));
            }
            let ok = |v: f64, hi: f64| v.is_finite() && (0.0..=hi).contains(&v);
            if !ok(pool.height_jitter_m, 0.5) || !ok(pool.pitch_jitter_deg, 10.0) {
                return Err(WorldError::Invalid(format!(
                    "day_pool jitter out of range (height 0 ..= 0.5 m, pitch 0 ..= 10°): {} m, {}°",
                    pool.height_jitter_m, pool.pitch_jitter_deg
                )));
            }
            if !ok(pool.lateral_jitter_m, 5.0) || !ok(pool.yaw_jitter_deg, 180.0) {
                return Err(WorldError::Invalid(format!(
                    "day_pool view jitter out of range (lateral 0 ..= 5 m, yaw 0 ..= 180°): {} m, {}°",
                    pool.lateral_jitter_m, pool.yaw_jitter_deg
                )));
            }
        }
        Ok(())
    }

    /// The most cameras a rig may have.
    pub const MAX_CAMERAS: usize = 8;

    /// The cameras every frame set holds: the rig's, or the one `camera` (named `file`,
    /// the column of a single-camera `frames.csv`).
    pub fn cameras(&self) -> Vec<RigCamera> {
        if self.rig.is_empty() {
            vec![RigCamera {
                name: "file".into(),
                camera: self.camera.clone(),
            }]
        } else {
            self.rig.clone()
        }
    }

    fn odometry_period_ns(&self) -> u64 {
        (1e9 / self.odometry_rate_hz).round() as u64
    }

    fn frame_stride(&self) -> usize {
        (self.odometry_rate_hz / self.frame_rate_hz).round() as usize
    }

    /// Ground truth at the odometry rate, for the scene of this spec's day.
    pub fn ground_truth(
        &self,
        scene: &Scene,
        dir: Option<&Path>,
    ) -> Result<Vec<Sample>, WorldError> {
        let period = self.odometry_period_ns();
        Ok(match &self.route {
            Route::Training => routes::training(scene, period),
            Route::TrainingLaps => routes::training_with_laps(scene, period),
            Route::TestA => routes::test_a(scene, period),
            Route::TestB => routes::test_b(scene, period),
            Route::Validation => routes::validation(scene, period),
            Route::File(p) => {
                let p = match dir {
                    Some(d) if p.is_relative() => d.join(p),
                    _ => p.clone(),
                };
                let poses = read_tum(&p).map_err(|e| WorldError::File {
                    path: p.display().to_string(),
                    message: e.to_string(),
                })?;
                // A path's height is snapped to the building's surfaces (a one-storey
                // building has only its floor).
                let lay = scene.layout();
                let mut s = resample(&poses, period);
                for p in &mut s {
                    p.z_m = if lay.floors() >= 2 {
                        lay.surface_z_m(p.x_m, p.y_m, p.z_m)
                    } else {
                        0.0
                    };
                }
                s
            }
        })
    }
}

/// `map.toml`: the grid geometry that covers the world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapInfo {
    /// Map-frame position of the outer corner of cell (0, 0), metres.
    pub origin_m: [f64; 2],
    /// Side of one square cell, metres.
    pub cell_m: f64,
    /// Cells along x and y.
    pub size_cells: [usize; 2],
    /// Size of the covered region along x and y, metres.
    pub extent_m: [f64; 2],
}

/// Resamples a TUM path at `period_ns` by linear interpolation (heading along the shorter
/// arc), from its first to its last stamp.
pub fn resample(poses: &[TumPose], period_ns: u64) -> Vec<Sample> {
    let planar: Vec<(u64, Pose2, f64)> = poses
        .iter()
        .map(|p| (p.stamp_ns(), p.to_planar(), p.t[2]))
        .collect();
    let (Some(first), Some(last)) = (planar.first(), planar.last()) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut j = 0;
    let mut t = first.0;
    while t <= last.0 {
        while j + 1 < planar.len() && planar[j + 1].0 <= t {
            j += 1;
        }
        let (ta, a, za) = planar[j];
        let s = if j + 1 < planar.len() {
            let (tb, b, zb) = planar[j + 1];
            let f = (t - ta) as f64 / (tb - ta).max(1) as f64;
            Sample {
                stamp_ns: t,
                x_m: a.x_m + f * (b.x_m - a.x_m),
                y_m: a.y_m + f * (b.y_m - a.y_m),
                yaw_rad: dmloc_geometry::wrap_angle(
                    a.yaw_rad + f * dmloc_geometry::wrap_angle(b.yaw_rad - a.yaw_rad),
                ),
                z_m: za + f * (zb - za),
            }
        } else {
            Sample {
                stamp_ns: t,
                x_m: a.x_m,
                y_m: a.y_m,
                yaw_rad: a.yaw_rad,
                z_m: za,
            }
        };
        out.push(s);
        t += period_ns;
    }
    out
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> WorldError {
    WorldError::File {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// TUM poses of samples: planar, with the height (the floor, or a ramp's) as tz.
fn to_tum(samples: &[Sample]) -> Vec<TumPose> {
    samples
        .iter()
        .map(|s| {
            let mut p = TumPose::from_planar(s.stamp_ns, &Pose2::new(s.x_m, s.y_m, s.yaw_rad));
            p.t[2] = s.z_m;
            p
        })
        .collect()
}

/// What writing a dataset produced.
#[derive(Debug, Clone)]
pub struct Written {
    /// Number of frames written.
    pub frames: usize,
    /// The drive's ground truth at the odometry rate, up to the last frame.
    pub ground_truth: Vec<Sample>,
    /// The noisy odometry at the same stamps, `odom` frame (which is `map` at the first sample).
    pub odometry: Vec<Sample>,
    /// Stamp of the last ground-truth sample, seconds.
    pub duration_s: f64,
}

/// Renders and writes one dataset into `dir`, calling `progress(done, total)` as frames
/// are written. Same spec → byte-identical files.
pub fn write_dataset(
    dir: &Path,
    spec: &DatasetSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Written, WorldError> {
    spec.validate()?;
    let frames_dir = dir.join("frames");
    std::fs::create_dir_all(&frames_dir).map_err(|e| io_err(&frames_dir, e))?;
    let layout = Layout::generate(&spec.world);
    let scene = Scene::new(&layout, &spec.day);
    let mut spec_out = spec.clone();
    if let Route::File(p) = &spec.route {
        // Keep the path with the data so world.toml regenerates it.
        let dst = dir.join("path.tum");
        std::fs::copy(p, &dst).map_err(|e| io_err(p, e))?;
        spec_out.route = Route::File(PathBuf::from("path.tum"));
    }
    let gt = spec.ground_truth(&scene, None)?;
    let a = spec.odometry.alpha;
    let noise = MotionNoise {
        alpha1: a[0],
        alpha2: a[1],
        alpha3: a[2],
        alpha4: a[3],
    };
    let stride = spec.frame_stride();
    let mut frame_idx: Vec<usize> = (0..gt.len()).step_by(stride).collect();
    if spec.max_frames > 0 {
        frame_idx.truncate(spec.max_frames);
    }
    let gt_used: Vec<Sample> = match frame_idx.last() {
        Some(&last) => gt[..=last].to_vec(),
        None => Vec::new(),
    };
    let odom = noisy_odometry(&gt_used, &noise, spec.odometry.seed);
    let total = frame_idx.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let rig = spec.cameras();
    let single = spec.rig.is_empty();
    let cams: Vec<CameraParams> = rig.iter().map(|c| c.camera.clone()).collect();
    // Where each camera's frames go: `frames/` for one camera, `frames/NAME/` in a rig.
    let cam_dirs: Vec<(PathBuf, String)> = rig
        .iter()
        .map(|c| {
            if single {
                (frames_dir.clone(), "frames".to_string())
            } else {
                (frames_dir.join(&c.name), format!("frames/{}", c.name))
            }
        })
        .collect();
    for (d, _) in &cam_dirs {
        std::fs::create_dir_all(d).map_err(|e| io_err(d, e))?;
    }
    // The pool's days: one scene and one rig mounting each (the rig moves as one: every
    // camera gets the day's height and pitch offsets).
    let pool: Vec<(Scene, Vec<CameraParams>)> = match &spec.day_pool {
        Some(p) => (0..p.days)
            .into_par_iter()
            .map(|k| {
                let day = p.day(k, &cams[0]).0;
                let mounted = cams.iter().map(|c| p.day(k, c).1).collect();
                (Scene::new(&layout, &day), mounted)
            })
            .collect(),
        None => Vec::new(),
    };
    // Each frame's viewpoint (the drive's pose, or a jittered one for a pool with view
    // jitter): rendered, and the frame's ground truth.
    let views: Vec<Sample> = frame_idx
        .iter()
        .enumerate()
        .map(|(seq, &i)| {
            let s = gt_used[i];
            let floor = layout.floor_of_z(s.z_m);
            match &spec.day_pool {
                Some(p) => {
                    let Pose2 { x_m, y_m, yaw_rad } =
                        p.jittered_view(seq, Pose2::new(s.x_m, s.y_m, s.yaw_rad), |x, y| {
                            !scene.collides_on(x, y, floor, 1.0)
                                && x > 1.0
                                && y > 1.0
                                && x < spec.world.size_m[0] - 1.0
                                && y < spec.world.size_m[1] - 1.0
                        });
                    Sample {
                        x_m,
                        y_m,
                        yaw_rad,
                        z_m: layout.surface_z_m(x_m, y_m, s.z_m),
                        ..s
                    }
                }
                None => s,
            }
        })
        .collect();
    frame_idx
        .par_iter()
        .enumerate()
        .try_for_each_init(Vec::new, |buf, (seq, _)| {
            let s = &views[seq];
            // A pool day whose cars stand where the drive goes (it parks in a bay that is
            // free on the planning day) falls back to the planning day for that frame.
            let (sc, cs) = match &spec.day_pool {
                Some(p) => {
                    let (sc, cs) = &pool[p.pick(seq) as usize];
                    let (sy, cy) = s.yaw_rad.sin_cos();
                    let floor = layout.floor_of_z(s.z_m);
                    let blocked = sc.collides_on(s.x_m, s.y_m, floor, 1.0)
                        || cs.iter().any(|c| {
                            let camx = s.x_m + c.forward_m * cy - c.left_m * sy;
                            let camy = s.y_m + c.forward_m * sy + c.left_m * cy;
                            sc.collides_on(camx, camy, floor, 0.3)
                        });
                    if blocked { (&scene, &cams) } else { (sc, cs) }
                }
                None => (&scene, &cams),
            };
            for (k, (c, (d, _))) in cs.iter().zip(&cam_dirs).enumerate() {
                let noise_seed = Scene::frame_noise_seed(seq as u64, k);
                sc.render_at(c, [s.x_m, s.y_m, s.z_m], s.yaw_rad, noise_seed, buf);
                let path = d.join(format!("{seq:06}.png"));
                image::save_buffer(&path, buf, c.width_px, c.height_px, image::ColorType::Rgb8)
                    .map_err(|e| io_err(&path, e))?;
            }
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(n, total);
            Ok::<(), WorldError>(())
        })?;
    let mut csv = String::from("seq,stamp_ns");
    for c in &rig {
        csv.push(',');
        csv.push_str(&c.name);
    }
    csv.push('\n');
    for (seq, &i) in frame_idx.iter().enumerate() {
        csv.push_str(&format!("{seq},{}", gt_used[i].stamp_ns));
        for (_, rel) in &cam_dirs {
            csv.push_str(&format!(",{rel}/{seq:06}.png"));
        }
        csv.push('\n');
    }
    let p = dir.join("frames.csv");
    std::fs::write(&p, csv).map_err(|e| io_err(&p, e))?;
    // The frames' ground truth is where each was seen from.
    let mut gt_out = gt_used.clone();
    for (seq, &i) in frame_idx.iter().enumerate() {
        gt_out[i] = views[seq];
    }
    let p = dir.join("groundtruth.tum");
    write_tum(&p, &to_tum(&gt_out)).map_err(|e| io_err(&p, e))?;
    let p = dir.join("odometry.tum");
    write_tum(&p, &to_tum(&odom)).map_err(|e| io_err(&p, e))?;
    let [w, h] = spec.world.size_m;
    let size_cells = [
        (w / spec.map_cell_m).ceil() as usize,
        (h / spec.map_cell_m).ceil() as usize,
    ];
    let map = MapInfo {
        origin_m: [0.0, 0.0],
        cell_m: spec.map_cell_m,
        size_cells,
        extent_m: [w, h],
    };
    let p = dir.join("map.toml");
    std::fs::write(&p, toml::to_string(&map).map_err(|e| io_err(&p, e))?)
        .map_err(|e| io_err(&p, e))?;
    let p = dir.join("world.toml");
    let text = format!(
        "# Regenerates this dataset: dmloc simulate --world world.toml --out DIR\n{}",
        toml::to_string(&spec_out).map_err(|e| io_err(&p, e))?
    );
    std::fs::write(&p, text).map_err(|e| io_err(&p, e))?;
    let duration_s = gt_used.last().map_or(0.0, |s| s.stamp_ns as f64 * 1e-9);
    Ok(Written {
        frames: total,
        ground_truth: gt_used,
        odometry: odom,
        duration_s,
    })
}

/// One line of `frames.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameEntry {
    /// Frame number, from 0.
    pub seq: u64,
    /// Capture stamp, ns.
    pub stamp_ns: u64,
    /// The image file: `dir` joined with the entry in `frames.csv` (the first camera's).
    pub path: PathBuf,
    /// Every camera's image of this time step, in `Dataset::cameras` order (`path` first).
    pub paths: Vec<PathBuf>,
}

/// A dataset directory, read.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The dataset directory.
    pub dir: PathBuf,
    /// The frames, in `frames.csv` order.
    pub frames: Vec<FrameEntry>,
    /// The cameras, as `frames.csv`'s header names them (`file` for one camera).
    pub cameras: Vec<String>,
    /// `groundtruth.tum`: the vehicle's poses, map frame.
    pub ground_truth: Vec<TumPose>,
    /// `odometry.tum`: the odometry poses, `odom` frame.
    pub odometry: Vec<TumPose>,
    /// `map.toml`: the grid geometry that covers the world.
    pub map: MapInfo,
    /// Present for simulated sets.
    pub spec: Option<DatasetSpec>,
}

impl Dataset {
    /// Reads the dataset in `dir`. Every frame listed in `frames.csv` must stay inside
    /// `dir`: an absolute path, a `..` component or a symlink that leads out of it is
    /// refused with an error naming frames.csv, the line and the entry. The text files are
    /// read with a size limit and only if they are regular files.
    pub fn open(dir: &Path) -> Result<Self, WorldError> {
        /// frames.csv: about 30 bytes a frame, so this is millions of frames.
        const FRAMES_CSV_MAX_BYTES: u64 = 256 << 20;
        /// map.toml and world.toml: a few KiB each.
        const TOML_MAX_BYTES: u64 = 1 << 20;
        let read = |path: &Path, limit: u64| {
            dmloc_config::read_limited(path, limit).map_err(|e| io_err(path, e))
        };
        let csv_path = dir.join("frames.csv");
        let text = read(&csv_path, FRAMES_CSV_MAX_BYTES)?;
        let root = dir.canonicalize().map_err(|e| io_err(dir, e))?;
        let mut frames = Vec::new();
        // The header names the cameras: `seq,stamp_ns,file` for one, `seq,stamp_ns,left,
        // centre,right` for a rig; no header is one camera.
        let mut cameras = vec!["file".to_string()];
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if n == 0 && line.starts_with("seq") {
                let cols: Vec<&str> = line.split(',').map(str::trim).collect();
                if cols.len() == 3 {
                    // One camera, whatever the header calls its columns (as always).
                    continue;
                }
                let names = &cols[2.min(cols.len())..];
                let repeated = names
                    .iter()
                    .enumerate()
                    .any(|(k, c)| names[..k].contains(c));
                if cols.len() < 3
                    || cols[0] != "seq"
                    || cols[1] != "stamp_ns"
                    || names.iter().any(|c| c.is_empty())
                    || repeated
                    || names.len() > DatasetSpec::MAX_CAMERAS
                {
                    return Err(WorldError::File {
                        path: format!("{}:1", csv_path.display()),
                        message: format!(
                            "header {line:?}: expected seq,stamp_ns then one column per camera, each named once (at most {})",
                            DatasetSpec::MAX_CAMERAS
                        ),
                    });
                }
                cameras = cols[2..].iter().map(|c| c.to_string()).collect();
                continue;
            }
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let expected = format!("seq,stamp_ns,{}", cameras.join(","));
            let bad = |what: &str| WorldError::File {
                path: format!("{}:{}", csv_path.display(), n + 1),
                message: format!("{what} in {line:?} (expected {expected})"),
            };
            let mut it = line.split(',');
            let seq = it
                .next()
                .and_then(|v| v.trim().parse::<u64>().ok())
                .ok_or_else(|| bad("bad seq"))?;
            let stamp_ns = it
                .next()
                .and_then(|v| v.trim().parse::<u64>().ok())
                .ok_or_else(|| bad("bad stamp_ns"))?;
            let files: Vec<&str> = it.by_ref().take(cameras.len()).map(str::trim).collect();
            if files.len() < cameras.len() || files.iter().any(|f| f.is_empty()) {
                return Err(bad("missing file"));
            }
            if it.next().is_some() {
                return Err(bad("too many fields"));
            }
            if let Some(prev) = frames.last().map(|f: &FrameEntry| f.stamp_ns)
                && stamp_ns < prev
            {
                return Err(bad("stamps go backwards"));
            }
            let mut paths = Vec::with_capacity(files.len());
            for file in files {
                // Inside the dataset directory, as written and as resolved: no absolute path,
                // no `..`, no symlink (of the file or a directory on the way) leading out.
                let rel = Path::new(file);
                let outside = |why: &str| {
                    bad(&format!(
                        "file {file:?} {why}: frames must stay inside {}",
                        dir.display()
                    ))
                };
                if rel.is_absolute() {
                    return Err(outside("is an absolute path"));
                }
                if rel.components().any(|c| {
                    !matches!(
                        c,
                        std::path::Component::Normal(_) | std::path::Component::CurDir
                    )
                }) {
                    return Err(outside("leaves the directory (`..`)"));
                }
                let path = dir.join(rel);
                // What exists of it (the file, else the nearest directory above it) resolved.
                let resolved = path
                    .ancestors()
                    .find_map(|a| a.canonicalize().ok())
                    .unwrap_or_else(|| root.clone());
                if !resolved.starts_with(&root) {
                    return Err(outside(&format!(
                        "resolves to {} through a symlink",
                        resolved.display()
                    )));
                }
                paths.push(path);
            }
            frames.push(FrameEntry {
                seq,
                stamp_ns,
                path: paths[0].clone(),
                paths,
            });
        }
        let tum = |name: &str| {
            let p = dir.join(name);
            read_tum(&p).map_err(|e| io_err(&p, e))
        };
        let ground_truth = tum("groundtruth.tum")?;
        let odometry = tum("odometry.tum")?;
        let map_path = dir.join("map.toml");
        let map_text = read(&map_path, TOML_MAX_BYTES)?;
        let map: MapInfo = toml::from_str(&map_text).map_err(|e| io_err(&map_path, e))?;
        let spec_path = dir.join("world.toml");
        // Optional (a user's own data has none), but one that is there must be readable.
        let spec = match std::fs::symlink_metadata(&spec_path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            _ => Some(
                toml::from_str(&read(&spec_path, TOML_MAX_BYTES)?)
                    .map_err(|e| io_err(&spec_path, e))?,
            ),
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            frames,
            cameras,
            ground_truth,
            odometry,
            map,
            spec,
        })
    }

    /// Loads frame `i` as RGB8, refusing a file that is unreadable or not `width × height`.
    /// Only a regular file of at most [`Dataset::FRAME_MAX_BYTES`] is decoded. In a rig's
    /// set this is the first camera's image; [`Dataset::load_frame_set`] loads them all.
    pub fn load_frame(&self, i: usize, width: u32, height: u32) -> Result<Vec<u8>, WorldError> {
        self.load_camera_frame(i, 0, width, height)
    }

    /// Loads camera `camera`'s image of frame set `i` (see [`Dataset::load_frame`]).
    pub fn load_camera_frame(
        &self,
        i: usize,
        camera: usize,
        width: u32,
        height: u32,
    ) -> Result<Vec<u8>, WorldError> {
        let f = self.frames.get(i).ok_or_else(|| {
            WorldError::Invalid(format!("no frame {i} in {}", self.dir.display()))
        })?;
        let path = f.paths.get(camera).ok_or_else(|| {
            WorldError::Invalid(format!(
                "no camera {camera} in {} (its cameras: {})",
                self.dir.display(),
                self.cameras.join(", ")
            ))
        })?;
        Self::check_frame_file(path)?;
        load_rgb(path, width, height)
    }

    /// The column of camera `name` in `frames.csv`, or an error naming the set's cameras.
    pub fn camera_index(&self, name: &str) -> Result<usize, WorldError> {
        self.cameras.iter().position(|c| c == name).ok_or_else(|| {
            WorldError::Invalid(format!(
                "{}: no camera {name:?} (its cameras: {})",
                self.dir.display(),
                self.cameras.join(", ")
            ))
        })
    }

    /// Every camera's image of frame set `i`, in `cameras` order.
    pub fn load_frame_set(
        &self,
        i: usize,
        width: u32,
        height: u32,
    ) -> Result<Vec<Vec<u8>>, WorldError> {
        (0..self.cameras.len())
            .map(|k| self.load_camera_frame(i, k, width, height))
            .collect()
    }

    /// The largest frame file read: an uncompressed 4K RGB8 image is 25 MB.
    pub const FRAME_MAX_BYTES: u64 = 64 << 20;

    /// Refuses a frame file that is not a regular file (a FIFO would block the reader, a
    /// device never ends) or is larger than [`Dataset::FRAME_MAX_BYTES`].
    pub fn check_frame_file(path: &Path) -> Result<(), WorldError> {
        let meta = std::fs::metadata(path).map_err(|e| io_err(path, e))?;
        if !meta.is_file() {
            return Err(io_err(path, "not a regular file"));
        }
        if meta.len() > Self::FRAME_MAX_BYTES {
            return Err(io_err(
                path,
                format!(
                    "{} bytes, over the limit of {} for a frame",
                    meta.len(),
                    Self::FRAME_MAX_BYTES
                ),
            ));
        }
        Ok(())
    }
}

/// Reads a PNG (or any format `image` decodes) as RGB8 of the expected size.
pub fn load_rgb(path: &Path, width: u32, height: u32) -> Result<Vec<u8>, WorldError> {
    let img = image::open(path).map_err(|e| io_err(path, e))?;
    if img.width() != width || img.height() != height {
        return Err(io_err(
            path,
            format!(
                "image is {} × {}, expected {width} × {height}",
                img.width(),
                img.height()
            ),
        ));
    }
    Ok(img.to_rgb8().into_raw())
}
