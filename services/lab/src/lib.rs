//! `dmloc-lab`: the lab's commands, kept out of the vehicle's `dmloc` (which runs this
//! binary for them, so users type `dmloc demo` as before).

mod bench;
mod bench_model;
mod bench_render;
mod bench_transport;
mod calibrate_cmd;
mod demo;
mod eval_cmd;
mod evaluate_cmd;
mod simulate;
mod train_cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "dmloc",
    bin_name = "dmloc",
    version,
    about = "dmloc's lab commands: the demo, the simulator, training, evaluation, benchmarks"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The whole graph on the synthetic car park, live, then the results and a plot.
    Demo(demo::DemoArgs),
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

/// The `dmloc-lab` command: parse, run, exit code.
pub fn main() -> std::process::ExitCode {
    dmloc_supervisor::main_with(|| run(Cli::parse()))
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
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
        Command::Demo(args) => demo::run(&args),
        Command::Eval(args) => eval_cmd::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Evaluate(args) => evaluate_cmd::run(&args),
        Command::Train(args) => train_cmd::run(&args),
        Command::Calibrate(args) => calibrate_cmd::run(&args),
    }
}
