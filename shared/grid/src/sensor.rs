//! The sensor update's input: a likelihood plane P(z | x, y) over some region of the map,
//! resampled onto the grid's X × Y cells.

use crate::GridError;
use crate::geometry::GridGeometry;

/// A borrowed M × M (or any W × H) likelihood plane, row-major, row 0 at `origin_y_m`.
#[derive(Debug, Clone, Copy)]
pub struct PlaneView<'a> {
    /// Columns (along map x).
    pub width: usize,
    /// Rows (along map y).
    pub height: usize,
    /// Map x of the edge where column 0 starts (an edge, not a centre), m.
    pub origin_x_m: f64,
    /// Map y of the edge where row 0 starts (an edge, not a centre), m.
    pub origin_y_m: f64,
    /// Side of one square plane cell, m.
    pub cell_m: f64,
    /// `width × height` likelihoods, row-major; NaN, infinite or negative ones count as
    /// the floor.
    pub data: &'a [f32],
}

impl<'a> PlaneView<'a> {
    /// A plane that covers exactly the map extent of `geom`, whatever its resolution.
    pub fn covering(geom: &GridGeometry, width: usize, height: usize, data: &'a [f32]) -> Self {
        let (w_m, _) = geom.extent_m();
        Self {
            width,
            height,
            origin_x_m: geom.origin_x_m,
            origin_y_m: geom.origin_y_m,
            cell_m: w_m / width.max(1) as f64,
            data,
        }
    }

    /// Checks a non-empty plane whose payload matches `width × height`, with `cell_m > 0`
    /// and a finite origin.
    pub fn validate(&self) -> Result<(), GridError> {
        if self.width == 0 || self.height == 0 {
            return Err(GridError::Plane(format!(
                "empty plane {} × {}",
                self.width, self.height
            )));
        }
        if self.data.len() != self.width * self.height {
            return Err(GridError::Plane(format!(
                "plane header says {} × {} = {} values, payload has {}",
                self.width,
                self.height,
                self.width * self.height,
                self.data.len()
            )));
        }
        if !(self.cell_m.is_finite() && self.cell_m > 0.0) {
            return Err(GridError::Plane(format!(
                "plane cell_m must be > 0, got {}",
                self.cell_m
            )));
        }
        if !(self.origin_x_m.is_finite() && self.origin_y_m.is_finite()) {
            return Err(GridError::Plane("plane origin must be finite".into()));
        }
        Ok(())
    }
}

/// What resampling found in a plane.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ResampleStats {
    /// Plane values that were NaN, infinite or negative (treated as the floor).
    pub invalid_values: usize,
    /// Grid cells outside the plane (given the floor: nothing was seen there).
    pub cells_outside: usize,
}

/// Resamples `plane` bilinearly at every grid cell centre, then floors it:
/// `out[iy·X + ix] = max(P(centre), floor)`. Cells whose centre lies outside the plane get
/// `floor`. Invalid plane values count as `floor` so one bad pixel cannot zero the belief.
pub fn resample(
    plane: &PlaneView<'_>,
    geom: &GridGeometry,
    floor: f32,
    out: &mut [f32],
) -> Result<ResampleStats, GridError> {
    plane.validate()?;
    assert_eq!(out.len(), geom.plane_len());
    let mut stats = ResampleStats {
        invalid_values: plane
            .data
            .iter()
            .filter(|v| !(v.is_finite() && **v >= 0.0))
            .count(),
        cells_outside: 0,
    };
    let clean = |v: f32| if v.is_finite() && v >= 0.0 { v } else { floor };
    /// Where one grid column (or row) samples the plane: two neighbours and a weight.
    #[derive(Clone, Copy)]
    struct Tap {
        i0: usize,
        i1: usize,
        f: f32,
        inside: bool,
    }
    let taps =
        |n_grid: usize, n_plane: usize, centre: &dyn Fn(usize) -> f64, origin: f64| -> Vec<Tap> {
            (0..n_grid)
                .map(|i| {
                    // Plane coordinate with plane cell centres on integers.
                    let u = (centre(i) - origin) / plane.cell_m - 0.5;
                    let inside = u >= -0.5 && u <= n_plane as f64 - 0.5;
                    let u = u.clamp(0.0, (n_plane - 1) as f64);
                    let i0 = u.floor() as usize;
                    Tap {
                        i0,
                        i1: (i0 + 1).min(n_plane - 1),
                        f: (u - i0 as f64) as f32,
                        inside,
                    }
                })
                .collect()
        };
    let cols = taps(
        geom.nx,
        plane.width,
        &|ix| geom.cell_centre_x_m(ix as f64),
        plane.origin_x_m,
    );
    let rows = taps(
        geom.ny,
        plane.height,
        &|iy| geom.cell_centre_y_m(iy as f64),
        plane.origin_y_m,
    );
    let outside_cols = cols.iter().filter(|t| !t.inside).count();
    for (iy, row_tap) in rows.iter().enumerate() {
        let row = &mut out[iy * geom.nx..(iy + 1) * geom.nx];
        if !row_tap.inside {
            row.fill(floor);
            stats.cells_outside += geom.nx;
            continue;
        }
        stats.cells_outside += outside_cols;
        let r0 = &plane.data[row_tap.i0 * plane.width..(row_tap.i0 + 1) * plane.width];
        let r1 = &plane.data[row_tap.i1 * plane.width..(row_tap.i1 + 1) * plane.width];
        let fy = row_tap.f;
        for (o, t) in row.iter_mut().zip(&cols) {
            if !t.inside {
                *o = floor;
                continue;
            }
            let top = clean(r0[t.i0]) * (1.0 - t.f) + clean(r0[t.i1]) * t.f;
            let bottom = clean(r1[t.i0]) * (1.0 - t.f) + clean(r1[t.i1]) * t.f;
            *o = (top * (1.0 - fy) + bottom * fy).max(floor);
        }
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_resolution_is_identity_above_floor() {
        let g = GridGeometry::new(-2.0, 3.0, 0.5, 6, 4, 8).unwrap();
        let data: Vec<f32> = (0..24).map(|i| i as f32 / 24.0).collect();
        let plane = PlaneView::covering(&g, 6, 4, &data);
        let mut out = vec![0.0; 24];
        let s = resample(&plane, &g, 0.1, &mut out).unwrap();
        assert_eq!(s, ResampleStats::default());
        for (o, d) in out.iter().zip(&data) {
            assert!((o - d.max(0.1)).abs() < 1e-6);
        }
    }

    #[test]
    fn coarse_plane_is_interpolated_map_aligned() {
        // 2 × 2 plane over a 4 × 4 grid: a linear ramp in x stays linear between centres.
        let g = GridGeometry::new(0.0, 0.0, 1.0, 4, 4, 8).unwrap();
        let data = [0.0, 1.0, 0.0, 1.0];
        let plane = PlaneView::covering(&g, 2, 2, &data);
        let mut out = vec![0.0; 16];
        resample(&plane, &g, 0.0, &mut out).unwrap();
        // Plane centres at x = 1 and 3 m; grid centres at 0.5, 1.5, 2.5, 3.5 m.
        let row: Vec<f32> = out[..4].to_vec();
        assert_eq!(row, vec![0.0, 0.25, 0.75, 1.0]);
    }

    #[test]
    fn outside_and_invalid_get_floor() {
        let g = GridGeometry::new(0.0, 0.0, 1.0, 4, 1, 8).unwrap();
        let data = [f32::NAN, 0.5];
        let plane = PlaneView {
            width: 2,
            height: 1,
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            cell_m: 1.0,
            data: &data,
        };
        let mut out = vec![0.0; 4];
        let s = resample(&plane, &g, 0.2, &mut out).unwrap();
        assert_eq!(s.invalid_values, 1);
        assert_eq!(s.cells_outside, 2);
        assert_eq!(out, vec![0.2, 0.5, 0.2, 0.2]);
    }

    #[test]
    fn wrong_payload_size_is_an_error() {
        let g = GridGeometry::new(0.0, 0.0, 1.0, 4, 4, 8).unwrap();
        let data = [0.0; 3];
        let plane = PlaneView::covering(&g, 2, 2, &data);
        let mut out = vec![0.0; 16];
        let e = resample(&plane, &g, 0.0, &mut out).unwrap_err();
        assert!(e.to_string().contains("payload has 3"), "{e}");
    }
}
