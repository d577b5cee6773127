//! `cargo xtask trial`: one trial, seen step by step (GIF, PNG frames,
//! trajectory CSV/JSON).

use crate::args::{help, Args, Spec};
use crate::progress::Progress;
use aif_agent::{ActionMode, Agent, NeuralDecoder, NeuralEncoder};
use aif_decoder::Par;
use aif_experiments::experiment::{run_in_code_state, ExperimentConfig};
use aif_experiments::protocol::{posner_trials, reach_trials};
use aif_experiments::viewer::{write_frames, write_gif, TrialTrace};
use aif_experiments::{Condition, Task, TrialSpec};
use std::path::{Path, PathBuf};

const SPEC: Spec = &[
    ("condition", true, "endo-valid, endo-invalid, exo-valid or exo-invalid (a Posner trial); leave out with --action for a reach trial"),
    ("ctoa", true, "cue-target onset asynchrony in steps (default 100)"),
    ("seed", true, "seed (default: the config's, 0); with --index, the same trial as in `reproduce --seed S`"),
    ("index", true, "which trial of that condition and seed (default 0)"),
    ("action", true, "none (default), bottom-up or top-down; without --condition: the reach task"),
    ("convention", true, "exact or reference (default: the config's, reference)"),
    ("config", true, "experiment config TOML (see `cargo xtask config --print-default`)"),
    ("weights", true, "VAE weights (default weights/vae-paper.bin, or weights/vae-eighth.bin with --fast)"),
    ("fast", false, "use the eighth-width VAE (fast mode)"),
    ("gif", true, "write an animated GIF: sensed image | prediction, position belief arrow, focus dot"),
    ("frames", true, "write one PNG per (strided) step into this directory"),
    ("stride", true, "steps per frame for --gif and --frames (default 1)"),
    ("delay", true, "GIF frame delay in ms (default 50: the reference's 20 Hz)"),
    ("trajectory", true, "write every belief entry, the action, sense summaries and F per step (.csv, else JSON)"),
];

fn build_spec(args: &Args, config: &ExperimentConfig) -> Result<TrialSpec, String> {
    let index: usize = args.parse_or("index", 0)?;
    let most = aif_experiments::experiment::MAX_TRIALS_PER_CONDITION;
    if index >= most {
        return Err(format!(
            "--index must be below {most} (a run's most trials per condition), got {index}"
        ));
    }
    let action = match args.get("action") {
        Some(a) => a.parse::<ActionMode>().map_err(|e| e.to_string())?,
        None => ActionMode::None,
    };
    let seed = config.seed;
    let mut spec = match args.get("condition") {
        Some(c) => {
            let condition: Condition = c
                .parse()
                .map_err(|e: aif_experiments::ExperimentError| e.to_string())?;
            let ctoa: usize = args.parse_or("ctoa", 100)?;
            let longest = aif_experiments::experiment::MAX_PHASE_STEPS;
            if ctoa > longest {
                return Err(format!(
                    "--ctoa must be at most {longest} steps, got {ctoa}"
                ));
            }
            let mut specs = posner_trials(
                condition,
                ctoa,
                index + 1,
                seed,
                &config.posner.positions,
                0,
            );
            let mut spec = specs.pop().ok_or("no trial generated")?;
            if let Task::Posner { action: a, .. } = &mut spec.task {
                *a = action;
            }
            spec
        }
        None => {
            if action == ActionMode::None {
                return Err("give --condition (a Posner trial) or --action bottom-up|top-down (a reach trial); see --help".into());
            }
            if args.get("ctoa").is_some() {
                return Err("--ctoa needs --condition (the reach task has no cue)".into());
            }
            reach_trials(action, index + 1, seed, &config.reach.positions, 0)
                .pop()
                .ok_or("no trial generated")?
        }
    };
    spec.id = 0;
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
pub fn trial(argv: &[String]) -> Result<(), String> {
    const SUMMARY: &str =
        "run one trial and look at it: animated GIF, PNG frames, per-step trajectory";
    if argv.iter().any(|a| a == "--help") {
        print!("{}", help("trial", SUMMARY, SPEC));
        return Ok(());
    }
    let args = Args::parse(argv, SPEC)?;
    let mut config = match args.get("config") {
        Some(p) => crate::config::load(Path::new(p))?,
        None => ExperimentConfig::default(),
    };
    config.seed = args.parse_or("seed", config.seed)?;
    if let Some(c) = args.get("convention") {
        config.agent.convention = c
            .parse()
            .map_err(|e: aif_filtering::FilteringError| e.to_string())?;
    }
    config.validate().map_err(|e| e.to_string())?;
    let spec = build_spec(&args, &config)?;
    let stride: usize = args.parse_or("stride", 1)?;
    let delay: u32 = args.parse_or("delay", 50)?;
    if stride == 0 {
        return Err("--stride must be at least 1".into());
    }
    let (gif, frames, trajectory) = (
        args.get("gif").map(PathBuf::from),
        args.get("frames").map(PathBuf::from),
        args.get("trajectory").map(PathBuf::from),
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
    let weights = crate::reproduce::weights_path(&args);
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
        &mut |_, _| {},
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
