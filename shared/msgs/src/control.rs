//! The `control` request-response service of the grid.

use iceoryx2::prelude::ZeroCopySend;

use crate::fixed_str::{read_fixed_str, write_fixed_str};
use crate::geometry::Covariance3;
use crate::header::{code_enum, impl_stamped};
use crate::{Header, MsgError, Pose2, PoseEstimate, PoseStatus, Topic};

code_enum! {
    /// What a [`ControlRequest`] asks for, stored as `ControlRequest::kind`.
    ControlKind, "control kind" {
        /// Reset the belief to a Gaussian at `pose_in_map` with `covariance`.
        SetPose = 1,
        /// Forget the pose: reset the belief to uniform over free space.
        Relocalise = 2,
        /// Change nothing; answer with the current estimate.
        Status = 3,
    }
}

/// [`ControlRequest::floor`] when the floor is not known.
pub const ANY_FLOOR: u32 = u32::MAX;

/// A request to the grid.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("DmlocControlRequest")]
#[repr(C)]
pub struct ControlRequest {
    /// Common header; source = the request itself.
    pub header: Header,
    /// [`ControlKind`] code.
    pub kind: u32,
    /// For [`ControlKind::SetPose`]: the floor the pose is on, or [`ANY_FLOOR`] (not
    /// known: the same Gaussian on every floor). 0 for the other kinds.
    pub floor: u32,
    /// Initial pose for [`ControlKind::SetPose`], map frame.
    pub pose_in_map: Pose2,
    /// Row-major covariance of `pose_in_map` over (x, y, yaw): m², m·rad, rad².
    pub covariance: Covariance3,
}

const _: () = assert!(size_of::<ControlRequest>() == 144);

impl_stamped!(ControlRequest => Topic::Control);

impl ControlRequest {
    /// Set the pose (nav2's "initial pose"), floor not known.
    pub fn set_pose(header: Header, pose_in_map: Pose2, covariance: Covariance3) -> Self {
        Self::set_pose_on_floor(header, pose_in_map, covariance, ANY_FLOOR)
    }

    /// Set the pose on floor `floor` ([`ANY_FLOOR`]: not known).
    pub fn set_pose_on_floor(
        header: Header,
        pose_in_map: Pose2,
        covariance: Covariance3,
        floor: u32,
    ) -> Self {
        Self {
            header,
            kind: ControlKind::SetPose.code(),
            floor,
            pose_in_map,
            covariance,
        }
    }

    /// Global relocalisation.
    pub fn relocalise(header: Header) -> Self {
        Self {
            header,
            kind: ControlKind::Relocalise.code(),
            ..Self::default()
        }
    }

    /// Status query.
    pub fn status(header: Header) -> Self {
        Self {
            header,
            kind: ControlKind::Status.code(),
            ..Self::default()
        }
    }

    /// Decoded kind.
    pub fn kind(&self) -> Result<ControlKind, MsgError> {
        ControlKind::try_from(self.kind)
    }
}

/// Bytes of `ControlResponse::message`, terminator included.
pub const CONTROL_MESSAGE_BYTES: usize = 128;

/// The grid's answer: whether the request was applied, and the estimate after it.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("DmlocControlResponse")]
#[repr(C)]
pub struct ControlResponse {
    /// Common header; `derived` from the request's header.
    pub header: Header,
    /// 1 if the request was applied, 0 if rejected (see `message`).
    pub ok: u32,
    /// [`PoseStatus`] code after the request.
    pub status: u32,
    /// Mean pose in the map frame after the request.
    pub pose_in_map: Pose2,
    /// Row-major covariance of `pose_in_map` over (x, y, yaw): m², m·rad, rad².
    pub covariance: Covariance3,
    /// Entropy of the belief, nats.
    pub entropy_nats: f64,
    /// Human-readable detail, UTF-8, NUL-padded.
    pub message: [u8; CONTROL_MESSAGE_BYTES],
}

const _: () = assert!(size_of::<ControlResponse>() == 280);

impl_stamped!(ControlResponse => Topic::Control);

impl Default for ControlResponse {
    fn default() -> Self {
        Self {
            header: Header::default(),
            ok: 0,
            status: PoseStatus::Unknown.code(),
            pose_in_map: Pose2::default(),
            covariance: [0.0; 9],
            entropy_nats: 0.0,
            message: [0; CONTROL_MESSAGE_BYTES],
        }
    }
}

impl ControlResponse {
    /// A response summarising `estimate`; `message` is truncated to fit.
    pub fn new(header: Header, ok: bool, estimate: &PoseEstimate, message: &str) -> Self {
        let mut response = Self {
            header,
            ok: u32::from(ok),
            status: estimate.status,
            pose_in_map: estimate.pose_in_map,
            covariance: estimate.covariance,
            entropy_nats: estimate.entropy_nats,
            message: [0; CONTROL_MESSAGE_BYTES],
        };
        response.set_message(message);
        response
    }

    /// Whether the request was applied.
    pub fn is_ok(&self) -> bool {
        self.ok != 0
    }

    /// Decoded status.
    pub fn status(&self) -> Result<PoseStatus, MsgError> {
        PoseStatus::try_from(self.status)
    }

    /// The message.
    pub fn message(&self) -> &str {
        read_fixed_str(&self.message)
    }

    /// Sets the message, truncated on a character boundary; `false` if truncated.
    pub fn set_message(&mut self, message: &str) -> bool {
        write_fixed_str(&mut self.message, message)
    }
}
