//! Sensor topics: `frames`, `odometry`, `ground_truth`.

use iceoryx2::prelude::ZeroCopySend;

use crate::header::{code_enum, impl_stamped};
use crate::{Header, MsgError, Pose2, Stamped, Topic};

code_enum! {
    /// Pixel layout of a frame, stored as `FrameHeader::pixel_format`.
    PixelFormat, "pixel format" {
        /// 8-bit red, green, blue, interleaved.
        Rgb8 = 1,
        /// 8-bit grey.
        Gray8 = 2,
    }
}

impl PixelFormat {
    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> u32 {
        match self {
            PixelFormat::Rgb8 => 3,
            PixelFormat::Gray8 => 1,
        }
    }
}

/// User header of a `frames` sample: one time step's frame set. The payload holds
/// `camera_count` images of one size back to back (rig order), each row-major with rows
/// `stride_bytes` apart, so a rig's views travel as one zero-copy sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("DmlocFrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    /// Common header; source = the frame itself.
    pub header: Header,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Distance between row starts, bytes (≥ width × bytes per pixel).
    pub stride_bytes: u32,
    /// [`PixelFormat`] code.
    pub pixel_format: u32,
    /// Which camera took the (first) image.
    pub camera_id: u32,
    /// Images in the payload, 1 ..= [`MAX_CAMERAS`].
    pub camera_count: u32,
}

/// The most images one frame set carries.
pub const MAX_CAMERAS: u32 = 8;

const _: () = assert!(size_of::<FrameHeader>() == 64);

impl_stamped!(FrameHeader => Topic::Frames);

impl FrameHeader {
    /// A tightly packed frame (`stride_bytes = width × bytes per pixel`).
    pub const fn packed(
        header: Header,
        width: u32,
        height: u32,
        format: PixelFormat,
        camera_id: u32,
    ) -> Self {
        Self {
            header,
            width,
            height,
            stride_bytes: width.saturating_mul(format.bytes_per_pixel()),
            pixel_format: format as u32,
            camera_id,
            camera_count: 1,
        }
    }

    /// The same header for a set of `cameras` images of this size.
    pub const fn with_cameras(mut self, cameras: u32) -> Self {
        self.camera_count = cameras;
        self
    }

    /// Bytes of one image of the set (`stride_bytes × height`).
    pub const fn image_len(&self) -> usize {
        self.stride_bytes as usize * self.height as usize
    }

    /// Decoded pixel format.
    pub fn format(&self) -> Result<PixelFormat, MsgError> {
        PixelFormat::try_from(self.pixel_format)
    }

    /// Payload bytes this header describes (`camera_count × stride_bytes × height`).
    pub const fn payload_len(&self) -> usize {
        self.camera_count as usize * self.image_len()
    }

    /// Checks version, format, stride and that the payload has exactly the described
    /// size, so a wrong-sized frame is rejected before any pixel is read.
    pub fn validate(&self, payload_len: usize) -> Result<PixelFormat, MsgError> {
        self.check_version()?;
        let malformed = |reason: String| MsgError::Malformed {
            topic: Topic::Frames,
            reason,
        };
        let format = self.format().map_err(|e| malformed(e.to_string()))?;
        if self.camera_count == 0 || self.camera_count > MAX_CAMERAS {
            return Err(malformed(format!(
                "camera_count {} not in 1 ..= {MAX_CAMERAS}",
                self.camera_count
            )));
        }
        if self.width == 0 || self.height == 0 {
            return Err(malformed(format!(
                "empty image {}x{}",
                self.width, self.height
            )));
        }
        let row = u64::from(self.width) * u64::from(format.bytes_per_pixel());
        if u64::from(self.stride_bytes) < row {
            return Err(malformed(format!(
                "stride {} bytes is shorter than a row of {row} bytes",
                self.stride_bytes
            )));
        }
        if payload_len != self.payload_len() {
            return Err(malformed(format!(
                "payload is {payload_len} bytes, header describes {} ({} image(s) of {} rows of {} bytes)",
                self.payload_len(),
                self.camera_count,
                self.height,
                self.stride_bytes
            )));
        }
        Ok(format)
    }
}

/// Bits of `Odometry::flags`.
pub mod odometry_flags {
    /// `linear_velocity_mps` holds a measurement.
    pub const LINEAR_VELOCITY_VALID: u32 = 1 << 0;
    /// `angular_velocity_radps` holds a measurement.
    pub const ANGULAR_VELOCITY_VALID: u32 = 1 << 1;
    /// The odometry frame was reset: do not difference this pose against earlier ones.
    pub const RESET: u32 = 1 << 2;
}

/// One odometry reading: the vehicle in the (drifting) odom frame.
///
/// Consumers difference consecutive poses, so every reading matters: see the QoS of
/// [`crate::ODOMETRY_QOS`].
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("DmlocOdometry")]
#[repr(C)]
pub struct Odometry {
    /// Common header; source = the reading itself.
    pub header: Header,
    /// Vehicle pose in the odom frame.
    pub pose_in_odom: Pose2,
    /// Forward speed, m/s; meaningful only with [`odometry_flags::LINEAR_VELOCITY_VALID`].
    pub linear_velocity_mps: f64,
    /// Yaw rate, rad/s; meaningful only with [`odometry_flags::ANGULAR_VELOCITY_VALID`].
    pub angular_velocity_radps: f64,
    /// [`odometry_flags`] bits.
    pub flags: u32,
    /// Explicit padding, always 0.
    pub _pad: u32,
}

const _: () = assert!(size_of::<Odometry>() == 88);

impl_stamped!(Odometry => Topic::Odometry);

impl Odometry {
    /// A reading without velocities.
    pub const fn new(header: Header, pose_in_odom: Pose2) -> Self {
        Self {
            header,
            pose_in_odom,
            linear_velocity_mps: 0.0,
            angular_velocity_radps: 0.0,
            flags: 0,
            _pad: 0,
        }
    }

    /// Adds the velocities that are known and sets their flags.
    pub fn with_velocities(mut self, linear_mps: Option<f64>, angular_radps: Option<f64>) -> Self {
        self.linear_velocity_mps = linear_mps.unwrap_or(0.0);
        self.angular_velocity_radps = angular_radps.unwrap_or(0.0);
        self.set_flag(odometry_flags::LINEAR_VELOCITY_VALID, linear_mps.is_some());
        self.set_flag(
            odometry_flags::ANGULAR_VELOCITY_VALID,
            angular_radps.is_some(),
        );
        self
    }

    /// Forward speed, if measured.
    pub fn linear_velocity_mps(&self) -> Option<f64> {
        self.has_flag(odometry_flags::LINEAR_VELOCITY_VALID)
            .then_some(self.linear_velocity_mps)
    }

    /// Yaw rate, if measured.
    pub fn angular_velocity_radps(&self) -> Option<f64> {
        self.has_flag(odometry_flags::ANGULAR_VELOCITY_VALID)
            .then_some(self.angular_velocity_radps)
    }

    /// Whether the odom frame was reset at this reading.
    pub fn is_reset(&self) -> bool {
        self.has_flag(odometry_flags::RESET)
    }

    /// Whether all `bits` are set.
    pub fn has_flag(&self, bits: u32) -> bool {
        self.flags & bits == bits
    }

    /// Sets or clears `bits`.
    pub fn set_flag(&mut self, bits: u32, on: bool) {
        if on {
            self.flags |= bits;
        } else {
            self.flags &= !bits;
        }
    }

    /// Checks version and that the pose (and flagged velocities) are finite and of a
    /// vehicle's size (positions within ±`MAX_COORDINATE_M`, heading within ±1e6 rad), so
    /// NaN or overflowing odometry is rejected before it reaches the filter.
    pub fn validate(&self) -> Result<(), MsgError> {
        self.check_version()?;
        let p = &self.pose_in_odom;
        let finite = p.is_finite()
            && p.x_m.abs() <= crate::MAX_COORDINATE_M
            && p.y_m.abs() <= crate::MAX_COORDINATE_M
            && p.yaw_rad.abs() <= 1e6
            && self.linear_velocity_mps().is_none_or(f64::is_finite)
            && self.angular_velocity_radps().is_none_or(f64::is_finite);
        if finite {
            Ok(())
        } else {
            Err(MsgError::Malformed {
                topic: Topic::Odometry,
                reason: format!("non-finite or out-of-range value in {self:?}"),
            })
        }
    }
}

/// Ground-truth vehicle pose in the map, from the simulator or a recording.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("DmlocGroundTruth")]
#[repr(C)]
pub struct GroundTruth {
    /// Common header; source = the frame taken at this pose when there is one.
    pub header: Header,
    /// Vehicle pose in the map frame.
    pub pose_in_map: Pose2,
}

const _: () = assert!(size_of::<GroundTruth>() == 64);

impl_stamped!(GroundTruth => Topic::GroundTruth);
