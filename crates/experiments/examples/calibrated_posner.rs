//! The detection profile of a calibration teacher (docs/training.md,
//! "Calibrating the decoder"): the Posner task at CTOA 100 and the reach
//! task in their code states, with `aif_agent::CalibrationSpec`'s analytic
//! low-presence picture spliced onto the decoder of `WEIGHTS`, printing the
//! eccentricity profile beside the reference's, the mean RTs and the reach
//! times.
//!
//! `cargo run --release -p aif-experiments --example calibrated_posner -- SPEC [WEIGHTS] [TRIALS] [REACH_TRIALS]`
//!
//! `SPEC` is `SIGMA:PGAIN:MID:GAIN:OFFSET[+...]@LOW:HIGH` (see
//! `CalibrationSpec`), or `none` for the decoder of `WEIGHTS` alone (how a
//! distilled student is compared with its teacher); `WEIGHTS` defaults to `weights/vae-paper.bin` (its
//! encoder reads the first belief), `TRIALS` per Posner condition to 60,
//! `REACH_TRIALS` per reach mode to 0.
use aif_agent::{Agent, AgentConfig, CalibrationSpec, LatentDecoder, NeuralDecoder, NeuralEncoder};
use aif_decoder::{Par, Vae};
use aif_experiments::eccentricity::{
    eccentricity_markdown, eccentricity_profile, posner_main_ctoa_trials, reference_profile,
};
use aif_experiments::experiment::{analyse, run, ExperimentConfig, ShiftRecorder, MAIN_CTOA};
use aif_experiments::Condition;

type Error = Box<dyn std::error::Error>;

fn main() -> Result<(), Error> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let Some(spec) = a.first() else {
        return Err("usage: calibrated_posner SPEC [WEIGHTS] [TRIALS] [REACH_TRIALS]".into());
    };
    let spec: Option<CalibrationSpec> = match spec.as_str() {
        "none" => None,
        s => Some(s.parse()?),
    };
    let weights = a.get(1).map_or("weights/vae-paper.bin", String::as_str);
    let vae = Vae::<f32>::load(std::path::Path::new(weights))?.0;
    let config = ExperimentConfig {
        trials_per_condition: a.get(2).map_or(Ok(60), |t| t.parse())?,
        ctoas: vec![MAIN_CTOA],
        reach_trials: a.get(3).map_or(Ok(0), |t| t.parse())?,
        ..ExperimentConfig::default()
    };
    let specs = config.plan();
    let par = Par::rayon(rayon::current_num_threads());
    let mut make = |agent: &AgentConfig| -> aif_experiments::Result<Agent> {
        let neural = NeuralDecoder::new(vae.decoder.clone(), par);
        let decoder: Box<dyn LatentDecoder> = match &spec {
            None => Box::new(neural),
            Some(spec) => Box::new(spec.splice(neural).map_err(|e| {
                aif_experiments::ExperimentError::Invalid {
                    key: "decoder".into(),
                    reason: e.to_string(),
                }
            })?),
        };
        let encoder = NeuralEncoder::new(vae.encoder.clone(), par);
        Ok(Agent::new(agent.clone(), decoder, Box::new(encoder))?)
    };
    let mut recorder = ShiftRecorder::default();
    let outcomes = run(
        &config,
        &specs,
        &mut make,
        &mut |_, _| {},
        &mut recorder,
        None,
    )?;
    let ours = eccentricity_profile(&posner_main_ctoa_trials(&outcomes));
    match &spec {
        Some(spec) => println!("teacher {spec} over {weights}"),
        None => println!("decoder {weights}"),
    }
    println!(
        "{}",
        eccentricity_markdown(&ours, &reference_profile()?, 0.35)
    );
    // a detection within the first steps after onset comes from a presence
    // belief already at the threshold, not from the target
    let at_once = posner_main_ctoa_trials(&outcomes)
        .iter()
        .filter(|(_, rt)| rt.is_some_and(|rt| rt <= 2))
        .count();
    println!("detected within 2 steps of target onset: {at_once} trials");
    let analysis = analyse(&config, &outcomes, &recorder);
    for c in Condition::ALL {
        let cell = analysis.cells[&MAIN_CTOA][&c.key()];
        println!(
            "{}: mean RT {:.1}, misses {:.1}% of {}",
            c.name(),
            cell.mean_rt,
            100.0 * cell.miss_rate,
            cell.trials
        );
    }
    for (mode, time) in analysis
        .reach_time
        .iter()
        .filter(|_| config.reach_trials > 0)
    {
        let rate = analysis.reach_rate.get(mode).copied().unwrap_or(f64::NAN);
        println!(
            "reach {mode}: mean time {time:.1}, reached {:.0}%",
            100.0 * rate
        );
    }
    Ok(())
}
