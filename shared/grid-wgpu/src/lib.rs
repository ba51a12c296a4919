//! The belief volume on the GPU: a wgpu backend for the Markov grid.
//!
//! [`GpuContext::open`] picks an adapter ([`Preference::Auto`] only a real GPU, since the
//! CPU backend beats a software rasteriser; [`Preference::Wgpu`] any adapter, lavapipe
//! included, which is how CI tests these kernels). [`WgpuBackend`] implements
//! [`dmloc_grid::VolumeBackend`] with the same semantics as [`dmloc_grid::CpuBackend`]:
//! every pass over the volume is a WGSL compute kernel and the volume never leaves the
//! device on the hot path. What does come back per cycle: the product's mass (one f32) on
//! `correct`, and on `extract` the xy marginal plus two sums, then 6 sums per channel per
//! mode. The mode search over the marginal and the final fit arithmetic (a few hundred
//! f64 operations) run on the host, through the grid crate's own functions, so both
//! backends give the same `PoseEstimate` up to float summation order.

#![warn(missing_docs)]

mod backend;
mod context;

pub use backend::WgpuBackend;
pub use context::{GpuContext, Preference, WgpuError, device_type_name};
/// The wgpu version this crate is built against, for callers that name its types.
pub use wgpu;

pub use dmloc_grid::BackendChoice;

/// The volume backend for `choice`, and the GPU context when wgpu was picked (callers
/// that time GPU work wait on it). `auto` logs which it took and why.
pub fn open_volume(
    choice: BackendChoice,
    params: &dmloc_grid::FilterParams,
) -> Result<(Box<dyn dmloc_grid::VolumeBackend>, Option<GpuContext>), dmloc_grid::GridError> {
    let (mut volumes, ctx) = open_volumes(choice, params, 1)?;
    let volume = volumes
        .pop()
        .ok_or_else(|| dmloc_grid::GridError::Geometry("no volume was opened".into()))?;
    Ok((volume, ctx))
}

/// Volumes, one per floor.
pub type Volumes = Vec<Box<dyn dmloc_grid::VolumeBackend>>;

/// Volumes (one per floor) for `choice`, on one GPU context when wgpu was picked.
pub fn open_volumes(
    choice: BackendChoice,
    params: &dmloc_grid::FilterParams,
    count: usize,
) -> Result<(Volumes, Option<GpuContext>), dmloc_grid::GridError> {
    let geom = params.geometry;
    let ctx = match choice {
        BackendChoice::Cpu => None,
        BackendChoice::Wgpu => GpuContext::open(Preference::Wgpu)?,
        BackendChoice::Auto => {
            let ctx = GpuContext::open(Preference::Auto)?;
            match &ctx {
                Some(c) => tracing::info!("backend auto: GPU adapter {}, using wgpu", c.describe()),
                None => tracing::info!(
                    "backend auto: no real GPU adapter (software adapters are slower than \
                     the CPU backend), using the CPU backend"
                ),
            }
            ctx
        }
    };
    let mut volumes: Volumes = Vec::with_capacity(count);
    for _ in 0..count {
        volumes.push(match &ctx {
            Some(ctx) => Box::new(WgpuBackend::new(ctx, geom, params.kernel)?),
            None => Box::new(dmloc_grid::CpuBackend::new(geom)?),
        });
    }
    Ok((volumes, ctx))
}
