//! Trajectory plots with `plotters` (PNG or SVG by file extension).
//!
//! Four panels: the top view (x–y) and x, y, z against the pose index (or time). The reference is
//! drawn in black, the estimate in red. The crate is built without font support (no system fonts
//! needed on a bare machine), so panels carry no text: the layout is fixed and documented here —
//! top-left top view, top-right x, bottom-left y, bottom-right z; horizontal axes of the x/y/z
//! panels are time (s) or pose index.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::error::EvalError;
use crate::trajectory::Trajectory;

type Series = Vec<(f64, f64)>;

fn bounds(series: &[&Series]) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in series {
        for &(x, y) in s.iter() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    let pad = |a: f64, b: f64| {
        let d = ((b - a) * 0.05).max(1e-6);
        (a - d, b + d)
    };
    (pad(x0, x1), pad(y0, y1))
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    reference: &Series,
    est: &Series,
) -> Result<(), String> {
    let ((x0, x1), (y0, y1)) = bounds(&[reference, est]);
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .plotting_area()
        .fill(&WHITE)
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new(
            reference.iter().copied(),
            BLACK.stroke_width(2),
        ))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new(est.iter().copied(), RED.stroke_width(2)))
        .map_err(|e| e.to_string())?;
    let (w, h) = area.dim_in_pixel();
    area.draw(&Rectangle::new(
        [(0, 0), (w as i32 - 1, h as i32 - 1)],
        BLACK.stroke_width(1),
    ))
    .map_err(|e| e.to_string())?;
    Ok(())
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    reference: &Trajectory,
    est: &Trajectory,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((2, 2));
    let pr = reference.positions();
    let pe = est.positions();
    let time = |t: &Trajectory, k: usize| t.stamps.as_ref().map_or(k as f64, |s| s[k]);
    let top = |p: &[nalgebra::Vector3<f64>]| -> Series { p.iter().map(|v| (v.x, v.y)).collect() };
    panel(&panels[0], &top(&pr), &top(&pe))?;
    for axis in 0..3 {
        let r: Series = pr
            .iter()
            .enumerate()
            .map(|(k, v)| (time(reference, k), v[axis]))
            .collect();
        let e: Series = pe
            .iter()
            .enumerate()
            .map(|(k, v)| (time(est, k), v[axis]))
            .collect();
        panel(&panels[axis + 1], &r, &e)?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Writes the plot of `reference` and `est` (already aligned) to `path` (`.png` or `.svg`).
pub fn plot_trajectories(
    reference: &Trajectory,
    est: &Trajectory,
    path: &Path,
) -> Result<(), EvalError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let size = (1200, 900);
    let res = match ext.as_str() {
        "png" => draw(
            BitMapBackend::new(path, size).into_drawing_area(),
            reference,
            est,
        ),
        "svg" => draw(
            SVGBackend::new(path, size).into_drawing_area(),
            reference,
            est,
        ),
        other => {
            return Err(EvalError::InvalidArgument(format!(
                "plot output must end in .png or .svg, got '{other}'"
            )));
        }
    };
    res.map_err(|e| EvalError::Io {
        path: path.display().to_string(),
        reason: e,
    })
}
