//! The building's geometry: aisles, bay rows, pillars, walls with openings, a ramp, lift
//! cores, lights, and the parked cars of one day. Everything solid is an axis-aligned box.

use crate::params::{DayParams, WorldParams};
use crate::rng::Rng;

/// What a box is made of: decides its texture and signs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Material {
    /// Outer wall: concrete, a blue band, repeated level signs.
    Wall,
    /// Outer wall painted with an orange mural: a unique landmark.
    MuralWall,
    /// Wall segment next to an exit: green exit sign.
    ExitWall,
    /// Structural pillar: hazard stripes, a blue "P" sign on every face (repeats on purpose).
    Pillar,
    /// Lift core: yellow with a steel door (unique).
    LiftCore,
    /// Side wall of the ramp: concrete cut by the ramp's slope.
    RampWall,
    /// A parked car with its body colour.
    Car([u8; 3]),
}

/// A solid axis-aligned box standing on the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solid {
    /// Corner with the smallest x and y, map frame, metres.
    pub min: [f64; 2],
    /// Corner with the largest x and y, map frame, metres.
    pub max: [f64; 2],
    /// Height above the floor, metres.
    pub height_m: f64,
    /// What it is made of.
    pub material: Material,
}

/// A straight driving lane: its centre line from `a` to `b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aisle {
    /// Start of the centre line, map frame, metres.
    pub a: [f64; 2],
    /// End of the centre line, map frame, metres.
    pub b: [f64; 2],
    /// Lane width, metres.
    pub width_m: f64,
}

/// One parking bay. `into_rad` is the heading of a car driving into it from its aisle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bay {
    /// Centre of the bay, map frame, metres.
    pub centre: [f64; 2],
    /// Heading of a car driving in from the aisle, radians.
    pub into_rad: f64,
    /// The aisle (index into `Layout::aisles_x`) it opens onto.
    pub aisle: usize,
}

/// Regions of the floor, for painting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Corner with the smallest x and y, map frame, metres.
    pub min: [f64; 2],
    /// Corner with the largest x and y, map frame, metres.
    pub max: [f64; 2],
}

impl Rect {
    /// Whether (x, y) lies inside: the min edges included, the max edges not.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.min[0] && x < self.max[0] && y >= self.min[1] && y < self.max[1]
    }
}

/// The building, without its cars.
#[derive(Debug, Clone)]
pub struct Layout {
    /// The parameters it was generated from.
    pub params: WorldParams,
    /// East–west aisles, bottom to top.
    pub aisles_x: Vec<Aisle>,
    /// North–south cross aisles, left to right.
    pub aisles_y: Vec<Aisle>,
    /// Floor areas of bay rows (painted with bay lines).
    pub bay_rows: Vec<Rect>,
    /// Every parking bay.
    pub bays: Vec<Bay>,
    /// Walls, pillars, lift cores and ramp walls: everything solid but the parked cars.
    pub solids: Vec<Solid>,
    /// The ramp lane (chevrons on the floor).
    pub ramp: Rect,
    /// Openings in the outer wall (daylight beyond).
    pub exits: Vec<Rect>,
    /// Ceiling light panel centres.
    pub lights: Vec<[f64; 2]>,
    /// Solids that stand on one floor only, with that floor: with several storeys each
    /// floor meets its two ramps at one end of the ramp lanes (the west end on even
    /// floors, the east end on odd ones) and the other end is walled.
    pub floor_solids: Vec<(u32, Solid)>,
}

/// One surface over a ramp lane: a ramp's top or a flat floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneLevel {
    /// Its height at the ramp's foot (a flat floor's everywhere), metres.
    pub base_z_m: f64,
    /// The ramp it is, if it is one.
    pub ramp: Option<u32>,
}

/// Which half of the ramp zone carries ramp `j` (from floor j to j + 1), and which way it
/// rises: a scissor pair, so the two ramps a floor meets never share a footprint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RampLane {
    /// The lane's footprint.
    pub rect: Rect,
    /// It rises towards +x (even ramps) or −x (odd ramps).
    pub rises_east: bool,
}

/// Thickness of the outer walls, metres.
pub const WALL_M: f64 = 0.3;

impl Layout {
    /// Generates the building from `p`; the same parameters give the same layout.
    pub fn generate(p: &WorldParams) -> Self {
        let [w, h] = p.size_m;
        let aw = p.aisle_width_m;
        let bd = p.bay_depth_m;
        let bw = p.bay_width_m;
        let mut rng = Rng::derive(p.seed, 1);

        // Cross aisles run the full height of the parking area at both ends.
        let x_left = WALL_M + 0.5;
        let x_right = w - WALL_M - 0.5;
        let cross_l = x_left + aw / 2.0;
        let cross_r = x_right - aw / 2.0;
        let bays_x0 = x_left + aw + 0.2;
        let n_bays = ((x_right - aw - 0.2 - bays_x0) / bw).floor().max(1.0) as usize;
        let bays_x1 = bays_x0 + n_bays as f64 * bw;

        // Along y: single row, then (aisle, double row)*, aisle, single row, top aisle.
        let mut y = WALL_M;
        let mut aisles_x = Vec::new();
        let mut bay_rows = Vec::new();
        let mut bays = Vec::new();
        let mut solids = Vec::new();
        // (row rect, aisle index it faces, +1 if the aisle is above the row)
        let mut rows: Vec<(Rect, usize, f64)> = Vec::new();
        let push_row =
            |y0: f64, aisle: usize, aisle_above: bool, rows: &mut Vec<(Rect, usize, f64)>| {
                rows.push((
                    Rect {
                        min: [bays_x0, y0],
                        max: [bays_x1, y0 + bd],
                    },
                    aisle,
                    if aisle_above { 1.0 } else { -1.0 },
                ));
            };
        push_row(y, 0, true, &mut rows);
        y += bd;
        let top_reserve = aw + 6.0 + bd; // last aisle, single row, ramp zone
        loop {
            aisles_x.push(Aisle {
                a: [cross_l, y + aw / 2.0],
                b: [cross_r, y + aw / 2.0],
                width_m: aw,
            });
            y += aw;
            let idx = aisles_x.len() - 1;
            if y + 2.0 * bd + aw + top_reserve > h - WALL_M + 1e-9 {
                // Single row facing this aisle, then the top aisle.
                push_row(y, idx, false, &mut rows);
                y += bd;
                aisles_x.push(Aisle {
                    a: [cross_l, y + aw / 2.0],
                    b: [cross_r, y + aw / 2.0],
                    width_m: aw,
                });
                y += aw;
                break;
            }
            push_row(y, idx, false, &mut rows);
            push_row(y + bd, idx + 1, true, &mut rows);
            y += 2.0 * bd;
        }
        let park_top = y;
        let ramp = Rect {
            min: [w * 0.35, park_top + 0.4],
            max: [w * 0.8, h - WALL_M - 0.3],
        };
        let aisles_y = vec![
            Aisle {
                a: [cross_l, WALL_M + aw / 2.0],
                b: [cross_l, park_top - aw / 2.0],
                width_m: aw,
            },
            Aisle {
                a: [cross_r, WALL_M + aw / 2.0],
                b: [cross_r, park_top - aw / 2.0],
                width_m: aw,
            },
        ];

        // Lift cores replace the end bays of two double rows (unique landmarks).
        let core = 4.0;
        let n_rows = rows.len();
        let lift_rows = [n_rows / 3, (2 * n_rows) / 3];
        let mut lift_boxes = Vec::new();
        for (k, &ri) in lift_rows.iter().enumerate() {
            let r = rows[ri].0;
            let (x0, x1) = if k == 0 {
                (r.min[0], r.min[0] + core)
            } else {
                (r.max[0] - core, r.max[0])
            };
            lift_boxes.push(Rect {
                min: [x0, r.min[1] + 0.5],
                max: [x1, r.max[1] - 0.5],
            });
        }

        for (row, aisle, dir) in &rows {
            bay_rows.push(*row);
            let into = if *dir > 0.0 {
                -std::f64::consts::FRAC_PI_2
            } else {
                std::f64::consts::FRAC_PI_2
            };
            for i in 0..n_bays {
                let cx = row.min[0] + (i as f64 + 0.5) * bw;
                let cy = 0.5 * (row.min[1] + row.max[1]);
                if lift_boxes
                    .iter()
                    .any(|b| cx > b.min[0] && cx < b.max[0] && cy > b.min[1] && cy < b.max[1])
                {
                    continue;
                }
                bays.push(Bay {
                    centre: [cx, cy],
                    into_rad: into,
                    aisle: *aisle,
                });
            }
            // Pillars on the aisle edge of the row, every `bays_per_pillar` bays.
            let ps = p.pillar_size_m;
            let edge_y = if *dir > 0.0 { row.max[1] } else { row.min[1] };
            let mut i = 0;
            while i <= n_bays {
                let px = row.min[0] + i as f64 * bw;
                let py = edge_y - dir * ps / 2.0;
                let inside_lift = lift_boxes.iter().any(|b| {
                    px > b.min[0] - 0.5
                        && px < b.max[0] + 0.5
                        && py > b.min[1] - 0.8
                        && py < b.max[1] + 0.8
                });
                if !inside_lift {
                    solids.push(Solid {
                        min: [px - ps / 2.0, py - ps / 2.0],
                        max: [px + ps / 2.0, py + ps / 2.0],
                        height_m: p.ceiling_m,
                        material: Material::Pillar,
                    });
                }
                i += p.bays_per_pillar;
            }
        }
        for b in &lift_boxes {
            solids.push(Solid {
                min: b.min,
                max: b.max,
                height_m: p.ceiling_m,
                material: Material::LiftCore,
            });
        }

        let ex = outer_walls(p, &aisles_x, cross_r, &ramp, &mut solids);
        let lights = aisle_lights(p, aisles_x.iter().chain(&aisles_y), &mut rng);
        let mut floor_solids = Vec::new();
        if p.floors >= 2 {
            // The ramp zone's east end wall (the last ramp wall pushed) gives way to
            // per-floor end walls; a divider splits the zone into the two lanes.
            if let Some(k) = solids.iter().rposition(|s| {
                s.material == Material::RampWall && (s.min[0] - ramp.max[0]).abs() < 1e-9
            }) {
                solids.remove(k);
            }
            let mid = 0.5 * (ramp.min[1] + ramp.max[1]);
            solids.push(Solid {
                min: [ramp.min[0], mid - 0.1],
                max: [ramp.max[0], mid + 0.1],
                height_m: p.ceiling_m,
                material: Material::RampWall,
            });
            for f in 0..p.floors {
                // Even floors meet both lanes at the west end, odd ones at the east end.
                let (x0, x1) = if f % 2 == 0 {
                    (ramp.max[0], ramp.max[0] + 0.3)
                } else {
                    (ramp.min[0] - 0.3, ramp.min[0])
                };
                floor_solids.push((
                    f,
                    Solid {
                        min: [x0, ramp.min[1] - 0.3],
                        max: [x1, h - WALL_M],
                        height_m: p.ceiling_m,
                        material: Material::RampWall,
                    },
                ));
            }
        }
        Self {
            params: p.clone(),
            aisles_x,
            aisles_y,
            bay_rows,
            bays,
            solids,
            ramp,
            exits: ex,
            lights,
            floor_solids,
        }
    }

    /// Storeys of the building (≥ 1).
    pub fn floors(&self) -> u32 {
        self.params.floors.max(1)
    }

    /// Height of floor `floor`'s surface above the ground floor's, metres.
    pub fn floor_z_m(&self, floor: u32) -> f64 {
        floor as f64 * self.params.storey_m
    }

    /// The lane of ramp `j` (from floor j to j + 1): even ramps in the zone's south half
    /// rising east, odd ones in its north half rising west, stacked two storeys apart.
    pub fn ramp_lane(&self, j: u32) -> RampLane {
        let r = self.ramp;
        let mid = 0.5 * (r.min[1] + r.max[1]);
        if j.is_multiple_of(2) {
            RampLane {
                rect: Rect {
                    min: r.min,
                    max: [r.max[0], mid - 0.1],
                },
                rises_east: true,
            }
        } else {
            // (Up to the top wall: the zone stops 0.3 m short of it on one storey.)
            RampLane {
                rect: Rect {
                    min: [r.min[0], mid + 0.1],
                    max: [r.max[0], self.params.size_m[1] - WALL_M],
                },
                rises_east: false,
            }
        }
    }

    /// How far ramp `j` has risen above floor j at x (0 at its foot, a storey at its top,
    /// clamped beyond), metres.
    pub fn ramp_rise_m(&self, j: u32, x: f64) -> f64 {
        let r = &self.ramp;
        let f = ((x - r.min[0]) / (r.max[0] - r.min[0])).clamp(0.0, 1.0);
        let f = if j.is_multiple_of(2) { f } else { 1.0 - f };
        f * self.params.storey_m
    }

    /// Whether (x, y) lies over the ramp zone of a building with ramps (≥ 2 floors).
    pub fn on_ramp(&self, x: f64, y: f64) -> bool {
        self.floors() >= 2
            && (self.ramp_lane(0).rect.contains(x, y) || self.ramp_lane(1).rect.contains(x, y))
    }

    /// The driving surfaces over lane `parity` (0: even ramps, 1: odd) at x, lowest
    /// first: its ramps' tops, the ground under the first odd ramp, and the top floor over
    /// the lane its missing ramp would take.
    pub fn lane_surfaces_m(&self, parity: u32, x: f64) -> Vec<f64> {
        self.lane_levels(parity)
            .into_iter()
            .map(|l| match l.ramp {
                Some(j) => l.base_z_m + self.ramp_rise_m(j, x),
                None => l.base_z_m,
            })
            .collect()
    }

    /// The surfaces over lane `parity`, lowest first, as [`Layout::lane_surfaces_m`]
    /// lists them: where each starts and whether it is a ramp (rising with its lane).
    pub fn lane_levels(&self, parity: u32) -> Vec<LaneLevel> {
        let s = self.params.storey_m;
        let top = self.floors() - 1;
        let mut out = Vec::new();
        if parity == 1 {
            out.push(LaneLevel {
                base_z_m: 0.0,
                ramp: None,
            });
        }
        let mut j = parity;
        while j < top {
            out.push(LaneLevel {
                base_z_m: j as f64 * s,
                ramp: Some(j),
            });
            j += 2;
        }
        if top % 2 == parity {
            out.push(LaneLevel {
                base_z_m: top as f64 * s,
                ramp: None,
            });
        }
        out
    }

    /// The driving surface at (x, y) nearest to height `z_hint` (a vehicle's last z), metres:
    /// a floor, or over a ramp lane the surface there nearest to it.
    pub fn surface_z_m(&self, x: f64, y: f64, z_hint: f64) -> f64 {
        let s = self.params.storey_m;
        let top = (self.floors() - 1) as f64;
        if self.on_ramp(x, y) {
            let parity = u32::from(!self.ramp_lane(0).rect.contains(x, y));
            self.lane_surfaces_m(parity, x)
                .into_iter()
                .min_by(|a, b| (a - z_hint).abs().total_cmp(&(b - z_hint).abs()))
                .unwrap_or(0.0)
        } else {
            (z_hint / s).round().clamp(0.0, top) * s
        }
    }

    /// The floor a vehicle at height `z_m` is on: the nearest floor (on a ramp, the one
    /// whose level it is nearer, so the floor changes halfway up).
    pub fn floor_of_z(&self, z_m: f64) -> u32 {
        ((z_m / self.params.storey_m).round().max(0.0) as u32).min(self.floors() - 1)
    }

    /// The parked cars of one day on `floor`: each floor has its own (floor 0's are
    /// [`Layout::with_cars`]'s).
    pub fn cars_on(&self, day: &DayParams, floor: u32) -> Vec<Solid> {
        let mut all = self.with_cars_seeded(floor_seed(day.seed, floor), day.occupancy);
        all.split_off(self.solids.len())
    }

    /// Which ceiling lights are on, on this day, on `floor`.
    pub fn lights_on_floor(&self, day: &DayParams, floor: u32) -> Vec<bool> {
        let mut rng = Rng::derive(floor_seed(day.seed, floor), 3);
        self.lights
            .iter()
            .map(|_| !rng.chance(day.lights_off))
            .collect()
    }

    /// The solids of one day: the building plus parked cars in a random subset of bays.
    pub fn with_cars(&self, day: &DayParams) -> Vec<Solid> {
        self.with_cars_seeded(day.seed, day.occupancy)
    }

    fn with_cars_seeded(&self, seed: u64, occupancy: f64) -> Vec<Solid> {
        const PALETTE: [[u8; 3]; 10] = [
            [200, 200, 205],
            [30, 30, 35],
            [150, 20, 25],
            [20, 50, 120],
            [110, 115, 120],
            [240, 240, 240],
            [60, 90, 60],
            [180, 140, 40],
            [90, 40, 90],
            [70, 70, 80],
        ];
        let mut rng = Rng::derive(seed, 2);
        let mut out = self.solids.clone();
        for bay in &self.bays {
            if !rng.chance(occupancy) {
                continue;
            }
            let colour = PALETTE[rng.below(PALETTE.len())];
            let (len, wid) = (rng.range(4.0, 4.8), rng.range(1.7, 1.9));
            let height = rng.range(1.4, 1.7);
            let lateral = rng.range(-0.2, 0.2);
            let depth = rng.range(-0.3, 0.2);
            let vertical = bay.into_rad.sin().abs() > 0.5; // bays are deep along y
            let [cx, cy] = bay.centre;
            let (hx, hy, ox, oy) = if vertical {
                (wid / 2.0, len / 2.0, lateral, depth)
            } else {
                (len / 2.0, wid / 2.0, depth, lateral)
            };
            out.push(Solid {
                min: [cx + ox - hx, cy + oy - hy],
                max: [cx + ox + hx, cy + oy + hy],
                height_m: height,
                material: Material::Car(colour),
            });
        }
        out
    }

    /// Ceiling lights that are on, on this day (the ground floor's).
    pub fn lights_on(&self, day: &DayParams) -> Vec<bool> {
        self.lights_on_floor(day, 0)
    }

    /// Is (x, y) on the drivable floor (inside the walls, not in a solid)?
    pub fn is_inside(&self, x: f64, y: f64) -> bool {
        let [w, h] = self.params.size_m;
        x > WALL_M && y > WALL_M && x < w - WALL_M && y < h - WALL_M
    }
}

/// The seed of a day's cars and lights on `floor`: the day's own on the ground floor, so a
/// one-storey building is what it always was.
fn floor_seed(day_seed: u64, floor: u32) -> u64 {
    if floor == 0 {
        day_seed
    } else {
        day_seed ^ (0xF100_u64 + floor as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
    }
}

/// The outer walls, split by the exits (at the ends of two aisles and one in the bottom
/// wall at the right cross aisle), with exit signs beside them, the mural and the ramp's
/// side walls; returns the exits.
fn outer_walls(
    p: &WorldParams,
    aisles_x: &[Aisle],
    cross_r: f64,
    ramp: &Rect,
    solids: &mut Vec<Solid>,
) -> Vec<Rect> {
    let [w, h] = p.size_m;
    // Outer walls with openings: exits at the ends of two aisles and one in the bottom
    // wall at the right cross aisle.
    let exits_left_aisle = aisles_x.len() / 2;
    let ex = vec![
        Rect {
            min: [0.0, aisles_x[exits_left_aisle].a[1] - 2.5],
            max: [WALL_M, aisles_x[exits_left_aisle].a[1] + 2.5],
        },
        Rect {
            min: [cross_r - 2.5, 0.0],
            max: [cross_r + 2.5, WALL_M],
        },
    ];
    let mural = (h * 0.25, h * 0.6); // part of the right wall, in y
    let wall = |min: [f64; 2], max: [f64; 2], material: Material, solids: &mut Vec<Solid>| {
        if max[0] - min[0] > 1e-6 && max[1] - min[1] > 1e-6 {
            solids.push(Solid {
                min,
                max,
                height_m: p.ceiling_m,
                material,
            });
        }
    };
    // Left wall, split by the exit; 2 m either side of it carries exit signs.
    let e = ex[0];
    wall([0.0, 0.0], [WALL_M, e.min[1] - 2.0], Material::Wall, solids);
    wall(
        [0.0, e.min[1] - 2.0],
        [WALL_M, e.min[1]],
        Material::ExitWall,
        solids,
    );
    wall(
        [0.0, e.max[1]],
        [WALL_M, e.max[1] + 2.0],
        Material::ExitWall,
        solids,
    );
    wall([0.0, e.max[1] + 2.0], [WALL_M, h], Material::Wall, solids);
    // Bottom wall, split by the second exit.
    let e = ex[1];
    wall(
        [WALL_M, 0.0],
        [e.min[0] - 2.0, WALL_M],
        Material::Wall,
        solids,
    );
    wall(
        [e.min[0] - 2.0, 0.0],
        [e.min[0], WALL_M],
        Material::ExitWall,
        solids,
    );
    wall(
        [e.max[0], 0.0],
        [e.max[0] + 2.0, WALL_M],
        Material::ExitWall,
        solids,
    );
    wall(
        [e.max[0] + 2.0, 0.0],
        [w - WALL_M, WALL_M],
        Material::Wall,
        solids,
    );
    // Right wall with the mural, top wall.
    wall([w - WALL_M, 0.0], [w, mural.0], Material::Wall, solids);
    wall(
        [w - WALL_M, mural.0],
        [w, mural.1],
        Material::MuralWall,
        solids,
    );
    wall([w - WALL_M, mural.1], [w, h], Material::Wall, solids);
    wall(
        [WALL_M, h - WALL_M],
        [w - WALL_M, h],
        Material::Wall,
        solids,
    );
    // Ramp side wall along the lane (the lane is open towards the top aisle's left end).
    wall(
        [ramp.min[0], ramp.min[1] - 0.3],
        [ramp.max[0], ramp.min[1]],
        Material::RampWall,
        solids,
    );
    wall(
        [ramp.max[0], ramp.min[1] - 0.3],
        [ramp.max[0] + 0.3, h - WALL_M],
        Material::RampWall,
        solids,
    );
    ex
}

/// Ceiling lights every `light_spacing_m` along each aisle, from a small random phase
/// per aisle (wear, not structure).
fn aisle_lights<'a>(
    p: &WorldParams,
    aisles: impl Iterator<Item = &'a Aisle>,
    rng: &mut Rng,
) -> Vec<[f64; 2]> {
    // Lights along every aisle, a small random phase per aisle (wear, not structure).
    let mut lights = Vec::new();
    for a in aisles {
        let len = ((a.b[0] - a.a[0]).powi(2) + (a.b[1] - a.a[1]).powi(2)).sqrt();
        let n = (len / p.light_spacing_m).floor() as usize;
        let phase = rng.range(0.0, 0.5);
        for k in 0..=n {
            let t = ((k as f64 + phase) * p.light_spacing_m / len).min(1.0);
            lights.push([
                a.a[0] + t * (a.b[0] - a.a[0]),
                a.a[1] + t * (a.b[1] - a.a[1]),
            ]);
        }
    }
    lights
}
