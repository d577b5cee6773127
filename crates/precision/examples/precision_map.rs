//! The paper's visual precision for one covert focus, and the pull that a
//! prediction error exerts on that focus, using only `aif-precision` (plus
//! the `Precision` trait and `Convention` of `aif-filtering`).
//!
//! The program
//!
//! 1. builds the visual precision `Pi(x; mu)` of the paper on its 32 x 32
//!    pixel grid ([`VisualPrecisionConfig::build`], [`PixelGrid::paper`]),
//!    reading the focus belief `mu = (A, u_f, v_f)` at the entries given by
//!    [`FocusIndices`];
//! 2. makes a sense: a grey (0.8) image with a darker Gaussian blob at the
//!    error location, predicted as plain grey, so the prediction error
//!    `e = s - g` is the blob (as in the paper's precision figure,
//!    `crates/experiments/src/precision_demo.rs`);
//! 3. evaluates the precision map and the attention part of the belief
//!    update of the focus with `precision_vjp_belief` (see [`attention`]);
//! 4. prints both and writes a PNG heat map of the precision with the
//!    focus, the error and the direction in which the focus is pushed.
//!
//! Run:
//!
//! ```text
//! cargo run --release -p aif-precision --example precision_map -- \
//!     [--out FILE.png] [--focus U V] [--amplitude A] [--error U V] \
//!     [--convention exact|reference]
//! ```
//!
//! Defaults: focus (-0.25, 0), amplitude 1, error at (-0.75, 0), convention
//! `exact`, output `target/examples/precision_map.png`. Coordinates are
//! normalized: `[-1, 1]`, `u` to the right, `v` down.

use aif_filtering::{Convention, Precision};
use aif_precision::{FocusIndices, PixelGrid, VisualPrecisionConfig};
use plotters::prelude::*;
use std::error::Error;
use std::path::PathBuf;
use std::process::ExitCode;

/// The bundled font (plotters draws no text without a registered font).
static FONT: &[u8] = include_bytes!("../../experiments/assets/DejaVuSans.ttf");

/// Where the focus lives in our 3-entry belief. A real model has a larger
/// belief vector; the precision only ever reads these three entries.
const FOCUS: FocusIndices = FocusIndices {
    amplitude: 0,
    u: 1,
    v: 2,
};
/// Grey level of the image and of the prediction.
const GREY: f64 = 0.8;
/// Depth and width (normalized units) of the error blob.
const BLOB_DEPTH: f64 = 0.5;
const BLOB_SIGMA: f64 = 0.1;
/// Pixels per image cell in the PNG.
const SCALE: u32 = 16;

const USAGE: &str = "usage: precision_map [--out FILE.png] [--focus U V] [--amplitude A] \
[--error U V] [--convention exact|reference]
  --out FILE.png     output heat map (default target/examples/precision_map.png)
  --focus U V        focus centre in [-1, 1]^2 (default -0.25 0)
  --amplitude A      focus amplitude, finite and > 0 (default 1)
  --error U V        centre of the prediction-error blob in [-1, 1]^2 (default -0.75 0)
  --convention C     exact (default) or reference";

/// Command-line options.
struct Options {
    out: PathBuf,
    focus: (f64, f64),
    amplitude: f64,
    error: (f64, f64),
    convention: Convention,
}

/// A bad command line (exit code 2) or a failure while running (exit code 1).
enum Failure {
    Usage(String),
    Run(Box<dyn Error + Send + Sync>),
}

impl<E: Error + Send + Sync + 'static> From<E> for Failure {
    fn from(e: E) -> Self {
        Failure::Run(Box::new(e))
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Usage(msg)) => {
            eprintln!("error: {msg}\n{USAGE}");
            ExitCode::from(2)
        }
        Err(Failure::Run(e)) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn parse_args() -> Result<Options, Failure> {
    let mut opts = Options {
        out: PathBuf::from("target/examples/precision_map.png"),
        focus: (-0.25, 0.0),
        amplitude: 1.0,
        error: (-0.75, 0.0),
        convention: Convention::Exact,
    };
    let mut args = std::env::args().skip(1);
    let usage = |m: String| Failure::Usage(m);
    fn number(flag: &str, value: Option<String>) -> Result<f64, Failure> {
        let value = value.ok_or_else(|| Failure::Usage(format!("{flag} needs a value")))?;
        match value.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(Failure::Usage(format!(
                "{flag}: '{value}' is not a finite number"
            ))),
        }
    }
    fn point(flag: &str, args: &mut impl Iterator<Item = String>) -> Result<(f64, f64), Failure> {
        let p = (number(flag, args.next())?, number(flag, args.next())?);
        if p.0.abs() > 1.0 || p.1.abs() > 1.0 {
            return Err(Failure::Usage(format!(
                "{flag}: ({}, {}) is outside the image [-1, 1]^2",
                p.0, p.1
            )));
        }
        Ok(p)
    }
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            "--out" => {
                opts.out = args
                    .next()
                    .map(PathBuf::from)
                    .ok_or_else(|| usage("--out needs a file name".into()))?;
            }
            "--focus" => opts.focus = point("--focus", &mut args)?,
            "--error" => opts.error = point("--error", &mut args)?,
            "--amplitude" => {
                opts.amplitude = number("--amplitude", args.next())?;
                if opts.amplitude <= 0.0 {
                    return Err(usage(format!(
                        "--amplitude must be > 0, got {}",
                        opts.amplitude
                    )));
                }
            }
            "--convention" => {
                let c = args
                    .next()
                    .ok_or_else(|| usage("--convention needs a value".into()))?;
                opts.convention = c
                    .parse()
                    .map_err(|e: aif_filtering::FilteringError| usage(e.to_string()))?;
            }
            other => return Err(usage(format!("unknown argument '{other}'"))),
        }
    }
    Ok(opts)
}

/// The attention terms of the belief update of the focus.
///
/// With one channel of `R` replicas (colour planes) per cell `c`, the
/// Laplace-Gaussian free energy is (constants dropped)
///
/// `F = 1/2 sum_c [ (sum_r e_rc^2) pi_c(mu) - R ln pi_c(mu) ]`.
///
/// Here the prediction `g` (grey) does not depend on the focus, so the only
/// way the focus belief enters `F` is through the precision, and
/// `-dF/dmu` is the sum of two terms, both vector-Jacobian products of the
/// precision, i.e. exactly what `Precision::precision_vjp_belief` computes
/// for a weight vector `w`: `sum_c w_c d pi_c / d mu`.
///
/// * the error term, weights `w_c = -1/2 sum_r e_rc^2`:
///   `d/dmu [-1/2 sum_c |e_c|^2 pi_c(mu)]`. It moves precision *away* from
///   where the errors are large (it lowers the cost of the errors);
/// * the trace term, weights `w_c = R / (2 pi_c)`:
///   `1/2 Tr[Pi^-1 dPi/dmu] = R/2 sum_c (d pi_c/dmu) / pi_c`, the gradient of
///   the log-determinant: it raises precision wherever it can (here: pulls
///   the focus towards the image centre, where more cells are in reach).
///
/// Under `Convention::Reference` the reference code's reductions are used
/// instead: colour-mean error `w_c = -1/2 ebar_c^2` and a mean (not a sum)
/// trace `w_c = 1 / (2 N pi_c)`; together with its `-(1/A^2)` centre
/// derivative (applied inside the precision) the error term then pulls the
/// focus *towards* the error, as the paper describes. That update is not the
/// gradient of any free energy.
///
/// Returns `(trace, error)`, each `(d/dA, d/du_f, d/dv_f)`.
fn attention(
    precision: &dyn Precision,
    convention: Convention,
    mu: &[f64],
    sense: &[f64],
    error: &[f64],
    pi: &[f64],
) -> Result<([f64; 3], [f64; 3]), Failure> {
    let cells = pi.len();
    let replicas = error.len() / cells;
    // Two rows of weights (trace, error) in one call.
    let mut weights = vec![0.0; 2 * cells];
    for c in 0..cells {
        let e = (0..replicas).map(|r| error[r * cells + c]);
        let (trace_w, error_w) = match convention {
            Convention::Exact => (
                0.5 * replicas as f64 / pi[c],
                -0.5 * e.map(|v| v * v).sum::<f64>(),
            ),
            Convention::Reference => {
                let mean = e.sum::<f64>() / replicas as f64;
                (0.5 / (cells as f64 * pi[c]), -0.5 * mean * mean)
            }
        };
        weights[c] = trace_w;
        weights[cells + c] = error_w;
    }
    let dim = mu.len();
    let mut out = vec![0.0; 2 * dim];
    precision
        .precision_vjp_belief(mu, sense, &weights, 2, &mut out)
        .map_err(Failure::Run)?;
    let pick = |row: usize| {
        [
            out[row * dim + FOCUS.amplitude],
            out[row * dim + FOCUS.u],
            out[row * dim + FOCUS.v],
        ]
    };
    Ok((pick(0), pick(1)))
}

/// `F` of [`attention`] (exact convention), for the finite-difference check.
fn free_energy(
    precision: &dyn Precision,
    mu: &[f64],
    sense: &[f64],
    error: &[f64],
) -> Result<f64, Failure> {
    let cells = precision.cells();
    let replicas = (error.len() / cells) as f64;
    let mut pi = vec![0.0; cells];
    precision
        .precision(mu, sense, &mut pi)
        .map_err(Failure::Run)?;
    Ok((0..cells)
        .map(|c| {
            let e2: f64 = error.iter().skip(c).step_by(cells).map(|v| v * v).sum();
            0.5 * (e2 * pi[c] - replicas * pi[c].ln())
        })
        .sum())
}

fn run() -> Result<(), Failure> {
    let opts = parse_args()?;
    let grid = PixelGrid::paper();
    let cells = grid.cells();

    // The paper's visual precision: (pi_vis / 2) [foveal RBF on the focus +
    // salience RBF on the red centroid], floored. With a grey image there
    // is no red, so under the exact convention only the foveal term remains.
    let precision = VisualPrecisionConfig::default().build(opts.convention, grid.clone(), FOCUS)?;

    // Sense: grey with a darker Gaussian blob; prediction: plain grey.
    // Channel-first RGB: plane r of cell c is at r * cells + c.
    let mut sense = vec![GREY; 3 * cells];
    for c in 0..cells {
        let (x, y) = grid.coords(c);
        let d2 = (x - opts.error.0).powi(2) + (y - opts.error.1).powi(2);
        let blob = (-d2 / (2.0 * BLOB_SIGMA * BLOB_SIGMA)).exp();
        for plane in 0..3 {
            sense[plane * cells + c] -= BLOB_DEPTH * blob;
        }
    }
    let error: Vec<f64> = sense.iter().map(|s| s - GREY).collect();

    let mut mu = [0.0; 3];
    mu[FOCUS.amplitude] = opts.amplitude;
    mu[FOCUS.u] = opts.focus.0;
    mu[FOCUS.v] = opts.focus.1;

    let mut pi = vec![0.0; cells];
    precision
        .precision(&mu, &sense, &mut pi)
        .map_err(Failure::Run)?;
    let (lo, hi, peak_cell) = pi.iter().enumerate().fold(
        (f64::INFINITY, f64::NEG_INFINITY, 0),
        |(lo, hi, arg), (c, &p)| {
            if p > hi {
                (lo.min(p), p, c)
            } else {
                (lo.min(p), hi, arg)
            }
        },
    );
    let peak = grid.coords(peak_cell);

    let (trace, err) = attention(&precision, opts.convention, &mu, &sense, &error, &pi)?;
    let total: Vec<f64> = trace.iter().zip(&err).map(|(t, e)| t + e).collect();

    println!(
        "visual precision ({} convention), focus A = {}, (u_f, v_f) = ({}, {}); error blob at ({}, {})",
        opts.convention, opts.amplitude, opts.focus.0, opts.focus.1, opts.error.0, opts.error.1
    );
    println!(
        "precision range: min {lo:.4}, max {hi:.4} at cell ({:.3}, {:.3}), mean {:.4}",
        peak.0,
        peak.1,
        pi.iter().sum::<f64>() / cells as f64
    );
    println!("attention terms of the focus update (d/dA, d/du_f, d/dv_f):");
    // Entries that are zero by symmetry come out as +-1e-17: print them as 0.
    let clean = |x: f64| if x.abs() < 1e-12 { 0.0 } else { x };
    let row = |name: &str, g: &[f64]| {
        println!(
            "  {name:<32} {:>10.4} {:>10.4} {:>10.4}",
            clean(g[0]),
            clean(g[1]),
            clean(g[2])
        )
    };
    row("error term -1/2 sum |e|^2 dPi", &err);
    row("trace term 1/2 sum dPi / Pi", &trace);
    row("total (-dF/dmu at fixed g)", &total);

    if opts.convention == Convention::Exact {
        // The exact terms are -dF/dmu: check against central differences.
        let h = 1e-5;
        let mut worst: f64 = 0.0;
        for (j, analytic) in total.iter().enumerate() {
            let (mut plus, mut minus) = (mu, mu);
            plus[j] += h;
            minus[j] -= h;
            let fd = -(free_energy(&precision, &plus, &sense, &error)?
                - free_energy(&precision, &minus, &sense, &error)?)
                / (2.0 * h);
            worst = worst.max((fd - analytic).abs() / analytic.abs().max(1.0));
        }
        println!("finite-difference check of -dF/dmu: max relative deviation {worst:.1e}");
    }

    draw(
        &opts,
        &grid,
        &pi,
        (lo, hi),
        (total[1], total[2]),
        (err[1], err[2]),
    )?;
    println!("wrote {}", opts.out.display());
    Ok(())
}

/// Viridis-like colour ramp, `t` in `[0, 1]`.
fn viridis(t: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 5] = [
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
        mix(STOPS[k].0, STOPS[k + 1].0),
        mix(STOPS[k].1, STOPS[k + 1].1),
        mix(STOPS[k].2, STOPS[k + 1].2),
    )
}

/// An arrow of fixed length from `from` along `dir` (image coordinates).
fn arrow(from: (f64, f64), dir: (f64, f64), len: f64) -> Option<Vec<Vec<(f64, f64)>>> {
    let n = dir.0.hypot(dir.1);
    if n.is_nan() || n <= 1e-12 {
        return None;
    }
    let (ux, uy) = (dir.0 / n, dir.1 / n);
    let tip = (from.0 + ux * len, from.1 + uy * len);
    let head = 0.07;
    let wing = |s: f64| {
        (
            tip.0 - head * ux - s * 0.6 * head * uy,
            tip.1 - head * uy + s * 0.6 * head * ux,
        )
    };
    Some(vec![vec![from, tip], vec![wing(1.0), tip, wing(-1.0)]])
}

/// Writes the heat map: the 32 x 32 precision enlarged `SCALE` times, a
/// colour bar, the focus (white cross), the error (red circle), and arrows
/// for the direction of the total focus update (white) and of its error term
/// alone (pink).
fn draw(
    opts: &Options,
    grid: &PixelGrid,
    pi: &[f64],
    (lo, hi): (f64, f64),
    total: (f64, f64),
    err: (f64, f64),
) -> Result<(), Failure> {
    // The font is compiled in; if it could not be parsed, plotters would
    // fail on the first text, which we report as an error below.
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    if let Some(dir) = opts.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| {
            Failure::Run(format!("could not create directory {}: {e}", dir.display()).into())
        })?;
    }
    let (w, h) = (grid.width(), grid.height());
    let map = (w as u32 * SCALE, h as u32 * SCALE);
    let size = (map.0 + 240, map.1 + 125);
    let plot = || -> Result<(), Box<dyn Error>> {
        let root = BitMapBackend::new(&opts.out, size).into_drawing_area();
        root.fill(&WHITE)?;
        let (main, footer) = root.split_vertically(map.1 + 100);
        let (left, right) = main.split_horizontally(map.0 + 80);
        let title = format!(
            "Visual precision ({}), focus ({:.2}, {:.2}), A = {}",
            opts.convention, opts.focus.0, opts.focus.1, opts.amplitude
        );
        let mut chart = ChartBuilder::on(&left)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(-1.0f64..1.0, 1.0f64..-1.0)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("u (normalized, right)")
            .y_desc("v (normalized, down)")
            .label_style(("sans-serif", 13))
            .draw()?;
        let (cw, ch) = (2.0 / w as f64, 2.0 / h as f64);
        let t = |v: f64| if hi > lo { (v - lo) / (hi - lo) } else { 0.5 };
        chart.draw_series(pi.iter().enumerate().map(|(c, &v)| {
            let (x, y) = (-1.0 + (c % w) as f64 * cw, -1.0 + (c / w) as f64 * ch);
            Rectangle::new([(x, y), (x + cw, y + ch)], viridis(t(v)).filled())
        }))?;
        chart.draw_series(std::iter::once(Circle::new(
            opts.error,
            8,
            RGBColor(255, 60, 60).stroke_width(2),
        )))?;
        chart.draw_series(std::iter::once(Cross::new(
            opts.focus,
            7,
            WHITE.stroke_width(3),
        )))?;
        // The total first (long, white), the error term on top (shorter,
        // pink), so both stay visible when they point the same way.
        for (dir, len, colour) in [(total, 0.4, WHITE), (err, 0.25, RGBColor(255, 120, 190))] {
            for line in arrow(opts.focus, dir, len).into_iter().flatten() {
                chart.draw_series(LineSeries::new(line, colour.stroke_width(3)))?;
            }
        }
        // Colour bar, labelled by hand to the right of the bar.
        let top = hi.max(lo + 1e-9);
        let mut bar = ChartBuilder::on(&right)
            .margin_top(40)
            .margin_bottom(52)
            .margin_left(20)
            .margin_right(110)
            .build_cartesian_2d(0.0f64..1.0, lo..top)?;
        let steps = 100;
        bar.draw_series((0..steps).map(|k| {
            let (a, b) = (k as f64 / steps as f64, (k + 1) as f64 / steps as f64);
            let (ya, yb) = (lo + a * (top - lo), lo + b * (top - lo));
            Rectangle::new([(0.0, ya), (1.0, yb)], viridis(a).filled())
        }))?;
        let label = ("sans-serif", 13).into_font().color(&BLACK);
        let (bx, by) = bar.backend_coord(&(1.0, top));
        root.draw(&Text::new("precision", (bx - 30, by - 22), label.clone()))?;
        for k in 0..=5 {
            let v = lo + (top - lo) * k as f64 / 5.0;
            let (x, y) = bar.backend_coord(&(1.0, v));
            root.draw(&PathElement::new(vec![(x, y), (x + 5, y)], BLACK))?;
            root.draw(&Text::new(format!("{v:.3}"), (x + 8, y - 7), label.clone()))?;
        }
        footer.draw(&Text::new(
            "x: focus   o: error blob   white arrow: direction of the focus update   \
             pink arrow: its error term",
            (12, 4),
            ("sans-serif", 14).into_font().color(&BLACK),
        ))?;
        root.present()?;
        Ok(())
    };
    plot().map_err(|e| Failure::Run(format!("could not write {}: {e}", opts.out.display()).into()))
}
