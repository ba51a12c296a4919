//! `dmloc`: the localisation daemon's one entry point.

mod bench;
mod bench_model;
mod bench_render;
mod bench_transport;
mod calibrate_cmd;
mod client;
mod demo;
mod eval_cmd;
mod evaluate_cmd;
mod graph;
mod run_cmd;
mod simulate;
mod train_cmd;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use dmloc_config::Config;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "dmloc",
    version,
    about = "Markov localisation with heatmap regression and convolutional odometry"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The daemon: start camera-ingest, heatmap-inference and markov-grid, keep them alive.
    Run(run_cmd::RunArgs),
    /// The whole graph on the synthetic car park, live, then the results and a plot.
    Demo(demo::DemoArgs),
    /// Subscribe to a topic and print its samples as JSON lines.
    Echo(client::EchoArgs),
    /// Set the vehicle's pose (initial pose with a covariance) on the running grid.
    SetPose(client::SetPoseArgs),
    /// Global re-localisation: the running grid forgets its pose (uniform belief).
    Relocalise(client::ControlArgs),
    /// Ask the running grid for its current estimate.
    Status(client::ControlArgs),
    /// Inspect configuration files.
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
    /// Measure the parts of the pipeline.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
    /// Compare an estimated trajectory with the ground truth (TUM files): APE, heading, RPE.
    Eval(eval_cmd::EvalArgs),
    /// Write the synthetic car park's datasets (default set: trajectories 1, 2, 3) and pictures.
    Simulate(simulate::SimArgs),
    /// The paper's comparison offline: raw odometry, PoseNet, heatmap only, heatmap + odometry.
    Evaluate(evaluate_cmd::EvaluateArgs),
    /// Train the heatmap regressor (or the PoseNet baseline) on a dataset.
    Train(train_cmd::TrainArgs),
    /// Fit the heatmap model's likelihood calibration on held-out days (into its card).
    Calibrate(calibrate_cmd::CalibrateArgs),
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

#[derive(Subcommand)]
enum BenchCommand {
    /// The Markov grid: predict, correct, extract and the full cycle at the configured size.
    Grid(bench::GridArgs),
    /// The camera renderer of the synthetic car park: frames per second.
    Render(bench_render::RenderArgs),
    /// The sensor model and PoseNet: batch-1 latency.
    Model(bench_model::ModelArgs),
    /// Frame transport latency: iceoryx2 zero-copy vs a Unix socket with postcard.
    Transport(bench_transport::TransportArgs),
}

/// A config file, or the embedded default when none is given.
#[derive(Args, Clone, Debug)]
pub struct ConfigArg {
    /// Config file (default: the embedded demo configuration).
    #[arg(long, short)]
    pub config: Option<PathBuf>,
}

impl ConfigArg {
    pub fn load(&self) -> Result<(Config, String)> {
        match &self.config {
            Some(p) => Ok((Config::load(p)?, p.display().to_string())),
            None => Ok((Config::embedded_default()?, "<embedded default>".into())),
        }
    }
}

fn main() -> std::process::ExitCode {
    dmloc_runtime::init_logging();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Config {
            command: ConfigCommand::Check { file, print },
        } => {
            let cfg = Config::load(&file)?;
            // Exactly what `dmloc run` checks before it starts anything.
            graph::preflight(&cfg)?;
            let g = cfg.geometry();
            println!(
                "{}: ok — grid {} × {} × {} ({:.1} MiB f32), cell {} m, backend {}, source {:?}, prefix {:?}",
                file.display(),
                g.ntheta,
                g.ny,
                g.nx,
                g.volume_bytes() as f64 / (1 << 20) as f64,
                g.cell_m,
                cfg.grid.backend.as_str(),
                cfg.source.kind,
                cfg.effective_prefix(),
            );
            if print {
                print!(
                    "{}",
                    toml::to_string_pretty(&cfg).context("serialising the effective config")?
                );
            }
            Ok(())
        }
        Command::Bench {
            command: BenchCommand::Grid(args),
        } => bench::grid(&args),
        Command::Bench {
            command: BenchCommand::Render(args),
        } => bench_render::run(&args),
        Command::Bench {
            command: BenchCommand::Model(args),
        } => bench_model::run(&args),
        Command::Bench {
            command: BenchCommand::Transport(args),
        } => bench_transport::run(&args),
        Command::Run(args) => run_cmd::run(&args),
        Command::Demo(args) => demo::run(&args),
        Command::Echo(args) => client::echo(&args),
        Command::SetPose(args) => client::set_pose(&args),
        Command::Relocalise(args) => client::relocalise(&args),
        Command::Status(args) => client::status(&args),
        Command::Eval(args) => eval_cmd::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Evaluate(args) => evaluate_cmd::run(&args),
        Command::Train(args) => train_cmd::run(&args),
        Command::Calibrate(args) => calibrate_cmd::run(&args),
    }
}
