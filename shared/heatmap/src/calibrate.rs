//! Calibration of the sensor plane: the network's top-band probability is a score, not a
//! likelihood. A power and an offset, `l = (p + ε)^γ`, fitted on held-out days by maximum
//! likelihood of the true cell under the normalised plane, make `l / Σ l` the probability
//! that the vehicle is in each cell — the sensor model the filter's Bayes update assumes.

use serde::{Deserialize, Serialize};

/// `l = (p + epsilon)^exponent`, rescaled so the plane's peak is 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// γ, the power applied to the offset score.
    pub exponent: f64,
    /// ε, the offset added to the score before the power, in [0, 1].
    pub epsilon: f64,
    /// Mean log-likelihood of the true cell under the raw plane (the normalised score), nats
    /// above a uniform plane, on the calibration frames.
    pub raw_gain_nats: f64,
    /// The same gain after calibration, nats.
    pub gain_nats: f64,
    /// The dataset it was fitted on.
    pub data: String,
    /// Number of calibration frames.
    pub frames: usize,
    /// The command line that fitted it.
    pub command: String,
    /// The floor head's temperature T: p(floor) = softmax(logits / T) (models with a floor
    /// head; 1 otherwise).
    #[serde(default = "unit", skip_serializing_if = "is_unit")]
    pub floor_temperature: f64,
    /// Share of p(floor) spread evenly over the floors, in [0, 1): no floor is ruled out
    /// by one frame set.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub floor_mix: f64,
    /// Mean log-probability of the true floor after calibration, nats (floor head only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floor_log_prob: Option<f64>,
}

fn unit() -> f64 {
    1.0
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if takes a reference
fn is_unit(v: &f64) -> bool {
    *v == 1.0
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// Floor-head temperatures searched.
const TEMPERATURES: [f64; 12] = [
    0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6, 8.0, 11.0, 16.0, 23.0,
];
/// Even shares searched.
const FLOOR_MIXES: [f64; 8] = [0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5];

/// The (a, b) of the grid `xs × ys` with the highest `score`, and that score, kept at
/// `start` unless a point beats it (the first such point wins ties).
fn best_on_grid(
    xs: &[f64],
    ys: &[f64],
    start: (f64, f64, f64),
    score: impl Fn(f64, f64) -> f64,
) -> (f64, f64, f64) {
    let mut best = start;
    for &a in xs {
        for &b in ys {
            let s = score(a, b);
            if s > best.2 {
                best = (a, b, s);
            }
        }
    }
    best
}

/// Mean ln p(true floor) under `softmax(logits / t)` mixed with `mix` of the even share.
pub fn floor_log_prob(logits: &[Vec<f32>], truths: &[u32], t: f64, mix: f64) -> f64 {
    let mut total = 0.0;
    let mut n = 0usize;
    for (l, &f) in logits.iter().zip(truths) {
        let Some(&lf) = l.get(f as usize) else {
            continue;
        };
        let m = l
            .iter()
            .fold(f64::NEG_INFINITY, |a, &v| a.max(v as f64 / t));
        let z: f64 = l.iter().map(|&v| (v as f64 / t - m).exp()).sum();
        let p = (lf as f64 / t - m).exp() / z;
        total += ((1.0 - mix) * p + mix / l.len() as f64).ln();
        n += 1;
    }
    if n == 0 {
        f64::NEG_INFINITY
    } else {
        total / n as f64
    }
}

/// The (temperature, mix) that maximise [`floor_log_prob`], with the log-probabilities
/// before (T = 1, no mix) and after.
pub fn fit_floor(logits: &[Vec<f32>], truths: &[u32]) -> (f64, f64, f64, f64) {
    let raw = floor_log_prob(logits, truths, 1.0, 0.0);
    let (t, m, best) = best_on_grid(&TEMPERATURES, &FLOOR_MIXES, (1.0, 0.0, raw), |t, m| {
        floor_log_prob(logits, truths, t, m)
    });
    (t, m, raw, best)
}

/// The candidates searched (log-spaced, wide enough for over- and under-confident nets).
const EXPONENTS: [f64; 14] = [
    0.05, 0.08, 0.12, 0.17, 0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6,
];
const EPSILONS: [f64; 9] = [0.0, 1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3];

impl Calibration {
    /// Bounds a card may carry (checked on load, before use).
    pub fn validate(&self) -> Result<(), String> {
        if !(self.exponent.is_finite() && (0.01..=10.0).contains(&self.exponent)) {
            return Err(format!(
                "calibration.exponent {} not in [0.01, 10]",
                self.exponent
            ));
        }
        if !(self.epsilon.is_finite() && (0.0..=1.0).contains(&self.epsilon)) {
            return Err(format!(
                "calibration.epsilon {} not in [0, 1]",
                self.epsilon
            ));
        }
        if !(self.floor_temperature.is_finite() && (0.01..=100.0).contains(&self.floor_temperature))
        {
            return Err(format!(
                "calibration.floor_temperature {} not in [0.01, 100]",
                self.floor_temperature
            ));
        }
        if !(self.floor_mix.is_finite() && (0.0..1.0).contains(&self.floor_mix)) {
            return Err(format!(
                "calibration.floor_mix {} not in [0, 1)",
                self.floor_mix
            ));
        }
        Ok(())
    }

    /// Calibrates one plane in place: values in (0, 1], peak 1.
    pub fn apply(&self, plane: &mut [f32]) {
        apply(plane, self.exponent, self.epsilon);
    }
}

fn apply(plane: &mut [f32], exponent: f64, epsilon: f64) {
    let mut max = 0.0f32;
    for v in plane.iter_mut() {
        let p = if v.is_finite() { v.max(0.0) } else { 0.0 };
        *v = ((p as f64 + epsilon).powf(exponent)) as f32;
        max = max.max(*v);
    }
    let s = if max > 0.0 && max.is_finite() {
        1.0 / max
    } else {
        1.0
    };
    for v in plane.iter_mut() {
        *v = (*v * s).max(f32::MIN_POSITIVE);
    }
}

/// Mean over frames of ln(M² · l(true) / Σ l): nats gained over a uniform plane.
pub fn gain_nats(planes: &[Vec<f32>], true_cells: &[usize], exponent: f64, epsilon: f64) -> f64 {
    let mut total = 0.0;
    let mut n = 0usize;
    let mut buf = Vec::new();
    for (p, &c) in planes.iter().zip(true_cells) {
        if c >= p.len() {
            continue;
        }
        buf.clear();
        buf.extend_from_slice(p);
        apply(&mut buf, exponent, epsilon);
        let sum: f64 = buf.iter().map(|&v| v as f64).sum();
        total += (buf.len() as f64 * buf[c] as f64 / sum).ln();
        n += 1;
    }
    if n == 0 {
        f64::NEG_INFINITY
    } else {
        total / n as f64
    }
}

/// The (exponent, epsilon) that maximise [`gain_nats`], with the gains raw and calibrated.
pub fn fit(planes: &[Vec<f32>], true_cells: &[usize]) -> (f64, f64, f64, f64) {
    let raw = gain_nats(planes, true_cells, 1.0, 0.0);
    let (g, e, best) = best_on_grid(&EXPONENTS, &EPSILONS, (1.0, 0.0, raw), |g, e| {
        gain_nats(planes, true_cells, g, e)
    });
    (g, e, raw, best)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Planes whose peak is right half the time and elsewhere otherwise: the raw score is
    /// overconfident, and the fit must flatten it (exponent < 1 or epsilon > 0) and gain.
    #[test]
    fn flattens_an_overconfident_plane() {
        let m = 400;
        let mut planes = Vec::new();
        let mut cells = Vec::new();
        for k in 0..200usize {
            let truth = (k * 37) % m;
            let peak = if k % 2 == 0 { truth } else { (truth + 150) % m };
            let mut p = vec![1e-6f32; m];
            p[peak] = 1.0;
            planes.push(p);
            cells.push(truth);
        }
        let (g, e, raw, cal) = fit(&planes, &cells);
        assert!(cal > raw + 1.0, "raw {raw}, calibrated {cal}");
        assert!(g < 1.0 || e > 0.0, "γ {g}, ε {e}");
        // Half the frames put the truth at the peak: the best is near ln(m/2) / 2 + ….
        assert!(cal > 0.0 && cal < (m as f64).ln(), "{cal}");
        let mut p = planes[0].clone();
        apply(&mut p, g, e);
        assert!(p.iter().all(|v| *v > 0.0 && *v <= 1.0));
        assert_eq!(p.iter().cloned().fold(0.0, f32::max), 1.0);
    }

    /// Logits that name the right floor 70 % of the time with great confidence: the fit
    /// must soften them (T > 1 or a mix) and raise the true floor's log-probability.
    #[test]
    fn softens_an_overconfident_floor_head() {
        let mut logits = Vec::new();
        let mut truths = Vec::new();
        for k in 0..100u32 {
            let truth = k % 3;
            let said = if k % 10 < 7 { truth } else { (truth + 1) % 3 };
            let mut l = vec![0.0f32; 3];
            l[said as usize] = 20.0;
            logits.push(l);
            truths.push(truth);
        }
        let (t, mix, raw, cal) = fit_floor(&logits, &truths);
        assert!(t > 1.0 || mix > 0.0, "T {t}, mix {mix}");
        assert!(cal > raw + 1.0, "raw {raw}, calibrated {cal}");
        // The best possible: p = 0.7 on the said floor, ln 0.7 · 0.7 + ln 0.3… ≥ −1.
        assert!(cal > -1.0 && cal < 0.0, "{cal}");
    }
}
