//! A CPU ray-caster for the car park: per image column one 2-D ray through a uniform grid
//! of the solids (all boxes standing on the floor), per pixel the first surface its 3-D
//! ray meets — a box face, the floor or the ceiling — textured and shaded.

use crate::layout::{Layout, Material, Solid, WALL_M};
use crate::params::{CameraParams, DayParams};
use crate::rng::Rng;

const GRID_CELL_M: f64 = 0.5;

/// The floor tag of a solid that stands on every floor (walls, pillars, lift cores).
const ALL_FLOORS: u32 = u32::MAX;

/// Half the wheelbase: the vehicle's pitch on a ramp is the slope between its axles.
const HALF_WHEELBASE_M: f64 = 1.35;

/// Each floor's colour band on walls and pillars (the ground floor's is the one-storey
/// building's blue), so floors look alike but not the same.
const FLOOR_BANDS: [[f64; 3]; 6] = [
    [40.0, 80.0, 160.0],
    [40.0, 140.0, 70.0],
    [170.0, 50.0, 50.0],
    [130.0, 60.0, 160.0],
    [200.0, 120.0, 30.0],
    [30.0, 140.0, 150.0],
];

/// The solids of one day, indexed for ray casting, with that day's lights.
pub struct Scene {
    layout: Layout,
    solids: Vec<Solid>,
    /// Per solid, the floor it stands on, or `ALL_FLOORS`.
    solid_floor: Vec<u32>,
    day: DayParams,
    /// Per floor, the ceiling lights that are on.
    lights: Vec<Vec<[f64; 2]>>,
    /// Per ramp lane, its surfaces lowest first (`Layout::lane_levels`).
    lane_levels: [Vec<crate::layout::LaneLevel>; 2],
    /// Per grid cell, the range of `items` holding the solids that overlap it.
    cell_start: Vec<u32>,
    items: Vec<u32>,
    nx: usize,
    ny: usize,
}

/// What a pixel shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// The floor (or a ramp's surface).
    Floor,
    /// The edge of a slab between storeys, seen from a ramp.
    Slab,
    /// The ceiling.
    Ceiling,
    /// A face of a box of this material.
    Solid(Material),
    /// Beyond the camera's range, or level with the horizon in open space.
    Dark,
}

/// A camera placed on the vehicle, ready to cast rays.
struct Eye {
    /// Its position in the map (x, y), metres.
    o: (f64, f64),
    /// (sin, cos) of its heading: the vehicle's plus its mounting yaw.
    heading: (f64, f64),
    focal_px: f64,
    centre_px: (f64, f64),
    /// Rise per unit forward of the image centre (camera and vehicle pitch).
    pitch_rise: f64,
    /// Its height above the ground floor in a building of storeys (None: one storey,
    /// where it is the camera's own height).
    z_cam: Option<f64>,
}

impl Eye {
    /// Column `col`'s ray: its unit direction in the map and the norm that turns a row's
    /// rise per unit forward into rise per metre along the ray.
    fn column(&self, col: usize) -> ((f64, f64), f64) {
        let (sy, cy) = self.heading;
        let yl = -((col as f64 + 0.5) - self.centre_px.0) / self.focal_px;
        let norm = (1.0 + yl * yl).sqrt();
        (((cy - sy * yl) / norm, (sy + cy * yl) / norm), norm)
    }

    /// Row `row`'s rise per metre of horizontal distance (a small pitch shifts the horizon).
    fn slope(&self, row: usize, norm: f64) -> f64 {
        (-((row as f64 + 0.5) - self.centre_px.1) / self.focal_px + self.pitch_rise) / norm
    }
}

/// One hit of a column's 2-D ray with a box.
#[derive(Clone, Copy)]
struct Hit {
    dist_m: f64,
    solid: u32,
    /// Position along the face, metres (for textures).
    u_m: f64,
    /// The face is perpendicular to x (true) or y.
    x_face: bool,
    /// `u_m` grows to the viewer's left on this face (signs are drawn mirrored back).
    u_leftward: bool,
}

impl Scene {
    /// The building of `layout` with `day`'s parked cars and lights, indexed for ray casting.
    /// With several storeys each floor has its own parked cars and lights off.
    pub fn new(layout: &Layout, day: &DayParams) -> Self {
        let floors = layout.floors();
        let mut solids = layout.with_cars(day);
        let mut solid_floor: Vec<u32> = (0..solids.len())
            .map(|i| {
                if i < layout.solids.len() {
                    ALL_FLOORS
                } else {
                    0
                }
            })
            .collect();
        for f in 1..floors {
            let cars = layout.cars_on(day, f);
            solid_floor.extend(std::iter::repeat_n(f, cars.len()));
            solids.extend(cars);
        }
        for (f, s) in &layout.floor_solids {
            solids.push(*s);
            solid_floor.push(*f);
        }
        let lights = (0..floors)
            .map(|f| {
                layout
                    .lights
                    .iter()
                    .zip(layout.lights_on_floor(day, f))
                    .filter(|(_, on)| *on)
                    .map(|(l, _)| *l)
                    .collect()
            })
            .collect();
        let [w, h] = layout.params.size_m;
        let nx = (w / GRID_CELL_M).ceil() as usize + 1;
        let ny = (h / GRID_CELL_M).ceil() as usize + 1;
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (i, s) in solids.iter().enumerate() {
            let (x0, y0) = (
                (s.min[0] / GRID_CELL_M).floor() as isize,
                (s.min[1] / GRID_CELL_M).floor() as isize,
            );
            let (x1, y1) = (
                (s.max[0] / GRID_CELL_M).floor() as isize,
                (s.max[1] / GRID_CELL_M).floor() as isize,
            );
            for cy in y0.max(0)..=y1.min(ny as isize - 1) {
                for cx in x0.max(0)..=x1.min(nx as isize - 1) {
                    lists[cy as usize * nx + cx as usize].push(i as u32);
                }
            }
        }
        let mut cell_start = Vec::with_capacity(nx * ny + 1);
        let mut items = Vec::new();
        for l in &lists {
            cell_start.push(items.len() as u32);
            items.extend_from_slice(l);
        }
        cell_start.push(items.len() as u32);
        Self {
            layout: layout.clone(),
            solids,
            solid_floor,
            lane_levels: [layout.lane_levels(0), layout.lane_levels(1)],
            day: day.clone(),
            lights,
            cell_start,
            items,
            nx,
            ny,
        }
    }

    /// The building, without its cars.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Every solid of the day on every floor: the building's and the parked cars.
    pub fn solids(&self) -> &[Solid] {
        &self.solids
    }

    /// The solids that stand on `floor`: the building's and that floor's cars.
    pub fn solids_on(&self, floor: u32) -> impl Iterator<Item = &Solid> {
        self.solids
            .iter()
            .zip(&self.solid_floor)
            .filter(move |(_, f)| **f == ALL_FLOORS || **f == floor)
            .map(|(s, _)| s)
    }

    /// Does the footprint of a vehicle (a disc of `radius_m`) at (x, y) on the ground
    /// floor touch a solid?
    pub fn collides(&self, x: f64, y: f64, radius_m: f64) -> bool {
        self.collides_on(x, y, 0, radius_m)
    }

    /// [`Scene::collides`] on `floor`.
    pub fn collides_on(&self, x: f64, y: f64, floor: u32, radius_m: f64) -> bool {
        self.solids_on(floor).any(|s| {
            let dx = (s.min[0] - x).max(0.0).max(x - s.max[0]);
            let dy = (s.min[1] - y).max(0.0).max(y - s.max[1]);
            dx * dx + dy * dy < radius_m * radius_m
        })
    }

    /// The vehicle's pitch at (x, y, z) heading `yaw_rad` (the slope between its axles;
    /// 0 on a flat floor), radians, positive nose up.
    pub fn vehicle_pitch_rad(&self, x_m: f64, y_m: f64, z_m: f64, yaw_rad: f64) -> f64 {
        let (sy, cy) = yaw_rad.sin_cos();
        let (h, lay) = (HALF_WHEELBASE_M, &self.layout);
        let front = lay.surface_z_m(x_m + h * cy, y_m + h * sy, z_m);
        let rear = lay.surface_z_m(x_m - h * cy, y_m - h * sy, z_m);
        (front - rear).atan2(2.0 * h)
    }

    /// Casts one 2-D ray; returns the hits sorted by distance, up to the first full-height one.
    fn cast(&self, ox: f64, oy: f64, dx: f64, dy: f64, max_m: f64, hits: &mut Vec<Hit>) {
        hits.clear();
        let ceiling = self.layout.params.ceiling_m;
        let mut cx = (ox / GRID_CELL_M).floor() as isize;
        let mut cy = (oy / GRID_CELL_M).floor() as isize;
        let step_x = if dx > 0.0 { 1 } else { -1 };
        let step_y = if dy > 0.0 { 1 } else { -1 };
        let inv_dx = if dx.abs() > 1e-12 {
            1.0 / dx
        } else {
            f64::INFINITY.copysign(dx)
        };
        let inv_dy = if dy.abs() > 1e-12 {
            1.0 / dy
        } else {
            f64::INFINITY.copysign(dy)
        };
        let next = |c: isize, s: isize, o: f64, inv: f64| {
            let boundary = (c + if s > 0 { 1 } else { 0 }) as f64 * GRID_CELL_M;
            ((boundary - o) * inv).abs()
        };
        let mut t_x = if inv_dx.is_finite() {
            next(cx, step_x, ox, inv_dx)
        } else {
            f64::INFINITY
        };
        let mut t_y = if inv_dy.is_finite() {
            next(cy, step_y, oy, inv_dy)
        } else {
            f64::INFINITY
        };
        let dt_x = (GRID_CELL_M * inv_dx).abs();
        let dt_y = (GRID_CELL_M * inv_dy).abs();
        let mut tested: [u32; 16] = [u32::MAX; 16];
        let mut n_tested = 0usize;
        let mut t_cell = 0.0;
        let mut blocked_at = f64::INFINITY;
        while t_cell < max_m && t_cell < blocked_at {
            if cx < 0 || cy < 0 || cx >= self.nx as isize || cy >= self.ny as isize {
                break;
            }
            let cell = cy as usize * self.nx + cx as usize;
            let (a, b) = (
                self.cell_start[cell] as usize,
                self.cell_start[cell + 1] as usize,
            );
            for &si in &self.items[a..b] {
                if tested[..n_tested.min(16)].contains(&si) {
                    continue;
                }
                tested[n_tested % 16] = si;
                n_tested += 1;
                let s = &self.solids[si as usize];
                // Slab intersection of the ray with the box footprint.
                let (tx0, tx1) = ((s.min[0] - ox) * inv_dx, (s.max[0] - ox) * inv_dx);
                let (ty0, ty1) = ((s.min[1] - oy) * inv_dy, (s.max[1] - oy) * inv_dy);
                let (tx_near, tx_far) = (tx0.min(tx1), tx0.max(tx1));
                let (ty_near, ty_far) = (ty0.min(ty1), ty0.max(ty1));
                let t_near = tx_near.max(ty_near);
                let t_far = tx_far.min(ty_far);
                if t_far < t_near.max(0.0) || t_near < 0.0 {
                    continue; // missed, or the camera is inside it
                }
                let x_face = tx_near > ty_near;
                let (hx, hy) = (ox + t_near * dx, oy + t_near * dy);
                let u_m = if x_face { hy } else { hx };
                hits.push(Hit {
                    dist_m: t_near,
                    solid: si,
                    u_m,
                    x_face,
                    u_leftward: if x_face { dx > 0.0 } else { dy < 0.0 },
                });
                if s.height_m >= ceiling - 1e-9 && self.solid_floor[si as usize] == ALL_FLOORS {
                    blocked_at = blocked_at.min(t_near);
                }
            }
            if t_x < t_y {
                t_cell = t_x;
                t_x += dt_x;
                cx += step_x;
            } else {
                t_cell = t_y;
                t_y += dt_y;
                cy += step_y;
            }
        }
        hits.sort_by(|a, b| a.dist_m.total_cmp(&b.dist_m));
        if let Some(k) = hits.iter().position(|h| {
            self.solids[h.solid as usize].height_m >= ceiling - 1e-9
                && self.solid_floor[h.solid as usize] == ALL_FLOORS
        }) {
            hits.truncate(k + 1);
        }
    }

    /// Brightness from `floor`'s ceiling lights at a floor point (1 under a light).
    fn light_at(&self, floor: u32, x: f64, y: f64) -> f64 {
        let mut l = 0.0;
        // Only nearby lights matter; the list is short enough to scan per call at this size,
        // but bound it by a quick distance test.
        let lights = &self.lights[(floor as usize).min(self.lights.len() - 1)];
        for p in lights {
            let d2 = (p[0] - x).powi(2) + (p[1] - y).powi(2);
            if d2 < 64.0 {
                l += 1.0 / (1.0 + 0.25 * d2);
            }
        }
        l
    }

    /// Renders one RGB8 image (`width · height · 3` bytes, row 0 at the top) from a camera
    /// on a vehicle at `pose` (x, y, yaw) in the map. `frame_seed` draws the sensor noise.
    pub fn render(
        &self,
        cam: &CameraParams,
        x_m: f64,
        y_m: f64,
        yaw_rad: f64,
        frame_seed: u64,
        out: &mut Vec<u8>,
    ) {
        out.clear();
        out.resize(cam.width_px as usize * cam.height_px as usize * 3, 0);
        self.render_into(cam, x_m, y_m, yaw_rad, frame_seed, out);
    }

    /// [`Scene::render`] into a caller's buffer of exactly `width · height · 3` bytes (for
    /// example a sample loaned from shared memory, so the frame is written in place).
    pub fn render_into(
        &self,
        cam: &CameraParams,
        x_m: f64,
        y_m: f64,
        yaw_rad: f64,
        frame_seed: u64,
        out: &mut [u8],
    ) {
        self.render_at_into(cam, [x_m, y_m, 0.0], yaw_rad, frame_seed, out);
    }

    /// The sensor-noise seed of camera `camera` (rig order) at frame `seq`: each camera its
    /// own noise, camera 0's the single camera's. Datasets and the live source both render
    /// with it, so a live drive sees the pixels its dataset holds.
    pub fn frame_noise_seed(seq: u64, camera: usize) -> u64 {
        seq ^ ((camera as u64) << 40)
    }

    /// [`Scene::render`] from a vehicle whose reference point is at `xyz_m` (z: height
    /// above the ground floor, on a floor or a ramp; the vehicle pitches with a ramp).
    pub fn render_at(
        &self,
        cam: &CameraParams,
        xyz_m: [f64; 3],
        yaw_rad: f64,
        frame_seed: u64,
        out: &mut Vec<u8>,
    ) {
        out.clear();
        out.resize(cam.width_px as usize * cam.height_px as usize * 3, 0);
        self.render_at_into(cam, xyz_m, yaw_rad, frame_seed, out);
    }

    /// [`Scene::render_at`] into a caller's buffer of exactly `width · height · 3` bytes.
    pub fn render_at_into(
        &self,
        cam: &CameraParams,
        xyz_m: [f64; 3],
        yaw_rad: f64,
        frame_seed: u64,
        out: &mut [u8],
    ) {
        let (w, h) = (cam.width_px as usize, cam.height_px as usize);
        assert_eq!(
            out.len(),
            w * h * 3,
            "render_into needs a width × height × 3 buffer"
        );
        let eye = self.eye(cam, xyz_m, yaw_rad);
        let gain = self.day.light_gain;
        let tint = self.day.tint;
        let mut hits = Vec::with_capacity(16);
        // Floor and ceiling lighting is smooth: sample it once per (column, row) lazily.
        for col in 0..w {
            let (d, norm) = eye.column(col);
            self.cast(eye.o.0, eye.o.1, d.0, d.1, cam.max_range_m, &mut hits);
            for row in 0..h {
                let (_, _, c) = self.pixel_of(cam, &eye, &hits, eye.slope(row, norm), d);
                let i = (row * w + col) * 3;
                for k in 0..3 {
                    out[i + k] = (c[k] * gain * tint[k]).clamp(0.0, 255.0) as u8;
                }
            }
        }
        if cam.noise_std > 0.0 {
            let mut rng = Rng::derive(self.day.seed ^ 0x5EED, frame_seed);
            for v in out.iter_mut() {
                *v = (*v as f64 + cam.noise_std * rng.normal())
                    .round()
                    .clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// What one pixel sees: `slope` is its ray's rise per metre of horizontal distance,
    /// `hits` the column's box hits.
    fn pixel(
        &self,
        cam: &CameraParams,
        hits: &[Hit],
        slope: f64,
        o: (f64, f64),
        d: (f64, f64),
    ) -> (Surface, f64, [f64; 3]) {
        let ceiling = self.layout.params.ceiling_m;
        for hit in hits {
            let z = cam.height_m + slope * hit.dist_m;
            if !(0.0..=ceiling).contains(&z) {
                break; // the floor or ceiling comes first
            }
            let s = &self.solids[hit.solid as usize];
            if z <= s.height_m {
                return (
                    Surface::Solid(s.material),
                    hit.dist_m,
                    self.shade_solid(0, s, hit, z, hit.dist_m),
                );
            }
        }
        const DARK: [f64; 3] = [8.0, 8.0, 9.0];
        let (dist, floor) = if slope < 0.0 {
            (cam.height_m / -slope, true)
        } else if slope > 0.0 {
            ((ceiling - cam.height_m) / slope, false)
        } else {
            return (Surface::Dark, f64::INFINITY, DARK);
        };
        if dist > cam.max_range_m {
            return (Surface::Dark, dist, DARK);
        }
        let (x, y) = (o.0 + d.0 * dist, o.1 + d.1 * dist);
        if floor {
            (Surface::Floor, dist, self.shade_floor(0, x, y, dist))
        } else {
            (Surface::Ceiling, dist, self.shade_ceiling(0, x, y, dist))
        }
    }

    /// [`Scene::pixel`] in a building of several storeys, from a camera `z_cam` above the
    /// ground floor. The column's ray is cut where it enters and leaves the two ramp
    /// lanes; on each stretch it travels between a floor and a ceiling that are linear in
    /// the distance — flat in a storey; over a lane, the surface below it (a ramp, the
    /// ground, the top floor) and the underside of the one above — and the first of: a
    /// box face, that floor or ceiling, or the edge of a slab where it crosses into the
    /// next stretch.
    fn pixel_storeys(
        &self,
        cam: &CameraParams,
        hits: &[Hit],
        slope: f64,
        o: (f64, f64),
        d: (f64, f64),
        z_cam: f64,
    ) -> (Surface, f64, [f64; 3]) {
        const DARK: [f64; 3] = [8.0, 8.0, 9.0];
        let lay = &self.layout;
        let (storey, ceiling) = (lay.params.storey_m, lay.params.ceiling_m);
        let top = lay.floors() as i64 - 1;
        let roof = top as f64 * storey + ceiling;
        let r = lay.ramp;
        let rise_per_m = storey / (r.max[0] - r.min[0]);
        let lanes = [lay.ramp_lane(0), lay.ramp_lane(1)];
        // Ramp j's top along the ray: j·storey + ra + rb · t (its lane's rise).
        let rise = |lane: &crate::layout::RampLane| {
            if lane.rises_east {
                ((o.0 - r.min[0]) * rise_per_m, d.0 * rise_per_m)
            } else {
                ((r.max[0] - o.0) * rise_per_m, -d.0 * rise_per_m)
            }
        };
        let mut cuts = vec![0.0, cam.max_range_m];
        for lane in &lanes {
            if let Some((t_in, t_out)) = rect_interval(&lane.rect, o, d) {
                cuts.extend(
                    [t_in, t_out]
                        .into_iter()
                        .filter(|t| *t > 0.0 && *t < cam.max_range_m),
                );
            }
        }
        cuts.sort_by(f64::total_cmp);
        let z_at = |t: f64| z_cam + slope * t;
        let mut hit_k = 0usize;
        for w in cuts.windows(2) {
            let (t0, t1) = (w[0], w[1]);
            if t1 - t0 < 1e-9 {
                continue;
            }
            let tm = 0.5 * (t0 + t1);
            let (xm, ym) = (o.0 + d.0 * tm, o.1 + d.1 * tm);
            let lane = (0..2u32).find(|&p| lanes[p as usize].rect.contains(xm, ym));
            let z0 = z_at(t0);
            // Floor and ceiling over this stretch as (a, b): z = a + b · t; the floor whose
            // lights and textures apply.
            let (lo, hi, floor) = if let Some(p) = lane {
                // The lane's surfaces, lowest first (as `Layout::lane_surfaces_m`): the
                // ray is in the space over the highest one below it, up to the underside
                // of the next (or the roof).
                let (ra, rb) = rise(&lanes[p as usize]);
                let levels = &self.lane_levels[p as usize];
                // Each surface along the ray, z = a + b · t.
                let line = |i: usize| match levels[i].ramp {
                    Some(_) => (levels[i].base_z_m + ra, rb),
                    None => (levels[i].base_z_m, 0.0),
                };
                let at = |(a, b): (f64, f64)| a + b * t0;
                let below = (0..levels.len()).rposition(|i| at(line(i)) <= z0 + 1e-9);
                let Some(i) = below else {
                    let c = self.fog([105.0, 105.0, 102.0], t0);
                    return (Surface::Slab, t0, c);
                };
                let lo = line(i);
                let hi = if i + 1 < levels.len() {
                    let (a, b) = line(i + 1);
                    (a - (storey - ceiling), b)
                } else {
                    (roof, 0.0)
                };
                let f = (at(lo) / storey).round().clamp(0.0, top as f64);
                (lo, hi, f as u32)
            } else {
                let k = (z0 / storey).floor().clamp(0.0, top as f64);
                ((k * storey, 0.0), (k * storey + ceiling, 0.0), k as u32)
            };
            // A wall where the stretch begins comes before the slab behind it.
            let k0 = (z0 / storey).floor().clamp(0.0, top as f64);
            if let Some(hit) = hits.iter().find(|h| {
                let tag = self.solid_floor[h.solid as usize];
                (h.dist_m - t0).abs() < 1e-6
                    && self.solids[h.solid as usize].material == Material::RampWall
                    && (tag == ALL_FLOORS || tag == k0 as u32)
            }) && t0 > 0.0
            {
                let s = &self.solids[hit.solid as usize];
                let (z, k) = (z0, k0);
                let c = self.shade_solid(k as u32, s, hit, (z - k * storey).min(ceiling), t0);
                return (Surface::Solid(s.material), t0, c);
            }
            let (lo0, hi0) = (lo.0 + lo.1 * t0, hi.0 + hi.1 * t0);
            if t0 > 0.0 && (z0 < lo0 - 1e-6 || z0 > hi0 + 1e-6) {
                let c = self.fog([105.0, 105.0, 102.0], t0);
                return (Surface::Slab, t0, c);
            }
            // Where the ray meets this stretch's floor or ceiling.
            let meet = |(a, b): (f64, f64), down: bool| {
                let rel = slope - b;
                if (down && rel < 0.0) || (!down && rel > 0.0) {
                    ((a - z_cam) / rel).max(t0)
                } else {
                    f64::INFINITY
                }
            };
            let (t_floor, t_ceil) = (meet(lo, true), meet(hi, false));
            let t_end = t1.min(t_floor).min(t_ceil);
            while hit_k < hits.len() && hits[hit_k].dist_m < t0 {
                hit_k += 1;
            }
            for hit in hits[hit_k..].iter().take_while(|h| h.dist_m < t_end) {
                let si = hit.solid as usize;
                let s = &self.solids[si];
                let z = z_at(hit.dist_m);
                let k = (z / storey).floor().clamp(0.0, top as f64);
                let z_rel = z - k * storey;
                let tag = self.solid_floor[si];
                // The lane's long side wall stands the building's full height.
                let full = s.material == Material::RampWall && tag == ALL_FLOORS;
                let here = tag == ALL_FLOORS || tag == k as u32;
                if (full && (0.0..=roof).contains(&z)) || (here && z_rel <= s.height_m) {
                    let c = self.shade_solid(k as u32, s, hit, z_rel.min(ceiling), hit.dist_m);
                    return (Surface::Solid(s.material), hit.dist_m, c);
                }
            }
            if t_end < t1 {
                let (x, y) = (o.0 + d.0 * t_end, o.1 + d.1 * t_end);
                return if t_floor <= t_ceil {
                    (Surface::Floor, t_end, self.shade_floor(floor, x, y, t_end))
                } else {
                    (
                        Surface::Ceiling,
                        t_end,
                        self.shade_ceiling(floor, x, y, t_end),
                    )
                };
            }
        }
        (Surface::Dark, f64::INFINITY, DARK)
    }

    /// What pixel (`col`, `row`) of a camera on a vehicle at (x, y, yaw) sees, and how far.
    pub fn probe(
        &self,
        cam: &CameraParams,
        x_m: f64,
        y_m: f64,
        yaw_rad: f64,
        col: u32,
        row: u32,
    ) -> (Surface, f64) {
        self.probe_at(cam, [x_m, y_m, 0.0], yaw_rad, col, row)
    }

    /// [`Scene::probe`] from a vehicle at `xyz_m` (on any floor or ramp, pitched with it).
    pub fn probe_at(
        &self,
        cam: &CameraParams,
        xyz_m: [f64; 3],
        yaw_rad: f64,
        col: u32,
        row: u32,
    ) -> (Surface, f64) {
        let eye = self.eye(cam, xyz_m, yaw_rad);
        let (d, norm) = eye.column(col as usize);
        let mut hits = Vec::new();
        self.cast(eye.o.0, eye.o.1, d.0, d.1, cam.max_range_m, &mut hits);
        let (s, dist, _) = self.pixel_of(cam, &eye, &hits, eye.slope(row as usize, norm), d);
        (s, dist)
    }

    /// Where camera `cam` of a vehicle at `xyz_m` heading `yaw_rad` is and how it looks:
    /// its place on the vehicle (ahead, to the left), its own heading, and with storeys
    /// its height and the vehicle's pitch (a camera turned aside sees it foreshortened).
    fn eye(&self, cam: &CameraParams, xyz_m: [f64; 3], yaw_rad: f64) -> Eye {
        let [x_m, y_m, z_m] = xyz_m;
        let (sy, cy) = yaw_rad.sin_cos();
        let ox = x_m + cam.forward_m * cy - cam.left_m * sy;
        let oy = y_m + cam.forward_m * sy + cam.left_m * cy;
        let mount_yaw = cam.yaw_deg.to_radians();
        let storeys = self.layout.floors() >= 2;
        let (z_cam, pitch) = if storeys {
            let p = self.vehicle_pitch_rad(x_m, y_m, z_m, yaw_rad);
            (
                z_m + cam.forward_m * p.sin() + cam.height_m * p.cos(),
                p * mount_yaw.cos(),
            )
        } else {
            (cam.height_m, 0.0)
        };
        let (w, h) = (cam.width_px as f64, cam.height_px as f64);
        Eye {
            o: (ox, oy),
            heading: (yaw_rad + mount_yaw).sin_cos(),
            focal_px: (w / 2.0) / (cam.hfov_deg.to_radians() / 2.0).tan(),
            centre_px: (w / 2.0, h / 2.0),
            pitch_rise: (cam.pitch_deg.to_radians() + pitch).tan(),
            z_cam: storeys.then_some(z_cam),
        }
    }

    /// What one pixel of `eye` sees along the column ray `d`: one storey or several.
    fn pixel_of(
        &self,
        cam: &CameraParams,
        eye: &Eye,
        hits: &[Hit],
        slope: f64,
        d: (f64, f64),
    ) -> (Surface, f64, [f64; 3]) {
        match eye.z_cam {
            Some(z_cam) => self.pixel_storeys(cam, hits, slope, eye.o, d, z_cam),
            None => self.pixel(cam, hits, slope, eye.o, d),
        }
    }

    fn fog(&self, c: [f64; 3], d: f64) -> [f64; 3] {
        let k = (-d / 22.0).exp();
        [
            c[0] * k + 10.0 * (1.0 - k),
            c[1] * k + 10.0 * (1.0 - k),
            c[2] * k + 12.0 * (1.0 - k),
        ]
    }

    fn shade_floor(&self, floor: u32, x: f64, y: f64, d: f64) -> [f64; 3] {
        let lay = &self.layout;
        let mut c = [70.0, 70.0, 74.0]; // asphalt
        if !lay.is_inside(x, y) {
            // Through an exit: daylight outside.
            return self.fog([170.0, 175.0, 165.0], d * 0.3);
        }
        let p = &lay.params;
        // Bay lines: at bay boundaries across the row, and the back line.
        for r in &lay.bay_rows {
            if r.contains(x, y) {
                let u = (x - r.min[0]) / p.bay_width_m;
                let frac = u - u.round();
                if (frac * p.bay_width_m).abs() < 0.06 {
                    c = [215.0, 215.0, 210.0];
                }
            }
        }
        // Aisle arrows: a white arrow every 15 m along the centre of east–west aisles,
        // pointing east on even aisles and west on odd ones.
        for (k, a) in lay.aisles_x.iter().enumerate() {
            let dy = y - a.a[1];
            if dy.abs() < 0.6 {
                let s = (x - a.a[0]).rem_euclid(15.0) - 7.5; // -7.5..7.5 around an arrow
                let s = if k % 2 == 0 { s } else { -s };
                let shaft = s > -1.5 && s < 0.3 && dy.abs() < 0.12;
                let head = (0.3..1.2).contains(&s) && dy.abs() < 0.5 * (1.2 - s);
                if shaft || head {
                    c = [220.0, 220.0, 215.0];
                }
            }
        }
        // Ramp lane: yellow chevrons.
        if lay.ramp.contains(x, y) {
            let v = (x + (y - lay.ramp.min[1]).abs()).rem_euclid(3.0);
            c = if v < 0.6 {
                [200.0, 170.0, 40.0]
            } else {
                [85.0, 82.0, 80.0]
            };
        }
        let light = 0.35 + 0.9 * self.light_at(floor, x, y);
        self.fog([c[0] * light, c[1] * light, c[2] * light], d)
    }

    fn shade_ceiling(&self, floor: u32, x: f64, y: f64, d: f64) -> [f64; 3] {
        if !self.layout.is_inside(x, y) {
            return self.fog([150.0, 160.0, 175.0], d * 0.3);
        }
        for l in &self.lights[(floor as usize).min(self.lights.len() - 1)] {
            if (l[0] - x).abs() < 0.7 && (l[1] - y).abs() < 0.25 {
                return self.fog([250.0, 250.0, 240.0], d * 0.5);
            }
        }
        // Beams every 7.5 m across x give the ceiling structure.
        let beam = (x - WALL_M).rem_euclid(7.5) < 0.4;
        let base = if beam { 95.0 } else { 120.0 };
        let light = 0.5 + 0.5 * self.light_at(floor, x, y).min(1.0);
        self.fog([base * light, base * light, base * light * 1.03], d)
    }

    /// A face of `s` on `floor` at height `z` above that floor.
    fn shade_solid(&self, floor: u32, s: &Solid, hit: &Hit, z: f64, d: f64) -> [f64; 3] {
        let face = if hit.x_face { 0.95 } else { 0.8 };
        let u = hit.u_m;
        let band = FLOOR_BANDS[floor as usize % FLOOR_BANDS.len()];
        // With several storeys the signs carry the floor's number.
        let numbered = self.layout.floors() >= 2;
        // A digit's box coordinate along the face, as the viewer reads it.
        let read = |fu: f64| if hit.u_leftward { 1.0 - fu } else { fu };
        let c: [f64; 3] = match s.material {
            Material::Wall => {
                if (0.9..1.3).contains(&z) {
                    band // the level's colour band
                } else if (1.7..2.2).contains(&z) && u.rem_euclid(15.0) < 1.2 {
                    let (fu, fz) = (u.rem_euclid(15.0) / 1.2, (2.2 - z) / 0.5);
                    if numbered && digit_lit(floor + 1, (read(fu) - 0.25) / 0.5, (fz - 0.1) / 0.8) {
                        [30.0, 30.0, 60.0]
                    } else {
                        [230.0, 230.0, 230.0] // repeated level sign
                    }
                } else {
                    let panel = if u.rem_euclid(3.0) < 0.05 { 0.8 } else { 1.0 };
                    [150.0 * panel, 150.0 * panel, 145.0 * panel]
                }
            }
            Material::MuralWall => {
                let wave = ((u * 0.8).sin() * 0.5 + 0.5) * 1.2;
                if z < 0.4 + wave {
                    [230.0, 120.0, 30.0]
                } else {
                    [200.0, 60.0, 50.0]
                }
            }
            Material::ExitWall => {
                if (1.6..2.2).contains(&z) && u.rem_euclid(2.0) < 1.4 {
                    [30.0, 170.0, 70.0] // exit sign
                } else {
                    [150.0, 150.0, 145.0]
                }
            }
            Material::Pillar => {
                if z < 0.45 {
                    // Hazard stripes (diagonal).
                    if (u + z).rem_euclid(0.3) < 0.15 {
                        [220.0, 190.0, 20.0]
                    } else {
                        [25.0, 25.0, 25.0]
                    }
                } else if (1.0..1.4).contains(&z) {
                    band
                } else if (1.65..2.05).contains(&z) && (u.rem_euclid(0.6) - 0.3).abs() < 0.2 {
                    [30.0, 60.0, 200.0] // the "P" sign on every face of every pillar
                } else {
                    [185.0, 185.0, 180.0]
                }
            }
            Material::LiftCore => {
                let door = u.rem_euclid(4.0);
                if numbered && (1.3..2.2).contains(&z) && (0.2..1.1).contains(&door) {
                    // The floor's number beside the doors.
                    let (fu, fz) = ((door - 0.2) / 0.9, (2.2 - z) / 0.9);
                    if digit_lit(floor + 1, (read(fu) - 0.2) / 0.6, (fz - 0.1) / 0.8) {
                        [20.0, 20.0, 20.0]
                    } else {
                        [240.0, 240.0, 235.0]
                    }
                } else if z < 2.1 && (1.2..2.8).contains(&door) {
                    [175.0, 180.0, 190.0] // steel doors
                } else {
                    [225.0, 190.0, 40.0]
                }
            }
            Material::RampWall
                if numbered && (1.3..2.1).contains(&z) && u.rem_euclid(6.0) < 0.8 =>
            {
                // The floor's number every 6 m along the ramp's walls.
                let (fu, fz) = (u.rem_euclid(6.0) / 0.8, (2.1 - z) / 0.8);
                if digit_lit(floor + 1, (read(fu) - 0.2) / 0.6, (fz - 0.1) / 0.8) {
                    [20.0, 20.0, 20.0]
                } else {
                    [235.0, 200.0, 40.0]
                }
            }
            Material::RampWall => {
                // The ramp rises towards +x: above the slope line the wall is in shadow.
                let slope_z = ((u - self.layout.ramp.min[0])
                    / (self.layout.ramp.max[0] - self.layout.ramp.min[0]))
                    .clamp(0.0, 1.0)
                    * 2.4;
                if z < slope_z {
                    [120.0, 120.0, 118.0]
                } else {
                    [60.0, 60.0, 62.0]
                }
            }
            Material::Car(rgb) => {
                let [r, g, b] = rgb.map(|v| v as f64);
                if z < 0.35 {
                    [20.0, 20.0, 20.0] // wheels / shadow
                } else if z > s.height_m - 0.5 {
                    [r * 0.25 + 15.0, g * 0.25 + 20.0, b * 0.25 + 30.0] // glass
                } else {
                    [r, g, b]
                }
            }
        };
        let light = 0.55 + 0.5 * self.light_at(floor, hit_x(hit, s), hit_y(hit, s)).min(1.2);
        self.fog(
            [
                c[0] * face * light,
                c[1] * face * light,
                c[2] * face * light,
            ],
            d,
        )
    }
}

/// Whether the glyph of `number`'s last digit (3 × 5 cells) covers the point (`fx`, `fy`)
/// of its box, both in [0, 1) from the top left; false outside the box.
fn digit_lit(number: u32, fx: f64, fy: f64) -> bool {
    const GLYPHS: [[u8; 5]; 10] = [
        [0b111, 0b101, 0b101, 0b101, 0b111],
        [0b010, 0b110, 0b010, 0b010, 0b111],
        [0b111, 0b001, 0b111, 0b100, 0b111],
        [0b111, 0b001, 0b111, 0b001, 0b111],
        [0b101, 0b101, 0b111, 0b001, 0b001],
        [0b111, 0b100, 0b111, 0b001, 0b111],
        [0b111, 0b100, 0b111, 0b101, 0b111],
        [0b111, 0b001, 0b001, 0b001, 0b001],
        [0b111, 0b101, 0b111, 0b101, 0b111],
        [0b111, 0b101, 0b111, 0b001, 0b111],
    ];
    if !((0.0..1.0).contains(&fx) && (0.0..1.0).contains(&fy)) {
        return false;
    }
    let (col, row) = ((fx * 3.0) as usize, (fy * 5.0) as usize);
    GLYPHS[(number % 10) as usize][row] & (0b100 >> col) != 0
}

/// Where a column's 2-D ray (origin `o`, unit direction `d`) is inside `r`: the distances
/// it enters and leaves (the entry may be negative: it starts inside), or None.
fn rect_interval(r: &crate::layout::Rect, o: (f64, f64), d: (f64, f64)) -> Option<(f64, f64)> {
    let axis = |o: f64, d: f64, lo: f64, hi: f64| {
        if d.abs() < 1e-12 {
            if (lo..hi).contains(&o) {
                (f64::NEG_INFINITY, f64::INFINITY)
            } else {
                (f64::INFINITY, f64::NEG_INFINITY)
            }
        } else {
            let (a, b) = ((lo - o) / d, (hi - o) / d);
            (a.min(b), a.max(b))
        }
    };
    let (ax, bx) = axis(o.0, d.0, r.min[0], r.max[0]);
    let (ay, by) = axis(o.1, d.1, r.min[1], r.max[1]);
    let (t_in, t_out) = (ax.max(ay), bx.min(by));
    (t_in < t_out && t_out > 0.0).then_some((t_in, t_out))
}

/// Approximate floor position of a hit (its face centre line), for lighting.
fn hit_x(hit: &Hit, s: &Solid) -> f64 {
    if hit.x_face {
        0.5 * (s.min[0] + s.max[0])
    } else {
        hit.u_m
    }
}

fn hit_y(hit: &Hit, s: &Solid) -> f64 {
    if hit.x_face {
        hit.u_m
    } else {
        0.5 * (s.min[1] + s.max[1])
    }
}
