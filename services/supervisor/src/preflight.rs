//! What `dmloc run` and `dmloc config check` check before anything starts, so that what
//! the check accepts starts: the config, the service binaries, and each service's own
//! check of what it loads (the model against the map, the source).

use crate::child::{check_in_child, child_config_text};
use crate::graph::{BIN_DIR_ENV, Role};
use anyhow::{Context, Result, anyhow, bail};
use dmloc_config::Config;
use std::path::{Path, PathBuf};

/// Checks that would otherwise fail inside a child, after it started: the config, the
/// service binaries, the model file and its card against the map and the source (the sim
/// trajectory, or the replay dataset and its frames), the last two by the services'
/// own `--check`. `dmloc run` runs it before starting
/// anything and `dmloc config check` runs the same, so what the check accepts starts.
pub fn preflight(cfg: &Config) -> Result<PathBuf> {
    // A caller's overrides (`dmloc demo --rtf`) pass the same checks as a file.
    cfg.validate()?;
    let bin_dir = bin_dir()?;
    for role in Role::START_ORDER.into_iter().filter(|r| r.enabled(cfg)) {
        let p = bin_dir.join(role.binary());
        if !p.is_file() {
            bail!(
                "{} not found: build the services (`cargo build --release`) or set {BIN_DIR_ENV}",
                p.display()
            );
        }
    }
    // The model and the source are checked by the services that load them, with their
    // own code (`--check`), so this binary links neither the network nor the dataset.
    let text = child_config_text(cfg)?;
    for (role, service) in [
        (Role::Inference, "heatmap-inference"),
        (Role::Ingest, "camera-ingest"),
    ] {
        check_in_child(&bin_dir.join(role.binary()), service, &text)?;
    }
    Ok(bin_dir)
}

/// Where the service binaries (and `dmloc-lab`) are: `DMLOC_BIN_DIR`, else beside the
/// running binary.
pub fn bin_dir() -> Result<PathBuf> {
    match std::env::var_os(BIN_DIR_ENV) {
        Some(d) => Ok(PathBuf::from(d)),
        None => std::env::current_exe()
            .context("locating the running binary")?
            .parent()
            .map(Path::to_path_buf)
            .ok_or_else(|| anyhow!("the running binary has no parent directory")),
    }
}
