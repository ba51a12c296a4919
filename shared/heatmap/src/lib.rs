//! The sensor model of the paper: a CNN that maps one camera image to a bird's-eye
//! pose-likelihood heatmap over the whole map (N likelihood bands per cell; the sensor
//! plane is the probability of the top n bands), and the PoseNet baseline on the same
//! encoder. Training, model cards and the inference APIs live here.

pub mod adam;
pub mod calibrate;
pub mod config;
pub mod data;
pub mod model;
pub mod net;
pub mod target;
pub mod train;

pub use config::{Arch, ModelConfig};
pub use model::{ModelCard, PoseRegressor, SensorModel, card_path};
pub use target::MapFrame;

#[derive(Debug, thiserror::Error)]
pub enum HeatmapError {
    #[error("model: {0}")]
    Model(String),
    #[error("model mismatch: {0}")]
    Mismatch(String),
    #[error("model config: {0}")]
    Config(String),
    #[error("training data: {0}")]
    Data(String),
    #[error("input: {0}")]
    Input(String),
    #[error("tensor: {0}")]
    Tensor(#[from] candle_core::Error),
}
