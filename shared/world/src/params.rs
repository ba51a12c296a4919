//! Everything that defines a car park, a day in it, and the camera: serde, with defaults,
//! so `world.toml` next to a dataset regenerates it exactly.

use serde::{Deserialize, Serialize};

/// The building: fixed between days.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldParams {
    /// Seed of everything procedural in the building (landmark placement, wear).
    pub seed: u64,
    /// Level size [x, y], metres (outer wall faces).
    pub size_m: [f64; 2],
    pub bay_width_m: f64,
    pub bay_depth_m: f64,
    pub aisle_width_m: f64,
    /// A pillar every this many bays along a row.
    pub bays_per_pillar: usize,
    pub pillar_size_m: f64,
    pub ceiling_m: f64,
    pub light_spacing_m: f64,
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
        }
    }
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
    pub width_px: u32,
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
        }
    }
}
