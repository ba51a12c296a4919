//! The sensor update: the belief times the likelihood plane (with the recovery's uniform
//! mix) and its normalising reduction.

use super::*;

impl WgpuBackend {
    pub(super) fn correct_pass(
        &mut self,
        likelihood_xy: &[f32],
        mix: &Mix,
    ) -> Result<f64, GridError> {
        self.ctx.check()?;
        let p = self.geom.plane_len();
        if likelihood_xy.len() != p {
            return Err(GridError::Plane(format!(
                "resampled plane has {} cells, the grid has {p}",
                likelihood_xy.len()
            )));
        }
        self.ctx
            .queue
            .write_buffer(&self.lik, 0, bytemuck::cast_slice(likelihood_xy));
        let mix = [mix.keep, mix.uniform, mix.from_plane, mix.plane_floor];
        self.ctx
            .queue
            .write_buffer(&self.state, 16, bytemuck::cast_slice(&mix));
        let mut enc = self.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.plane_dispatch(
                &mut pass,
                &self.pipes.multiply,
                &self.multiply_group[self.cur],
            );
            Self::single_dispatch(&mut pass, &self.pipes.finish_mass, &self.finish_mass_group);
        }
        enc.copy_buffer_to_buffer(&self.state, 0, &self.readback, 0, 16);
        self.submit(enc)?;
        let mut state = [0.0f32; 4];
        read_back_with(&self.ctx, &self.readback, 16, &mut |b| {
            decode_f32(b, &mut state)
        })?;
        Ok(state[1] as f64)
    }
}
