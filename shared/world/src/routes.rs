//! The default set's three drives. Trajectory 1 (training) covers every aisle in both
//! directions, twice, in different lanes and with a weave, plus a parking manoeuvre;
//! trajectories 2 and 3 (testing) drive the same aisles in new orders and speeds with
//! parking, reversing and a three-point turn — 3 on another day. The validation drive
//! (`valdrive`) is a fourth order in its own lane, for tuning off the training line
//! without looking at the test drives.

use crate::layout::Layout;
use crate::render::Scene;
use crate::trajectory::{RouteDriver, Sample, Side, sample};

use Side::{Left as L, Right as R};

/// A bay on the right of an aisle driven from `from` towards `to`, free on this day, near
/// the fraction `at` of the way.
fn free_bay_on_right(
    scene: &Scene,
    floor: u32,
    aisle: usize,
    eastbound: bool,
    at: f64,
) -> Option<([f64; 2], f64)> {
    let lay = scene.layout();
    let a = &lay.aisles_x[aisle];
    let want_into = if eastbound {
        -std::f64::consts::FRAC_PI_2
    } else {
        std::f64::consts::FRAC_PI_2
    };
    let target_x = a.a[0] + at * (a.b[0] - a.a[0]);
    lay.bays
        .iter()
        .filter(|b| b.aisle == aisle && (b.into_rad - want_into).abs() < 1e-6)
        .filter(|b| {
            !scene.solids_on(floor).any(|s| {
                matches!(s.material, crate::Material::Car(_))
                    && b.centre[0] > s.min[0]
                    && b.centre[0] < s.max[0]
                    && b.centre[1] > s.min[1]
                    && b.centre[1] < s.max[1]
            })
        })
        .min_by(|p, q| {
            (p.centre[0] - target_x)
                .abs()
                .total_cmp(&(q.centre[0] - target_x).abs())
        })
        .map(|b| (b.centre, b.into_rad))
}

/// Every east–west aisle once, alternating direction, bottom to top (`up`) or top to bottom;
/// ends in the lane just before the last node. The first aisle is driven towards `first_end`.
fn serpentine(d: &mut RouteDriver<'_>, up: bool, first_east: bool) {
    let n = d.layout.aisles_x.len();
    let order: Vec<usize> = if up {
        (0..n).collect()
    } else {
        (0..n).rev().collect()
    };
    for (k, &i) in order.iter().enumerate() {
        let east = (k % 2 == 0) == first_east;
        let (start, end) = if east { (L, R) } else { (R, L) };
        if k > 0 {
            // Arriving along the cross aisle: turn into aisle i.
            d.leg((i, start), Some((i, end)));
        }
        let next = order.get(k + 1).map(|&j| (j, end));
        d.leg((i, end), next);
    }
}

/// Trajectory 1: serpentine up and down twice (each aisle both ways, twice), with
/// different lanes and a weave on the second pass, and one parking manoeuvre.
pub fn training(scene: &Scene, period_ns: u64) -> Vec<Sample> {
    let lay: &Layout = scene.layout();
    if lay.floors() >= 2 {
        return training_storeys(scene, period_ns, false);
    }
    let n = lay.aisles_x.len();
    // With an odd number of aisles the up pass ends eastbound on the top aisle; a three-point
    // turn there starts the down pass westbound, so every aisle is driven both ways.
    let top_east = n % 2 == 1;
    let mut d = RouteDriver::new(lay, (0, L), (0, R), 2.6, 1.3);
    serpentine(&mut d, true, true);
    d.three_point_turn();
    serpentine(&mut d, false, !top_east);
    d.three_point_turn();
    // Second round: near the centre of the aisle, weaving ±0.8 m, slower, with a stop in a bay.
    d.lane_m = 0.2;
    d.turtle.weave = (0.8, 23.0);
    d.turtle.v_cruise = 2.2;
    if let Some((bay, into)) = free_bay_on_right(scene, 0, 0, true, 0.3) {
        d.park_and_leave(bay, into, 3.0);
    }
    serpentine(&mut d, true, true);
    d.three_point_turn();
    serpentine(&mut d, false, !top_east);
    sample(&d.turtle.points, period_ns)
}

/// Trajectory 1 with a lap round each floor's outer aisles: in a building of several
/// storeys every cross aisle is then driven end to end, both ways on some floor (without,
/// half of each is never driven); one storey: [`training`] as it is.
pub fn training_with_laps(scene: &Scene, period_ns: u64) -> Vec<Sample> {
    if scene.layout().floors() >= 2 {
        training_storeys(scene, period_ns, true)
    } else {
        training(scene, period_ns)
    }
}

/// Trajectory 2: a new order at other speeds — the outer loop, then the middle aisles,
/// parking on the way and reversing out.
pub fn test_a(scene: &Scene, period_ns: u64) -> Vec<Sample> {
    let lay = scene.layout();
    if lay.floors() >= 2 {
        return test_a_storeys(scene, period_ns);
    }
    let top = lay.aisles_x.len() - 1;
    let mut d = RouteDriver::new(lay, (0, R), (0, L), 2.9, 1.0);
    // Along the bottom aisle westwards, up the left cross aisle to the top, east.
    d.leg((0, L), Some((top, L)));
    d.leg((top, L), Some((top, R)));
    d.leg((top, R), Some((2, R)));
    if let Some((bay, into)) = free_bay_on_right(scene, 0, 2, false, 0.5) {
        d.leg((2, R), Some((2, L)));
        d.park_and_leave(bay, into, 4.0);
    } else {
        d.leg((2, R), Some((2, L)));
    }
    d.turtle.v_cruise = 2.0;
    d.leg((2, L), Some((1, L)));
    d.leg((1, L), Some((1, R)));
    d.leg((1, R), Some((3, R)));
    d.leg((3, R), Some((3, L)));
    d.leg((3, L), None);
    sample(&d.turtle.points, period_ns)
}

/// Trajectory 3 ("another day"): a three-point turn halfway along an aisle and a route
/// that visits the aisles in yet another order.
pub fn test_b(scene: &Scene, period_ns: u64) -> Vec<Sample> {
    let lay = scene.layout();
    if lay.floors() >= 2 {
        return test_b_storeys(scene, period_ns);
    }
    let top = lay.aisles_x.len() - 1;
    let mut d = RouteDriver::new(lay, (1, L), (1, R), 2.4, 1.3);
    // East along aisle 1, stop halfway, turn round, back west.
    turn_mid_aisle(&mut d, 1);
    d.leg((1, L), Some((3, L)));
    d.leg((3, L), Some((3, R)));
    d.leg((3, R), Some((top, R)));
    d.leg((top, R), Some((top, L)));
    d.leg((top, L), Some((0, L)));
    d.leg((0, L), Some((0, R)));
    d.leg((0, R), Some((2, R)));
    d.leg((2, R), Some((2, L)));
    d.leg((2, L), None);
    sample(&d.turtle.points, period_ns)
}

/// Drives on along aisle `i` to its middle and turns round there (a three-point turn).
fn turn_mid_aisle(d: &mut RouteDriver<'_>, i: usize) {
    let a = &d.layout.aisles_x[i];
    d.turtle.forward_to(0.5 * (a.a[0] + a.b[0]));
    d.three_point_turn();
}

/// Turns round (a three-point turn) unless the vehicle already heads east (`east`) or west.
fn face(d: &mut RouteDriver<'_>, east: bool) {
    if (d.turtle.yaw_rad.cos() > 0.0) != east {
        d.three_point_turn();
    }
}

/// Round the floor's outer aisles from the top aisle and back to it, both cross aisles
/// end to end: clockwise (east along the top aisle, down the east cross aisle, west along
/// aisle 0, up the west one) or counter-clockwise. A serpentine's two passes over a floor
/// turn from aisle to aisle at the same ends, so without a lap half of each cross aisle is
/// never driven, and a drive along it sees views no training frame had. Ends on the top
/// aisle's east end (counter-clockwise westbound, clockwise eastbound).
fn perimeter_lap(d: &mut RouteDriver<'_>, clockwise: bool) {
    let top = d.layout.aisles_x.len() - 1;
    let (near, far) = if clockwise { (R, L) } else { (L, R) };
    face(d, clockwise);
    d.leg((top, near), Some((0, near)));
    d.leg((0, near), Some((0, far)));
    d.leg((0, far), Some((top, far)));
    d.leg((top, far), Some((top, near)));
    if clockwise {
        // Back to the top aisle's east end, where a serpentine up ends and the ramp's
        // approach expects the vehicle.
        d.leg((top, R), None);
    }
}

/// Every aisle of the current floor both ways, arriving westbound on the top aisle:
/// top to bottom, a three-point turn, bottom to top; ends on the top aisle.
fn cover_floor(d: &mut RouteDriver<'_>) {
    serpentine(d, false, false);
    d.three_point_turn();
    serpentine(d, true, true);
}

/// Trajectory 1 in a building of several storeys: the ground floor bottom to top, then up
/// the ramp floor by floor, each floor covered both ways (every other one near the aisle
/// centre with a weave), down the ramps to the ground floor and its aisles the other way,
/// with a parking stop. Every floor is seen in both directions, every ramp driven up and
/// down. With `laps`, a lap round the outer aisles after the ground floor's first pass
/// (clockwise), after each floor above (counter-clockwise on odd floors, clockwise on even
/// ones) and before the ground floor's last pass (counter-clockwise).
fn training_storeys(scene: &Scene, period_ns: u64, laps: bool) -> Vec<Sample> {
    let lay = scene.layout();
    let floors = lay.floors();
    let mut d = RouteDriver::new(lay, (0, L), (0, R), 2.6, 1.3);
    serpentine(&mut d, true, true);
    if laps {
        perimeter_lap(&mut d, true);
    }
    for f in 1..floors {
        d.ramp_up();
        face(&mut d, false);
        if f % 2 == 1 {
            (d.lane_m, d.turtle.weave, d.turtle.v_cruise) = (0.2, (0.8, 23.0), 2.2);
        }
        cover_floor(&mut d);
        // (The next ramp's U-turn starts from whichever lane the floor ended in.)
        (d.lane_m, d.turtle.weave, d.turtle.v_cruise) = (1.3, (0.0, 1.0), 2.6);
        if laps {
            perimeter_lap(&mut d, f % 2 == 0);
        }
    }
    for _ in 1..floors {
        d.ramp_down();
    }
    if laps {
        perimeter_lap(&mut d, false);
    }
    face(&mut d, false);
    serpentine(&mut d, false, false);
    d.three_point_turn();
    if let Some((bay, into)) = free_bay_on_right(scene, 0, 0, true, 0.3) {
        d.park_and_leave(bay, into, 3.0);
    }
    d.leg((0, R), None);
    sample(&d.turtle.points, period_ns)
}

/// Trajectory 2 with storeys: starts on floor 1, down to the ground floor, parks, up two
/// floors, ends on floor 2 (floors 1 → 0 → 1 → 2).
fn test_a_storeys(scene: &Scene, period_ns: u64) -> Vec<Sample> {
    let lay = scene.layout();
    let top = lay.aisles_x.len() - 1;
    let mut d = RouteDriver::new(lay, (0, R), (0, L), 2.9, 1.0);
    d.on_floor(1);
    d.leg((0, L), Some((top, L)));
    d.leg((top, L), Some((top, R)));
    d.ramp_down();
    d.leg((top, R), Some((2, R)));
    d.leg((2, R), Some((2, L)));
    if let Some((bay, into)) = free_bay_on_right(scene, 0, 2, false, 0.5) {
        d.park_and_leave(bay, into, 4.0);
    }
    d.turtle.v_cruise = 2.0;
    d.leg((2, L), Some((1, L)));
    d.leg((1, L), Some((1, R)));
    d.leg((1, R), Some((top, R)));
    d.leg((top, R), Some((top, L)));
    d.ramp_up();
    if lay.floors() >= 3 {
        d.ramp_up();
    }
    face(&mut d, false);
    d.leg((top, L), Some((3.min(top), L)));
    d.leg((3.min(top), L), Some((3.min(top), R)));
    d.leg((3.min(top), R), Some((1, R)));
    d.leg((1, R), Some((1, L)));
    d.leg((1, L), None);
    sample(&d.turtle.points, period_ns)
}

/// Trajectory 3 with storeys: starts on the top floor with a three-point turn mid-aisle,
/// down every ramp to the ground floor, then up one (floors 2 → 1 → 0 → 1).
fn test_b_storeys(scene: &Scene, period_ns: u64) -> Vec<Sample> {
    let lay = scene.layout();
    let top = lay.aisles_x.len() - 1;
    let mut d = RouteDriver::new(lay, (1, L), (1, R), 2.4, 1.3);
    d.on_floor(lay.floors() - 1);
    turn_mid_aisle(&mut d, 1);
    d.leg((1, L), Some((3.min(top), L)));
    d.leg((3.min(top), L), Some((3.min(top), R)));
    d.leg((3.min(top), R), Some((top, R)));
    d.leg((top, R), Some((top, L)));
    for _ in 1..lay.floors() {
        d.ramp_down();
    }
    face(&mut d, true);
    d.leg((top, R), Some((0, R)));
    d.leg((0, R), Some((0, L)));
    d.leg((0, L), Some((2, L)));
    d.leg((2, L), Some((2, R)));
    d.leg((2, R), Some((top, R)));
    d.leg((top, R), Some((top, L)));
    d.ramp_up();
    face(&mut d, false);
    d.leg((top, L), Some((2, L)));
    d.leg((2, L), Some((2, R)));
    d.leg((2, R), Some((0, R)));
    d.leg((0, R), None);
    sample(&d.turtle.points, period_ns)
}

/// The validation drive: aisles in a fourth order (neither the training serpentine nor
/// either test drive), 0.7 m right of the aisle's centre line (the training drive keeps
/// 1.3 and 0.2 m, the tests 1.0 and 1.3 m), at 2.3 m/s, with a three-point turn. With
/// storeys it climbs floor by floor to the top and comes back down one (floors
/// 0 → 1 → 2 → 1 in three storeys). So thresholds and calibration can be chosen on a
/// drive off the training line, as the test drives are, without using them.
pub fn validation(scene: &Scene, period_ns: u64) -> Vec<Sample> {
    let lay = scene.layout();
    let top = lay.aisles_x.len() - 1;
    let mid = top / 2;
    let mut d = RouteDriver::new(lay, (mid, R), (mid, L), 2.3, 0.7);
    // The middle aisle west, the bottom one east, up the right cross aisle, the top west.
    d.leg((mid, L), Some((0, L)));
    d.leg((0, L), Some((0, R)));
    d.leg((0, R), Some((top, R)));
    d.leg((top, R), Some((top, L)));
    if lay.floors() < 2 {
        d.leg((top, L), Some((1, L)));
        d.leg((1, L), Some((1, R)));
        turn_mid_aisle(&mut d, 1);
        d.leg((1, L), Some((top, L)));
        d.leg((top, L), Some((top, R)));
        d.leg((top, R), None);
        return sample(&d.turtle.points, period_ns);
    }
    for _ in 1..lay.floors() {
        d.ramp_up();
        face(&mut d, false);
        // Each floor on the way up: down the left cross aisle to aisle 1, east, back up.
        d.leg((top, L), Some((1.min(top), L)));
        d.leg((1.min(top), L), Some((1.min(top), R)));
        d.leg((1.min(top), R), Some((top, R)));
        d.leg((top, R), Some((top, L)));
    }
    d.ramp_down();
    face(&mut d, true);
    d.leg((top, R), Some((mid, R)));
    d.leg((mid, R), Some((mid, L)));
    turn_mid_aisle(&mut d, mid);
    d.leg((mid, R), Some((0, R)));
    d.leg((0, R), Some((0, L)));
    d.leg((0, L), None);
    sample(&d.turtle.points, period_ns)
}
