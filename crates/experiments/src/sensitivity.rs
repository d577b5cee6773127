//! Which code-state correction moves which result: the experiment run with
//! each of MODEL.md section 10's three corrections switched off, one at a
//! time, beside the run with all of them.

use crate::experiment::{Analysis, ExperimentConfig, MAIN_CTOA};
use crate::protocol::{Condition, PositionRange};
use aif_agent::BoundOrders;
use serde::{Deserialize, Serialize};

/// One of the three corrections of MODEL.md section 10.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Correction {
    /// The Posner range `(4, U(-2, 2), U(-1, 3))` (off: the reach range).
    PosnerRange,
    /// The whole-belief clip of the Posner code state (off: no clip).
    WholeBeliefClip,
    /// The amplitude clipped in both orders (off: in the 0-th order only).
    AmplitudeClip,
}

impl Correction {
    /// The three, in report order.
    pub const ALL: [Correction; 3] = [
        Correction::PosnerRange,
        Correction::WholeBeliefClip,
        Correction::AmplitudeClip,
    ];

    /// What switching it off means, for the table.
    pub fn off_label(&self) -> &'static str {
        match self {
            Correction::PosnerRange => "Posner targets in the reach range",
            Correction::WholeBeliefClip => "no whole-belief clip",
            Correction::AmplitudeClip => "amplitude clipped in the 0-th order only",
        }
    }

    /// `config` with this correction switched off (every other value kept).
    pub fn switched_off(&self, config: &ExperimentConfig) -> ExperimentConfig {
        let mut c = config.clone();
        match self {
            Correction::PosnerRange => c.posner.positions = PositionRange::reach(),
            Correction::WholeBeliefClip => c.posner.whole_belief_clip = false,
            Correction::AmplitudeClip => {
                c.posner.amplitude_clip = BoundOrders::Position;
                c.reach.amplitude_clip = BoundOrders::Position;
            }
        }
        c
    }

    /// The small run of the sensitivity table: `config` with this
    /// correction off, `trials` per condition and per reach mode, at the
    /// main CTOA and the longest of `config` (where the inhibition-of-return
    /// finding is decided).
    pub fn probe(&self, config: &ExperimentConfig, trials: usize) -> ExperimentConfig {
        let mut c = self.switched_off(config);
        c.trials_per_condition = trials;
        c.reach_trials = trials;
        let longest = config.ctoas.iter().copied().max().unwrap_or(MAIN_CTOA);
        c.ctoas = if longest > MAIN_CTOA {
            vec![MAIN_CTOA, longest]
        } else {
            vec![MAIN_CTOA]
        };
        c
    }
}

/// One row of the sensitivity table.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SensitivityRow {
    /// What was switched off (`None`: nothing, all corrections on).
    pub off: Option<Correction>,
    /// Posner trials per condition and CTOA of the run.
    pub trials_per_condition: usize,
    /// Reach trials per mode of the run.
    pub reach_trials: usize,
    /// CTOAs of the run.
    pub ctoas: Vec<usize>,
    /// CTOA-100 mean RT over detected trials, by condition key.
    pub ctoa100_mean_rt: Vec<(String, f64)>,
    /// CTOA-100 miss rate, by condition key.
    pub ctoa100_miss_rate: Vec<(String, f64)>,
    /// Reach times (bottom-up, top-down).
    pub reach_time: Vec<(String, f64)>,
    /// Each finding's key and whether it held.
    pub findings: Vec<(String, Option<bool>)>,
}

impl SensitivityRow {
    /// The row of a run's analysis.
    pub fn of(off: Option<Correction>, config: &ExperimentConfig, analysis: &Analysis) -> Self {
        let cells = analysis.cells.get(&MAIN_CTOA);
        let cell = |c: &Condition| cells.and_then(|r| r.get(&c.key())).copied();
        Self {
            off,
            trials_per_condition: config.trials_per_condition,
            reach_trials: config.reach_trials,
            ctoas: config.ctoas.clone(),
            ctoa100_mean_rt: Condition::ALL
                .iter()
                .map(|c| (c.key(), cell(c).map_or(f64::NAN, |x| x.mean_rt)))
                .collect(),
            ctoa100_miss_rate: Condition::ALL
                .iter()
                .map(|c| (c.key(), cell(c).map_or(f64::NAN, |x| x.miss_rate)))
                .collect(),
            reach_time: analysis
                .reach_time
                .iter()
                .map(|(k, v)| (k.clone(), *v))
                .collect(),
            findings: analysis
                .findings
                .iter()
                .map(|f| (f.key.clone(), f.tested.then_some(f.held)))
                .collect(),
        }
    }
}

fn number(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "-".into()
    }
}

/// The report's sensitivity section: a paragraph on the runs, then the
/// table (one row per run, the CTOA-100 means (misses), the reach times and
/// each finding held (`yes`) or not (`no`)). Empty without rows.
pub fn sensitivity_markdown(rows: &[SensitivityRow]) -> String {
    let mut s = String::new();
    let Some(first) = rows.first() else {
        return s;
    };
    s.push_str("## Sensitivity to the code-state corrections\n\nEach row switches one of MODEL.md section 10's corrections off and keeps the rest; the first row is the run with all of them. Each row's trials per condition (reach trials per mode) and CTOAs are its own; findings: held at 95% (yes) or not (no) at that row's counts, - where the row has no trials to decide it.\n\n");
    s.push_str("| run | trials per condition (reach per mode) | CTOAs |");
    for (k, _) in &first.ctoa100_mean_rt {
        s.push_str(&format!(" {k} mean RT (misses) |"));
    }
    s.push_str(" reach bottom-up / top-down |");
    for (k, _) in &first.findings {
        s.push_str(&format!(" {k} |"));
    }
    s.push('\n');
    let columns = 4 + first.ctoa100_mean_rt.len() + first.findings.len();
    s.push_str(&"|---".repeat(columns));
    s.push_str("|\n");
    for r in rows {
        let label = match r.off {
            None => "all corrections on".to_string(),
            Some(c) => c.off_label().to_string(),
        };
        let ctoas: Vec<String> = r.ctoas.iter().map(usize::to_string).collect();
        s.push_str(&format!(
            "| {label} | {} ({}) | {} |",
            r.trials_per_condition,
            r.reach_trials,
            ctoas.join(", ")
        ));
        for ((_, m), (_, miss)) in r.ctoa100_mean_rt.iter().zip(&r.ctoa100_miss_rate) {
            s.push_str(&format!(
                " {} ({}%) |",
                number(*m, 1),
                number(100.0 * miss, 1)
            ));
        }
        let reach = |key: &str| {
            r.reach_time
                .iter()
                .find(|(k, _)| k == key)
                .map_or("-".to_string(), |(_, v)| number(*v, 1))
        };
        s.push_str(&format!(
            " {} / {} |",
            reach("bottom_up"),
            reach("top_down")
        ));
        for (_, held) in &r.findings {
            s.push_str(match held {
                Some(true) => " yes |",
                Some(false) => " no |",
                None => " - |",
            });
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_correction_switches_off_only_its_own_fact() {
        let base = ExperimentConfig::default();
        let range = Correction::PosnerRange.switched_off(&base);
        assert_eq!(range.posner.positions, PositionRange::reach());
        assert_eq!(
            range.posner.whole_belief_clip,
            base.posner.whole_belief_clip
        );
        let clip = Correction::WholeBeliefClip.switched_off(&base);
        assert!(base.posner.whole_belief_clip && !clip.posner.whole_belief_clip);
        assert_eq!(clip.posner.positions, base.posner.positions);
        let amp = Correction::AmplitudeClip.switched_off(&base);
        assert_eq!(base.posner.amplitude_clip, BoundOrders::All);
        assert_eq!(amp.posner.amplitude_clip, BoundOrders::Position);
        assert_eq!(amp.reach.amplitude_clip, BoundOrders::Position);
        assert_eq!(amp.posner.whole_belief_clip, base.posner.whole_belief_clip);
        for c in Correction::ALL {
            let off = c.switched_off(&base);
            assert_ne!(off, base, "{c:?} changed nothing");
            assert_eq!(off.agent, base.agent);
            let probe = c.probe(&base, 7);
            assert_eq!((probe.trials_per_condition, probe.reach_trials), (7, 7));
            assert_eq!(probe.ctoas, vec![MAIN_CTOA, 600]);
            assert_eq!(
                (probe.posner.clone(), probe.reach.clone()),
                (off.posner, off.reach)
            );
        }
        let mut short = base.clone();
        short.ctoas = vec![MAIN_CTOA];
        assert_eq!(
            Correction::PosnerRange.probe(&short, 3).ctoas,
            vec![MAIN_CTOA]
        );
    }

    #[test]
    fn the_table_has_a_row_per_run_and_a_cell_per_column() {
        let row = |off| SensitivityRow {
            off,
            trials_per_condition: 40,
            reach_trials: 20,
            ctoas: vec![100, 600],
            ctoa100_mean_rt: vec![("endo_valid".into(), 12.5), ("exo_valid".into(), f64::NAN)],
            ctoa100_miss_rate: vec![("endo_valid".into(), 0.05), ("exo_valid".into(), 0.0)],
            reach_time: vec![("bottom_up".into(), 99.0)],
            findings: vec![
                ("a".into(), Some(true)),
                ("b".into(), Some(false)),
                ("c".into(), None),
            ],
        };
        let md = sensitivity_markdown(&[row(None), row(Some(Correction::WholeBeliefClip))]);
        let lines: Vec<&str> = md.lines().filter(|l| l.starts_with('|')).collect();
        assert_eq!(lines.len(), 4);
        let cells = |l: &str| l.matches('|').count();
        assert!(lines.iter().all(|l| cells(l) == cells(lines[0])), "{md}");
        assert!(
            lines[3].starts_with(
                "| no whole-belief clip | 40 (20) | 100, 600 | 12.5 (5.0%) | - (0.0%) | 99.0 / - | yes | no | - |"
            ),
            "{md}"
        );
        assert!(md.starts_with("## Sensitivity"), "{md}");
        assert!(sensitivity_markdown(&[]).is_empty());
    }
}
