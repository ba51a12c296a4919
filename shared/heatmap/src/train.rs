//! Training: Adam with the paper's step decay, augmentation, a validation split, per-epoch
//! checkpoints (weights, optimiser state, card) and resume.

use crate::HeatmapError;
use crate::adam::{Adam, state_path};
use crate::config::ModelConfig;
use crate::data::{Frames, augment};
use crate::model::{CARD_FORMAT, Metrics, ModelCard, Net, TrainingInfo, build, card_path};
use crate::target::{MapFrame, argmax_rows, batch_targets, head_loss, plane_from_logits};
use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use dmloc_world::dataset::Dataset;
use dmloc_world::rng::Rng;
use std::path::PathBuf;
use std::time::Instant;

/// What [`train`] trains and where it writes it.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The training dataset directory.
    pub data: PathBuf,
    /// Where the weights go (safetensors); the card and the optimiser state are written beside
    /// them.
    pub out: PathBuf,
    /// The network's shape.
    pub model: ModelConfig,
    /// Epochs to train in all (a resumed run goes on to this many).
    pub epochs: usize,
    /// Frames per batch.
    pub batch: usize,
    /// Initial learning rate.
    pub lr: f64,
    /// Multiply the learning rate by `gamma` every this many epochs.
    pub lr_step_epochs: usize,
    /// Learning-rate decay factor.
    pub gamma: f64,
    /// Seed of initialisation, shuffling and augmentation.
    pub seed: u64,
    /// Use only the first this many frames (0 = all).
    pub max_frames: usize,
    /// Train on every this-many-th frame per epoch (consecutive frames at 10 Hz are near
    /// copies); the offset turns with the epoch, so every frame is used over `stride` epochs.
    pub stride: usize,
    /// Validation set: a dataset of days the training set does not have (`dmloc simulate`'s
    /// `val`). Absent: every 10th block of 50 frames of `data` is held out.
    pub val_data: Option<PathBuf>,
    /// Validate on every this-many-th frame of `val_data`.
    pub val_stride: usize,
    /// Go on from the checkpoint at `out` if there is one.
    pub resume: bool,
    /// Start from another model's weights (e.g. a one-camera model for a rig): every
    /// variable of the same name and shape is copied; a one-camera bridge goes to the
    /// camera looking straight ahead and the other cameras' bridge weights start at 0, so
    /// training begins from the one-camera network's output; a plain last head goes into
    /// a sub-pixel one as four copies (the finer plane starts as the coarse one).
    pub init_from: Option<PathBuf>,
    /// Weight of the floor head's cross-entropy beside the heatmap loss.
    pub floor_weight: f64,
    /// Train on this one camera of a rig's sets (its name in `frames.csv`), as a vehicle
    /// with only that camera would see the drive; `None`: every camera.
    pub camera: Option<String>,
    /// Recorded in the card.
    pub command: String,
}

/// Reported after every step (`val_*` after each epoch).
#[derive(Debug, Clone, Default)]
pub struct Progress {
    /// The current epoch, from 0.
    pub epoch: usize,
    /// Epochs in all.
    pub epochs: usize,
    /// Step within the epoch, from 1.
    pub step: usize,
    /// Steps per epoch.
    pub steps: usize,
    /// The step's loss; after an epoch, the epoch's mean loss.
    pub loss: f64,
    /// Median position error on the validation frames, metres, after an epoch (NaN without
    /// validation frames); `None` after a step.
    pub val_median_m: Option<f64>,
    /// Share of validation frames whose most probable floor is right, after an epoch of a
    /// model with a floor head.
    pub val_floor_accuracy: Option<f64>,
}

/// Every 10th block of 50 consecutive frames is held out: neighbouring frames are nearly
/// the same view, so a random split would leak.
pub fn split(n: usize) -> (Vec<usize>, Vec<usize>) {
    (0..n).partition(|i| (i / 50) % 10 != 9)
}

/// Seeded initialisation (candle's CPU generator cannot be seeded): He-normal weights,
/// unit scales and zero biases and running means, in name order.
fn init(varmap: &VarMap, seed: u64) -> Result<(), HeatmapError> {
    let mut rng = Rng::derive(seed, 0x1417);
    let data = varmap
        .data()
        .lock()
        .map_err(|_| HeatmapError::Config("variable map poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let shape = var.shape().clone();
        let dims = shape.dims().to_vec();
        let n = shape.elem_count();
        let leaf = name.rsplit('.').next().unwrap_or("");
        let values: Vec<f32> = match leaf {
            "running_var" => vec![1.0; n],
            "running_mean" | "bias" => vec![0.0; n],
            "weight" if dims.len() == 1 => vec![1.0; n], // BatchNorm scale
            _ => {
                let fan_in: usize = if dims.len() > 1 {
                    dims[1..].iter().product()
                } else {
                    1
                };
                let std = (2.0 / fan_in.max(1) as f64).sqrt();
                (0..n).map(|_| (rng.normal() * std) as f32).collect()
            }
        };
        var.set(&Tensor::from_vec(values, shape, &Device::Cpu)?)?;
    }
    Ok(())
}

/// `[len(idx) · cameras, 3, h, w]`: each frame set's views consecutive, each view
/// augmented on its own (the cameras' exposures differ).
fn input_tensor(
    frames: &Frames,
    idx: &[usize],
    aug: Option<(&mut Rng, usize)>,
) -> Result<Tensor, HeatmapError> {
    let [w, h] = frames.input;
    let per = 3 * w * h;
    let mut data = Vec::with_capacity(idx.len() * frames.cameras * per);
    for &i in idx {
        data.extend_from_slice(frames.frame(i));
    }
    if let Some((rng, max_shift_px)) = aug {
        for chunk in data.chunks_mut(per) {
            augment(chunk, w, h, max_shift_px, rng);
        }
    }
    Ok(Tensor::from_vec(
        data,
        (idx.len() * frames.cameras, 3, h, w),
        &Device::Cpu,
    )?)
}

/// Share of `idx` whose most probable floor is the true one (`None` without a floor head).
pub(crate) fn floor_accuracy(
    net: &Net,
    frames: &Frames,
    idx: &[usize],
) -> Result<Option<f64>, HeatmapError> {
    let Net::Heatmap(n) = net else {
        return Ok(None);
    };
    let mut right = 0usize;
    for chunk in idx.chunks(64) {
        let x = input_tensor(frames, chunk, None)?;
        let Some(logits) = n.forward_all(&x, false)?.floor_logits else {
            return Ok(None);
        };
        let best = logits.argmax(1)?.to_vec1::<u32>()?;
        right += chunk
            .iter()
            .zip(best)
            .filter(|&(&i, b)| frames.floors[i] == b)
            .count();
    }
    Ok((!idx.is_empty()).then(|| right as f64 / idx.len() as f64))
}

/// Copies `from`'s weights into `varmap` by name where the shapes agree; a one-camera
/// bridge into a rig's goes to camera `centre`'s columns, the rest of it set to 0; a
/// plain last head into a sub-pixel one goes to each of its four sub-cells; a plain stem
/// into a full-resolution one is spread over the pixels it averaged.
pub fn init_from_model(
    varmap: &VarMap,
    cfg: &ModelConfig,
    from: &std::path::Path,
    centre: usize,
) -> Result<usize, HeatmapError> {
    let card = crate::model::ModelCard::load(from)?;
    if card.model.arch != cfg.arch {
        return Err(HeatmapError::Mismatch(format!(
            "{}: a {} model cannot start a {} one",
            from.display(),
            card.model.arch.as_str(),
            cfg.arch.as_str()
        )));
    }
    let src = candle_core::safetensors::load(from, &Device::Cpu)?;
    let data = varmap
        .data()
        .lock()
        .map_err(|_| HeatmapError::Config("variable map poisoned".into()))?;
    let mut copied = 0;
    for (name, var) in data.iter() {
        let Some(t) = src.get(name) else { continue };
        if t.dims() == var.dims() {
            var.set(t)?;
            copied += 1;
        } else if name == "bridge.weight"
            && cfg.cameras > 1
            && card.model.cameras == 1
            && t.dim(0)? == var.dim(0)?
            && t.dim(1)? * cfg.cameras == var.dim(1)?
        {
            let per = t.dim(1)?;
            let zeros = Tensor::zeros((t.dim(0)?, per), DType::F32, &Device::Cpu)?;
            let parts: Vec<&Tensor> = (0..cfg.cameras)
                .map(|k| if k == centre { t } else { &zeros })
                .collect();
            var.set(&Tensor::cat(&parts, 1)?)?;
            copied += 1;
        } else {
            for convert in SHAPE_CONVERSIONS {
                if let Some(c) = convert(cfg, &card.model, name, t, var.dims())? {
                    var.set(&c)?;
                    copied += 1;
                    break;
                }
            }
        }
    }
    Ok(copied)
}

/// A variable of `from`'s shape carried into `cfg`'s (`dims`), or `None` where the
/// conversion does not apply.
type ShapeConversion = fn(
    cfg: &ModelConfig,
    from: &ModelConfig,
    name: &str,
    t: &Tensor,
    dims: &[usize],
) -> Result<Option<Tensor>, HeatmapError>;

/// The exact conversions `--init-from` tries, in order, on a variable whose shape differs.
const SHAPE_CONVERSIONS: [ShapeConversion; 2] = [subpixel_from_plain, full_stem_from_plain];

/// A plain last head's weights (`[N, C, 1, 1]`, bias `[N]`) for a sub-pixel one
/// (`[4N, …]`): every band's four sub-cells start as copies of it, so the finer plane
/// starts as the coarse one repeated 2 × 2 and fine-tuning starts from the model's
/// function, not from a fresh head. `None` where it is not that case.
fn subpixel_from_plain(
    cfg: &ModelConfig,
    from: &ModelConfig,
    name: &str,
    t: &Tensor,
    dims: &[usize],
) -> Result<Option<Tensor>, HeatmapError> {
    let last_head = format!("up{}.head.", cfg.decoder_widths.len().saturating_sub(1));
    let (src, dst) = (t.dims(), dims);
    let fits = cfg.subpixel_head
        && !from.subpixel_head
        && name.contains(&last_head)
        && !src.is_empty()
        && src.len() == dst.len()
        && dst[0] == 4 * src[0]
        && src[1..] == dst[1..];
    if !fits {
        return Ok(None);
    }
    // Channel 4n + k is band n's sub-cell k (see the net's pixel shuffle).
    let stacked = Tensor::stack(&[t, t, t, t], 1)?;
    Ok(Some(stacked.reshape(dims)?))
}

/// A plain stem's kernel (`[C, 3, 3, 3]`, stride 2 over a 2 × box-downsampled frame) for
/// a full-resolution one (`[C, 3, 6, 6]`, stride 4, padding 2, over the frame itself):
/// each tap is spread over the 2 × 2 pixels it averaged, a quarter each, so on frames of
/// even size the two stems compute the same features. `None` where it is not that case.
fn full_stem_from_plain(
    cfg: &ModelConfig,
    from: &ModelConfig,
    name: &str,
    t: &Tensor,
    dims: &[usize],
) -> Result<Option<Tensor>, HeatmapError> {
    let fits = cfg.full_res_stem
        && !from.full_res_stem
        && name.ends_with("encoder.stem.conv.weight")
        && t.dims().len() == 4
        && dims.len() == 4
        && t.dims()[..2] == dims[..2]
        && t.dims()[2..] == [3, 3]
        && dims[2..] == [6, 6];
    if !fits {
        return Ok(None);
    }
    let (c, i) = (dims[0], dims[1]);
    let spread = t
        .reshape((c, i, 3, 1, 3, 1))?
        .broadcast_as((c, i, 3, 2, 3, 2))?
        .contiguous()?
        .reshape(dims)?;
    Ok(Some((spread * 0.25)?))
}

/// Position errors on `idx` (metres), from the heatmap's argmax or PoseNet's output.
pub(crate) fn position_errors(
    net: &Net,
    cfg: &ModelConfig,
    map: &MapFrame,
    frames: &Frames,
    idx: &[usize],
) -> Result<Vec<f64>, HeatmapError> {
    let mut errs = Vec::with_capacity(idx.len());
    for chunk in idx.chunks(64) {
        let x = input_tensor(frames, chunk, None)?;
        let est: Vec<(f64, f64)> = match net {
            Net::Heatmap(n) => {
                let heads = n.forward(&x, false)?;
                let last = heads
                    .last()
                    .ok_or_else(|| HeatmapError::Config("no output head".into()))?;
                let s = cfg.heatmap_size();
                let planes = plane_from_logits(last, cfg.top_bands)?.flatten_from(1)?;
                argmax_rows(&planes)?
                    .into_iter()
                    .map(|k| map.cell_centre(s, (k as usize % s) as f64, (k as usize / s) as f64))
                    .collect()
            }
            Net::Posenet(n) => n
                .forward(&x, false)?
                .to_vec2::<f32>()?
                .iter()
                .map(|r| {
                    (
                        map.origin_m[0] + r[0] as f64 * map.extent_m[0],
                        map.origin_m[1] + r[1] as f64 * map.extent_m[1],
                    )
                })
                .collect(),
        };
        for (&i, (ex, ey)) in chunk.iter().zip(est) {
            let p = frames.poses[i];
            errs.push((ex - p.x_m).hypot(ey - p.y_m));
        }
    }
    Ok(errs)
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        f64::NAN
    } else {
        s[s.len() / 2]
    }
}

/// Trains and writes `opts.out` (safetensors) and its card after every epoch.
pub fn train(
    opts: &TrainOptions,
    progress: &mut dyn FnMut(&Progress),
) -> Result<ModelCard, HeatmapError> {
    let cfg = &opts.model;
    cfg.validate().map_err(HeatmapError::Config)?;
    let ds = Dataset::open(&opts.data).map_err(|e| HeatmapError::Data(e.to_string()))?;
    let map = MapFrame {
        origin_m: ds.map.origin_m,
        extent_m: ds.map.extent_m,
    };
    // One camera of a rig's sets: its column in `frames.csv`, the same in the validation set.
    let view_of = |ds: &Dataset| -> Result<Option<Vec<usize>>, HeatmapError> {
        opts.camera
            .as_ref()
            .map(|name| ds.camera_index(name).map(|k| vec![k]))
            .transpose()
            .map_err(|e| HeatmapError::Data(e.to_string()))
    };
    let views = view_of(&ds)?;
    let frames = Frames::load_views(&opts.data, cfg.input, opts.max_frames, views.as_deref())?;
    if frames.cameras != cfg.cameras {
        return Err(HeatmapError::Data(format!(
            "{}: frame sets of {} camera(s), the model takes {} (model.cameras)",
            opts.data.display(),
            frames.cameras,
            cfg.cameras
        )));
    }
    if cfg.floors >= 2
        && let Some(&f) = frames.floors.iter().max()
        && f as usize >= cfg.floors
    {
        return Err(HeatmapError::Data(format!(
            "{}: the drive reaches floor {f}, the model tells {} floors apart (model.floors)",
            opts.data.display(),
            cfg.floors
        )));
    }
    let (train_idx, val_idx, val_frames) = match &opts.val_data {
        Some(dir) => {
            let vds = Dataset::open(dir).map_err(|e| HeatmapError::Data(e.to_string()))?;
            if vds.map.origin_m != ds.map.origin_m || vds.map.extent_m != ds.map.extent_m {
                return Err(HeatmapError::Data(format!(
                    "{}: the validation set covers another map than {}",
                    dir.display(),
                    opts.data.display()
                )));
            }
            let vviews = view_of(&vds)?;
            let vf = Frames::load_views(dir, cfg.input, 0, vviews.as_deref())?;
            if vf.cameras != frames.cameras {
                return Err(HeatmapError::Data(format!(
                    "{}: frame sets of {} camera(s), the training set's have {}",
                    dir.display(),
                    vf.cameras,
                    frames.cameras
                )));
            }
            let step = opts.val_stride.max(1);
            let vi: Vec<usize> = (0..vf.len()).step_by(step).collect();
            ((0..frames.len()).collect(), vi, Some(vf))
        }
        None => {
            let (t, v) = split(frames.len());
            (t, v, None)
        }
    };
    let val_set = val_frames.as_ref().unwrap_or(&frames);
    let stride = opts.stride.max(1);
    if train_idx.is_empty() {
        return Err(HeatmapError::Data(format!(
            "{}: no training frames",
            opts.data.display()
        )));
    }
    let device = Device::Cpu;
    let mut varmap = VarMap::new();
    let net = build(cfg, &varmap, &device)?;
    init(&varmap, opts.seed)?;
    if let Some(from) = opts
        .init_from
        .as_ref()
        .filter(|_| !opts.resume || !opts.out.is_file())
    {
        // The camera looking most nearly straight ahead takes the one-camera bridge.
        let centre = crate::data::forward_camera(&ds);
        init_from_model(&varmap, cfg, from, centre)?;
    }
    let mut start_epoch = 0;
    let mut seconds_before = 0.0;
    // What produced the weights: the earlier runs' commands, then this one.
    let mut command = opts.command.clone();
    if opts.resume && opts.out.is_file() {
        let card = ModelCard::load(&opts.out)?;
        card.check(&opts.out, cfg.arch, Some(&map))?;
        if card.model != *cfg {
            return Err(HeatmapError::Mismatch(format!(
                "{}: the checkpoint's model differs from the requested one",
                card_path(&opts.out).display()
            )));
        }
        varmap.load(&opts.out)?;
        start_epoch = card.metrics.epochs_done;
        seconds_before = card.metrics.seconds;
        command = format!("{} && {} --resume", card.training.command, opts.command);
    }
    let trainable: Vec<_> = {
        let data = varmap
            .data()
            .lock()
            .map_err(|_| HeatmapError::Config("variable map poisoned".into()))?;
        let mut named: Vec<_> = data
            .iter()
            .filter(|(k, _)| !k.ends_with("running_mean") && !k.ends_with("running_var"))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    };
    let lr_at =
        |epoch: usize| opts.lr * opts.gamma.powi((epoch / opts.lr_step_epochs.max(1)) as i32);
    let mut opt = Adam::new(trainable, lr_at(start_epoch))?;
    // A resumed run goes on with the optimiser's own state when the checkpoint has it.
    if start_epoch > 0 && state_path(&opts.out).is_file() {
        opt.load(&state_path(&opts.out))?;
    }
    let heads = cfg.head_sizes();
    let steps = train_idx.len().div_ceil(stride).div_ceil(opts.batch.max(1));
    let started = Instant::now();
    let mut card = ModelCard {
        format: CARD_FORMAT,
        model: cfg.clone(),
        map,
        world_seed: ds.spec.as_ref().map(|s| s.world.seed),
        training: TrainingInfo {
            command,
            data: opts.data.display().to_string(),
            seed: opts.seed,
            epochs: opts.epochs,
            batch: opts.batch,
            lr: opts.lr,
            lr_step_epochs: opts.lr_step_epochs,
            gamma: opts.gamma,
            frames_train: train_idx.len().div_ceil(stride),
            frames_val: val_idx.len(),
        },
        metrics: Metrics::default(),
        calibration: None,
    };
    // ±2 px at a plain stem's input: the same shift of the scene with a full-resolution one.
    let max_shift_px = if cfg.full_res_stem { 4 } else { 2 };
    for epoch in start_epoch..opts.epochs {
        opt.set_learning_rate(lr_at(epoch));
        let mut order: Vec<usize> = train_idx
            .iter()
            .copied()
            .filter(|i| (i + epoch) % stride == 0)
            .collect();
        let mut rng = Rng::derive(opts.seed, 1000 + epoch as u64);
        for i in (1..order.len()).rev() {
            order.swap(i, rng.below(i + 1));
        }
        let mut loss_sum = 0.0;
        for (step, chunk) in order.chunks(opts.batch.max(1)).enumerate() {
            let x = input_tensor(&frames, chunk, Some((&mut rng, max_shift_px)))?;
            let loss = match &net {
                Net::Heatmap(n) => {
                    let pos: Vec<(f64, f64)> = chunk
                        .iter()
                        .map(|&i| (frames.poses[i].x_m, frames.poses[i].y_m))
                        .collect();
                    let targets =
                        batch_targets(&map, &heads, &pos, cfg.target_sigma_m, cfg.bands, &device)?;
                    let out = n.forward_all(&x, true)?;
                    let mut total = Tensor::zeros((), DType::F32, &device)?;
                    for (logits, (bands, values)) in out.heads.iter().zip(&targets) {
                        total = (total + head_loss(logits, bands, values)?)?;
                    }
                    if let Some(fl) = &out.floor_logits {
                        let t: Vec<u32> = chunk.iter().map(|&i| frames.floors[i]).collect();
                        let t = Tensor::from_vec(t, chunk.len(), &device)?;
                        let ce = candle_nn::loss::cross_entropy(fl, &t)?;
                        total = (total + (ce * opts.floor_weight)?)?;
                    }
                    total
                }
                Net::Posenet(n) => {
                    let out = n.forward(&x, true)?;
                    let t: Vec<f32> = chunk
                        .iter()
                        .flat_map(|&i| {
                            let p = frames.poses[i];
                            [
                                ((p.x_m - map.origin_m[0]) / map.extent_m[0]) as f32,
                                ((p.y_m - map.origin_m[1]) / map.extent_m[1]) as f32,
                                p.yaw_rad.cos() as f32,
                                p.yaw_rad.sin() as f32,
                            ]
                        })
                        .collect();
                    let t = Tensor::from_vec(t, (chunk.len(), 4), &device)?;
                    // Position (normalised) and heading terms, PoseNet's β = 1 at this scale.
                    (out - t)?.sqr()?.mean_all()?
                }
            };
            opt.backward_step(&loss)?;
            let l = loss.to_scalar::<f32>()? as f64;
            loss_sum += l;
            progress(&Progress {
                epoch,
                epochs: opts.epochs,
                step: step + 1,
                steps,
                loss: l,
                val_median_m: None,
                val_floor_accuracy: None,
            });
        }
        let errs = position_errors(&net, cfg, &map, val_set, &val_idx)?;
        let floor_acc = floor_accuracy(&net, val_set, &val_idx)?;
        let med = (!errs.is_empty()).then(|| median(&errs));
        let rmse = (!errs.is_empty())
            .then(|| (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt());
        card.metrics = Metrics {
            epochs_done: epoch + 1,
            train_loss: loss_sum / steps as f64,
            val_median_m: med,
            val_rmse_m: rmse,
            val_floor_accuracy: floor_acc,
            seconds: seconds_before + started.elapsed().as_secs_f64(),
        };
        varmap.save(&opts.out)?;
        opt.save(&state_path(&opts.out))?;
        card.save(&opts.out)?;
        progress(&Progress {
            epoch,
            epochs: opts.epochs,
            step: steps,
            steps,
            loss: card.metrics.train_loss,
            val_median_m: Some(med.unwrap_or(f64::NAN)),
            val_floor_accuracy: floor_acc,
        });
    }
    if card.metrics.epochs_done == 0 {
        card.metrics.epochs_done = start_epoch;
    }
    Ok(card)
}
