//! `ExperimentConfig::trial_of_plan` finds each trial of the run's plan
//! (the same id, positions and action-noise seed), and nothing the plan
//! does not hold. The trial viewer relies on it to replay a reach trial
//! with the run's own noise.

use aif_agent::ActionMode;
use aif_experiments::experiment::ExperimentConfig;
use aif_experiments::{Condition, Task};

fn small_config(seed: u64) -> ExperimentConfig {
    ExperimentConfig {
        trials_per_condition: 3,
        ctoas: vec![0, 100, 600],
        reach_trials: 4,
        seed,
        ..ExperimentConfig::default()
    }
}

#[test]
fn every_trial_of_the_plan_is_found_with_its_id_and_seed() {
    for seed in [0, 7] {
        let config = small_config(seed);
        let plan = config.plan();
        assert_eq!(plan.len(), 3 * 4 * 3 + 2 * 4);
        assert_eq!(config.plan_len(), plan.len());
        // The layout: ids in order, each CTOA's four conditions in turn,
        // then bottom-up and top-down reach trials.
        for (i, spec) in plan.iter().enumerate() {
            assert_eq!(spec.id, i);
            let expected = if i < 36 {
                Task::Posner {
                    condition: Condition::ALL[(i / 3) % 4],
                    ctoa: config.ctoas[i / 12],
                    action: ActionMode::None,
                }
            } else {
                let mode = [ActionMode::BottomUp, ActionMode::TopDown][(i - 36) / 4];
                Task::Reach { mode }
            };
            assert_eq!(spec.task, expected, "trial {i}");
        }
        // The k-th trial of each (task) key, in plan order.
        let mut seen: Vec<(Task, usize)> = Vec::new();
        for spec in &plan {
            let index = seen.iter().filter(|(t, _)| *t == spec.task).count();
            seen.push((spec.task, index));
            let found = config.trial_of_plan(spec.task, index).unwrap_or_else(|| {
                panic!(
                    "trial {} ({:?}, index {index}) not found",
                    spec.id, spec.task
                )
            });
            assert_eq!(found, *spec, "seed {seed}, trial {}", spec.id);
        }
        // The action noise seeds differ from trial to trial.
        let mut seeds: Vec<u64> = plan.iter().map(|s| s.seed).collect();
        seeds.sort_unstable();
        seeds.dedup();
        assert_eq!(seeds.len(), plan.len());
    }
}

#[test]
fn trials_the_plan_does_not_hold_are_none() {
    let config = small_config(0);
    let posner = |ctoa| Task::Posner {
        condition: Condition::ALL[1],
        ctoa,
        action: ActionMode::None,
    };
    assert!(config.trial_of_plan(posner(100), 2).is_some());
    assert!(
        config.trial_of_plan(posner(100), 3).is_none(),
        "index past the count"
    );
    assert!(
        config.trial_of_plan(posner(200), 0).is_none(),
        "a CTOA not swept"
    );
    let reach = |mode| Task::Reach { mode };
    assert!(config
        .trial_of_plan(reach(ActionMode::TopDown), 3)
        .is_some());
    assert!(config
        .trial_of_plan(reach(ActionMode::TopDown), 4)
        .is_none());
    assert!(config.trial_of_plan(reach(ActionMode::None), 0).is_none());
    assert_eq!(config.block_of(posner(100)), Some((12 + 3, 3)));
    assert_eq!(
        config.block_of(reach(ActionMode::TopDown)),
        Some((36 + 4, 4))
    );
    assert_eq!(config.block_of(posner(200)), None);
}

#[test]
fn a_posner_trial_with_the_camera_moving_keeps_the_plan_trial_ids() {
    // The viewer's overt Posner variant: the action is ignored in the lookup.
    let config = small_config(3);
    let plain = Task::Posner {
        condition: Condition::ALL[2],
        ctoa: 600,
        action: ActionMode::None,
    };
    let overt = Task::Posner {
        condition: Condition::ALL[2],
        ctoa: 600,
        action: ActionMode::TopDown,
    };
    let a = config.trial_of_plan(plain, 1).expect("in the plan");
    let b = config.trial_of_plan(overt, 1).expect("in the plan");
    assert_eq!(
        (a.id, a.seed, a.target_position),
        (b.id, b.seed, b.target_position)
    );
}
