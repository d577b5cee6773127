//! Outputs of a run: per-trial and summary CSVs, `summary.json`, figures
//! and `report.md`.

use crate::error::{ExperimentError, Result};
use crate::experiment::{
    paper_mean_rt, reference_findings, summary_json, Analysis, ExperimentConfig, ShiftRecorder,
    MAIN_CTOA,
};
use crate::figures::{write_heat_map, write_line_chart, Dash, LineChart, Series, PALETTE};
use crate::protocol::{Condition, CueKind, Task};
use crate::runner::TrialOutcome;
use crate::stats::{gaussian_smooth, mean};
use aif_agent::ActionMode;
use std::fmt::Write as _;
use std::path::Path;

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|source| ExperimentError::Io {
        path: path.display().to_string(),
        source,
    })
}

fn task_name(t: &Task) -> (String, String) {
    match t {
        Task::Posner {
            condition, ctoa, ..
        } => (condition.name().to_string(), ctoa.to_string()),
        Task::Reach { mode } => (
            match mode {
                ActionMode::BottomUp => "reach-bottom-up",
                ActionMode::TopDown => "reach-top-down",
                ActionMode::None => "reach-none",
            }
            .to_string(),
            String::new(),
        ),
    }
}

/// Per-trial CSV.
pub fn trials_csv(outcomes: &[TrialOutcome]) -> String {
    let mut s = String::from("trial,condition,ctoa,cue_x,cue_y,cue_z,target_x,target_y,target_z,target_distance_px,rt,reach_time\n");
    for o in outcomes {
        let (name, ctoa) = task_name(&o.spec.task);
        let c = o.spec.cue_position;
        let t = o.spec.target_position;
        let opt = |v: Option<usize>| v.map_or(String::from("miss"), |v| v.to_string());
        let (rt, reach) = match o.spec.task {
            Task::Posner { .. } => (opt(o.reaction_time), String::new()),
            Task::Reach { .. } => (opt(o.reaction_time), opt(o.reach_time)),
        };
        let _ = writeln!(
            s,
            "{},{name},{ctoa},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.3},{rt},{reach}",
            o.spec.id, c[0], c[1], c[2], t[0], t[1], t[2], o.target_distance_px
        );
    }
    s
}

fn posner_points(outcomes: &[TrialOutcome], c: Condition, max_px: f64) -> (Vec<f64>, Vec<f64>) {
    let mut pts: Vec<(f64, f64)> = outcomes
        .iter()
        .filter(|o| {
            o.spec.task
                == Task::Posner {
                    condition: c,
                    ctoa: MAIN_CTOA,
                    action: ActionMode::None,
                }
        })
        .filter_map(|o| o.reaction_time.map(|r| (o.target_distance_px, r as f64)))
        .filter(|(d, _)| *d < max_px)
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts.into_iter().unzip()
}

fn reach_points(
    outcomes: &[TrialOutcome],
    mode: ActionMode,
    max_px: f64,
    max_t: usize,
) -> (Vec<f64>, Vec<f64>) {
    let mut pts: Vec<(f64, f64)> = outcomes
        .iter()
        .filter(|o| o.spec.task == Task::Reach { mode })
        .filter_map(|o| {
            o.reach_time
                .filter(|&r| r <= max_t)
                .map(|r| (o.target_distance_px, r as f64))
        })
        .filter(|(d, _)| *d < max_px)
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts.into_iter().unzip()
}

fn smoothed_with_mean(
    label: &str,
    x: &[f64],
    y: &[f64],
    colour: (u8, u8, u8),
    dash: Dash,
) -> [Series; 2] {
    let sm = gaussian_smooth(y, 2.0);
    let m = mean(y);
    let (x0, x1) = (
        x.first().copied().unwrap_or(0.0),
        x.last().copied().unwrap_or(1.0),
    );
    [
        Series {
            label: label.into(),
            points: x.iter().copied().zip(sm).collect(),
            colour,
            dash,
            width: 2,
        },
        Series {
            label: String::new(),
            points: vec![(x0, m), (x1, m)],
            colour,
            dash,
            width: 3,
        },
    ]
}

/// Writes the figures of a run into `dir`.
pub fn write_figures(
    config: &ExperimentConfig,
    outcomes: &[TrialOutcome],
    traces: &ShiftRecorder,
    dir: &Path,
) -> Result<()> {
    let dashes = [Dash::Solid, Dash::Dashed, Dash::Dotted, Dash::Dashed];
    // RT vs distance (CTOA 100, distance < 12 px).
    let mut chart = LineChart {
        title: format!("Reaction time vs target distance (CTOA {MAIN_CTOA})"),
        x_label: "Target distance from focus point (px)".into(),
        y_label: "Reaction time (steps)".into(),
        ..Default::default()
    };
    for (k, c) in Condition::ALL.iter().enumerate() {
        let (x, y) = posner_points(outcomes, *c, 12.0);
        chart
            .series
            .extend(smoothed_with_mean(c.name(), &x, &y, PALETTE[k], dashes[k]));
    }
    write_line_chart(&chart, &dir.join("rt_vs_distance"))?;
    // RT histogram at CTOA 100, ours against the reference's logs.
    if let Ok(reference) = crate::eccentricity::reference_trials() {
        let ours: Vec<Option<usize>> = crate::eccentricity::posner_main_ctoa_trials(outcomes)
            .into_iter()
            .map(|(_, rt)| rt)
            .collect();
        let theirs: Vec<Option<usize>> = reference.into_iter().map(|(_, rt)| rt).collect();
        crate::figures::write_rt_histogram(
            &format!("Reaction times at CTOA {MAIN_CTOA}, four conditions pooled"),
            &ours,
            &theirs,
            &dir.join("rt_histogram"),
        )?;
    }
    // RT vs CTOA.
    let mut chart = LineChart {
        title: "Mean reaction time vs CTOA".into(),
        x_label: "Cue-target onset asynchrony (steps)".into(),
        y_label: "Reaction time (steps)".into(),
        ..Default::default()
    };
    for (k, c) in Condition::ALL.iter().enumerate() {
        let pts = config
            .ctoas
            .iter()
            .map(|&ctoa| {
                let rts: Vec<f64> = outcomes
                    .iter()
                    .filter(|o| {
                        o.spec.task
                            == Task::Posner {
                                condition: *c,
                                ctoa,
                                action: ActionMode::None,
                            }
                    })
                    .filter_map(|o| o.reaction_time.map(|r| r as f64))
                    .collect();
                (ctoa as f64, mean(&rts))
            })
            .collect();
        chart.series.push(Series {
            label: c.name().into(),
            points: pts,
            colour: PALETTE[k],
            dash: dashes[k],
            width: 3,
        });
    }
    write_line_chart(&chart, &dir.join("rt_vs_ctoa"))?;
    // Covert-shift traces: the first valid main-CTOA trial of each cue type.
    let tl = &config.timeline;
    let mut chart = LineChart {
        title: "Covert focus (dashed) and position belief (solid), valid trials".into(),
        x_label: "Simulation time (steps)".into(),
        y_label: "Distance from centre (px)".into(),
        vlines: vec![
            tl.init_steps as f64,
            (tl.init_steps + tl.cue_steps) as f64,
            (tl.init_steps + tl.cue_steps + MAIN_CTOA) as f64,
        ],
        ..Default::default()
    };
    for (k, cue) in [CueKind::Endogenous, CueKind::Exogenous].iter().enumerate() {
        if let Some(t) = traces.traces.values().find(|t| t.cue == Some(*cue)) {
            let colour = if k == 0 { PALETTE[0] } else { PALETTE[3] };
            let name = if k == 0 { "endogenous" } else { "exogenous" };
            let pts = |v: &[f64]| {
                v.iter()
                    .enumerate()
                    .map(|(s, d)| (s as f64, *d))
                    .collect::<Vec<_>>()
            };
            chart.series.push(Series {
                label: name.into(),
                points: pts(&t.belief_px),
                colour,
                dash: Dash::Solid,
                width: 2,
            });
            chart.series.push(Series {
                label: String::new(),
                points: pts(&t.focus_px),
                colour,
                dash: Dash::Dashed,
                width: 2,
            });
            let end = t.belief_px.len() as f64;
            chart.series.push(Series {
                label: String::new(),
                points: vec![(0.0, t.target_px), (end, t.target_px)],
                colour: (200, 30, 30),
                dash: Dash::Dotted,
                width: 1,
            });
        }
    }
    write_line_chart(&chart, &dir.join("covert_shift"))?;
    // Reach time vs distance.
    let mut chart = LineChart {
        title: "Reach time vs initial target distance".into(),
        x_label: "Target distance from focus point (px)".into(),
        y_label: "Reach time (steps)".into(),
        ..Default::default()
    };
    let (x, y) = reach_points(outcomes, ActionMode::BottomUp, 16.0, tl.max_target_steps);
    chart.series.extend(smoothed_with_mean(
        "bottom-up action",
        &x,
        &y,
        PALETTE[0],
        Dash::Solid,
    ));
    let (x, y) = reach_points(outcomes, ActionMode::TopDown, f64::INFINITY, 500);
    chart.series.extend(smoothed_with_mean(
        "top-down action",
        &x,
        &y,
        PALETTE[3],
        Dash::Dotted,
    ));
    write_line_chart(&chart, &dir.join("reach_vs_distance"))?;
    Ok(())
}

/// Writes the precision-figure map (values per pixel, the update arrow).
pub fn write_precision_figure(
    values: &[f64],
    focus: (f64, f64),
    error: (f64, f64),
    mu_dot_u: f64,
    dir: &Path,
) -> Result<()> {
    let tip = (focus.0 + mu_dot_u.clamp(-1.0, 1.0) * 0.5, focus.1);
    write_heat_map(
        &format!(
            "Visual precision, focus ({:.2}, {:.2}); mu_dot_u = {mu_dot_u:.3}",
            focus.0, focus.1
        ),
        values,
        32,
        (focus, tip),
        &[error],
        &dir.join("precision_map"),
    )
}

/// Relative tolerance of the eccentricity profile's medians against the
/// reference's, in every bin up to 10 px (the fidelity target).
pub const ECCENTRICITY_MEDIAN_TOLERANCE: f64 = 0.35;

/// `report.md`: our numbers beside the paper's and the findings.
pub fn report_markdown(
    config: &ExperimentConfig,
    analysis: &Analysis,
    other: Option<(&ExperimentConfig, &Analysis)>,
    header: &str,
) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Reproduction report\n\n{header}\n");
    let _ = writeln!(s, "Default convention: **{}**. Posner: {} trials per condition and CTOA, CTOAs {:?}; reach: {} trials per action mode; seed {}.\n",
        config.agent.convention, config.trials_per_condition, config.ctoas, config.reach_trials, config.seed);
    s.push_str(&tables(config, analysis));
    s.push_str(&reference_findings_table(config, analysis));
    let not_held: Vec<&str> = analysis
        .findings
        .iter()
        .filter(|f| f.tested && !f.held)
        .map(|f| f.claim.as_str())
        .collect();
    let not_tested: Vec<&str> = analysis
        .findings
        .iter()
        .filter(|f| !f.tested)
        .map(|f| f.claim.as_str())
        .collect();
    if !not_tested.is_empty() {
        let _ = writeln!(
            s,
            "\nNot tested in this run (no trials decide them): {}.",
            not_tested.join("; ")
        );
    }
    if !not_held.is_empty() {
        let _ = writeln!(
            s,
            "\nNot held in this run: {}. Each is decided by the statistic written beside it, fixed before the runs. What was tried about the findings the default configuration does not hold, with the measurements, is in `docs/findings-not-held.md` of the project's repository.",
            not_held.join("; ")
        );
    }
    if let Some((oc, oa)) = other {
        let _ = writeln!(s, "\n## The other convention: {}\n\n{} trials per condition and CTOA, {} reach trials per mode.\n", oc.agent.convention, oc.trials_per_condition, oc.reach_trials);
        s.push_str(&tables(oc, oa));
    }
    s
}

fn fmt(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.2}")
    } else {
        "n/a".into()
    }
}

/// A summary CSV field: the value with `digits` decimals, or empty where it
/// is undefined (e.g. the mean RT of a condition without a detected trial),
/// which CSV readers take as missing.
fn csv_number(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        String::new()
    }
}

fn tables(config: &ExperimentConfig, a: &Analysis) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "### Posner task, CTOA {MAIN_CTOA} (mean RT over detected trials, steps)\n"
    );
    let _ = writeln!(
        s,
        "| condition | ours | paper | ours / paper | miss rate |\n|---|---|---|---|---|"
    );
    if let Some(row) = a.cells.get(&MAIN_CTOA) {
        for c in Condition::ALL {
            let cell = row[&c.key()];
            let p = paper_mean_rt(c);
            let _ = writeln!(
                s,
                "| {} | {} | {p:.2} | {} | {:.1}% |",
                c.name(),
                fmt(cell.mean_rt),
                fmt(cell.mean_rt / p),
                100.0 * cell.miss_rate
            );
        }
    }
    let _ = writeln!(s, "\nThe paper reports misses of 5-13% per condition.\n");
    match crate::eccentricity::reference_profile() {
        Ok(reference) => {
            let _ = writeln!(
                s,
                "{}",
                crate::eccentricity::eccentricity_markdown(
                    &a.eccentricity,
                    &reference,
                    ECCENTRICITY_MEDIAN_TOLERANCE
                )
            );
        }
        Err(e) => {
            let _ = writeln!(s, "(the reference's logs could not be read: {e})\n");
        }
    }
    let _ = writeln!(s, "### CTOA sweep (mean RT / miss rate)\n");
    let _ = write!(s, "| CTOA |");
    for c in Condition::ALL {
        let _ = write!(s, " {} |", c.name());
    }
    let _ = writeln!(s, "\n|---|---|---|---|---|");
    for (ctoa, row) in &a.cells {
        let _ = write!(s, "| {ctoa} |");
        for c in Condition::ALL {
            let cell = row[&c.key()];
            let _ = write!(
                s,
                " {} / {:.0}% |",
                fmt(cell.mean_rt),
                100.0 * cell.miss_rate
            );
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s, "\n### Reach task\n\n| action | mean reach time (ours) | paper | reached (all trials) |\n|---|---|---|---|");
    let _ = writeln!(
        s,
        "| bottom-up (distance < 16 px) | {} | 99.21 | {:.1}% |",
        fmt(a.reach_time["bottom_up"]),
        100.0 * a.reach_rate["bottom_up"]
    );
    let _ = writeln!(
        s,
        "| top-down (reached within 500 steps) | {} | 278.42 | {:.1}% |",
        fmt(a.reach_time["top_down"]),
        100.0 * a.reach_rate["top_down"]
    );
    let _ = writeln!(
        s,
        "\n### Findings (each decided at 95%)\n\n| finding | held | statistic |\n|---|---|---|"
    );
    for f in &a.findings {
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            f.claim,
            match f.verdict() {
                "held" => "**held**",
                other => other,
            },
            f.evidence
        );
    }
    let _ = config;
    s
}

/// Our findings beside the same statistics on the reference's own logs.
fn reference_findings_table(config: &ExperimentConfig, analysis: &Analysis) -> String {
    let mut s = String::from(
        "\n### The same statistics on the reference's own logs (CTOA 100 and the reach task)\n\n",
    );
    let reference = match reference_findings(config) {
        Ok(r) => r,
        Err(e) => {
            let _ = writeln!(s, "The reference's logs could not be read: {e}.");
            return s;
        }
    };
    s.push_str("| finding | ours | the reference's logs | the reference's statistic |\n|---|---|---|---|\n");
    for (ours, theirs) in analysis.findings.iter().zip(&reference) {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            ours.claim,
            ours.verdict(),
            theirs.verdict(),
            theirs.evidence
        );
    }
    s
}

/// Writes every output of a run into `dir`.
pub fn write_outputs(
    config: &ExperimentConfig,
    outcomes: &[TrialOutcome],
    traces: &ShiftRecorder,
    analysis: &Analysis,
    dir: &Path,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    write(&dir.join("trials.csv"), &trials_csv(outcomes))?;
    let mut s = String::from("ctoa,condition,mean_rt,miss_rate,trials\n");
    for (ctoa, row) in &analysis.cells {
        for (k, c) in row {
            let _ = writeln!(
                s,
                "{ctoa},{k},{},{},{}",
                csv_number(c.mean_rt, 3),
                csv_number(c.miss_rate, 4),
                c.trials
            );
        }
    }
    write(&dir.join("summary_posner.csv"), &s)?;
    let mut s = String::from("action,mean_reach_time,reach_rate\n");
    for k in ["bottom_up", "top_down"] {
        let _ = writeln!(
            s,
            "{k},{},{}",
            csv_number(analysis.reach_time[k], 3),
            csv_number(analysis.reach_rate[k], 4)
        );
    }
    write(&dir.join("summary_reach.csv"), &s)?;
    let json = serde_json::to_string_pretty(&summary_json(config, analysis)).map_err(|e| {
        ExperimentError::Invalid {
            key: "summary".into(),
            reason: e.to_string(),
        }
    })?;
    write(&dir.join("summary.json"), &json)?;
    write_figures(config, outcomes, traces, dir)
}
