//! `cargo xtask trial`: one trial, seen step by step (GIF, PNG frames,
//! trajectory CSV/JSON).

use crate::progress::Progress;
use aif_agent::{ActionMode, Agent, NeuralDecoder, NeuralEncoder};
use aif_decoder::Par;
use aif_experiments::experiment::{run_in_code_state, ExperimentConfig};
use aif_experiments::viewer::{write_frames, write_gif, TrialTrace};
use aif_experiments::{Condition, Task, TrialSpec};
use std::path::{Path, PathBuf};

/// Options of `cargo xtask trial`.
#[derive(Debug, clap::Args)]
pub struct TrialArgs {
    /// A Posner trial of this condition; leave out with --action for a reach trial
    #[arg(long, value_name = "NAME", value_parser = crate::args::named::<Condition>(CONDITIONS))]
    pub condition: Option<Condition>,
    /// Cue-target onset asynchrony in steps (default 100)
    #[arg(long, value_name = "STEPS", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=aif_experiments::experiment::MAX_PHASE_STEPS as u64))]
    pub ctoa: Option<usize>,
    /// Seed (default: the config's, 0); with --index, the same trial as in `reproduce --seed S`
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Which trial of that condition and seed, below a run's most trials per condition
    #[arg(long, value_name = "K", default_value_t = 0, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..aif_experiments::experiment::MAX_TRIALS_PER_CONDITION as u64))]
    pub index: usize,
    /// The camera's action; without --condition, bottom-up or top-down runs a reach trial
    #[arg(long, value_name = "MODE", default_value = "none", value_parser = crate::args::named::<ActionMode>(ACTIONS))]
    pub action: ActionMode,
    #[command(flatten)]
    pub model: crate::args::ModelArgs,
    /// Write an animated GIF: sensed image | prediction, position belief arrow, focus dot
    #[arg(long, value_name = "FILE")]
    pub gif: Option<PathBuf>,
    /// Write one PNG per (strided) step into this directory
    #[arg(long, value_name = "DIR")]
    pub frames: Option<PathBuf>,
    /// Steps per frame for --gif and --frames
    #[arg(long, value_name = "K", default_value_t = 1, value_parser = crate::args::positive_usize())]
    pub stride: usize,
    /// GIF frame delay in ms (50: the reference's 20 Hz)
    #[arg(long, value_name = "MS", default_value_t = 50)]
    pub delay: u32,
    /// Write every belief entry, the action, sense summaries and F per step (.csv, else JSON)
    #[arg(long, value_name = "FILE")]
    pub trajectory: Option<PathBuf>,
}

/// The names `--condition` takes.
pub const CONDITIONS: &[&str] = &["endo-valid", "endo-invalid", "exo-valid", "exo-invalid"];

/// The names `--action` takes.
pub const ACTIONS: &[&str] = &["none", "bottom-up", "top-down"];

/// The trial the viewer runs: the run's own trial (its id and action-noise
/// seed) when the config's plan holds it, so that a reach trial follows the
/// same noise as in `reproduce`; otherwise a trial drawn alone, as id 0,
/// with a note on stderr.
fn build_spec(args: &TrialArgs, config: &ExperimentConfig) -> Result<TrialSpec, String> {
    let index = args.index;
    let action = args.action;
    let task = match args.condition {
        Some(condition) => Task::Posner {
            condition,
            ctoa: args.ctoa.unwrap_or(100),
            action,
        },
        None => {
            if action == ActionMode::None {
                return Err("give --condition (a Posner trial) or --action bottom-up|top-down (a reach trial); see --help".into());
            }
            if args.ctoa.is_some() {
                return Err("--ctoa needs --condition (the reach task has no cue)".into());
            }
            Task::Reach { mode: action }
        }
    };
    let mut spec = match config.trial_of_plan(task, index) {
        Some(spec) => spec,
        None => {
            eprintln!(
                "note: the config's run has no such trial (its CTOAs, {} trials per condition, {} reach trials per mode); \
                 drawing it alone, so a moving camera's action noise differs from any run's",
                config.trials_per_condition, config.reach_trials
            );
            let mut specs = config.block_trials(task, index + 1, 0);
            let mut spec = specs.pop().ok_or("no trial generated")?;
            spec.id = 0;
            spec
        }
    };
    if let Task::Posner { action: a, .. } = &mut spec.task {
        *a = action;
    }
    Ok(spec)
}

fn title(spec: &TrialSpec) -> String {
    match spec.task {
        Task::Posner {
            condition,
            ctoa,
            action,
        } => {
            let mut t = format!("{} CTOA {ctoa}", condition.name());
            if action != ActionMode::None {
                t.push_str(&format!(" ({action:?} action)"));
            }
            t
        }
        Task::Reach { mode } => format!("reach ({mode:?})"),
    }
}

fn write_record(
    dir: &Path,
    config: &ExperimentConfig,
    spec: &TrialSpec,
    weights: &Path,
) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("could not create {}: {e}", dir.display()))?;
    // TOML integers are i64: the trial's u64 world seed goes as JSON.
    let spec_json = serde_json::to_string(spec).map_err(|e| e.to_string())?;
    let text = format!(
        "# Made by `cargo xtask trial` with weights {}.\n# The trial: {}\n# The config (seed {}):\n{}",
        weights.display(),
        spec_json,
        config.seed,
        crate::config::to_toml(config)?
    );
    let path = dir.join("trial-config.toml");
    std::fs::write(&path, text).map_err(|e| format!("could not write {}: {e}", path.display()))
}

fn parent(p: &Path) -> PathBuf {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// `cargo xtask trial`.
pub fn trial(args: &TrialArgs) -> Result<(), String> {
    let mut config = match &args.model.config {
        Some(p) => crate::config::load(p)?,
        None => ExperimentConfig::default(),
    };
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    if let Some(c) = args.model.convention {
        config.agent.convention = c;
    }
    config.validate().map_err(|e| e.to_string())?;
    let spec = build_spec(args, &config)?;
    let (stride, delay) = (args.stride, args.delay);
    let (gif, frames, trajectory) = (
        args.gif.clone(),
        args.frames.clone(),
        args.trajectory.clone(),
    );
    let (gif, trajectory) = if gif.is_none() && frames.is_none() && trajectory.is_none() {
        let d = PathBuf::from("results/trial");
        eprintln!(
            "no output named: writing {0}/trial.gif and {0}/trajectory.csv",
            d.display()
        );
        (Some(d.join("trial.gif")), Some(d.join("trajectory.csv")))
    } else {
        (gif, trajectory)
    };
    let weights = crate::reproduce::weights_path(&args.model);
    let vae = crate::reproduce::load_vae(&weights)?;
    let par = Par::rayon(rayon::current_num_threads());
    let decoder = config
        .decoder
        .build(NeuralDecoder::new(vae.decoder.clone(), par))
        .map_err(|e| e.to_string())?;
    let mut agent = Agent::new(
        config.agent_for(&spec.task),
        decoder,
        Box::new(NeuralEncoder::new(vae.encoder.clone(), par)),
    )
    .map_err(|e| e.to_string())?;
    let name = title(&spec);
    eprintln!(
        "{name}, seed {}, weights {} ({}), {} convention",
        config.seed,
        weights.display(),
        vae.arch,
        config.agent.convention
    );
    let mut trace = TrialTrace::new(spec.id, gif.is_some() || frames.is_some());
    let outcome = run_in_code_state(
        &config,
        &mut agent,
        std::slice::from_ref(&spec),
        &mut |_| {},
        Some(&mut trace),
    )
    .map_err(|e| e.to_string())?
    .pop()
    .ok_or("the trial did not finish")?;
    let steps = trace.rows.len();
    match (outcome.reaction_time, outcome.reach_time, spec.task) {
        (Some(rt), _, Task::Posner { .. }) => println!(
            "detected after {rt} steps ({steps} steps in all); target {:.1} px from the centre",
            outcome.target_distance_px
        ),
        (None, _, Task::Posner { .. }) => println!(
            "missed (no detection within {} steps)",
            config.timeline.max_target_steps
        ),
        (_, Some(t), _) => println!(
            "reached after {t} steps; target {:.1} px from the centre",
            outcome.target_distance_px
        ),
        (_, None, _) => println!(
            "not reached within {} steps",
            config.timeline.max_target_steps
        ),
    }
    let rules = agent.update_rules();
    if let Some(clip) = rules.clip {
        let presence = aif_intentions::BeliefLayout::Z_PRESENCE;
        let (at, of) =
            trace.steps_at_limit(aif_experiments::Phase::Target, presence, rules.dt * clip);
        println!("presence update at the clip (|dz2| = dt x {clip}) on {at} of {of} target steps");
    }
    if let Some(p) = &trajectory {
        write_record(&parent(p), &config, &spec, &weights)?;
        trace.write_trajectory(p).map_err(|e| e.to_string())?;
        println!("wrote {} ({steps} steps)", p.display());
    }
    if let Some(p) = &gif {
        write_record(&parent(p), &config, &spec, &weights)?;
        let mut bar = Progress::new("gif", steps.div_ceil(stride) as u64, 0);
        let n = write_gif(&trace, &name, stride, delay, p, &mut |d, _| {
            bar.update(d as u64, "frames")
        })
        .map_err(|e| e.to_string())?;
        bar.finish(n as u64, "frames");
        println!("wrote {} ({n} frames)", p.display());
    }
    if let Some(d) = &frames {
        write_record(d, &config, &spec, &weights)?;
        let mut bar = Progress::new("frames", steps.div_ceil(stride) as u64, 0);
        let n = write_frames(&trace, &name, stride, d, &mut |k, _| {
            bar.update(k as u64, "frames")
        })
        .map_err(|e| e.to_string())?;
        bar.finish(n as u64, "frames");
        println!("wrote {n} frames to {}", d.display());
    }
    Ok(())
}
