//! `run_trials` and `reproduce`: the lockstep runner of the experiments,
//! with the GIL released and the progress on Python's `sys.stderr`.

use crate::arrays;
use crate::config::config_arg;
use crate::error::{guarded, Error, Result};
use crate::weights;
use crate::world::seed_arg;
use aif_agent::{ActionMode, Agent, AgentConfig, NeuralDecoder, NeuralEncoder};
use aif_decoder::{Par, Vae};
use aif_experiments::experiment::{
    analyse, run, ExperimentConfig, ShiftRecorder, MAX_PHASE_STEPS, MAX_REACH_TRIALS,
    MAX_TRIALS_PER_CONDITION,
};
use aif_experiments::{Condition, RunProgress, Task, TrialOutcome, TrialSpec};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A run's progress on Python's `sys.stderr`: on a terminal one line
/// rewritten at most four times a second with the rate and the ETA;
/// otherwise (a log file, a notebook) a line every 30 s; and a last line
/// when the run ends. The ETA comes from the lockstep steps done and left,
/// which grow evenly where the trial count jumps.
struct Progress {
    label: &'static str,
    enabled: bool,
    tty: bool,
    started: Instant,
    last: Instant,
    now: RunProgress,
}

impl Progress {
    fn new(py: Python<'_>, label: &'static str, total: usize, enabled: bool) -> Self {
        let tty = py
            .import("sys")
            .and_then(|sys| sys.getattr("stderr"))
            .and_then(|e| e.call_method0("isatty"))
            .and_then(|t| t.extract::<bool>())
            .unwrap_or(false);
        let now = Instant::now();
        Self {
            label,
            enabled,
            tty,
            started: now,
            last: now,
            now: RunProgress {
                total,
                ..RunProgress::default()
            },
        }
    }

    /// The progress line.
    fn line(&self) -> String {
        let p = &self.now;
        let elapsed = self.started.elapsed().as_secs_f64();
        let rate = p.agent_steps as f64 / elapsed.max(1e-9);
        let eta = match p.seconds_left(elapsed) {
            Some(left) if p.finished < p.total => format!(", ETA {left:.0} s"),
            _ => String::new(),
        };
        format!(
            "{}: {}/{} trials, {elapsed:.1} s, {rate:.0} agent steps/s{eta}",
            self.label, p.finished, p.total
        )
    }

    /// Writes `text` to `sys.stderr`, taking the GIL for it; a stderr that
    /// cannot be written (None under pythonw) is skipped.
    fn write(text: &str) {
        Python::attach(|py| {
            let _ = py.import("sys").and_then(|sys| {
                let err = sys.getattr("stderr")?;
                err.call_method1("write", (text,))?;
                err.call_method0("flush")
            });
        });
    }

    fn update(&mut self, p: &RunProgress) {
        self.now = *p;
        if !self.enabled {
            return;
        }
        let every = if self.tty {
            Duration::from_millis(250)
        } else {
            Duration::from_secs(30)
        };
        if self.last.elapsed() < every || p.finished >= p.total {
            return;
        }
        self.last = Instant::now();
        if self.tty {
            Self::write(&format!("\r{}\x1b[K", self.line()));
        } else {
            Self::write(&format!("{}\n", self.line()));
        }
    }

    fn finish(&mut self) {
        if !self.enabled {
            return;
        }
        let line = self.line();
        if self.tty {
            Self::write(&format!("\r{line}\x1b[K\n"));
        } else {
            Self::write(&format!("{line}\n"));
        }
    }
}

/// Which trials: a Posner condition, or a reach action mode.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Posner(Condition),
    Reach(ActionMode),
}

/// The names `run_trials` takes: the Posner conditions and the reach modes
/// as `trials.csv` writes them.
const REACH_NAMES: [(&str, ActionMode); 2] = [
    ("reach-bottom-up", ActionMode::BottomUp),
    ("reach-top-down", ActionMode::TopDown),
];

fn kind_name(s: &str, name: &str) -> Result<Kind> {
    if let Some((_, mode)) = REACH_NAMES
        .iter()
        .find(|(n, _)| *n == s || n.replace('-', "_") == s)
    {
        return Ok(Kind::Reach(*mode));
    }
    s.parse::<Condition>().map(Kind::Posner).map_err(|_| {
        Error::Value(format!(
            "{name} must be one of endo-valid, endo-invalid, exo-valid, exo-invalid, reach-bottom-up, reach-top-down; got '{s}'"
        ))
    })
}

/// `condition`: `None` (the four Posner conditions), a name, or a list of
/// names.
fn kinds_arg(obj: Option<&Bound<'_, PyAny>>) -> Result<Vec<Kind>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(Condition::ALL.iter().map(|&c| Kind::Posner(c)).collect());
    };
    let kinds = if let Ok(s) = obj.extract::<String>() {
        vec![kind_name(&s, "condition")?]
    } else if let Some(items) = arrays::sequence_items(obj, "condition")? {
        items
            .iter()
            .enumerate()
            .map(|(i, item)| {
                let name = format!("condition[{i}]");
                let s: String = item
                    .extract()
                    .map_err(|_| Error::Type(format!("{name} must be a str")))?;
                kind_name(&s, &name)
            })
            .collect::<Result<Vec<_>>>()?
    } else {
        return Err(Error::Type(format!(
            "condition must be a str, a list of str or None, got {}",
            obj.get_type()
                .name()
                .map_or_else(|_| "?".to_string(), |n| n.to_string())
        )));
    };
    if kinds.is_empty() {
        return Err(Error::Value(
            "condition must name at least one condition".into(),
        ));
    }
    for (i, k) in kinds.iter().enumerate() {
        if kinds[..i].contains(k) {
            return Err(Error::Value(format!("condition[{i}] is listed twice")));
        }
    }
    Ok(kinds)
}

/// `ctoa`: `None`, a count of steps, or a list of them.
fn ctoas_arg(obj: Option<&Bound<'_, PyAny>>) -> Result<Option<Vec<usize>>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    let ctoas = if let Some(items) = arrays::sequence_items(obj, "ctoa")? {
        items
            .iter()
            .enumerate()
            .map(|(i, v)| arrays::count(v, &format!("ctoa[{i}]")))
            .collect::<Result<Vec<_>>>()?
    } else {
        vec![arrays::count(obj, "ctoa")?]
    };
    if ctoas.is_empty() {
        return Err(Error::Value("ctoa must name at least one CTOA".into()));
    }
    for (i, &k) in ctoas.iter().enumerate() {
        if k > MAX_PHASE_STEPS {
            return Err(Error::Value(format!(
                "ctoa must be at most {MAX_PHASE_STEPS} steps, got {k}"
            )));
        }
        if ctoas[..i].contains(&k) {
            return Err(Error::Value(format!("ctoa {k} is listed twice")));
        }
    }
    Ok(Some(ctoas))
}

/// The trials of `kinds` at `ctoas`, `n` of each (the config's counts when
/// `None`), with the ids (and so the action-noise seeds) they have in
/// `cargo xtask reproduce`'s plan of `config`: trial `i` of a condition
/// and CTOA of the plan is the plan's trial for `i` below the config's
/// counts. Posner trials at a CTOA outside the config's sweep take ids
/// after the plan's. Posner trials first (CTOA by CTOA, conditions in the
/// order given), then the reach trials.
fn specs_for(
    config: &ExperimentConfig,
    kinds: &[Kind],
    ctoas: &[usize],
    n: Option<usize>,
) -> Vec<TrialSpec> {
    // Trials the plan holds keep its ids (and so its action-noise seeds);
    // a CTOA it does not sweep gets ids after the whole plan.
    let mut next_extra = config.plan_len();
    let mut specs = Vec::new();
    let mut block = |task: Task, plan_count: usize| {
        let count = n.unwrap_or(plan_count);
        let first = match config.block_of(task) {
            Some((first, _)) => first,
            None => {
                next_extra += count;
                next_extra - count
            }
        };
        specs.extend(config.block_trials(task, count, first));
    };
    for &ctoa in ctoas {
        for kind in kinds {
            if let Kind::Posner(condition) = *kind {
                let task = Task::Posner {
                    condition,
                    ctoa,
                    action: ActionMode::None,
                };
                block(task, config.trials_per_condition);
            }
        }
    }
    for kind in kinds {
        if let Kind::Reach(mode) = *kind {
            block(Task::Reach { mode }, config.reach_trials);
        }
    }
    specs
}

/// Runs `specs` of `config` on agents over `vae`, with the GIL released;
/// the progress on `sys.stderr`.
fn run_specs(
    py: Python<'_>,
    config: &ExperimentConfig,
    specs: &[TrialSpec],
    vae: &Vae<f32>,
    label: &'static str,
    show: bool,
) -> Result<(Vec<TrialOutcome>, ShiftRecorder)> {
    let mut progress = Progress::new(py, label, specs.len(), show);
    py.detach(|| {
        guarded(label, || {
            let par = Par::rayon(rayon::current_num_threads());
            let mut make_agent = |agent: &AgentConfig| -> aif_experiments::Result<Agent> {
                Ok(Agent::new(
                    agent.clone(),
                    config
                        .decoder
                        .build(NeuralDecoder::new(vae.decoder.clone(), par))?,
                    Box::new(NeuralEncoder::new(vae.encoder.clone(), par)),
                )?)
            };
            let mut recorder = ShiftRecorder::default();
            let outcomes = run(
                config,
                specs,
                &mut make_agent,
                &mut |p| progress.update(p),
                &mut recorder,
                None,
            )?;
            progress.finish();
            Ok((outcomes, recorder))
        })
    })
}

/// The columns of `trials.csv` that describe the trials (not their
/// outcomes) as NumPy arrays; the CTOA of a reach trial is -1.
fn spec_columns<'py>(py: Python<'py>, specs: &[TrialSpec]) -> Result<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let n = specs.len();
    let names: Vec<&str> = specs
        .iter()
        .map(|s| match s.task {
            Task::Posner { condition, .. } => condition.name(),
            Task::Reach { mode } => REACH_NAMES
                .iter()
                .find(|(_, m)| *m == mode)
                .map_or("reach-none", |(name, _)| name),
        })
        .collect();
    let trial: Vec<i64> = specs.iter().map(|s| s.id as i64).collect();
    let ctoa: Vec<i64> = specs
        .iter()
        .map(|s| match s.task {
            Task::Posner { ctoa, .. } => ctoa as i64,
            Task::Reach { .. } => -1,
        })
        .collect();
    let seed: Vec<u64> = specs.iter().map(|s| s.seed).collect();
    let numpy = py.import("numpy").map_err(py_err)?;
    d.set_item("trial", arrays::new_array(py, trial, &[n])?)
        .map_err(py_err)?;
    d.set_item(
        "condition",
        numpy
            .call_method1("array", (PyList::new(py, names).map_err(py_err)?,))
            .map_err(py_err)?,
    )
    .map_err(py_err)?;
    d.set_item("ctoa", arrays::new_array(py, ctoa, &[n])?)
        .map_err(py_err)?;
    d.set_item("seed", arrays::new_array(py, seed, &[n])?)
        .map_err(py_err)?;
    for (name, of) in [("cue", true), ("target", false)] {
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            let values: Vec<f64> = specs
                .iter()
                .map(|s| {
                    if of {
                        s.cue_position[k]
                    } else {
                        s.target_position[k]
                    }
                })
                .collect();
            d.set_item(
                format!("{name}_{axis}"),
                arrays::new_array(py, values, &[n])?,
            )
            .map_err(py_err)?;
        }
    }
    Ok(d)
}

fn py_err(e: PyErr) -> Error {
    Error::Runtime(format!("internal error: building the result: {e}"))
}

/// Every column of `trials.csv` as NumPy arrays: the trials'
/// (`spec_columns`), then the target's distance from the image centre,
/// the RT and the reach time (NaN for a miss or a reach never made, and
/// where the column does not apply to the task).
fn columns<'py>(py: Python<'py>, outcomes: &[TrialOutcome]) -> Result<Bound<'py, PyDict>> {
    let specs: Vec<TrialSpec> = outcomes.iter().map(|o| o.spec).collect();
    let d = spec_columns(py, &specs)?;
    let n = outcomes.len();
    let time = |t: Option<usize>| t.map_or(f64::NAN, |t| t as f64);
    let distance: Vec<f64> = outcomes.iter().map(|o| o.target_distance_px).collect();
    d.set_item("target_distance_px", arrays::new_array(py, distance, &[n])?)
        .map_err(py_err)?;
    let rt: Vec<f64> = outcomes.iter().map(|o| time(o.reaction_time)).collect();
    d.set_item("rt", arrays::new_array(py, rt, &[n])?)
        .map_err(py_err)?;
    let reach: Vec<f64> = outcomes.iter().map(|o| time(o.reach_time)).collect();
    d.set_item("reach_time", arrays::new_array(py, reach, &[n])?)
        .map_err(py_err)?;
    Ok(d)
}

/// A count in `1..=max`, named.
fn positive(obj: &Bound<'_, PyAny>, name: &str, max: usize) -> Result<usize> {
    let n = arrays::count(obj, name)?;
    if !(1..=max).contains(&n) {
        return Err(Error::Value(format!(
            "{name} must lie in 1..={max}, got {n}"
        )));
    }
    Ok(n)
}

/// Sets the config's seed from a `seed` argument (`None` keeps it) and
/// validates the config.
fn with_seed(
    mut config: ExperimentConfig,
    seed: Option<&Bound<'_, PyAny>>,
) -> Result<ExperimentConfig> {
    if let Some(s) = seed.filter(|s| !s.is_none()) {
        let seed = seed_arg(s, "seed")?;
        if seed > i64::MAX as u64 {
            return Err(Error::Value(format!(
                "seed must be at most {} (a TOML integer), got {seed}",
                i64::MAX
            )));
        }
        config.seed = seed;
    }
    config
        .validate()
        .map_err(|e| Error::Value(format!("config: {e}")))?;
    Ok(config)
}

/// The config (with `seed`) and the trials `run_trials` and `plan_trials`
/// are asked for.
fn planned(
    condition: Option<&Bound<'_, PyAny>>,
    ctoa: Option<&Bound<'_, PyAny>>,
    n: Option<&Bound<'_, PyAny>>,
    seed: Option<&Bound<'_, PyAny>>,
    config: Option<&Bound<'_, PyAny>>,
) -> Result<(ExperimentConfig, Vec<TrialSpec>)> {
    let kinds = kinds_arg(condition)?;
    let has_posner = kinds.iter().any(|k| matches!(k, Kind::Posner(_)));
    let ctoas = match ctoas_arg(ctoa)? {
        Some(_) if !has_posner => {
            return Err(Error::Value(
                "ctoa: the reach task has no CTOA (leave ctoa out, or add a Posner condition)"
                    .into(),
            ))
        }
        Some(c) => c,
        None => vec![aif_experiments::experiment::MAIN_CTOA],
    };
    let n = match n.filter(|n| !n.is_none()) {
        None => None,
        Some(obj) => Some(positive(
            obj,
            "n",
            MAX_TRIALS_PER_CONDITION.min(MAX_REACH_TRIALS),
        )?),
    };
    let config = with_seed(config_arg(config, "config")?, seed)?;
    let specs = specs_for(&config, &kinds, &ctoas, n);
    Ok((config, specs))
}

/// Runs ``n`` trials of each ``condition`` at each ``ctoa`` in lockstep
/// and returns them as a dict of NumPy arrays, one entry per trial (the
/// columns of ``trials.csv``; ``pandas.DataFrame(result)`` makes a table).
///
/// ``condition``: ``"endo-valid"``, ``"endo-invalid"``, ``"exo-valid"``,
/// ``"exo-invalid"`` (the Posner task), ``"reach-bottom-up"``,
/// ``"reach-top-down"`` (the reach task, which has no CTOA), or a list of
/// them (default: the four Posner conditions). ``ctoa``: steps from cue
/// offset to target onset, or a list (default 100). ``n``: trials of each
/// (default: the config's ``trials_per_condition``, or ``reach_trials``).
/// ``seed``: default the config's. Trial ``i`` of a condition and CTOA is
/// the trial ``cargo xtask reproduce`` runs with the same config and seed
/// (the same numbers), for ``i`` below the config's counts.
///
/// The GIL is released while the trials run; the progress goes to
/// ``sys.stderr`` (``progress=False``: none).
#[pyfunction]
#[pyo3(signature = (condition=None, ctoa=None, n=None, seed=None, *, config=None, weights=None, fast=false, progress=true))]
#[allow(clippy::too_many_arguments)]
pub fn run_trials<'py>(
    py: Python<'py>,
    condition: Option<&Bound<'py, PyAny>>,
    ctoa: Option<&Bound<'py, PyAny>>,
    n: Option<&Bound<'py, PyAny>>,
    seed: Option<&Bound<'py, PyAny>>,
    config: Option<&Bound<'py, PyAny>>,
    weights: Option<PathBuf>,
    fast: bool,
    progress: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let (config, specs) = planned(condition, ctoa, n, seed, config)?;
    let path = weights::resolve(weights, fast)?;
    let vae = py.detach(|| weights::load(&path))?;
    let (outcomes, _) = run_specs(py, &config, &specs, &vae, "run_trials", progress)?;
    Ok(columns(py, &outcomes)?)
}

/// The trials ``run_trials`` would run for the same arguments, without
/// running them: the columns that describe each trial (``trial``,
/// ``condition``, ``ctoa``, ``seed``, ``cue_x/y/z``, ``target_x/y/z``) as
/// a dict of NumPy arrays. A trial by hand takes its positions and its
/// world's ``seed`` from here.
#[pyfunction]
#[pyo3(signature = (condition=None, ctoa=None, n=None, seed=None, *, config=None))]
pub fn plan_trials<'py>(
    py: Python<'py>,
    condition: Option<&Bound<'py, PyAny>>,
    ctoa: Option<&Bound<'py, PyAny>>,
    n: Option<&Bound<'py, PyAny>>,
    seed: Option<&Bound<'py, PyAny>>,
    config: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let (_, specs) = planned(condition, ctoa, n, seed, config)?;
    Ok(spec_columns(py, &specs)?)
}

/// Whether `dir` holds anything.
fn non_empty(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_some())
}

/// Runs the paper's experiments as ``cargo xtask reproduce`` does (the
/// Posner task and the CTOA sweep, the covert-shift traces, the reach
/// task) and returns the per-trial dict of ``run_trials`` for every trial
/// of the plan: the same numbers as ``cargo xtask reproduce`` with the same
/// config, seed and weights.
///
/// ``trials``: Posner trials per condition and CTOA (the reach task gets
/// 2.5 times as many, as ``reproduce --trials`` gives); default the
/// config's counts. ``fast``: the eighth-width VAE. With ``out``, writes
/// there what ``cargo xtask reproduce`` writes for its main run
/// (``trials.csv``, the summary CSVs, ``summary.json``, the figures, the
/// precision figure, ``report.md`` and ``config.toml``; not the other
/// convention's and the sensitivity tables) once the run has finished; a
/// non-empty ``out`` is refused (``FileExistsError``) unless
/// ``force=True``, which replaces what it holds.
///
/// The GIL is released while the trials run; the progress goes to
/// ``sys.stderr`` (``progress=False``: none).
#[pyfunction]
#[pyo3(signature = (out=None, *, fast=false, trials=None, seed=None, config=None, weights=None, force=false, progress=true))]
#[allow(clippy::too_many_arguments)]
pub fn reproduce<'py>(
    py: Python<'py>,
    out: Option<PathBuf>,
    fast: bool,
    trials: Option<&Bound<'py, PyAny>>,
    seed: Option<&Bound<'py, PyAny>>,
    config: Option<&Bound<'py, PyAny>>,
    weights: Option<PathBuf>,
    force: bool,
    progress: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let mut config = config_arg(config, "config")?;
    if let Some(t) = trials.filter(|t| !t.is_none()) {
        let n = positive(t, "trials", MAX_TRIALS_PER_CONDITION)?;
        config.trials_per_condition = n;
        config.reach_trials = (n * 5).div_ceil(2);
    }
    let config = with_seed(config, seed)?;
    if let Some(dir) = &out {
        if dir.as_os_str().is_empty() {
            return Err(Error::Value("out must name a directory, got ''".into()).into());
        }
        if dir.exists() && !dir.is_dir() {
            return Err(Error::Exists(format!("out: {} is a file", dir.display())).into());
        }
        if non_empty(dir) && !force {
            return Err(Error::Exists(format!(
                "out: {} is not empty (force=True replaces it)",
                dir.display()
            ))
            .into());
        }
    }
    let path = weights::resolve(weights, fast)?;
    let vae = py.detach(|| weights::load(&path))?;
    let started = Instant::now();
    let specs = config.plan();
    let (outcomes, recorder) = run_specs(py, &config, &specs, &vae, "reproduce", progress)?;
    if let Some(dir) = &out {
        let seconds = started.elapsed().as_secs_f64();
        let arch = vae.arch.to_string();
        py.detach(|| {
            guarded("reproduce (writing the outputs)", || {
                write_outputs(&config, &outcomes, &recorder, dir, &path, &arch, seconds)
            })
        })?;
    }
    Ok(columns(py, &outcomes)?)
}

/// What `reproduce(out=...)` writes into `dir`.
fn write_outputs(
    config: &ExperimentConfig,
    outcomes: &[TrialOutcome],
    recorder: &ShiftRecorder,
    dir: &Path,
    weights: &Path,
    arch: &str,
    seconds: f64,
) -> Result<()> {
    use aif_experiments::precision_demo::precision_figure;
    use aif_experiments::report::{report_markdown, write_precision_figure};
    let io = |e: std::io::Error| Error::Io(format!("could not write into {}: {e}", dir.display()));
    // `reproduce` refused a non-empty `dir` unless forced: what it holds
    // is replaced, so the directory never mixes two runs
    if non_empty(dir) {
        std::fs::remove_dir_all(dir).map_err(io)?;
    }
    std::fs::create_dir_all(dir).map_err(io)?;
    let analysis = analyse(config, outcomes, recorder);
    aif_experiments::report::write_outputs(config, outcomes, recorder, &analysis, dir)?;
    let fig = precision_figure(&config.agent)?;
    write_precision_figure(&fig.precision, fig.focus, fig.error, fig.mu_dot_u, dir)?;
    let toml = toml::to_string_pretty(config)
        .map_err(|e| Error::Runtime(format!("internal error: the config as TOML: {e}")))?;
    std::fs::write(
        dir.join("config.toml"),
        format!(
            "# Made by aif_attention.reproduce() with weights {}.\n{toml}",
            weights.display()
        ),
    )
    .map_err(io)?;
    let header = format!(
        "Made by `aif_attention.reproduce()` with weights `{}` ({arch}); {:.1} min; {} agent steps. The main run only: the other convention's table and the sensitivity table of `cargo xtask reproduce` are not run.\n\nDecoder: {}.\n\nCode states (MODEL.md section 10), {} convention: Posner task and CTOA sweep: {}. Reach task: {}; {}.",
        weights.display(),
        seconds / 60.0,
        recorder.agent_steps,
        config.decoder.describe(),
        config.agent.convention,
        config.posner.effective(config.agent.convention).describe(),
        config.reach.effective(config.agent.convention).describe(),
        config.agent.intentions.attend_red.describe_camera(),
    );
    let md = report_markdown(config, &analysis, None, &header);
    std::fs::write(dir.join("report.md"), md).map_err(io)?;
    Ok(())
}

/// The weights file the functions use by default (``fast``: the
/// eighth-width network): ``$AIF_ATTENTION_WEIGHTS_DIR``, then the source
/// tree the package was built from. ``FileNotFoundError`` when neither
/// holds it.
#[pyfunction]
#[pyo3(signature = (fast=false))]
pub fn default_weights(fast: bool) -> PyResult<String> {
    Ok(weights::resolve(None, fast)?.display().to_string())
}
