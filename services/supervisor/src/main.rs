//! `dmloc`: the vehicle's command. The daemon (`run`), its clients and `config check`
//! live here; the lab's commands (`demo`, `simulate`, `train`, `calibrate`, `evaluate`,
//! `eval`, `bench …`) are in `dmloc-lab`, which `dmloc` runs for them the way `cargo`
//! runs `cargo-<name>`, so the vehicle binary links no trainer, renderer or benchmark.

fn main() -> std::process::ExitCode {
    dmloc_supervisor::cli::main()
}
