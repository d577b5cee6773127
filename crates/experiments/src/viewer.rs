//! One trial seen step by step: the trajectory of every belief entry, the
//! action, summaries of the senses and the free energy ([`TrialTrace`],
//! written as CSV or JSON), and frames that put the sensed image beside the
//! prediction with the position belief as an arrow and the covert focus as
//! a dot ([`render_frame`], [`write_gif`], [`write_frames`]).

use crate::error::{ExperimentError, Result};
use crate::runner::{Phase, Recorder, StepRecord};
use crate::TrialSpec;
use aif_intentions::BeliefLayout as L;
use aif_precision::{PixelGrid, RedRegionCentroid, REDNESS_THRESHOLD};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// Names of the 16 belief entries (MODEL.md section 2), in layout order.
pub const BELIEF_NAMES: [&str; 16] = [
    "cue_u",
    "cue_v",
    "cue_strength",
    "pitch",
    "yaw",
    "z0",
    "z1",
    "z2",
    "z3",
    "z4",
    "z5",
    "z6",
    "z7",
    "focus_amplitude",
    "focus_u",
    "focus_v",
];

/// Where the red is in an image: the largest red region's centroid
/// (normalized coordinates) and its redness mass (about the number of
/// fully red pixels).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct RedSummary {
    /// Centroid `(u, v)`, `None` when nothing is red.
    pub centre: Option<[f64; 2]>,
    /// Redness mass of the region (0 when nothing is red).
    pub mass: f64,
}

impl RedSummary {
    /// Summary of a channel-first 3 x 32 x 32 image.
    pub fn of(image: &[f64]) -> Self {
        let locator = RedRegionCentroid::new(PixelGrid::paper(), REDNESS_THRESHOLD);
        match locator.region(image) {
            Some(r) => RedSummary {
                centre: Some(r.centre),
                mass: r.mass,
            },
            None => RedSummary::default(),
        }
    }
}

/// One step of a trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRow {
    /// Step from the trial's start.
    pub step: usize,
    /// Phase.
    pub phase: Phase,
    /// 0-th order belief after the step (16 entries, [`BELIEF_NAMES`]).
    pub belief: Vec<f64>,
    /// 1st order belief after the step.
    pub velocity: Vec<f64>,
    /// Action `a` (pitch, yaw) after the step.
    pub action: [f64; 2],
    /// Camera orientation the step sensed (pitch, yaw, degrees).
    pub camera: [f64; 2],
    /// Cue sense.
    pub cue: [f64; 3],
    /// Red in the sensed image.
    pub sensed_red: RedSummary,
    /// Red in the predicted image.
    pub predicted_red: RedSummary,
    /// Mean squared visual prediction error of the step.
    pub visual_mse: f64,
    /// Free energy at the step's beliefs and senses (before its update).
    pub free_energy: Option<f64>,
}

/// The images of one step, kept for frames.
#[derive(Debug, Clone)]
pub struct FrameImages {
    /// The sensed image (3 x 32 x 32).
    pub sensed: Vec<f32>,
    /// The prediction (3 x 32 x 32).
    pub predicted: Vec<f32>,
    /// The visual precision (32 x 32).
    pub precision: Vec<f32>,
}

/// Records one trial (the first one it is offered with `trial_id`).
#[derive(Debug, Clone)]
pub struct TrialTrace {
    /// The recorded trial's id.
    pub trial_id: usize,
    /// Whether to keep the images (for frames and GIFs).
    pub keep_images: bool,
    /// The rows, one per step.
    pub rows: Vec<TrajectoryRow>,
    /// The images, one per step when `keep_images`.
    pub images: Vec<FrameImages>,
}

impl TrialTrace {
    /// A recorder for trial `trial_id`.
    pub fn new(trial_id: usize, keep_images: bool) -> Self {
        Self {
            trial_id,
            keep_images,
            rows: Vec::new(),
            images: Vec::new(),
        }
    }

    /// How many steps of `phase` changed belief entry `entry` by at least
    /// `limit` in magnitude (less a relative 1e-9 for rounding), and how
    /// many steps of `phase` there were. With `limit = dt * clip` this
    /// counts the steps whose update the clip cut: when the presence's
    /// steps are at the clip the reaction time is set by the clip, not by
    /// the size of the detection gradient.
    pub fn steps_at_limit(&self, phase: Phase, entry: usize, limit: f64) -> (usize, usize) {
        let mut at_limit = 0;
        let mut total = 0;
        for w in self.rows.windows(2) {
            if w[1].phase != phase {
                continue;
            }
            total += 1;
            let (Some(a), Some(b)) = (w[0].belief.get(entry), w[1].belief.get(entry)) else {
                continue;
            };
            if (b - a).abs() >= limit * (1.0 - 1e-9) {
                at_limit += 1;
            }
        }
        (at_limit, total)
    }

    /// The trajectory as CSV: one header line, one line per step.
    pub fn to_csv(&self) -> String {
        trajectory_csv(&self.rows)
    }

    /// Writes the trajectory as CSV (`.csv`) or JSON (any other extension).
    pub fn write_trajectory(&self, path: &Path) -> Result<()> {
        let text = if path.extension().is_some_and(|e| e == "csv") {
            self.to_csv()
        } else {
            serde_json::to_string_pretty(&self.rows).map_err(|e| ExperimentError::Output {
                path: path.display().to_string(),
                reason: e.to_string(),
            })?
        };
        std::fs::write(path, text).map_err(|e| ExperimentError::Output {
            path: path.display().to_string(),
            reason: e.to_string(),
        })
    }
}

impl Recorder for TrialTrace {
    fn wants(&self, spec: &TrialSpec) -> bool {
        spec.id == self.trial_id
    }
    fn wants_free_energy(&self) -> bool {
        true
    }
    fn record(&mut self, r: &StepRecord<'_>) {
        let sensed: Vec<f64> = r.image.iter().map(|&v| v as f64).collect();
        let visual_mse = r.prediction.map_or(f64::NAN, |p| {
            sensed
                .iter()
                .zip(p)
                .map(|(s, g)| (s - g) * (s - g))
                .sum::<f64>()
                / sensed.len().max(1) as f64
        });
        self.rows.push(TrajectoryRow {
            step: r.step,
            phase: r.phase,
            belief: r.belief.to_vec(),
            velocity: r.velocity.to_vec(),
            action: r.action,
            camera: [r.camera.pitch_deg, r.camera.yaw_deg],
            cue: r.cue,
            sensed_red: RedSummary::of(&sensed),
            predicted_red: r.prediction.map(RedSummary::of).unwrap_or_default(),
            visual_mse,
            free_energy: r.free_energy,
        });
        if self.keep_images {
            self.images.push(FrameImages {
                sensed: r.image.to_vec(),
                predicted: r
                    .prediction
                    .map_or_else(|| vec![0.0; r.image.len()], to_f32),
                precision: r.precision.map_or_else(Vec::new, to_f32),
            });
        }
    }
}

fn to_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x}"))
}

/// The CSV header of [`trajectory_csv`].
pub fn trajectory_header() -> String {
    let mut cols: Vec<String> = vec!["step".into(), "phase".into()];
    cols.extend(BELIEF_NAMES.iter().map(|n| n.to_string()));
    cols.extend(BELIEF_NAMES.iter().map(|n| format!("d_{n}")));
    for c in [
        "action_pitch",
        "action_yaw",
        "camera_pitch",
        "camera_yaw",
        "sense_cue_u",
        "sense_cue_v",
        "sense_cue_strength",
        "sensed_red_u",
        "sensed_red_v",
        "sensed_red_mass",
        "predicted_red_u",
        "predicted_red_v",
        "predicted_red_mass",
        "visual_mse",
        "free_energy",
    ] {
        cols.push(c.into());
    }
    cols.join(",")
}

/// Rows as CSV (empty cells for absent values: no red, no free energy).
pub fn trajectory_csv(rows: &[TrajectoryRow]) -> String {
    let mut s = trajectory_header();
    s.push('\n');
    for r in rows {
        let _ = write!(s, "{},{}", r.step, r.phase.name());
        for v in r.belief.iter().chain(&r.velocity) {
            let _ = write!(s, ",{v}");
        }
        let red = |x: &RedSummary| {
            format!(
                "{},{},{}",
                opt(x.centre.map(|c| c[0])),
                opt(x.centre.map(|c| c[1])),
                x.mass
            )
        };
        let _ = writeln!(
            s,
            ",{},{},{},{},{},{},{},{},{},{},{}",
            r.action[0],
            r.action[1],
            r.camera[0],
            r.camera[1],
            r.cue[0],
            r.cue[1],
            r.cue[2],
            red(&r.sensed_red),
            red(&r.predicted_red),
            r.visual_mse,
            opt(r.free_energy)
        );
    }
    s
}

/// Parses [`trajectory_csv`] output back.
pub fn parse_trajectory_csv(text: &str) -> Result<Vec<TrajectoryRow>> {
    let bad = |line: usize, reason: String| ExperimentError::Invalid {
        key: format!("trajectory line {line}"),
        reason,
    };
    let mut lines = text.lines();
    let header = lines.next().ok_or_else(|| bad(1, "empty file".into()))?;
    if header != trajectory_header() {
        return Err(bad(1, "not a trajectory header".into()));
    }
    let width = header.split(',').count();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let n = i + 2;
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != width {
            return Err(bad(n, format!("{} columns, expected {width}", cells.len())));
        }
        let num = |k: usize| -> Result<f64> {
            cells[k]
                .parse::<f64>()
                .map_err(|e| bad(n, format!("column {}: '{}': {e}", k + 1, cells[k])))
        };
        let maybe = |k: usize| -> Result<Option<f64>> {
            if cells[k].is_empty() {
                Ok(None)
            } else {
                num(k).map(Some)
            }
        };
        let step = cells[0]
            .parse::<usize>()
            .map_err(|e| bad(n, format!("step '{}': {e}", cells[0])))?;
        let phase = match cells[1] {
            "init" => Phase::Init,
            "cue" => Phase::Cue,
            "ctoa" => Phase::Ctoa,
            "target" => Phase::Target,
            other => return Err(bad(n, format!("unknown phase '{other}'"))),
        };
        let belief = (2..18).map(num).collect::<Result<Vec<_>>>()?;
        let velocity = (18..34).map(num).collect::<Result<Vec<_>>>()?;
        let red = |k: usize| -> Result<RedSummary> {
            let (u, v) = (maybe(k)?, maybe(k + 1)?);
            Ok(RedSummary {
                centre: u.zip(v).map(|(u, v)| [u, v]),
                mass: num(k + 2)?,
            })
        };
        rows.push(TrajectoryRow {
            step,
            phase,
            belief,
            velocity,
            action: [num(34)?, num(35)?],
            camera: [num(36)?, num(37)?],
            cue: [num(38)?, num(39)?, num(40)?],
            sensed_red: red(41)?,
            predicted_red: red(44)?,
            visual_mse: num(47)?,
            free_energy: maybe(48)?,
        });
    }
    Ok(rows)
}

/// Pixels per image pixel in a frame.
pub const FRAME_SCALE: u32 = 8;
const PANEL: u32 = 32 * FRAME_SCALE;
const MARGIN: u32 = 16;
const HEADER: u32 = 44;
const FOOTER: u32 = 28;
/// Frame size in pixels (width, height).
pub const FRAME_SIZE: (u32, u32) = (3 * MARGIN + 2 * PANEL, HEADER + PANEL + FOOTER);

fn to_pixel(n: f64) -> f64 {
    ((n + 1.0) * 16.0).clamp(-4.0, 36.0)
}

fn draw_err<E: std::fmt::Debug>(e: E) -> ExperimentError {
    ExperimentError::Output {
        path: "frame".into(),
        reason: format!("{e:?}"),
    }
}

/// Draws one frame (RGB, [`FRAME_SIZE`]): the sensed image (left) and the
/// prediction (right), each enlarged [`FRAME_SCALE`] times, with the
/// position belief `(z0, z1)` as an arrow from the image centre, the covert
/// focus as a dot whose radius follows the amplitude `A`, and the phase and
/// step written above.
pub fn render_frame(row: &TrajectoryRow, images: &FrameImages, title: &str) -> Result<Vec<u8>> {
    crate::figures::ensure_font();
    let (w, h) = FRAME_SIZE;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let text = TextStyle::from(("sans-serif", 16).into_font()).color(&BLACK);
        let small = TextStyle::from(("sans-serif", 14).into_font()).color(&BLACK);
        let b = &row.belief;
        let line1 = format!("{title}   phase {}   step {}", row.phase.name(), row.step);
        let line2 = format!(
            "z = ({:+.2}, {:+.2})  presence {:+.2}   focus A {:.2} at ({:+.2}, {:+.2})",
            b[L::LATENT.start],
            b[L::LATENT.start + 1],
            b[L::LATENT.start + 2],
            b[L::FOCUS_AMPLITUDE],
            b[L::FOCUS_U],
            b[L::FOCUS_V]
        );
        root.draw_text(&line1, &text, (MARGIN as i32, 4))
            .map_err(draw_err)?;
        root.draw_text(&line2, &small, (MARGIN as i32, 24))
            .map_err(draw_err)?;
        for (k, (img, label)) in [
            (&images.sensed, "sensed image"),
            (&images.predicted, "prediction g(mu)"),
        ]
        .into_iter()
        .enumerate()
        {
            let x0 = (MARGIN + k as u32 * (PANEL + MARGIN)) as i32;
            let y0 = HEADER as i32;
            for py in 0..32usize {
                for px in 0..32usize {
                    let c = py * 32 + px;
                    let ch = |p: usize| {
                        let v = img.get(p * 1024 + c).copied().unwrap_or(0.0);
                        (v.clamp(0.0, 1.0) * 255.0).round() as u8
                    };
                    let s = FRAME_SCALE as i32;
                    let (x, y) = (x0 + px as i32 * s, y0 + py as i32 * s);
                    root.draw(&Rectangle::new(
                        [(x, y), (x + s, y + s)],
                        RGBColor(ch(0), ch(1), ch(2)).filled(),
                    ))
                    .map_err(draw_err)?;
                }
            }
            let at = |u: f64, v: f64| {
                (
                    x0 + (to_pixel(u) * FRAME_SCALE as f64).round() as i32,
                    y0 + (to_pixel(v) * FRAME_SCALE as f64).round() as i32,
                )
            };
            // Covert focus: a dot sized by the amplitude.
            let focus = at(b[L::FOCUS_U], b[L::FOCUS_V]);
            let radius = (3.0 + 12.0 * b[L::FOCUS_AMPLITUDE].clamp(0.0, 1.0)).round() as i32;
            root.draw(&Circle::new(
                focus,
                radius,
                RGBColor(255, 200, 0).mix(0.8).filled(),
            ))
            .map_err(draw_err)?;
            root.draw(&Circle::new(focus, radius, BLACK.stroke_width(1)))
                .map_err(draw_err)?;
            // Position belief: arrow from the centre.
            let centre = at(0.0, 0.0);
            let tip = at(b[L::LATENT.start], b[L::LATENT.start + 1]);
            let arrow = RGBColor(20, 60, 200);
            root.draw(&PathElement::new(vec![centre, tip], arrow.stroke_width(3)))
                .map_err(draw_err)?;
            let (dx, dy) = ((tip.0 - centre.0) as f64, (tip.1 - centre.1) as f64);
            let len = dx.hypot(dy);
            if len > 4.0 {
                let (ux, uy) = (dx / len, dy / len);
                let head = |side: f64| {
                    (
                        tip.0 - (10.0 * ux - side * 6.0 * uy).round() as i32,
                        tip.1 - (10.0 * uy + side * 6.0 * ux).round() as i32,
                    )
                };
                root.draw(&Polygon::new(
                    vec![tip, head(1.0), head(-1.0)],
                    arrow.filled(),
                ))
                .map_err(draw_err)?;
            }
            root.draw_text(label, &small, (x0, y0 + PANEL as i32 + 6))
                .map_err(draw_err)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(buf)
}

fn require_images(trace: &TrialTrace) -> Result<()> {
    if trace.images.len() != trace.rows.len() || trace.rows.is_empty() {
        return Err(ExperimentError::Invalid {
            key: "trial trace".into(),
            reason: "no images recorded (record with keep_images)".into(),
        });
    }
    Ok(())
}

/// Renders every `stride`-th step of `trace` and hands each frame's RGB
/// buffer to `put`; returns the number of frames. The trace must hold its
/// images (recorded with `keep_images`).
fn each_frame(
    trace: &TrialTrace,
    title: &str,
    stride: usize,
    progress: &mut dyn FnMut(usize, usize),
    mut put: impl FnMut(&TrajectoryRow, Vec<u8>) -> Result<()>,
) -> Result<usize> {
    require_images(trace)?;
    let total = trace.rows.len().div_ceil(stride.max(1));
    let mut frames = 0;
    for i in (0..trace.rows.len()).step_by(stride.max(1)) {
        put(
            &trace.rows[i],
            render_frame(&trace.rows[i], &trace.images[i], title)?,
        )?;
        frames += 1;
        progress(frames, total);
    }
    Ok(frames)
}

/// Draws one frame's RGB buffer on `root` and presents it (`path` names
/// the file in errors).
fn draw_frame<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rgb: Vec<u8>,
    path: &Path,
) -> Result<()> {
    let out = |e: String| ExperimentError::Output {
        path: path.display().to_string(),
        reason: e,
    };
    root.draw(
        &BitMapElement::<(i32, i32)>::with_owned_buffer((0, 0), FRAME_SIZE, rgb)
            .ok_or_else(|| out("frame buffer of the wrong size".into()))?,
    )
    .map_err(|e| out(format!("{e:?}")))?;
    root.present().map_err(|e| out(format!("{e:?}")))
}

/// Writes an animated GIF of every `stride`-th step (`delay_ms` per frame).
pub fn write_gif(
    trace: &TrialTrace,
    title: &str,
    stride: usize,
    delay_ms: u32,
    path: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<usize> {
    let root = BitMapBackend::gif(path, FRAME_SIZE, delay_ms)
        .map_err(|e| ExperimentError::Output {
            path: path.display().to_string(),
            reason: format!("{e:?}"),
        })?
        .into_drawing_area();
    each_frame(trace, title, stride, progress, |_, rgb| {
        draw_frame(&root, rgb, path)
    })
}

/// Writes every `stride`-th step as `DIR/frame_00000.png`, ...
pub fn write_frames(
    trace: &TrialTrace,
    title: &str,
    stride: usize,
    dir: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<usize> {
    require_images(trace)?;
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::Output {
        path: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    each_frame(trace, title, stride, progress, |row, rgb| {
        let path = dir.join(format!("frame_{:05}.png", row.step));
        let root = BitMapBackend::new(&path, FRAME_SIZE).into_drawing_area();
        draw_frame(&root, rgb, &path)
    })
}
