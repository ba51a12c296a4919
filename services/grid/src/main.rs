//! markov-grid: owns the belief volume. Applies odometry up to each likelihood plane's
//! stamp, then the plane; publishes the pose (and, for viewers, the belief's xy
//! marginal); answers control requests (set pose, re-localise, status). Started with
//! `--warm-start`, it resumes from the last published pose instead of from scratch.

fn main() -> std::process::ExitCode {
    dmloc_markov_grid::main()
}
