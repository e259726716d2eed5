//! The figures of an evaluation, drawn by plotters with the bundled DejaVu Sans into a
//! buffer and encoded as PNG: `depth.png` (Fig. 6: true and estimated dZ against the
//! true end-effector depth), `depth_error.png` (the dZ error against depth) and
//! `trajectory.png` (Fig. 8: each axis of r_pq against the step).

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use super::scoring::truth_index;
use super::{EvaluateError, true_r_pq};
use crate::recording::Truth;
use crate::summary::Summary;

/// Size of `depth.png`, px.
pub const DEPTH_PLOT_SIZE: (u32, u32) = (900, 560);
/// Size of `depth_error.png`, px.
pub const DEPTH_ERROR_PLOT_SIZE: (u32, u32) = (900, 420);
/// Size of `trajectory.png`, px.
pub const TRAJECTORY_PLOT_SIZE: (u32, u32) = (900, 1000);

/// DejaVu Sans (Bitstream Vera licence, `assets/DejaVuSans.LICENSE`), bundled so that
/// plots need no system fonts.
static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
const FONT: &str = "sans-serif";

fn register_font() -> bool {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *REGISTERED
        .get_or_init(|| plotters::style::register_font(FONT, plotters::style::FontStyle::Normal, FONT_BYTES).is_ok())
}

/// A one-line message from a plotters error.
fn plot_err(path: &Path, e: impl std::fmt::Display) -> EvaluateError {
    EvaluateError::Plot {
        path: path.to_path_buf(),
        message: e.to_string().replace('\n', " "),
    }
}

/// A tick label: no decimals for large values, up to two for small ones.
fn tick(v: f64) -> String {
    if v.abs() < 1e-9 {
        "0".to_string()
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// A padded axis range covering `values` (0..1 when there are none).
fn axis_range<'a>(values: impl IntoIterator<Item = &'a f64>) -> Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &v in values {
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if lo > hi {
        return 0.0..1.0;
    }
    let pad = if hi - lo > 1e-9 {
        0.06 * (hi - lo)
    } else {
        1.0_f64.max(lo.abs() * 0.05)
    };
    (lo - pad)..(hi + pad)
}

/// (true Zq, true dZ, estimated dZ) of every used frame with truth and an estimate,
/// sorted by Zq.
fn depth_points(summary: &Summary, truth: &Truth) -> Vec<(f64, f64, f64)> {
    let by_frame = truth_index(truth);
    let mut pts: Vec<(f64, f64, f64)> = summary
        .frames
        .iter()
        .filter(|f| f.skipped.is_none())
        .filter_map(|f| {
            let tf = by_frame.get(&f.frame)?;
            let est = f.r_pq_rig_mm?;
            let zq = tf.end_effector_rig_mm[2];
            Some((zq, truth.target_rig_mm[2] - zq, est[2]))
        })
        .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts
}

/// Per step (the robot positions of the run, from 0: a new step starts where the true
/// end-effector position changes): the true and the estimated r_pq of the last frame of
/// that step that has them.
type StepSeries = BTreeMap<usize, [f64; 3]>;

fn trajectory_points(summary: &Summary, truth: &Truth) -> (StepSeries, StepSeries) {
    let by_frame = truth_index(truth);
    let (mut tru, mut est) = (BTreeMap::new(), BTreeMap::new());
    let mut step = 0usize;
    let mut last_q: Option<[f64; 3]> = None;
    for f in &summary.frames {
        if let Some(tf) = by_frame.get(&f.frame) {
            let q = tf.end_effector_rig_mm;
            if let Some(prev) = last_q {
                let moved = (Vector3::from(q) - Vector3::from(prev)).norm();
                if moved > 1e-6 {
                    step += 1;
                }
            }
            last_q = Some(q);
            tru.insert(step, true_r_pq(truth, tf));
        }
        if let (None, Some(r)) = (&f.skipped, f.r_pq_rig_mm) {
            est.insert(step, r);
        }
    }
    (tru, est)
}

/// Draws a figure of `size` pixels with `draw` on a white canvas and saves it as PNG.
fn draw_png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Root<'_>) -> Result<(), EvaluateError>,
) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        draw(&root)?;
        root.present().map_err(|e| plot_err(path, e))?;
    }
    save_png(path, size, buf)
}

fn save_png(path: &Path, (w, h): (u32, u32), buf: Vec<u8>) -> Result<(), EvaluateError> {
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| plot_err(path, "pixel buffer has the wrong size"))?;
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| EvaluateError::WritePng {
            path: path.to_path_buf(),
            source,
        })
}

const EST_COLOR: plotters::style::RGBColor = plotters::style::RGBColor(214, 39, 40);
const TRUE_COLOR: plotters::style::RGBColor = plotters::style::RGBColor(31, 119, 180);
const GOAL_COLOR: plotters::style::RGBColor = plotters::style::RGBColor(120, 120, 120);

/// The drawing area of a figure.
type Root<'b> = plotters::drawing::DrawingArea<plotters::prelude::BitMapBackend<'b>, plotters::coord::Shift>;
/// A chart with f64 axes on a figure.
type Chart<'a, 'b> = plotters::prelude::ChartContext<
    'a,
    plotters::prelude::BitMapBackend<'b>,
    plotters::prelude::Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The chart of a depth figure on `root`: `caption`, the true Zq on the x axis and
/// `y_desc` on the y axis, over `xr` × `yr`.
fn depth_chart<'a, 'b>(
    root: &'a Root<'b>,
    path: &Path,
    caption: &str,
    y_desc: &str,
    (xr, yr): (Range<f64>, Range<f64>),
) -> Result<Chart<'a, 'b>, EvaluateError> {
    use plotters::prelude::*;
    let mut chart = ChartBuilder::on(root)
        .caption(caption, (FONT, 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(xr, yr)
        .map_err(|e| plot_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("true Zq (mm)")
        .y_desc(y_desc)
        .label_style((FONT, 15))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| tick(*y))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    Ok(chart)
}

/// Draws the true values as a thick line, `label` in the legend.
fn draw_truth(chart: &mut Chart<'_, '_>, path: &Path, pts: &[(f64, f64)], label: &str) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    chart
        .draw_series(LineSeries::new(pts.iter().copied(), TRUE_COLOR.stroke_width(2)))
        .map_err(|e| plot_err(path, e))?
        .label(label)
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], TRUE_COLOR.stroke_width(2)));
    Ok(())
}

/// Draws the estimates as a thin line through dots, `label` in the legend when given.
fn draw_estimates(
    chart: &mut Chart<'_, '_>,
    path: &Path,
    pts: &[(f64, f64)],
    label: Option<&str>,
) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    chart
        .draw_series(LineSeries::new(pts.iter().copied(), EST_COLOR))
        .map_err(|e| plot_err(path, e))?;
    let dots = chart
        .draw_series(pts.iter().map(|&p| Circle::new(p, 3, EST_COLOR.filled())))
        .map_err(|e| plot_err(path, e))?;
    if let Some(label) = label {
        dots.label(label)
            .legend(|(x, y)| Circle::new((x + 10, y), 3, EST_COLOR.filled()));
    }
    Ok(())
}

/// Draws the legend box, labels in `font_size` points.
fn draw_legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, path: &Path, font_size: u32) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    chart
        .configure_series_labels()
        .label_font((FONT, font_size))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_err(path, e))
}

fn draw_depth(path: &Path, pts: &[(f64, f64, f64)]) -> Result<(), EvaluateError> {
    draw_png(path, DEPTH_PLOT_SIZE, |root| {
        let xr = axis_range(pts.iter().map(|p| &p.0));
        let yr = axis_range(pts.iter().flat_map(|p| [&p.1, &p.2]));
        let caption = "Relative depth dZ = Zp − Zq against the end-effector depth";
        let mut chart = depth_chart(root, path, caption, "dZ (mm)", (xr, yr))?;
        let true_dz: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.1)).collect();
        let est_dz: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.2)).collect();
        draw_truth(&mut chart, path, &true_dz, "true dZ")?;
        draw_estimates(&mut chart, path, &est_dz, Some("estimated dZ"))?;
        draw_legend(&mut chart, path, 15)
    })
}

fn draw_depth_error(path: &Path, pts: &[(f64, f64, f64)]) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    draw_png(path, DEPTH_ERROR_PLOT_SIZE, |root| {
        let errs: Vec<f64> = pts.iter().map(|p| p.2 - p.1).chain([0.0]).collect();
        let xr = axis_range(pts.iter().map(|p| &p.0));
        let yr = axis_range(&errs);
        let (x0, x1) = (xr.start, xr.end);
        let caption = "Error of the estimated dZ against the end-effector depth";
        let mut chart = depth_chart(root, path, caption, "estimated − true dZ (mm)", (xr, yr))?;
        chart
            .draw_series(LineSeries::new([(x0, 0.0), (x1, 0.0)], GOAL_COLOR))
            .map_err(|e| plot_err(path, e))?;
        let err_dz: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.2 - p.1)).collect();
        draw_estimates(&mut chart, path, &err_dz, None)
    })
}

fn draw_trajectory(
    path: &Path,
    tru: &StepSeries,
    est: &StepSeries,
    r_star: Option<[f64; 3]>,
) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    draw_png(path, TRAJECTORY_PLOT_SIZE, |root| {
        let root = root
            .titled("Approach trajectory: r_pq = P − Q in the rig frame", (FONT, 22))
            .map_err(|e| plot_err(path, e))?;
        let panels = root.split_evenly((3, 1));
        let steps: Vec<f64> = tru.keys().chain(est.keys()).map(|&s| s as f64).collect();
        for (axis, (panel, name)) in panels.iter().zip(["X", "Y", "Z"]).enumerate() {
            let tv: Vec<(f64, f64)> = tru.iter().map(|(&s, r)| (s as f64, r[axis])).collect();
            let ev: Vec<(f64, f64)> = est.iter().map(|(&s, r)| (s as f64, r[axis])).collect();
            let goal = r_star.map(|g| g[axis]);
            let xr = axis_range(&steps);
            let (x0, x1) = (xr.start, xr.end);
            let yr = axis_range(tv.iter().chain(&ev).map(|p| &p.1).chain(goal.as_ref()));
            let mut chart = ChartBuilder::on(panel)
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(75)
                .build_cartesian_2d(xr, yr)
                .map_err(|e| plot_err(path, e))?;
            chart
                .configure_mesh()
                .x_desc("step (robot positions so far)")
                .y_desc(format!("{name} of r_pq (mm)"))
                .label_style((FONT, 14))
                // Steps are whole numbers: no label on fractional ticks.
                .x_label_formatter(&|x| {
                    if (x - x.round()).abs() < 1e-6 {
                        format!("{x:.0}")
                    } else {
                        String::new()
                    }
                })
                .y_label_formatter(&|y| tick(*y))
                .draw()
                .map_err(|e| plot_err(path, e))?;
            if let Some(g) = goal {
                chart
                    .draw_series(DashedLineSeries::new([(x0, g), (x1, g)], 8, 5, BLACK.stroke_width(1)))
                    .map_err(|e| plot_err(path, e))?
                    .label("goal r*")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
            }
            draw_truth(&mut chart, path, &tv, "true")?;
            draw_estimates(&mut chart, path, &ev, Some("estimated"))?;
            draw_legend(&mut chart, path, 14)?;
        }
        Ok(())
    })
}

/// Draws the three figures into the existing directory `dir`; returns the files written.
pub(super) fn write_figures(
    summary: &Summary,
    truth: &Truth,
    dir: &Path,
    r_star_rig_mm: Option<[f64; 3]>,
) -> Result<Vec<PathBuf>, EvaluateError> {
    let depth = dir.join("depth.png");
    let depth_error = dir.join("depth_error.png");
    let trajectory = dir.join("trajectory.png");
    if !register_font() {
        return Err(plot_err(
            &depth,
            "the bundled font assets/DejaVuSans.ttf is not a valid font",
        ));
    }
    let pts = depth_points(summary, truth);
    draw_depth(&depth, &pts)?;
    draw_depth_error(&depth_error, &pts)?;
    let (tru, est) = trajectory_points(summary, truth);
    draw_trajectory(&trajectory, &tru, &est, r_star_rig_mm)?;
    Ok(vec![depth, depth_error, trajectory])
}
