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

/// Resamples `plane` bilinearly at every grid cell centre, tempers and floors it:
/// `out[iy·X + ix] = max(P(centre)^exponent, floor)`. Cells whose centre lies outside the
/// plane get `floor`. Invalid plane values count as the floor so one bad pixel cannot zero
/// the belief. An exponent of 1 leaves the plane as it is (to the bit); below 1 it
/// flattens the plane's shape without moving its peak, so a floor keeps the same bound
/// on one plane's evidence while more of the plane's cells rise above it.
pub fn resample(
    plane: &PlaneView<'_>,
    geom: &GridGeometry,
    exponent: f32,
    floor: f32,
    out: &mut [f32],
) -> Result<ResampleStats, GridError> {
    if !(exponent > 0.0 && exponent <= 1.0) {
        return Err(GridError::Plane(format!(
            "sensor exponent must be in (0, 1], got {exponent}"
        )));
    }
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
    let tempered = exponent != 1.0;
    // An invalid value stands for the value that tempers to the floor.
    let invalid = if tempered {
        floor.powf(1.0 / exponent)
    } else {
        floor
    };
    let clean = |v: f32| {
        if v.is_finite() && v >= 0.0 {
            v
        } else {
            invalid
        }
    };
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
            let v = top * (1.0 - fy) + bottom * fy;
            *o = if tempered { v.powf(exponent) } else { v }.max(floor);
        }
    }
    Ok(stats)
}

/// How far a plane's evidence is trusted, from the plane itself: the share of its mass
/// within `radius_m` of its peak. A sensor model that has found the place puts its mass
/// there; one that has not spreads it over several look-alike places, and then its peak
/// is more often a false one (on the rig's validation drive the peak was more than 5 m
/// off on 13 % of the planes with ≥ 80 % of their mass within 5 m of it, on 91 % of those
/// with less than 20 %). Such a plane is floored higher: the floor moves from
/// `sensor.floor` (share ≥ `full_above`) to 1 (share ≤ `none_below`: the plane says
/// nothing), in proportion between. Off by default: on that drive the planes that lead
/// the belief astray were mostly concentrated ones (README).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields, default)
)]
pub struct ConfidenceParams {
    /// The peak's neighbourhood, m (on the plane's own raster).
    pub radius_m: f64,
    /// At or below this share near the peak the plane is floored at 1.
    pub none_below: f64,
    /// At or above this share the plane keeps the sensor floor; 0: off (every plane does).
    pub full_above: f64,
}

impl Default for ConfidenceParams {
    fn default() -> Self {
        Self::OFF
    }
}

impl ConfidenceParams {
    /// Every plane at the sensor floor.
    pub const OFF: Self = Self {
        radius_m: 5.0,
        none_below: 0.0,
        full_above: 0.0,
    };

    /// Whether planes are floored by their share near the peak.
    pub fn is_on(&self) -> bool {
        self.full_above > 0.0
    }

    /// Checks `radius_m > 0` and `0 ≤ none_below < full_above ≤ 1` when on.
    pub fn validate(&self) -> Result<(), GridError> {
        let ok = self.radius_m.is_finite()
            && self.radius_m > 0.0
            && (!self.is_on()
                || (0.0 <= self.none_below
                    && self.none_below < self.full_above
                    && self.full_above <= 1.0));
        if ok {
            Ok(())
        } else {
            Err(GridError::Plane(format!(
                "sensor.confidence: need radius_m > 0 and 0 <= none_below < full_above <= 1 (full_above 0: off), got {self:?}"
            )))
        }
    }

    /// The floor for planes whose share near the peak is `share`, given the sensor floor.
    pub fn floor(&self, share: f64, sensor_floor: f32) -> f32 {
        if !self.is_on() {
            return sensor_floor;
        }
        let w = ((share - self.none_below) / (self.full_above - self.none_below)).clamp(0.0, 1.0);
        (1.0 - (1.0 - f64::from(sensor_floor)) * w) as f32
    }
}

/// The share of `plane`'s mass within `radius_m` of its peak (cell centres), and that
/// mass; invalid values count as 0. None for a plane without mass, or one whose payload
/// does not match its header (refused later by [`resample`], which says why).
pub fn peak_share(plane: &PlaneView<'_>, radius_m: f64) -> Option<(f64, f64)> {
    if plane.width == 0 || plane.data.len() != plane.width * plane.height {
        return None;
    }
    let valid = |v: f32| {
        if v.is_finite() && v > 0.0 {
            f64::from(v)
        } else {
            0.0
        }
    };
    let (mut mass, mut peak, mut at) = (0.0, 0.0, 0);
    for (i, &v) in plane.data.iter().enumerate() {
        let v = valid(v);
        mass += v;
        if v > peak {
            (peak, at) = (v, i);
        }
    }
    if !(mass > 0.0 && mass.is_finite()) {
        return None;
    }
    let (px, py) = ((at % plane.width) as f64, (at / plane.width) as f64);
    let r = radius_m / plane.cell_m;
    let (x0, x1) = ((px - r).ceil().max(0.0) as usize, (px + r).floor() as usize);
    let (y0, y1) = ((py - r).ceil().max(0.0) as usize, (py + r).floor() as usize);
    let mut near = 0.0;
    for y in y0..=y1.min(plane.height - 1) {
        for x in x0..=x1.min(plane.width - 1) {
            if (x as f64 - px).hypot(y as f64 - py) <= r {
                near += valid(plane.data[y * plane.width + x]);
            }
        }
    }
    Some((near / mass, mass))
}

/// [`peak_share`] over a set of planes (one per floor): each plane's share weighted by
/// its mass, so planes that are one plane scaled per floor give that plane's share. None
/// when no plane has mass.
pub fn planes_peak_share(planes: &[PlaneView<'_>], radius_m: f64) -> Option<f64> {
    let (mut weighted, mut total) = (0.0, 0.0);
    for p in planes {
        if let Some((share, mass)) = peak_share(p, radius_m) {
            weighted += share * mass;
            total += mass;
        }
    }
    (total > 0.0).then(|| weighted / total)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The share near the peak by brute force: every cell's distance to the peak.
    fn peak_share_reference(p: &PlaneView<'_>, radius_m: f64) -> Option<(f64, f64)> {
        let v = |x: f32| {
            if x.is_finite() && x > 0.0 {
                f64::from(x)
            } else {
                0.0
            }
        };
        let mass: f64 = p.data.iter().map(|&x| v(x)).sum();
        let at = (0..p.data.len()).fold(0, |b, i| if v(p.data[i]) > v(p.data[b]) { i } else { b });
        if mass <= 0.0 {
            return None;
        }
        let (px, py) = ((at % p.width) as f64, (at / p.width) as f64);
        let near: f64 = (0..p.data.len())
            .filter(|&i| {
                let (x, y) = ((i % p.width) as f64, (i / p.width) as f64);
                (x - px).hypot(y - py) * p.cell_m <= radius_m * (1.0 + 1e-12)
            })
            .map(|i| v(p.data[i]))
            .sum();
        Some((near / mass, mass))
    }

    #[test]
    fn peak_share_matches_the_brute_force_reference_on_random_planes() {
        let mut s = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        for case in 0..200 {
            let (w, h) = (1 + (next() * 40.0) as usize, 1 + (next() * 40.0) as usize);
            let cell_m = 0.25 + f64::from(next()) * 2.0;
            let radius_m = f64::from(next()) * 12.0 + 0.1;
            let data: Vec<f32> = (0..w * h)
                .map(|_| match next() {
                    r if r < 0.02 => f32::NAN,
                    r if r < 0.04 => -1.0,
                    r if r < 0.3 => 0.0,
                    _ => next().powi(4),
                })
                .collect();
            let p = PlaneView {
                width: w,
                height: h,
                origin_x_m: 0.0,
                origin_y_m: 0.0,
                cell_m,
                data: &data,
            };
            match (peak_share(&p, radius_m), peak_share_reference(&p, radius_m)) {
                (Some(a), Some(b)) => {
                    assert!(
                        (a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9,
                        "case {case}: {a:?} vs {b:?}"
                    );
                }
                (a, b) => assert_eq!(a, b, "case {case}"),
            }
        }
    }

    #[test]
    fn peak_share_of_planes_and_the_floor_it_gives() {
        let mut data = vec![0.0f32; 20 * 10];
        data[2 * 20 + 3] = 1.0;
        data[2 * 20 + 4] = 0.5;
        data[8 * 20 + 17] = 0.5; // far from the peak
        data[0] = f32::NAN; // ignored
        let p = PlaneView {
            width: 20,
            height: 10,
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            cell_m: 1.0,
            data: &data,
        };
        let (share, mass) = peak_share(&p, 2.0).unwrap();
        assert!((share - 0.75).abs() < 1e-12 && (mass - 2.0).abs() < 1e-12);
        // The same plane scaled per floor: its own share; an empty plane: none.
        let scaled: Vec<f32> = data.iter().map(|v| v * 0.25).collect();
        let empty = vec![0.0f32; 200];
        let q = PlaneView { data: &scaled, ..p };
        let e = PlaneView { data: &empty, ..p };
        assert!((planes_peak_share(&[p, q, e], 2.0).unwrap() - 0.75).abs() < 1e-12);
        assert_eq!(planes_peak_share(&[e], 2.0), None);
        // A payload that does not match its header: no share (and no panic).
        let short = PlaneView { height: 11, ..p };
        assert_eq!(peak_share(&short, 2.0), None);
        // The floor: the sensor's at or above full_above, 1 at or below none_below.
        let c = ConfidenceParams {
            radius_m: 2.0,
            none_below: 0.4,
            full_above: 0.8,
        };
        assert_eq!(c.floor(0.9, 0.6), 0.6);
        assert_eq!(c.floor(0.3, 0.6), 1.0);
        assert!((c.floor(0.6, 0.6) - 0.8).abs() < 1e-6);
        assert_eq!(ConfidenceParams::OFF.floor(0.1, 0.6), 0.6);
        assert!(c.validate().is_ok() && ConfidenceParams::OFF.validate().is_ok());
        for bad in [
            ConfidenceParams {
                none_below: 0.8,
                ..c
            },
            ConfidenceParams {
                full_above: 1.5,
                ..c
            },
            ConfidenceParams { radius_m: 0.0, ..c },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn same_resolution_is_identity_above_floor() {
        let g = GridGeometry::new(-2.0, 3.0, 0.5, 6, 4, 8).unwrap();
        let data: Vec<f32> = (0..24).map(|i| i as f32 / 24.0).collect();
        let plane = PlaneView::covering(&g, 6, 4, &data);
        let mut out = vec![0.0; 24];
        let s = resample(&plane, &g, 1.0, 0.1, &mut out).unwrap();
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
        resample(&plane, &g, 1.0, 0.0, &mut out).unwrap();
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
        let s = resample(&plane, &g, 1.0, 0.2, &mut out).unwrap();
        assert_eq!(s.invalid_values, 1);
        assert_eq!(s.cells_outside, 2);
        assert_eq!(out, vec![0.2, 0.5, 0.2, 0.2]);
    }

    /// A tempered plane is the plain one raised to the exponent, then floored (to 1e-6 on
    /// random planes over a grid finer than the plane); an invalid value still gives the
    /// floor; an exponent outside (0, 1] is refused.
    #[test]
    fn a_tempered_plane_is_the_plain_one_to_the_power() {
        let g = GridGeometry::new(0.0, 0.0, 0.5, 24, 16, 8).unwrap();
        let mut data = crate::test_uniforms(7, 8 * 6);
        data[5] = f32::NAN;
        let plane = PlaneView::covering(&g, 8, 6, &data);
        let (mut plain, mut tempered) = (vec![0.0; g.plane_len()], vec![0.0; g.plane_len()]);
        let floor = 0.6f32;
        for exponent in [0.5f32, 0.2, 0.1] {
            resample(&plane, &g, 1.0, floor.powf(1.0 / exponent), &mut plain).unwrap();
            let st = resample(&plane, &g, exponent, floor, &mut tempered).unwrap();
            assert_eq!(st.invalid_values, 1);
            let mut above = 0;
            for (p, t) in plain.iter().zip(&tempered) {
                let want = p.powf(exponent).max(floor);
                assert!((t - want).abs() < 1e-6, "τ {exponent}: {t} against {want}");
                above += usize::from(*t > floor);
            }
            assert!(above > 0);
        }
        // The invalid pixel's neighbourhood: as if it held the value that tempers to the
        // floor, so the floor is all it gives where it alone is read.
        let only_bad = [f32::NAN];
        let one = PlaneView::covering(&g, 1, 1, &only_bad);
        resample(&one, &g, 0.1, floor, &mut tempered).unwrap();
        assert!(tempered.iter().all(|&v| (v - floor).abs() < 1e-6));
        for bad in [0.0f32, -0.5, 1.5, f32::NAN] {
            assert!(
                resample(&plane, &g, bad, floor, &mut tempered).is_err(),
                "{bad}"
            );
        }
    }

    #[test]
    fn wrong_payload_size_is_an_error() {
        let g = GridGeometry::new(0.0, 0.0, 1.0, 4, 4, 8).unwrap();
        let data = [0.0; 3];
        let plane = PlaneView::covering(&g, 2, 2, &data);
        let mut out = vec![0.0; 16];
        let e = resample(&plane, &g, 1.0, 0.0, &mut out).unwrap_err();
        assert!(e.to_string().contains("payload has 3"), "{e}");
    }
}
