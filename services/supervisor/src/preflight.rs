//! What `dmloc run` and `dmloc config check` check before anything starts, so that what
//! the check accepts starts: the config, the model against the map, the source, the
//! service binaries.

use crate::graph::{BIN_DIR_ENV, Role};
use anyhow::{Context, Result, anyhow, bail};
use dmloc_config::Config;
use std::path::{Path, PathBuf};

/// Checks that would otherwise fail inside a child, after it started: the config, the
/// model file and its card against the map, the source (the sim trajectory, or the replay
/// dataset and its first frame), the service binaries. `dmloc run` runs it before starting
/// anything and `dmloc config check` runs the same, so what the check accepts starts.
pub fn preflight(cfg: &Config) -> Result<PathBuf> {
    // A caller's overrides (`dmloc demo --rtf`) pass the same checks as a file.
    cfg.validate()?;
    dmloc_inference::load_model(cfg)?;
    check_source(cfg)?;
    let bin_dir = bin_dir()?;
    for role in Role::START_ORDER {
        let p = bin_dir.join(role.binary());
        if !p.is_file() {
            bail!(
                "{} not found: build the services (`cargo build --release`) or set {BIN_DIR_ENV}",
                p.display()
            );
        }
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

/// What camera-ingest refuses at its start: a trajectory the simulated car park does not
/// have, or a replay dataset that does not open, lists a missing frame or whose first
/// frame is not `source.frame_size`.
fn check_source(cfg: &Config) -> Result<()> {
    use dmloc_world::dataset::{Dataset, DatasetSpec};
    let s = &cfg.source;
    match s.kind {
        dmloc_config::SourceKind::Sim => {
            if !DatasetSpec::default_set()
                .iter()
                .any(|d| d.trajectory_id == s.trajectory)
            {
                bail!(
                    "source.trajectory = {}: the simulated car park has trajectories 1, 2 and 3",
                    s.trajectory
                );
            }
        }
        dmloc_config::SourceKind::Replay => {
            let dir = s
                .dataset
                .as_ref()
                .context("source.dataset is required for replay")?;
            let ds = Dataset::open(dir)
                .with_context(|| format!("source.dataset = {}", dir.display()))?;
            let csv = dir.join("frames.csv");
            for f in &ds.frames {
                if !f.path.exists() {
                    bail!(
                        "frame {} listed in {} is missing: {}",
                        f.seq,
                        csv.display(),
                        f.path.display()
                    );
                }
                Dataset::check_frame_file(&f.path)
                    .with_context(|| format!("frame {} listed in {}", f.seq, csv.display()))?;
            }
            if let Some(first) = ds.frames.first() {
                let [w, h] = s.frame_size;
                let (fw, fh) = image::image_dimensions(&first.path)
                    .with_context(|| format!("reading frame {}", first.path.display()))?;
                if (fw, fh) != (w, h) {
                    bail!(
                        "frame {} is {fw} × {fh}, but source.frame_size is [{w}, {h}]",
                        first.path.display()
                    );
                }
            }
        }
    }
    Ok(())
}
