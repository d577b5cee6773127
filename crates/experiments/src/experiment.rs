//! The paper's experiment set: plan, run (in lockstep chunks), analyse.

use crate::code_state::{CameraActuation, CodeState};
use crate::decoder_config::DecoderConfig;
use crate::eccentricity::{
    eccentricity_profile, posner_main_ctoa_trials, profile_json, reference_profile,
    EccentricityProfile,
};
use crate::error::{ExperimentError, Result};
use crate::protocol::{
    posner_trials, reach_trials, Condition, CueKind, Task, Timeline, TrialSpec, Validity,
};
use crate::runner::{
    run_trials_in, Recorder, RunOptions, RunProgress, StepEstimate, StepRecord, TrialOutcome,
};
use crate::stats::{mean, mean_difference, mean_spearman, paired_difference, slope_difference};
use aif_agent::{ActionMode, Agent, AgentConfig};
use aif_intentions::BeliefLayout as L;
use aif_scene::{RosTimedWorld, Scene, SimulatedWorld};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What to run (defaults: the paper's trial counts, seed 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentConfig {
    /// Posner trials per condition and CTOA (200).
    pub trials_per_condition: usize,
    /// CTOAs of the sweep (0, 100, ..., 600); 100 is the main Posner task.
    pub ctoas: Vec<usize>,
    /// Reach trials per action mode (500).
    pub reach_trials: usize,
    /// Seed of every random draw of the run.
    pub seed: u64,
    /// Trials stepped together in one lockstep batch (default
    /// [`ALL_TRIALS`]: every trial of the run, all conditions, CTOAs and
    /// reach trials, in one batch). Not a memory knob: the decoder is called
    /// in sub-batches of at most [`aif_agent::DECODER_MAX_BATCH`] whatever
    /// this is, and outcomes do not depend on it.
    pub batch_size: usize,
    /// Step the common pre-target history of the Posner trials that share a
    /// cue once and fork it at each target onset (default `true`; about
    /// half the agent steps of the CTOA sweep). Outcomes are the same bits
    /// either way ([`crate::runner`]); only trials in the same batch share.
    pub share_histories: bool,
    /// Phase durations.
    pub timeline: Timeline,
    /// The code state of the Posner task and the CTOA sweep (MODEL.md
    /// section 10; default: the reference's, under the whole-belief clip).
    /// Keys a config leaves out keep these defaults.
    #[serde(deserialize_with = "crate::code_state::posner_table")]
    pub posner: CodeState,
    /// The code state of the reach task (default: the reference's, without
    /// the whole-belief clip).
    #[serde(deserialize_with = "crate::code_state::reach_table")]
    pub reach: CodeState,
    /// How the agent's decoder is built from the trained network.
    pub decoder: DecoderConfig,
    /// The agent (its belief bounds come from the code state of each task).
    pub agent: AgentConfig,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        Self {
            trials_per_condition: 200,
            ctoas: (0..=6).map(|k| 100 * k).collect(),
            reach_trials: 500,
            seed: 0,
            batch_size: ALL_TRIALS,
            share_histories: true,
            timeline: Timeline::default(),
            posner: CodeState::posner_reference(),
            reach: CodeState::reach_reference(),
            decoder: DecoderConfig::default(),
            agent: AgentConfig::default(),
        }
    }
}

/// Default `batch_size`: more trials than any run has, i.e. all of them in
/// one lockstep batch.
pub const ALL_TRIALS: usize = 1_000_000_000;

/// The CTOA of the main Posner task and of the covert-shift traces.
pub const MAIN_CTOA: usize = 100;

/// Most Posner trials per condition and CTOA (500 times the paper's 200).
pub const MAX_TRIALS_PER_CONDITION: usize = 100_000;
/// Most reach trials per action mode (500 times the paper's 500).
pub const MAX_REACH_TRIALS: usize = 250_000;
/// Most CTOAs in a sweep (the paper's has 7).
pub const MAX_CTOAS: usize = 100;
/// Longest phase of a trial, steps (init, cue, each CTOA, the wait after
/// target onset; the paper's longest is 1000): a trial of four such phases
/// takes under a minute of one core.
pub const MAX_PHASE_STEPS: usize = 100_000;

impl ExperimentConfig {
    /// Checks every value, naming the key of the first bad one.
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &str, reason: String| {
            Err(ExperimentError::Invalid {
                key: key.into(),
                reason,
            })
        };
        if !(1..=MAX_TRIALS_PER_CONDITION).contains(&self.trials_per_condition) {
            return bad(
                "trials_per_condition",
                format!(
                    "must lie in 1..={MAX_TRIALS_PER_CONDITION}, got {}",
                    self.trials_per_condition
                ),
            );
        }
        if self.seed > i64::MAX as u64 {
            return bad(
                "seed",
                format!(
                    "must be at most {} (a TOML integer), got {}",
                    i64::MAX,
                    self.seed
                ),
            );
        }
        if self.reach_trials > MAX_REACH_TRIALS {
            return bad(
                "reach_trials",
                format!(
                    "must be at most {MAX_REACH_TRIALS}, got {}",
                    self.reach_trials
                ),
            );
        }
        if !self.ctoas.contains(&MAIN_CTOA) {
            return bad("ctoas", format!("must include the main CTOA {MAIN_CTOA}"));
        }
        if self.ctoas.len() > MAX_CTOAS {
            return bad(
                "ctoas",
                format!("at most {MAX_CTOAS} CTOAs, got {}", self.ctoas.len()),
            );
        }
        if let Some(&k) = self.ctoas.iter().find(|&&k| k > MAX_PHASE_STEPS) {
            return bad(
                "ctoas",
                format!("each CTOA must be at most {MAX_PHASE_STEPS} steps, got {k}"),
            );
        }
        let mut sorted = self.ctoas.clone();
        sorted.sort_unstable();
        if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
            return bad(
                "ctoas",
                format!(
                    "CTOA {} is listed twice (each CTOA's trials would run twice)",
                    w[0]
                ),
            );
        }
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1".into());
        }
        self.posner.validate("posner")?;
        self.reach.validate("reach")?;
        self.timeline.validate()?;
        self.agent
            .validate()
            .map_err(|e| ExperimentError::Invalid {
                key: "agent".into(),
                reason: e.to_string(),
            })?;
        Ok(())
    }

    /// The run's blocks in plan order: each task (a condition at a CTOA,
    /// then each reach mode) with its first trial id and its trial count.
    fn plan_blocks(&self) -> impl Iterator<Item = (Task, usize, usize)> + '_ {
        let posner = self.ctoas.iter().flat_map(|&ctoa| {
            Condition::ALL
                .into_iter()
                .map(move |condition| Task::Posner {
                    condition,
                    ctoa,
                    action: ActionMode::None,
                })
        });
        let reach = [ActionMode::BottomUp, ActionMode::TopDown]
            .into_iter()
            .map(|mode| Task::Reach { mode });
        posner
            .map(|t| (t, self.trials_per_condition))
            .chain(reach.map(|t| (t, self.reach_trials)))
            .scan(0, |first, (task, count)| {
                let block = (task, *first, count);
                *first += count;
                Some(block)
            })
    }

    /// The first `n` trials of `task` (the run's seed and ranges, the
    /// task's `action` ignored) with ids from `first`.
    pub fn block_trials(&self, task: Task, n: usize, first: usize) -> Vec<TrialSpec> {
        match task {
            Task::Posner {
                condition, ctoa, ..
            } => posner_trials(condition, ctoa, n, self.seed, &self.posner.positions, first),
            Task::Reach { mode } => reach_trials(mode, n, self.seed, &self.reach.positions, first),
        }
    }

    /// How many trials [`plan`](Self::plan) holds.
    pub fn plan_len(&self) -> usize {
        self.plan_blocks().map(|(_, _, count)| count).sum()
    }

    /// Every trial of the run: the Posner sweep (each condition at each
    /// CTOA), then the reach task (bottom-up, top-down).
    pub fn plan(&self) -> Vec<TrialSpec> {
        self.plan_blocks()
            .flat_map(|(task, first, count)| self.block_trials(task, count, first))
            .collect()
    }

    /// The trial of [`plan`](Self::plan) that runs `task` as the
    /// `index`-th trial of its condition and CTOA (Posner; the task's
    /// `action` is ignored) or of its action mode (reach), with the plan's
    /// id and action-noise seed, without building the plan. `None` when the
    /// run has no such trial (a CTOA it does not sweep, an index beyond its
    /// trial count, a reach task without action).
    pub fn trial_of_plan(&self, task: Task, index: usize) -> Option<TrialSpec> {
        let (first, count) = self.block_of(task)?;
        if index >= count {
            return None;
        }
        self.block_trials(task, index + 1, first).pop()
    }

    /// Where the plan runs `task` (a Posner task's `action` ignored): its
    /// first trial id and its trial count; `None` if the plan does not.
    pub fn block_of(&self, task: Task) -> Option<(usize, usize)> {
        let same = |t: &Task| match (*t, task) {
            (
                Task::Posner {
                    condition: a,
                    ctoa: x,
                    ..
                },
                Task::Posner {
                    condition: b,
                    ctoa: y,
                    ..
                },
            ) => a == b && x == y,
            (a, b) => a == b,
        };
        self.plan_blocks()
            .find(|(t, _, _)| same(t))
            .map(|(_, first, count)| (first, count))
    }
}

/// Per-step covert-shift measurements of the main-CTOA valid trials.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ShiftTrace {
    /// Trial id.
    pub trial: usize,
    /// Cue type.
    pub cue: Option<CueKind>,
    /// True target distance from the image centre, px.
    pub target_px: f64,
    /// Per step: focus-centre distance from the image centre, px.
    pub focus_px: Vec<f64>,
    /// Per step: position-belief (z0, z1) distance from the image centre, px.
    pub belief_px: Vec<f64>,
}

/// Records the covert-shift traces of the main-CTOA valid Posner trials.
#[derive(Debug, Default)]
pub struct ShiftRecorder {
    /// Traces by trial id.
    pub traces: BTreeMap<usize, ShiftTrace>,
    /// Agent steps run (one per agent per step; chunks read from a
    /// checkpoint are not counted).
    pub agent_steps: u64,
}

impl Recorder for ShiftRecorder {
    fn wants(&self, spec: &TrialSpec) -> bool {
        matches!(spec.task, Task::Posner { condition, ctoa, .. } if ctoa == MAIN_CTOA && condition.validity == Validity::Valid)
    }
    fn record(&mut self, r: &StepRecord<'_>) {
        let Task::Posner { condition, .. } = r.spec.task else {
            return;
        };
        let t = self.traces.entry(r.spec.id).or_insert_with(|| ShiftTrace {
            trial: r.spec.id,
            cue: Some(condition.cue),
            target_px: crate::protocol::distance_px(
                &aif_scene::Camera::default(),
                r.spec.target_position,
            )
            .unwrap_or(f64::NAN),
            ..Default::default()
        });
        let b = r.belief;
        t.focus_px.push(16.0 * b[L::FOCUS_U].hypot(b[L::FOCUS_V]));
        t.belief_px.push(16.0 * b[L::Z_U].hypot(b[L::Z_V]));
    }
    fn batch_stepped(&mut self, agents: usize) {
        self.agent_steps += agents as u64;
    }
}

/// Where [`run`] keeps the outcomes of finished chunks, so that a long run
/// that stops can continue where it was (`reproduce --resume`).
#[derive(Debug, Clone)]
pub struct Checkpoints {
    /// Directory of the chunk files (created when missing).
    pub dir: std::path::PathBuf,
    /// What else the outcomes depend on besides the config and the trials
    /// (e.g. the weights' checksum): a chunk file made with another key is
    /// not reused.
    pub key: String,
    /// Reuse matching chunk files (otherwise they are overwritten).
    pub resume: bool,
}

/// One finished chunk on disk (JSON), with what made it: it is reused only
/// for the same key, config and trials. The config is kept as its TOML
/// text (TOML writes the infinite limits JSON cannot); JSON keeps every
/// finite f64 exactly (serde_json's `float_roundtrip`). A file that does not
/// parse (torn, or a non-finite number) is run again, never misread.
#[derive(Debug, Serialize, Deserialize)]
struct ChunkFile {
    key: String,
    config_toml: String,
    specs: Vec<TrialSpec>,
    outcomes: Vec<TrialOutcome>,
    traces: Vec<ShiftTrace>,
}

fn config_toml(config: &ExperimentConfig) -> Result<String> {
    toml::to_string(config).map_err(|e| ExperimentError::Output {
        path: "checkpoint".into(),
        reason: format!("the config cannot be written as TOML: {e}"),
    })
}

fn load_chunk(
    path: &std::path::Path,
    key: &str,
    config_toml: &str,
    specs: &[TrialSpec],
) -> Option<ChunkFile> {
    let text = std::fs::read_to_string(path).ok()?;
    let chunk: ChunkFile = serde_json::from_str(&text).ok()?;
    let matches = chunk.key == key
        && chunk.config_toml == config_toml
        && chunk.specs == specs
        && chunk.outcomes.len() == specs.len();
    matches.then_some(chunk)
}

fn save_chunk(path: &std::path::Path, chunk: &ChunkFile) -> Result<()> {
    let io = |source| ExperimentError::Io {
        path: path.display().to_string(),
        source,
    };
    let text = serde_json::to_string(chunk).map_err(|e| ExperimentError::Output {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    // Write then rename, so a run stopped mid-write leaves no torn file.
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

impl ExperimentConfig {
    /// The code state a trial of `task` runs in.
    pub fn code_state(&self, task: &Task) -> &CodeState {
        match task {
            Task::Posner { .. } => &self.posner,
            Task::Reach { .. } => &self.reach,
        }
    }

    /// The agent configuration of a trial of `task`: `agent` with the belief
    /// bounds of the task's code state (under the agent's convention).
    pub fn agent_for(&self, task: &Task) -> AgentConfig {
        self.code_state(task).agent_config(&self.agent)
    }
}

/// Runs `specs`, which must all be of one code state (all Posner or all
/// reach trials), on `agent` in the worlds of that state's camera model.
pub fn run_in_code_state(
    config: &ExperimentConfig,
    agent: &mut Agent,
    specs: &[TrialSpec],
    progress: &mut dyn FnMut(&RunProgress),
    recorder: Option<&mut dyn Recorder>,
) -> Result<Vec<TrialOutcome>> {
    let Some(first) = specs.first() else {
        return Ok(Vec::new());
    };
    if specs
        .iter()
        .any(|s| !std::ptr::eq(config.code_state(&s.task), config.code_state(&first.task)))
    {
        return Err(ExperimentError::Invalid {
            key: "run".into(),
            reason: "the trials of one batch must share a code state (Posner or reach)".into(),
        });
    }
    let state = config
        .code_state(&first.task)
        .effective(config.agent.convention);
    let noise = config.agent.action.noise_variance;
    let options = RunOptions {
        share_histories: config.share_histories,
    };
    let simulated = |spec: &TrialSpec| -> Result<SimulatedWorld> {
        Ok(SimulatedWorld::new(Scene::paper(), noise, spec.seed)?)
    };
    match state.camera {
        CameraActuation::Ideal => run_trials_in(
            agent,
            specs,
            &config.timeline,
            &mut |spec| simulated(spec),
            options,
            progress,
            recorder,
        ),
        CameraActuation::Ros => run_trials_in(
            agent,
            specs,
            &config.timeline,
            &mut |spec| Ok(RosTimedWorld::new(simulated(spec)?, state.ros_timing)?),
            options,
            progress,
            recorder,
        ),
    }
}

/// Runs the plan on agents from `make_agent` (called with the agent
/// configuration of the code state of the trials it will run: Posner and
/// reach trials run in separate batches): each group in one lockstep batch
/// (the default `batch_size`), or in chunks of `batch_size` trials run one
/// after another (same outcomes: a trial's numbers do not depend on the
/// others in its batch); `progress` after every step and every chunk read
/// back, over the whole plan (the chunks not started yet are estimated at
/// the agent steps per trial of those so far). With `checkpoints`,
/// every finished chunk is written to its directory, and with `resume` a
/// chunk whose file matches (same config, trials and key) is read instead
/// of run.
pub fn run(
    config: &ExperimentConfig,
    specs: &[TrialSpec],
    make_agent: &mut dyn FnMut(&AgentConfig) -> Result<Agent>,
    progress: &mut dyn FnMut(&RunProgress),
    recorder: &mut ShiftRecorder,
    checkpoints: Option<&Checkpoints>,
) -> Result<Vec<TrialOutcome>> {
    if config.batch_size == 0 {
        return Err(ExperimentError::Invalid {
            key: "batch_size".into(),
            reason: "must be at least 1".into(),
        });
    }
    if let Some(c) = checkpoints {
        std::fs::create_dir_all(&c.dir).map_err(|source| ExperimentError::Io {
            path: c.dir.display().to_string(),
            source,
        })?;
    }
    let toml_text = match checkpoints {
        Some(_) => config_toml(config)?,
        None => String::new(),
    };
    let mut outcomes = Vec::with_capacity(specs.len());
    let total = specs.len();
    // Consecutive runs of trials of one code state, each cut into chunks.
    let is_reach = |s: &TrialSpec| matches!(s.task, Task::Reach { .. });
    let chunks: Vec<&[TrialSpec]> = specs
        .chunk_by(|a, b| is_reach(a) == is_reach(b))
        .flat_map(|group| group.chunks(config.batch_size))
        .collect();
    let options = RunOptions {
        share_histories: config.share_histories,
    };
    // The chunks before this one, run or read back (their steps exact), and
    // each chunk's lockstep bound, for those not started.
    let mut before = RunProgress {
        total,
        ..RunProgress::default()
    };
    let bounds: Vec<u64> = chunks
        .iter()
        .map(|c| StepEstimate::lockstep_bound(c, &config.timeline))
        .collect();
    // The plan's progress from chunk `k`'s: the chunks after it at the
    // agent steps per trial so far and at their lockstep bounds.
    let whole = |k: usize, before: &RunProgress, chunk_len: usize, p: &RunProgress| {
        let so_far = before.agent_steps + p.estimated_agent_steps;
        let started = before.finished + chunk_len;
        let later = (total - started) as f64 * so_far as f64 / started.max(1) as f64;
        RunProgress {
            finished: before.finished + p.finished,
            total,
            agent_steps: before.agent_steps + p.agent_steps,
            resumed_agent_steps: before.resumed_agent_steps,
            estimated_agent_steps: so_far + later.round() as u64,
            lockstep_steps: before.lockstep_steps + p.lockstep_steps,
            resumed_lockstep_steps: before.resumed_lockstep_steps,
            lockstep_steps_bound: before.lockstep_steps
                + p.lockstep_steps_bound
                + bounds[k + 1..].iter().sum::<u64>(),
        }
    };
    for (k, chunk) in chunks.iter().enumerate() {
        let path = checkpoints.map(|c| c.dir.join(format!("chunk-{k:05}.json")));
        if let (Some(c), Some(path)) = (checkpoints, &path) {
            if let Some(saved) = c
                .resume
                .then(|| load_chunk(path, &c.key, &toml_text, chunk))
                .flatten()
            {
                for t in saved.traces {
                    recorder.traces.insert(t.trial, t);
                }
                let steps =
                    StepEstimate::of_outcomes(chunk, &saved.outcomes, &config.timeline, options);
                let lockstep =
                    StepEstimate::lockstep_of_outcomes(&saved.outcomes, &config.timeline);
                before.finished += chunk.len();
                before.agent_steps += steps;
                before.resumed_agent_steps += steps;
                before.lockstep_steps += lockstep;
                before.resumed_lockstep_steps += lockstep;
                outcomes.extend(saved.outcomes);
                progress(&whole(k, &before, 0, &RunProgress::default()));
                continue;
            }
        }
        let mut agent = make_agent(&config.agent_for(&chunk[0].task))?;
        let mut chunk_recorder = ShiftRecorder::default();
        let out = run_in_code_state(
            config,
            &mut agent,
            chunk,
            &mut |p| progress(&whole(k, &before, chunk.len(), p)),
            Some(&mut chunk_recorder),
        )?;
        before.finished += chunk.len();
        before.agent_steps += chunk_recorder.agent_steps;
        before.lockstep_steps += StepEstimate::lockstep_of_outcomes(&out, &config.timeline);
        if let (Some(c), Some(path)) = (checkpoints, &path) {
            save_chunk(
                path,
                &ChunkFile {
                    key: c.key.clone(),
                    config_toml: toml_text.clone(),
                    specs: chunk.to_vec(),
                    outcomes: out.clone(),
                    traces: chunk_recorder.traces.values().cloned().collect(),
                },
            )?;
        }
        recorder.traces.append(&mut chunk_recorder.traces);
        recorder.agent_steps += chunk_recorder.agent_steps;
        outcomes.extend(out);
    }
    Ok(outcomes)
}

/// One finding of the paper with the statistic that decides it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Finding {
    /// Key in `summary.json`.
    pub key: String,
    /// The paper's claim.
    pub claim: String,
    /// Held at 95%? (false when not tested)
    pub held: bool,
    /// Whether the run had the trials that decide it (the reach finding
    /// without reach trials has none).
    pub tested: bool,
    /// The deciding statistics, described.
    pub evidence: String,
}

impl Finding {
    /// `held`, `not held` or `not tested`.
    pub fn verdict(&self) -> &'static str {
        match (self.tested, self.held) {
            (false, _) => "not tested",
            (true, true) => "held",
            (true, false) => "not held",
        }
    }
}

/// Mean RT and miss rate of one cell (condition x CTOA).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Cell {
    /// Mean RT over detected trials (steps).
    pub mean_rt: f64,
    /// Fraction of trials without detection.
    pub miss_rate: f64,
    /// Trials.
    pub trials: usize,
}

/// Everything the report needs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Analysis {
    /// Cells by CTOA then condition key.
    pub cells: BTreeMap<usize, BTreeMap<String, Cell>>,
    /// Mean reach time bottom-up (trials < 16 px) and top-down (reached within 500).
    pub reach_time: BTreeMap<String, f64>,
    /// Reach success fractions.
    pub reach_rate: BTreeMap<String, f64>,
    /// The six findings.
    pub findings: Vec<Finding>,
    /// Detection by target distance at CTOA 100, the four conditions pooled.
    pub eccentricity: EccentricityProfile,
}

fn rts(outcomes: &[TrialOutcome], c: Condition, ctoa: usize) -> (Vec<f64>, Vec<f64>, usize) {
    let mut rt = Vec::new();
    let mut dist = Vec::new();
    let mut n = 0;
    for o in outcomes {
        if let Task::Posner {
            condition, ctoa: k, ..
        } = o.spec.task
        {
            if condition == c && k == ctoa {
                n += 1;
                if let Some(r) = o.reaction_time {
                    rt.push(r as f64);
                    dist.push(o.target_distance_px);
                }
            }
        }
    }
    (rt, dist, n)
}

/// The reference's valid - invalid mean RT at CTOA 500-600 in its own
/// per-trial logs (steps; not significant there, MODEL.md section 10).
pub const REFERENCE_LATE_VALIDITY_EFFECT: (f64, f64) = (20.0, 35.0);

/// Whether an interval of valid - invalid overlaps the reference's size.
fn reaches_reference(i: &crate::stats::Interval) -> bool {
    let (lo, hi) = REFERENCE_LATE_VALIDITY_EFFECT;
    i.lo.is_finite() && i.hi.is_finite() && i.lo <= hi && i.hi >= lo
}

/// First step at which `x` reaches `level` (`None`: never).
fn crossing(x: &[f64], from: usize, level: f64) -> Option<usize> {
    x.iter()
        .enumerate()
        .skip(from)
        .find(|(_, v)| **v >= level)
        .map(|(t, _)| t)
}

/// Decides the six findings of MODEL.md section 8 from the outcomes.
pub fn analyse(
    config: &ExperimentConfig,
    outcomes: &[TrialOutcome],
    traces: &ShiftRecorder,
) -> Analysis {
    let seed = config.seed ^ 0xB007;
    let mut cells = BTreeMap::new();
    for &ctoa in &config.ctoas {
        let mut row = BTreeMap::new();
        for c in Condition::ALL {
            let (rt, _, n) = rts(outcomes, c, ctoa);
            row.insert(
                c.key(),
                Cell {
                    mean_rt: mean(&rt),
                    miss_rate: if n == 0 {
                        f64::NAN
                    } else {
                        1.0 - rt.len() as f64 / n as f64
                    },
                    trials: n,
                },
            );
        }
        cells.insert(ctoa, row);
    }
    let cond = |cue, validity| Condition { cue, validity };
    let (ev, ei, xv, xi) = (
        cond(CueKind::Endogenous, Validity::Valid),
        cond(CueKind::Endogenous, Validity::Invalid),
        cond(CueKind::Exogenous, Validity::Valid),
        cond(CueKind::Exogenous, Validity::Invalid),
    );
    let main = |c| rts(outcomes, c, MAIN_CTOA);
    let mut findings = Vec::new();
    // 1. Valid faster than invalid, both cue types (CTOA 100).
    let d_endo = mean_difference(&main(ei).0, &main(ev).0, seed + 1);
    let d_exo = mean_difference(&main(xi).0, &main(xv).0, seed + 2);
    findings.push(Finding {
        key: "valid_faster_than_invalid".into(),
        tested: true,
        claim: "valid cues give faster reactions than invalid ones, for both cue types".into(),
        held: d_endo.positive() && d_exo.positive(),
        evidence: format!(
            "CTOA {MAIN_CTOA}, mean RT invalid - valid (bootstrap 95% CI): endogenous {}, exogenous {}",
            d_endo.describe(2),
            d_exo.describe(2)
        ),
    });
    // 2. Exogenous faster than endogenous, for valid and invalid.
    let d_valid = mean_difference(&main(ev).0, &main(xv).0, seed + 3);
    let d_invalid = mean_difference(&main(ei).0, &main(xi).0, seed + 4);
    findings.push(Finding {
        key: "exogenous_faster_than_endogenous".into(),
        tested: true,
        claim: "exogenous cues give faster reactions than endogenous ones".into(),
        held: d_valid.positive() && d_invalid.positive(),
        evidence: format!(
            "CTOA {MAIN_CTOA}, mean RT endogenous - exogenous: valid {}, invalid {}",
            d_valid.describe(2),
            d_invalid.describe(2)
        ),
    });
    // 3. RT grows with eccentricity: mean of the four Spearman correlations.
    let groups: Vec<(Vec<f64>, Vec<f64>)> = Condition::ALL
        .iter()
        .map(|&c| {
            let (rt, dist, _) = main(c);
            (dist, rt)
        })
        .collect();
    let rho = mean_spearman(&groups, seed + 5);
    findings.push(Finding {
        key: "rt_grows_with_eccentricity".into(),
        tested: true,
        claim: "reaction time grows with the target's distance from the image centre".into(),
        held: rho.positive(),
        evidence: format!(
            "CTOA {MAIN_CTOA}, mean over the four conditions of Spearman rho(distance, RT): {}",
            rho.describe(3)
        ),
    });
    // 4. IOR-like crossover: valid faster at CTOA 100, invalid faster at the longest CTOA.
    let longest = config.ctoas.iter().copied().max().unwrap_or(MAIN_CTOA);
    let late = |valid, invalid, s| {
        mean_difference(
            &rts(outcomes, valid, longest).0,
            &rts(outcomes, invalid, longest).0,
            s,
        )
    };
    let late_endo = late(ev, ei, seed + 6);
    let late_exo = late(xv, xi, seed + 7);
    let first_flip = |v: Condition, i: Condition| -> Option<usize> {
        config
            .ctoas
            .iter()
            .copied()
            .filter(|&k| k > MAIN_CTOA)
            .find(|&k| {
                let (a, b) = (mean(&rts(outcomes, v, k).0), mean(&rts(outcomes, i, k).0));
                a > b
            })
    };
    let show = |k: Option<usize>| k.map_or("none".to_string(), |k| k.to_string());
    let consistent = reaches_reference(&late_endo) && reaches_reference(&late_exo);
    findings.push(Finding {
        key: "ior_crossover".into(),
        tested: true,
        claim: "at long CTOA invalid cues become faster than valid ones (inhibition-of-return-like)".into(),
        held: d_endo.positive() && d_exo.positive() && late_endo.positive() && late_exo.positive(),
        evidence: format!(
            "valid faster at CTOA {MAIN_CTOA} (finding 1) and, at CTOA {longest}, mean RT valid - invalid: endogenous {}, exogenous {}; first CTOA with invalid faster: endogenous {}, exogenous {}. The reference's own logs give valid - invalid of {}-{} steps at CTOA 500-600 with 95% intervals that include 0 (MODEL.md section 10): ours is {} with that size ({})",
            late_endo.describe(2),
            late_exo.describe(2),
            show(first_flip(ev, ei)),
            show(first_flip(xv, xi)),
            REFERENCE_LATE_VALIDITY_EFFECT.0,
            REFERENCE_LATE_VALIDITY_EFFECT.1,
            if consistent { "consistent" } else { "not consistent" },
            if consistent {
                "both intervals reach into it"
            } else {
                "an interval stays outside it"
            }
        ),
    });
    // 5. Focus leads the position belief: paired difference of the steps
    // (from cue onset) at which each first reaches half the target distance.
    let onset = config.timeline.init_steps;
    let mut lead = BTreeMap::new();
    for cue in [CueKind::Endogenous, CueKind::Exogenous] {
        let (mut f, mut b) = (Vec::new(), Vec::new());
        for t in traces.traces.values().filter(|t| t.cue == Some(cue)) {
            let half = 0.5 * t.target_px;
            let never = t.focus_px.len().max(t.belief_px.len()) as f64;
            let tf = crossing(&t.focus_px, onset, half).map_or(never, |s| s as f64);
            let tb = crossing(&t.belief_px, onset, half).map_or(never, |s| s as f64);
            f.push(tf);
            b.push(tb);
        }
        lead.insert(cue, paired_difference(&b, &f, seed + 8 + cue as u64));
    }
    let le = lead[&CueKind::Endogenous];
    let lx = lead[&CueKind::Exogenous];
    findings.push(Finding {
        key: "focus_leads_belief".into(),
        tested: true,
        claim: "the covert focus moves to the cue well before the position belief".into(),
        held: le.positive() && lx.positive(),
        evidence: format!(
            "valid CTOA-{MAIN_CTOA} trials, steps after cue onset to half the target distance, belief - focus (paired): endogenous {}, exogenous {}",
            le.describe(1),
            lx.describe(1)
        ),
    });
    // 6. Bottom-up reaching faster and rising less with distance.
    let reach = |mode: ActionMode, max_dist: f64, max_time: usize| -> (Vec<f64>, Vec<f64>, usize) {
        let (mut t, mut d, mut n) = (Vec::new(), Vec::new(), 0);
        for o in outcomes {
            if o.spec.task == (Task::Reach { mode }) {
                n += 1;
                if let Some(r) = o
                    .reach_time
                    .filter(|&r| r <= max_time && o.target_distance_px < max_dist)
                {
                    t.push(r as f64);
                    d.push(o.target_distance_px);
                }
            }
        }
        (t, d, n)
    };
    let max = config.timeline.max_target_steps;
    let (bu_t, bu_d, bu_n) = reach(ActionMode::BottomUp, 16.0, max);
    let (td_t, td_d, td_n) = reach(ActionMode::TopDown, f64::INFINITY, 500.min(max));
    let faster = mean_difference(&td_t, &bu_t, seed + 20);
    let flatter = slope_difference((&td_d, &td_t), (&bu_d, &bu_t), seed + 21);
    findings.push(Finding {
        key: "bottom_up_reach_faster".into(),
        tested: bu_n > 0 && td_n > 0,
        claim: "bottom-up reaching is faster than top-down and rises less with distance".into(),
        held: bu_n > 0 && td_n > 0 && faster.positive() && flatter.positive(),
        evidence: format!(
            "mean reach time top-down - bottom-up {}; slope (steps/px) top-down - bottom-up {}",
            faster.describe(2),
            flatter.describe(3)
        ),
    });
    let mut reach_time = BTreeMap::new();
    reach_time.insert("bottom_up".to_string(), mean(&bu_t));
    reach_time.insert("top_down".to_string(), mean(&td_t));
    let mut reach_rate = BTreeMap::new();
    let all = |mode| {
        outcomes
            .iter()
            .filter(|o| o.spec.task == Task::Reach { mode })
            .filter(|o| o.reach_time.is_some())
            .count()
    };
    reach_rate.insert(
        "bottom_up".to_string(),
        all(ActionMode::BottomUp) as f64 / bu_n.max(1) as f64,
    );
    reach_rate.insert(
        "top_down".to_string(),
        all(ActionMode::TopDown) as f64 / td_n.max(1) as f64,
    );
    Analysis {
        cells,
        reach_time,
        reach_rate,
        findings,
        eccentricity: eccentricity_profile(&posner_main_ctoa_trials(outcomes)),
    }
}

/// The findings that the reference's own per-trial logs decide, by the
/// same statistics as ours ([`analyse`]): 1-3 from its CTOA-100 logs and 6
/// from its reach logs, each log without its first row as the paper's plot
/// script has it. Finding 4 needs other CTOAs and 5 step traces, which the
/// logs do not hold: those two are not tested.
pub fn reference_findings(config: &ExperimentConfig) -> Result<Vec<Finding>> {
    let mut outcomes = Vec::new();
    let mut add = |task: Task, r: &crate::reference_data::ReferenceTrial| {
        outcomes.push(TrialOutcome {
            spec: TrialSpec {
                id: outcomes.len(),
                task,
                cue_position: [0.0; 3],
                target_position: [0.0; 3],
                seed: 0,
            },
            target_distance_px: r.target_distance_px,
            reaction_time: r.reaction_time,
            reach_time: r.reach_time,
        })
    };
    for (condition, rows) in crate::reference_data::posner_ctoa100_all()? {
        let task = Task::Posner {
            condition,
            ctoa: MAIN_CTOA,
            action: ActionMode::None,
        };
        rows.iter().skip(1).for_each(|r| add(task, r));
    }
    for mode in [ActionMode::BottomUp, ActionMode::TopDown] {
        let rows = crate::reference_data::reach(mode)?;
        rows.iter()
            .skip(1)
            .for_each(|r| add(Task::Reach { mode }, r));
    }
    let logs = ExperimentConfig {
        ctoas: vec![MAIN_CTOA],
        ..config.clone()
    };
    let mut findings = analyse(&logs, &outcomes, &ShiftRecorder::default()).findings;
    for f in &mut findings {
        let why = match f.key.as_str() {
            "ior_crossover" => "the logs hold CTOA 100 only",
            "focus_leads_belief" => "the logs hold no step traces",
            _ => continue,
        };
        f.tested = false;
        f.held = false;
        f.evidence = why.into();
    }
    Ok(findings)
}

/// The paper's CTOA-100 means (MODEL.md section 8).
pub fn paper_mean_rt(c: Condition) -> f64 {
    match (c.cue, c.validity) {
        (CueKind::Endogenous, Validity::Valid) => 123.22,
        (CueKind::Endogenous, Validity::Invalid) => 142.27,
        (CueKind::Exogenous, Validity::Valid) => 93.31,
        (CueKind::Exogenous, Validity::Invalid) => 125.33,
    }
}

/// `summary.json` of a run.
pub fn summary_json(config: &ExperimentConfig, analysis: &Analysis) -> serde_json::Value {
    let cells = |f: &dyn Fn(&Cell) -> f64| -> serde_json::Value {
        let mut m = serde_json::Map::new();
        for (ctoa, row) in &analysis.cells {
            let mut r = serde_json::Map::new();
            for (k, c) in row {
                r.insert(k.clone(), json_number(f(c)));
            }
            m.insert(ctoa.to_string(), serde_json::Value::Object(r));
        }
        serde_json::Value::Object(m)
    };
    // key -> held, or null where the trials to decide it are missing
    let verdicts = |findings: &[Finding]| -> serde_json::Value {
        findings
            .iter()
            .map(|f| {
                let v = if f.tested {
                    serde_json::Value::Bool(f.held)
                } else {
                    serde_json::Value::Null
                };
                (f.key.clone(), v)
            })
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    serde_json::json!({
        "convention": config.agent.convention.to_string(),
        "trials": config.trials_per_condition,
        "reach_trials": config.reach_trials,
        "seed": config.seed,
        "mean_rt": cells(&|c| c.mean_rt),
        "miss_rate": cells(&|c| c.miss_rate),
        "reach_time": {
            "bottom_up": json_number(analysis.reach_time["bottom_up"]),
            "top_down": json_number(analysis.reach_time["top_down"]),
        },
        "findings": verdicts(&analysis.findings),
        "reference_findings": reference_findings(config)
            .map_or(serde_json::Value::Null, |r| verdicts(&r)),
        "eccentricity_profile": reference_profile()
            .map_or(serde_json::Value::Null, |r| profile_json(&analysis.eccentricity, &r)),
    })
}

fn json_number(v: f64) -> serde_json::Value {
    serde_json::Number::from_f64(v).map_or(serde_json::Value::Null, serde_json::Value::Number)
}
