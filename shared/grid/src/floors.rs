//! Storeys: a car park's floors on one structural grid, each with its own `[Θ × Y × X]`
//! belief (the filter holds one volume per floor and the floors' probabilities), and the
//! ramps that join consecutive floors. On a ramp the floor is a function of the position
//! along it: past its midpoint toward the top the vehicle is on the upper floor, before
//! it on the lower one. So after each motion step the mass that odometry carried across
//! a ramp's midpoint changes floor — by odometry alone, whatever the camera says.

use crate::GridError;
use crate::geometry::GridGeometry;

/// The way up a ramp, in the grid's axes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Uphill {
    /// Climbs toward +x.
    PlusX,
    /// Climbs toward −x.
    MinusX,
    /// Climbs toward +y.
    PlusY,
    /// Climbs toward −y.
    MinusY,
}

/// A rectangle of cells, `[ix0, ix1) × [iy0, iy1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellRect {
    /// First column.
    pub ix0: usize,
    /// One past the last column.
    pub ix1: usize,
    /// First row.
    pub iy0: usize,
    /// One past the last row.
    pub iy1: usize,
}

impl CellRect {
    /// Columns.
    pub fn width(&self) -> usize {
        self.ix1.saturating_sub(self.ix0)
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.iy1.saturating_sub(self.iy0)
    }

    /// Cells in one θ plane.
    pub fn plane_len(&self) -> usize {
        self.width() * self.height()
    }

    /// Whether the two rectangles share a cell.
    pub fn overlaps(&self, o: &CellRect) -> bool {
        self.ix0 < o.ix1 && o.ix0 < self.ix1 && self.iy0 < o.iy1 && o.iy0 < self.iy1
    }
}

/// A sloped lane between floor `lower` and floor `lower + 1` over `region`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ramp {
    /// The floor at its foot (0 = the lowest).
    pub lower: usize,
    /// Its footprint, the same cells on both floors.
    pub region: CellRect,
    /// Which way is up.
    pub uphill: Uphill,
}

impl Ramp {
    /// The half of the footprint that belongs to the upper floor (past the midpoint
    /// toward the top) and the half that belongs to the lower one.
    pub fn halves(&self) -> (CellRect, CellRect) {
        let r = self.region;
        let mx = r.ix0 + r.width() / 2;
        let my = r.iy0 + r.height() / 2;
        let (lo_x, hi_x) = (CellRect { ix1: mx, ..r }, CellRect { ix0: mx, ..r });
        let (lo_y, hi_y) = (CellRect { iy1: my, ..r }, CellRect { iy0: my, ..r });
        match self.uphill {
            Uphill::PlusX => (hi_x, lo_x),
            Uphill::MinusX => (lo_x, hi_x),
            Uphill::PlusY => (hi_y, lo_y),
            Uphill::MinusY => (lo_y, hi_y),
        }
    }
}

/// The storeys of a belief: how many floors, and the ramps between them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Floors {
    /// Floors (1: a single level, the paper's planar grid).
    pub count: usize,
    /// Ramps joining consecutive floors.
    pub ramps: Vec<Ramp>,
}

impl Default for Floors {
    fn default() -> Self {
        Self::single()
    }
}

impl Floors {
    /// One level, no ramps.
    pub fn single() -> Self {
        Self {
            count: 1,
            ramps: Vec::new(),
        }
    }

    /// Checks that every ramp joins two existing floors, lies inside the grid, is at
    /// least two cells long uphill, and that ramps touching one floor do not overlap
    /// (one floor per position on a ramp).
    pub fn validate(&self, geom: &GridGeometry) -> Result<(), GridError> {
        if self.count == 0 {
            return Err(GridError::Floors("at least one floor is needed".into()));
        }
        for (k, r) in self.ramps.iter().enumerate() {
            let g = r.region;
            if r.lower + 1 >= self.count {
                return Err(GridError::Floors(format!(
                    "ramp {k} climbs from floor {} but there are {} floors",
                    r.lower, self.count
                )));
            }
            if g.ix1 > geom.nx || g.iy1 > geom.ny || g.width() == 0 || g.height() == 0 {
                return Err(GridError::Floors(format!(
                    "ramp {k}: cells {g:?} are empty or outside the {} × {} grid",
                    geom.nx, geom.ny
                )));
            }
            let along = match r.uphill {
                Uphill::PlusX | Uphill::MinusX => g.width(),
                Uphill::PlusY | Uphill::MinusY => g.height(),
            };
            if along < 2 {
                return Err(GridError::Floors(format!(
                    "ramp {k} is {along} cell long uphill: at least 2 are needed"
                )));
            }
            for (j, o) in self.ramps.iter().enumerate().skip(k + 1) {
                let shares_floor = r.lower.abs_diff(o.lower) <= 1;
                if shares_floor && g.overlaps(&o.region) {
                    return Err(GridError::Floors(format!(
                        "ramps {k} and {j} overlap on a floor they share"
                    )));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(ix0: usize, ix1: usize, iy0: usize, iy1: usize) -> CellRect {
        CellRect { ix0, ix1, iy0, iy1 }
    }

    #[test]
    fn a_ramps_upper_half_is_toward_the_top() {
        let r = Ramp {
            lower: 0,
            region: rect(10, 20, 4, 8),
            uphill: Uphill::PlusX,
        };
        assert_eq!(r.halves(), (rect(15, 20, 4, 8), rect(10, 15, 4, 8)));
        let r = Ramp {
            uphill: Uphill::MinusY,
            ..r
        };
        assert_eq!(r.halves(), (rect(10, 20, 4, 6), rect(10, 20, 6, 8)));
    }

    #[test]
    fn bad_ramps_are_refused_with_the_reason() {
        let g = GridGeometry::new(0.0, 0.0, 1.0, 40, 30, 8).unwrap();
        let ramp = |lower, region, uphill| Ramp {
            lower,
            region,
            uphill,
        };
        let ok = Floors {
            count: 3,
            ramps: vec![
                ramp(0, rect(0, 10, 0, 4), Uphill::PlusX),
                ramp(1, rect(30, 40, 0, 4), Uphill::MinusX),
            ],
        };
        ok.validate(&g).unwrap();
        for (floors, want) in [
            (
                Floors {
                    count: 2,
                    ramps: vec![ramp(1, rect(0, 10, 0, 4), Uphill::PlusX)],
                },
                "there are 2 floors",
            ),
            (
                Floors {
                    count: 2,
                    ramps: vec![ramp(0, rect(35, 45, 0, 4), Uphill::PlusX)],
                },
                "outside",
            ),
            (
                Floors {
                    count: 2,
                    ramps: vec![ramp(0, rect(0, 10, 0, 1), Uphill::PlusY)],
                },
                "at least 2",
            ),
            (
                Floors {
                    count: 3,
                    ramps: vec![
                        ramp(0, rect(0, 10, 0, 4), Uphill::PlusX),
                        ramp(1, rect(5, 15, 2, 6), Uphill::PlusX),
                    ],
                },
                "overlap",
            ),
        ] {
            let e = floors.validate(&g).unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
        }
    }
}
