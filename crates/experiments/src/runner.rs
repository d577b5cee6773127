//! Runs trials in lockstep: every active trial of a run is one agent of one
//! batch, so each step is one batched decoder call; finished trials drop out.
//!
//! Shared histories: Posner trials with the camera fixed whose cue is the
//! same (cue type and position: the plan draws a cue per trial index, shared
//! by validity and CTOA) see the same senses until their target appears, so
//! their agents are in the same state at that step. The runner steps that
//! common history once (a *root* agent per cue, which is no trial) and forks
//! it into a trial at each member's target onset ([`Agent::fork`]). A
//! trial's numbers are the same bits as when it runs alone (the agent keeps
//! no per-agent state besides beliefs and action, and no sample's numbers
//! depend on its batch); the CTOA sweep then costs about half the agent
//! steps. A [`Recorder`] still sees every step of every trial it wants: a
//! root's steps are recorded as those of its members not yet forked.
//! [`RunOptions::share_histories`] turns sharing off.
//!
//! Worlds: [`run_trials`] and [`run_trials_with`] run every trial in a
//! [`SimulatedWorld`] (the ideal camera); [`run_trials_in`] takes a world
//! factory, so the caller decides the world of each trial (for example a
//! [`RosTimedWorld`](aif_scene::RosTimedWorld), the reference's camera
//! timing), any [`StagedWorld`]. A shared history's root world is made by
//! the factory for the family's first member, and each member continues
//! from a clone of it at its target onset (so a timed world keeps its clock,
//! latched senses and controller state); sharing therefore assumes the
//! factory gives the trials of one family (same cue) worlds that behave the
//! same until their targets appear. Their seeds may differ: shared trials
//! never act, so their worlds never draw action noise. Pass
//! `share_histories: false` for a factory that breaks this.

use crate::error::{ExperimentError, Result};
use crate::protocol::{distance_px, normalized_position, CueKind, Task, Timeline, TrialSpec};
use aif_agent::{ActionMode, Agent, Par, SenseFrame};
use aif_intentions::BeliefView;
use aif_scene::{Cue, Orientation, Scene, SimulatedWorld, StagedWorld};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Phase of a trial at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Empty scene, no cue.
    Init,
    /// Cue shown.
    Cue,
    /// Cue removed, waiting for the target.
    Ctoa,
    /// Target shown.
    Target,
}

impl Phase {
    /// Lower-case name.
    pub fn name(&self) -> &'static str {
        match self {
            Phase::Init => "init",
            Phase::Cue => "cue",
            Phase::Ctoa => "ctoa",
            Phase::Target => "target",
        }
    }
}

/// What happened in one trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrialOutcome {
    /// The trial.
    pub spec: TrialSpec,
    /// Target distance from the image centre at the zero orientation, px.
    pub target_distance_px: f64,
    /// Steps from target onset to the first detection (1 = the first step);
    /// `None`: none within the trial (a Posner miss). A reach trial records
    /// it too: it ends at the reach, which needs a detection.
    pub reaction_time: Option<usize>,
    /// Reach: steps from target onset to a reach; `None`: never reached.
    pub reach_time: Option<usize>,
}

/// How far a run of trials has got, for progress displays. Trials end at
/// different steps, so the agent steps tell the work done better than the
/// trials finished, and the lockstep steps tell the time left.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunProgress {
    /// Trials finished.
    pub finished: usize,
    /// Trials in the run.
    pub total: usize,
    /// Agent steps done: one agent advanced by one step counts one.
    pub agent_steps: u64,
    /// Of `agent_steps`, those of trials read back from checkpoints instead
    /// of run (a rate counts the others).
    pub resumed_agent_steps: u64,
    /// Lockstep steps done: one step of the whole batch counts one. A
    /// lockstep step costs about the same whatever the batch's size, and a
    /// run lasts until its slowest trial ends, so these tell the remaining
    /// time where the agent steps, which thin out in the tail, do not.
    pub lockstep_steps: u64,
    /// Of `lockstep_steps`, those of chunks read back from checkpoints.
    pub resumed_lockstep_steps: u64,
    /// The lockstep steps the run takes at most: until every trial not
    /// finished yet has run to the timeline's maximum. Misses run that
    /// long, so a run with a miss at its latest target onset lasts exactly
    /// this.
    pub lockstep_steps_bound: u64,
    /// The agent steps the run will have taken when every trial has
    /// finished: exact for the steps before the targets and for the finished
    /// trials, estimated for the rest ([`StepEstimate`]); equal to
    /// `agent_steps` at the end.
    pub estimated_agent_steps: u64,
}

impl RunProgress {
    /// Seconds left at the time per lockstep step run so far
    /// (`elapsed_s` over the lockstep steps not read back): the steps left
    /// to [`RunProgress::lockstep_steps_bound`]. `None` before a step ran.
    pub fn seconds_left(&self, elapsed_s: f64) -> Option<f64> {
        let run = self
            .lockstep_steps
            .saturating_sub(self.resumed_lockstep_steps);
        let left = self
            .lockstep_steps_bound
            .saturating_sub(self.lockstep_steps);
        (run > 0).then(|| left as f64 * elapsed_s / run as f64)
    }
}

/// The target steps of a finished trial: to its detection (Posner) or its
/// reach, or the timeline's maximum.
fn target_steps(o: &TrialOutcome, timeline: &Timeline) -> usize {
    let time = match o.spec.task {
        Task::Posner { .. } => o.reaction_time,
        Task::Reach { .. } => o.reach_time,
    };
    time.unwrap_or(timeline.max_target_steps)
}

/// The lockstep step by which a trial has ended at the latest: its target
/// onset plus the timeline's maximum.
fn latest_end(s: &TrialSpec, timeline: &Timeline) -> u64 {
    (timeline.target_onset(&s.task) + timeline.max_target_steps) as u64
}

/// Estimates a run's agent steps while it runs. The steps before the
/// targets appear are known from the plan (a shared history's root steps
/// until its last member's onset, a trial that runs alone until its own);
/// each trial then adds its target steps, known once it ends. For a trial
/// still looking, at `k` target steps, the remaining steps are the mean
/// target length `M` (total target steps run over trials finished: the
/// maximum-likelihood mean of exponential lengths with the unfinished ones
/// censored), capped at the steps it has left; before any trial has
/// finished, `M` is the timeline's maximum.
#[derive(Debug, Clone)]
pub struct StepEstimate {
    before_targets: u64,
    max_target_steps: u64,
    finished: u64,
    finished_target_steps: u64,
}

impl StepEstimate {
    /// The estimate of a run of `specs` before it starts.
    pub fn new(specs: &[TrialSpec], timeline: &Timeline, options: RunOptions) -> Self {
        let (families, single) = families(specs, timeline, options.share_histories);
        let onset = |i: usize| timeline.target_onset(&specs[i].task) as u64;
        let roots: u64 = families
            .iter()
            .filter_map(|f| f.members.last().map(|&m| onset(m)))
            .sum();
        let alone: u64 = single.iter().map(|&i| onset(i)).sum();
        Self {
            before_targets: roots + alone,
            max_target_steps: timeline.max_target_steps as u64,
            finished: 0,
            finished_target_steps: 0,
        }
    }

    /// A trial ended after `target_steps` target steps.
    pub fn finish(&mut self, target_steps: u64) {
        self.finished += 1;
        self.finished_target_steps += target_steps;
    }

    /// The run's agent steps: `looking` holds the target steps so far of
    /// each trial whose target is shown and which has not ended;
    /// `not_started` trials have not seen their target yet.
    pub fn estimate(&self, looking: &[u64], not_started: usize) -> u64 {
        let max = self.max_target_steps as f64;
        let exposure = self.finished_target_steps + looking.iter().sum::<u64>();
        let mean = if self.finished == 0 {
            max
        } else {
            exposure as f64 / self.finished as f64
        };
        let looking: f64 = looking
            .iter()
            .map(|&k| k as f64 + mean.min(max - k as f64).max(0.0))
            .sum();
        let rest = self.before_targets as f64
            + self.finished_target_steps as f64
            + looking
            + not_started as f64 * mean.min(max);
        rest.round() as u64
    }

    /// The lockstep steps a run of `specs` takes at most: the latest target
    /// onset plus the timeline's maximum.
    pub fn lockstep_bound(specs: &[TrialSpec], timeline: &Timeline) -> u64 {
        specs
            .iter()
            .map(|s| latest_end(s, timeline))
            .max()
            .unwrap_or(0)
    }

    /// The lockstep steps a run of `specs` took, from its outcomes: the
    /// latest end of a trial.
    pub fn lockstep_of_outcomes(outcomes: &[TrialOutcome], timeline: &Timeline) -> u64 {
        outcomes
            .iter()
            .map(|o| (timeline.target_onset(&o.spec.task) + target_steps(o, timeline)) as u64)
            .max()
            .unwrap_or(0)
    }

    /// The agent steps a run of `specs` took, from its outcomes (for
    /// trials read back instead of run).
    pub fn of_outcomes(
        specs: &[TrialSpec],
        outcomes: &[TrialOutcome],
        timeline: &Timeline,
        options: RunOptions,
    ) -> u64 {
        let mut estimate = Self::new(specs, timeline, options);
        for o in outcomes {
            estimate.finish(target_steps(o, timeline) as u64);
        }
        estimate.estimate(&[], 0)
    }
}

/// One step of one trial, as seen by a [`Recorder`].
#[derive(Debug, Clone, Copy)]
pub struct StepRecord<'a> {
    /// The trial.
    pub spec: &'a TrialSpec,
    /// Step index from the trial's start.
    pub step: usize,
    /// Phase at this step.
    pub phase: Phase,
    /// The 0-th order belief after the step.
    pub belief: &'a [f64],
    /// The 1st order belief after the step.
    pub velocity: &'a [f64],
    /// The action after the step.
    pub action: [f64; 2],
    /// The camera orientation the step sensed.
    pub camera: Orientation,
    /// The image the step sensed.
    pub image: &'a [f32],
    /// The cue sense of the step.
    pub cue: [f64; 3],
    /// The visual prediction `g(mu)` the step used (3 x 32 x 32).
    pub prediction: Option<&'a [f64]>,
    /// The visual precision the step used (32 x 32).
    pub precision: Option<&'a [f64]>,
    /// Free energy at the beliefs and senses of the step (before its update),
    /// when the recorder asked for it.
    pub free_energy: Option<f64>,
}

/// Receives per-step records of selected trials (traces, trajectories, videos).
pub trait Recorder {
    /// Whether to record this trial.
    fn wants(&self, spec: &TrialSpec) -> bool;
    /// One step.
    fn record(&mut self, record: &StepRecord<'_>);
    /// Whether records should carry the free energy (costs one more
    /// evaluation of the generative model per step).
    fn wants_free_energy(&self) -> bool {
        false
    }
    /// Called after every step with the number of agents it stepped (trials
    /// and shared-history roots): the run's agent steps are their sum.
    fn batch_stepped(&mut self, _agents: usize) {}
}

/// How [`run_trials_with`] runs a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunOptions {
    /// Step the common pre-target history of trials with the same cue once
    /// and fork it at each target onset (module docs). Same outcomes either
    /// way; `true` (the default) saves the repeated steps.
    pub share_histories: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            share_histories: true,
        }
    }
}

fn phase_at(timeline: &Timeline, task: &Task, t: usize) -> Phase {
    if t >= timeline.target_onset(task) {
        Phase::Target
    } else {
        pre_target_phase(timeline, t)
    }
}

/// The phase at step `t` of a trial whose target has not appeared yet (and
/// of a shared-history root, which never sees one).
fn pre_target_phase(timeline: &Timeline, t: usize) -> Phase {
    if t < timeline.init_steps {
        Phase::Init
    } else if t < timeline.init_steps + timeline.cue_steps {
        Phase::Cue
    } else {
        Phase::Ctoa
    }
}

/// One agent of the batch: a trial, or the root of a family of trials that
/// share their history (module docs).
struct Active<W> {
    /// The trial's index in `specs`, or (root) the family's first member.
    index: usize,
    /// `Some(f)`: the root of family `f`, which is no trial.
    root_of: Option<usize>,
    world: W,
    phase: Option<Phase>,
    mode: ActionMode,
    /// Steps from target onset to the first detection, once there was one.
    detected_at: Option<usize>,
}

/// Trials that share their history: indices into `specs`, by target onset.
struct Family {
    members: Vec<usize>,
    /// Members forked so far.
    forked: usize,
}

/// What trials must have in common to share their history: the cue type
/// and the cue position (its bits).
type ShareKey = (CueKind, [u64; 3]);

/// The family key of a trial whose history can be shared, if it can: a
/// Posner trial with the camera fixed (so its world never draws noise) whose
/// target appears after the first step.
fn share_key(spec: &TrialSpec, timeline: &Timeline) -> Option<ShareKey> {
    match spec.task {
        Task::Posner {
            condition,
            action: ActionMode::None,
            ..
        } if timeline.target_onset(&spec.task) > 0 => {
            Some((condition.cue, spec.cue_position.map(f64::to_bits)))
        }
        _ => None,
    }
}

/// Groups the shareable trials into families of at least two (first-seen
/// order; members by target onset, ties in plan order); the rest run alone.
fn families(specs: &[TrialSpec], timeline: &Timeline, share: bool) -> (Vec<Family>, Vec<usize>) {
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut group_of: std::collections::HashMap<ShareKey, usize> = std::collections::HashMap::new();
    let mut single = Vec::new();
    for (i, spec) in specs.iter().enumerate() {
        match share_key(spec, timeline).filter(|_| share) {
            Some(key) => {
                let g = *group_of.entry(key).or_insert_with(|| {
                    groups.push(Vec::new());
                    groups.len() - 1
                });
                groups[g].push(i);
            }
            None => single.push(i),
        }
    }
    let mut families = Vec::new();
    for mut members in groups {
        if members.len() < 2 {
            single.extend(members);
            continue;
        }
        members.sort_by_key(|&i| (timeline.target_onset(&specs[i].task), i));
        families.push(Family { members, forked: 0 });
    }
    single.sort_unstable();
    (families, single)
}

/// The trials whose step agent `a`'s step is: its own, or (a root) those of
/// its family not yet forked, which are recorded from it.
fn stepped_for<'a, W>(families: &'a [Family], a: &'a Active<W>) -> &'a [usize] {
    match a.root_of {
        Some(f) => &families[f].members[families[f].forked..],
        None => std::slice::from_ref(&a.index),
    }
}

fn enter_phase<W: StagedWorld>(world: &mut W, spec: &TrialSpec, phase: Phase) -> Result<()> {
    let camera = world.camera();
    match phase {
        Phase::Init | Phase::Ctoa => {
            world.park(0)?;
            world.set_cue(Cue::off())?;
        }
        Phase::Cue => match spec.task {
            Task::Posner { condition, .. } if condition.cue == CueKind::Endogenous => {
                let [u, v] = normalized_position(&camera, spec.cue_position).ok_or_else(|| {
                    ExperimentError::Invalid {
                        key: "cue position".into(),
                        reason: format!("{:?} is behind the camera", spec.cue_position),
                    }
                })?;
                world.set_cue(Cue::at(u, v))?;
            }
            _ => world.set_object_position(0, spec.cue_position)?,
        },
        Phase::Target => {
            world.set_cue(Cue::off())?;
            world.set_object_position(0, spec.target_position)?;
        }
    }
    Ok(())
}

/// Renders every world whose scene changed (moving cameras re-render each
/// step), split over the agent's tasks; the first error in trial order.
fn refresh<W: StagedWorld + Send>(active: &mut [Active<W>], par: Par) -> Result<()> {
    let chunk = par.chunk(active.len());
    if par.degree() == 1 || active.len() < 2 {
        for a in active.iter_mut() {
            a.world.refresh()?;
        }
        return Ok(());
    }
    let mut results: Vec<Result<()>> = Vec::new();
    active
        .par_chunks_mut(chunk)
        .map(|c| {
            c.iter_mut()
                .try_for_each(|a| a.world.refresh().map_err(Into::into))
        })
        .collect_into_vec(&mut results);
    results.into_iter().collect()
}

/// Runs `specs` to completion on `agent` (which is re-initialised with one
/// agent per trial), sharing histories where it can ([`RunOptions`]).
/// `noise_variance` is the camera action noise; `progress` is called after
/// every step with (finished, total).
pub fn run_trials(
    agent: &mut Agent,
    specs: &[TrialSpec],
    timeline: &Timeline,
    noise_variance: f64,
    progress: &mut dyn FnMut(usize, usize),
    recorder: Option<&mut dyn Recorder>,
) -> Result<Vec<TrialOutcome>> {
    run_trials_with(
        agent,
        specs,
        timeline,
        noise_variance,
        RunOptions::default(),
        progress,
        recorder,
    )
}

/// [`run_trials`] with explicit [`RunOptions`].
pub fn run_trials_with(
    agent: &mut Agent,
    specs: &[TrialSpec],
    timeline: &Timeline,
    noise_variance: f64,
    options: RunOptions,
    progress: &mut dyn FnMut(usize, usize),
    recorder: Option<&mut dyn Recorder>,
) -> Result<Vec<TrialOutcome>> {
    run_trials_in(
        agent,
        specs,
        timeline,
        &mut |spec: &TrialSpec| {
            Ok(SimulatedWorld::new(
                Scene::paper(),
                noise_variance,
                spec.seed,
            )?)
        },
        options,
        &mut |p: &RunProgress| progress(p.finished, p.total),
        recorder,
    )
}

/// [`run_trials_with`] in the worlds `make_world` makes: one per trial that
/// runs alone and one per shared-history root (made for the family's first
/// member; its members continue from clones of it, module docs). The world
/// owns the camera noise (a [`SimulatedWorld`]'s `noise_variance` and seed).
/// `make_world` is called before the first step: for the roots (in the
/// order their families first appear in `specs`), then for the trials that
/// run alone, in plan order. `progress` is called after every step with the
/// trials finished and the agent steps done and estimated ([`RunProgress`]).
pub fn run_trials_in<W>(
    agent: &mut Agent,
    specs: &[TrialSpec],
    timeline: &Timeline,
    make_world: &mut dyn FnMut(&TrialSpec) -> Result<W>,
    options: RunOptions,
    progress: &mut dyn FnMut(&RunProgress),
    mut recorder: Option<&mut dyn Recorder>,
) -> Result<Vec<TrialOutcome>>
where
    W: StagedWorld + Clone + Send,
{
    timeline.validate()?;
    if specs.is_empty() {
        return Ok(Vec::new());
    }
    let mut outcomes: Vec<Option<TrialOutcome>> = vec![None; specs.len()];
    let wanted: Vec<bool> = specs
        .iter()
        .map(|s| recorder.as_ref().is_some_and(|r| r.wants(s)))
        .collect();
    let mut estimate = StepEstimate::new(specs, timeline, options);
    let mut agent_steps = 0u64;
    // How many unfinished trials end at the latest by each lockstep step
    // (a few distinct values, one per target onset): the run's bound is the
    // last key.
    let mut unfinished_ends: std::collections::BTreeMap<u64, usize> = Default::default();
    for s in specs {
        *unfinished_ends.entry(latest_end(s, timeline)).or_default() += 1;
    }
    let mut looking: Vec<u64> = Vec::with_capacity(specs.len());
    let (mut families, single) = families(specs, timeline, options.share_histories);
    let mut active: Vec<Active<W>> = Vec::with_capacity(single.len() + families.len());
    for (f, family) in families.iter().enumerate() {
        active.push(Active {
            index: family.members[0],
            root_of: Some(f),
            world: make_world(&specs[family.members[0]])?,
            phase: None,
            mode: ActionMode::None,
            detected_at: None,
        });
    }
    for &index in &single {
        active.push(Active {
            index,
            root_of: None,
            world: make_world(&specs[index])?,
            phase: None,
            mode: specs[index].task.action(),
            detected_at: None,
        });
    }
    let dt = agent.config().dt;
    let mut finished = 0;
    let mut modes = Vec::with_capacity(specs.len());
    let mut actions: Vec<[f64; 2]> = Vec::with_capacity(specs.len());
    let mut keep: Vec<bool> = Vec::with_capacity(specs.len());
    let mut forks: Vec<usize> = Vec::new();
    for t in 0.. {
        if active.is_empty() {
            break;
        }
        if t > 0 && !families.is_empty() {
            // Fork the members whose target appears now; drop the roots
            // that have no member left to fork.
            forks.clear();
            keep.clear();
            let roots = active.len();
            for b in 0..roots {
                let Some(f) = active[b].root_of else {
                    keep.push(true);
                    continue;
                };
                let family = &mut families[f];
                while let Some(&m) = family.members.get(family.forked) {
                    if timeline.target_onset(&specs[m].task) != t {
                        break;
                    }
                    // The member continues from the root's world as it is
                    // after step t - 1; it enters its target phase below.
                    let (world, phase) = (active[b].world.clone(), active[b].phase);
                    active.push(Active {
                        index: m,
                        root_of: None,
                        world,
                        phase,
                        mode: ActionMode::None,
                        detected_at: None,
                    });
                    forks.push(b);
                    family.forked += 1;
                }
                keep.push(family.forked < family.members.len());
            }
            if !forks.is_empty() {
                agent.fork(&forks)?;
                keep.resize(active.len(), true);
            }
            if keep.iter().any(|k| !k) {
                agent.retain(&keep)?;
                let mut it = keep.iter();
                active.retain(|_| *it.next().unwrap_or(&false));
            }
        }
        for a in active.iter_mut() {
            let spec = &specs[a.index];
            let phase = match a.root_of {
                Some(_) => pre_target_phase(timeline, t),
                None => phase_at(timeline, &spec.task, t),
            };
            if a.phase != Some(phase) {
                enter_phase(&mut a.world, spec, phase)?;
                a.phase = Some(phase);
            }
        }
        refresh(&mut active, agent.par())?;
        let frames: Vec<SenseFrame<'_>> = active
            .iter()
            .map(|a| {
                let s = a.world.senses().ok_or_else(|| ExperimentError::Invalid {
                    key: "world".into(),
                    reason: "image not rendered".into(),
                })?;
                Ok(SenseFrame {
                    image: s.image,
                    camera_deg: [s.camera.pitch_deg, s.camera.yaw_deg],
                    cue: s.cue.to_array(),
                })
            })
            .collect::<Result<_>>()?;
        if t == 0 {
            agent.init(&frames)?;
        }
        let trials_of = |a| stepped_for(&families, a);
        let free_energy = match recorder.as_deref() {
            Some(rec)
                if rec.wants_free_energy()
                    && active
                        .iter()
                        .any(|a| trials_of(a).iter().any(|&m| wanted[m])) =>
            {
                Some(agent.free_energy(&frames)?)
            }
            _ => None,
        };
        modes.clear();
        modes.extend(active.iter().map(|a| a.mode));
        actions.clear();
        actions.extend_from_slice(agent.step(&frames, &modes)?);
        agent_steps += active.len() as u64;
        if let Some(rec) = recorder.as_deref_mut() {
            rec.batch_stepped(active.len());
            for (b, a) in active.iter().enumerate() {
                for &m in trials_of(a).iter().filter(|&&m| wanted[m]) {
                    rec.record(&StepRecord {
                        spec: &specs[m],
                        step: t,
                        phase: a.phase.unwrap_or(Phase::Init),
                        belief: agent.beliefs().order(b, 0),
                        velocity: agent.beliefs().order(b, 1),
                        action: actions[b],
                        camera: Orientation {
                            pitch_deg: frames[b].camera_deg[0],
                            yaw_deg: frames[b].camera_deg[1],
                        },
                        image: frames[b].image,
                        cue: frames[b].cue,
                        prediction: agent.prediction(b),
                        precision: agent.visual_precision(b),
                        free_energy: free_energy.as_ref().map(|f| f[b]),
                    });
                }
            }
        }
        drop(frames);
        keep.clear();
        keep.resize(active.len(), true);
        for (b, a) in active.iter_mut().enumerate() {
            let spec = &specs[a.index];
            if a.phase != Some(Phase::Target) {
                if a.mode != ActionMode::None {
                    a.world.act(actions[b], dt)?;
                }
                continue;
            }
            let k = t - timeline.target_onset(&spec.task) + 1;
            let view = BeliefView(agent.beliefs().order(b, 0));
            let detected = agent.detected(b);
            if detected && a.detected_at.is_none() {
                a.detected_at = Some(k);
            }
            let done = match spec.task {
                Task::Posner { .. } => detected,
                Task::Reach { .. } => {
                    let [u, v] = view.target_position();
                    detected && u.hypot(v) < timeline.reach_radius
                }
            };
            if done || k >= timeline.max_target_steps {
                let time = done.then_some(k);
                let (reaction_time, reach_time) = match spec.task {
                    Task::Posner { .. } => (time, None),
                    Task::Reach { .. } => (a.detected_at, time),
                };
                outcomes[a.index] = Some(TrialOutcome {
                    spec: *spec,
                    target_distance_px: distance_px(&a.world.camera(), spec.target_position)
                        .unwrap_or(f64::NAN),
                    reaction_time,
                    reach_time,
                });
                keep[b] = false;
                finished += 1;
                estimate.finish(k as u64);
                let end = latest_end(spec, timeline);
                if let Some(n) = unfinished_ends.get_mut(&end) {
                    *n -= 1;
                    if *n == 0 {
                        unfinished_ends.remove(&end);
                    }
                }
            } else if a.mode != ActionMode::None {
                a.world.act(actions[b], dt)?;
            }
        }
        if keep.iter().any(|k| !k) {
            agent.retain(&keep)?;
            let mut it = keep.iter();
            active.retain(|_| *it.next().unwrap_or(&false));
        }
        looking.clear();
        looking.extend(
            active
                .iter()
                .filter(|a| a.root_of.is_none() && a.phase == Some(Phase::Target))
                .map(|a| (t + 1 - timeline.target_onset(&specs[a.index].task)) as u64),
        );
        let done_steps = t as u64 + 1;
        progress(&RunProgress {
            finished,
            total: specs.len(),
            agent_steps,
            resumed_agent_steps: 0,
            lockstep_steps: done_steps,
            resumed_lockstep_steps: 0,
            lockstep_steps_bound: unfinished_ends
                .last_key_value()
                .map_or(done_steps, |(&e, _)| e.max(done_steps)),
            estimated_agent_steps: estimate
                .estimate(&looking, specs.len() - finished - looking.len()),
        });
    }
    outcomes
        .into_iter()
        .map(|o| {
            o.ok_or_else(|| ExperimentError::Invalid {
                key: "run".into(),
                reason: "a trial did not finish".into(),
            })
        })
        .collect()
}
