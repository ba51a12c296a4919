//! markov-grid: owns the belief volume. Applies odometry up to each likelihood plane's
//! stamp, then the plane; publishes the pose (and, for viewers, the belief's xy
//! marginal); answers control requests (set pose, re-localise, status). Started with
//! `--warm-start`, it resumes from the last published pose instead of from scratch.
//!
//! A library with a thin binary: `node` is the pure core (tested in-process), `shell` the ports around it.

mod convert;
pub mod node;
mod shell;

pub use shell::main;
