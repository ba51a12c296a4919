//! Filter topics: `likelihood`, `pose`, `belief`.

use iceoryx2::prelude::ZeroCopySend;

use crate::geometry::Covariance3;
use crate::header::{code_enum, impl_stamped};
use crate::{Header, Mode, MsgError, Pose2, Stamped, Topic};

/// Where a plane lies in the map: the part [`LikelihoodHeader`] and [`BeliefHeader`]
/// share (a plain value, not a payload).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneGeometry {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Map x of the plane's corner, m.
    pub origin_x_m: f64,
    /// Map y of the plane's corner, m.
    pub origin_y_m: f64,
    /// Cell edge length, m.
    pub cell_m: f64,
}

impl PlaneGeometry {
    /// Map position of the centre of cell `index` (row-major).
    pub fn cell_centre_m(&self, index: usize) -> (f64, f64) {
        let w = self.width.max(1) as usize;
        (
            self.origin_x_m + ((index % w) as f64 + 0.5) * self.cell_m,
            self.origin_y_m + ((index / w) as f64 + 0.5) * self.cell_m,
        )
    }
}

/// The most planes one `likelihood` sample carries (one per floor of a belief).
pub const MAX_PLANES: u32 = 16;
/// Largest plane side, cells.
pub const MAX_PLANE_SIDE: u32 = 4096;
/// The smallest plane cell, m (cell sizes outside [MIN_PLANE_CELL_M, MAX_PLANE_CELL_M] are not a map's).
pub const MIN_PLANE_CELL_M: f64 = 1e-3;
/// The largest plane cell, m.
pub const MAX_PLANE_CELL_M: f64 = 1e3;
/// Coordinates (plane origins, odometry positions) beyond this are not a vehicle's, m.
pub const MAX_COORDINATE_M: f64 = 1e7;
/// Largest likelihood value a plane may hold (the model's outputs are probabilities,
/// calibrated likelihoods a little above 1 at most).
pub const MAX_LIKELIHOOD: f32 = 1e6;

/// Checks every likelihood of a plane: finite and in `[0, MAX_LIKELIHOOD]`; the error
/// names the first bad cell.
pub fn check_likelihoods(values: &[f32]) -> Result<(), MsgError> {
    match values
        .iter()
        .position(|v| !(v.is_finite() && (0.0..=MAX_LIKELIHOOD).contains(v)))
    {
        None => Ok(()),
        Some(k) => Err(MsgError::Malformed {
            topic: Topic::Likelihood,
            reason: format!(
                "likelihood {} at cell {k} is not in [0, {MAX_LIKELIHOOD}]",
                values[k]
            ),
        }),
    }
}

/// Checks a row-major plane header against its `[f32]` payload.
fn validate_plane(
    topic: Topic,
    width: u32,
    height: u32,
    origin: (f64, f64),
    cell_m: f64,
    planes: u32,
    payload_len: usize,
) -> Result<(), MsgError> {
    let malformed = |reason: String| MsgError::Malformed { topic, reason };
    if planes == 0 || planes > MAX_PLANES {
        return Err(malformed(format!(
            "plane_count {planes} not in 1 ..= {MAX_PLANES}"
        )));
    }
    if width == 0 || height == 0 {
        return Err(malformed(format!("empty plane {width}x{height}")));
    }
    if width > MAX_PLANE_SIDE || height > MAX_PLANE_SIDE {
        return Err(malformed(format!(
            "plane {width}x{height} is larger than {MAX_PLANE_SIDE} cells a side"
        )));
    }
    if !(cell_m.is_finite() && cell_m > 0.0) {
        return Err(malformed(format!("cell size {cell_m} m is not positive")));
    }
    if !(MIN_PLANE_CELL_M..=MAX_PLANE_CELL_M).contains(&cell_m) {
        return Err(malformed(format!(
            "cell size {cell_m} m is outside [{MIN_PLANE_CELL_M}, {MAX_PLANE_CELL_M}] m"
        )));
    }
    if !(origin.0.is_finite() && origin.1.is_finite()) {
        return Err(malformed(format!("origin {origin:?} is not finite")));
    }
    if origin.0.abs() > MAX_COORDINATE_M || origin.1.abs() > MAX_COORDINATE_M {
        return Err(malformed(format!(
            "origin {origin:?} is beyond ±{MAX_COORDINATE_M} m"
        )));
    }
    let cells = width as usize * height as usize;
    if payload_len != cells * planes as usize {
        return Err(malformed(format!(
            "payload has {payload_len} cells, header describes {planes} plane(s) of {width}x{height} = {cells}"
        )));
    }
    Ok(())
}

/// The methods every plane header has (its fields have the same names): geometry, cell
/// count and validation against the payload.
macro_rules! plane_header {
    ($($ty:ty => $topic:expr, |$h:ident| $planes:expr);* $(;)?) => {
        $(impl $ty {
            /// The plane's geometry.
            pub fn geometry(&self) -> PlaneGeometry {
                PlaneGeometry {
                    width: self.width,
                    height: self.height,
                    origin_x_m: self.origin_x_m,
                    origin_y_m: self.origin_y_m,
                    cell_m: self.cell_m,
                }
            }

            /// Number of cells (payload elements) the header describes.
            pub const fn cell_count(&self) -> usize {
                self.width as usize * self.height as usize
            }

            /// Planes in the payload.
            pub fn planes(&self) -> u32 {
                let $h = self;
                $planes
            }

            /// Checks version, geometry and that the payload has `planes × width × height`
            /// cells.
            pub fn validate(&self, payload_len: usize) -> Result<(), MsgError> {
                self.check_version()?;
                validate_plane(
                    $topic,
                    self.width,
                    self.height,
                    (self.origin_x_m, self.origin_y_m),
                    self.cell_m,
                    self.planes(),
                    payload_len,
                )
            }
        })*
    };
}

/// User header of a `likelihood` sample: `plane_count` M×M planes of f32 likelihoods over
/// a map region, back to back, each row-major (`index = row × width + col`): one per floor
/// of the belief (a sensor model that tells floors apart), or one for every floor.
///
/// Cell (row 0, col 0) has its outer corner at (`origin_x_m`, `origin_y_m`) in the map;
/// columns grow along +x and rows along +y, so cell (r, c) is centred at
/// `origin + ((c + ½)·cell_m, (r + ½)·cell_m)`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("DmlocLikelihoodHeader")]
#[repr(C)]
pub struct LikelihoodHeader {
    /// Common header; source = the frame the plane was inferred from.
    pub header: Header,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Map x of the plane's corner, m.
    pub origin_x_m: f64,
    /// Map y of the plane's corner, m.
    pub origin_y_m: f64,
    /// Cell edge length, m.
    pub cell_m: f64,
    /// Frames the inference skipped so far (newer ones arrived first, or the frame was
    /// malformed), cumulative since the process started.
    pub frames_dropped: u64,
    /// Of those, the frames refused as malformed, cumulative.
    pub frames_rejected: u64,
    /// Planes in the payload (≥ 1): one per floor, or one for every floor.
    pub plane_count: u32,
    /// Explicit padding, always 0.
    pub _pad: u32,
}

const _: () = assert!(size_of::<LikelihoodHeader>() == 96);

impl LikelihoodHeader {
    /// The plane of the place on any floor: the payload's planes summed (the payload
    /// itself when it holds one). `payload` as [`Self::validate`] accepts it.
    pub fn summed_plane<'a>(&self, payload: &'a [f32]) -> std::borrow::Cow<'a, [f32]> {
        let cells = self.cell_count().max(1);
        if payload.len() <= cells {
            return std::borrow::Cow::Borrowed(payload);
        }
        let mut sum = vec![0.0f32; cells];
        for plane in payload.chunks(cells) {
            sum.iter_mut().zip(plane).for_each(|(s, v)| *s += v);
        }
        std::borrow::Cow::Owned(sum)
    }
}

impl_stamped!(LikelihoodHeader => Topic::Likelihood);

/// User header of a `belief` sample: the belief's xy marginal, downsampled, with the
/// same cell convention as [`LikelihoodHeader`].
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("DmlocBeliefHeader")]
#[repr(C)]
pub struct BeliefHeader {
    /// Common header; source = the frame of the last applied likelihood.
    pub header: Header,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Map x of the plane's corner, m.
    pub origin_x_m: f64,
    /// Map y of the plane's corner, m.
    pub origin_y_m: f64,
    /// Cell edge length, m.
    pub cell_m: f64,
}

const _: () = assert!(size_of::<BeliefHeader>() == 72);

impl_stamped!(BeliefHeader => Topic::Belief);

plane_header!(
    LikelihoodHeader => Topic::Likelihood, |h| h.plane_count;
    BeliefHeader => Topic::Belief, |_h| 1;
);

code_enum! {
    /// Filter state, stored as `PoseEstimate::status`.
    PoseStatus, "pose status" {
        /// No pose yet (before initialisation or after a relocalise request).
        Unknown = 0,
        /// One dominant mode: the pose is usable.
        Ok = 1,
        /// Several modes of comparable mass: see `modes`.
        Ambiguous = 2,
        /// The belief has spread out: the pose should not be used.
        Lost = 3,
    }
}

/// Most modes a [`PoseEstimate`] reports.
pub const MAX_MODES: usize = 4;

/// The filter's estimate of the vehicle in the map at `header.stamp_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("DmlocPoseEstimate")]
#[repr(C)]
pub struct PoseEstimate {
    /// Common header; source = the frame of the last applied likelihood.
    pub header: Header,
    /// Mean pose in the map frame.
    pub pose_in_map: Pose2,
    /// Row-major covariance over (x, y, yaw): m², m·rad, rad².
    pub covariance: Covariance3,
    /// [`PoseStatus`] code.
    pub status: u32,
    /// Valid entries of `modes`, 0..=[`MAX_MODES`].
    pub mode_count: u32,
    /// Entropy of the belief, nats.
    pub entropy_nats: f64,
    /// Strongest modes, by decreasing mass.
    pub modes: [Mode; MAX_MODES],
    /// `map → odom` correction (REP-105): compose with odometry for a pose at odometry rate.
    pub map_to_odom: Pose2,
    /// Age of the newest applied odometry relative to `header.stamp_ns`, ns.
    pub odom_age_ns: u64,
    /// Inputs the grid did not use so far (stale planes, stale or non-finite odometry,
    /// gaps in the planes' sequence), cumulative since the process started.
    pub inputs_dropped: u64,
    /// Of those, the inputs refused as malformed or implausible (non-finite or huge
    /// values, impossible motion, bad plane geometry or likelihoods), cumulative.
    pub inputs_rejected: u64,
    /// The floor of the pose (the dominant mode's; 0 = the lowest, 0 on a single level).
    pub floor: u32,
    /// Floors the belief spans (1: a single level).
    pub floor_count: u32,
    /// Probability of `floor`, 0..=1 (1 on a single level).
    pub floor_probability: f64,
}

const _: () = assert!(size_of::<PoseEstimate>() == 376);

impl_stamped!(PoseEstimate => Topic::Pose);

impl PoseEstimate {
    /// Decoded status.
    pub fn status(&self) -> Result<PoseStatus, MsgError> {
        PoseStatus::try_from(self.status)
    }

    /// The valid modes (a `mode_count` above [`MAX_MODES`] is clamped).
    pub fn modes(&self) -> &[Mode] {
        let n = (self.mode_count as usize).min(MAX_MODES);
        &self.modes[..n]
    }

    /// Stores up to [`MAX_MODES`] modes; returns how many were kept.
    pub fn set_modes(&mut self, modes: &[Mode]) -> usize {
        let n = modes.len().min(MAX_MODES);
        self.modes = [Mode::default(); MAX_MODES];
        self.modes[..n].copy_from_slice(&modes[..n]);
        self.mode_count = n as u32;
        n
    }
}
