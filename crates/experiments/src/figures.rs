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

/// Bin edges (steps) of the reaction-time histogram: a 1-2-5 series, nearly
/// even on a log axis, so that RTs from 1 to 1000 steps all get readable bins.
pub const RT_HISTOGRAM_EDGES: [usize; 10] = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000];

/// Trials per reaction-time bin `[lo, hi)` of [`RT_HISTOGRAM_EDGES`] (an RT
/// below 1 counts in the first bin, one at or above 1000 in the last), then
/// the misses (`None`) as one more bin.
pub fn rt_histogram_counts(rts: &[Option<usize>]) -> Vec<usize> {
    let bins = RT_HISTOGRAM_EDGES.len() - 1;
    let mut counts = vec![0; bins + 1];
    for rt in rts {
        let k = match rt {
            None => bins,
            Some(v) => RT_HISTOGRAM_EDGES[1..bins]
                .iter()
                .take_while(|&&edge| *v >= edge)
                .count(),
        };
        counts[k] += 1;
    }
    counts
}

/// One set of bars of the RT histogram: legend label, share of trials per
/// bin (misses last), colour.
struct BarGroup {
    label: String,
    shares: Vec<f64>,
    colour: (u8, u8, u8),
}

fn draw_rt_histogram<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    groups: &[BarGroup],
) -> std::result::Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    // The x axis counts hundredths of a bin (integer coordinates take
    // custom ticks): bin k spans [100 k, 100 (k + 1)), the miss bin is last.
    const UNIT: i32 = 100;
    let bins = RT_HISTOGRAM_EDGES.len() - 1;
    let miss = bins as i32 * UNIT;
    let top = groups
        .iter()
        .flat_map(|g| g.shares.iter())
        .fold(0.05f64, |a, &b| a.max(b))
        * 1.15;
    // Ticks at the bin edges and one under the centre of the miss bin.
    let mut ticks: Vec<i32> = (0..=bins as i32).map(|k| k * UNIT).collect();
    ticks.push(miss + UNIT / 2);
    let mut c = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(56)
        .build_cartesian_2d((0..miss + UNIT).with_key_points(ticks), 0.0..top)
        .map_err(|e| e.to_string())?;
    let x_label = |x: &i32| match usize::try_from(x / UNIT) {
        Ok(k) if x % UNIT == 0 && k <= bins => RT_HISTOGRAM_EDGES[k].to_string(),
        _ => "miss".to_string(),
    };
    c.configure_mesh()
        .disable_mesh()
        .x_desc("reaction time (steps; each bin from its edge to the next)")
        .y_desc("share of trials")
        .x_label_formatter(&x_label)
        .y_label_formatter(&|y| format!("{:.0}%", 100.0 * y))
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(|e| e.to_string())?;
    c.draw_series(DashedLineSeries::new(
        vec![(miss, 0.0), (miss, top)],
        4,
        4,
        RGBColor(150, 150, 150).stroke_width(1),
    ))
    .map_err(|e| e.to_string())?;
    // Side-by-side bars: each group gets an equal slice of the bin's middle 84%.
    let slot = 84 / groups.len().max(1) as i32;
    for (g, group) in groups.iter().enumerate() {
        let colour = RGBColor(group.colour.0, group.colour.1, group.colour.2);
        let x0 = 8 + g as i32 * slot;
        c.draw_series(group.shares.iter().enumerate().map(|(k, &h)| {
            let x = k as i32 * UNIT + x0;
            Rectangle::new([(x, 0.0), (x + slot, h)], colour.filled())
        }))
        .map_err(|e| e.to_string())?
        .label(group.label.clone())
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], colour.filled()));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.75))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

/// Writes `<stem>.svg` and `<stem>.png`: the reaction times of our trials
/// beside the reference's, as side-by-side bars per bin of
/// [`RT_HISTOGRAM_EDGES`], with the misses as a last bin labelled "miss".
/// Each bar is the share of its own set's trials (misses included), so sets
/// of different sizes compare and the miss bar is the miss rate.
pub fn write_rt_histogram(
    title: &str,
    ours: &[Option<usize>],
    reference: &[Option<usize>],
    stem: &Path,
) -> Result<()> {
    register_font();
    let group = |name: &str, rts: &[Option<usize>], colour| {
        let n = rts.len();
        let shares = rt_histogram_counts(rts)
            .into_iter()
            .map(|c| if n == 0 { 0.0 } else { c as f64 / n as f64 })
            .collect();
        BarGroup {
            label: format!("{name} ({n} trials)"),
            shares,
            colour,
        }
    };
    let groups = [
        group("ours", ours, PALETTE[0]),
        group("reference", reference, PALETTE[2]),
    ];
    let fail = |e: String, ext: &str| ExperimentError::Output {
        path: format!("{}.{ext}", stem.display()),
        reason: e,
    };
    let svg = stem.with_extension("svg");
    draw_rt_histogram(
        SVGBackend::new(&svg, (800, 480)).into_drawing_area(),
        title,
        &groups,
    )
    .map_err(|e| fail(e, "svg"))?;
    let png = stem.with_extension("png");
    draw_rt_histogram(
        BitMapBackend::new(&png, (800, 480)).into_drawing_area(),
        title,
        &groups,
    )
    .map_err(|e| fail(e, "png"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decodes a PNG (the `png` crate checks the chunks' CRCs and the
    /// zlib stream): width, height, channels per pixel and the pixels.
    fn decode_png(bytes: &[u8]) -> (usize, usize, usize, Vec<u8>) {
        let mut reader = png::Decoder::new(bytes).read_info().unwrap();
        let mut px = vec![0u8; reader.output_buffer_size()];
        let info = reader.next_frame(&mut px).unwrap();
        assert_eq!(info.bit_depth, png::BitDepth::Eight, "8-bit samples");
        px.truncate(info.buffer_size());
        let ch = info.color_type.samples();
        (info.width as usize, info.height as usize, ch, px)
    }

    #[test]
    fn rt_histogram_counts_bin_by_edges_and_count_misses() {
        let rts = [
            Some(0),
            Some(1),
            Some(2),
            Some(19),
            Some(20),
            Some(999),
            Some(1500),
            None,
            None,
        ];
        assert_eq!(rt_histogram_counts(&rts), [2, 1, 0, 1, 1, 0, 0, 0, 2, 2]);
        assert_eq!(rt_histogram_counts(&[]), [0; 10]);
    }

    #[test]
    fn rt_histogram_writes_svg_and_a_png_that_decodes() {
        let reference: Vec<Option<usize>> = crate::reference_data::posner_ctoa100_all()
            .unwrap()
            .into_iter()
            .flat_map(|(_, rows)| rows)
            .map(|r| r.reaction_time)
            .collect();
        let ours: Vec<Option<usize>> = (0..300)
            .map(|i| (i % 10 != 0).then_some(5 + 3 * i))
            .collect();
        let dir = std::env::temp_dir().join(format!("aif-rt-histogram-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let stem = dir.join("rt_histogram_ctoa100");
        write_rt_histogram("RT at CTOA 100", &ours, &reference, &stem).unwrap();
        let svg = std::fs::read_to_string(stem.with_extension("svg")).unwrap();
        for text in [
            "miss",
            "ours (300 trials)",
            "reference (800 trials)",
            "1000",
        ] {
            assert!(svg.contains(text), "SVG lacks '{text}'");
        }
        let (w, h, ch, px) = decode_png(&std::fs::read(stem.with_extension("png")).unwrap());
        assert_eq!((w, h), (800, 480));
        // Both sets' bars are drawn in their palette colours.
        let has = |c: (u8, u8, u8)| {
            px.chunks_exact(ch)
                .filter(|p| (p[0], p[1], p[2]) == c)
                .count()
        };
        assert!(has(PALETTE[0]) > 500 && has(PALETTE[2]) > 500);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
