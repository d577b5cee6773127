//! Trial protocols of MODEL.md section 8: conditions, timelines and the
//! seeded generation of trial specifications.

use crate::error::{ExperimentError, Result};
use aif_agent::ActionMode;
use aif_scene::{Camera, Orientation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// How the cue is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CueKind {
    /// Symbolic cue through the interoceptive cue sense.
    Endogenous,
    /// The sphere itself flashed at the cued place.
    Exogenous,
}

/// Whether the target appears where the cue was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Validity {
    /// Target at the cue.
    Valid,
    /// Target at the cue's mirror image through the optical axis.
    Invalid,
}

/// One of the four Posner conditions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Condition {
    /// Cue type.
    pub cue: CueKind,
    /// Validity.
    pub validity: Validity,
}

impl Condition {
    /// The four conditions in report order.
    pub const ALL: [Condition; 4] = [
        Condition {
            cue: CueKind::Endogenous,
            validity: Validity::Valid,
        },
        Condition {
            cue: CueKind::Endogenous,
            validity: Validity::Invalid,
        },
        Condition {
            cue: CueKind::Exogenous,
            validity: Validity::Valid,
        },
        Condition {
            cue: CueKind::Exogenous,
            validity: Validity::Invalid,
        },
    ];

    /// `endo-valid`, `endo-invalid`, `exo-valid`, `exo-invalid`.
    pub fn name(&self) -> &'static str {
        match (self.cue, self.validity) {
            (CueKind::Endogenous, Validity::Valid) => "endo-valid",
            (CueKind::Endogenous, Validity::Invalid) => "endo-invalid",
            (CueKind::Exogenous, Validity::Valid) => "exo-valid",
            (CueKind::Exogenous, Validity::Invalid) => "exo-invalid",
        }
    }

    /// The `summary.json` key (`endo_valid`, ...).
    pub fn key(&self) -> String {
        self.name().replace('-', "_")
    }
}

impl std::str::FromStr for Condition {
    type Err = ExperimentError;
    fn from_str(s: &str) -> Result<Self> {
        Condition::ALL
            .into_iter()
            .find(|c| c.name() == s || c.key() == s)
            .ok_or_else(|| ExperimentError::Invalid {
                key: "condition".into(),
                reason: format!("unknown condition '{s}' (expected endo-valid, endo-invalid, exo-valid or exo-invalid)"),
            })
    }
}

/// What a trial tests.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Cueing: cue, CTOA, target. The paper's task has the action off
    /// (covert attention only); `action` other than `None` lets the camera
    /// move as well (an overt variant, used by the trial viewer).
    Posner {
        /// Condition.
        condition: Condition,
        /// Cue-target onset asynchrony in steps (after the cue is removed).
        ctoa: usize,
        /// Action mode during the trial (`None` in the paper).
        #[serde(default)]
        action: ActionMode,
    },
    /// Overt attention: target, action on.
    Reach {
        /// Which action drives the camera.
        mode: ActionMode,
    },
}

impl Task {
    /// The action mode the camera follows in this task.
    pub fn action(&self) -> ActionMode {
        match *self {
            Task::Posner { action, .. } => action,
            Task::Reach { mode } => mode,
        }
    }
}

/// Durations of the trial phases, in steps (MODEL.md section 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Timeline {
    /// Empty scene, no cue (10).
    pub init_steps: usize,
    /// Cue shown (50).
    pub cue_steps: usize,
    /// Longest wait for detection or reach after target onset (1000).
    pub max_target_steps: usize,
    /// A reach counts when detected and `|(z0, z1)| < reach_radius` (2/16).
    pub reach_radius: f64,
}

impl Default for Timeline {
    fn default() -> Self {
        Self {
            init_steps: 10,
            cue_steps: 50,
            max_target_steps: 1000,
            reach_radius: 2.0 / 16.0,
        }
    }
}

impl Timeline {
    /// Checks the durations.
    pub fn validate(&self) -> Result<()> {
        use crate::experiment::MAX_PHASE_STEPS;
        if self.max_target_steps == 0 {
            return Err(ExperimentError::Invalid {
                key: "timeline.max_target_steps".into(),
                reason: "must be at least 1".into(),
            });
        }
        for (key, v) in [
            ("timeline.init_steps", self.init_steps),
            ("timeline.cue_steps", self.cue_steps),
            ("timeline.max_target_steps", self.max_target_steps),
        ] {
            if v > MAX_PHASE_STEPS {
                return Err(ExperimentError::Invalid {
                    key: key.into(),
                    reason: format!("must be at most {MAX_PHASE_STEPS} steps, got {v}"),
                });
            }
        }
        if !(self.reach_radius.is_finite() && self.reach_radius > 0.0) {
            return Err(ExperimentError::Invalid {
                key: "timeline.reach_radius".into(),
                reason: format!("must be finite and > 0, got {}", self.reach_radius),
            });
        }
        Ok(())
    }

    /// Step at which the target appears.
    pub fn target_onset(&self, task: &Task) -> usize {
        match task {
            Task::Posner { ctoa, .. } => self.init_steps + self.cue_steps + ctoa,
            Task::Reach { .. } => self.init_steps,
        }
    }
}

/// Where targets and cues are drawn (MODEL.md sections 8 and 10):
/// `(x, U(y_lo, y_hi), U(z_lo, z_hi))`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionRange {
    /// Distance ahead (4).
    pub x: f64,
    /// Lateral range.
    pub y: [f64; 2],
    /// Height range.
    pub z: [f64; 2],
}

impl PositionRange {
    /// The Posner task's range `(4, U(-2, 2), U(-1, 3))`: every cue and
    /// target within about 13.5 px of the image centre.
    pub fn posner() -> Self {
        Self {
            x: 4.0,
            y: [-2.0, 2.0],
            z: [-1.0, 3.0],
        }
    }

    /// The reach task's range `(4, U(-3, 3), U(-2, 4))`.
    pub fn reach() -> Self {
        Self {
            x: 4.0,
            y: [-3.0, 3.0],
            z: [-2.0, 4.0],
        }
    }
}

impl Default for PositionRange {
    /// The Posner task's range.
    fn default() -> Self {
        Self::posner()
    }
}

/// One trial, fully specified.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrialSpec {
    /// Index within the run.
    pub id: usize,
    /// What it tests.
    pub task: Task,
    /// Where the cue is (Posner; equals the target for reach trials).
    pub cue_position: [f64; 3],
    /// Where the target appears.
    pub target_position: [f64; 3],
    /// Seed of the trial's own randomness (action noise).
    pub seed: u64,
}

/// SplitMix64 finaliser: independent per-trial seeds from (run seed, id).
pub fn mix_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Mirror image of a position through the camera's optical axis (z = 1).
pub fn mirror(p: [f64; 3]) -> [f64; 3] {
    [p[0], -p[1], 2.0 - p[2]]
}

fn draw(rng: &mut ChaCha8Rng, range: &PositionRange) -> [f64; 3] {
    [
        range.x,
        rng.random_range(range.y[0]..=range.y[1]),
        rng.random_range(range.z[0]..=range.z[1]),
    ]
}

/// `n` Posner trials of one condition and CTOA. The cue positions depend
/// only on (seed, trial index), so every condition and CTOA sees the same
/// cue positions.
pub fn posner_trials(
    condition: Condition,
    ctoa: usize,
    n: usize,
    seed: u64,
    range: &PositionRange,
    first_id: usize,
) -> Vec<TrialSpec> {
    (0..n)
        .map(|i| {
            let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed, i as u64));
            let cue = draw(&mut rng, range);
            let target = match condition.validity {
                Validity::Valid => cue,
                Validity::Invalid => mirror(cue),
            };
            TrialSpec {
                id: first_id + i,
                task: Task::Posner {
                    condition,
                    ctoa,
                    action: ActionMode::None,
                },
                cue_position: cue,
                target_position: target,
                seed: mix_seed(seed ^ 0x5EED, (first_id + i) as u64),
            }
        })
        .collect()
}

/// `n` reach trials with the given action mode.
pub fn reach_trials(
    mode: ActionMode,
    n: usize,
    seed: u64,
    range: &PositionRange,
    first_id: usize,
) -> Vec<TrialSpec> {
    (0..n)
        .map(|i| {
            let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed ^ 0xAC7, i as u64));
            let target = draw(&mut rng, range);
            TrialSpec {
                id: first_id + i,
                task: Task::Reach { mode },
                cue_position: target,
                target_position: target,
                seed: mix_seed(seed ^ 0x5EED, (first_id + i) as u64),
            }
        })
        .collect()
}

/// Distance in pixels from the image centre of a position seen from the
/// zero orientation (`None` behind the camera).
pub fn distance_px(camera: &Camera, p: [f64; 3]) -> Option<f64> {
    let (cx, cy) = camera.principal_point();
    camera
        .project(p, Orientation::default())
        .ok()
        .flatten()
        .map(|q| (q.u - cx).hypot(q.v - cy))
}

/// Normalized image position of a point seen from the zero orientation.
pub fn normalized_position(camera: &Camera, p: [f64; 3]) -> Option<[f64; 2]> {
    camera
        .project(p, Orientation::default())
        .ok()
        .flatten()
        .map(|q| camera.to_normalized(q.u, q.v))
}
