//! The daemon's supervisor as a library: the process graph (start, watch, restart, stop),
//! the preflight that `dmloc run` and `dmloc config check` share, and the clients of a
//! running graph. The `dmloc` binary is a thin command line over it; the lab binary
//! (`dmloc-lab`: demo, simulate, train, evaluate, benchmarks) drives the same graph.

pub mod child;
pub mod cli;
pub mod client;
pub mod graph;
pub mod live;
pub mod metrics;
pub mod policy;
pub mod preflight;
pub mod record;
pub mod run_cmd;

use anyhow::{Context, Result};
use clap::Args;
use dmloc_config::Config;
use std::path::{Path, PathBuf};

/// The `main` of both command-line binaries: logging first, then the command; an error
/// is printed once with its causes, and the exit code says failure.
pub fn main_with(run: impl FnOnce() -> Result<()>) -> std::process::ExitCode {
    dmloc_runtime::init_logging();
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// A config file, or the embedded default when none is given.
#[derive(Args, Clone, Debug)]
pub struct ConfigArg {
    /// Config file (default: the embedded demo configuration).
    #[arg(long, short)]
    pub config: Option<PathBuf>,
}

impl ConfigArg {
    /// The config and where it came from (for messages).
    pub fn load(&self) -> Result<(Config, String)> {
        match &self.config {
            Some(p) => Ok((Config::load(p)?, p.display().to_string())),
            None => Ok((Config::embedded_default()?, "<embedded default>".into())),
        }
    }
}

/// `dmloc config check FILE [--print]`: exactly what `dmloc run` checks before it starts
/// anything, then a one-line summary (and the effective config as TOML).
pub fn config_check(file: &Path, print: bool) -> Result<()> {
    let cfg = Config::load(file)?;
    preflight::preflight(&cfg)?;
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
