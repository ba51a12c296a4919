//! The motion passes: the separable blur (x with the shift, y, circular θ), the paper's
//! dense stacked kernel, and the taps they read.

use super::*;

impl WgpuBackend {
    /// The motion update as the paper's single dense convolution with the stacked kernel
    /// (the reference for `motion`, which must agree with it to float rounding). Costs
    /// Θ·X·Y·K_θ·K_y·K_x and allocates its kernel per call: small grids and tests only.
    pub fn dense_motion(&mut self, step: &MotionStep) -> Result<(), GridError> {
        self.ctx.check()?;
        self.validate_step(step)?;
        let k = StackedKernel::build(step);
        let weights: Vec<f32> = k.weights.iter().map(|&w| w as f32).collect();
        let radii =
            [k.radius_theta, k.radius_y, k.radius_x].map(|r| i32::try_from(r).unwrap_or(i32::MAX));
        let device = &self.ctx.device;
        use wgpu::BufferUsages as U;
        let head = storage(device, "dense head", 16, U::COPY_DST);
        let wbuf = storage(
            device,
            "dense kernel",
            (weights.len() * 4) as u64,
            U::COPY_DST,
        );
        self.ctx.queue.write_buffer(
            &head,
            0,
            bytemuck::cast_slice(&[radii[0], radii[1], radii[2], 0]),
        );
        self.ctx
            .queue
            .write_buffer(&wbuf, 0, bytemuck::cast_slice(&weights));
        let (s, d) = (self.cur, 1 - self.cur);
        let group = bind(
            device,
            &self.pipes.dense,
            &[
                (0, &self.geom_buf),
                (1, &self.vols[s]),
                (2, &self.vols[d]),
                (5, &self.state),
                (6, &head),
                (7, &wbuf),
            ],
        );
        let mut enc = self.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.volume_dispatch(&mut pass, &self.pipes.dense, &group);
            Self::single_dispatch(&mut pass, &self.pipes.reset_scale, &self.reset_group);
        }
        self.submit(enc)?;
        self.cur = d;
        Ok(())
    }

    pub(super) fn validate_step(&self, step: &MotionStep) -> Result<(), GridError> {
        let n = self.geom.ntheta;
        let lens = [
            step.shift_x.len(),
            step.shift_y.len(),
            step.kernel_x.len(),
            step.kernel_y.len(),
        ];
        if lens.iter().any(|&l| l != n) {
            return Err(GridError::Kernel(format!(
                "motion step has per-channel entries {lens:?}, the grid has {n} channels"
            )));
        }
        Ok(())
    }

    /// Writes the step's shifts and taps into the motion buffers (growing the taps buffer
    /// if this step's kernels exceed it).
    pub(super) fn upload_step(&mut self, step: &MotionStep) -> Result<(), GridError> {
        let n = self.geom.ntheta;
        let to_i32 = |v: usize| {
            i32::try_from(v).map_err(|_| GridError::Kernel(format!("kernel of {v} taps")))
        };
        // Beyond the grid plus the kernel, a shift moves everything off the map: clamping
        // keeps the shader's index arithmetic in range without changing the result.
        let clamp = |s: i32, extent: usize, len: usize| {
            let lim = (extent + len) as i64;
            (s as i64).clamp(-lim, lim) as i32
        };
        self.head_host.clear();
        self.taps_host.clear();
        let kt = &step.kernel_theta.taps;
        self.head_host.extend([
            step.shift_theta.rem_euclid(n as i32),
            0,
            to_i32(kt.len())?,
            0,
        ]);
        self.taps_host.extend_from_slice(kt);
        for c in 0..n {
            let (kx, ky) = (&step.kernel_x[c].taps, &step.kernel_y[c].taps);
            let off_x = to_i32(self.taps_host.len())?;
            self.taps_host.extend_from_slice(kx);
            let off_y = to_i32(self.taps_host.len())?;
            self.taps_host.extend_from_slice(ky);
            self.head_host.extend([
                clamp(step.shift_x[c], self.geom.nx, kx.len()),
                clamp(step.shift_y[c], self.geom.ny, ky.len()),
                off_x,
                to_i32(kx.len())?,
                off_y,
                to_i32(ky.len())?,
            ]);
        }
        if self.taps_host.len() > self.taps_cap {
            let cap = self.taps_host.len().max(2 * self.taps_cap);
            tracing::debug!(taps = cap, "growing the motion taps buffer");
            let device = &self.ctx.device;
            self.taps = storage(
                device,
                "motion taps",
                (cap * 4) as u64,
                wgpu::BufferUsages::COPY_DST,
            );
            self.taps_cap = cap;
            self.motion_groups = motion_groups(
                device,
                &self.pipes,
                &self.geom_buf,
                &self.vols,
                &self.head,
                &self.taps,
                &self.state,
            );
        }
        let q = &self.ctx.queue;
        q.write_buffer(&self.head, 0, bytemuck::cast_slice(&self.head_host));
        if !self.taps_host.is_empty() {
            q.write_buffer(&self.taps, 0, bytemuck::cast_slice(&self.taps_host));
        }
        Ok(())
    }

    pub(super) fn motion_pass(&mut self, step: &MotionStep) -> Result<(), GridError> {
        self.ctx.check()?;
        self.validate_step(step)?;
        self.upload_step(step)?;
        let (a, b) = (self.cur, 1 - self.cur);
        let g = &self.motion_groups;
        let mut enc = self.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.volume_dispatch(&mut pass, &self.pipes.blur_x, &g.blur_x[a]);
            self.volume_dispatch(&mut pass, &self.pipes.blur_y, &g.blur_y[b]);
            self.volume_dispatch(&mut pass, &self.pipes.blur_theta, &g.blur_theta[a]);
            Self::single_dispatch(&mut pass, &self.pipes.reset_scale, &self.reset_group);
        }
        self.submit(enc)?;
        self.cur = b;
        Ok(())
    }
}

pub(super) fn motion_groups(
    device: &wgpu::Device,
    pipes: &Pipelines,
    geom: &wgpu::Buffer,
    vols: &[wgpu::Buffer; 2],
    head: &wgpu::Buffer,
    taps: &wgpu::Buffer,
    state: &wgpu::Buffer,
) -> MotionGroups {
    let pair = |p: &wgpu::ComputePipeline, with_state: bool| {
        [0usize, 1].map(|s| {
            let mut e = vec![
                (0, geom),
                (1, &vols[s]),
                (2, &vols[1 - s]),
                (3, head),
                (4, taps),
            ];
            if with_state {
                e.push((5, state));
            }
            bind(device, p, &e)
        })
    };
    MotionGroups {
        blur_x: pair(&pipes.blur_x, true),
        blur_y: pair(&pipes.blur_y, false),
        blur_theta: pair(&pipes.blur_theta, false),
    }
}
