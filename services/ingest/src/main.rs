//! camera-ingest: publishes camera frames, odometry and ground truth on the dmloc topics,
//! from the simulated car park (rendered live) or a recorded dataset, at a chosen
//! real-time factor. Frames are loaned from shared memory and written in place.

fn main() -> std::process::ExitCode {
    dmloc_ingest::main()
}
