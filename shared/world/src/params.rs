//! Everything that defines a car park, a day in it, and the camera: serde, with defaults,
//! so `world.toml` next to a dataset regenerates it exactly.

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// The building: fixed between days.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldParams {
    /// Seed of everything procedural in the building (landmark placement, wear).
    pub seed: u64,
    /// Level size [x, y], metres (outer wall faces).
    pub size_m: [f64; 2],
    /// Width of one parking bay, metres.
    pub bay_width_m: f64,
    /// Depth of one parking bay, metres.
    pub bay_depth_m: f64,
    /// Width of a driving aisle, metres.
    pub aisle_width_m: f64,
    /// A pillar every this many bays along a row.
    pub bays_per_pillar: usize,
    /// Side of a square pillar, metres.
    pub pillar_size_m: f64,
    /// Floor-to-ceiling height, metres (also the height of walls and pillars).
    pub ceiling_m: f64,
    /// Distance between ceiling lights along an aisle, metres.
    pub light_spacing_m: f64,
    /// Storeys on the same structural grid (1 ..= 12), joined by scissor ramps in the
    /// ramp zone along the top wall: ramp j (floor j → j + 1) in its south lane rising
    /// east for even j, in its north lane rising west for odd j. Absent in a file: 1.
    #[serde(skip_serializing_if = "is_one")]
    pub floors: u32,
    /// Floor-to-floor height, metres: the slab between storeys is `storey_m − ceiling_m`.
    #[serde(skip_serializing_if = "is_default_storey")]
    pub storey_m: f64,
}

impl Default for WorldParams {
    fn default() -> Self {
        Self {
            seed: 1,
            size_m: [80.0, 80.0],
            bay_width_m: 2.5,
            bay_depth_m: 5.0,
            aisle_width_m: 6.5,
            bays_per_pillar: 3,
            pillar_size_m: 0.6,
            ceiling_m: 2.6,
            light_spacing_m: 5.0,
            floors: 1,
            storey_m: 3.0,
        }
    }
}

// Defaults left out of `world.toml`, so a one-storey, one-camera set's file reads as it
// always did.
fn is_one(v: &u32) -> bool {
    *v == 1
}

fn is_default_storey(v: &f64) -> bool {
    *v == WorldParams::default().storey_m
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// What changes from day to day: parked cars and lighting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DayParams {
    /// Seed of the parked cars and of the lights that are off.
    pub seed: u64,
    /// Fraction of bays with a car.
    pub occupancy: f64,
    /// Overall brightness factor.
    pub light_gain: f64,
    /// Fraction of ceiling lights that are off.
    pub lights_off: f64,
    /// Colour of the light, multiplies RGB.
    pub tint: [f64; 3],
}

impl DayParams {
    /// A random day for training: parked-car occupancy, light level, tint and the share of
    /// lights off drawn from ranges wider than the test days', so a network trained on many
    /// such days cannot learn one day's cars or light. Seeds from `seed` never coincide with
    /// the small seeds of the default test days.
    pub fn random(seed: u64) -> Self {
        let mut rng = Rng::derive(seed, 0xDA7);
        Self {
            seed: 0x1000_0000 | (rng.next_u64() >> 8),
            occupancy: rng.range(0.3, 0.95),
            light_gain: rng.range(0.55, 1.35),
            lights_off: rng.range(0.0, 0.4),
            tint: [
                rng.range(0.8, 1.15),
                rng.range(0.8, 1.1),
                rng.range(0.7, 1.15),
            ],
        }
    }
}

impl Default for DayParams {
    fn default() -> Self {
        Self {
            seed: 1,
            occupancy: 0.7,
            light_gain: 1.0,
            lights_off: 0.05,
            tint: [1.0, 1.0, 1.0],
        }
    }
}

/// A pinhole camera looking forward, level, from the vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraParams {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Height of the optical centre above the floor.
    pub height_m: f64,
    /// Ahead of the vehicle's reference point (`base_link`).
    pub forward_m: f64,
    /// Standard deviation of per-pixel sensor noise, in 8-bit levels (0 = none).
    pub noise_std: f64,
    /// Beyond this distance the view is dark (car parks are dim), metres.
    pub max_range_m: f64,
    /// Camera pitch, degrees, positive up (small angles: the horizon moves in the image).
    pub pitch_deg: f64,
    /// Mounting yaw, degrees, positive to the left of the vehicle's heading (a rig's side
    /// cameras).
    #[serde(skip_serializing_if = "is_zero")]
    pub yaw_deg: f64,
    /// Left of the vehicle's centre line, metres.
    #[serde(skip_serializing_if = "is_zero")]
    pub left_m: f64,
}

impl CameraParams {
    /// This camera with its mounting jittered (height ± `height_m`, pitch ± `pitch_deg`),
    /// as a fleet of vehicles or a loaded suspension would vary it.
    pub fn jittered(&self, seed: u64, height_m: f64, pitch_deg: f64) -> Self {
        let mut rng = Rng::derive(seed, 0xCA3);
        Self {
            height_m: self.height_m + rng.range(-height_m, height_m),
            pitch_deg: self.pitch_deg + rng.range(-pitch_deg, pitch_deg),
            ..self.clone()
        }
    }
}

impl Default for CameraParams {
    fn default() -> Self {
        Self {
            width_px: 128,
            height_px: 96,
            hfov_deg: 90.0,
            height_m: 1.4,
            forward_m: 1.5,
            noise_std: 2.0,
            max_range_m: 45.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
            left_m: 0.0,
        }
    }
}

/// One camera of a rig: its name (the folder of its frames and its column in
/// `frames.csv`) and how it sees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigCamera {
    /// Name, `[a-z0-9_]`, unique in the rig.
    pub name: String,
    /// Intrinsics and mounting.
    pub camera: CameraParams,
}

impl RigCamera {
    /// The paper's rig: three front-facing cameras, `centre`, `left` and `right` (the
    /// centre first: it is `base` itself, the image a single-camera reader gets), each
    /// with `base`'s intrinsics; the side ones at the front corners, turned 55° out, so
    /// together they see ≈ 200° (their fields overlap by 35°).
    pub fn three_front(base: &CameraParams) -> Vec<RigCamera> {
        let side = |name: &str, sign: f64| RigCamera {
            name: name.into(),
            camera: CameraParams {
                yaw_deg: sign * 55.0,
                left_m: sign * 0.8,
                forward_m: base.forward_m - 0.3,
                ..base.clone()
            },
        };
        vec![
            RigCamera {
                name: "centre".into(),
                camera: base.clone(),
            },
            side("left", 1.0),
            side("right", -1.0),
        ]
    }
}
