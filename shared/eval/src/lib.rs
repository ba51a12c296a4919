//! Trajectory evaluation: TUM files, association by stamp, Umeyama alignment, absolute
//! and relative pose errors (ATE/APE and RPE as Sturm et al. define them and evo
//! computes them), and plots.
//!
//! ```no_run
//! use dmloc_eval::{EvalOptions, Alignment, evaluate, read_tum};
//! let gt = read_tum("gt.tum")?;
//! let est = read_tum("est.tum")?;
//! let opts = EvalOptions { alignment: Alignment::Se3, ..EvalOptions::default() };
//! let ev = evaluate(&gt, &est, &opts)?;
//! println!("ATE rmse {:.3} m over {} poses", ev.ape.rmse, ev.matched());
//! # Ok::<(), dmloc_eval::EvalError>(())
//! ```

#![warn(missing_docs)]

pub mod align;
pub mod associate;
mod error;
pub mod metrics;
pub mod plot;
pub mod stats;
pub mod tum;

pub use align::{Alignment, Sim3, fit_alignment, umeyama, umeyama_2d};
pub use associate::{StampPair, associate};
pub use error::EvalError;
pub use metrics::{
    EvalOptions, Evaluation, PoseError, RelativeError, evaluate, heading_errors_deg,
    rpe_translation_errors, translation_errors,
};
pub use plot::{
    ErrorSeries, PALETTE, Rgb, StatusSeries, TrajectorySeries, plot_errors, plot_status_errors,
    plot_trajectories, plot_trajectories_sized,
};
pub use stats::ErrorStats;
pub use tum::{TumPose, format_tum, nearest, parse_tum, read_tum, write_tum};
