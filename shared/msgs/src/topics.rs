//! Topic names: `{prefix}/{topic}`.
//!
//! The prefix is configurable so that two dmloc instances, or parallel tests, never share
//! a service by accident.

use core::fmt;

use iceoryx2::prelude::ServiceName;

use crate::MsgError;

/// Environment variable that overrides the configured topic prefix.
pub const PREFIX_ENV: &str = "DMLOC_PREFIX";

/// Prefix used when neither configuration nor environment names one.
pub const DEFAULT_PREFIX: &str = "dmloc";

/// Every dmloc topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// Camera images ([`crate::FrameHeader`] + `[u8]`).
    Frames,
    /// Vehicle odometry ([`crate::Odometry`]).
    Odometry,
    /// Ground-truth pose, simulation and replay only ([`crate::GroundTruth`]).
    GroundTruth,
    /// Heatmap likelihood planes ([`crate::LikelihoodHeader`] + `[f32]`).
    Likelihood,
    /// Filtered pose ([`crate::PoseEstimate`]).
    Pose,
    /// Downsampled xy marginal of the belief ([`crate::BeliefHeader`] + `[f32]`).
    Belief,
    /// Process health from the supervisor ([`crate::Health`]).
    Health,
    /// Request-response control of the grid ([`crate::ControlRequest`] → [`crate::ControlResponse`]).
    Control,
}

impl Topic {
    /// All topics, in pipeline order.
    pub const ALL: [Topic; 8] = [
        Topic::Frames,
        Topic::Odometry,
        Topic::GroundTruth,
        Topic::Likelihood,
        Topic::Pose,
        Topic::Belief,
        Topic::Health,
        Topic::Control,
    ];

    /// The last path element of the service name.
    pub const fn as_str(self) -> &'static str {
        match self {
            Topic::Frames => "frames",
            Topic::Odometry => "odometry",
            Topic::GroundTruth => "ground_truth",
            Topic::Likelihood => "likelihood",
            Topic::Pose => "pose",
            Topic::Belief => "belief",
            Topic::Health => "health",
            Topic::Control => "control",
        }
    }

    const fn index(self) -> usize {
        self as usize
    }

    /// Length of the longest topic name, which bounds the prefix length.
    const fn longest_name() -> usize {
        let mut longest = 0;
        let mut i = 0;
        while i < Topic::ALL.len() {
            let len = Topic::ALL[i].as_str().len();
            if len > longest {
                longest = len;
            }
            i += 1;
        }
        longest
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The validated prefix and the service names of every topic under it.
///
/// Names are built once at construction so that [`Topics::service_name`] cannot fail.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    prefix: String,
    names: [ServiceName; Topic::ALL.len()],
}

impl Topics {
    /// Longest prefix whose service names all fit iceoryx2's limit.
    pub fn max_prefix_len() -> usize {
        ServiceName::max_len().saturating_sub(1 + Topic::longest_name())
    }

    /// Validates `prefix` (printable ASCII, no spaces, non-empty, no leading, trailing or
    /// doubled '/', every service name ≤ 255 bytes) and builds the topic names.
    pub fn new(prefix: impl Into<String>) -> Result<Self, MsgError> {
        let prefix = prefix.into();
        let reject = |reason: String| MsgError::InvalidPrefix {
            prefix: prefix.clone(),
            reason,
        };

        if prefix.is_empty() {
            return Err(reject("it is empty".into()));
        }
        if let Some(c) = prefix.chars().find(|c| !c.is_ascii_graphic()) {
            return Err(reject(format!(
                "only printable ASCII without spaces is allowed, found {c:?}"
            )));
        }
        if prefix.starts_with('/') || prefix.ends_with('/') {
            return Err(reject("it must not start or end with '/'".into()));
        }
        if prefix.contains("//") {
            return Err(reject(
                "it must not contain an empty path element '//'".into(),
            ));
        }
        if ServiceName::has_iox2_prefix(&prefix) {
            return Err(reject(
                "the 'iox2://' prefix is reserved by iceoryx2".into(),
            ));
        }
        let max = Self::max_prefix_len();
        if prefix.len() > max {
            return Err(reject(format!(
                "it is {} bytes long; service names allow at most {max} bytes of prefix",
                prefix.len()
            )));
        }

        let mut names = Vec::with_capacity(Topic::ALL.len());
        for topic in Topic::ALL {
            let full = format!("{prefix}/{}", topic.as_str());
            let name = ServiceName::new(&full)
                .map_err(|e| reject(format!("service name {full:?} is invalid: {e}")))?;
            names.push(name);
        }
        let names = names
            .try_into()
            .map_err(|_| reject("internal error: wrong number of topic names".into()))?;

        Ok(Self { prefix, names })
    }

    /// The prefix from [`PREFIX_ENV`] if set and non-empty, else `default_prefix`.
    pub fn from_env_or(default_prefix: &str) -> Result<Self, MsgError> {
        match std::env::var_os(PREFIX_ENV) {
            None => Self::resolve(None, default_prefix),
            Some(value) => match value.into_string() {
                Ok(value) => Self::resolve(Some(value), default_prefix),
                Err(raw) => Err(MsgError::InvalidPrefix {
                    prefix: raw.to_string_lossy().into_owned(),
                    reason: format!("{PREFIX_ENV} is not valid Unicode"),
                }),
            },
        }
    }

    /// Picks `override_prefix` when it is set and non-empty, else `default_prefix`.
    ///
    /// The pure part of [`Topics::from_env_or`]; also serves a command-line override.
    pub fn resolve(
        override_prefix: Option<String>,
        default_prefix: &str,
    ) -> Result<Self, MsgError> {
        match override_prefix {
            Some(prefix) if !prefix.is_empty() => Self::new(prefix),
            _ => Self::new(default_prefix),
        }
    }

    /// The validated prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// `{prefix}/{topic}` as an iceoryx2 service name.
    pub fn service_name(&self, topic: Topic) -> ServiceName {
        self.names[topic.index()]
    }
}
