//! `dmloc`: the vehicle's command. The daemon (`run`), its clients and `config check`
//! live here; the lab's commands (`demo`, `simulate`, `train`, `calibrate`, `evaluate`,
//! `eval`, `bench …`) are in `dmloc-lab`, which `dmloc` runs for them the way `cargo`
//! runs `cargo-<name>`, so the vehicle binary links no trainer, renderer or benchmark.

use crate::{client, config_check, preflight, record, run_cmd};
use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use std::ffi::OsString;
use std::path::PathBuf;

/// The lab binary's name and its commands, for the help text and the dispatch.
const LAB_BIN: &str = "dmloc-lab";
const LAB_COMMANDS: [&str; 7] = [
    "demo",
    "simulate",
    "train",
    "calibrate",
    "evaluate",
    "eval",
    "bench",
];

#[derive(Parser)]
#[command(
    name = "dmloc",
    version,
    about = "Markov localisation with heatmap regression and convolutional odometry",
    after_help = "Lab commands (run by dmloc-lab, installed beside dmloc): demo, simulate, \
                  train, calibrate, evaluate, eval, bench. `dmloc demo --help` for each."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The daemon: start camera-ingest, heatmap-inference and markov-grid, keep them alive.
    Run(run_cmd::RunArgs),
    /// Subscribe to a topic and print its samples as JSON lines.
    Echo(client::EchoArgs),
    /// Set the vehicle's pose (initial pose with a covariance) on the running grid.
    SetPose(client::SetPoseArgs),
    /// Global re-localisation: the running grid forgets its pose (uniform belief).
    Relocalise(client::ControlArgs),
    /// Ask the running grid for its current estimate.
    Status(client::ControlArgs),
    /// Record every topic into an MCAP file (Foxglove's schemas), until a signal.
    Record(record::RecordArgs),
    /// Inspect configuration files.
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
    #[command(external_subcommand)]
    Lab(Vec<OsString>),
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Parse and validate a config file; print the effective values.
    Check {
        file: PathBuf,
        /// Print the effective configuration (with defaults filled in) as TOML.
        #[arg(long)]
        print: bool,
    },
}

/// The `dmloc` command: parse, run, exit code.
pub fn main() -> std::process::ExitCode {
    crate::main_with(|| run(Cli::parse()))
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Config {
            command: ConfigCommand::Check { file, print },
        } => config_check(&file, print),
        Command::Run(args) => run_cmd::run(&args),
        Command::Echo(args) => client::echo(&args),
        Command::SetPose(args) => client::set_pose(&args),
        Command::Relocalise(args) => client::relocalise(&args),
        Command::Status(args) => client::status(&args),
        Command::Record(args) => record::record(&args),
        Command::Lab(args) => lab(&args),
    }
}

/// Replaces this process with `dmloc-lab ARGS` (found like the service binaries: beside
/// `dmloc`, or in `DMLOC_BIN_DIR`), so its exit status and output are the command's own.
fn lab(args: &[OsString]) -> Result<()> {
    let name = args
        .first()
        .map(|a| a.to_string_lossy())
        .unwrap_or_default();
    if !LAB_COMMANDS.contains(&name.as_ref()) {
        bail!(
            "unknown command `{name}`: dmloc has run, echo, set-pose, relocalise, status, record and config; the lab has {} (`dmloc --help`)",
            LAB_COMMANDS.join(", ")
        );
    }
    let bin = preflight::bin_dir()?.join(LAB_BIN);
    if !bin.is_file() {
        bail!(
            "`dmloc {name}` is a lab command and {} is not installed (cargo build --release builds it)",
            bin.display()
        );
    }
    use std::os::unix::process::CommandExt;
    let err = std::process::Command::new(&bin).args(args).exec();
    Err(err).with_context(|| format!("running {}", bin.display()))
}
