//! `dmloc-lab`: the lab's commands, kept out of the vehicle's `dmloc` (which runs this
//! binary for them, so users type `dmloc demo` as before).

fn main() -> std::process::ExitCode {
    dmloc_lab::main()
}
