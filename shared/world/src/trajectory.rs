//! Scripted driving: a turtle that drives straight lines and arcs, forwards and in
//! reverse, through the aisle network; a speed profile (≤ 3 m/s, slower in turns, stops
//! where the direction changes); sampling at the odometry rate.

use crate::layout::Layout;
use dmloc_geometry::wrap_angle;
use std::f64::consts::{FRAC_PI_2, PI};

/// Path resolution.
const DS_M: f64 = 0.05;
/// Comfortable longitudinal acceleration, m/s².
const ACCEL_MPS2: f64 = 0.8;
/// Lateral acceleration allowed in turns, m/s².
const LAT_ACCEL_MPS2: f64 = 0.9;

/// One point of a driven path: the vehicle pose and how it moves there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    /// x of the vehicle's reference point, map frame, metres.
    pub x_m: f64,
    /// y of the vehicle's reference point, map frame, metres.
    pub y_m: f64,
    /// Heading of the vehicle (not of the motion: reversing moves against it).
    pub yaw_rad: f64,
    /// Height of the reference point above the ground floor (a floor's level, or on a
    /// ramp between two), metres.
    pub z_m: f64,
    /// +1 forward, −1 reverse.
    pub dir: f64,
    /// Speed limit at this point, m/s.
    pub v_max: f64,
    /// Curvature of the path, 1/m.
    pub curvature: f64,
    /// Seconds standing still after this point.
    pub pause_s: f64,
}

/// A ground-truth sample of the trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time stamp, ns.
    pub stamp_ns: u64,
    /// x, map frame, metres.
    pub x_m: f64,
    /// y, map frame, metres.
    pub y_m: f64,
    /// Heading, radians.
    pub yaw_rad: f64,
    /// Height above the ground floor, metres (0 in a one-storey building).
    pub z_m: f64,
}

/// Builds a path by driving: every command continues from the current pose.
#[derive(Debug, Clone)]
pub struct Turtle {
    /// Current x, map frame, metres.
    pub x_m: f64,
    /// Current y, map frame, metres.
    pub y_m: f64,
    /// Current heading, radians.
    pub yaw_rad: f64,
    /// Height of the floor it drives on, metres (ramps set it per point: see
    /// [`RouteDriver::ramp_up`]).
    pub z_m: f64,
    /// Speed limit on forward straights, m/s (reversing and turns are slower).
    pub v_cruise: f64,
    /// The path so far, a point every 5 cm or less.
    pub points: Vec<PathPoint>,
    /// Lateral weave (amplitude m, wavelength m) added to straight segments, for varied views.
    pub weave: (f64, f64),
    travelled_m: f64,
}

impl Turtle {
    /// A turtle at (`x_m`, `y_m`) heading `yaw_rad`, cruising at `v_cruise` m/s; the path
    /// starts with that pose.
    pub fn new(x_m: f64, y_m: f64, yaw_rad: f64, v_cruise: f64) -> Self {
        let mut t = Self {
            x_m,
            y_m,
            yaw_rad,
            z_m: 0.0,
            v_cruise,
            points: Vec::new(),
            weave: (0.0, 1.0),
            travelled_m: 0.0,
        };
        t.push(1.0, 0.0, v_cruise);
        t
    }

    fn push(&mut self, dir: f64, curvature: f64, v_max: f64) {
        self.points.push(PathPoint {
            x_m: self.x_m,
            y_m: self.y_m,
            yaw_rad: self.yaw_rad,
            z_m: self.z_m,
            dir,
            v_max,
            curvature,
            pause_s: 0.0,
        });
    }

    /// Straight, `len_m` > 0; `dir` −1 reverses.
    pub fn straight(&mut self, len_m: f64, dir: f64) -> &mut Self {
        let n = (len_m / DS_M).ceil().max(1.0) as usize;
        let ds = len_m / n as f64;
        let (amp, wavelength) = self.weave;
        let v = if dir > 0.0 { self.v_cruise } else { 1.0 };
        let (s, c) = self.yaw_rad.sin_cos();
        let (bx, by) = (self.x_m, self.y_m);
        for i in 1..=n {
            let along = i as f64 * ds;
            // The weave fades in and out over each segment so it joins the next smoothly.
            let fade = ((along / len_m) * PI).sin();
            let phase = (self.travelled_m + along) / wavelength * 2.0 * PI;
            let lateral = if dir > 0.0 {
                amp * fade * phase.sin()
            } else {
                0.0
            };
            self.x_m = bx + dir * along * c - lateral * s;
            self.y_m = by + dir * along * s + lateral * c;
            self.push(dir, 0.0, v);
        }
        self.travelled_m += len_m;
        self
    }

    /// Arc of `radius_m` turning the heading by `turn_rad` (+ = counter-clockwise).
    pub fn arc(&mut self, radius_m: f64, turn_rad: f64, dir: f64) -> &mut Self {
        let len = radius_m * turn_rad.abs();
        let n = (len / DS_M).ceil().max(1.0) as usize;
        let ds = len / n as f64;
        let k = turn_rad.signum() / radius_m;
        let v = (LAT_ACCEL_MPS2 * radius_m)
            .sqrt()
            .min(if dir > 0.0 { self.v_cruise } else { 1.0 });
        for _ in 0..n {
            // Midpoint integration keeps the arc closed to rounding.
            let mid = self.yaw_rad + 0.5 * k * ds;
            self.x_m += dir * ds * mid.cos();
            self.y_m += dir * ds * mid.sin();
            self.yaw_rad += k * ds;
            self.push(dir, k, v);
        }
        self.travelled_m += len;
        self
    }

    /// Stand still for `seconds`.
    pub fn pause(&mut self, seconds: f64) -> &mut Self {
        if let Some(p) = self.points.last_mut() {
            p.pause_s += seconds;
        }
        self
    }

    /// Drive forward to where the coordinate along the current (axis-aligned) heading
    /// reaches `target` (x when heading ±x, y when heading ±y).
    pub fn forward_to(&mut self, target: f64) -> &mut Self {
        let (s, c) = self.yaw_rad.sin_cos();
        let along = if c.abs() > s.abs() {
            (target - self.x_m) * c.signum()
        } else {
            (target - self.y_m) * s.signum()
        };
        if along > 1e-6 {
            self.straight(along, 1.0);
        }
        self
    }

    /// Snap the heading to the nearest multiple of 90° (removes drift of long arcs).
    pub fn square_up(&mut self) -> &mut Self {
        self.yaw_rad = (self.yaw_rad / FRAC_PI_2).round() * FRAC_PI_2;
        self
    }
}

/// The aisle network: nodes where east–west aisles meet the two cross aisles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The left cross aisle: the west end (`a`) of an east–west aisle.
    Left,
    /// The right cross aisle: the east end (`b`) of an east–west aisle.
    Right,
}

/// Drives a car-park route given as the sequence of aisle intersections to pass, keeping to
/// the right lane (`lane_m` right of the centre line), turning with radius `turn_m` about
/// each corner.
pub struct RouteDriver<'a> {
    /// The building whose aisles the route follows.
    pub layout: &'a Layout,
    /// Drives the route; its path is the result.
    pub turtle: Turtle,
    /// How far right of an aisle's centre line the lane runs, metres.
    pub lane_m: f64,
    /// Turning radius at corners, metres.
    pub turn_m: f64,
    at: (usize, Side),
}

impl<'a> RouteDriver<'a> {
    fn node_xy(&self, n: (usize, Side)) -> (f64, f64) {
        let a = &self.layout.aisles_x[n.0];
        (if n.1 == Side::Left { a.a[0] } else { a.b[0] }, a.a[1])
    }

    /// Starts at node `start`, heading to `next`, in the right lane.
    pub fn new(
        layout: &'a Layout,
        start: (usize, Side),
        next: (usize, Side),
        v_cruise: f64,
        lane_m: f64,
    ) -> Self {
        let mut d = Self {
            layout,
            turtle: Turtle::new(0.0, 0.0, 0.0, v_cruise),
            lane_m,
            turn_m: 5.0,
            at: start,
        };
        let (x0, y0) = d.node_xy(start);
        let (x1, y1) = d.node_xy(next);
        let yaw = (y1 - y0).atan2(x1 - x0);
        let yaw = (yaw / FRAC_PI_2).round() * FRAC_PI_2;
        // Right of heading (cos, sin) is (sin, −cos).
        let (s, c) = yaw.sin_cos();
        let (x, y) = (x0 + lane_m * s, y0 - lane_m * c);
        // Start a little way into the segment so the first turn has room.
        d.turtle = Turtle::new(x + c * d.turn_m, y + s * d.turn_m, yaw, v_cruise);
        d
    }

    /// Drives along the current aisle to node `to` and turns towards `then` (or stops in the
    /// lane before the node when `then` is None).
    pub fn leg(&mut self, to: (usize, Side), then: Option<(usize, Side)>) -> &mut Self {
        let (tx, ty) = self.node_xy(to);
        let t = &mut self.turtle;
        let (s, c) = t.yaw_rad.sin_cos();
        let Some(next) = then else {
            let target = if c.abs() > s.abs() {
                tx - c.signum() * self.turn_m
            } else {
                ty - s.signum() * self.turn_m
            };
            t.forward_to(target);
            self.at = to;
            return self;
        };
        let (nx, ny) = {
            let a = &self.layout.aisles_x[next.0];
            (if next.1 == Side::Left { a.a[0] } else { a.b[0] }, a.a[1])
        };
        let out_yaw = ((ny - ty).atan2(nx - tx) / FRAC_PI_2).round() * FRAC_PI_2;
        let turn = wrap_angle(out_yaw - t.yaw_rad);
        let radius = if turn > 0.1 {
            self.turn_m + self.lane_m
        } else {
            self.turn_m - self.lane_m
        };
        // The arc starts `radius` before the node's lane line of the outgoing direction.
        let (so, co) = out_yaw.sin_cos();
        // Outgoing lane line passes through the node shifted right of out_yaw.
        let (lx, ly) = (tx + self.lane_m * so, ty - self.lane_m * co);
        let target = if c.abs() > s.abs() {
            lx - c.signum() * radius
        } else {
            ly - s.signum() * radius
        };
        t.forward_to(target);
        t.arc(radius, turn, 1.0);
        t.square_up();
        self.at = to;
        self
    }

    /// Starts the drive on `floor` instead of the ground floor.
    pub fn on_floor(&mut self, floor: u32) -> &mut Self {
        let z = self.layout.floor_z_m(floor);
        self.turtle.z_m = z;
        for p in &mut self.turtle.points {
            p.z_m = z;
        }
        self
    }

    /// Up the ramp to the next floor (see [`RouteDriver::ramp`]); on the top floor,
    /// nothing.
    pub fn ramp_up(&mut self) -> &mut Self {
        let floor = self.layout.floor_of_z(self.turtle.z_m);
        if floor + 1 >= self.layout.floors() {
            return self;
        }
        self.ramp(floor)
    }

    /// Down the ramp to the floor below (see [`RouteDriver::ramp`]); on the ground floor,
    /// nothing.
    pub fn ramp_down(&mut self) -> &mut Self {
        let floor = self.layout.floor_of_z(self.turtle.z_m);
        if floor == 0 {
            return self;
        }
        self.ramp(floor - 1)
    }

    /// Drives ramp `j` (between floors j and j + 1) from the end at the current floor's
    /// level to the other, from the top aisle back to the top aisle. Ramps whose foot or
    /// top is at the west end of the ramp zone (even floors) are driven eastwards from
    /// the westbound lane: a U-turn to the right into the ramp's lane, along it (z
    /// following the ramp), a U-turn to the right at the far end onto the other floor's
    /// top aisle, westbound again; those at the east end mirror it from the eastbound
    /// lane with left turns. Turns round first (three-point turn) if heading the other way.
    /// Does nothing for a ramp that does not exist or does not start at this floor.
    pub fn ramp(&mut self, j: u32) -> &mut Self {
        let lay = self.layout;
        let storey = lay.params.storey_m;
        let lane = lay.ramp_lane(j);
        let r = lay.ramp;
        let lane_y = 0.5 * (lane.rect.min[1] + lane.rect.max[1]);
        let z_west = j as f64 * storey + lay.ramp_rise_m(j, r.min[0]);
        let z_east = j as f64 * storey + lay.ramp_rise_m(j, r.max[0]);
        let eastwards = (self.turtle.z_m - z_west).abs() < 1e-6;
        // A ramp that does not exist, or one neither end of which is at this floor: stay.
        if j + 1 >= lay.floors() || (!eastwards && (self.turtle.z_m - z_east).abs() > 1e-6) {
            return self;
        }
        let aisle_y = lay.aisles_x[lay.aisles_x.len() - 1].a[1];
        // Right of a westward heading is north (+y), of an eastward one south.
        let (lane_back, turn, far_x, near_x) = if eastwards {
            (aisle_y + self.lane_m, -PI, r.max[0] + 4.0, r.min[0] - 6.0)
        } else {
            (aisle_y - self.lane_m, PI, r.min[0] - 6.0, r.max[0] + 4.0)
        };
        if (self.turtle.yaw_rad.cos() < 0.0) != eastwards {
            if !eastwards {
                // Heading west near the east end: room first, so the U-turn clears the wall.
                let x = self.turtle.x_m;
                self.turtle.forward_to(x - 10.0);
            }
            self.three_point_turn();
        }
        let t = &mut self.turtle;
        if eastwards {
            t.forward_to(near_x.min(t.x_m));
        } else {
            t.forward_to(near_x.max(t.x_m));
        }
        t.arc(0.5 * (lane_y - t.y_m), turn, 1.0).square_up();
        let start = t.points.len();
        t.forward_to(far_x);
        for p in &mut t.points[start..] {
            p.z_m = j as f64 * storey + lay.ramp_rise_m(j, p.x_m);
        }
        t.z_m = j as f64 * storey + lay.ramp_rise_m(j, t.x_m);
        t.arc(0.5 * (lane_y - lane_back), turn, 1.0).square_up();
        self.at = (
            lay.aisles_x.len() - 1,
            if eastwards { Side::Right } else { Side::Left },
        );
        self
    }

    /// Parks forward into `bay_centre` on the right of the current aisle, waits, reverses
    /// out the way it came and continues in the same direction. As a driver would, it
    /// first moves to the far side of the aisle so the turn-in clears the neighbours.
    pub fn park_and_leave(
        &mut self,
        bay_centre: [f64; 2],
        into_rad: f64,
        wait_s: f64,
    ) -> &mut Self {
        let aisle = self.layout.aisles_x[self.at.0];
        let half_aisle = aisle.width_m / 2.0;
        let lane = self.lane_m;
        let t = &mut self.turtle;
        let turn = wrap_angle(into_rad - t.yaw_rad);
        let far_side = half_aisle - 1.2; // left of the centre line
        let radius = half_aisle + far_side - 0.3;
        let c = t.yaw_rad.cos().signum();
        let start = bay_centre[0] - c * radius;
        // Lane change to the far side, early enough to be straight before the turn.
        t.forward_to(start - c * 12.0);
        t.lane_change(-(lane + far_side), 6.0);
        t.forward_to(start);
        t.arc(radius, turn, 1.0);
        t.square_up();
        let depth = (bay_centre[1] - t.y_m).abs() + 0.5;
        t.straight(depth, 1.0).pause(wait_s);
        t.straight(depth, -1.0);
        t.arc(radius, -turn, -1.0);
        t.square_up();
        t.pause(1.0);
        t.straight(3.0, 1.0);
        t.lane_change(lane + far_side, 6.0);
        self
    }

    /// A three-point turn in the aisle, then a lane change into the right lane of the
    /// opposite direction: the vehicle ends heading back towards the node it came from.
    pub fn three_point_turn(&mut self) -> &mut Self {
        let lane = self.lane_m;
        let aisle_y = self.layout.aisles_x[self.at.0].a[1];
        let t = &mut self.turtle;
        t.pause(1.0);
        t.arc(3.0, 1.2, 1.0).pause(1.0);
        t.arc(3.0, 0.9, -1.0).pause(1.0);
        t.arc(3.0, PI - 2.1, 1.0);
        t.square_up();
        // Right of the new heading (cos, sin) is (sin, −cos); the lane centre is `lane` there.
        let c = t.yaw_rad.cos();
        let lane_y = aisle_y + lane * (-c);
        let right_offset = (lane_y - t.y_m) * -c;
        t.straight(2.0, 1.0);
        t.lane_change(right_offset, 6.0);
        self
    }
}

impl Turtle {
    /// Moves sideways by `right_m` (negative: to the left) with two opposite arcs.
    pub fn lane_change(&mut self, right_m: f64, radius_m: f64) -> &mut Self {
        if right_m.abs() < 0.05 {
            return self;
        }
        let half = (right_m.abs() / 2.0).min(radius_m);
        let alpha = (1.0 - half / radius_m).acos();
        let sign = -right_m.signum(); // a right move starts turning clockwise
        self.arc(radius_m, sign * alpha, 1.0);
        self.arc(radius_m, -sign * alpha, 1.0);
        self.square_up()
    }
}

/// Time-parameterises a path (trapezoidal speed, stops at reversals and pauses) and samples
/// it every `period_ns`.
pub fn sample(points: &[PathPoint], period_ns: u64) -> Vec<Sample> {
    if points.is_empty() {
        return Vec::new();
    }
    let n = points.len();
    let ds: Vec<f64> = (1..n)
        .map(|i| {
            ((points[i].x_m - points[i - 1].x_m).powi(2)
                + (points[i].y_m - points[i - 1].y_m).powi(2))
            .sqrt()
        })
        .collect();
    // Speed limits, zero where the vehicle must stop.
    let mut v: Vec<f64> = points.iter().map(|p| p.v_max).collect();
    v[0] = 0.0;
    v[n - 1] = 0.0;
    for i in 1..n {
        if points[i].dir != points[i - 1].dir {
            v[i - 1] = 0.0;
        }
        if points[i - 1].pause_s > 0.0 {
            v[i - 1] = 0.0;
        }
    }
    for i in 1..n {
        v[i] = v[i].min((v[i - 1] * v[i - 1] + 2.0 * ACCEL_MPS2 * ds[i - 1]).sqrt());
    }
    for i in (0..n - 1).rev() {
        v[i] = v[i].min((v[i + 1] * v[i + 1] + 2.0 * ACCEL_MPS2 * ds[i]).sqrt());
    }
    // Time at every path point.
    let mut t = vec![0.0f64; n];
    for i in 1..n {
        let vm = 0.5 * (v[i] + v[i - 1]);
        let dt = if vm > 1e-9 {
            ds[i - 1] / vm
        } else {
            (2.0 * ds[i - 1] / ACCEL_MPS2).sqrt()
        };
        t[i] = t[i - 1] + dt + points[i - 1].pause_s;
    }
    let total_s = t[n - 1];
    let period_s = period_ns as f64 * 1e-9;
    let count = (total_s / period_s).floor() as usize + 1;
    let mut out = Vec::with_capacity(count);
    let mut j = 0usize;
    for k in 0..count {
        let tk = k as f64 * period_s;
        while j + 1 < n && t[j + 1] <= tk {
            j += 1;
        }
        let p = &points[j];
        let sample = if j + 1 < n {
            let q = &points[j + 1];
            // Standing still during a pause at point j.
            let move_start = t[j] + p.pause_s;
            let f = if tk <= move_start {
                0.0
            } else {
                ((tk - move_start) / (t[j + 1] - move_start)).clamp(0.0, 1.0)
            };
            Sample {
                stamp_ns: k as u64 * period_ns,
                x_m: p.x_m + f * (q.x_m - p.x_m),
                y_m: p.y_m + f * (q.y_m - p.y_m),
                yaw_rad: wrap_angle(p.yaw_rad + f * wrap_angle(q.yaw_rad - p.yaw_rad)),
                z_m: p.z_m + f * (q.z_m - p.z_m),
            }
        } else {
            Sample {
                stamp_ns: k as u64 * period_ns,
                x_m: p.x_m,
                y_m: p.y_m,
                yaw_rad: wrap_angle(p.yaw_rad),
                z_m: p.z_m,
            }
        };
        out.push(sample);
    }
    out
}
