//! `dmloc simulate`: writes the synthetic car park's datasets, with pictures.

use anyhow::{Context, Result, bail};
use clap::Args;
use dmloc_world::dataset::{DatasetSpec, Route, Written, write_dataset};
use dmloc_world::{Layout, Scene, pictures};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct SimArgs {
    /// Output directory (the default set: traj1, traj2, traj3, overview.png, contact_sheet.png).
    #[arg(long)]
    out: PathBuf,
    /// Regenerate one dataset from its world.toml instead of the default set.
    #[arg(long, conflicts_with = "trajectory")]
    world: Option<PathBuf>,
    /// Render along an external path (TUM file) in the default car park, into --out.
    #[arg(long)]
    trajectory: Option<PathBuf>,
    /// At most this many frames per trajectory (0 = all): quick sets.
    #[arg(long, default_value_t = 0)]
    frames: usize,
    /// Random days the training set (trajectory 1) is rendered under, one per frame.
    #[arg(long, default_value_t = 32, value_parser = clap::value_parser!(u32).range(1..=1024))]
    days: u32,
    /// Skip the validation sets (`val`: trajectory 1's path on a held-out day, for tuning
    /// the filter; `valview`: the same frames from jittered viewpoints, for choosing a
    /// network; `valdrive`: a drive of its own on another held-out day, off the training
    /// line as the test drives are, for the sensor calibration and the status).
    #[arg(long)]
    no_val: bool,
    /// The training set's view jitter: each frame seen from up to ± this many metres aside
    /// and ± this many degrees turned (`valview` always uses `DayPool::VIEW_JITTER`).
    #[arg(long, num_args = 2, value_names = ["LATERAL_M", "YAW_DEG"], allow_hyphen_values = true)]
    view_jitter: Option<Vec<f64>>,
    /// Trajectory 1 (and `val`, `valview`, its path on held-out days) with a lap round each
    /// floor's outer aisles, so every cross aisle is driven end to end (several storeys;
    /// one storey: no change). Off by default: the committed models were trained without.
    #[arg(long)]
    laps: bool,
    /// Storeys of the car park (1 ..= 12), joined by the ramp; the drives cross floors
    /// (trajectory 1 covers every floor both ways). Absent: the world's own (1).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=12))]
    floors: Option<u32>,
    /// The camera rig: `one` front camera, or `three` front-facing cameras (left, centre,
    /// right, as the paper's vehicle), every time step one frame set.
    #[arg(long, value_enum, default_value_t = RigArg::One)]
    rig: RigArg,
    /// Only these sets of the default set, by name (e.g. `--only val,traj2,traj3`: the
    /// filter's tuning and test sets without re-rendering the training set).
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["world", "trajectory"])]
    only: Vec<String>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum RigArg {
    One,
    Three,
}

fn bar(total: usize, label: &str) -> ProgressBar {
    let pb = ProgressBar::new(total as u64);
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix:>8} [{bar:40}] {pos}/{len} frames  {per_sec}  eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    pb.set_prefix(label.to_string());
    pb
}

fn write_one(dir: &Path, spec: &DatasetSpec, label: &str) -> Result<Written> {
    let pb = bar(0, label);
    let progress = |done: usize, total: usize| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    };
    let w = write_dataset(dir, spec, &progress)
        .with_context(|| format!("writing {}", dir.display()))?;
    pb.finish();
    Ok(w)
}

/// The sets named in `only` (all when it is empty), in the default set's order; a name
/// that is not in the set is an error naming the ones that are.
fn select_sets<T>(set: Vec<(PathBuf, T)>, only: &[String]) -> Result<Vec<(PathBuf, T)>> {
    if only.is_empty() {
        return Ok(set);
    }
    let name = |d: &Path| {
        d.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let names: Vec<String> = set.iter().map(|(d, _)| name(d)).collect();
    if let Some(unknown) = only.iter().find(|o| !names.contains(o)) {
        bail!(
            "--only: no set named {unknown:?} (the default set has {})",
            names.join(", ")
        );
    }
    Ok(set
        .into_iter()
        .filter(|(d, _)| only.contains(&name(d)))
        .collect())
}

/// A set's spec, made on demand.
type SpecFn = fn() -> DatasetSpec;

/// The validation sets, by name, written after trajectory 1 (and left out of the pictures,
/// which show the three trajectories).
const VALIDATION_SETS: [(&str, SpecFn); 3] = [
    ("val", DatasetSpec::validation),
    ("valview", DatasetSpec::validation_views),
    ("valdrive", DatasetSpec::validation_drive),
];

pub fn run(args: &SimArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let specs: Vec<(PathBuf, DatasetSpec)> = if let Some(world) = &args.world {
        let text = std::fs::read_to_string(world)
            .with_context(|| format!("reading {}", world.display()))?;
        let mut spec: DatasetSpec =
            toml::from_str(&text).with_context(|| format!("parsing {}", world.display()))?;
        if let Route::File(p) = &spec.route
            && p.is_relative()
        {
            let base = world.parent().unwrap_or(Path::new("."));
            spec.route = Route::File(base.join(p));
        }
        vec![(args.out.clone(), spec)]
    } else if let Some(path) = &args.trajectory {
        if !path.exists() {
            bail!("trajectory file {} does not exist", path.display());
        }
        let mut spec = DatasetSpec::default_set().remove(1);
        spec.trajectory_id = 0;
        spec.route = Route::File(path.clone());
        vec![(args.out.clone(), spec)]
    } else {
        let mut set: Vec<(PathBuf, DatasetSpec)> = DatasetSpec::default_set()
            .into_iter()
            .map(|mut s| {
                if let Some(pool) = s.day_pool.as_mut() {
                    pool.days = args.days;
                    if let Some(j) = &args.view_jitter {
                        pool.lateral_jitter_m = j[0];
                        pool.yaw_jitter_deg = j[1];
                    }
                }
                (args.out.join(format!("traj{}", s.trajectory_id)), s)
            })
            .collect();
        if !args.no_val {
            for (k, (name, spec)) in VALIDATION_SETS.iter().enumerate() {
                set.insert(1 + k, (args.out.join(name), spec()));
            }
        }
        select_sets(set, &args.only)?
    };
    let mut drawn = Vec::new();
    let mut sheet = Vec::new();
    for (dir, mut spec) in specs {
        if args.frames > 0 {
            spec.max_frames = args.frames;
        }
        if let Some(floors) = args.floors {
            spec.world.floors = floors;
        }
        if args.laps && spec.route == Route::Training {
            spec.route = Route::TrainingLaps;
        }
        if args.rig == RigArg::Three {
            spec.rig = dmloc_world::RigCamera::three_front(&spec.camera);
        }
        let label = dir.file_name().map_or_else(
            || format!("traj{}", spec.trajectory_id),
            |n| n.to_string_lossy().into_owned(),
        );
        let w = write_one(&dir, &spec, &label)?;
        println!(
            "{}: {} frames, {:.0} s, {:.0} m driven → {}",
            label,
            w.frames,
            w.duration_s,
            w.ground_truth
                .windows(2)
                .map(|p| (p[1].x_m - p[0].x_m).hypot(p[1].y_m - p[0].y_m))
                .sum::<f64>(),
            dir.display()
        );
        if VALIDATION_SETS.iter().any(|(name, _)| *name == label) {
            continue; // the pictures show the three trajectories
        }
        // Four frames spread over each trajectory for the contact sheet.
        // (A rig's frame sets: each camera's view side by side.)
        let ds = dmloc_world::dataset::Dataset::open(&dir)?;
        let n = ds.frames.len();
        let first = &spec.cameras()[0].camera;
        for k in 0..4 {
            if n > 0 {
                sheet.extend(ds.load_frame_set(
                    k * (n - 1) / 3,
                    first.width_px,
                    first.height_px,
                )?);
            }
        }
        drawn.push((label, spec, w));
    }
    if let Some((_, spec, _)) = drawn.first() {
        let layout = Layout::generate(&spec.world);
        let scene = Scene::new(&layout, &spec.day);
        let trajs: Vec<(&str, &[dmloc_world::trajectory::Sample])> = drawn
            .iter()
            .map(|(l, _, w)| (l.as_str(), w.ground_truth.as_slice()))
            .collect();
        let overview = args.out.join("overview.png");
        if layout.floors() >= 2 {
            let per_floor: Vec<Vec<dmloc_world::Solid>> = (0..layout.floors())
                .map(|f| scene.solids_on(f).copied().collect())
                .collect();
            pictures::storeys_overview(&overview, &layout, &per_floor, &trajs)?;
        } else {
            pictures::overview(&overview, &layout, scene.solids(), &trajs)?;
        }
        let contact = args.out.join("contact_sheet.png");
        let cameras = spec.cameras();
        let columns = if cameras.len() > 1 {
            cameras.len() as u32
        } else {
            4
        };
        pictures::contact_sheet(
            &contact,
            &sheet,
            cameras[0].camera.width_px,
            cameras[0].camera.height_px,
            columns,
        )?;
        println!("pictures: {} and {}", overview.display(), contact.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set() -> Vec<(PathBuf, u32)> {
        ["traj1", "val", "valview", "valdrive", "traj2", "traj3"]
            .iter()
            .enumerate()
            .map(|(i, n)| (Path::new("out").join(n), i as u32))
            .collect()
    }

    #[test]
    fn only_keeps_the_named_sets_in_order() {
        let only = vec!["traj3".to_string(), "val".to_string()];
        let kept: Vec<u32> = select_sets(set(), &only)
            .expect("known names")
            .into_iter()
            .map(|(_, v)| v)
            .collect();
        assert_eq!(kept, vec![1, 5]);
        assert_eq!(select_sets(set(), &[]).expect("all").len(), 6);
    }

    #[test]
    fn only_names_an_unknown_set() {
        let err = select_sets(set(), &["traj4".to_string()])
            .expect_err("unknown name")
            .to_string();
        assert!(
            err.contains("\"traj4\"") && err.contains("traj1, val"),
            "{err}"
        );
    }
}
