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
    /// Config file (default: the embedded one — `config/rig.toml`, the paper's setting,
    /// for `run`, `demo` and a rig's sets in `evaluate`; `config/default.toml` otherwise).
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

    /// As [`Self::load`], but with no file the embedded paper's setting (`config/rig.toml`:
    /// three storeys, the three-camera rig), which `dmloc run` and `dmloc demo` start by
    /// default. A file's missing keys still take `config/default.toml`'s values.
    pub fn load_or_rig(&self) -> Result<(Config, String)> {
        match &self.config {
            Some(_) => self.load(),
            None => Ok((Config::embedded_rig()?, "<embedded config/rig.toml>".into())),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// With no file `dmloc run` and `dmloc demo` start the paper's setting; the other
    /// commands, and a file's missing keys, the one-storey default.
    #[test]
    fn without_a_file_run_takes_the_rig() {
        let none = ConfigArg { config: None };
        let (rig, origin) = none.load_or_rig().unwrap();
        assert_eq!((rig.map.floors, rig.source.cameras), (3, 3));
        assert!(origin.contains("rig.toml"), "{origin}");
        let (plain, _) = none.load().unwrap();
        assert_eq!((plain.map.floors, plain.source.cameras), (1, 1));
        let dir = std::env::temp_dir().join(format!("dmloc-configarg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("partial.toml");
        std::fs::write(&file, "[grid]\nbackend = \"cpu\"\n").unwrap();
        let (partial, _) = ConfigArg { config: Some(file) }.load_or_rig().unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!((partial.map.floors, partial.source.cameras), (1, 1));
    }
}
