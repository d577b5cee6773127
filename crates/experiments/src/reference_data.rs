//! The reference implementation's per-trial logs: the four Posner conditions
//! at CTOA 100 and the two reach modes (`docs/reference-data/`, provenance in
//! its README), compiled in with `include_str!` and parsed into typed rows.
//!
//! Each file has one row per trial, no header, five columns: reaction time
//! (1000 = miss), reach time (-1 in Posner runs, 1000 = never reached), and
//! the distances of the cue, of the target and between them (px).

use crate::error::{ExperimentError, Result};
use crate::protocol::{Condition, CueKind, Validity};
use aif_agent::ActionMode;
use serde::{Deserialize, Serialize};

/// The reference's step limit: a reaction or reach time of this value means
/// the trial ended without one.
pub const MAX_STEPS: usize = 1000;

/// The paper's distance cut: only targets closer than this to the image
/// centre (px) enter its means.
pub const PAPER_MAX_DISTANCE_PX: f64 = 16.0;

/// The paper's reach cut: only trials reached in fewer steps than this enter
/// its reach means (no reach log holds exactly 500, so `<` and `<=` agree).
pub const PAPER_MAX_REACH_STEPS: usize = 500;

/// Which experiment a log comes from; it decides how the reach column reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LogKind {
    /// A Posner run: the reach column must be -1 (not applicable).
    Posner,
    /// A reach run: the reach column is a step count, 1000 = never reached.
    Reach,
}

/// One embedded log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReferenceLog {
    /// File name in `docs/reference-data/`.
    pub file: &'static str,
    /// The experiment it comes from.
    pub kind: LogKind,
    /// The file's text, unchanged.
    pub text: &'static str,
}

/// One row of a log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferenceTrial {
    /// Steps from target onset to detection; `None`: miss (1000 in the file).
    pub reaction_time: Option<usize>,
    /// Reach logs: steps from target onset to the reach, `None` = never
    /// reached (1000 in the file). Posner logs: always `None` (-1 in the
    /// file, not applicable); the log's [`LogKind`] tells the two apart.
    pub reach_time: Option<usize>,
    /// Distance of the cue from the image centre, px.
    pub cue_distance_px: f64,
    /// Distance of the target from the image centre, px.
    pub target_distance_px: f64,
    /// Distance between cue and target, px.
    pub cue_target_distance_px: f64,
}

/// An embedded log of `docs/reference-data/`.
macro_rules! log {
    ($file:literal, $kind:expr) => {
        ReferenceLog {
            file: $file,
            kind: $kind,
            text: include_str!(concat!("../../../docs/reference-data/", $file)),
        }
    };
}

const ENDO_VALID: ReferenceLog = log!("posner_ctoa100_endo_valid.csv", LogKind::Posner);
const ENDO_INVALID: ReferenceLog = log!("posner_ctoa100_endo_invalid.csv", LogKind::Posner);
const EXO_VALID: ReferenceLog = log!("posner_ctoa100_exo_valid.csv", LogKind::Posner);
const EXO_INVALID: ReferenceLog = log!("posner_ctoa100_exo_invalid.csv", LogKind::Posner);
const REACH_BOTTOM_UP: ReferenceLog = log!("reach_bottom_up.csv", LogKind::Reach);
const REACH_TOP_DOWN: ReferenceLog = log!("reach_top_down.csv", LogKind::Reach);

/// The embedded Posner log of a condition (CTOA 100, 200 rows).
pub fn posner_log(condition: Condition) -> ReferenceLog {
    match (condition.cue, condition.validity) {
        (CueKind::Endogenous, Validity::Valid) => ENDO_VALID,
        (CueKind::Endogenous, Validity::Invalid) => ENDO_INVALID,
        (CueKind::Exogenous, Validity::Valid) => EXO_VALID,
        (CueKind::Exogenous, Validity::Invalid) => EXO_INVALID,
    }
}

/// The embedded reach log of an action mode; `ActionMode::None` has none.
pub fn reach_log(mode: ActionMode) -> Result<ReferenceLog> {
    match mode {
        ActionMode::BottomUp => Ok(REACH_BOTTOM_UP),
        ActionMode::TopDown => Ok(REACH_TOP_DOWN),
        ActionMode::None => Err(ExperimentError::Invalid {
            key: "mode".into(),
            reason: "the reference has reach logs only for bottom-up and top-down action".into(),
        }),
    }
}

/// Parses a log's text. Blank lines are skipped; a row with the wrong number
/// of columns, a non-integer or out-of-range time, a reach value that does
/// not fit `kind`, or a negative or non-finite distance is an error naming
/// the file and line. A log without rows is an error too.
pub fn parse_log(file: &str, kind: LogKind, text: &str) -> Result<Vec<ReferenceTrial>> {
    let mut rows = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let bad = |reason: String| ExperimentError::Invalid {
            key: format!("{file} line {}", k + 1),
            reason,
        };
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let [rt, reach, cue, target, cue_target] = fields[..] else {
            return Err(bad(format!("expected 5 columns, found {}", fields.len())));
        };
        let int = |name: &str, s: &str| {
            s.parse::<i64>()
                .map_err(|_| bad(format!("{name} '{s}' is not an integer")))
        };
        let steps = |name: &str, v: i64| {
            usize::try_from(v)
                .ok()
                .filter(|&v| v <= MAX_STEPS)
                .map(|v| (v < MAX_STEPS).then_some(v))
                .ok_or_else(|| bad(format!("{name} {v} is outside 0..={MAX_STEPS}")))
        };
        let reaction_time = steps("reaction time", int("reaction time", rt)?)?;
        let reach = int("reach time", reach)?;
        let reach_time = match kind {
            LogKind::Posner if reach == -1 => None,
            LogKind::Posner => {
                return Err(bad(format!(
                    "reach time {reach} in a Posner log (expected -1)"
                )))
            }
            LogKind::Reach => steps("reach time", reach)?,
        };
        let distance = |name: &str, s: &str| {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| bad(format!("{name} '{s}' is not a finite distance >= 0")))
        };
        rows.push(ReferenceTrial {
            reaction_time,
            reach_time,
            cue_distance_px: distance("cue distance", cue)?,
            target_distance_px: distance("target distance", target)?,
            cue_target_distance_px: distance("cue-target distance", cue_target)?,
        });
    }
    if rows.is_empty() {
        return Err(ExperimentError::Invalid {
            key: file.to_string(),
            reason: "the log has no rows".into(),
        });
    }
    Ok(rows)
}

fn parse(log: ReferenceLog) -> Result<Vec<ReferenceTrial>> {
    parse_log(log.file, log.kind, log.text)
}

/// The reference's CTOA-100 trials of a Posner condition, every row.
pub fn posner_ctoa100(condition: Condition) -> Result<Vec<ReferenceTrial>> {
    parse(posner_log(condition))
}

/// The four Posner conditions at CTOA 100, in [`Condition::ALL`] order.
pub fn posner_ctoa100_all() -> Result<Vec<(Condition, Vec<ReferenceTrial>)>> {
    Condition::ALL
        .iter()
        .map(|&c| Ok((c, posner_ctoa100(c)?)))
        .collect()
}

/// The reference's reach trials of an action mode, every row.
pub fn reach(mode: ActionMode) -> Result<Vec<ReferenceTrial>> {
    parse(reach_log(mode)?)
}

/// The paper's filter of a Posner log (the reference's plot script): drop
/// the first row, keep detected trials (RT < 1000) with the target closer
/// than 16 px.
pub fn paper_filter(rows: &[ReferenceTrial]) -> Vec<ReferenceTrial> {
    rows.iter()
        .skip(1)
        .filter(|r| r.reaction_time.is_some() && r.target_distance_px < PAPER_MAX_DISTANCE_PX)
        .copied()
        .collect()
}

/// The paper's filter of a reach log: drop the first row, keep trials
/// reached within [`PAPER_MAX_REACH_STEPS`] steps with the target closer than
/// 16 px. It gives the paper's reach means exactly (99.21 bottom-up, 278.42
/// top-down).
pub fn paper_reach_filter(rows: &[ReferenceTrial]) -> Vec<ReferenceTrial> {
    rows.iter()
        .skip(1)
        .filter(|r| r.reach_time.is_some_and(|t| t < PAPER_MAX_REACH_STEPS))
        .filter(|r| r.target_distance_px < PAPER_MAX_DISTANCE_PX)
        .copied()
        .collect()
}

/// Mean reaction time over the detected rows; `None` when none was detected.
pub fn mean_reaction_time(rows: &[ReferenceTrial]) -> Option<f64> {
    let rts: Vec<f64> = rows
        .iter()
        .filter_map(|r| r.reaction_time.map(|v| v as f64))
        .collect();
    (!rts.is_empty()).then(|| crate::stats::mean(&rts))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::mean;

    #[test]
    fn the_embedded_logs_parse_with_their_row_counts() {
        for (c, rows) in posner_ctoa100_all().unwrap() {
            assert_eq!(rows.len(), 200, "{}", c.name());
            assert!(rows.iter().all(|r| r.reach_time.is_none()));
            // Valid trials put the target at the cue.
            if c.validity == Validity::Valid {
                assert!(rows.iter().all(|r| r.cue_target_distance_px == 0.0));
            }
        }
        assert_eq!(reach(ActionMode::BottomUp).unwrap().len(), 428);
        let td = reach(ActionMode::TopDown).unwrap();
        assert_eq!(td.len(), 510);
        assert_eq!(td.iter().filter(|r| r.reach_time.is_none()).count(), 98);
        assert!(reach(ActionMode::None).is_err());
    }

    #[test]
    fn the_paper_filter_gives_the_papers_ctoa100_means() {
        // The paper's four CTOA-100 means (MODEL.md section 8).
        let paper = [123.22, 142.27, 93.31, 125.33];
        for ((c, rows), want) in posner_ctoa100_all().unwrap().into_iter().zip(paper) {
            let got = mean_reaction_time(&paper_filter(&rows)).unwrap();
            assert!((got - want).abs() < 0.01, "{}: {got} vs {want}", c.name());
            // Every target is within 16 px: only the dropped first row separates
            // this from the plain mean over detected rows, and it matters.
            let all = mean_reaction_time(&rows).unwrap();
            assert!((all - want).abs() > 0.01, "{}: unfiltered {all}", c.name());
        }
    }

    #[test]
    fn the_reach_filter_gives_the_papers_reach_means() {
        // The paper's reach times (MODEL.md section 8): bottom-up 99.21, top-down 278.42.
        for (mode, want, kept) in [
            (ActionMode::BottomUp, 99.21, 397),
            (ActionMode::TopDown, 278.42, 318),
        ] {
            let rows = paper_reach_filter(&reach(mode).unwrap());
            assert_eq!(rows.len(), kept, "{mode:?}");
            let got = mean(
                &rows
                    .iter()
                    .map(|r| r.reach_time.unwrap() as f64)
                    .collect::<Vec<_>>(),
            );
            assert!((got - want).abs() < 0.01, "{mode:?}: {got} vs {want}");
        }
        // Without the distance cut, top-down gives 278.75 (the shared README's 278.8).
        let td: Vec<f64> = reach(ActionMode::TopDown).unwrap()[1..]
            .iter()
            .filter_map(|r| {
                r.reach_time
                    .filter(|&v| v < PAPER_MAX_REACH_STEPS)
                    .map(|v| v as f64)
            })
            .collect();
        assert!((mean(&td) - 278.75).abs() < 0.01, "{}", mean(&td));
    }

    #[test]
    fn malformed_rows_are_errors_naming_the_line() {
        let err = |kind, text| parse_log("x.csv", kind, text).unwrap_err().to_string();
        assert!(err(LogKind::Posner, "64,-1,1.0,1.0\n").contains("x.csv line 1"));
        assert!(err(LogKind::Posner, "64,-1,1,1,0\n6.5,-1,1,1,0").contains("line 2"));
        assert!(err(LogKind::Posner, "1001,-1,1,1,0").contains("outside"));
        assert!(err(LogKind::Posner, "-3,-1,1,1,0").contains("outside"));
        assert!(err(LogKind::Posner, "64,40,1,1,0").contains("Posner"));
        assert!(err(LogKind::Reach, "64,-1,1,1,0").contains("outside"));
        assert!(err(LogKind::Posner, "64,-1,NaN,1,0").contains("distance"));
        assert!(err(LogKind::Posner, "64,-1,1,-2,0").contains("distance"));
        assert!(err(LogKind::Posner, "\n\n").contains("no rows"));
        let ok = parse_log(
            "y.csv",
            LogKind::Reach,
            "1000,1000,1,2,3\r\n\n7,9,0,0.5,0\n",
        )
        .unwrap();
        assert_eq!(ok.len(), 2);
        assert_eq!((ok[0].reaction_time, ok[0].reach_time), (None, None));
        assert_eq!((ok[1].reaction_time, ok[1].reach_time), (Some(7), Some(9)));
        assert_eq!(ok[1].target_distance_px, 0.5);
    }
}
