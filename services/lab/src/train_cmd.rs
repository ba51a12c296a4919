//! `dmloc train`: trains the heatmap regressor or the PoseNet baseline on a dataset.

use anyhow::{Context, Result};
use clap::Args;
use dmloc_heatmap::train::{Progress, TrainOptions, train};
use dmloc_heatmap::{Arch, ModelConfig};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// The floor head's loss weight unless given (recorded in the card when it differs).
const DEFAULT_FLOOR_WEIGHT: f64 = 0.3;

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Dataset directory (e.g. data/traj1).
    #[arg(long)]
    data: PathBuf,
    /// Weights to write (safetensors); the model card goes beside it as NAME.card.json.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, value_parser = ["heatmap", "posenet"], default_value = "heatmap")]
    arch: String,
    /// Network size: small (the default, trained on 2 CPU cores), paper (ResNet-50-like,
    /// 256² heatmaps: the paper's shape; training runs on the CPU only, far beyond the
    /// small preset's time) or tiny (for tests of the pipeline).
    #[arg(long, value_parser = ["small", "paper", "tiny"], default_value = "small")]
    preset: String,
    /// The network's shape as JSON (a model card's "model" object), instead of --preset.
    #[arg(long, conflicts_with = "preset")]
    model: Option<PathBuf>,
    #[arg(long, default_value_t = 8)]
    epochs: usize,
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Adam learning rate (the paper: 1e-4).
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Step decay: multiply the learning rate by --gamma every this many epochs.
    #[arg(long, default_value_t = 4)]
    lr_step: usize,
    #[arg(long, default_value_t = 0.5)]
    gamma: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Use only the first N frames (0 = all).
    #[arg(long, default_value_t = 0)]
    max_frames: usize,
    /// Train on every N-th frame (validation uses all held-out frames).
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Validation set (held-out days, e.g. data/val); absent: blocks of --data are held out.
    #[arg(long)]
    val_data: Option<PathBuf>,
    /// Validate on every N-th frame of --val-data.
    #[arg(long, default_value_t = 5)]
    val_stride: usize,
    /// Continue from the checkpoint at --out (its card says how many epochs are done; the
    /// optimiser's state, NAME.optim.safetensors beside it, is restored too).
    #[arg(long)]
    resume: bool,
    /// Start from this model's weights (safetensors with its card): every variable of the
    /// same name and shape is copied, a one-camera bridge goes to a rig's forward camera,
    /// a plain last head to each sub-cell of a sub-pixel one, a plain stem spread over a
    /// full-resolution one's pixels.
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Weight of the floor head's cross-entropy beside the heatmap loss.
    #[arg(long, default_value_t = DEFAULT_FLOOR_WEIGHT)]
    floor_weight: f64,
    /// Train on this one camera of a rig's sets (its name in frames.csv, e.g. centre): a
    /// one-camera model of the same drive.
    #[arg(long)]
    camera: Option<String>,
    /// Run each step as this many replicas over parts of the batch, one per core, their
    /// gradients summed: candle's operators keep 2 cores only partly busy on this
    /// network's small tensors, replicas keep both busy. Batch norm normalises over each
    /// part, so this is part of the recipe (1: the whole batch at once).
    #[arg(long, default_value_t = 1)]
    replicas: usize,
    /// The last head predicts R × R sub-cells of each cell (2 ..= 4; 1: a plain head): 3
    /// turns the small preset's 64 × 64 heatmap into 192 × 192, 0.42 m per cell. With
    /// --init-from a plain model, its last head starts repeated R × R.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=4))]
    subpixel: u8,
}

/// Training allocates and frees tensors of megabytes every step; glibc hands each large
/// one back to the kernel (munmap) and maps it again, and the page faults and TLB flushes
/// that follow cost a fifth of a step or more on 2 cores. Freed memory stays in the heap
/// instead (the largest blocks glibc allows below its mapping threshold, no trimming).
#[allow(unsafe_code)] // one libc call, no memory touched
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes the allocator's thresholds; called before any thread
    // of ours starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TOP_PAD, 256 << 20);
    }
}

/// With replicas the cores' parallelism is theirs: candle's elementwise operators run on
/// the calling replica's thread instead of a pool of their own, which the replicas would
/// otherwise queue at (its lock) while its threads spin on the same cores.
#[allow(unsafe_code)] // one environment variable, before any thread reads it
fn elementwise_on_caller(replicas: usize) {
    if replicas > 1 && std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: called first thing in the command, before any thread of ours starts and
        // before candle reads the variable (its pool starts at the first operator).
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
}

pub fn run(args: &TrainArgs) -> Result<()> {
    elementwise_on_caller(args.replicas);
    keep_freed_memory();
    let arch = if args.arch == "posenet" {
        Arch::Posenet
    } else {
        Arch::Heatmap
    };
    let model = match (&args.model, args.preset.as_str()) {
        (Some(p), _) => {
            let text = dmloc_config::read_limited(p, 1 << 20)
                .with_context(|| format!("reading {}", p.display()))?;
            let m: ModelConfig =
                serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
            if m.arch != arch {
                anyhow::bail!(
                    "{}: arch is {:?}, --arch is {}",
                    p.display(),
                    m.arch,
                    args.arch
                );
            }
            m
        }
        (None, "paper") => ModelConfig::paper(arch),
        (None, "tiny") => ModelConfig::tiny(arch),
        (None, _) => ModelConfig::small(arch),
    };
    // A preset takes the dataset's rig and storeys: one view per camera, a floor head
    // when the drive has storeys (a PoseNet stays one camera, one floor).
    let model = if args.model.is_none() && arch == Arch::Heatmap {
        let ds = dmloc_world::dataset::Dataset::open(&args.data)
            .with_context(|| format!("opening {}", args.data.display()))?;
        let floors = ds.spec.as_ref().map_or(1, |s| s.world.floors.max(1)) as usize;
        ModelConfig {
            cameras: if args.camera.is_some() {
                1
            } else {
                ds.cameras.len().max(1)
            },
            floors,
            ..model
        }
    } else {
        model
    };
    let model = if args.subpixel > 1 {
        ModelConfig {
            subpixel_head: true,
            subpixel_factor: usize::from(args.subpixel),
            ..model
        }
    } else {
        model
    };
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let command = recorded_command(args);
    if args.resume && args.out.is_file() {
        let state = dmloc_heatmap::adam::state_path(&args.out);
        if !state.is_file() {
            eprintln!(
                "warning: {} is missing: resuming with fresh optimiser moments (the weights and the epoch carry on)",
                state.display()
            );
        }
    }
    let opts = TrainOptions {
        data: args.data.clone(),
        out: args.out.clone(),
        model,
        epochs: args.epochs,
        batch: args.batch,
        lr: args.lr,
        lr_step_epochs: args.lr_step,
        gamma: args.gamma,
        seed: args.seed,
        max_frames: args.max_frames,
        stride: args.stride,
        val_data: args.val_data.clone(),
        val_stride: args.val_stride,
        resume: args.resume,
        init_from: args.init_from.clone(),
        floor_weight: args.floor_weight,
        camera: args.camera.clone(),
        replicas: args.replicas,
        command,
    };
    let pb = ProgressBar::new(0);
    pb.set_style(
        ProgressStyle::with_template(
            "epoch {prefix} [{bar:30}] {pos}/{len} steps  {msg}  eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut last_val: Option<f64> = None;
    let mut smooth = None::<f64>;
    let mut report = |p: &Progress| {
        if p.step == 1 {
            pb.set_length(p.steps as u64);
            pb.set_prefix(format!("{}/{}", p.epoch + 1, p.epochs));
            pb.reset();
        }
        if let Some(v) = p.val_median_m {
            last_val = Some(v);
            let line = format!(
                "epoch {}/{}: train loss {:.4}, validation median error {:.2} m{}",
                p.epoch + 1,
                p.epochs,
                p.loss,
                v,
                p.val_floor_accuracy.map_or(String::new(), |a| format!(
                    ", floor right {:.1} %",
                    100.0 * a
                ))
            );
            if pb.is_hidden() {
                eprintln!("{line}");
            } else {
                pb.println(line);
            }
            return;
        }
        let s = smooth.map_or(p.loss, |s| 0.9 * s + 0.1 * p.loss);
        smooth = Some(s);
        // Without a terminal (a log file), a line every 5 % of an epoch.
        if pb.is_hidden() && p.step.is_multiple_of((p.steps / 20).max(1)) {
            eprintln!(
                "epoch {}/{}: step {}/{}, loss {s:.4}",
                p.epoch + 1,
                p.epochs,
                p.step,
                p.steps
            );
        }
        pb.set_position(p.step as u64);
        pb.set_message(format!(
            "loss {s:.4}{}",
            last_val.map_or(String::new(), |v| format!("  val median {v:.2} m"))
        ));
    };
    let card = train(&opts, &mut report)?;
    pb.finish_and_clear();
    println!(
        "{}: {} epochs, validation median {:.2} m, RMSE {:.2} m ({} train / {} validation frames, {:.0} s)",
        args.out.display(),
        card.metrics.epochs_done,
        card.metrics.val_median_m.unwrap_or(f64::NAN),
        card.metrics.val_rmse_m.unwrap_or(f64::NAN),
        card.training.frames_train,
        card.training.frames_val,
        card.metrics.seconds
    );
    Ok(())
}

/// The command line the card records: every option that shapes the model, so the card's
/// command trains it again.
fn recorded_command(args: &TrainArgs) -> String {
    // An option's text where it was given (or shapes the model), else nothing.
    let opt = |on: bool, text: String| if on { text } else { String::new() };
    let shape = match &args.model {
        Some(p) => format!("--model {}", p.display()),
        None => format!("--preset {}", args.preset),
    };
    let mut command = format!(
        "dmloc train --data {} --out {} --arch {} {shape} --epochs {} --batch {} --lr {} --lr-step {} --gamma {} --seed {}",
        args.data.display(),
        args.out.display(),
        args.arch,
        args.epochs,
        args.batch,
        args.lr,
        args.lr_step,
        args.gamma,
        args.seed,
    );
    command += &opt(
        args.max_frames > 0,
        format!(" --max-frames {}", args.max_frames),
    );
    if let Some(p) = &args.init_from {
        command += &format!(" --init-from {}", p.display());
    }
    command += &opt(
        args.init_from.is_some() || args.floor_weight != DEFAULT_FLOOR_WEIGHT,
        format!(" --floor-weight {}", args.floor_weight),
    );
    if let Some(c) = &args.camera {
        command += &format!(" --camera {c}");
    }
    command += &opt(args.stride > 1, format!(" --stride {}", args.stride));
    if let Some(v) = &args.val_data {
        command += &format!(
            " --val-data {} --val-stride {}",
            v.display(),
            args.val_stride
        );
    }
    // Batch norm normalises over each replica's part: part of the recipe.
    command += &opt(args.replicas > 1, format!(" --replicas {}", args.replicas));
    command += &opt(args.subpixel > 1, format!(" --subpixel {}", args.subpixel));
    command
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        train: TrainArgs,
    }

    /// The card's command is the command: each recipe's own line comes back unchanged.
    #[test]
    fn the_recorded_command_is_the_command_that_trained() {
        for cmd in [
            "dmloc train --data data/traj1 --out heatmap1.safetensors --arch heatmap --preset small --epochs 10 --batch 16 --lr 0.001 --lr-step 2 --gamma 0.5 --seed 1 --val-data data/val --val-stride 10 --replicas 2",
            "dmloc train --data data3/traj1 --out rig8.safetensors --arch heatmap --preset small --epochs 8 --batch 16 --lr 0.0005 --lr-step 2 --gamma 0.5 --seed 1 --init-from heatmap1.safetensors --floor-weight 0.3 --stride 2 --val-data data3/val --val-stride 10 --replicas 2",
            "dmloc train --data data3/traj1 --out s.safetensors --arch heatmap --preset small --epochs 8 --batch 16 --lr 0.0005 --lr-step 2 --gamma 0.5 --seed 1 --floor-weight 0.5 --camera centre --stride 2",
            "dmloc train --data data/traj1 --out p.safetensors --arch posenet --preset small --epochs 4 --batch 16 --lr 0.001 --lr-step 2 --gamma 0.5 --seed 1 --max-frames 100",
            "dmloc train --data data3j/traj1 --out fine.safetensors --arch heatmap --preset small --epochs 3 --batch 16 --lr 0.00025 --lr-step 1 --gamma 0.5 --seed 1 --init-from models/heatmap_rig.safetensors --floor-weight 0.3 --stride 2 --val-data data3/valdrive --val-stride 10 --replicas 2 --subpixel 3",
            "dmloc train --data data/traj1 --out m.safetensors --arch heatmap --model shape.json --epochs 2 --batch 16 --lr 0.001 --lr-step 2 --gamma 0.5 --seed 1",
        ] {
            let words: Vec<&str> = cmd.split(' ').skip(1).collect();
            let args = Cli::try_parse_from(words).unwrap().train;
            assert_eq!(recorded_command(&args), cmd);
        }
    }
}
