//! The paper's figures as SVG and PNG, drawn with plotters and a bundled
//! font (DejaVu Sans, `assets/`), so no system font is needed.

use crate::error::{ExperimentError, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers the bundled font (once) so text can be drawn.
pub(crate) fn ensure_font() {
    register_font();
}

fn register_font() {
    REGISTER.call_once(|| {
        // The font is compiled in: registration cannot fail on a missing file;
        // if the bytes were unreadable, text would be skipped, not the plot.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Line style of a series.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dash {
    /// Solid.
    Solid,
    /// Dashed.
    Dashed,
    /// Dotted.
    Dotted,
}

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label (empty: no legend entry).
    pub label: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// Colour (RGB).
    pub colour: (u8, u8, u8),
    /// Style.
    pub dash: Dash,
    /// Line width in pixels.
    pub width: u32,
}

/// A line chart.
#[derive(Debug, Clone, Default)]
pub struct LineChart {
    /// Title.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Vertical marker lines at these x values.
    pub vlines: Vec<f64>,
}

/// The paper's palette (dark blue, purple, pink, yellow).
pub const PALETTE: [(u8, u8, u8); 4] =
    [(64, 5, 157), (143, 13, 164), (224, 100, 99), (253, 207, 37)];

fn bounds(chart: &LineChart) -> (f64, f64, f64, f64) {
    let pts = chart
        .series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let (dx, dy) = ((x1 - x0).max(1e-9) * 0.05, (y1 - y0).max(1e-9) * 0.08);
    (
        x0 - dx,
        x1 + dx,
        (y0 - dy).min(0.0f64.max(y0 - dy)),
        y1 + dy,
    )
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    chart: &LineChart,
) -> std::result::Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (x0, x1, y0, y1) = bounds(chart);
    let mut c = ChartBuilder::on(&root)
        .caption(&chart.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    c.configure_mesh()
        .disable_mesh()
        .x_desc(&chart.x_label)
        .y_desc(&chart.y_label)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(|e| e.to_string())?;
    for &x in &chart.vlines {
        c.draw_series(DashedLineSeries::new(
            vec![(x, y0), (x, y1)],
            4,
            4,
            RGBColor(150, 150, 150).stroke_width(1),
        ))
        .map_err(|e| e.to_string())?;
    }
    for s in &chart.series {
        let colour = RGBColor(s.colour.0, s.colour.1, s.colour.2);
        let style = colour.stroke_width(s.width);
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        let anno = match s.dash {
            Dash::Solid => c.draw_series(LineSeries::new(pts, style)),
            Dash::Dashed => c.draw_series(DashedLineSeries::new(pts, 10, 6, style)),
            Dash::Dotted => c.draw_series(DashedLineSeries::new(pts, 2, 5, style)),
        }
        .map_err(|e| e.to_string())?;
        if !s.label.is_empty() {
            anno.label(s.label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
            });
        }
    }
    if chart.series.iter().any(|s| !s.label.is_empty()) {
        c.configure_series_labels()
            .background_style(WHITE.mix(0.75))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Writes `<stem>.svg` and `<stem>.png` of a chart.
pub fn write_line_chart(chart: &LineChart, stem: &Path) -> Result<()> {
    register_font();
    let fail = |e: String, ext: &str| ExperimentError::Io {
        path: format!("{}.{ext}", stem.display()),
        source: std::io::Error::other(e),
    };
    let svg = stem.with_extension("svg");
    draw(SVGBackend::new(&svg, (800, 480)).into_drawing_area(), chart)
        .map_err(|e| fail(e, "svg"))?;
    let png = stem.with_extension("png");
    draw(
        BitMapBackend::new(&png, (800, 480)).into_drawing_area(),
        chart,
    )
    .map_err(|e| fail(e, "png"))?;
    Ok(())
}

/// A viridis-like colour for `t` in [0, 1] (five anchors, linear between).
pub fn viridis(t: f64) -> RGBColor {
    const A: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = t.clamp(0.0, 1.0) * 4.0;
    let k = (t.floor() as usize).min(3);
    let f = t - k as f64;
    let mix = |a: f64, b: f64| (a + (b - a) * f).round() as u8;
    RGBColor(
        mix(A[k].0, A[k + 1].0),
        mix(A[k].1, A[k + 1].1),
        mix(A[k].2, A[k + 1].2),
    )
}

/// A heat map of `values` (`rows x cols`, row-major) with an arrow from
/// `arrow.0` to `arrow.1` in normalized image coordinates, as SVG and PNG.
pub fn write_heat_map(
    title: &str,
    values: &[f64],
    cols: usize,
    arrow: ((f64, f64), (f64, f64)),
    markers: &[(f64, f64)],
    stem: &Path,
) -> Result<()> {
    register_font();
    fn draw_map<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        title: &str,
        values: &[f64],
        cols: usize,
        arrow: ((f64, f64), (f64, f64)),
        markers: &[(f64, f64)],
    ) -> std::result::Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let rows = values.len() / cols.max(1);
        let (lo, hi) = values
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let mut c = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(44)
            .build_cartesian_2d(-1.0f64..1.0, 1.0f64..-1.0)
            .map_err(|e| e.to_string())?;
        c.configure_mesh()
            .disable_mesh()
            .x_desc("u (normalized)")
            .y_desc("v (normalized)")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| e.to_string())?;
        let (w, h) = (2.0 / cols as f64, 2.0 / rows.max(1) as f64);
        c.draw_series(values.iter().enumerate().map(|(k, &v)| {
            let (col, row) = ((k % cols) as f64, (k / cols) as f64);
            let t = if hi > lo { (v - lo) / (hi - lo) } else { 0.5 };
            let colour = viridis(t);
            let x = -1.0 + col * w;
            let y = -1.0 + row * h;
            Rectangle::new([(x, y), (x + w, y + h)], colour.filled())
        }))
        .map_err(|e| e.to_string())?;
        for &(x, y) in markers {
            c.draw_series(std::iter::once(Circle::new((x, y), 5, RED.stroke_width(2))))
                .map_err(|e| e.to_string())?;
        }
        let ((ax, ay), (bx, by)) = arrow;
        c.draw_series(LineSeries::new(
            vec![(ax, ay), (bx, by)],
            WHITE.stroke_width(3),
        ))
        .map_err(|e| e.to_string())?;
        let (dx, dy) = (bx - ax, by - ay);
        let len = dx.hypot(dy).max(1e-9);
        let (ux, uy) = (dx / len * 0.06, dy / len * 0.06);
        c.draw_series(LineSeries::new(
            vec![
                (bx - ux - uy * 0.6, by - uy + ux * 0.6),
                (bx, by),
                (bx - ux + uy * 0.6, by - uy - ux * 0.6),
            ],
            WHITE.stroke_width(3),
        ))
        .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())
    }
    let fail = |e: String, ext: &str| ExperimentError::Io {
        path: format!("{}.{ext}", stem.display()),
        source: std::io::Error::other(e),
    };
    let svg = stem.with_extension("svg");
    draw_map(
        SVGBackend::new(&svg, (560, 540)).into_drawing_area(),
        title,
        values,
        cols,
        arrow,
        markers,
    )
    .map_err(|e| fail(e, "svg"))?;
    let png = stem.with_extension("png");
    draw_map(
        BitMapBackend::new(&png, (560, 540)).into_drawing_area(),
        title,
        values,
        cols,
        arrow,
        markers,
    )
    .map_err(|e| fail(e, "png"))?;
    Ok(())
}

/// A grid of channel-first RGB images (3 x `side` x `side`, values clamped
/// to [0, 1]), each enlarged `scale` times, with a title, row labels on the
/// left and column labels on top; written as PNG.
#[allow(clippy::too_many_arguments)]
pub fn write_image_grid(
    title: &str,
    images: &[&[f32]],
    side: usize,
    cols: usize,
    row_labels: &[String],
    col_labels: &[String],
    scale: u32,
    path: &Path,
) -> Result<()> {
    register_font();
    let fail = |e: String| ExperimentError::Output {
        path: path.display().to_string(),
        reason: e,
    };
    if cols == 0 || images.is_empty() || images.iter().any(|i| i.len() != 3 * side * side) {
        return Err(fail(format!(
            "need at least one image of 3 x {side} x {side} values and cols >= 1"
        )));
    }
    let rows = images.len().div_ceil(cols);
    let cell = side as u32 * scale;
    let gap = 6u32;
    let (left, top) = (if row_labels.is_empty() { 8 } else { 120 }, 56u32);
    let width = left + cols as u32 * (cell + gap) + 8;
    let height = top + rows as u32 * (cell + gap) + 8;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    let e = |x: DrawingAreaErrorKind<_>| fail(format!("{x:?}"));
    root.fill(&WHITE).map_err(e)?;
    let font = ("sans-serif", 16).into_font();
    root.draw_text(title, &font.clone().color(&BLACK), (8, 6))
        .map_err(e)?;
    let small = ("sans-serif", 13).into_font().color(&BLACK);
    for (c, label) in col_labels.iter().enumerate().take(cols) {
        let x = (left + c as u32 * (cell + gap)) as i32;
        root.draw_text(label, &small, (x, top as i32 - 18))
            .map_err(e)?;
    }
    for (r, label) in row_labels.iter().enumerate().take(rows) {
        let y = (top + r as u32 * (cell + gap) + cell / 2) as i32 - 7;
        root.draw_text(label, &small, (8, y)).map_err(e)?;
    }
    let n = side * side;
    for (k, img) in images.iter().enumerate() {
        let (r, c) = (k / cols, k % cols);
        let (x0, y0) = (
            (left + c as u32 * (cell + gap)) as i32,
            (top + r as u32 * (cell + gap)) as i32,
        );
        for py in 0..side {
            for px in 0..side {
                let v =
                    |p: usize| (img[p * n + py * side + px].clamp(0.0, 1.0) * 255.0).round() as u8;
                let (x, y) = (
                    x0 + (px as u32 * scale) as i32,
                    y0 + (py as u32 * scale) as i32,
                );
                root.draw(&Rectangle::new(
                    [(x, y), (x + scale as i32, y + scale as i32)],
                    RGBColor(v(0), v(1), v(2)).filled(),
                ))
                .map_err(e)?;
            }
        }
    }
    root.present().map_err(e)?;
    Ok(())
}
