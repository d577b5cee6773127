//! `cargo xtask reproduce`: every experiment of the paper in one command.

use crate::output_dir::{RunIdentity, StagedOutput};
use crate::progress::Progress;
use aif_agent::{Agent, AgentConfig, NeuralDecoder, NeuralEncoder};
use aif_decoder::{Par, Vae};
use aif_experiments::experiment::{
    analyse, run, Analysis, Checkpoints, ExperimentConfig, ShiftRecorder,
};
use aif_experiments::precision_demo::precision_figure;
use aif_experiments::report::{report_markdown, write_outputs, write_precision_figure};
use aif_experiments::sensitivity::{sensitivity_markdown, Correction, SensitivityRow};
use aif_experiments::RunProgress;
use aif_filtering::Convention;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Options of `cargo xtask reproduce` (its help is the doc of
/// [`crate::args::Task::Reproduce`]).
#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// Posner trials per condition and CTOA (default: the config's, 200); reach trials are 2.5x this (500)
    #[arg(long, value_name = "N", value_parser = crate::args::count_up_to(aif_experiments::experiment::MAX_TRIALS_PER_CONDITION))]
    pub trials: Option<usize>,
    /// Seed of every random draw (default: the config's, 0)
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Output directory; written only when the run has finished, into a staging directory `.<out>.partial` beside it until then
    #[arg(long, value_name = "DIR", default_value = "results")]
    pub out: PathBuf,
    #[command(flatten)]
    pub model: crate::args::ModelArgs,
    /// Trials per condition for the other convention's table (default 25, or --trials if fewer; 0 skips it)
    #[arg(long, value_name = "N")]
    pub other_trials: Option<usize>,
    /// Trials per condition (and reach trials per mode) of each run of the sensitivity table, one per code-state correction switched off (default 40, or --trials if fewer; 0 skips it)
    #[arg(long, value_name = "N")]
    pub sensitivity_trials: Option<usize>,
    /// Trials stepped together (default: all of them); a smaller batch runs the plan in chunks and checkpoints each finished chunk in the staging directory (see --resume)
    #[arg(long, value_name = "N", value_parser = crate::args::positive_usize())]
    pub batch_size: Option<usize>,
    /// Continue the unfinished chunked run that a killed run left beside --out (`.<out>.partial`), reusing its finished chunks; refused, naming what differs, unless config, seed, trials and weights are the same
    #[arg(long)]
    pub resume: bool,
    /// Replace a non-empty --out, and discard an unfinished run left beside it
    #[arg(long)]
    pub force: bool,
}

/// Default trials per condition of each sensitivity run.
const SENSITIVITY_TRIALS: usize = 40;

/// Loads VAE weights and checks the agent can use them.
pub fn load_vae(path: &Path) -> Result<Vae<f32>, String> {
    let (vae, _) = Vae::load(path).map_err(|e| format!("could not load the VAE weights: {e}"))?;
    if vae.arch.latent != 8 || vae.arch.image_len() != 3072 {
        return Err(format!(
            "the weights {} are of another architecture ({}); the agent needs latent 8 and 3 x 32 x 32 images",
            path.display(),
            vae.arch
        ));
    }
    Ok(vae)
}

/// Outcomes, traces (with the agent-step count), analysis, seconds.
type RunResult = (
    Vec<aif_experiments::TrialOutcome>,
    ShiftRecorder,
    Analysis,
    f64,
);

fn run_one(
    config: &ExperimentConfig,
    vae: &Vae<f32>,
    label: &str,
    checkpoints: Option<&Checkpoints>,
) -> Result<RunResult, String> {
    let specs = config.plan();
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
    // The bar counts agent steps against the run's estimate of them (the
    // trials end unevenly, the steps do not), from the first report, which
    // says how many were read back from checkpoints. The ETA counts
    // lockstep steps: one costs about the same at any batch size, and the
    // run lasts until its slowest trial ends.
    let mut bar: Option<Progress> = None;
    let mut last = RunProgress::default();
    let trials_note = |p: &RunProgress| format!("trials {}/{}", p.finished, p.total);
    let mut recorder = ShiftRecorder::default();
    let started = Instant::now();
    let outcomes = run(
        config,
        &specs,
        &mut make_agent,
        &mut |p| {
            let b = bar.get_or_insert_with(|| {
                Progress::new(label, p.estimated_agent_steps, p.resumed_agent_steps)
            });
            b.set_total(p.estimated_agent_steps);
            b.set_eta(lockstep_eta(p, b.elapsed_s()));
            b.update(p.agent_steps, &trials_note(p));
            last = *p;
        },
        &mut recorder,
        checkpoints,
    )
    .map_err(|e| e.to_string())?;
    if let Some(b) = bar.as_mut() {
        b.finish(last.agent_steps, &trials_note(&last));
    }
    let seconds = started.elapsed().as_secs_f64();
    eprintln!(
        "{label}: {} trials, {} agent steps in {:.1} min ({:.0} agent steps/s)",
        specs.len(),
        recorder.agent_steps,
        seconds / 60.0,
        recorder.agent_steps as f64 / seconds.max(1e-9)
    );
    let analysis = analyse(config, &outcomes, &recorder);
    Ok((outcomes, recorder, analysis, seconds))
}

/// The run's own ETA ([`RunProgress::seconds_left`]), shown from the end of
/// the window in which the bar shows no rate either.
fn lockstep_eta(p: &RunProgress, elapsed_s: f64) -> Option<f64> {
    p.seconds_left(elapsed_s)
        .filter(|_| elapsed_s >= crate::progress::MIN_RATE_WINDOW_S)
}

/// The fast mode's architecture: the paper decoder distilled into an
/// eighth of its channel widths (docs/training.md).
pub const FAST_ARCH: &str = "eighth";

/// `--weights`, or the shipped weights of the mode (`--fast`: [`FAST_ARCH`]).
pub fn weights_path(model: &crate::args::ModelArgs) -> PathBuf {
    match &model.weights {
        Some(path) => path.clone(),
        None => {
            let name = if model.fast { FAST_ARCH } else { "paper" };
            PathBuf::from(crate::vae::shipped_weights(name))
        }
    }
}

/// `cargo xtask reproduce`; `given` is the options as typed, recorded in
/// the outputs.
pub fn reproduce(args: &ReproduceArgs, given: &[String]) -> Result<(), String> {
    let started = Instant::now();
    let mut config = match &args.model.config {
        Some(p) => crate::config::load(p)?,
        None => ExperimentConfig::default(),
    };
    if let Some(n) = args.trials {
        config.trials_per_condition = n;
        config.reach_trials = (n * 5).div_ceil(2);
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    if let Some(n) = args.batch_size {
        config.batch_size = n;
    }
    if let Some(c) = args.model.convention {
        config.agent.convention = c;
    }
    config.validate().map_err(|e| e.to_string())?;
    crate::memory::check_fits(
        crate::memory::reproduce_bytes(&config),
        "this run (a smaller --batch-size bounds it)",
    )?;
    let weights = weights_path(&args.model);
    let out = &args.out;
    let other_n = args
        .other_trials
        .unwrap_or(config.trials_per_condition.min(25));
    let sens_n = args
        .sensitivity_trials
        .unwrap_or(config.trials_per_condition.min(SENSITIVITY_TRIALS));
    let vae = load_vae(&weights)?;
    // The checkpoints' key: the FNV-1a hash of the weights file.
    let weights_key = format!(
        "{:016x}",
        aif_decoder::weights::fnv1a64(
            &std::fs::read(&weights)
                .map_err(|e| format!("could not read {}: {e}", weights.display()))?
        )
    );
    let plan = config.plan();
    let chunked = config.batch_size < plan.len();
    if args.resume && !chunked {
        return Err(
            "--resume needs a chunked run: give the --batch-size of the run to resume".into(),
        );
    }
    let config_toml = crate::config::to_toml(&config)?;
    let plan_json = serde_json::to_string(&plan).map_err(|e| e.to_string())?;
    let identity = RunIdentity::default()
        .with("config", config_toml.clone())
        .with("weights", weights.display().to_string())
        .with("weights fnv1a64", weights_key.clone())
        .with(
            "trial plan fnv1a64",
            format!(
                "{:016x}",
                aif_decoder::weights::fnv1a64(plan_json.as_bytes())
            ),
        )
        .with("other-trials", other_n.to_string())
        .with("sensitivity-trials", sens_n.to_string());
    // a chunked run keeps its staging directory on failure: --resume continues it
    let staged = StagedOutput::begin(out, &identity, args.force, args.resume, chunked)?;
    let dir = staged.dir().to_path_buf();
    let checkpoints = |dir: PathBuf| {
        chunked.then(|| Checkpoints {
            dir,
            key: weights_key.clone(),
            resume: args.resume,
        })
    };
    // The output directory records the config and seed that made it.
    std::fs::write(
        dir.join("config.toml"),
        format!(
            "# Made by `cargo xtask reproduce {}` with weights {}.\n{}",
            given.join(" "),
            weights.display(),
            config_toml
        ),
    )
    .map_err(|e| format!("could not write {}: {e}", dir.join("config.toml").display()))?;
    eprintln!(
        "weights {} ({}), convention {}, {} trials per condition",
        weights.display(),
        vae.arch,
        config.agent.convention,
        config.trials_per_condition
    );
    let main_checkpoints = checkpoints(dir.join("checkpoints"));
    let (outcomes, traces, analysis, main_seconds) =
        run_one(&config, &vae, "reproduce", main_checkpoints.as_ref())?;
    let main_rate = traces.agent_steps as f64 / main_seconds.max(1e-9);
    let main_steps = traces.agent_steps;
    write_outputs(&config, &outcomes, &traces, &analysis, &dir).map_err(|e| e.to_string())?;
    let fig = precision_figure(&config.agent).map_err(|e| e.to_string())?;
    write_precision_figure(&fig.precision, fig.focus, fig.error, fig.mu_dot_u, &dir)
        .map_err(|e| e.to_string())?;
    // The other convention, 25 trials per condition by default (or --trials
    // if fewer): a side table, which at the paper's counts would take most
    // of the run.
    let mut other = None;
    if other_n > 0 {
        let mut oc = config.clone();
        oc.agent.convention = match config.agent.convention {
            Convention::Exact => Convention::Reference,
            Convention::Reference => Convention::Exact,
        };
        oc.trials_per_condition = other_n;
        oc.reach_trials = (other_n * 5).div_ceil(2);
        let odir = dir.join(format!("other-{}", oc.agent.convention));
        let other_checkpoints = checkpoints(odir.join("checkpoints"));
        let (o_out, o_tr, o_an, _) =
            run_one(&oc, &vae, "other convention", other_checkpoints.as_ref())?;
        write_outputs(&oc, &o_out, &o_tr, &o_an, &odir).map_err(|e| e.to_string())?;
        std::fs::write(odir.join("config.toml"), crate::config::to_toml(&oc)?)
            .map_err(|e| format!("could not write {}: {e}", odir.display()))?;
        if let Some(c) = &other_checkpoints {
            let _ = std::fs::remove_dir_all(&c.dir);
        }
        other = Some((oc, o_an));
    }
    // The sensitivity table: each correction of MODEL.md section 10 off.
    let mut sensitivity = vec![SensitivityRow::of(None, &config, &analysis)];
    if sens_n > 0 {
        for correction in Correction::ALL {
            let sc = correction.probe(&config, sens_n);
            let label = format!("sensitivity: {}", correction.off_label());
            let (_, _, s_an, _) = run_one(&sc, &vae, &label, None)?;
            sensitivity.push(SensitivityRow::of(Some(correction), &sc, &s_an));
        }
    }
    if sensitivity.len() > 1 {
        let path = dir.join("sensitivity.json");
        let text = serde_json::to_string_pretty(&sensitivity).map_err(|e| e.to_string())?;
        std::fs::write(&path, text)
            .map_err(|e| format!("could not write {}: {e}", path.display()))?;
    }
    let wall = started.elapsed().as_secs_f64();
    let header = format!(
        "Made by `cargo xtask reproduce {}` with weights `{}` ({}); wall time {:.1} min{}; main run: {} agent steps at {:.0} agent steps/s. Precision figure: mu_dot_u = {:.3}, toward the error as in the paper (-0.839; the paper does not give its error's size, ours is a Gaussian dip of depth 0.5 and sigma 0.1 (the image spans [-1, 1]) at (-0.75, 0)).",
        given.join(" "),
        weights.display(),
        vae.arch,
        wall / 60.0,
        if args.resume {
            " (this invocation only: the chunks finished before the resume are not counted)"
        } else {
            ""
        },
        main_steps,
        main_rate,
        fig.mu_dot_u
    );
    let states = format!(
        "Decoder: {}.\n\nCode states (MODEL.md section 10), {} convention: Posner task and CTOA sweep: {}. Reach task: {}; {}.{}",
        config.decoder.describe(),
        config.agent.convention,
        config.posner.effective(config.agent.convention).describe(),
        config.reach.effective(config.agent.convention).describe(),
        config.agent.intentions.attend_red.describe_camera(),
        match &other {
            Some((oc, _)) => format!(
                " The {} convention's table: Posner: {}; reach: {} (the exact convention keeps its own choices: no whole-belief clip, the amplitude bounded as a state only, the ideal camera).",
                oc.agent.convention,
                oc.posner.effective(oc.agent.convention).describe(),
                oc.reach.effective(oc.agent.convention).describe()
            ),
            None => String::new(),
        }
    );
    let mut md = report_markdown(
        &config,
        &analysis,
        other.as_ref().map(|(c, a)| (c, a)),
        &format!("{header}\n\n{states}"),
    );
    if sensitivity.len() > 1 {
        md.push('\n');
        md.push_str(&sensitivity_markdown(&sensitivity));
    }
    std::fs::write(dir.join("report.md"), &md).map_err(|e| e.to_string())?;
    // The run is complete: its chunk checkpoints are no longer needed.
    if let Some(c) = &main_checkpoints {
        let _ = std::fs::remove_dir_all(&c.dir);
    }
    for f in &analysis.findings {
        let verdict = match f.verdict() {
            "not held" => "NOT held",
            v => v,
        };
        println!("{:<36} {verdict}", f.key);
    }
    let out = staged.finish()?;
    println!("wrote {} (wall time {:.1} min)", out.display(), wall / 60.0);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_eta_counts_the_lockstep_steps_left_at_the_time_per_step() {
        let p = RunProgress {
            lockstep_steps: 300,
            resumed_lockstep_steps: 100,
            lockstep_steps_bound: 1100,
            ..RunProgress::default()
        };
        // 200 steps run in 50 s: 0.25 s each, 800 left.
        assert_eq!(lockstep_eta(&p, 50.0), Some(200.0));
        assert_eq!(lockstep_eta(&p, 0.5), None, "within the first second");
        let resumed_only = RunProgress {
            lockstep_steps: 100,
            ..p
        };
        assert_eq!(lockstep_eta(&resumed_only, 50.0), None, "nothing run yet");
    }
}
