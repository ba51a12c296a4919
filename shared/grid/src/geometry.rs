//! Grid geometry: how the `[Θ × Y × X]` volume maps onto the `map` frame.

use crate::GridError;
use std::f64::consts::TAU;

pub use dmloc_geometry::{Pose2, wrap_angle};

/// Where the belief volume sits in the map frame.
///
/// Cell `(ix, iy)` covers `[origin + i·cell_m, origin + (i+1)·cell_m)`; its centre is at
/// `origin + (i + ½)·cell_m`. Channel `c` is the heading `c · 2π/Θ` (bin centre), so
/// channel 0 looks along +x.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridGeometry {
    /// Map x of the edge where column 0 starts (an edge, not a centre), m.
    pub origin_x_m: f64,
    /// Map y of the edge where row 0 starts (an edge, not a centre), m.
    pub origin_y_m: f64,
    /// Side of one square cell, m.
    pub cell_m: f64,
    /// Cells along x (X).
    pub nx: usize,
    /// Cells along y (Y).
    pub ny: usize,
    /// Heading channels (Θ) over the full turn.
    pub ntheta: usize,
}

impl GridGeometry {
    /// A validated geometry (see [`GridGeometry::validate`]).
    pub fn new(
        origin_x_m: f64,
        origin_y_m: f64,
        cell_m: f64,
        nx: usize,
        ny: usize,
        ntheta: usize,
    ) -> Result<Self, GridError> {
        let g = Self {
            origin_x_m,
            origin_y_m,
            cell_m,
            nx,
            ny,
            ntheta,
        };
        g.validate()?;
        Ok(g)
    }

    /// Checks `cell_m > 0`, a finite origin, at least one cell in x and y and at least
    /// four heading channels.
    pub fn validate(&self) -> Result<(), GridError> {
        if !(self.cell_m.is_finite() && self.cell_m > 0.0) {
            return Err(GridError::Geometry(format!(
                "cell_m must be > 0, got {}",
                self.cell_m
            )));
        }
        if !(self.origin_x_m.is_finite() && self.origin_y_m.is_finite()) {
            return Err(GridError::Geometry("origin must be finite".into()));
        }
        if self.nx < 1 || self.ny < 1 {
            return Err(GridError::Geometry(format!(
                "nx and ny must be ≥ 1, got {} × {}",
                self.nx, self.ny
            )));
        }
        if self.ntheta < 4 {
            return Err(GridError::Geometry(format!(
                "ntheta must be ≥ 4, got {}",
                self.ntheta
            )));
        }
        Ok(())
    }

    /// Cells in one θ plane.
    pub fn plane_len(&self) -> usize {
        self.nx * self.ny
    }

    /// Cells in the whole volume.
    pub fn len(&self) -> usize {
        self.plane_len() * self.ntheta
    }

    /// Whether the volume has no cells (never, once validated).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Angular resolution r_θ.
    pub fn theta_step_rad(&self) -> f64 {
        TAU / self.ntheta as f64
    }

    /// Heading of channel `c` (its bin centre).
    pub fn theta_rad(&self, c: usize) -> f64 {
        c as f64 * self.theta_step_rad()
    }

    /// Linear index of `(c, iy, ix)` in the `[Θ × Y × X]` layout.
    pub fn index(&self, c: usize, iy: usize, ix: usize) -> usize {
        (c * self.ny + iy) * self.nx + ix
    }

    /// Map x, m, of the centre of (continuous) cell column `ix`.
    pub fn cell_centre_x_m(&self, ix: f64) -> f64 {
        self.origin_x_m + (ix + 0.5) * self.cell_m
    }

    /// Map y, m, of the centre of (continuous) cell row `iy`.
    pub fn cell_centre_y_m(&self, iy: f64) -> f64 {
        self.origin_y_m + (iy + 0.5) * self.cell_m
    }

    /// Continuous cell coordinates of a map position: cell centres sit on integers.
    pub fn to_cell(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        (
            (x_m - self.origin_x_m) / self.cell_m - 0.5,
            (y_m - self.origin_y_m) / self.cell_m - 0.5,
        )
    }

    /// Continuous channel coordinate of a heading, in `[0, Θ)`.
    pub fn to_channel(&self, yaw_rad: f64) -> f64 {
        (yaw_rad / self.theta_step_rad()).rem_euclid(self.ntheta as f64)
    }

    /// Width and height of the map in metres.
    pub fn extent_m(&self) -> (f64, f64) {
        (self.nx as f64 * self.cell_m, self.ny as f64 * self.cell_m)
    }

    /// Bytes taken by one f32 volume.
    pub fn volume_bytes(&self) -> usize {
        self.len() * std::mem::size_of::<f32>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry_rejects_bad_values() {
        assert!(GridGeometry::new(0.0, 0.0, 0.0, 4, 4, 8).is_err());
        assert!(GridGeometry::new(0.0, 0.0, 1.0, 4, 4, 3).is_err());
        assert!(GridGeometry::new(0.0, 0.0, 1.0, 0, 4, 8).is_err());
        let g = GridGeometry::new(-10.0, 5.0, 0.5, 40, 20, 8).unwrap();
        let (u, v) = g.to_cell(g.cell_centre_x_m(3.0), g.cell_centre_y_m(7.0));
        assert!((u - 3.0).abs() < 1e-12 && (v - 7.0).abs() < 1e-12);
    }
}
