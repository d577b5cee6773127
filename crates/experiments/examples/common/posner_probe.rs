//! The calibration examples' shared run: the Posner task at CTOA 100 (and
//! the reach task if the config asks for it) with the agents of `make`,
//! printing the eccentricity profile beside the reference's, the
//! detections that came at once, the mean RTs and the reach times.

use aif_agent::{Agent, AgentConfig};
use aif_experiments::eccentricity::{
    eccentricity_markdown, eccentricity_profile, posner_main_ctoa_trials, reference_profile,
};
use aif_experiments::experiment::{analyse, run, ExperimentConfig, ShiftRecorder, MAIN_CTOA};
use aif_experiments::protocol::Task;
use aif_experiments::Condition;

pub fn run_and_print(
    config: &ExperimentConfig,
    make: &mut dyn FnMut(&AgentConfig) -> aif_experiments::Result<Agent>,
) -> Result<(), Box<dyn std::error::Error>> {
    let specs = config.plan();
    let mut recorder = ShiftRecorder::default();
    let outcomes = run(config, &specs, make, &mut |_| {}, &mut recorder, None)?;
    let trials = posner_main_ctoa_trials(&outcomes);
    println!(
        "{}",
        eccentricity_markdown(&eccentricity_profile(&trials), &reference_profile()?, 0.35)
    );
    // a detection within the first steps after onset comes from a presence
    // belief already at the threshold, not from the target
    let at_once = trials
        .iter()
        .filter(|(_, rt)| rt.is_some_and(|rt| rt <= 2))
        .count();
    println!("detected within 2 steps of target onset: {at_once} trials");
    // the same medians per condition, our trials against the reference's
    let reference = aif_experiments::reference_data::posner_ctoa100_all()?;
    for c in Condition::ALL {
        let ours: Vec<_> = outcomes
            .iter()
            .filter(|o| {
                matches!(o.spec.task, Task::Posner { condition, ctoa, .. } if ctoa == MAIN_CTOA && condition == c)
            })
            .map(|o| (o.target_distance_px, o.reaction_time))
            .collect();
        let theirs: Vec<_> = reference
            .iter()
            .filter(|(rc, _)| *rc == c)
            .flat_map(|(_, rows)| rows.iter().map(|r| (r.target_distance_px, r.reaction_time)))
            .collect();
        let cells: Vec<String> = eccentricity_profile(&ours)
            .bins
            .iter()
            .zip(eccentricity_profile(&theirs).bins.iter())
            .take(6)
            .map(|(o, t)| {
                let m = |b: &aif_experiments::eccentricity::EccentricityBin| {
                    b.median_rt.map_or("-".to_string(), |m| format!("{m}"))
                };
                format!("{}/{}", m(o), m(t))
            })
            .collect();
        println!(
            "{:>12} medians by bin (ours/ref): {}",
            c.name(),
            cells.join("  ")
        );
    }
    let analysis = analyse(config, &outcomes, &recorder);
    for c in Condition::ALL {
        let cell = analysis.cells[&MAIN_CTOA][&c.key()];
        println!(
            "{}: mean RT {}, misses {:.1}% of {}",
            c.name(),
            one_decimal(cell.mean_rt),
            100.0 * cell.miss_rate,
            cell.trials
        );
    }
    if config.reach_trials > 0 {
        for (mode, time) in &analysis.reach_time {
            let rate = analysis.reach_rate.get(mode).copied().unwrap_or(f64::NAN);
            println!(
                "reach {mode}: mean time {}, reached {:.0}%",
                one_decimal(*time),
                100.0 * rate
            );
        }
        print_reach_bins(&outcomes)?;
    }
    Ok(())
}

/// A mean with one decimal, or "-" where no trial gave one (NaN).
fn one_decimal(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.1}")
    } else {
        "-".into()
    }
}

/// Median reach time of reached trials and the reached share by 4-px bin
/// of target distance, ours beside the reference's logs.
fn print_reach_bins(
    outcomes: &[aif_experiments::TrialOutcome],
) -> Result<(), Box<dyn std::error::Error>> {
    use aif_agent::ActionMode;
    let edges = [0.0, 4.0, 8.0, 12.0, 16.0, f64::INFINITY];
    let cell = |rows: &[(f64, Option<usize>)], lo: f64, hi: f64| {
        let inside: Vec<_> = rows.iter().filter(|(d, _)| *d >= lo && *d < hi).collect();
        let mut reached: Vec<usize> = inside.iter().filter_map(|(_, t)| *t).collect();
        reached.sort_unstable();
        let median = match reached.len() {
            0 => "-".to_string(),
            n if n % 2 == 1 => format!("{}", reached[n / 2]),
            n => format!("{:.1}", (reached[n / 2 - 1] + reached[n / 2]) as f64 / 2.0),
        };
        let share = 100.0 * reached.len() as f64 / inside.len().max(1) as f64;
        format!("{median} ({share:.0}%)")
    };
    for mode in [ActionMode::BottomUp, ActionMode::TopDown] {
        let reference = aif_experiments::reference_data::reach(mode)?;
        let trials: Vec<_> = outcomes
            .iter()
            .filter(|o| matches!(o.spec.task, Task::Reach { mode: m } if m == mode))
            .collect();
        // (label, our time, the reference's time) per row of the table
        type Pick<'a> = (
            &'a str,
            fn(&aif_experiments::TrialOutcome) -> Option<usize>,
            fn(&aif_experiments::reference_data::ReferenceTrial) -> Option<usize>,
        );
        let rows: [Pick; 2] = [
            ("reach", |o| o.reach_time, |r| r.reach_time),
            ("  detection", |o| o.reaction_time, |r| r.reaction_time),
        ];
        for (label, ours_of, theirs_of) in rows {
            let ours: Vec<_> = trials
                .iter()
                .map(|o| (o.target_distance_px, ours_of(o)))
                .collect();
            let theirs: Vec<_> = reference
                .iter()
                .map(|r| (r.target_distance_px, theirs_of(r)))
                .collect();
            let cells: Vec<String> = edges
                .windows(2)
                .map(|w| {
                    format!(
                        "{} / {}",
                        cell(&ours, w[0], w[1]),
                        cell(&theirs, w[0], w[1])
                    )
                })
                .collect();
            println!(
                "{label} {mode:?} by 4-px bin (ours / ref): {}",
                cells.join(" | ")
            );
        }
    }
    Ok(())
}
