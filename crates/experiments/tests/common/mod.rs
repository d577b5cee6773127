//! Helpers shared by the runner's tests: a short timeline, agents over the
//! analytic stand-in decoder (no weights needed), and a plan that mixes
//! shared histories with reach trials.

use aif_agent::{ActionMode, Agent, AgentConfig, CentroidEncoder, SoftSphereDecoder};
use aif_experiments::protocol::{posner_trials, reach_trials};
use aif_experiments::{Condition, PositionRange, Timeline, TrialSpec};
use aif_filtering::Par;

/// The protocol's timeline shortened: 3 empty steps, a 12-step cue and at
/// most `max_target_steps` with the target.
pub fn short_timeline(max_target_steps: usize) -> Timeline {
    Timeline {
        init_steps: 3,
        cue_steps: 12,
        max_target_steps,
        ..Timeline::default()
    }
}

/// An agent over the soft-sphere stand-in decoder and the centroid encoder.
pub fn standin_agent(config: AgentConfig) -> Agent {
    Agent::new(
        config,
        Box::new(SoftSphereDecoder::new(0.2, 4.0)),
        Box::new(CentroidEncoder),
    )
    .unwrap()
    .with_par(Par::rayon(0))
}

/// Posner trials at three CTOAs per condition (families that share their
/// history, with target onsets on odd and even steps) and reach trials
/// (which act and run alone), drawn from `range`.
pub fn mixed_specs(range: &PositionRange) -> Vec<TrialSpec> {
    let mut specs = Vec::new();
    for c in Condition::ALL {
        for ctoa in [0, 4, 9] {
            specs.extend(posner_trials(c, ctoa, 3, 11, range, specs.len()));
        }
    }
    for mode in [ActionMode::BottomUp, ActionMode::TopDown] {
        specs.extend(reach_trials(mode, 2, 11, range, specs.len()));
    }
    specs
}
