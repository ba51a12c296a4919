//! The supervisor's `health` topic.

use iceoryx2::prelude::ZeroCopySend;

use crate::fixed_str::{read_fixed_str, write_fixed_str};
use crate::header::{code_enum, impl_stamped};
use crate::{Header, MsgError, Topic};

code_enum! {
    /// Lifecycle state of a supervised process, stored as `ServiceHealth::state`.
    ServiceState, "service state" {
        /// Not reported yet.
        Unknown = 0,
        /// Spawned, not yet ready.
        Starting = 1,
        /// Ready and publishing.
        Running = 2,
        /// Died; waiting for the restart delay.
        Restarting = 3,
        /// Gave up restarting (restart budget spent).
        Failed = 4,
        /// Stopped on request.
        Stopped = 5,
    }
}

/// Bytes of `ServiceHealth::name`, terminator included.
pub const SERVICE_NAME_BYTES: usize = 32;
/// Bytes of `ServiceHealth::last_error`, terminator included.
pub const LAST_ERROR_BYTES: usize = 128;
/// Most processes one [`Health`] sample reports.
pub const MAX_SERVICES: usize = 8;

/// Health of one supervised process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("DmlocServiceHealth")]
#[repr(C)]
pub struct ServiceHealth {
    /// Process name, UTF-8, NUL-padded.
    pub name: [u8; SERVICE_NAME_BYTES],
    /// [`ServiceState`] code.
    pub state: u32,
    /// Restarts since the supervisor started.
    pub restarts: u32,
    /// Inputs the process dropped (e.g. frames skipped for newer ones), cumulative.
    pub drops: u64,
    /// Inputs refused as malformed or implausible (NaN, out of range, foreign), cumulative.
    pub rejected: u64,
    /// Last error message, UTF-8, NUL-padded; empty if none.
    pub last_error: [u8; LAST_ERROR_BYTES],
    /// OS process id, 0 while not running.
    pub pid: u32,
    /// Explicit padding, always 0.
    pub _pad: u32,
}

const _: () = assert!(size_of::<ServiceHealth>() == 192);

impl Default for ServiceHealth {
    fn default() -> Self {
        Self {
            name: [0; SERVICE_NAME_BYTES],
            state: ServiceState::Unknown.code(),
            restarts: 0,
            drops: 0,
            rejected: 0,
            last_error: [0; LAST_ERROR_BYTES],
            pid: 0,
            _pad: 0,
        }
    }
}

impl ServiceHealth {
    /// An entry with `name` and `state`, counters at 0.
    pub fn new(name: &str, state: ServiceState) -> Self {
        let mut entry = Self {
            state: state.code(),
            ..Self::default()
        };
        entry.set_name(name);
        entry
    }

    /// Process name.
    pub fn name(&self) -> &str {
        read_fixed_str(&self.name)
    }

    /// Sets the name, truncated on a character boundary; `false` if truncated.
    pub fn set_name(&mut self, name: &str) -> bool {
        write_fixed_str(&mut self.name, name)
    }

    /// Last error message.
    pub fn last_error(&self) -> &str {
        read_fixed_str(&self.last_error)
    }

    /// Sets the last error, truncated on a character boundary; `false` if truncated.
    pub fn set_last_error(&mut self, message: &str) -> bool {
        write_fixed_str(&mut self.last_error, message)
    }

    /// Decoded state.
    pub fn state(&self) -> Result<ServiceState, MsgError> {
        ServiceState::try_from(self.state)
    }
}

/// Health of the whole process graph, published by the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("DmlocHealth")]
#[repr(C)]
pub struct Health {
    /// Common header; source = the sample itself.
    pub header: Header,
    /// Valid entries of `services`, 0..=[`MAX_SERVICES`].
    pub count: u32,
    /// Explicit padding, always 0.
    pub _pad: u32,
    /// Per-process health.
    pub services: [ServiceHealth; MAX_SERVICES],
}

const _: () = assert!(size_of::<Health>() == 1584);

impl_stamped!(Health => Topic::Health);

impl Health {
    /// An empty report.
    pub fn new(header: Header) -> Self {
        Self {
            header,
            ..Self::default()
        }
    }

    /// The valid entries (a `count` above [`MAX_SERVICES`] is clamped).
    pub fn services(&self) -> &[ServiceHealth] {
        let n = (self.count as usize).min(MAX_SERVICES);
        &self.services[..n]
    }

    /// Appends an entry; `false` if the report is full.
    pub fn push(&mut self, entry: ServiceHealth) -> bool {
        let n = self.count as usize;
        if n >= MAX_SERVICES {
            return false;
        }
        self.services[n] = entry;
        self.count += 1;
        true
    }
}
