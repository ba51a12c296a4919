//! Training: Adam with the paper's step decay, augmentation, a validation split, per-epoch
//! checkpoints (weights, optimiser state, card) and resume.

use crate::HeatmapError;
use crate::adam::{Adam, state_path};
use crate::config::ModelConfig;
use crate::data::{Frames, augment};
use crate::model::{CARD_FORMAT, Metrics, ModelCard, Net, TrainingInfo, build, card_path};
use crate::net::Pass;
use crate::target::{MapFrame, argmax_rows, batch_targets, head_loss, plane_from_logits};
use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use dmloc_world::dataset::Dataset;
use dmloc_world::rng::Rng;
use rayon::prelude::*;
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
    /// Replicas of each step, each over its share of the batch on its own thread, their
    /// gradients summed (data parallelism; 1: the whole batch at once). Batch norm then
    /// normalises over each replica's part, so the count is part of the recipe.
    pub replicas: usize,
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
/// (`[r²N, …]`): every band's r² sub-cells start as copies of it, so the finer plane
/// starts as the coarse one repeated r × r and fine-tuning starts from the model's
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
    let sub_cells = cfg.subpixel() * cfg.subpixel();
    let fits = cfg.subpixel_head
        && !from.subpixel_head
        && name.contains(&last_head)
        && !src.is_empty()
        && src.len() == dst.len()
        && dst[0] == sub_cells * src[0]
        && src[1..] == dst[1..];
    if !fits {
        return Ok(None);
    }
    // Channel r²n + k is band n's sub-cell k (see the net's pixel shuffle).
    let copies = vec![t; sub_cells];
    let stacked = Tensor::stack(&copies, 1)?;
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

/// Validation on `idx`: each frame set's position error (metres, from the heatmap's
/// argmax or PoseNet's output) and whether the floor head's most probable floor is the
/// true one (`None` without a floor head), in one forward pass per chunk; chunks in
/// parallel with `parallel` (as the replicas of a step).
pub(crate) fn validate(
    net: &Net,
    cfg: &ModelConfig,
    map: &MapFrame,
    frames: &Frames,
    idx: &[usize],
    parallel: bool,
) -> Result<(Vec<f64>, Option<f64>), HeatmapError> {
    let chunk_result = |chunk: &[usize]| -> Result<(Vec<f64>, Option<usize>), HeatmapError> {
        let x = input_tensor(frames, chunk, None)?;
        let (est, floors_right): (Vec<(f64, f64)>, Option<usize>) = match net {
            Net::Heatmap(n) => {
                let out = n.forward_all(&x, false)?;
                let last = out
                    .heads
                    .last()
                    .ok_or_else(|| HeatmapError::Config("no output head".into()))?;
                let s = cfg.heatmap_size();
                let planes = plane_from_logits(last, cfg.top_bands)?.flatten_from(1)?;
                let est = argmax_rows(&planes)?
                    .into_iter()
                    .map(|k| map.cell_centre(s, (k as usize % s) as f64, (k as usize / s) as f64))
                    .collect();
                let right = match &out.floor_logits {
                    Some(logits) => {
                        let best = logits.argmax(1)?.to_vec1::<u32>()?;
                        Some(
                            chunk
                                .iter()
                                .zip(best)
                                .filter(|&(&i, b)| frames.floors[i] == b)
                                .count(),
                        )
                    }
                    None => None,
                };
                (est, right)
            }
            Net::Posenet(n) => (
                n.forward(&x, false)?
                    .to_vec2::<f32>()?
                    .iter()
                    .map(|r| {
                        (
                            map.origin_m[0] + r[0] as f64 * map.extent_m[0],
                            map.origin_m[1] + r[1] as f64 * map.extent_m[1],
                        )
                    })
                    .collect(),
                None,
            ),
        };
        let errs = chunk
            .iter()
            .zip(est)
            .map(|(&i, (ex, ey))| {
                let p = frames.poses[i];
                (ex - p.x_m).hypot(ey - p.y_m)
            })
            .collect();
        Ok((errs, floors_right))
    };
    let chunks: Vec<&[usize]> = idx.chunks(64).collect();
    let results: Vec<_> = if parallel {
        chunks.par_iter().map(|c| chunk_result(c)).collect()
    } else {
        chunks.iter().map(|c| chunk_result(c)).collect()
    };
    let mut errs = Vec::with_capacity(idx.len());
    let mut right: Option<usize> = None;
    for r in results {
        let (e, f) = r?;
        errs.extend(e);
        if let Some(f) = f {
            right = Some(right.unwrap_or(0) + f);
        }
    }
    let floor_acc = right
        .filter(|_| !idx.is_empty())
        .map(|r| r as f64 / idx.len() as f64);
    Ok((errs, floor_acc))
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

/// What one step's loss needs besides its frames.
struct StepContext<'a> {
    net: &'a Net,
    frames: &'a Frames,
    map: &'a MapFrame,
    heads: &'a [usize],
    target_sigma_m: f64,
    bands: usize,
    floor_weight: f64,
}

impl<'a> StepContext<'a> {
    fn new(
        net: &'a Net,
        cfg: &ModelConfig,
        frames: &'a Frames,
        map: &'a MapFrame,
        heads: &'a [usize],
        floor_weight: f64,
    ) -> Self {
        Self {
            net,
            frames,
            map,
            heads,
            target_sigma_m: cfg.target_sigma_m,
            bands: cfg.bands,
            floor_weight,
        }
    }
}

/// The loss of the frame sets `chunk` (input `x`, their views consecutive), a mean over
/// them, with batch norm as `pass` says.
fn batch_loss(
    ctx: &StepContext,
    chunk: &[usize],
    x: &Tensor,
    pass: Pass,
) -> Result<Tensor, HeatmapError> {
    let (frames, map, device) = (ctx.frames, ctx.map, x.device());
    Ok(match ctx.net {
        Net::Heatmap(n) => {
            let pos: Vec<(f64, f64)> = chunk
                .iter()
                .map(|&i| (frames.poses[i].x_m, frames.poses[i].y_m))
                .collect();
            let targets =
                batch_targets(map, ctx.heads, &pos, ctx.target_sigma_m, ctx.bands, device)?;
            let out = n.forward_all(x, pass)?;
            let mut total = Tensor::zeros((), DType::F32, device)?;
            for (logits, (bands, values)) in out.heads.iter().zip(&targets) {
                total = (total + head_loss(logits, bands, values)?)?;
            }
            if let Some(fl) = &out.floor_logits {
                let t: Vec<u32> = chunk.iter().map(|&i| frames.floors[i]).collect();
                let t = Tensor::from_vec(t, chunk.len(), device)?;
                let ce = candle_nn::loss::cross_entropy(fl, &t)?;
                total = (total + (ce * ctx.floor_weight)?)?;
            }
            total
        }
        Net::Posenet(n) => {
            let out = n.forward(x, pass)?;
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
            let t = Tensor::from_vec(t, (chunk.len(), 4), device)?;
            // Position (normalised) and heading terms, PoseNet's β = 1 at this scale.
            (out - t)?.sqr()?.mean_all()?
        }
    })
}

/// The gradients of one step over the batch `chunk` (input `x`): `replicas` parts of it,
/// each forward and backward on its own thread, each loss weighted by its share of the
/// batch so that the summed gradients are the batch mean's (every loss term is a mean
/// over frame sets); the first replica alone updates batch norm's running statistics.
/// Returns the batch's loss and the gradients of `vars`, summed over the replicas in
/// their order (the same sum from run to run).
fn step_gradients(
    ctx: &StepContext,
    vars: &[Var],
    chunk: &[usize],
    x: &Tensor,
    replicas: usize,
) -> Result<(f64, GradStore), HeatmapError> {
    let views = x.dim(0)? / chunk.len().max(1);
    let per = chunk
        .len()
        .div_ceil(replicas.clamp(1, chunk.len().max(1)))
        .max(1);
    let parts: Vec<(usize, &[usize])> = chunk
        .chunks(per)
        .enumerate()
        .map(|(k, part)| (k * per, part))
        .collect();
    let n = chunk.len() as f64;
    let run =
        |k: usize, (start, part): (usize, &[usize])| -> Result<(f64, GradStore), HeatmapError> {
            let pass = if k == 0 { Pass::Train } else { Pass::Replica };
            let xk = x.narrow(0, start * views, part.len() * views)?;
            let loss = (batch_loss(ctx, part, &xk, pass)? * (part.len() as f64 / n))?;
            let grads = loss.backward()?;
            Ok((loss.to_scalar::<f32>()? as f64, grads))
        };
    let results: Vec<Result<(f64, GradStore), HeatmapError>> = if parts.len() == 1 {
        vec![run(0, parts[0])]
    } else {
        parts
            .par_iter()
            .enumerate()
            .map(|(k, &p)| run(k, p))
            .collect()
    };
    let mut loss = 0.0;
    let mut total: Option<GradStore> = None;
    for r in results {
        let (l, grads) = r?;
        loss += l;
        total = Some(match total {
            None => grads,
            Some(mut sum) => {
                for var in vars {
                    let Some(g) = grads.get(var.as_tensor()) else {
                        continue;
                    };
                    let added = match sum.get(var.as_tensor()) {
                        Some(t) => (t + g)?,
                        None => g.clone(),
                    };
                    sum.insert(var.as_tensor(), added);
                }
                sum
            }
        });
    }
    let grads =
        total.ok_or_else(|| HeatmapError::Config("an empty batch has no gradients".into()))?;
    Ok((loss, grads))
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
    let vars: Vec<Var> = trainable.iter().map(|(_, v)| v.clone()).collect();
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
    let step_ctx = StepContext::new(&net, cfg, &frames, &map, &heads, opts.floor_weight);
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
            let (l, grads) = step_gradients(&step_ctx, &vars, chunk, &x, opts.replicas)?;
            opt.step(&grads)?;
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
        let (errs, floor_acc) = validate(&net, cfg, &map, val_set, &val_idx, opts.replicas > 1)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Arch;
    use dmloc_geometry::Pose2;

    /// `n` frame sets of `cfg`'s shape: random pixels, poses and floors.
    fn frames(cfg: &ModelConfig, n: usize) -> Frames {
        let [w, h] = cfg.input;
        let mut rng = Rng::derive(7, 1);
        let per = cfg.cameras * 3 * w * h;
        Frames {
            input: cfg.input,
            cameras: cfg.cameras,
            pixels: (0..n * per)
                .map(|_| rng.below(256) as f32 / 255.0)
                .collect(),
            poses: (0..n)
                .map(|_| Pose2::new(rng.below(80) as f64, rng.below(80) as f64, 0.1))
                .collect(),
            stamps_ns: (0..n as u64).collect(),
            floors: (0..n).map(|i| (i % cfg.floors) as u32).collect(),
        }
    }

    /// A batch of two identical halves has the same batch-norm statistics in each half as
    /// in the whole, so two replicas' summed gradients must be the whole batch's: the
    /// split, the loss weights and the summation, checked for every variable (within 1e-4
    /// of its largest gradient), for the heatmap network with a floor head and PoseNet.
    #[test]
    fn replicas_of_identical_halves_sum_to_the_whole_batch_gradient() {
        // A two-camera rig with a floor head, one camera without, and PoseNet (one camera).
        for (arch, cameras, floors) in [
            (Arch::Heatmap, 2, 2),
            (Arch::Heatmap, 1, 1),
            (Arch::Posenet, 1, 1),
        ] {
            let cfg = ModelConfig {
                cameras,
                floors,
                ..ModelConfig::tiny(arch)
            };
            let varmap = VarMap::new();
            let net = build(&cfg, &varmap, &Device::Cpu).unwrap();
            init(&varmap, 3).unwrap();
            let vars: Vec<Var> = varmap.all_vars();
            let frames = frames(&cfg, 3);
            let map = MapFrame {
                origin_m: [0.0, 0.0],
                extent_m: [80.0, 80.0],
            };
            let heads = cfg.head_sizes();
            let ctx = StepContext::new(&net, &cfg, &frames, &map, &heads, 0.3);
            let chunk = [0, 1, 2, 0, 1, 2];
            let x = input_tensor(&frames, &chunk, None).unwrap();
            let (loss1, whole) = step_gradients(&ctx, &vars, &chunk, &x, 1).unwrap();
            let (loss2, split) = step_gradients(&ctx, &vars, &chunk, &x, 2).unwrap();
            assert!(
                (loss1 - loss2).abs() < 1e-5 * loss1.abs().max(1.0),
                "{arch:?}: loss"
            );
            let mut compared = 0;
            for v in &vars {
                let (Some(a), Some(b)) = (whole.get(v.as_tensor()), split.get(v.as_tensor()))
                else {
                    assert!(
                        whole.get(v.as_tensor()).is_none() == split.get(v.as_tensor()).is_none()
                    );
                    continue;
                };
                let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                let big = a.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
                let off = a
                    .iter()
                    .zip(&b)
                    .fold(0f32, |m, (p, q)| m.max((p - q).abs()));
                assert!(
                    off <= 1e-4 * big,
                    "{arch:?} floors {floors}: off by {off} of {big}"
                );
                compared += 1;
            }
            assert!(compared > 10, "{arch:?}: {compared} gradients compared");
        }
    }

    /// Replicas after the first leave batch norm's running statistics alone: they are
    /// updated once per step, whatever the threads' timing.
    #[test]
    fn only_the_first_replica_updates_running_statistics() {
        let cfg = ModelConfig::tiny(Arch::Heatmap);
        let varmap = VarMap::new();
        let net = build(&cfg, &varmap, &Device::Cpu).unwrap();
        init(&varmap, 3).unwrap();
        let running = || -> Vec<Vec<f32>> {
            let data = varmap.data().lock().unwrap();
            let mut named: Vec<_> = data
                .iter()
                .filter(|(k, _)| k.contains("running"))
                .map(|(k, v)| {
                    (
                        k.clone(),
                        v.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                    )
                })
                .collect();
            named.sort_by(|a, b| a.0.cmp(&b.0));
            named.into_iter().map(|(_, v)| v).collect()
        };
        let Net::Heatmap(n) = &net else {
            panic!("a heatmap network")
        };
        let x = input_tensor(&frames(&cfg, 2), &[0, 1], None).unwrap();
        let before = running();
        n.forward_all(&x, Pass::Replica).unwrap();
        assert_eq!(running(), before);
        n.forward_all(&x, Pass::Train).unwrap();
        assert_ne!(running(), before);
    }
}
