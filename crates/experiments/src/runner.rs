//! Runs trials in lockstep: every active trial of a run is one agent of one
//! batch, so each step is one batched decoder call; finished trials drop out.

use crate::error::{ExperimentError, Result};
use crate::protocol::{distance_px, normalized_position, CueKind, Task, Timeline, TrialSpec};
use aif_agent::{ActionMode, Agent, Par, SenseFrame};
use aif_intentions::BeliefView;
use aif_scene::{Cue, Orientation, Scene, SimulatedWorld, World};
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
    /// Posner: steps from target onset to detection (1 = the first step); `None`: miss.
    pub reaction_time: Option<usize>,
    /// Reach: steps from target onset to a reach; `None`: never reached.
    pub reach_time: Option<usize>,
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
}

fn phase_at(timeline: &Timeline, task: &Task, t: usize) -> Phase {
    let onset = timeline.target_onset(task);
    if t >= onset {
        Phase::Target
    } else if t < timeline.init_steps {
        Phase::Init
    } else if t < timeline.init_steps + timeline.cue_steps {
        Phase::Cue
    } else {
        Phase::Ctoa
    }
}

struct Active {
    index: usize,
    world: SimulatedWorld,
    phase: Option<Phase>,
    mode: ActionMode,
}

fn enter_phase(world: &mut SimulatedWorld, spec: &TrialSpec, phase: Phase) -> Result<()> {
    let camera = world.scene().camera;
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
fn refresh(active: &mut [Active], par: Par) -> Result<()> {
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
/// agent per trial). `noise_variance` is the camera action noise; `progress`
/// is called after every step with (finished, total).
pub fn run_trials(
    agent: &mut Agent,
    specs: &[TrialSpec],
    timeline: &Timeline,
    noise_variance: f64,
    progress: &mut dyn FnMut(usize, usize),
    mut recorder: Option<&mut dyn Recorder>,
) -> Result<Vec<TrialOutcome>> {
    timeline.validate()?;
    if specs.is_empty() {
        return Ok(Vec::new());
    }
    let camera = Scene::paper().camera;
    let mut outcomes: Vec<Option<TrialOutcome>> = vec![None; specs.len()];
    let mut active: Vec<Active> = specs
        .iter()
        .enumerate()
        .map(|(index, spec)| {
            Ok(Active {
                index,
                world: SimulatedWorld::new(Scene::paper(), noise_variance, spec.seed)?,
                phase: None,
                mode: spec.task.action(),
            })
        })
        .collect::<Result<_>>()?;
    let wanted: Vec<bool> = specs
        .iter()
        .map(|s| recorder.as_ref().is_some_and(|r| r.wants(s)))
        .collect();
    let dt = agent.config().dt;
    let mut finished = 0;
    let mut modes = Vec::with_capacity(specs.len());
    let mut actions: Vec<[f64; 2]> = Vec::with_capacity(specs.len());
    let mut keep: Vec<bool> = Vec::with_capacity(specs.len());
    for t in 0.. {
        if active.is_empty() {
            break;
        }
        for a in active.iter_mut() {
            let spec = &specs[a.index];
            let phase = phase_at(timeline, &spec.task, t);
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
        let free_energy = match recorder.as_deref() {
            Some(rec) if rec.wants_free_energy() && active.iter().any(|a| wanted[a.index]) => {
                Some(agent.free_energy(&frames)?)
            }
            _ => None,
        };
        modes.clear();
        modes.extend(active.iter().map(|a| a.mode));
        actions.clear();
        actions.extend_from_slice(agent.step(&frames, &modes)?);
        if let Some(rec) = recorder.as_deref_mut() {
            for (b, a) in active.iter().enumerate() {
                if wanted[a.index] {
                    rec.record(&StepRecord {
                        spec: &specs[a.index],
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
                    Task::Reach { .. } => (None, time),
                };
                outcomes[a.index] = Some(TrialOutcome {
                    spec: *spec,
                    target_distance_px: distance_px(&camera, spec.target_position)
                        .unwrap_or(f64::NAN),
                    reaction_time,
                    reach_time,
                });
                keep[b] = false;
                finished += 1;
            } else if a.mode != ActionMode::None {
                a.world.act(actions[b], dt)?;
            }
        }
        if keep.iter().any(|k| !k) {
            agent.retain(&keep)?;
            let mut it = keep.iter();
            active.retain(|_| *it.next().unwrap_or(&false));
        }
        progress(finished, specs.len());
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
