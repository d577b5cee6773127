//! Every count and duration of the experiment config has a bound: at the
//! bound the config passes, one past it fails naming the key; and the
//! values that pass other checks but cannot mean anything (a threshold at
//! the presence's rest, no channel weight, a CTOA listed twice) fail too.

use aif_experiments::experiment::{
    ExperimentConfig, MAX_CTOAS, MAX_PHASE_STEPS, MAX_REACH_TRIALS, MAX_TRIALS_PER_CONDITION,
};

type Edit = fn(&mut ExperimentConfig, bool);

/// (key named in the error, edit setting the value at its bound (`false`)
/// or one past it (`true`)).
const BOUNDS: &[(&str, Edit)] = &[
    ("trials_per_condition", |c, past| {
        c.trials_per_condition = MAX_TRIALS_PER_CONDITION + past as usize
    }),
    ("reach_trials", |c, past| {
        c.reach_trials = MAX_REACH_TRIALS + past as usize
    }),
    ("ctoas", |c, past| {
        c.ctoas = vec![100, MAX_PHASE_STEPS + past as usize]
    }),
    ("ctoas", |c, past| {
        c.ctoas = (0..MAX_CTOAS + past as usize).map(|k| k * 100).collect()
    }),
    ("timeline.init_steps", |c, past| {
        c.timeline.init_steps = MAX_PHASE_STEPS + past as usize
    }),
    ("timeline.cue_steps", |c, past| {
        c.timeline.cue_steps = MAX_PHASE_STEPS + past as usize
    }),
    ("timeline.max_target_steps", |c, past| {
        c.timeline.max_target_steps = MAX_PHASE_STEPS + past as usize
    }),
    ("seed", |c, past| c.seed = i64::MAX as u64 + past as u64),
    ("dt", |c, past| {
        c.agent.dt = if past { 10.0 * 1.000001 } else { 10.0 }
    }),
    ("dt", |c, past| {
        c.agent.dt = if past { 1e-6 * 0.999999 } else { 1e-6 }
    }),
    ("detection_threshold", |c, past| {
        c.agent.detection_threshold = if past { 1.000001 } else { 1.0 }
    }),
];

#[test]
fn each_bound_passes_and_one_past_it_fails_naming_the_key() {
    assert!(ExperimentConfig::default().validate().is_ok());
    for (key, edit) in BOUNDS {
        let mut at = ExperimentConfig::default();
        edit(&mut at, false);
        assert!(
            at.validate().is_ok(),
            "{key} at its bound: {:?}",
            at.validate().err()
        );
        let mut past = ExperimentConfig::default();
        edit(&mut past, true);
        let e = past.validate().expect_err(key).to_string();
        assert!(e.contains(key), "{key}: {e}");
    }
}

#[test]
fn meaningless_values_are_refused_naming_the_key() {
    let cases: [(&str, Edit); 4] = [
        ("detection_threshold", |c, _| {
            c.agent.detection_threshold = -5.0
        }),
        ("detection_threshold", |c, _| {
            c.agent.detection_threshold = -1.0
        }),
        ("channel_weights", |c, _| c.agent.channel_weights = [0.0; 3]),
        ("ctoas", |c, _| c.ctoas = vec![0, 100, 100]),
    ];
    for (key, edit) in cases {
        let mut c = ExperimentConfig::default();
        edit(&mut c, true);
        let e = c.validate().expect_err(key).to_string();
        assert!(e.contains(key), "{key}: {e}");
    }
    // one channel alone is a legitimate choice
    let mut c = ExperimentConfig::default();
    c.agent.channel_weights = [1.0, 0.0, 0.0];
    assert!(c.validate().is_ok());
}
