//! Detection by target eccentricity: trials binned by the target's distance
//! from the image centre (2 px bins), with the trial count, the detected
//! count, the median reaction time of the detected trials and the miss rate
//! per bin; the comparison of our profile with the reference's (MODEL.md
//! section 10) and the acceptance checks on it.
//!
//! The reference's profile pools its four CTOA-100 Posner logs, every row
//! (the first rows kept, misses counted): that reproduces the table of
//! MODEL.md section 10 exactly (800 trials). The paper's mean filter
//! ([`crate::reference_data::paper_filter`]) would drop the first row of
//! each log (796 trials) and every miss.

use crate::error::Result;
use crate::experiment::MAIN_CTOA;
use crate::protocol::Task;
use crate::reference_data;
use crate::runner::TrialOutcome;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Width of a distance bin, px.
pub const BIN_WIDTH_PX: f64 = 2.0;

/// The bins of width [`BIN_WIDTH_PX`] cover 0 to this distance (px); farther
/// targets share one open bin, present only when it holds a trial.
pub const BINNED_RANGE_PX: f64 = 16.0;

/// Check (a) compares medians in the bins that end at or before this distance (px).
pub const MEDIAN_CHECK_MAX_PX: f64 = 10.0;

/// Check (b): the miss rate at 10-12 px must lie in this range (inclusive).
pub const MISS_RATE_10_12_RANGE: (f64, f64) = (0.2, 0.6);

/// Check (c): at least this share of the trials beyond 12 px must be misses.
pub const MIN_MISS_RATE_BEYOND_12: f64 = 0.8;

const CLOSED_BINS: usize = 8;
const BIN_10_12_LO_PX: f64 = 10.0;
const BEYOND_12_PX: f64 = 12.0;

/// One distance bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EccentricityBin {
    /// `< 2`, `2-4`, ..., `14-16`, `>= 16`.
    pub label: String,
    /// Lower edge, px (the first bin also takes any distance below it).
    pub lo_px: f64,
    /// Upper edge, px (exclusive); `None` for the open bin beyond 16 px.
    pub hi_px: Option<f64>,
    /// Trials whose target lies in the bin.
    pub trials: usize,
    /// Of those, the detected ones.
    pub detected: usize,
    /// Median reaction time of the detected trials, steps (the mean of the
    /// two middle values for an even count); `None` when none was detected.
    pub median_rt: Option<f64>,
    /// Misses / trials; `None` for an empty bin.
    pub miss_rate: Option<f64>,
}

impl EccentricityBin {
    /// Trials of the bin that were missed.
    pub fn misses(&self) -> usize {
        self.trials - self.detected
    }
}

/// The detection profile of a set of trials.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EccentricityProfile {
    /// The eight bins up to 16 px, then the open bin if it holds a trial.
    pub bins: Vec<EccentricityBin>,
    /// Trials with a NaN distance, which fit no bin.
    pub unplaced: usize,
}

fn bin_label(k: usize) -> String {
    let lo = k as f64 * BIN_WIDTH_PX;
    match k {
        0 => format!("< {BIN_WIDTH_PX}"),
        k if k < CLOSED_BINS => format!("{lo}-{}", lo + BIN_WIDTH_PX),
        _ => format!(">= {BINNED_RANGE_PX}"),
    }
}

fn bin_index(distance_px: f64) -> Option<usize> {
    if distance_px.is_nan() {
        None
    } else if distance_px < BIN_WIDTH_PX {
        Some(0)
    } else {
        Some(((distance_px / BIN_WIDTH_PX).floor() as usize).min(CLOSED_BINS))
    }
}

fn median(mut v: Vec<usize>) -> Option<f64> {
    v.sort_unstable();
    let n = v.len();
    match n {
        0 => None,
        n if n % 2 == 1 => Some(v[n / 2] as f64),
        n => Some((v[n / 2 - 1] + v[n / 2]) as f64 / 2.0),
    }
}

/// The profile of trials given as (target distance from the image centre in
/// px, reaction time; `None` = miss).
pub fn eccentricity_profile(trials: &[(f64, Option<usize>)]) -> EccentricityProfile {
    let mut groups: Vec<Vec<Option<usize>>> = vec![Vec::new(); CLOSED_BINS + 1];
    let mut unplaced = 0;
    for &(d, rt) in trials {
        match bin_index(d) {
            Some(k) => groups[k].push(rt),
            None => unplaced += 1,
        }
    }
    let bins = groups
        .iter()
        .enumerate()
        .filter(|(k, g)| *k < CLOSED_BINS || !g.is_empty())
        .map(|(k, g)| make_bin(k, g))
        .collect();
    EccentricityProfile { bins, unplaced }
}

/// Bin `k` of the trials `rts` (reaction times; `None` = miss).
fn make_bin(k: usize, rts: &[Option<usize>]) -> EccentricityBin {
    let lo = k as f64 * BIN_WIDTH_PX;
    let detected: Vec<usize> = rts.iter().flatten().copied().collect();
    EccentricityBin {
        label: bin_label(k),
        lo_px: lo,
        hi_px: (k < CLOSED_BINS).then_some(lo + BIN_WIDTH_PX),
        trials: rts.len(),
        detected: detected.len(),
        miss_rate: (!rts.is_empty())
            .then(|| (rts.len() - detected.len()) as f64 / rts.len() as f64),
        median_rt: median(detected),
    }
}

/// Our Posner trials at the main CTOA (100), the four conditions pooled, as
/// (target distance px, reaction time).
pub fn posner_main_ctoa_trials(outcomes: &[TrialOutcome]) -> Vec<(f64, Option<usize>)> {
    outcomes
        .iter()
        .filter(|o| matches!(o.spec.task, Task::Posner { ctoa, .. } if ctoa == MAIN_CTOA))
        .map(|o| (o.target_distance_px, o.reaction_time))
        .collect()
}

/// The reference's CTOA-100 trials, the four conditions pooled, every row.
pub fn reference_trials() -> Result<Vec<(f64, Option<usize>)>> {
    Ok(reference_data::posner_ctoa100_all()?
        .into_iter()
        .flat_map(|(_, rows)| rows)
        .map(|r| (r.target_distance_px, r.reaction_time))
        .collect())
}

/// The reference's profile (the table of MODEL.md section 10).
pub fn reference_profile() -> Result<EccentricityProfile> {
    Ok(eccentricity_profile(&reference_trials()?))
}

/// `{"ours": profile, "reference": profile}` for `summary.json`'s
/// `eccentricity_profile` key.
pub fn profile_json(
    ours: &EccentricityProfile,
    reference: &EccentricityProfile,
) -> serde_json::Value {
    let value =
        |p: &EccentricityProfile| serde_json::to_value(p).unwrap_or(serde_json::Value::Null);
    serde_json::json!({ "ours": value(ours), "reference": value(reference) })
}

/// One bin of both profiles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BinComparison {
    /// Bin label (`< 2`, `2-4`, ...).
    pub label: String,
    /// Lower edge, px.
    pub lo_px: f64,
    /// Upper edge, px; `None` for the open bin.
    pub hi_px: Option<f64>,
    /// Our trials in the bin.
    pub ours_trials: usize,
    /// The reference's trials in the bin.
    pub reference_trials: usize,
    /// Our median RT of detected trials.
    pub ours_median_rt: Option<f64>,
    /// The reference's median RT of detected trials.
    pub reference_median_rt: Option<f64>,
    /// Ours / reference of the medians; `None` unless both exist.
    pub median_ratio: Option<f64>,
    /// Our miss rate.
    pub ours_miss_rate: Option<f64>,
    /// The reference's miss rate.
    pub reference_miss_rate: Option<f64>,
}

/// The three acceptance checks of the eccentricity profile, with the numbers
/// that decide them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AcceptanceChecks {
    /// (a) The relative tolerance on the medians: |ours / reference - 1| <= it.
    pub median_tolerance: f64,
    /// (a) Bins up to 10 px where the reference has a median.
    pub median_bins_compared: usize,
    /// (a) Of those, bins where we have no median (no detected trial); each fails.
    pub median_bins_missing: usize,
    /// (a) The bin whose ratio lies farthest from 1, and that ratio.
    pub worst_median_ratio: Option<(String, f64)>,
    /// (a) Every compared bin has our median within the tolerance (false
    /// when no bin could be compared).
    pub medians_within_tolerance: bool,
    /// (b) Our miss rate at 10-12 px; `None` when we have no trial there.
    pub miss_rate_10_12: Option<f64>,
    /// (b) The reference's miss rate at 10-12 px.
    pub reference_miss_rate_10_12: Option<f64>,
    /// (b) Our miss rate at 10-12 px lies in [`MISS_RATE_10_12_RANGE`].
    pub miss_rate_10_12_in_range: bool,
    /// (c) Our trials beyond 12 px.
    pub trials_beyond_12: usize,
    /// (c) Our miss rate over them; `None` when there are none.
    pub miss_rate_beyond_12: Option<f64>,
    /// (c) The reference's miss rate beyond 12 px.
    pub reference_miss_rate_beyond_12: Option<f64>,
    /// (c) At least [`MIN_MISS_RATE_BEYOND_12`] of our trials beyond 12 px missed.
    pub misses_beyond_12: bool,
}

impl AcceptanceChecks {
    /// All three checks hold.
    pub fn all_hold(&self) -> bool {
        self.medians_within_tolerance && self.miss_rate_10_12_in_range && self.misses_beyond_12
    }
}

/// Our profile against the reference's, bin by bin, with the checks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EccentricityComparison {
    /// Every bin either profile has, in distance order.
    pub bins: Vec<BinComparison>,
    /// The acceptance checks.
    pub checks: AcceptanceChecks,
}

fn bin_of(p: &EccentricityProfile, k: usize) -> EccentricityBin {
    let label = bin_label(k);
    p.bins
        .iter()
        .find(|b| b.label == label)
        .cloned()
        .unwrap_or_else(|| make_bin(k, &[]))
}

fn pooled_miss_rate<'a>(bins: impl Iterator<Item = &'a EccentricityBin>) -> (usize, Option<f64>) {
    let (trials, misses) = bins.fold((0, 0), |(t, m), b| (t + b.trials, m + b.misses()));
    (trials, (trials > 0).then(|| misses as f64 / trials as f64))
}

/// Compares two profiles made by [`eccentricity_profile`] (bins are matched
/// by label) and runs the acceptance checks with the given relative
/// tolerance on the medians.
pub fn compare_profiles(
    ours: &EccentricityProfile,
    reference: &EccentricityProfile,
    median_tolerance: f64,
) -> EccentricityComparison {
    let open = [ours, reference]
        .iter()
        .any(|p| p.bins.iter().any(|b| b.hi_px.is_none() && b.trials > 0));
    let n = CLOSED_BINS + usize::from(open);
    let pairs: Vec<(EccentricityBin, EccentricityBin)> = (0..n)
        .map(|k| (bin_of(ours, k), bin_of(reference, k)))
        .collect();
    let bins: Vec<BinComparison> = pairs
        .iter()
        .map(|(o, r)| BinComparison {
            label: o.label.clone(),
            lo_px: o.lo_px,
            hi_px: o.hi_px,
            ours_trials: o.trials,
            reference_trials: r.trials,
            ours_median_rt: o.median_rt,
            reference_median_rt: r.median_rt,
            median_ratio: o.median_rt.zip(r.median_rt).map(|(a, b)| a / b),
            ours_miss_rate: o.miss_rate,
            reference_miss_rate: r.miss_rate,
        })
        .collect();

    // (a) Medians in the bins up to 10 px where the reference has one.
    let near: Vec<&BinComparison> = bins
        .iter()
        .filter(|b| b.hi_px.is_some_and(|h| h <= MEDIAN_CHECK_MAX_PX))
        .filter(|b| b.reference_median_rt.is_some())
        .collect();
    let missing = near.iter().filter(|b| b.median_ratio.is_none()).count();
    let worst = near
        .iter()
        .filter_map(|b| b.median_ratio.map(|r| (b.label.clone(), r)))
        .max_by(|a, b| (a.1 - 1.0).abs().total_cmp(&(b.1 - 1.0).abs()));
    let within = !near.is_empty()
        && missing == 0
        && worst
            .as_ref()
            .is_some_and(|(_, r)| (r - 1.0).abs() <= median_tolerance);

    // (b) The miss rate at 10-12 px.
    let b10 = |p: &[(EccentricityBin, EccentricityBin)], ours: bool| {
        p.iter()
            .map(|(o, r)| if ours { o } else { r })
            .find(|b| b.lo_px == BIN_10_12_LO_PX)
            .and_then(|b| b.miss_rate)
    };
    let miss_10_12 = b10(&pairs, true);
    let (lo, hi) = MISS_RATE_10_12_RANGE;

    // (c) The misses beyond 12 px, pooled over the bins there.
    let (trials_beyond, miss_beyond) = pooled_miss_rate(
        pairs
            .iter()
            .map(|(o, _)| o)
            .filter(|b| b.lo_px >= BEYOND_12_PX),
    );
    let (_, ref_beyond) = pooled_miss_rate(
        pairs
            .iter()
            .map(|(_, r)| r)
            .filter(|b| b.lo_px >= BEYOND_12_PX),
    );

    let checks = AcceptanceChecks {
        median_tolerance,
        median_bins_compared: near.len(),
        median_bins_missing: missing,
        worst_median_ratio: worst,
        medians_within_tolerance: within,
        miss_rate_10_12: miss_10_12,
        reference_miss_rate_10_12: b10(&pairs, false),
        miss_rate_10_12_in_range: miss_10_12.is_some_and(|m| (lo..=hi).contains(&m)),
        trials_beyond_12: trials_beyond,
        miss_rate_beyond_12: miss_beyond,
        reference_miss_rate_beyond_12: ref_beyond,
        misses_beyond_12: miss_beyond.is_some_and(|m| m >= MIN_MISS_RATE_BEYOND_12),
    };
    EccentricityComparison { bins, checks }
}

/// A value without decimals when whole, else with one; `-` when absent.
fn short_number(v: Option<f64>) -> String {
    match v {
        Some(v) if v.fract() == 0.0 => format!("{v:.0}"),
        Some(v) => format!("{v:.1}"),
        None => "-".into(),
    }
}

fn percent(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{:.1}%", 100.0 * v))
}

fn yes(b: bool) -> &'static str {
    if b {
        "**holds**"
    } else {
        "does not hold"
    }
}

/// A report section: our profile beside the reference's, one column per bin
/// (trials, median RT, median ratio, miss rate), then one line per
/// acceptance check with its numbers.
pub fn eccentricity_markdown(
    ours: &EccentricityProfile,
    reference: &EccentricityProfile,
    median_tolerance: f64,
) -> String {
    let cmp = compare_profiles(ours, reference, median_tolerance);
    let mut s = String::from(
        "### Detection by target eccentricity (CTOA 100, four conditions pooled; ours / reference)\n\n| target distance (px) |",
    );
    for b in &cmp.bins {
        let _ = write!(s, " {} |", b.label);
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(cmp.bins.len()));
    s.push('\n');
    let mut row = |name: &str, cell: &dyn Fn(&BinComparison) -> String| {
        let _ = write!(s, "| {name} |");
        for b in &cmp.bins {
            let _ = write!(s, " {} |", cell(b));
        }
        s.push('\n');
    };
    row("trials", &|b| {
        format!("{} / {}", b.ours_trials, b.reference_trials)
    });
    row("median RT of detected trials (steps)", &|b| {
        format!(
            "{} / {}",
            short_number(b.ours_median_rt),
            short_number(b.reference_median_rt)
        )
    });
    row("median ratio ours / reference", &|b| {
        b.median_ratio
            .map_or_else(|| "-".into(), |r| format!("{r:.2}"))
    });
    row("miss rate", &|b| {
        format!(
            "{} / {}",
            percent(b.ours_miss_rate),
            percent(b.reference_miss_rate)
        )
    });
    if ours.unplaced > 0 {
        let _ = writeln!(
            s,
            "\n{} of our trials had no finite target distance and are in no bin.",
            ours.unplaced
        );
    }
    let c = &cmp.checks;
    let worst = c.worst_median_ratio.as_ref().map_or_else(
        || "no ratio".into(),
        |(label, r)| format!("farthest from 1: {r:.2} at {label} px"),
    );
    let _ = writeln!(
        s,
        "\n* (a) Median RT within {}% of the reference's in every bin up to {MEDIAN_CHECK_MAX_PX} px: {} ({} bins compared, {} without a detected trial of ours; {worst}).",
        short_number(Some((1000.0 * c.median_tolerance).round() / 10.0)),
        yes(c.medians_within_tolerance),
        c.median_bins_compared,
        c.median_bins_missing,
    );
    let _ = writeln!(
        s,
        "* (b) Miss rate at 10-12 px between {:.0}% and {:.0}%: {} ({}; reference {}).",
        100.0 * MISS_RATE_10_12_RANGE.0,
        100.0 * MISS_RATE_10_12_RANGE.1,
        yes(c.miss_rate_10_12_in_range),
        percent(c.miss_rate_10_12),
        percent(c.reference_miss_rate_10_12),
    );
    let _ = writeln!(
        s,
        "* (c) At least {:.0}% misses beyond 12 px: {} ({} of {} trials; reference {}).",
        100.0 * MIN_MISS_RATE_BEYOND_12,
        yes(c.misses_beyond_12),
        percent(c.miss_rate_beyond_12),
        c.trials_beyond_12,
        percent(c.reference_miss_rate_beyond_12),
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_reference_logs_give_the_table_of_model_md_section_10() {
        let p = reference_profile().unwrap();
        let labels: Vec<&str> = p.bins.iter().map(|b| b.label.as_str()).collect();
        assert_eq!(
            labels,
            ["< 2", "2-4", "4-6", "6-8", "8-10", "10-12", "12-14", "14-16"]
        );
        let trials: Vec<usize> = p.bins.iter().map(|b| b.trials).collect();
        assert_eq!(trials, [30, 83, 147, 200, 221, 92, 27, 0]);
        let medians: Vec<Option<f64>> = p.bins.iter().map(|b| b.median_rt).collect();
        let want = [11.0, 28.0, 37.0, 74.0, 156.0, 316.0].map(Some);
        assert_eq!(medians[..6], want);
        assert_eq!(medians[6..], [None, None]);
        let detected: Vec<usize> = p.bins.iter().map(|b| b.detected).collect();
        assert_eq!(detected, [30, 83, 147, 200, 213, 57, 0, 0]);
        // MODEL.md rounds: 3.6% and 38%.
        let miss: Vec<f64> = p.bins[..7].iter().map(|b| b.miss_rate.unwrap()).collect();
        assert_eq!(miss[..4], [0.0; 4]);
        assert!((miss[4] - 0.036).abs() < 0.0005 && (miss[5] - 0.38).abs() < 0.005);
        assert_eq!(miss[6], 1.0);
        assert_eq!((p.bins[7].miss_rate, p.unplaced), (None, 0));
    }

    #[test]
    fn the_papers_mean_filter_does_not_give_that_table() {
        // Dropping each log's first row (the paper's mean filter) leaves 796
        // trials, not MODEL.md's 800; keeping only detected trials leaves no misses.
        let rows: Vec<(f64, Option<usize>)> = reference_data::posner_ctoa100_all()
            .unwrap()
            .into_iter()
            .flat_map(|(_, r)| r.into_iter().skip(1))
            .map(|r| (r.target_distance_px, r.reaction_time))
            .collect();
        let p = eccentricity_profile(&rows);
        assert_eq!(p.bins.iter().map(|b| b.trials).sum::<usize>(), 796);
        assert_ne!(p, reference_profile().unwrap());
    }

    #[test]
    fn the_reference_against_itself_holds_every_check() {
        let r = reference_profile().unwrap();
        let c = compare_profiles(&r, &r, 0.0);
        assert!(c.bins.iter().take(6).all(|b| b.median_ratio == Some(1.0)));
        assert_eq!(
            (c.checks.median_bins_compared, c.checks.median_bins_missing),
            (5, 0)
        );
        assert!(c.checks.all_hold(), "{:?}", c.checks);
        assert_eq!(c.checks.trials_beyond_12, 27);
        let json = profile_json(&r, &r);
        assert_eq!(json["reference"]["bins"][5]["trials"], 92);
        assert_eq!(
            json["ours"]["bins"][6]["median_rt"],
            serde_json::Value::Null
        );
    }

    #[test]
    fn the_checks_follow_their_numbers() {
        // Medians 20% above the reference's near the centre, everything
        // detected farther out: (a) holds at 25% but not at 10%; (b), (c) fail.
        let reference = reference_profile().unwrap();
        let mut trials = Vec::new();
        for b in &reference.bins[..5] {
            let m = (b.median_rt.unwrap() * 1.2).round() as usize;
            trials.extend(std::iter::repeat_n((b.lo_px + 0.5, Some(m)), 3));
        }
        trials.extend([(10.5, Some(400)), (12.5, Some(500)), (17.0, None)]);
        let ours = eccentricity_profile(&trials);
        assert_eq!(ours.bins.len(), 9, "an open bin for the trial at 17 px");
        let loose = compare_profiles(&ours, &reference, 0.25).checks;
        assert!(loose.medians_within_tolerance, "{loose:?}");
        let (_, worst) = loose.worst_median_ratio.clone().unwrap();
        assert!((worst - 1.2).abs() < 0.03);
        assert!(
            !compare_profiles(&ours, &reference, 0.1)
                .checks
                .medians_within_tolerance
        );
        assert_eq!(loose.miss_rate_10_12, Some(0.0));
        assert!(!loose.miss_rate_10_12_in_range);
        assert_eq!(
            (loose.trials_beyond_12, loose.miss_rate_beyond_12),
            (2, Some(0.5))
        );
        assert!(!loose.misses_beyond_12 && !loose.all_hold());
        // No detected trial of ours in a compared bin fails (a).
        let none = eccentricity_profile(&[(1.0, None), (3.0, Some(28))]);
        let c = compare_profiles(&none, &reference, 10.0).checks;
        assert_eq!((c.median_bins_compared, c.median_bins_missing), (5, 4));
        assert!(!c.medians_within_tolerance);

        let md = eccentricity_markdown(&ours, &reference, 0.25);
        assert!(md.contains("| target distance (px) | < 2 | 2-4 |") && md.contains(">= 16"));
        assert!(md.contains("| trials | 3 / 30 |"), "{md}");
        assert!(md.contains("(a) Median RT within 25%") && md.contains("**holds**"));
        assert!(md.contains("(b) Miss rate at 10-12 px between 20% and 60%: does not hold (0.0%; reference 38.0%)"), "{md}");
        assert!(md.contains("(c) At least 80% misses beyond 12 px: does not hold (50.0% of 2 trials; reference 100.0%)"), "{md}");
    }

    #[test]
    fn medians_of_even_counts_and_unplaced_trials() {
        let p = eccentricity_profile(&[
            (0.0, Some(10)),
            (1.9, Some(20)),
            (-1.0, None),
            (f64::NAN, Some(5)),
        ]);
        assert_eq!((p.bins[0].trials, p.bins[0].detected), (3, 2));
        assert_eq!(p.bins[0].median_rt, Some(15.0));
        assert_eq!(p.unplaced, 1);
        // Edges belong to the bin above them.
        let p = eccentricity_profile(&[(2.0, Some(1)), (16.0, Some(1)), (f64::INFINITY, None)]);
        assert_eq!(p.bins[1].trials, 1);
        assert_eq!((p.bins[8].label.as_str(), p.bins[8].trials), (">= 16", 2));
    }

    fn trial() -> impl Strategy<Value = (f64, Option<usize>)> {
        (0.0f64..24.0, proptest::option::of(1usize..1000))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        #[test]
        fn bin_counts_sum_to_the_trials(trials in proptest::collection::vec(trial(), 0..200)) {
            let p = eccentricity_profile(&trials);
            prop_assert_eq!(p.bins.iter().map(|b| b.trials).sum::<usize>(), trials.len());
            prop_assert_eq!(
                p.bins.iter().map(|b| b.detected).sum::<usize>(),
                trials.iter().filter(|t| t.1.is_some()).count()
            );
            prop_assert!(p.bins.len() == 8 || p.bins.len() == 9);
        }

        #[test]
        fn medians_lie_between_the_bins_extremes(trials in proptest::collection::vec(trial(), 1..200)) {
            let p = eccentricity_profile(&trials);
            for b in &p.bins {
                let hi = b.hi_px.unwrap_or(f64::INFINITY);
                let rts: Vec<usize> = trials
                    .iter()
                    .filter(|(d, _)| (*d >= b.lo_px || b.lo_px == 0.0) && *d < hi)
                    .filter_map(|t| t.1)
                    .collect();
                prop_assert_eq!(rts.len(), b.detected);
                match (b.median_rt, rts.iter().min(), rts.iter().max()) {
                    (Some(m), Some(&lo), Some(&hi)) => prop_assert!(lo as f64 <= m && m <= hi as f64),
                    (None, None, None) => {}
                    other => prop_assert!(false, "{other:?}"),
                }
                if let Some(r) = b.miss_rate {
                    prop_assert!((0.0..=1.0).contains(&r));
                }
            }
        }
    }
}
