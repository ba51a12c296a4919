//! Pictures of a data set: the map overview with the trajectories drawn on it, and a
//! contact sheet of sample frames.

use crate::WorldError;
use crate::layout::{Layout, Material, Solid};
use crate::trajectory::Sample;
use plotters::prelude::*;
use std::path::Path;

fn material_colour(m: &Material) -> RGBColor {
    match m {
        Material::Wall => RGBColor(110, 110, 110),
        Material::MuralWall => RGBColor(220, 90, 40),
        Material::ExitWall => RGBColor(40, 170, 70),
        Material::Pillar => RGBColor(60, 60, 160),
        Material::LiftCore => RGBColor(220, 180, 30),
        Material::RampWall => RGBColor(140, 120, 90),
        Material::Car([r, g, b]) => RGBColor(*r / 2 + 100, *g / 2 + 100, *b / 2 + 100),
    }
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> WorldError {
    WorldError::File {
        path: path.display().to_string(),
        message: format!("drawing: {e}"),
    }
}

/// Top view of the level (with one day's cars) and the trajectories over it.
pub fn overview(
    path: &Path,
    layout: &Layout,
    solids: &[Solid],
    trajectories: &[(&str, &[Sample])],
) -> Result<(), WorldError> {
    let all: Vec<Drawn<'_>> = trajectories
        .iter()
        .map(|(n, s)| (*n, vec![s.iter().map(|s| (s.x_m, s.y_m)).collect()], true))
        .collect();
    render(path, (1000, 1040), |root| {
        panel(
            path,
            root,
            layout,
            solids,
            &all,
            "dmloc car park: level overview and trajectories",
        )
    })
}

/// Draws through dmloc-eval's [`dmloc_eval::plot::render`] and names the file once: the
/// panels' own errors already carry `path`, so only their message travels through it,
/// and its errors come back as this crate's, not wrapped in one.
fn render(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&dmloc_eval::plot::Root<'_>) -> Result<(), WorldError>,
) -> Result<(), WorldError> {
    let file = |message: String| WorldError::File {
        path: path.display().to_string(),
        message,
    };
    dmloc_eval::plot::render(path, size, |root| {
        draw(root).map_err(|e| match e {
            WorldError::File { message, .. } => message,
            other => other.to_string(),
        })
    })
    .map_err(|e| match e {
        dmloc_eval::EvalError::Plot { message, .. } => file(message),
        dmloc_eval::EvalError::Io { error, .. } => file(error.to_string()),
        other => plot_err(path, other),
    })
}

/// Top views of every floor of a building of several storeys, side by side: each floor
/// with its own parked cars (`solids_per_floor`) and the stretches of the trajectories
/// driven on it (a vehicle on a ramp counts on the floor it is nearer).
pub fn storeys_overview(
    path: &Path,
    layout: &Layout,
    solids_per_floor: &[Vec<Solid>],
    trajectories: &[(&str, &[Sample])],
) -> Result<(), WorldError> {
    let floors = solids_per_floor.len().max(1);
    render(path, (640 * floors as u32, 680), |root| {
        storeys_panels(path, root, layout, floors, solids_per_floor, trajectories)
    })
}

/// [`storeys_overview`]'s panels, one per floor, side by side in `root`.
fn storeys_panels(
    path: &Path,
    root: &dmloc_eval::plot::Root<'_>,
    layout: &Layout,
    floors: usize,
    solids_per_floor: &[Vec<Solid>],
    trajectories: &[(&str, &[Sample])],
) -> Result<(), WorldError> {
    let panels = root.split_evenly((1, floors));
    for (f, (area, solids)) in panels.iter().zip(solids_per_floor).enumerate() {
        let on_floor: Vec<Drawn<'_>> = trajectories
            .iter()
            .map(|(n, samples)| {
                // Runs of consecutive samples on this floor.
                let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
                let mut last = false;
                for s in samples.iter() {
                    let here = layout.floor_of_z(s.z_m) as usize == f;
                    if here && !last {
                        runs.push(Vec::new());
                    }
                    if here && let Some(r) = runs.last_mut() {
                        r.push((s.x_m, s.y_m));
                    }
                    last = here;
                }
                let starts_here = samples
                    .first()
                    .is_some_and(|s| layout.floor_of_z(s.z_m) as usize == f);
                (*n, runs, starts_here)
            })
            .collect();
        let title = format!("floor {} of {}", f + 1, floors);
        panel(path, area, layout, solids, &on_floor, &title)?;
    }
    Ok(())
}

/// A trajectory as drawn on one panel: its name, its runs of points, and whether it
/// starts there (a dot marks the start).
type Drawn<'a> = (&'a str, Vec<Vec<(f64, f64)>>, bool);

/// One floor's top view into `root`: bay rows, ramp, solids, lights, and each named
/// trajectory as runs of points.
fn panel(
    path: &Path,
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    layout: &Layout,
    solids: &[Solid],
    trajectories: &[Drawn<'_>],
    caption: &str,
) -> Result<(), WorldError> {
    let [w, h] = layout.params.size_m;
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0.0..w, 0.0..h)
        .map_err(|e| plot_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .disable_mesh()
        .draw()
        .map_err(|e| plot_err(path, e))?;
    let area = chart.plotting_area();
    for r in &layout.bay_rows {
        area.draw(&Rectangle::new(
            [(r.min[0], r.min[1]), (r.max[0], r.max[1])],
            RGBColor(235, 235, 235).filled(),
        ))
        .map_err(|e| plot_err(path, e))?;
        let n = ((r.max[0] - r.min[0]) / layout.params.bay_width_m).round() as usize;
        for i in 0..=n {
            let x = r.min[0] + i as f64 * layout.params.bay_width_m;
            area.draw(&PathElement::new(
                vec![(x, r.min[1]), (x, r.max[1])],
                RGBColor(200, 200, 200),
            ))
            .map_err(|e| plot_err(path, e))?;
        }
    }
    let ramp = layout.ramp;
    area.draw(&Rectangle::new(
        [(ramp.min[0], ramp.min[1]), (ramp.max[0], ramp.max[1])],
        RGBColor(245, 230, 170).filled(),
    ))
    .map_err(|e| plot_err(path, e))?;
    for s in solids {
        area.draw(&Rectangle::new(
            [(s.min[0], s.min[1]), (s.max[0], s.max[1])],
            material_colour(&s.material).filled(),
        ))
        .map_err(|e| plot_err(path, e))?;
    }
    for l in &layout.lights {
        area.draw(&Circle::new(
            (l[0], l[1]),
            2,
            RGBColor(250, 200, 0).filled(),
        ))
        .map_err(|e| plot_err(path, e))?;
    }
    const COLOURS: [RGBColor; 4] = [
        RGBColor(0, 90, 200),
        RGBColor(200, 30, 30),
        RGBColor(20, 150, 60),
        RGBColor(140, 0, 160),
    ];
    for (k, (name, runs, starts_here)) in trajectories.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        for (i, run) in runs.iter().enumerate() {
            let series = chart
                .draw_series(LineSeries::new(run.iter().copied(), colour.stroke_width(2)))
                .map_err(|e| plot_err(path, e))?;
            if i == 0 {
                series.label(*name).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                });
            }
        }
        if let Some(&p) = runs
            .first()
            .and_then(|r| r.first())
            .filter(|_| *starts_here)
        {
            chart
                .draw_series(std::iter::once(Circle::new(p, 5, colour.filled())))
                .map_err(|e| plot_err(path, e))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| plot_err(path, e))?;
    Ok(())
}

/// A grid of frames (each RGB8 `width × height`), `columns` wide, with a 2-pixel gap.
pub fn contact_sheet(
    path: &Path,
    frames: &[Vec<u8>],
    width: u32,
    height: u32,
    columns: u32,
) -> Result<(), WorldError> {
    let columns = columns.max(1);
    let rows = (frames.len() as u32).div_ceil(columns).max(1);
    let gap = 2;
    let (sw, sh) = (columns * (width + gap) + gap, rows * (height + gap) + gap);
    let mut sheet = image::RgbImage::from_pixel(sw, sh, image::Rgb([255, 255, 255]));
    for (k, f) in frames.iter().enumerate() {
        let (cx, cy) = (k as u32 % columns, k as u32 / columns);
        let (ox, oy) = (gap + cx * (width + gap), gap + cy * (height + gap));
        for y in 0..height {
            for x in 0..width {
                let i = ((y * width + x) * 3) as usize;
                if i + 2 < f.len() {
                    sheet.put_pixel(ox + x, oy + y, image::Rgb([f[i], f[i + 1], f[i + 2]]));
                }
            }
        }
    }
    sheet.save(path).map_err(|e| WorldError::File {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::WorldParams;

    /// A picture that cannot be written says which file, once.
    #[test]
    fn an_unwritable_picture_names_its_file_once() {
        let layout = Layout::generate(&WorldParams::default());
        let path = Path::new("no-such-directory-here/overview.png");
        let e = overview(path, &layout, &[], &[]).unwrap_err().to_string();
        assert_eq!(e.matches("overview.png").count(), 1, "{e}");
        assert!(e.contains("No such file"), "{e}");
    }
}
