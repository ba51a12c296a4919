//! Extraction and read-back: the xy marginal and entropy, the mode moments, the volume
//! and the marginal copied to the host.

use super::*;

impl WgpuBackend {
    /// The marginal into `marg_host`; returns (total mass, Σ v·ln v) of the stored values.
    pub(super) fn marginal(&mut self) -> Result<(f64, f64), GridError> {
        let plane = self.geom.plane_len() as u64;
        let mut enc = self.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.plane_dispatch(
                &mut pass,
                &self.pipes.marginal,
                &self.marginal_group[self.cur],
            );
            Self::single_dispatch(
                &mut pass,
                &self.pipes.finish_marginal,
                &self.finish_marginal_group,
            );
        }
        enc.copy_buffer_to_buffer(&self.marg, 0, &self.readback, 0, plane * 4);
        enc.copy_buffer_to_buffer(&self.state, 0, &self.readback, plane * 4, 16);
        self.submit(enc)?;
        let mut state = [0.0f32; 4];
        let (p, marg) = (plane as usize, &mut self.marg_host);
        read_back_with(&self.ctx, &self.readback, (plane + 4) * 4, &mut |bytes| {
            decode_f32(&bytes[..p * 4], marg);
            decode_f32(&bytes[p * 4..], &mut state);
        })?;
        Ok((state[2] as f64, state[3] as f64))
    }

    /// Grows the centre and moment buffers to hold `modes` modes.
    pub(super) fn reserve_modes(&mut self, modes: usize) -> Result<(), GridError> {
        let max = self
            .ctx
            .device
            .limits()
            .max_compute_workgroups_per_dimension as usize;
        if modes > max {
            return Err(GridError::Extract(format!(
                "{modes} modes exceed the adapter's {max} workgroups per dimension: lower extract.top_k"
            )));
        }
        if modes <= self.modes_cap {
            return Ok(());
        }
        let cap = modes.max(2 * self.modes_cap);
        tracing::debug!(modes = cap, "growing the mode buffers");
        let device = &self.ctx.device;
        (self.centres, self.moments, self.moments_readback) = mode_buffers(device, &self.geom, cap);
        self.moments_group = moment_groups(
            device,
            &self.pipes,
            &self.geom_buf,
            &self.vols,
            &self.centres,
            &self.moments,
        );
        self.modes_cap = cap;
        Ok(())
    }

    pub(super) fn extract_pass(
        &mut self,
        params: &ExtractParams,
    ) -> Result<PoseEstimate, GridError> {
        self.ctx.check()?;
        let (total, sum_vlnv) = self.marginal()?;
        let geom = self.geom;
        // The mode search: non-maximum suppression over the read-back marginal, on the host
        // (none in a belief without mass).
        let centres = if total.is_finite() && total > 0.0 {
            mode_centres(&geom, params, &self.marg_host)
        } else {
            Vec::new()
        };
        if centres.is_empty() {
            return Ok(estimate_from_moments(
                &geom,
                params,
                &[],
                &[],
                total,
                sum_vlnv,
            ));
        }
        self.reserve_modes(centres.len())?;
        let disc = fit_disc(&geom, params);
        // Beyond the grid the disc adds no cells: clamp so the square stays small and ⌊r²⌋
        // fits in 32 bits, without changing which grid cells are in it.
        let big = geom.nx.max(geom.ny) as u64;
        let (reach, r2) = if disc.reach as u64 > big {
            (big, disc.radius_sq.min(2 * big * big))
        } else {
            (disc.reach as u64, disc.radius_sq)
        };
        self.centres_host.clear();
        self.centres_host
            .extend([reach as u32, r2 as u32, centres.len() as u32, 0]);
        for &(cx, cy) in &centres {
            self.centres_host.extend([cx as u32, cy as u32]);
        }
        self.ctx
            .queue
            .write_buffer(&self.centres, 0, bytemuck::cast_slice(&self.centres_host));
        let floats = centres.len() * geom.ntheta * MOMENTS;
        let mut enc = self.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.pipes.disc_moments);
            pass.set_bind_group(0, &self.moments_group[self.cur], &[]);
            pass.dispatch_workgroups(geom.ntheta as u32, centres.len() as u32, 1);
        }
        enc.copy_buffer_to_buffer(
            &self.moments,
            0,
            &self.moments_readback,
            0,
            (floats * 4) as u64,
        );
        self.submit(enc)?;
        let raw = &mut self.moments_host;
        raw.resize(floats, 0.0);
        read_back_with(
            &self.ctx,
            &self.moments_readback,
            (floats * 4) as u64,
            &mut |b| decode_f32(b, raw),
        )?;
        let moments: Vec<DiscMoments> = raw
            .chunks_exact(MOMENTS)
            .map(|m| DiscMoments {
                mass: m[0] as f64,
                sum_dx: m[1] as f64,
                sum_dy: m[2] as f64,
                sum_dxx: m[3] as f64,
                sum_dxy: m[4] as f64,
                sum_dyy: m[5] as f64,
            })
            .collect();
        Ok(estimate_from_moments(
            &geom, params, &centres, &moments, total, sum_vlnv,
        ))
    }

    pub(super) fn read_pass(&mut self) -> Result<Vec<f32>, GridError> {
        self.ctx.check()?;
        let bytes = self.geom.volume_bytes() as u64;
        let mut enc = self.encoder();
        enc.copy_buffer_to_buffer(&self.vols[self.cur], 0, &self.readback, 0, bytes);
        self.submit(enc)?;
        let mut out = vec![0.0f32; self.geom.len()];
        read_back_with(&self.ctx, &self.readback, bytes, &mut |b| {
            decode_f32(b, &mut out)
        })?;
        let sum: f64 = out.iter().map(|&v| v as f64).sum();
        let s = if sum > 0.0 { (1.0 / sum) as f32 } else { 0.0 };
        out.iter_mut().for_each(|v| *v *= s);
        Ok(out)
    }

    pub(super) fn xy_marginal_pass(&mut self) -> Result<Vec<f32>, GridError> {
        self.ctx.check()?;
        let (total, _) = self.marginal()?;
        let s = if total > 0.0 {
            (1.0 / total) as f32
        } else {
            0.0
        };
        Ok(self.marg_host.iter().map(|&v| v * s).collect())
    }
}

/// Maps the first `bytes` of `buf` after the submitted work and hands them to `f`.
pub(super) fn read_back_with(
    ctx: &GpuContext,
    buf: &wgpu::Buffer,
    bytes: u64,
    f: &mut dyn FnMut(&[u8]),
) -> Result<(), GridError> {
    let slice = buf.slice(..bytes);
    let (tx, rx) = mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        // The receiver waits below; a send only fails once it is gone.
        let _ = tx.send(r);
    });
    ctx.wait()?;
    match rx.try_recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(backend_error(format!("reading back from the device: {e}"))),
        Err(_) => return Err(backend_error("reading back: the mapping never completed")),
    }
    {
        let view = slice
            .get_mapped_range()
            .map_err(|e| backend_error(format!("reading back: {e}")))?;
        f(&view);
    }
    buf.unmap();
    ctx.check()
}

/// Little-endian-agnostic copy of mapped bytes into floats (the mapping may be unaligned).
pub(super) fn decode_f32(bytes: &[u8], out: &mut [f32]) {
    match bytemuck::try_cast_slice::<u8, f32>(bytes) {
        Ok(s) => {
            let k = s.len().min(out.len());
            out[..k].copy_from_slice(&s[..k]);
        }
        Err(_) => {
            for (o, b) in out.iter_mut().zip(bytes.chunks_exact(4)) {
                *o = bytemuck::pod_read_unaligned(b);
            }
        }
    }
}

pub(super) fn mode_buffers(
    device: &wgpu::Device,
    geom: &GridGeometry,
    modes: usize,
) -> (wgpu::Buffer, wgpu::Buffer, wgpu::Buffer) {
    use wgpu::BufferUsages as U;
    let moment_bytes = (modes * geom.ntheta * MOMENTS * 4) as u64;
    (
        storage(
            device,
            "mode centres",
            ((4 + 2 * modes) * 4) as u64,
            U::COPY_DST,
        ),
        storage(device, "disc moments", moment_bytes, U::COPY_SRC),
        readback(device, "disc moments read-back", moment_bytes),
    )
}

pub(super) fn moment_groups(
    device: &wgpu::Device,
    pipes: &Pipelines,
    geom: &wgpu::Buffer,
    vols: &[wgpu::Buffer; 2],
    centres: &wgpu::Buffer,
    moments: &wgpu::Buffer,
) -> [wgpu::BindGroup; 2] {
    [0usize, 1].map(|s| {
        bind(
            device,
            &pipes.disc_moments,
            &[(0, geom), (1, &vols[s]), (5, centres), (6, moments)],
        )
    })
}
