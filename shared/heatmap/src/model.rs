//! Weights with their model card, and the two inference APIs: the sensor model (image →
//! likelihood plane) and the PoseNet regressor (image → pose).

use crate::HeatmapError;
use crate::config::{Arch, ModelConfig};
use crate::data::to_input;
use crate::infer::{InferenceNet, InferenceOut};
use crate::net::{HeatmapNet, PoseNet};
use crate::target::{MapFrame, plane_from_logits};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use dmloc_geometry::Pose2;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Card format version.
pub const CARD_FORMAT: u32 = 1;

/// How a model was made and how well it did: written beside the weights as
/// `NAME.card.json`, checked on load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// Card format version, [`CARD_FORMAT`] when written.
    pub format: u32,
    /// The network's shape.
    pub model: ModelConfig,
    /// The map region the heatmap covers (and PoseNet's normalisation).
    pub map: MapFrame,
    /// The world the training data came from (`world.toml`'s seed), when known.
    pub world_seed: Option<u64>,
    /// How it was trained.
    pub training: TrainingInfo,
    /// How well it did.
    pub metrics: Metrics,
    /// The plane's calibration (`dmloc calibrate`); absent: the raw top-band probability.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::calibrate::Calibration>,
}

/// The training run's options, as recorded in the card.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingInfo {
    /// The exact command line that trained it.
    pub command: String,
    /// The training dataset directory.
    pub data: String,
    /// Seed of initialisation, shuffling and augmentation.
    pub seed: u64,
    /// Epochs asked for.
    pub epochs: usize,
    /// Frames per batch.
    pub batch: usize,
    /// Initial learning rate.
    pub lr: f64,
    /// The learning rate is multiplied by `gamma` every this many epochs.
    pub lr_step_epochs: usize,
    /// Learning-rate decay factor.
    pub gamma: f64,
    /// Training frames per epoch (after the stride).
    pub frames_train: usize,
    /// Validation frames.
    pub frames_val: usize,
}

/// How training went, as of the last finished epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Metrics {
    /// Epochs finished, across resumed runs.
    pub epochs_done: usize,
    /// Mean training loss over the last epoch.
    pub train_loss: f64,
    /// Position error on the validation split, metres (None without validation frames).
    pub val_median_m: Option<f64>,
    /// Root mean square position error on the validation split, metres (None without
    /// validation frames).
    pub val_rmse_m: Option<f64>,
    /// Share of validation frames whose most probable floor is right (models with a floor
    /// head).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_floor_accuracy: Option<f64>,
    /// Wall time spent training, across resumed runs, seconds.
    pub seconds: f64,
}

/// `dir/name.safetensors` → `dir/name.card.json`.
pub fn card_path(weights: &Path) -> PathBuf {
    let stem = weights
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    weights.with_file_name(format!("{stem}.card.json"))
}

impl ModelCard {
    /// Reads and validates the card beside `weights` (see [`card_path`]): a regular file of
    /// at most 1 MiB, of format [`CARD_FORMAT`], with a valid network shape and calibration.
    pub fn load(weights: &Path) -> Result<Self, HeatmapError> {
        let p = card_path(weights);
        // A card is a few KiB of JSON: refuse anything else before reading it.
        match std::fs::metadata(&p) {
            Ok(m) if !m.is_file() => {
                return Err(HeatmapError::Model(format!(
                    "model card {}: not a regular file",
                    p.display()
                )));
            }
            Ok(m) if m.len() > 1 << 20 => {
                return Err(HeatmapError::Model(format!(
                    "model card {}: {} bytes, over the limit of 1 MiB",
                    p.display(),
                    m.len()
                )));
            }
            _ => {}
        }
        let text = std::fs::read_to_string(&p).map_err(|e| {
            HeatmapError::Model(format!(
                "model card {} (beside {}): {e}",
                p.display(),
                weights.display()
            ))
        })?;
        let card: ModelCard = serde_json::from_str(&text)
            .map_err(|e| HeatmapError::Model(format!("model card {}: {e}", p.display())))?;
        if card.format != CARD_FORMAT {
            return Err(HeatmapError::Model(format!(
                "model card {}: format {} (expected {CARD_FORMAT})",
                p.display(),
                card.format
            )));
        }
        card.model
            .validate()
            .map_err(|e| HeatmapError::Model(format!("model card {}: {e}", p.display())))?;
        if let Some(c) = &card.calibration {
            c.validate()
                .map_err(|e| HeatmapError::Model(format!("model card {}: {e}", p.display())))?;
        }
        Ok(card)
    }

    /// Writes the card beside `weights` (see [`card_path`]) as pretty-printed JSON.
    pub fn save(&self, weights: &Path) -> Result<(), HeatmapError> {
        let p = card_path(weights);
        let text =
            serde_json::to_string_pretty(self).map_err(|e| HeatmapError::Model(e.to_string()))?;
        std::fs::write(&p, text + "\n")
            .map_err(|e| HeatmapError::Model(format!("{}: {e}", p.display())))
    }

    /// Refuses a card whose architecture or map differs from what the caller runs.
    pub fn check(
        &self,
        weights: &Path,
        arch: Arch,
        map: Option<&MapFrame>,
    ) -> Result<(), HeatmapError> {
        let p = card_path(weights);
        if self.model.arch != arch {
            return Err(HeatmapError::Mismatch(format!(
                "{}: model.arch is \"{}\", expected \"{}\"",
                p.display(),
                self.model.arch.as_str(),
                arch.as_str()
            )));
        }
        if let Some(m) = map {
            let close =
                |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6;
            if !close(self.map.origin_m, m.origin_m) || !close(self.map.extent_m, m.extent_m) {
                return Err(HeatmapError::Mismatch(format!(
                    "{}: the model covers origin {:?} m, extent {:?} m; the configured map is origin {:?} m, extent {:?} m",
                    p.display(),
                    self.map.origin_m,
                    self.map.extent_m,
                    m.origin_m,
                    m.extent_m
                )));
            }
        }
        Ok(())
    }
}

/// The network and its variables, either kind.
pub(crate) enum Net {
    Heatmap(HeatmapNet),
    Posenet(PoseNet),
}

pub(crate) fn build(
    cfg: &ModelConfig,
    varmap: &VarMap,
    device: &Device,
) -> Result<Net, HeatmapError> {
    cfg.validate().map_err(HeatmapError::Config)?;
    let vb = VarBuilder::from_varmap(varmap, DType::F32, device);
    Ok(match cfg.arch {
        Arch::Heatmap => Net::Heatmap(HeatmapNet::new(cfg, vb)?),
        Arch::Posenet => Net::Posenet(PoseNet::new(cfg, vb)?),
    })
}

/// Loads weights and card, checking both against what the caller expects.
fn load(
    weights: &Path,
    arch: Arch,
    map: Option<&MapFrame>,
) -> Result<(ModelCard, Net, VarMap), HeatmapError> {
    if !weights.is_file() {
        return Err(HeatmapError::Model(format!(
            "model weights {} not found",
            weights.display()
        )));
    }
    let card = ModelCard::load(weights)?;
    card.check(weights, arch, map)?;
    let device = Device::Cpu;
    let mut varmap = VarMap::new();
    let net = build(&card.model, &varmap, &device)?;
    varmap.load(weights).map_err(|e| {
        HeatmapError::Mismatch(format!(
            "{}: weights do not fit the card's architecture: {e}",
            weights.display()
        ))
    })?;
    Ok((card, net, varmap))
}

/// Images to a `[B, 3, h, w]` tensor at the model's input size.
fn batch(cfg: &ModelConfig, images: &[(&[u8], usize, usize)]) -> Result<Tensor, HeatmapError> {
    let [w, h] = cfg.input;
    let per = 3 * w * h;
    let mut data = vec![0.0f32; images.len() * per];
    for (k, (rgb, sw, sh)) in images.iter().enumerate() {
        if rgb.len() != sw * sh * 3 {
            return Err(HeatmapError::Input(format!(
                "image of {} bytes is not {sw} × {sh} RGB8",
                rgb.len()
            )));
        }
        to_input(rgb, *sw, *sh, w, h, &mut data[k * per..(k + 1) * per]);
    }
    Ok(Tensor::from_vec(
        data,
        (images.len(), 3, h, w),
        &Device::Cpu,
    )?)
}

/// Floor f's likelihood from a floor head: the plane × p(f), into `out` (reused).
pub fn plane_on_floor(plane: &[f32], p_floor: f32, out: &mut Vec<f32>) {
    out.clear();
    out.extend(plane.iter().map(|&v| v * p_floor));
}

/// One row per frame set: planes, or floor probabilities.
pub type Planes = Vec<Vec<f32>>;

/// The sensor model: camera image → M × M likelihood plane over the card's map region.
pub struct SensorModel {
    /// The model's card: its shape, map region and calibration.
    pub card: ModelCard,
    /// The trained network's eval-mode forward, batch norms folded in.
    net: InferenceNet,
    /// The network itself: what the inference forward is checked and benchmarked against.
    reference: HeatmapNet,
    _vars: VarMap,
}

impl SensorModel {
    /// `map`: the map the caller localises in; a model trained for another is refused.
    pub fn load(weights: &Path, map: Option<&MapFrame>) -> Result<Self, HeatmapError> {
        let (card, net, vars) = load(weights, Arch::Heatmap, map)?;
        match net {
            Net::Heatmap(reference) => Ok(Self {
                net: InferenceNet::new(&card.model, &vars)?,
                card,
                reference,
                _vars: vars,
            }),
            Net::Posenet(_) => Err(HeatmapError::Mismatch("not a heatmap model".into())),
        }
    }

    /// Side M of the square plane, cells.
    pub fn heatmap_size(&self) -> usize {
        self.card.model.heatmap_size()
    }

    /// Sums the top `n` bands into the plane instead of the card's default; `n` must be
    /// below the model's band count.
    pub fn set_top_bands(&mut self, n: usize) -> Result<(), HeatmapError> {
        let mut m = self.card.model.clone();
        m.top_bands = n;
        m.validate()
            .map_err(|e| HeatmapError::Config(format!("top_bands = {n}: {e}")))?;
        self.card.model = m;
        Ok(())
    }

    /// Views per frame set the model takes (1: one camera).
    pub fn cameras(&self) -> usize {
        self.card.model.cameras
    }

    /// Floors the model tells apart (1: the plane is every floor's).
    pub fn floors(&self) -> usize {
        self.card.model.floors
    }

    /// Planes (row-major, row 0 at the map origin's y) for CHW frames already at input size.
    pub fn planes_from_input(&self, input: &Tensor) -> Result<Vec<Vec<f32>>, HeatmapError> {
        Ok(self.outputs_from_input(input)?.0)
    }

    /// Planes and, with a floor head, each frame set's floor probabilities (calibrated
    /// when the card says how), for `[B · cameras, 3, h, w]` at input size.
    pub fn outputs_from_input(
        &self,
        input: &Tensor,
    ) -> Result<(Planes, Option<Planes>), HeatmapError> {
        self.outputs_from(self.net.forward(input)?)
    }

    /// [`Self::outputs_from_input`] through the network's own (autograd) forward, which
    /// the inference forward is checked against: for benchmarks and checks, not the
    /// service.
    pub fn reference_outputs_from_input(
        &self,
        input: &Tensor,
    ) -> Result<(Planes, Option<Planes>), HeatmapError> {
        let mut out = self.reference.forward_all(input, false)?;
        let logits = out
            .heads
            .pop()
            .ok_or_else(|| HeatmapError::Config("the network has no output head".into()))?;
        self.outputs_from(InferenceOut {
            logits,
            floor_logits: out.floor_logits,
        })
    }

    /// An input batch at the model's input size from RGB8 images (any size; each is
    /// resampled), `[images, 3, h, w]`.
    pub fn input_batch(&self, images: &[(&[u8], usize, usize)]) -> Result<Tensor, HeatmapError> {
        batch(&self.card.model, images)
    }

    fn outputs_from(&self, out: InferenceOut) -> Result<(Planes, Option<Planes>), HeatmapError> {
        let floors = match &out.floor_logits {
            Some(l) => {
                let t = self
                    .card
                    .calibration
                    .as_ref()
                    .map_or(1.0, |c| c.floor_temperature);
                let p = candle_nn::ops::softmax(&(l / t)?, 1)?.to_vec2::<f32>()?;
                let mix = self.card.calibration.as_ref().map_or(0.0, |c| c.floor_mix) as f32;
                let n = self.card.model.floors as f32;
                Some(
                    p.into_iter()
                        .map(|r| r.into_iter().map(|v| (1.0 - mix) * v + mix / n).collect())
                        .collect(),
                )
            }
            None => None,
        };
        let planes = plane_from_logits(&out.logits, self.card.model.top_bands)?;
        let b = planes.dim(0)?;
        let mut out: Vec<Vec<f32>> = (0..b)
            .map(|i| {
                planes
                    .get(i)
                    .and_then(|p| p.flatten_all()?.to_vec1::<f32>())
            })
            .collect::<Result<_, _>>()?;
        if let Some(c) = &self.card.calibration {
            for p in &mut out {
                c.apply(p);
            }
        }
        Ok((out, floors))
    }

    /// One RGB8 image (any size; it is resampled to the input) → its plane.
    pub fn plane(&self, rgb: &[u8], width: usize, height: usize) -> Result<Vec<f32>, HeatmapError> {
        let x = batch(&self.card.model, &[(rgb, width, height)])?;
        Ok(self.planes_from_input(&x)?.remove(0))
    }

    /// One frame set → its plane (every floor's) and, with a floor head, p(floor).
    fn set_outputs(
        &self,
        views: &[(&[u8], usize, usize)],
    ) -> Result<(Vec<f32>, Option<Vec<f32>>), HeatmapError> {
        if views.len() != self.cameras() {
            return Err(HeatmapError::Input(format!(
                "a frame set of {} image(s), the model takes {} (model.cameras)",
                views.len(),
                self.cameras()
            )));
        }
        let x = batch(&self.card.model, views)?;
        let (mut planes, floors) = self.outputs_from_input(&x)?;
        Ok((planes.remove(0), floors.map(|mut f| f.remove(0))))
    }

    /// One frame set → its plane over every floor (before the floor head).
    pub fn plane_set(&self, views: &[(&[u8], usize, usize)]) -> Result<Vec<f32>, HeatmapError> {
        Ok(self.set_outputs(views)?.0)
    }

    /// One frame set (a rig's RGB8 images in rig order, each `(pixels, width, height)`)
    /// → one plane per floor the model tells apart (the plane × p(floor)), or one plane.
    pub fn floor_planes(
        &self,
        views: &[(&[u8], usize, usize)],
    ) -> Result<Vec<Vec<f32>>, HeatmapError> {
        let (plane, floors) = self.set_outputs(views)?;
        Ok(match floors {
            Some(p) => p
                .iter()
                .map(|&pf| {
                    let mut out = Vec::new();
                    plane_on_floor(&plane, pf, &mut out);
                    out
                })
                .collect(),
            None => vec![plane],
        })
    }
}

/// PoseNet: camera image → pose in the map.
pub struct PoseRegressor {
    /// The model's card: its shape and map region.
    pub card: ModelCard,
    net: PoseNet,
    _vars: VarMap,
}

impl PoseRegressor {
    /// Loads PoseNet weights and their card; `map`: the map the caller localises in, a model
    /// trained for another is refused.
    pub fn load(weights: &Path, map: Option<&MapFrame>) -> Result<Self, HeatmapError> {
        let (card, net, vars) = load(weights, Arch::Posenet, map)?;
        match net {
            Net::Posenet(net) => Ok(Self {
                card,
                net,
                _vars: vars,
            }),
            Net::Heatmap(_) => Err(HeatmapError::Mismatch("not a PoseNet model".into())),
        }
    }

    /// Poses in the map for CHW frames already at input size.
    pub fn poses_from_input(&self, input: &Tensor) -> Result<Vec<Pose2>, HeatmapError> {
        let out = self.net.forward(input, false)?.to_vec2::<f32>()?;
        let m = &self.card.map;
        Ok(out
            .iter()
            .map(|r| {
                Pose2::new(
                    m.origin_m[0] + r[0] as f64 * m.extent_m[0],
                    m.origin_m[1] + r[1] as f64 * m.extent_m[1],
                    (r[3] as f64).atan2(r[2] as f64),
                )
            })
            .collect())
    }

    /// One RGB8 image (any size; it is resampled to the input) → its pose in the map.
    pub fn pose(&self, rgb: &[u8], width: usize, height: usize) -> Result<Pose2, HeatmapError> {
        let x = batch(&self.card.model, &[(rgb, width, height)])?;
        Ok(self.poses_from_input(&x)?.remove(0))
    }
}
