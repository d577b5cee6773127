//! A run in which no target is ever detected or reached (possible with a
//! short `max_target_steps`, a broken decoder, or a handful of trials) has
//! no mean RT, no reach time and no rank correlation. The report, the
//! summary files and the figures must say so in words or leave the field
//! empty: no NaN or infinity may reach the user, and nothing may panic.

use aif_experiments::experiment::{analyse, summary_json, ExperimentConfig, ShiftRecorder};
use aif_experiments::report::{report_markdown, write_outputs};
use aif_experiments::runner::TrialOutcome;
use aif_experiments::stats::{mean_difference, paired_difference};

fn assert_no_nan(what: &str, text: &str) {
    for bad in ["NaN", "nan", "inf"] {
        assert!(!text.contains(bad), "{what} contains {bad}:\n{text}");
    }
}

/// Every trial of `config`'s plan 5 px away, with reaction time `rt` and no reach.
fn every_trial(config: &ExperimentConfig, rt: Option<usize>) -> Vec<TrialOutcome> {
    config
        .plan()
        .into_iter()
        .map(|spec| TrialOutcome {
            spec,
            target_distance_px: 5.0,
            reaction_time: rt,
            reach_time: None,
        })
        .collect()
}

#[test]
fn intervals_of_missing_groups_are_described_in_words() {
    let none: [f64; 0] = [];
    let d = mean_difference(&none, &[1.0, 2.0], 0);
    assert!(d.estimate.is_nan(), "{d:?}");
    assert_eq!(d.describe(2), "undefined (a group without values)");
    // One value each: an estimate, but nothing to resample into a spread
    // that would mean anything; the bootstrap of a single value is the value.
    let one = paired_difference(&[3.0], &[1.0], 0);
    assert_eq!(one.describe(1), "2.0 [2.0, 2.0]");
    let mut no_interval = one;
    no_interval.lo = f64::NAN;
    assert_eq!(no_interval.describe(1), "2.0 [no interval: too few values]");
}

#[test]
fn a_run_without_a_single_detection_reports_no_nan() {
    let config = ExperimentConfig {
        trials_per_condition: 3,
        ctoas: vec![100, 600],
        reach_trials: 2,
        ..ExperimentConfig::default()
    };
    let outcomes = every_trial(&config, None);
    let traces = ShiftRecorder::default();
    let analysis = analyse(&config, &outcomes, &traces);
    assert!(analysis.findings.iter().all(|f| !f.held));
    let report = report_markdown(&config, &analysis, None, "header");
    assert_no_nan("report.md", &report);
    // Every finding fails here, so the report says so and points to what was tried.
    let note = report
        .lines()
        .find(|l| l.starts_with("Not held in this run: "))
        .unwrap_or_else(|| panic!("no not-held note:\n{report}"));
    assert_eq!(
        note.matches("; ").count(),
        analysis.findings.len() - 1,
        "{note}"
    );
    assert!(note.contains("docs/findings-not-held.md"), "{note}");
    let json = serde_json::to_string(&summary_json(&config, &analysis)).unwrap();
    assert_no_nan("summary.json", &json);
    let dir = std::env::temp_dir().join(format!("aif-undefined-test-{}", std::process::id()));
    write_outputs(&config, &outcomes, &traces, &analysis, &dir).unwrap();
    for file in ["summary_posner.csv", "summary_reach.csv", "trials.csv"] {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        assert_no_nan(file, &text);
    }
    let posner = std::fs::read_to_string(dir.join("summary_posner.csv")).unwrap();
    assert!(
        posner
            .lines()
            .nth(1)
            .is_some_and(|l| l.ends_with(",,1.0000,3")),
        "an undefined mean is an empty field:\n{posner}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_finding_without_its_trials_is_not_tested_rather_than_not_held() {
    let config = ExperimentConfig {
        trials_per_condition: 3,
        ctoas: vec![100, 600],
        reach_trials: 0,
        ..ExperimentConfig::default()
    };
    let outcomes = every_trial(&config, Some(20));
    let analysis = analyse(&config, &outcomes, &ShiftRecorder::default());
    let reach = analysis
        .findings
        .iter()
        .find(|f| f.key == "bottom_up_reach_faster")
        .unwrap();
    assert!(!reach.tested && !reach.held);
    assert_eq!(reach.verdict(), "not tested");
    assert!(analysis
        .findings
        .iter()
        .filter(|f| f.key != "bottom_up_reach_faster")
        .all(|f| f.tested));
    let json = summary_json(&config, &analysis);
    assert!(
        json["findings"]["bottom_up_reach_faster"].is_null(),
        "{json}"
    );
    assert!(
        json["findings"]["rt_grows_with_eccentricity"].is_boolean(),
        "{json}"
    );
    let report = report_markdown(&config, &analysis, None, "header");
    assert!(report.contains("| not tested |"), "{report}");
    let note = report
        .lines()
        .find(|l| l.starts_with("Not tested in this run"))
        .unwrap_or_else(|| panic!("no not-tested note:\n{report}"));
    assert!(note.contains("bottom-up reaching"), "{note}");
    let not_held = report
        .lines()
        .find(|l| l.starts_with("Not held in this run: "))
        .unwrap_or("");
    assert!(!not_held.contains("bottom-up reaching"), "{not_held}");
}
