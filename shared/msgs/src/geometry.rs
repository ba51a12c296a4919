//! Planar poses shared by several payloads.

use iceoryx2::prelude::ZeroCopySend;

/// A planar pose: position in metres, heading in radians (counter-clockwise from +x).
/// The frame is named by the field holding it (`pose_in_map`, `pose_in_odom`).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("DmlocPose2")]
#[repr(C)]
pub struct Pose2 {
    /// x, m.
    pub x_m: f64,
    /// y, m.
    pub y_m: f64,
    /// Heading, rad.
    pub yaw_rad: f64,
}

const _: () = assert!(size_of::<Pose2>() == 24);

impl Pose2 {
    /// A pose from its parts.
    pub const fn new(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        Self { x_m, y_m, yaw_rad }
    }

    /// Whether every component is finite (not NaN or infinite).
    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.yaw_rad.is_finite()
    }
}

/// The wire pose is the shared planar pose, laid out for shared memory.
impl From<Pose2> for dmloc_geometry::Pose2 {
    fn from(p: Pose2) -> Self {
        Self::new(p.x_m, p.y_m, p.yaw_rad)
    }
}

impl From<dmloc_geometry::Pose2> for Pose2 {
    fn from(p: dmloc_geometry::Pose2) -> Self {
        Self::new(p.x_m, p.y_m, p.yaw_rad)
    }
}

/// One mode of a multi-modal belief: a pose and the probability mass around it.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("DmlocMode")]
#[repr(C)]
pub struct Mode {
    /// x in the map, m.
    pub x_m: f64,
    /// y in the map, m.
    pub y_m: f64,
    /// Heading in the map, rad.
    pub yaw_rad: f64,
    /// Probability mass of the mode, 0..=1.
    pub mass: f64,
    /// The floor the mode is on (0 = the lowest; 0 on a single level).
    pub floor: u32,
    /// Explicit padding, always 0.
    pub _pad: u32,
}

const _: () = assert!(size_of::<Mode>() == 40);

/// Row-major 3×3 covariance over (x, y, yaw): m², m·rad, rad².
pub type Covariance3 = [f64; 9];
