//! TUM trajectory files: one pose per line, `stamp tx ty tz qx qy qz qw`, seconds and
//! metres, `#` comments. The format every SLAM evaluation tool (evo, the TUM RGB-D
//! scripts) reads, so every trajectory this project writes can be checked with them.

use crate::EvalError;
use dmloc_geometry::Pose2;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

/// One timestamped pose: position `t` in metres, orientation `q` as a unit quaternion.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TumPose {
    /// Stamp in seconds.
    pub stamp_s: f64,
    /// Position (x, y, z) in metres.
    pub t: [f64; 3],
    /// Orientation as (x, y, z, w), the order of the file.
    pub q: [f64; 4],
}

/// The largest stamp, in seconds, that u64 nanoseconds hold (about the year 2554).
pub const MAX_STAMP_S: f64 = 1.8e10;

/// Column names, for messages.
const FIELDS: [&str; 8] = ["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];

impl TumPose {
    /// The planar `pose` on the ground plane (z = 0), heading its yaw about +z.
    ///
    /// Below 2^53 ns (104 days: simulation time) the stamp is one correctly rounded
    /// division, so it prints as exactly `stamp_ns` at 9 decimals; epoch stamps keep what
    /// an `f64` can hold (about 0.2 µs).
    pub fn from_planar(stamp_ns: u64, pose: &Pose2) -> Self {
        let (s, c) = (0.5 * pose.yaw_rad).sin_cos();
        Self {
            stamp_s: ns_to_s(stamp_ns),
            t: [pose.x_m, pose.y_m, 0.0],
            q: [0.0, 0.0, s, c],
        }
    }

    /// The planar pose: the position on the ground plane and the heading about +z (the
    /// Z-Y-X Euler yaw of the orientation, in (-π, π]).
    pub fn to_planar(&self) -> Pose2 {
        Pose2::new(self.t[0], self.t[1], self.yaw_rad())
    }

    /// Heading about +z (Z-Y-X Euler yaw), in (-π, π].
    pub fn yaw_rad(&self) -> f64 {
        let [x, y, z, w] = self.q;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }

    /// The stamp in whole nanoseconds (rounded; negative stamps become 0).
    pub fn stamp_ns(&self) -> u64 {
        if self.stamp_s.is_nan() || self.stamp_s <= 0.0 {
            return 0;
        }
        // Whole seconds and fraction apart: `stamp_s * 1e9` alone would round epoch
        // stamps to multiples of 256 ns.
        let secs = self.stamp_s.trunc();
        let frac_ns = ((self.stamp_s - secs) * 1e9).round() as u64;
        (secs as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(frac_ns)
    }

    /// The same pose dropped onto the ground plane: z = 0, orientation reduced to its yaw.
    pub fn projected_to_plane(&self) -> Self {
        let (s, c) = (0.5 * self.yaw_rad()).sin_cos();
        Self {
            stamp_s: self.stamp_s,
            t: [self.t[0], self.t[1], 0.0],
            q: [0.0, 0.0, s, c],
        }
    }

    fn is_finite(&self) -> bool {
        self.stamp_s.is_finite()
            && self.t.iter().all(|v| v.is_finite())
            && self.q.iter().all(|v| v.is_finite())
    }
}

/// Seconds from nanoseconds, as exactly as an `f64` allows.
fn ns_to_s(ns: u64) -> f64 {
    if ns < 1 << 53 {
        ns as f64 / 1e9
    } else {
        (ns / 1_000_000_000) as f64 + (ns % 1_000_000_000) as f64 / 1e9
    }
}

/// The pose nearest in time to `stamp_ns` in a stamp-sorted list (`None` if empty).
pub fn nearest(poses: &[TumPose], stamp_ns: u64) -> Option<&TumPose> {
    let i = poses.partition_point(|p| p.stamp_ns() < stamp_ns);
    [i.saturating_sub(1), i.min(poses.len().saturating_sub(1))]
        .into_iter()
        .filter_map(|k| poses.get(k))
        .min_by_key(|p| p.stamp_ns().abs_diff(stamp_ns))
}

/// The largest TUM file read: a day of 50 Hz poses is about 450 MB.
pub const TUM_MAX_BYTES: u64 = 1 << 30;

/// Reads a TUM file. Blank lines and `#` comments are skipped; any other malformed line
/// is an error that names the file, the 1-based line and what is wrong with it. Only a regular file of at most
/// [`TUM_MAX_BYTES`] is read: a FIFO, a device or a directory is refused without blocking.
pub fn read_tum(path: impl AsRef<Path>) -> Result<Vec<TumPose>, EvalError> {
    let path = path.as_ref();
    let text = dmloc_config::read_limited(path, TUM_MAX_BYTES).map_err(|error| EvalError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    parse_tum(&text, &path.display().to_string())
}

/// Parses the text of a TUM file; `origin_name` (usually the path) is used in errors.
///
/// Values must be finite. Quaternions are normalised (one that is already unit to within
/// rounding is kept as written, so writing and reading again is bit-exact); a zero
/// quaternion is refused.
pub fn parse_tum(text: &str, origin_name: &str) -> Result<Vec<TumPose>, EvalError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut poses = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let err = |message: String| EvalError::Parse {
            origin: origin_name.to_string(),
            line: i + 1,
            message,
        };
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 8 {
            return Err(err(format!(
                "expected 8 values (timestamp tx ty tz qx qy qz qw), found {}",
                fields.len()
            )));
        }
        let mut v = [0.0f64; 8];
        for (k, (field, out)) in fields.iter().zip(v.iter_mut()).enumerate() {
            *out = field
                .parse::<f64>()
                .map_err(|_| err(format!("{} {field:?} is not a number", FIELDS[k])))?;
            if !out.is_finite() {
                return Err(err(format!(
                    "{} is {field}, not a finite number",
                    FIELDS[k]
                )));
            }
        }
        // Stamps become u64 nanoseconds downstream: refuse what that cannot hold rather
        // than saturate (every such pose would land on the same instant).
        if v[0] < 0.0 {
            return Err(err(format!("timestamp {} is negative", fields[0])));
        }
        if v[0] > MAX_STAMP_S {
            return Err(err(format!(
                "timestamp {} s is beyond {MAX_STAMP_S:e} s (what u64 nanoseconds hold)",
                fields[0]
            )));
        }
        let mut q = [v[4], v[5], v[6], v[7]];
        let norm2: f64 = q.iter().map(|c| c * c).sum();
        if norm2 < 1e-18 {
            return Err(err(format!(
                "quaternion ({}, {}, {}, {}) is zero and has no orientation",
                q[0], q[1], q[2], q[3]
            )));
        }
        // Renormalising a quaternion that is unit to within rounding would only move its
        // last bits; keep it so a written file reads back exactly.
        if (norm2 - 1.0).abs() > 4.0 * f64::EPSILON {
            let norm = norm2.sqrt();
            q.iter_mut().for_each(|c| *c /= norm);
        }
        poses.push(TumPose {
            stamp_s: v[0],
            t: [v[1], v[2], v[3]],
            q,
        });
    }
    Ok(poses)
}

/// The text of a TUM file for `poses`: a header comment, then one line per pose, the
/// stamp with 9 decimals (nanoseconds) and every other value with the shortest digits
/// that read back as the same `f64`.
pub fn format_tum(poses: &[TumPose]) -> Result<String, EvalError> {
    let mut out = String::with_capacity(32 + poses.len() * 120);
    out.push_str("# timestamp tx ty tz qx qy qz qw\n");
    for (index, p) in poses.iter().enumerate() {
        if !p.is_finite() {
            return Err(EvalError::NonFinitePose {
                index,
                stamp_s: p.stamp_s,
            });
        }
        // Writing to a String cannot fail.
        let _ = write!(out, "{:.9}", p.stamp_s);
        for v in p.t.iter().chain(p.q.iter()) {
            out.push(' ');
            push_shortest(&mut out, *v);
        }
        out.push('\n');
    }
    Ok(out)
}

/// Writes `poses` as a TUM file (see [`format_tum`]).
pub fn write_tum(path: impl AsRef<Path>, poses: &[TumPose]) -> Result<(), EvalError> {
    let path = path.as_ref();
    let text = format_tum(poses)?;
    let io = |error| EvalError::Io {
        path: path.to_path_buf(),
        error,
    };
    let mut file = std::fs::File::create(path).map_err(io)?;
    file.write_all(text.as_bytes()).map_err(io)?;
    file.sync_all().map_err(io)
}

/// Rust's `{}` prints the shortest digits that round-trip but never an exponent, which
/// spells 1e-300 with 300 zeros; use the exponent form for very small or large values.
fn push_shortest(out: &mut String, v: f64) {
    let a = v.abs();
    if v == 0.0 || (1e-5..1e16).contains(&a) {
        let _ = write!(out, "{v}");
    } else {
        let _ = write!(out, "{v:e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planar_round_trip() {
        for yaw in [-3.0, -1.0, 0.0, 0.5, 3.1] {
            let p = TumPose::from_planar(1_712_345_678_123_456_789, &Pose2::new(1.5, -2.0, yaw));
            let q = p.to_planar();
            let (x, y, yaw2) = (q.x_m, q.y_m, q.yaw_rad);
            assert_eq!((x, y), (1.5, -2.0));
            assert!((yaw - yaw2).abs() < 1e-12, "{yaw} {yaw2}");
        }
        let p = TumPose::from_planar(12_345_678_901, &Pose2::default());
        assert_eq!(p.stamp_ns(), 12_345_678_901);
        assert_eq!(
            format_tum(&[p])
                .unwrap()
                .lines()
                .nth(1)
                .unwrap()
                .split(' ')
                .next(),
            Some("12.345678901")
        );
        // An epoch stamp keeps what an f64 holds: 2^-22 s ≈ 0.24 µs.
        let ns = 1_712_345_678_123_456_789u64;
        let back = TumPose::from_planar(ns, &Pose2::default()).stamp_ns();
        assert!(back.abs_diff(ns) <= 120, "{back} vs {ns}");
        let before = TumPose { stamp_s: -1.0, ..p };
        assert_eq!(before.stamp_ns(), 0);
    }

    #[test]
    fn shortest_digits_round_trip() {
        for v in [
            0.0,
            -0.0,
            1.0,
            0.1,
            1.0 / 3.0,
            -6.123233995736766e-17,
            1e-300,
            12345.678,
            2.5e17,
            f64::MIN_POSITIVE,
            f64::MAX,
        ] {
            let mut s = String::new();
            push_shortest(&mut s, v);
            let back: f64 = s.parse().unwrap();
            assert_eq!(back.to_bits(), v.to_bits(), "{v} printed as {s}");
        }
    }

    #[test]
    fn parses_comments_blank_lines_and_normalises() {
        let text = "\u{feff}# header\n\n  1.0 1 2 3 0 0 0 2\n# mid\n2.5 1 2 3 0 0 1 1  \n";
        let poses = parse_tum(text, "mem").unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[0].q, [0.0, 0.0, 0.0, 1.0]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((poses[1].q[2] - h).abs() < 1e-15 && (poses[1].q[3] - h).abs() < 1e-15);
        assert_eq!(poses[1].stamp_s, 2.5);
    }

    #[test]
    fn refuses_non_finite_when_writing() {
        let mut p = TumPose::from_planar(0, &Pose2::default());
        p.t[1] = f64::NAN;
        let e = format_tum(&[TumPose::from_planar(0, &Pose2::default()), p]).unwrap_err();
        assert!(e.to_string().contains("pose 1"), "{e}");
    }
}
