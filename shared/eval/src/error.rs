use std::path::PathBuf;

/// Everything that can go wrong while reading, evaluating or plotting trajectories.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A file could not be read or written.
    /// (The cause is part of the message, not a `source`: a chain printed with `{:#}`
    /// would say it twice.)
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What reading or writing it failed with.
        error: std::io::Error,
    },
    /// A line of a TUM file is malformed; `line` is 1-based.
    #[error("{origin}:{line}: {message}")]
    Parse {
        /// The text's source, usually the file's path.
        origin: String,
        /// The malformed line, counted from 1.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A pose that is about to be written holds a NaN or an infinity.
    #[error("pose {index} (stamp {stamp_s} s) has a non-finite value; refusing to write it")]
    NonFinitePose {
        /// The pose's index in the slice being written.
        index: usize,
        /// Its stamp, seconds.
        stamp_s: f64,
    },
    /// An evaluation option is out of range.
    #[error("invalid option {name} = {value}: {reason}")]
    InvalidOption {
        /// The option's field name in [`EvalOptions`](crate::EvalOptions).
        name: &'static str,
        /// The refused value.
        value: String,
        /// What the value must be.
        reason: &'static str,
    },
    /// No estimate stamp lies within the allowed difference of a ground-truth stamp.
    #[error(
        "no matching stamps between the estimate ({est_poses} poses) and the ground truth \
         ({gt_poses} poses) with a max. difference of {max_diff_s} s"
    )]
    NoMatches {
        /// Poses in the estimate.
        est_poses: usize,
        /// Poses in the ground truth.
        gt_poses: usize,
        /// The largest stamp difference allowed, seconds.
        max_diff_s: f64,
    },
    /// The matched positions do not determine an alignment (too few, or all on a line).
    #[error("cannot align: {0}")]
    DegenerateAlignment(String),
    /// Drawing or encoding a plot failed.
    #[error("plot {}: {message}", path.display())]
    Plot {
        /// The image file being written.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}
