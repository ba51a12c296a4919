//! The heatmap-inference process as a library: loading the configured model (the
//! process's `--check`, run by the supervisor's preflight, and `dmloc evaluate` load it
//! the same way) and the node's pure core (`node`), which `main.rs` connects to
//! iceoryx2.

pub mod node;
mod shell;

pub use shell::main;

use dmloc_config::Config;
use dmloc_heatmap::{HeatmapError, MapFrame, SensorModel};

/// Why the configured model cannot be used; names the key and the file. The cause is
/// part of the message (not a `source`), so a chain printed with `{:#}` says it once.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The weights or their model card at `model.path` could not be read, or the card
    /// is for another map than the config's grid.
    #[error("model.path = {path}: {error}")]
    Load {
        /// `model.path`, as configured.
        path: String,
        /// What loading the model said.
        error: HeatmapError,
    },
    /// The model takes another number of cameras than the rig has, or tells another
    /// number of floors apart than the belief has.
    #[error("model.path = {path}: {reason}")]
    Rig {
        /// `model.path`, as configured.
        path: String,
        /// Which count disagrees, naming both keys.
        reason: String,
    },
    /// `model.top_bands` is not a band count this model allows.
    #[error("model.top_bands for {path}: {error}")]
    TopBands {
        /// `model.path` of the model the count was checked against.
        path: String,
        /// Why the model refused the count.
        error: HeatmapError,
    },
}

/// The map region the config's grid covers, as the model card states it.
pub fn map_frame(cfg: &Config) -> MapFrame {
    let geom = cfg.geometry();
    let (w_m, h_m) = geom.extent_m();
    MapFrame {
        origin_m: [geom.origin_x_m, geom.origin_y_m],
        extent_m: [w_m, h_m],
    }
}

/// The sensor model at `model.path`, checked against the config's map, summing
/// `model.top_bands` bands.
pub fn load_model(cfg: &Config) -> Result<SensorModel, ModelError> {
    let path = cfg.model.path.display().to_string();
    let mut model = SensorModel::load(&cfg.model.path, Some(&map_frame(cfg))).map_err(|error| {
        ModelError::Load {
            path: path.clone(),
            error,
        }
    })?;
    if model.cameras() != cfg.source.cameras as usize {
        return Err(ModelError::Rig {
            path,
            reason: format!(
                "the model takes frame sets of {} camera(s) (its card's model.cameras), source.cameras = {}",
                model.cameras(),
                cfg.source.cameras
            ),
        });
    }
    if model.floors() > 1 && model.floors() != cfg.map.floors {
        return Err(ModelError::Rig {
            path,
            reason: format!(
                "the model tells {} floors apart (its card's model.floors), map.floors = {}",
                model.floors(),
                cfg.map.floors
            ),
        });
    }
    model
        .set_top_bands(cfg.model.top_bands)
        .map_err(|error| ModelError::TopBands { path, error })?;
    Ok(model)
}
