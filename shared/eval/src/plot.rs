//! PNG plots of trajectories (top view) and of errors over time.
//!
//! Rendered in memory with plotters and a font that ships with the binary (the
//! machine may have no system fonts), then encoded as PNG whatever the file's extension.

use crate::{EvalError, TumPose};
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// An sRGB colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    /// Black: the ground truth, drawn first so the estimates sit on top of it.
    pub const GROUND_TRUTH: Rgb = Rgb(0, 0, 0);

    fn color(self) -> RGBColor {
        RGBColor(self.0, self.1, self.2)
    }
}

/// Distinct colours for estimates, in order (the "tab10" set, which stays distinguishable
/// for most colour-blind readers in the first four).
pub const PALETTE: [Rgb; 8] = [
    Rgb(31, 119, 180),
    Rgb(255, 127, 14),
    Rgb(44, 160, 44),
    Rgb(214, 39, 40),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(127, 127, 127),
];

/// One trajectory to draw: (legend label, poses, colour).
pub type TrajectorySeries<'a> = (&'a str, &'a [TumPose], Rgb);

/// One error curve to draw: (legend label, (seconds, value) points, colour).
pub type ErrorSeries<'a> = (&'a str, &'a [(f64, f64)], Rgb);

const DEFAULT_SIZE: (u32, u32) = (1000, 800);
/// The largest coordinate (metres, seconds or error value) a plot takes: far beyond any
/// map or drive, and small enough that padded ranges and tick steps stay finite (plotters
/// asserts on an infinite range). Larger values are refused with an error naming them.
pub const MAX_PLOT_M: f64 = 1e9;
const MARGIN_PX: u32 = 20;
const X_LABEL_AREA_PX: u32 = 60;
const Y_LABEL_AREA_PX: u32 = 80;

/// Top view (x right, y up, equal scale on both axes) of several trajectories, 1000 × 800.
/// Each series is (legend label, poses, colour); a dot marks where each one starts.
pub fn plot_trajectories(
    path: &Path,
    series: &[TrajectorySeries<'_>],
    title: &str,
) -> Result<(), EvalError> {
    plot_trajectories_sized(path, series, title, DEFAULT_SIZE)
}

/// [`plot_trajectories`] at a chosen size in pixels.
pub fn plot_trajectories_sized(
    path: &Path,
    series: &[TrajectorySeries<'_>],
    title: &str,
    (width, height): (u32, u32),
) -> Result<(), EvalError> {
    let xy: Vec<(&str, Points, Rgb)> = series
        .iter()
        .map(|(label, poses, color)| {
            let pts = poses
                .iter()
                .map(|p| (p.t[0], p.t[1]))
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            (*label, pts, *color)
        })
        .collect();
    let bounds = Bounds::of(xy.iter().flat_map(|s| s.1.iter().copied()))
        .ok_or_else(|| plot_error(path, "no finite positions to plot"))?;
    for (label, pts, _) in &xy {
        if let Some((i, &(x, y))) = pts
            .iter()
            .enumerate()
            .find(|(_, p)| p.0.abs() > MAX_PLOT_M || p.1.abs() > MAX_PLOT_M)
        {
            return Err(plot_error(
                path,
                format!(
                    "{label}: position {i} is ({x:e}, {y:e}) m, beyond the ±{MAX_PLOT_M:e} m a plot can draw"
                ),
            ));
        }
    }
    render(path, (width, height), |root| -> DrawResult {
        let area = root.titled(title, ("sans-serif", 26))?;
        let (aw, ah) = area.dim_in_pixel();
        let plot_w = aw.saturating_sub(2 * MARGIN_PX + Y_LABEL_AREA_PX).max(1);
        let plot_h = ah.saturating_sub(2 * MARGIN_PX + X_LABEL_AREA_PX).max(1);
        let (xr, yr) = bounds
            .padded(0.05)
            .equal_aspect(plot_w as f64 / plot_h as f64);
        let mut chart = ChartBuilder::on(&area)
            .margin(MARGIN_PX)
            .x_label_area_size(X_LABEL_AREA_PX)
            .y_label_area_size(Y_LABEL_AREA_PX)
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
        let (xd, yd) = (decimals(xr.1 - xr.0), decimals(yr.1 - yr.0));
        chart
            .configure_mesh()
            .x_desc("x [m]")
            .y_desc("y [m]")
            .x_label_formatter(&|v| format!("{v:.xd$}"))
            .y_label_formatter(&|v| format!("{v:.yd$}"))
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 20))
            .light_line_style(RGBColor(243, 243, 243))
            .bold_line_style(RGBColor(205, 205, 205))
            .draw()?;
        for (label, pts, color) in &xy {
            let c = color.color();
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
                .label(*label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], c.stroke_width(3)));
            if let Some(&start) = pts.first() {
                chart.draw_series(std::iter::once(Circle::new(start, 5, c.filled())))?;
            }
        }
        legend(&mut chart)
    })
}

/// Errors over time: each series is (legend label, (seconds, value) points, colour).
pub fn plot_errors(
    path: &Path,
    series: &[ErrorSeries<'_>],
    title: &str,
    y_label: &str,
) -> Result<(), EvalError> {
    let finite = |&(t, v): &(f64, f64)| t.is_finite() && v.is_finite();
    let bounds = Bounds::of(
        series
            .iter()
            .flat_map(|s| s.1.iter().copied())
            .filter(finite),
    )
    .ok_or_else(|| plot_error(path, "no finite values to plot"))?;
    if let Some(&(t, v)) = series
        .iter()
        .flat_map(|s| s.1.iter())
        .find(|p| finite(p) && (p.0.abs() > MAX_PLOT_M || p.1.abs() > MAX_PLOT_M))
    {
        return Err(plot_error(
            path,
            format!("the point ({t:e} s, {v:e}) is beyond the ±{MAX_PLOT_M:e} a plot can draw"),
        ));
    }
    // Errors are non-negative: start the value axis at zero so sizes read truthfully.
    let y_max = if bounds.y.1 > 0.0 {
        bounds.y.1 * 1.05
    } else {
        1.0
    };
    let y_min = bounds.y.0.min(0.0);
    let (x_lo, x_hi) = if bounds.x.1 > bounds.x.0 {
        bounds.x
    } else {
        (bounds.x.0 - 0.5, bounds.x.0 + 0.5)
    };
    render(path, DEFAULT_SIZE, |root| -> DrawResult {
        let area = root.titled(title, ("sans-serif", 26))?;
        let mut chart = ChartBuilder::on(&area)
            .margin(MARGIN_PX)
            .x_label_area_size(X_LABEL_AREA_PX)
            .y_label_area_size(Y_LABEL_AREA_PX)
            .build_cartesian_2d(x_lo..x_hi, y_min..y_max)?;
        let (xd, yd) = (decimals(x_hi - x_lo), decimals(y_max - y_min));
        chart
            .configure_mesh()
            .x_desc("time [s]")
            .y_desc(y_label)
            .x_label_formatter(&|v| format!("{v:.xd$}"))
            .y_label_formatter(&|v| format!("{v:.yd$}"))
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 20))
            .light_line_style(RGBColor(243, 243, 243))
            .bold_line_style(RGBColor(205, 205, 205))
            .draw()?;
        for (label, pts, color) in series {
            let c = color.color();
            chart
                .draw_series(LineSeries::new(
                    pts.iter().copied().filter(finite),
                    c.stroke_width(2),
                ))?
                .label(*label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], c.stroke_width(3)));
        }
        legend(&mut chart)
    })
}

/// One panel of [`plot_status_errors`]: (title, per frame (seconds, error, class)).
pub type StatusSeries<'a> = (&'a str, &'a [(f64, f64, usize)]);

/// Errors over time as dots coloured by a class (e.g. the pose status), one panel per
/// series stacked vertically, with a legend of the classes (name, colour). Errors above
/// `clip` are drawn at `clip`, so one wild frame does not flatten the rest.
pub fn plot_status_errors(
    path: &Path,
    panels: &[StatusSeries<'_>],
    classes: &[(&str, Rgb)],
    y_label: &str,
    clip: f64,
) -> Result<(), EvalError> {
    if panels.is_empty() {
        return Err(plot_error(path, "no panels to plot"));
    }
    if !(clip.is_finite() && clip > 0.0) {
        return Err(plot_error(
            path,
            format!("clip {clip} must be finite and > 0"),
        ));
    }
    if let Some((title, p)) = panels.iter().find_map(|(title, pts)| {
        pts.iter()
            .find(|p| p.0.is_finite() && p.0.abs() > MAX_PLOT_M)
            .map(|p| (title, p))
    }) {
        return Err(plot_error(
            path,
            format!(
                "{title}: time {:e} s is beyond the ±{MAX_PLOT_M:e} s a plot can draw",
                p.0
            ),
        ));
    }
    let height = (300 * panels.len().min(8) as u32).clamp(300, 2400);
    render(path, (1000, height), |root| -> DrawResult {
        let areas = root.split_evenly((panels.len(), 1));
        for ((title, pts), area) in panels.iter().zip(areas) {
            let finite: Vec<(f64, f64, usize)> = pts
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect();
            let (t0, t1) = finite
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p.0), b.max(p.0))
                });
            let (t0, t1) = if t1 > t0 { (t0, t1) } else { (0.0, 1.0) };
            let mut chart = ChartBuilder::on(&area)
                .caption(*title, ("sans-serif", 20))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(t0..t1, 0.0..clip * 1.02)?;
            chart
                .configure_mesh()
                .x_desc("time [s]")
                .y_desc(y_label)
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 16))
                .light_line_style(RGBColor(243, 243, 243))
                .bold_line_style(RGBColor(205, 205, 205))
                .draw()?;
            for (k, (name, colour)) in classes.iter().enumerate() {
                let c = colour.color();
                chart
                    .draw_series(
                        finite
                            .iter()
                            .filter(|p| p.2 == k)
                            .map(|p| Circle::new((p.0, p.1.min(clip)), 2, c.filled())),
                    )?
                    .label(*name)
                    .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
            }
            legend(&mut chart)?;
        }
        Ok(())
    })
}

/// Positions of one series on the plot.
type Points = Vec<(f64, f64)>;
/// A picture's drawing area, as [`render`] hands it to its closure.
pub type Root<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawResult =
    Result<(), DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>>;

fn legend<'a, 'b: 'a>(
    chart: &mut ChartContext<
        'a,
        BitMapBackend<'b>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
) -> DrawResult {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .label_font(("sans-serif", 18))
        .draw()
}

/// Draws into an RGB buffer on a white background, then writes it as PNG (with image
/// 0.25: plotters' own encoder, and the second image crate it would bring, is not built).
/// Every plot of the project goes through here (the world's overviews too); `draw`'s
/// error ends up in the message.
pub fn render<E: std::fmt::Display>(
    path: &Path,
    (width, height): (u32, u32),
    draw: impl FnOnce(&Root<'_>) -> Result<(), E>,
) -> Result<(), EvalError> {
    ensure_font().map_err(|m| plot_error(path, m))?;
    if width < 200 || height < 150 {
        return Err(plot_error(
            path,
            format!("{width} × {height} px is too small"),
        ));
    }
    if width > 16384 || height > 16384 {
        return Err(plot_error(
            path,
            format!("{width} × {height} px is too large (at most 16384 × 16384)"),
        ));
    }
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| plot_error(path, e.to_string()))?;
        draw(&root).map_err(|e| plot_error(path, e.to_string()))?;
        root.present()
            .map_err(|e| plot_error(path, e.to_string()))?;
    }
    let file = std::fs::File::create(path).map_err(|error| EvalError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    let encoder = image::codecs::png::PngEncoder::new(std::io::BufWriter::new(file));
    image::ImageEncoder::write_image(encoder, &buf, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| plot_error(path, format!("writing PNG: {e}")))
}

/// Registers the bundled font as plotters' "sans-serif", once per process (machines
/// without system fonts still get labelled plots). Every crate that draws calls this.
pub fn ensure_font() -> Result<(), &'static str> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        )
        .is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err("the bundled font could not be loaded")
    }
}

fn plot_error(path: &Path, message: impl Into<String>) -> EvalError {
    EvalError::Plot {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Enough decimals on the tick labels for about ten ticks over `span`.
fn decimals(span: f64) -> usize {
    if !(span.is_finite() && span > 0.0) {
        return 1;
    }
    (-(span / 10.0).log10()).ceil().clamp(0.0, 6.0) as usize
}

/// The bounding box of some points.
#[derive(Clone, Copy, Debug)]
struct Bounds {
    x: (f64, f64),
    y: (f64, f64),
}

impl Bounds {
    fn of(points: impl Iterator<Item = (f64, f64)>) -> Option<Self> {
        let mut b: Option<Bounds> = None;
        for (x, y) in points {
            let nb = b.get_or_insert(Bounds {
                x: (x, x),
                y: (y, y),
            });
            nb.x = (nb.x.0.min(x), nb.x.1.max(x));
            nb.y = (nb.y.0.min(y), nb.y.1.max(y));
        }
        b
    }

    /// Grown by `frac` of the larger side on every side (at least 0.5 m, so a single
    /// point or a straight line still gets a sensible box).
    fn padded(self, frac: f64) -> Self {
        let side = (self.x.1 - self.x.0).max(self.y.1 - self.y.0);
        let pad = (side * frac).max(0.5);
        Self {
            x: (self.x.0 - pad, self.x.1 + pad),
            y: (self.y.0 - pad, self.y.1 + pad),
        }
    }

    /// Ranges with the same metres per pixel on both axes for a plot area whose width is
    /// `aspect` times its height: the short side is widened about its centre.
    fn equal_aspect(self, aspect: f64) -> ((f64, f64), (f64, f64)) {
        let (w, h) = (self.x.1 - self.x.0, self.y.1 - self.y.0);
        let (cx, cy) = (0.5 * (self.x.0 + self.x.1), 0.5 * (self.y.0 + self.y.1));
        let (w, h) = if w / h > aspect {
            (w, w / aspect)
        } else {
            (h * aspect, h)
        };
        ((cx - 0.5 * w, cx + 0.5 * w), (cy - 0.5 * h, cy + 0.5 * h))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_aspect_widens_the_short_side() {
        let b = Bounds {
            x: (0.0, 10.0),
            y: (0.0, 2.0),
        };
        let ((x0, x1), (y0, y1)) = b.equal_aspect(1.25);
        assert_eq!((x0, x1), (0.0, 10.0));
        assert!(((x1 - x0) / (y1 - y0) - 1.25).abs() < 1e-12);
        assert!(((y0 + y1) - 2.0).abs() < 1e-12, "centred on y = 1");
        assert_eq!(decimals(100.0), 0);
        assert_eq!(decimals(0.5), 2);
    }

    #[test]
    fn huge_or_nan_positions_are_refused_not_drawn() {
        let dir = std::env::temp_dir().join(format!("dmloc-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("p.png");
        let pose =
            |x: f64, y: f64| crate::TumPose::from_planar(0, &dmloc_geometry::Pose2::new(x, y, 0.0));
        for v in [1.7e308, -1.7e308, f64::MAX, 2e9] {
            let poses = [pose(0.0, 0.0), pose(v, -v)];
            let e = plot_trajectories(&png, &[("est", &poses, Rgb::GROUND_TRUTH)], "t")
                .unwrap_err()
                .to_string();
            assert!(e.contains("est: position 1") && e.contains("beyond"), "{e}");
            let pts = [(0.0, 1.0), (1.0, v.abs())];
            let e = plot_errors(&png, &[("ape", &pts, Rgb::GROUND_TRUTH)], "t", "m")
                .unwrap_err()
                .to_string();
            assert!(e.contains("beyond"), "{e}");
            let pts = [(0.0, 1.0, 0), (v, 1.0, 0)];
            let e = plot_status_errors(
                &png,
                &[("run", &pts)],
                &[("ok", Rgb::GROUND_TRUTH)],
                "m",
                5.0,
            )
            .unwrap_err()
            .to_string();
            assert!(e.contains("run: time") && e.contains("beyond"), "{e}");
        }
        let nan = [pose(f64::NAN, 0.0)];
        let e = plot_trajectories(&png, &[("est", &nan, Rgb::GROUND_TRUTH)], "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("no finite positions"), "{e}");
        let e = plot_trajectories_sized(
            &png,
            &[("est", &[pose(0.0, 0.0)], Rgb::GROUND_TRUTH)],
            "t",
            (u32::MAX, u32::MAX),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("too large"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
