//! heatmap-inference: subscribes to camera frames, runs the sensor model on the newest one
//! (older ones are dropped and counted) and publishes its likelihood plane, written in
//! place into a loaned shared-memory slice, stamped with the frame's seq and stamp.

fn main() -> std::process::ExitCode {
    dmloc_inference::main()
}
