//! The findings on the reference's own logs, by the same statistics as
//! ours: what its CTOA-100 and reach data decide at 95%.

use aif_experiments::experiment::{reference_findings, ExperimentConfig};

fn finding(key: &str) -> aif_experiments::experiment::Finding {
    reference_findings(&ExperimentConfig::default())
        .unwrap()
        .into_iter()
        .find(|f| f.key == key)
        .unwrap()
}

#[test]
fn the_reference_logs_decide_findings_one_to_three_and_six() {
    let all = reference_findings(&ExperimentConfig::default()).unwrap();
    assert_eq!(all.len(), 6);
    let tested: Vec<bool> = all.iter().map(|f| f.tested).collect();
    assert_eq!(tested, [true, true, true, false, false, true]);
    // untested ones say why, and are not counted as held
    assert!(all
        .iter()
        .filter(|f| !f.tested)
        .all(|f| !f.held && f.evidence.contains("logs")));
}

/// The reference's endogenous validity effect is 19 steps with a 95%
/// interval that includes 0 (its exogenous one, 32 steps, excludes it), so
/// its own data do not hold finding 1 for both cue types; nor finding 2 for
/// the invalid trials (17 steps, interval through 0).
#[test]
fn the_reference_logs_hold_neither_validity_for_both_cues_nor_exogenous_speed_for_both() {
    let f1 = finding("valid_faster_than_invalid");
    assert!(!f1.held, "{}", f1.evidence);
    assert!(f1.evidence.contains("endogenous 19.0"), "{}", f1.evidence);
    let f2 = finding("exogenous_faster_than_endogenous");
    assert!(!f2.held, "{}", f2.evidence);
    let f3 = finding("rt_grows_with_eccentricity");
    assert!(f3.held, "{}", f3.evidence);
}

#[test]
fn the_reference_reach_logs_hold_the_reach_finding() {
    let f6 = finding("bottom_up_reach_faster");
    assert!(f6.tested && f6.held, "{}", f6.evidence);
}
