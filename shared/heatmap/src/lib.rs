//! The sensor model of the paper: a CNN that maps one camera image to a bird's-eye
//! pose-likelihood heatmap over the whole map (N likelihood bands per cell; the sensor
//! plane is the probability of the top n bands), and the PoseNet baseline on the same
//! encoder. Training, model cards and the inference APIs live here.

#![warn(missing_docs)]

pub mod adam;
pub mod bntrain;
pub mod calibrate;
pub mod config;
pub mod data;
pub mod gemmconv;
pub mod infer;
pub mod model;
pub mod net;
pub mod target;
pub mod train;

#[cfg(test)]
mod testutil;

pub use config::{Arch, ModelConfig};
pub use model::{ModelCard, PoseRegressor, SensorModel, card_path};
pub use target::MapFrame;

/// Everything that can go wrong while loading, checking, training or running a model.
#[derive(Debug, thiserror::Error)]
pub enum HeatmapError {
    /// Weights or model card missing, unreadable or malformed, or a file that cannot be written.
    #[error("model: {0}")]
    Model(String),
    /// A model or checkpoint that does not fit what the caller runs: another architecture, map
    /// or network shape.
    #[error("model mismatch: {0}")]
    Mismatch(String),
    /// A [`ModelConfig`] that fails validation (a `top_bands` the model cannot give
    /// included), or a network that does not match its own config.
    #[error("model config: {0}")]
    Config(String),
    /// Training or validation data that cannot be used.
    #[error("training data: {0}")]
    Data(String),
    /// An input image whose size does not match its bytes.
    #[error("input: {0}")]
    Input(String),
    /// A tensor operation failed.
    #[error("tensor: {0}")]
    Tensor(#[from] candle_core::Error),
}
