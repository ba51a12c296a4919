//! The header every payload starts with, and the enumeration-code helper.

use iceoryx2::prelude::ZeroCopySend;

use crate::{MsgError, Topic};

/// Version of every payload layout in this crate. Bump it on any change of a field,
/// its meaning or its units; readers reject values with another version.
pub const LAYOUT_VERSION: u32 = 5;

/// Common header: identity, time and provenance of a value.
///
/// `source_*` names the camera frame the value derives from, so latency can be measured
/// end to end; a frame (or a value with no camera source) names itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("DmlocHeader")]
#[repr(C)]
pub struct Header {
    /// [`LAYOUT_VERSION`] of the writer.
    pub layout_version: u32,
    /// Explicit padding, always 0.
    pub _pad: u32,
    /// Per-publisher sequence number, starting anywhere, +1 per published value.
    pub seq: u64,
    /// Time the value refers to (sensor time for sensor data), ns.
    pub stamp_ns: u64,
    /// `seq` of the originating camera frame.
    pub source_seq: u64,
    /// `stamp_ns` of the originating camera frame.
    pub source_stamp_ns: u64,
}

const _: () = assert!(size_of::<Header>() == 40);
const _: () = assert!(align_of::<Header>() == 8);

impl Header {
    /// A header whose source is the value itself (frames, odometry, health...).
    pub const fn new(seq: u64, stamp_ns: u64) -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            _pad: 0,
            seq,
            stamp_ns,
            source_seq: seq,
            source_stamp_ns: stamp_ns,
        }
    }

    /// A header for a value computed from `source`; it inherits `source`'s origin, so a
    /// pose derived from a likelihood still names the camera frame.
    pub const fn derived(seq: u64, stamp_ns: u64, source: &Header) -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            _pad: 0,
            seq,
            stamp_ns,
            source_seq: source.source_seq,
            source_stamp_ns: source.source_stamp_ns,
        }
    }

    /// Fails with [`MsgError::LayoutVersion`] naming `topic` unless the writer used this
    /// build's [`LAYOUT_VERSION`].
    pub fn check_version(&self, topic: Topic) -> Result<(), MsgError> {
        if self.layout_version == LAYOUT_VERSION {
            Ok(())
        } else {
            Err(MsgError::LayoutVersion {
                topic,
                found: self.layout_version,
                expected: LAYOUT_VERSION,
            })
        }
    }
}

impl Default for Header {
    /// Current layout version, everything else 0.
    fn default() -> Self {
        Self::new(0, 0)
    }
}

/// A value that starts with a [`Header`] and belongs to one topic.
pub trait Stamped {
    /// The topic this type is published on.
    const TOPIC: Topic;

    /// The value's header.
    fn header(&self) -> &Header;

    /// Version check a reader runs before trusting any other field.
    fn check_version(&self) -> Result<(), MsgError> {
        self.header().check_version(Self::TOPIC)
    }
}

/// Implements [`Stamped`] for types whose header field is `header`.
macro_rules! impl_stamped {
    ($($ty:ty => $topic:expr),* $(,)?) => {
        $(impl $crate::header::Stamped for $ty {
            const TOPIC: $crate::Topic = $topic;
            fn header(&self) -> &$crate::Header {
                &self.header
            }
        })*
    };
}
pub(crate) use impl_stamped;

/// A Rust enum for a u32 code stored in a payload: payloads keep the raw u32 so that an
/// unknown code from a newer writer is a readable error, not undefined behaviour.
macro_rules! code_enum {
    (
        $(#[$meta:meta])*
        $name:ident, $kind:literal {
            $($(#[$vmeta:meta])* $variant:ident = $value:literal),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value),*
        }

        impl $name {
            /// The code stored in payloads.
            pub const fn code(self) -> u32 {
                self as u32
            }
        }

        impl From<$name> for u32 {
            fn from(value: $name) -> u32 {
                value as u32
            }
        }

        impl TryFrom<u32> for $name {
            type Error = $crate::MsgError;

            fn try_from(value: u32) -> Result<Self, Self::Error> {
                match value {
                    $($value => Ok($name::$variant),)*
                    _ => Err($crate::MsgError::UnknownCode { kind: $kind, value }),
                }
            }
        }
    };
}
pub(crate) use code_enum;
