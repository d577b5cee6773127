//! The detection profile of a calibration teacher (docs/training.md,
//! "Calibrating the decoder"): the Posner task at CTOA 100 and the reach
//! task in their code states, with `aif_agent::CalibrationSpec`'s analytic
//! low-presence picture spliced onto the decoder of `WEIGHTS`, printing the
//! eccentricity profile beside the reference's, the mean RTs and the reach
//! times.
//!
//! `cargo run --release -p aif-experiments --example calibrated_posner -- SPEC [WEIGHTS] [TRIALS] [REACH_TRIALS] [CONFIG]`
//!
//! `SPEC` is `SIGMA:PGAIN:MID:GAIN:OFFSET[+...]@LOW:HIGH` (see
//! `CalibrationSpec`), or `none` for the decoder of `WEIGHTS` alone (how a
//! distilled student is compared with its teacher); `WEIGHTS` defaults to `weights/vae-paper.bin` (its
//! encoder reads the first belief), `TRIALS` per Posner condition to 60,
//! `REACH_TRIALS` per reach mode to 0; `CONFIG` is an experiment config TOML
//! whose code states and agent settings replace the defaults (its counts,
//! CTOAs and decoder are the arguments').
use aif_agent::{Agent, AgentConfig, CalibrationSpec, NeuralDecoder, NeuralEncoder};
use aif_decoder::{Par, Vae};
use aif_experiments::decoder_config::DecoderConfig;
use aif_experiments::experiment::{ExperimentConfig, MAIN_CTOA};

#[path = "common/posner_probe.rs"]
mod posner_probe;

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
    let base = match a.get(4) {
        Some(path) => toml::from_str::<ExperimentConfig>(&std::fs::read_to_string(path)?)?,
        None => ExperimentConfig::default(),
    };
    let config = ExperimentConfig {
        trials_per_condition: a.get(2).map_or(Ok(60), |t| t.parse())?,
        ctoas: vec![MAIN_CTOA],
        reach_trials: a.get(3).map_or(Ok(0), |t| t.parse())?,
        ..base
    };
    let par = Par::rayon(rayon::current_num_threads());
    let decoder = DecoderConfig {
        calibration: spec.clone(),
    };
    match &spec {
        Some(spec) => println!("teacher {spec} over {weights}"),
        None => println!("decoder {weights}"),
    }
    posner_probe::run_and_print(&config, &mut |agent: &AgentConfig| {
        Ok(Agent::new(
            agent.clone(),
            decoder.build(NeuralDecoder::new(vae.decoder.clone(), par))?,
            Box::new(NeuralEncoder::new(vae.encoder.clone(), par)),
        )?)
    })
}
