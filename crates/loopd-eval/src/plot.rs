//! Trajectory plots with `plotters` (PNG or SVG by file extension).
//!
//! Four panels: the top view (x–y, metres) and x, y, z (metres) against time (s, or the pose
//! index for formats without stamps). The reference is drawn in black, the estimate in red, with a
//! legend naming both; each panel has its axis labels and the figure a title. Text uses DejaVu
//! Sans compiled into the binary (crate `dejavu`) and rendered with `ab_glyph`, so no system font
//! is needed.

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::error::EvalError;
use crate::trajectory::Trajectory;

type Series = Vec<(f64, f64)>;

/// The texts of a plot: figure title and the legend names of the two trajectories.
#[derive(Clone, Debug)]
pub struct PlotText {
    /// Figure title (e.g. what was aligned and how).
    pub title: String,
    /// Legend entry of the reference.
    pub reference: String,
    /// Legend entry of the estimate.
    pub estimate: String,
}

const FONT: &str = "sans-serif";

/// Registers the compiled-in font with plotters once per process.
fn font() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
                .map_err(|_| "the compiled-in DejaVu Sans font could not be read".to_string())
        })
        .clone()
}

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
    if !(x0.is_finite() && x1.is_finite() && y0.is_finite() && y1.is_finite()) {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let pad = |a: f64, b: f64| {
        let d = ((b - a) * 0.05).max(1e-6);
        (a - d, b + d)
    };
    (pad(x0, x1), pad(y0, y1))
}

/// One panel: both series, axes with ticks and labels, and a legend in the top view.
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    (reference, est): (&Series, &Series),
    (x_desc, y_desc): (&str, &str),
    legend: Option<&PlotText>,
) -> Result<(), String> {
    let ((x0, x1), (y0, y1)) = bounds(&[reference, est]);
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .x_labels(6)
        .y_labels(6)
        .draw()
        .map_err(|e| e.to_string())?;
    let (ref_label, est_label) =
        legend.map_or(("", ""), |t| (t.reference.as_str(), t.estimate.as_str()));
    chart
        .draw_series(LineSeries::new(
            reference.iter().copied(),
            BLACK.stroke_width(2),
        ))
        .map_err(|e| e.to_string())?
        .label(ref_label)
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(est.iter().copied(), RED.stroke_width(2)))
        .map_err(|e| e.to_string())?
        .label(est_label)
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
    if legend.is_some() {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 14))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    reference: &Trajectory,
    est: &Trajectory,
    text: &PlotText,
) -> Result<(), String> {
    font()?;
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root
        .titled(&text.title, (FONT, 20))
        .map_err(|e| e.to_string())?;
    let panels = root.split_evenly((2, 2));
    let pr = reference.positions();
    let pe = est.positions();
    let time = |t: &Trajectory, k: usize| t.stamps.as_ref().map_or(k as f64, |s| s[k]);
    // Stamps are shown relative to the reference's first one (Unix seconds are unreadable).
    let t0 = reference
        .stamps
        .as_ref()
        .and_then(|s| s.first().copied())
        .unwrap_or(0.0);
    let t_desc = if reference.stamps.is_some() {
        "time (s)"
    } else {
        "pose index"
    };
    let top = |p: &[nalgebra::Vector3<f64>]| -> Series { p.iter().map(|v| (v.x, v.y)).collect() };
    panel(
        &panels[0],
        (&top(&pr), &top(&pe)),
        ("x (m)", "y (m)"),
        Some(text),
    )?;
    for (axis, name) in ["x (m)", "y (m)", "z (m)"].iter().enumerate() {
        let r: Series = pr
            .iter()
            .enumerate()
            .map(|(k, v)| (time(reference, k) - t0, v[axis]))
            .collect();
        let e: Series = pe
            .iter()
            .enumerate()
            .map(|(k, v)| (time(est, k) - t0, v[axis]))
            .collect();
        panel(&panels[axis + 1], (&r, &e), (t_desc, name), None)?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Writes the plot of `reference` and `est` (already aligned) to `path` (`.png` or `.svg`).
pub fn plot_trajectories(
    reference: &Trajectory,
    est: &Trajectory,
    text: &PlotText,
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
            text,
        ),
        "svg" => draw(
            SVGBackend::new(path, size).into_drawing_area(),
            reference,
            est,
            text,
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
