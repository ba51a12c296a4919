//! [`WgpuBackend`]: the belief volume in device memory, every pass a compute kernel.

use crate::context::{GpuContext, backend_error};
use dmloc_grid::extract::{
    DiscMoments, ExtractParams, PoseEstimate, estimate_from_moments, fit_disc, mode_centres,
};
use dmloc_grid::motion::StackedKernel;
use dmloc_grid::{
    FLUSH_BELOW, GridError, GridGeometry, KernelLimits, Mix, MotionStep, VolumeBackend,
};
use std::sync::mpsc;

mod correct;
mod extract;
mod motion;
mod transfer;

use extract::{decode_f32, mode_buffers, moment_groups, read_back_with};
use motion::motion_groups;

/// Invocations of the reduction workgroups (and of the 64 × 4 volume workgroups).
const WG: u32 = 256;
const WG_X: u32 = 64;
const WG_Y: u32 = 4;
/// Moments per channel per mode: mass, Σdx, Σdy, Σdx², Σdx·dy, Σdy².
const MOMENTS: usize = 6;
/// Modes whose moments fit before the buffers grow (the default `top_k` is 4).
const INITIAL_MODES: usize = 8;
/// Words of the motion header before the per-channel entries, and words per channel.
const HEAD: usize = 4;
const HEAD_PER_CHANNEL: usize = 6;

const COMMON: &str = include_str!("../shaders/common.wgsl");
const MOTION: &str = include_str!("../shaders/motion.wgsl");
const CORRECT: &str = include_str!("../shaders/correct.wgsl");
const EXTRACT: &str = include_str!("../shaders/extract.wgsl");

/// Matches `Geom` in common.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GeomUniform {
    nx: u32,
    ny: u32,
    ntheta: u32,
    plane: u32,
    groups_x: u32,
    groups_y: u32,
    plane_partials: u32,
    _pad: u32,
}

/// An f32 as an exact WGSL hexadecimal literal, so shader constants equal the host's.
fn wgsl_f32(v: f32) -> String {
    let bits = v.to_bits();
    let sign = if bits >> 31 == 1 { "-" } else { "" };
    let exp = ((bits >> 23) & 0xff) as i32;
    let mant = bits & 0x007f_ffff;
    if exp == 0 && mant == 0 {
        return format!("{sign}0.0f");
    }
    // Normal numbers only (every constant used here is one).
    format!("{sign}0x1.{:06x}p{}f", mant << 1, exp - 127)
}

/// Shader source: constants from the grid crate, the shared helpers, then `body`.
fn shader_source(body: &str) -> String {
    let consts = [
        ("FLUSH_BELOW", FLUSH_BELOW),
        ("SQRT_2", std::f32::consts::SQRT_2),
        ("LN_2", std::f32::consts::LN_2),
        // The series coefficients of `dmloc_grid::extract::ln_fast`, rounded as there.
        ("C3", 2.0f32 / 3.0),
        ("C5", 2.0f32 / 5.0),
        ("C7", 2.0f32 / 7.0),
        ("C9", 2.0f32 / 9.0),
    ];
    let mut s = String::new();
    for (name, v) in consts {
        s += &format!("const {name}: f32 = {};\n", wgsl_f32(v));
    }
    s += &format!("const WG: u32 = {WG}u;\n");
    s += COMMON;
    s += body;
    s
}

struct Pipelines {
    blur_x: wgpu::ComputePipeline,
    blur_y: wgpu::ComputePipeline,
    blur_theta: wgpu::ComputePipeline,
    reset_scale: wgpu::ComputePipeline,
    dense: wgpu::ComputePipeline,
    multiply: wgpu::ComputePipeline,
    finish_mass: wgpu::ComputePipeline,
    flush_volume: wgpu::ComputePipeline,
    marginal: wgpu::ComputePipeline,
    finish_marginal: wgpu::ComputePipeline,
    disc_moments: wgpu::ComputePipeline,
}

impl Pipelines {
    fn new(device: &wgpu::Device) -> Self {
        let module = |label: &str, body: &str| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(shader_source(body).into()),
            })
        };
        let motion = module("motion", MOTION);
        let correct = module("correct", CORRECT);
        let extract = module("extract", EXTRACT);
        let p = |m: &wgpu::ShaderModule, entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: m,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        Self {
            blur_x: p(&motion, "blur_x"),
            blur_y: p(&motion, "blur_y"),
            blur_theta: p(&motion, "blur_theta"),
            reset_scale: p(&motion, "reset_scale"),
            dense: p(&motion, "dense"),
            multiply: p(&correct, "multiply"),
            finish_mass: p(&correct, "finish_mass"),
            flush_volume: p(&correct, "flush_volume"),
            marginal: p(&extract, "marginal"),
            finish_marginal: p(&extract, "finish_marginal"),
            disc_moments: p(&extract, "disc_moments"),
        }
    }
}

/// A bind group for `pipeline`'s derived layout: exactly the bindings its entry point uses.
fn bind(
    device: &wgpu::Device,
    pipeline: &wgpu::ComputePipeline,
    entries: &[(u32, &wgpu::Buffer)],
) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry<'_>> = entries
        .iter()
        .map(|&(binding, buf)| wgpu::BindGroupEntry {
            binding,
            resource: buf.as_entire_binding(),
        })
        .collect();
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &pipeline.get_bind_group_layout(0),
        entries: &entries,
    })
}

fn storage(
    device: &wgpu::Device,
    label: &str,
    bytes: u64,
    extra: wgpu::BufferUsages,
) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16),
        usage: wgpu::BufferUsages::STORAGE | extra,
        mapped_at_creation: false,
    })
}

fn readback(device: &wgpu::Device, label: &str, bytes: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// The motion passes' bind groups, rebuilt when the taps buffer grows.
struct MotionGroups {
    /// Indexed by the source volume.
    blur_x: [wgpu::BindGroup; 2],
    blur_y: [wgpu::BindGroup; 2],
    blur_theta: [wgpu::BindGroup; 2],
}

/// The belief volume in device memory, with the same semantics as
/// [`dmloc_grid::CpuBackend`]: normalisation is deferred (a factor kept on the device,
/// folded into the next pass), values below [`FLUSH_BELOW`] are stored as zero, and the
/// motion taps and operation order are those of the CPU's separable form.
///
/// Two volume buffers alternate as source and destination of the motion passes, so
/// nothing is copied or allocated per cycle; the small taps and mode buffers grow only if
/// a step or `top_k` exceeds what [`WgpuBackend::new`] sized them for.
pub struct WgpuBackend {
    ctx: GpuContext,
    geom: GridGeometry,
    pipes: Pipelines,
    geom_buf: wgpu::Buffer,
    vols: [wgpu::Buffer; 2],
    /// Which of `vols` holds the belief.
    cur: usize,
    head: wgpu::Buffer,
    taps: wgpu::Buffer,
    taps_cap: usize,
    /// [scale, mass of the last product, total mass, Σ v·ln v].
    state: wgpu::Buffer,
    lik: wgpu::Buffer,
    /// Only bound (in the reduction groups); held so its lifetime is plain.
    _partials: wgpu::Buffer,
    marg: wgpu::Buffer,
    centres: wgpu::Buffer,
    moments: wgpu::Buffer,
    moments_readback: wgpu::Buffer,
    modes_cap: usize,
    readback: wgpu::Buffer,
    motion_groups: MotionGroups,
    reset_group: wgpu::BindGroup,
    multiply_group: [wgpu::BindGroup; 2],
    flush_group: [wgpu::BindGroup; 2],
    finish_mass_group: wgpu::BindGroup,
    marginal_group: [wgpu::BindGroup; 2],
    finish_marginal_group: wgpu::BindGroup,
    moments_group: [wgpu::BindGroup; 2],
    groups: [u32; 2],
    // Host staging, sized once.
    head_host: Vec<i32>,
    taps_host: Vec<f32>,
    marg_host: Vec<f32>,
    centres_host: Vec<u32>,
    moments_host: Vec<f32>,
}

impl WgpuBackend {
    /// Allocates the volume (twice, for the alternating motion passes) and every buffer and
    /// pipeline on `ctx`'s device. `kernel` sizes the taps buffer: the motion update's
    /// largest kernels. Starts uniform, like the CPU backend.
    pub fn new(
        ctx: &GpuContext,
        geom: GridGeometry,
        kernel: KernelLimits,
    ) -> Result<Self, GridError> {
        geom.validate()?;
        ctx.check()?;
        let device = &ctx.device;
        let limits = device.limits();
        let n = geom.len();
        let vol_bytes = geom.volume_bytes() as u64;
        let max_binding = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        if vol_bytes > max_binding || n > i32::MAX as usize {
            return Err(backend_error(format!(
                "the belief volume ({:.1} MiB) exceeds the adapter's largest storage buffer \
                 ({:.1} MiB): reduce map.size_cells or map.theta_bins, or use backend = \"cpu\"",
                vol_bytes as f64 / (1 << 20) as f64,
                max_binding as f64 / (1 << 20) as f64
            )));
        }
        let gx = geom.nx.div_ceil(WG_X as usize) as u32;
        let gy = geom.ny.div_ceil(WG_Y as usize) as u32;
        let max_groups = limits.max_compute_workgroups_per_dimension;
        if gx > max_groups || gy > max_groups || geom.ntheta as u32 > max_groups {
            return Err(backend_error(format!(
                "grid {} × {} × {} needs more workgroups per dimension than the adapter's {max_groups}",
                geom.ntheta, geom.ny, geom.nx
            )));
        }
        let plane = geom.plane_len();
        let uniform = GeomUniform {
            nx: geom.nx as u32,
            ny: geom.ny as u32,
            ntheta: geom.ntheta as u32,
            plane: plane as u32,
            groups_x: gx,
            groups_y: gy,
            plane_partials: gx * gy,
            _pad: 0,
        };

        let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipes = Pipelines::new(device);
        use wgpu::BufferUsages as U;
        let geom_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("geometry"),
            size: std::mem::size_of::<GeomUniform>() as u64,
            usage: U::UNIFORM | U::COPY_DST,
            mapped_at_creation: false,
        });
        let vols = [
            storage(device, "belief a", vol_bytes, U::COPY_SRC | U::COPY_DST),
            storage(device, "belief b", vol_bytes, U::COPY_SRC | U::COPY_DST),
        ];
        let taps_cap = geom.ntheta * (kernel.x.max(3) + kernel.y.max(3)) + kernel.theta.max(3);
        let head = storage(
            device,
            "motion head",
            ((HEAD + HEAD_PER_CHANNEL * geom.ntheta) * 4) as u64,
            U::COPY_DST,
        );
        let taps = storage(device, "motion taps", (taps_cap * 4) as u64, U::COPY_DST);
        let state = storage(device, "state", 32, U::COPY_SRC | U::COPY_DST);
        let lik = storage(device, "likelihood", (plane * 4) as u64, U::COPY_DST);
        // Two sums per workgroup (the marginal's mass and Σ v·ln v).
        let n_partials = 2 * uniform.plane_partials as u64;
        let partials = storage(device, "partial sums", n_partials * 4, U::empty());
        let marg = storage(device, "xy marginal", (plane * 4) as u64, U::COPY_SRC);
        let modes_cap = INITIAL_MODES;
        let (centres, moments, moments_readback) = mode_buffers(device, &geom, modes_cap);
        let readback = readback(device, "read-back", vol_bytes.max(((plane + 4) * 4) as u64));

        let motion_groups = motion_groups(device, &pipes, &geom_buf, &vols, &head, &taps, &state);
        let reset_group = bind(device, &pipes.reset_scale, &[(5, &state)]);
        let multiply_group = [0, 1].map(|s| {
            bind(
                device,
                &pipes.multiply,
                &[
                    (0, &geom_buf),
                    (1, &vols[s]),
                    (2, &lik),
                    (3, &state),
                    (4, &partials),
                ],
            )
        });
        let flush_group = [0, 1].map(|s| {
            bind(
                device,
                &pipes.flush_volume,
                &[(0, &geom_buf), (1, &vols[s])],
            )
        });
        let finish_mass_group = bind(
            device,
            &pipes.finish_mass,
            &[(0, &geom_buf), (3, &state), (4, &partials)],
        );
        let marginal_group = [0, 1].map(|s| {
            bind(
                device,
                &pipes.marginal,
                &[(0, &geom_buf), (1, &vols[s]), (2, &marg), (3, &partials)],
            )
        });
        let finish_marginal_group = bind(
            device,
            &pipes.finish_marginal,
            &[(0, &geom_buf), (3, &partials), (4, &state)],
        );
        let moments_group = moment_groups(device, &pipes, &geom_buf, &vols, &centres, &moments);
        let validation = pollster::block_on(validation.pop());
        let oom = pollster::block_on(oom.pop());
        if let Some(e) = validation.or(oom) {
            return Err(backend_error(format!(
                "setting up the grid on the device: {e}"
            )));
        }

        let queue = &ctx.queue;
        queue.write_buffer(&geom_buf, 0, bytemuck::bytes_of(&uniform));
        queue.write_buffer(&vols[0], 0, bytemuck::cast_slice(&vec![1.0 / n as f32; n]));
        queue.write_buffer(
            &state,
            0,
            bytemuck::cast_slice(&[1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
        );
        let backend = Self {
            ctx: ctx.clone(),
            geom,
            pipes,
            geom_buf,
            vols,
            cur: 0,
            head,
            taps,
            taps_cap,
            state,
            lik,
            _partials: partials,
            marg,
            centres,
            moments,
            moments_readback,
            modes_cap,
            readback,
            motion_groups,
            reset_group,
            multiply_group,
            flush_group,
            finish_mass_group,
            marginal_group,
            finish_marginal_group,
            moments_group,
            groups: [gx, gy],
            head_host: Vec::with_capacity(HEAD + HEAD_PER_CHANNEL * geom.ntheta),
            taps_host: Vec::with_capacity(taps_cap),
            marg_host: vec![0.0; plane],
            centres_host: Vec::with_capacity(4 + 2 * modes_cap),
            moments_host: Vec::with_capacity(modes_cap * geom.ntheta * MOMENTS),
        };
        backend.ctx.check()?;
        Ok(backend)
    }

    /// The device context the backend runs on.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Blocks until every pass submitted so far has run. `motion` returns as soon as its
    /// passes are queued; time it with this.
    pub fn finish(&self) -> Result<(), GridError> {
        self.ctx.wait()
    }

    fn encoder(&self) -> wgpu::CommandEncoder {
        self.ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default())
    }

    fn submit(&self, enc: wgpu::CommandEncoder) -> Result<(), GridError> {
        self.ctx.queue.submit([enc.finish()]);
        self.ctx.check()
    }

    /// One invocation per cell: (X / 64) × (Y / 4) × Θ workgroups.
    fn volume_dispatch(
        &self,
        pass: &mut wgpu::ComputePass<'_>,
        pipeline: &wgpu::ComputePipeline,
        group: &wgpu::BindGroup,
    ) {
        let [x, y] = self.groups;
        dispatch(pass, pipeline, group, [x, y, self.geom.ntheta as u32]);
    }

    /// One invocation grid over an X × Y plane (kernels that loop over θ themselves).
    fn plane_dispatch(
        &self,
        pass: &mut wgpu::ComputePass<'_>,
        pipeline: &wgpu::ComputePipeline,
        group: &wgpu::BindGroup,
    ) {
        let [x, y] = self.groups;
        dispatch(pass, pipeline, group, [x, y, 1]);
    }

    /// A single workgroup: the finishing step of a reduction, or a scalar update.
    fn single_dispatch(
        pass: &mut wgpu::ComputePass<'_>,
        pipeline: &wgpu::ComputePipeline,
        group: &wgpu::BindGroup,
    ) {
        dispatch(pass, pipeline, group, [1, 1, 1]);
    }
}

impl VolumeBackend for WgpuBackend {
    fn name(&self) -> &'static str {
        "wgpu"
    }

    fn geometry(&self) -> &GridGeometry {
        &self.geom
    }

    fn load(&mut self, values: &[f32]) -> Result<(), GridError> {
        self.ctx.check()?;
        let n = self.geom.len();
        if values.len() != n {
            return Err(GridError::BeliefSize {
                got: values.len(),
                want: n,
            });
        }
        // Host data: summed here in f64, exactly as the CPU backend does.
        let sum: f64 = values.iter().map(|&v| v as f64).sum();
        if !(sum.is_finite() && sum > 0.0) {
            return Err(GridError::InitialPose(format!("belief sums to {sum}")));
        }
        let scale = (1.0 / sum) as f32;
        let q = &self.ctx.queue;
        q.write_buffer(&self.vols[self.cur], 0, bytemuck::cast_slice(values));
        q.write_buffer(&self.state, 0, bytemuck::bytes_of(&scale));
        let mut enc = self.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.volume_dispatch(
                &mut pass,
                &self.pipes.flush_volume,
                &self.flush_group[self.cur],
            );
        }
        self.submit(enc)
    }

    fn motion(&mut self, step: &MotionStep) -> Result<(), GridError> {
        self.motion_pass(step)
    }

    fn correct_mixed(&mut self, likelihood_xy: &[f32], mix: &Mix) -> Result<f64, GridError> {
        self.correct_pass(likelihood_xy, mix)
    }

    fn extract(&mut self, params: &ExtractParams) -> Result<PoseEstimate, GridError> {
        self.extract_pass(params)
    }

    fn read(&mut self) -> Result<Vec<f32>, GridError> {
        self.read_pass()
    }

    fn xy_marginal(&mut self) -> Result<Vec<f32>, GridError> {
        self.xy_marginal_pass()
    }

    fn held_mass(&mut self) -> Result<f64, GridError> {
        // Folding the pending normalisation sums the belief on the device.
        self.fold_scale()
    }

    fn take_region(&mut self, rect: &dmloc_grid::CellRect) -> Result<Vec<f32>, GridError> {
        self.take_region_pass(rect)
    }

    fn add_region(
        &mut self,
        rect: &dmloc_grid::CellRect,
        values: &[f32],
        keep: f32,
    ) -> Result<(), GridError> {
        self.add_region_pass(rect, values, keep)
    }
}

/// Binds `group` to `pipeline` and dispatches `workgroups`.
fn dispatch(
    pass: &mut wgpu::ComputePass<'_>,
    pipeline: &wgpu::ComputePipeline,
    group: &wgpu::BindGroup,
    [x, y, z]: [u32; 3],
) {
    pass.set_pipeline(pipeline);
    pass.set_bind_group(0, group, &[]);
    pass.dispatch_workgroups(x, y, z);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wgsl_literals_are_exact() {
        assert_eq!(wgsl_f32(1.0), "0x1.000000p0f");
        assert_eq!(wgsl_f32(0.5), "0x1.000000p-1f");
        assert_eq!(wgsl_f32(-1.5), "-0x1.800000p0f");
        assert_eq!(wgsl_f32(0.0), "0.0f");
        // 1e-30 = 0x1.4484bfeebc2a0p-100 in f64, rounded to 24 bits.
        let s = wgsl_f32(FLUSH_BELOW);
        assert!(s.starts_with("0x1.") && s.ends_with("p-100f"), "{s}");
    }
}
