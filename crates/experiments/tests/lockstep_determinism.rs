//! The lockstep runner gives every trial the same numbers whatever else runs
//! beside it (batch composition, chunking, order) and whatever the thread
//! count: outcomes (RT, reach time) and final beliefs are bit-identical.
//! Uses the analytic stand-in decoder, so no weights are needed.

use aif_agent::{ActionMode, Agent, AgentConfig};
use aif_experiments::experiment::{self, ExperimentConfig};
use aif_experiments::protocol::{posner_trials, reach_trials};
use aif_experiments::runner::{Recorder, StepRecord};
use aif_experiments::*;
use aif_filtering::Convention;
use std::collections::BTreeMap;

mod common;

use common::{mixed_specs, short_timeline, standin_agent};

/// Last 0-th and 1st order belief and action of every trial (by id); every
/// step's belief, velocity, action and prediction, concatenated per trial;
/// and the agent steps the run reported.
#[derive(Default)]
struct LastBelief {
    last: BTreeMap<usize, Vec<f64>>,
    all: BTreeMap<usize, Vec<f64>>,
    records: usize,
    agent_steps: usize,
}

impl Recorder for LastBelief {
    fn wants(&self, _: &TrialSpec) -> bool {
        true
    }
    fn record(&mut self, r: &StepRecord<'_>) {
        let mut v = r.belief.to_vec();
        v.extend_from_slice(r.velocity);
        v.extend_from_slice(&r.action);
        let all = self.all.entry(r.spec.id).or_default();
        all.extend_from_slice(&v);
        all.extend_from_slice(r.prediction.unwrap_or(&[]));
        self.last.insert(r.spec.id, v);
        self.records += 1;
    }
    fn batch_stepped(&mut self, agents: usize) {
        self.agent_steps += agents;
    }
}

fn timeline() -> Timeline {
    short_timeline(60)
}

fn specs() -> Vec<TrialSpec> {
    let range = PositionRange::reach();
    let mut specs = Vec::new();
    for (k, c) in Condition::ALL.into_iter().enumerate() {
        let ctoa = [0, 5, 10, 5][k];
        specs.extend(posner_trials(c, ctoa, 2, 7, &range, specs.len()));
    }
    for mode in [ActionMode::BottomUp, ActionMode::TopDown] {
        specs.extend(reach_trials(mode, 2, 7, &range, specs.len()));
    }
    specs
}

/// An agent of the convention in the reach task's code state (the one
/// without the whole-belief clip, so that its trials end at different steps).
fn agent(convention: Convention) -> Agent {
    agent_of(
        aif_experiments::code_state::CodeState::reach_reference().agent_config(&AgentConfig {
            convention,
            ..AgentConfig::default()
        }),
    )
}

fn agent_of(config: AgentConfig) -> Agent {
    standin_agent(config)
}

type Run = (
    BTreeMap<usize, (Option<usize>, Option<usize>)>,
    BTreeMap<usize, Vec<f64>>,
);

/// Runs `specs` in the given chunks (each chunk one lockstep batch).
fn run(convention: Convention, chunks: &[Vec<TrialSpec>]) -> Run {
    let mut outcomes = BTreeMap::new();
    let mut last = LastBelief::default();
    for chunk in chunks {
        let mut a = agent(convention);
        let out = run_trials(
            &mut a,
            chunk,
            &timeline(),
            0.0,
            &mut |_, _| {},
            Some(&mut last),
        )
        .unwrap();
        for o in out {
            outcomes.insert(o.spec.id, (o.reaction_time, o.reach_time));
        }
    }
    (outcomes, last.last)
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

#[test]
fn outcomes_and_beliefs_do_not_depend_on_batching_order_or_threads() {
    let specs = specs();
    for convention in [Convention::Reference, Convention::Exact] {
        // All together, on two threads.
        let all = pool(2).install(|| run(convention, std::slice::from_ref(&specs)));
        assert_eq!(all.0.len(), specs.len());
        assert_eq!(all.1.len(), specs.len());
        if convention == Convention::Exact {
            assert!(
                all.0
                    .values()
                    .any(|(rt, reach)| rt.is_some() || reach.is_some()),
                "{convention}: no trial ended early; the test would be weak"
            );
        }
        // All together, one thread.
        let one = pool(1).install(|| run(convention, std::slice::from_ref(&specs)));
        assert_eq!(all, one, "{convention}: 1 vs 2 threads");
        // Reversed order, in uneven chunks, two threads.
        let mut rev = specs.clone();
        rev.reverse();
        let chunks: Vec<Vec<TrialSpec>> = vec![rev[..3].to_vec(), rev[3..].to_vec()];
        let chunked = pool(2).install(|| run(convention, &chunks));
        assert_eq!(all, chunked, "{convention}: reversed, chunked");
        // Every trial alone, one thread.
        let alone: Vec<Vec<TrialSpec>> = specs.iter().map(|s| vec![*s]).collect();
        let single = pool(1).install(|| run(convention, &alone));
        assert_eq!(all, single, "{convention}: each trial alone");
    }
}

/// A small plan: one trial per condition at CTOAs 0 and 100, one reach
/// trial per mode, on the short timeline.
fn small_config(seed: u64, convention: Convention) -> ExperimentConfig {
    let mut config = ExperimentConfig {
        trials_per_condition: 1,
        ctoas: vec![0, 100],
        reach_trials: 1,
        seed,
        timeline: timeline(),
        ..ExperimentConfig::default()
    };
    config.agent.convention = convention;
    config.validate().unwrap();
    config
}

/// What one `experiment::run` gave.
struct PlanRun {
    outcomes: Vec<TrialOutcome>,
    /// Covert-shift traces: trial id, focus and belief distances per step.
    traces: Vec<(usize, Vec<f64>, Vec<f64>)>,
    /// Agents made: one per chunk that ran (not read from a checkpoint).
    agents_made: usize,
}

fn run_plan(
    config: &ExperimentConfig,
    specs: &[TrialSpec],
    checkpoints: Option<&experiment::Checkpoints>,
) -> PlanRun {
    let mut agents_made = 0;
    let mut make = |agent_config: &AgentConfig| {
        agents_made += 1;
        Ok(agent_of(agent_config.clone()))
    };
    let mut recorder = experiment::ShiftRecorder::default();
    let outcomes = experiment::run(
        config,
        specs,
        &mut make,
        &mut |_| {},
        &mut recorder,
        checkpoints,
    )
    .unwrap();
    let traces = recorder
        .traces
        .into_iter()
        .map(|(id, t)| (id, t.focus_px, t.belief_px))
        .collect();
    PlanRun {
        outcomes,
        traces,
        agents_made,
    }
}

#[test]
fn experiment_run_in_one_batch_equals_chunked_runs() {
    let mut config = small_config(3, Convention::Exact);
    assert_eq!(config.batch_size, experiment::ALL_TRIALS);
    let specs = config.plan();
    let all = run_plan(&config, &specs, None);
    assert_eq!(all.outcomes.len(), specs.len());
    config.batch_size = 3;
    let chunked = run_plan(&config, &specs, None);
    assert_eq!(
        (&all.outcomes, &all.traces),
        (&chunked.outcomes, &chunked.traces)
    );
}

#[test]
fn a_resumed_run_reads_its_chunks_and_equals_the_first() {
    let mut config = small_config(5, Convention::Reference);
    config.batch_size = 3;
    let specs = config.plan();
    let dir = std::env::temp_dir().join(format!("aif-resume-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let checkpoints = |key: &str, resume: bool| experiment::Checkpoints {
        dir: dir.clone(),
        key: key.into(),
        resume,
    };
    let same = |a: &PlanRun, b: &PlanRun| (&a.outcomes, &a.traces) == (&b.outcomes, &b.traces);
    // Posner and reach trials are chunked separately (their code states differ).
    let reach = specs
        .iter()
        .filter(|s| matches!(s.task, aif_experiments::Task::Reach { .. }))
        .count();
    let chunks = (specs.len() - reach).div_ceil(3) + reach.div_ceil(3);
    let first = run_plan(&config, &specs, Some(&checkpoints("w1", false)));
    assert_eq!(first.agents_made, chunks);
    assert!(!first.traces.is_empty(), "no covert-shift trace recorded");
    // Resumed with every chunk on disk: nothing runs, same numbers.
    let resumed = run_plan(&config, &specs, Some(&checkpoints("w1", true)));
    assert_eq!(resumed.agents_made, 0);
    assert!(same(&first, &resumed));
    // A lost chunk and a torn one run again; the others are read.
    std::fs::remove_file(dir.join("chunk-00001.json")).unwrap();
    std::fs::write(dir.join("chunk-00000.json"), "{ torn").unwrap();
    let partly = run_plan(&config, &specs, Some(&checkpoints("w1", true)));
    assert_eq!(partly.agents_made, 2);
    assert!(same(&first, &partly));
    // Another key (other weights) or another config reuses nothing.
    let other_key = run_plan(&config, &specs, Some(&checkpoints("w2", true)));
    assert_eq!(other_key.agents_made, chunks);
    config.timeline.max_target_steps += 1;
    let other_config = run_plan(&config, &specs, Some(&checkpoints("w2", true)));
    assert_eq!(other_config.agents_made, chunks);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn shared_histories_give_the_bits_of_trials_run_alone() {
    // Every condition at three CTOAs (the plan's cue depends only on the
    // trial index, so each index's 12 Posner trials share a cue per cue
    // type) and reach trials, which share nothing.
    let specs = mixed_specs(&PositionRange::default());
    let (shared, shared_rec) = pool(2).install(|| run_mixed(&specs, None, true));
    let (alone, alone_rec) = pool(2).install(|| run_mixed(&specs, None, false));
    assert_eq!(shared, alone, "outcomes");
    // Every step of every trial, the shared steps included (recorded from
    // the root), has the same bits.
    assert_eq!(shared_rec.all, alone_rec.all, "per-step records");
    assert!(
        shared.iter().any(|o| o.1.is_some()),
        "no Posner trial detected its target; the test would be weak"
    );
    // Sharing happened, as planned: alone, every recorded step is one agent
    // step; shared, each cue's trials step their common history once (up to
    // their latest onset) instead of once per trial.
    let tl = timeline();
    assert_eq!(alone_rec.agent_steps, alone_rec.records);
    let mut onsets: BTreeMap<(CueKind, [u64; 3]), Vec<usize>> = BTreeMap::new();
    for s in &specs {
        let Task::Posner { condition, .. } = s.task else {
            continue;
        };
        let key = (condition.cue, s.cue_position.map(f64::to_bits));
        onsets
            .entry(key)
            .or_default()
            .push(tl.target_onset(&s.task));
    }
    let saved: usize = onsets
        .values()
        .map(|o| o.iter().sum::<usize>() - o.iter().max().unwrap())
        .sum();
    assert_eq!(shared_rec.agent_steps + saved, alone_rec.agent_steps);
}

/// Per trial: id, reaction time, reach time.
type Outcomes = Vec<(usize, Option<usize>, Option<usize>)>;

/// Runs `specs` with `share` in the worlds `timing` makes (`None`: plain
/// `SimulatedWorld`s through `run_trials_with`), camera noise 1e-4.
fn run_mixed(
    specs: &[TrialSpec],
    timing: Option<aif_scene::RosTiming>,
    share: bool,
) -> (Outcomes, LastBelief) {
    use aif_scene::{RosTimedWorld, Scene, SimulatedWorld};
    let mut a = agent(Convention::Reference);
    let mut rec = LastBelief::default();
    let options = RunOptions {
        share_histories: share,
    };
    let out = match timing {
        None => run_trials_with(
            &mut a,
            specs,
            &timeline(),
            1e-4,
            options,
            &mut |_, _| {},
            Some(&mut rec),
        ),
        Some(timing) => aif_experiments::runner::run_trials_in(
            &mut a,
            specs,
            &timeline(),
            &mut |spec: &TrialSpec| {
                let inner = SimulatedWorld::new(Scene::paper(), 1e-4, spec.seed)?;
                Ok(RosTimedWorld::new(inner, timing)?)
            },
            options,
            &mut |_| {},
            Some(&mut rec),
        ),
    }
    .unwrap();
    let outcomes = out
        .iter()
        .map(|o| (o.spec.id, o.reaction_time, o.reach_time))
        .collect();
    (outcomes, rec)
}

#[test]
fn a_ros_timed_run_gives_the_same_bits_with_and_without_shared_histories() {
    let specs = mixed_specs(&PositionRange::default());
    let timing = aif_scene::RosTiming::default();
    let (shared, shared_rec) = pool(2).install(|| run_mixed(&specs, Some(timing), true));
    let (alone, alone_rec) = pool(2).install(|| run_mixed(&specs, Some(timing), false));
    assert_eq!(shared, alone, "outcomes");
    assert_eq!(shared_rec.all, alone_rec.all, "per-step records");
    assert!(
        shared_rec.agent_steps < alone_rec.agent_steps,
        "no history was shared; the test would be weak"
    );
    assert!(
        shared.iter().any(|o| o.1.is_some()),
        "no Posner trial detected its target; the test would be weak"
    );
    // The timing changes what the agents see (the lagged image at target
    // onset, the rate-limited reach), so the comparison above is not that
    // of two plain runs.
    let (_, plain_rec) = pool(2).install(|| run_mixed(&specs, None, true));
    assert_ne!(shared_rec.all, plain_rec.all, "the timing changed nothing");
}

#[test]
fn the_ideal_ros_timing_gives_the_bits_of_simulated_worlds() {
    let specs = mixed_specs(&PositionRange::default());
    for share in [true, false] {
        let (plain, plain_rec) = pool(2).install(|| run_mixed(&specs, None, share));
        let (ideal, ideal_rec) =
            pool(2).install(|| run_mixed(&specs, Some(aif_scene::RosTiming::ideal()), share));
        assert_eq!(plain, ideal, "outcomes, share {share}");
        assert_eq!(
            plain_rec.all, ideal_rec.all,
            "per-step records, share {share}"
        );
        assert!(
            plain.iter().any(|o| o.1.is_some()),
            "no Posner trial detected its target; the test would be weak"
        );
    }
}
