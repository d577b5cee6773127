//! A run's progress: the agent steps it reports are the steps it ran, and
//! its estimate of the total ends at that count, from any plan (shared
//! histories or not, misses, reach trials, chunks read back on resume).
//! Uses the analytic stand-in decoder, so no weights are needed.

use aif_agent::{ActionMode, AgentConfig};
use aif_experiments::experiment::{self, ExperimentConfig, ShiftRecorder};
use aif_experiments::protocol::reach_trials;
use aif_experiments::runner::{run_trials_in, Recorder, StepRecord};
use aif_experiments::*;
use aif_scene::{Scene, SimulatedWorld};

mod common;

use common::{mixed_specs, short_timeline, standin_agent};

/// Counts the agent steps the runner reports to a recorder.
#[derive(Default)]
struct StepCount(u64);

impl Recorder for StepCount {
    fn wants(&self, _: &TrialSpec) -> bool {
        false
    }
    fn record(&mut self, _: &StepRecord<'_>) {}
    fn batch_stepped(&mut self, agents: usize) {
        self.0 += agents as u64;
    }
}

fn timeline() -> Timeline {
    short_timeline(40)
}

#[test]
fn the_estimate_ends_at_the_agent_steps_run() {
    let specs = mixed_specs(&PositionRange::reach());
    let tl = timeline();
    for share_histories in [true, false] {
        let options = RunOptions { share_histories };
        let mut reports: Vec<RunProgress> = Vec::new();
        let mut count = StepCount::default();
        let mut agent = standin_agent(AgentConfig::default());
        let outcomes = run_trials_in(
            &mut agent,
            &specs,
            &tl,
            &mut |spec: &TrialSpec| Ok(SimulatedWorld::new(Scene::paper(), 1e-4, spec.seed)?),
            options,
            &mut |p| reports.push(*p),
            Some(&mut count),
        )
        .unwrap();
        let misses = outcomes
            .iter()
            .filter(|o| o.reaction_time.is_none())
            .count();
        assert!(
            misses > 0 && misses < outcomes.len(),
            "the plan should mix misses ({misses} of {}) and detections",
            outcomes.len()
        );
        let last = *reports.last().unwrap();
        assert_eq!(last.finished, specs.len());
        assert_eq!(last.total, specs.len());
        assert_eq!(last.agent_steps, count.0, "shared {share_histories}");
        assert_eq!(last.estimated_agent_steps, last.agent_steps);
        assert_eq!(
            StepEstimate::of_outcomes(&specs, &outcomes, &tl, options),
            last.agent_steps,
            "the steps from the outcomes alone"
        );
        assert_eq!(
            last.lockstep_steps,
            StepEstimate::lockstep_of_outcomes(&outcomes, &tl),
            "the lockstep steps from the outcomes alone"
        );
        assert_eq!(last.lockstep_steps_bound, last.lockstep_steps);
        assert_eq!(
            reports[0].lockstep_steps_bound,
            StepEstimate::lockstep_bound(&specs, &tl),
            "the first bound is the plan's"
        );
        for w in reports.windows(2) {
            assert!(w[1].agent_steps > w[0].agent_steps);
            assert!(w[1].finished >= w[0].finished);
            assert_eq!(w[1].lockstep_steps, w[0].lockstep_steps + 1);
            assert!(w[1].lockstep_steps_bound <= w[0].lockstep_steps_bound);
        }
        for p in &reports {
            assert!(p.estimated_agent_steps >= p.agent_steps, "{p:?}");
            assert!(p.lockstep_steps_bound >= p.lockstep_steps, "{p:?}");
            assert_eq!((p.resumed_agent_steps, p.resumed_lockstep_steps), (0, 0));
        }
        // Once half the trials have finished the estimate is within a
        // quarter of the final count: on this plan the remaining trials are
        // the slow ones and misses, which the censored mean accounts for.
        let half = reports.iter().find(|p| 2 * p.finished >= p.total).unwrap();
        let ratio = half.estimated_agent_steps as f64 / last.agent_steps as f64;
        assert!(
            (0.75..=1.25).contains(&ratio),
            "estimate at half the trials {ratio:.3} of the final count"
        );
    }
}

#[test]
fn the_estimate_counts_the_history_before_the_targets_and_the_finished_trials() {
    let tl = timeline();
    // Two reach trials (no shared history): each steps init_steps before its
    // target, then up to max_target_steps.
    let specs = reach_trials(ActionMode::TopDown, 2, 3, &PositionRange::reach(), 0);
    let onset = tl.target_onset(&specs[0].task) as u64;
    let max = tl.max_target_steps as u64;
    let mut e = StepEstimate::new(&specs, &tl, RunOptions::default());
    assert_eq!(e.estimate(&[], 2), 2 * onset + 2 * max);
    // One finished after 10 target steps, the other at 4: the mean target
    // length is (10 + 4) / 1 = 14, so 14 more steps for the one looking.
    e.finish(10);
    assert_eq!(e.estimate(&[4], 0), 2 * onset + 10 + 4 + 14);
    // Near its end a trial is capped at the steps it has left.
    assert_eq!(e.estimate(&[max - 2], 0), 2 * onset + 10 + max);
    e.finish(max);
    assert_eq!(e.estimate(&[], 0), 2 * onset + 10 + max);
}

#[test]
fn a_resumed_run_counts_the_steps_it_read_back() {
    let config = ExperimentConfig {
        trials_per_condition: 1,
        ctoas: vec![0, 100],
        reach_trials: 1,
        seed: 3,
        timeline: timeline(),
        batch_size: 4,
        ..ExperimentConfig::default()
    };
    config.validate().unwrap();
    let specs = config.plan();
    let dir = std::env::temp_dir().join(format!("aif-progress-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let checkpoints = |resume| experiment::Checkpoints {
        dir: dir.clone(),
        key: "k".into(),
        resume,
    };
    let run = |resume| {
        let mut reports: Vec<RunProgress> = Vec::new();
        let mut recorder = ShiftRecorder::default();
        experiment::run(
            &config,
            &specs,
            &mut |a| Ok(standin_agent(a.clone())),
            &mut |p| reports.push(*p),
            &mut recorder,
            Some(&checkpoints(resume)),
        )
        .unwrap();
        (reports, recorder.agent_steps)
    };
    let (first, ran) = run(false);
    let end = *first.last().unwrap();
    assert_eq!(end.agent_steps, ran);
    assert_eq!(end.estimated_agent_steps, ran);
    assert_eq!(end.finished, specs.len());
    // A chunk lost: it runs again, the others are read back with their steps.
    std::fs::remove_file(dir.join("chunk-00001.json")).unwrap();
    let (second, ran_again) = run(true);
    let end2 = *second.last().unwrap();
    assert!(ran_again > 0 && ran_again < ran, "{ran_again} of {ran}");
    assert_eq!(
        end2.agent_steps, ran,
        "read back and run: the first run's steps"
    );
    assert_eq!(end2.resumed_agent_steps, ran - ran_again);
    assert_eq!(end2.estimated_agent_steps, ran);
    assert_eq!(end2.lockstep_steps, end.lockstep_steps);
    assert_eq!(end2.lockstep_steps_bound, end.lockstep_steps);
    assert!(end2.resumed_lockstep_steps > 0 && end2.resumed_lockstep_steps < end.lockstep_steps);
    // While the lost chunk runs, the bound holds it at most at its plan's.
    let running = second
        .iter()
        .find(|p| p.lockstep_steps > p.resumed_lockstep_steps)
        .unwrap();
    assert!(running.lockstep_steps_bound >= end.lockstep_steps);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn seconds_left_count_the_lockstep_steps_left_at_the_time_per_step_run() {
    let p = RunProgress {
        lockstep_steps: 300,
        resumed_lockstep_steps: 100,
        lockstep_steps_bound: 1100,
        ..RunProgress::default()
    };
    // 200 steps run in 50 s: 0.25 s each, 800 left.
    assert_eq!(p.seconds_left(50.0), Some(200.0));
    let resumed_only = RunProgress {
        lockstep_steps: 100,
        ..p
    };
    assert_eq!(resumed_only.seconds_left(50.0), None, "nothing run yet");
}
