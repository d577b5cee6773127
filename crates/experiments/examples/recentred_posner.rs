//! The detection profile of a recentred decoder (docs/training.md,
//! "Calibrating the decoder"): the Posner task at CTOA 100 in its code
//! state with `aif_agent::RestRecentredDecoder` over the given weights (the
//! decoder read at presence `GAIN z2 + OFFSET` minus its picture at the
//! resting presence), printing the eccentricity profile beside the
//! reference's and the mean RTs.
//!
//! `WEIGHTS` may be `soft:SIGMA:PGAIN:MID` for the analytic soft sphere
//! (`SoftSphereDecoder::new(SIGMA, PGAIN).with_presence(MID, 0)`) with the
//! red-centroid encoder instead of a trained network.
//!
//! `cargo run --release -p aif-experiments --example recentred_posner -- WEIGHTS GAIN OFFSET [TRIALS]`
use aif_agent::{
    Agent, AgentConfig, CentroidEncoder, LatentDecoder, LatentEncoder, NeuralDecoder,
    NeuralEncoder, RestRecentredDecoder, SoftSphereDecoder,
};
use aif_decoder::{Par, Vae};
use aif_experiments::experiment::{ExperimentConfig, MAIN_CTOA};

#[path = "common/posner_probe.rs"]
mod posner_probe;

type Error = Box<dyn std::error::Error>;

fn main() -> Result<(), Error> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() < 3 {
        return Err("usage: recentred_posner WEIGHTS GAIN OFFSET [TRIALS]".into());
    }
    let soft: Option<[f64; 3]> = match a[0].strip_prefix("soft:") {
        Some(p) => {
            let v: Vec<f64> = p.split(':').map(str::parse).collect::<Result<_, _>>()?;
            Some([v[0], v[1], v[2]])
        }
        None => None,
    };
    let vae = match soft {
        Some(_) => None,
        None => Some(Vae::<f32>::load(std::path::Path::new(&a[0]))?.0),
    };
    let (gain, offset): (f64, f64) = (a[1].parse()?, a[2].parse()?);
    let config = ExperimentConfig {
        trials_per_condition: a.get(3).map_or(Ok(60), |t| t.parse())?,
        ctoas: vec![MAIN_CTOA],
        reach_trials: 0,
        ..ExperimentConfig::default()
    };
    let par = Par::rayon(rayon::current_num_threads());
    let invalid = |e: String| aif_experiments::ExperimentError::Invalid {
        key: "decoder".into(),
        reason: e,
    };
    let mut make = |agent: &AgentConfig| -> aif_experiments::Result<Agent> {
        let (decoder, encoder): (Box<dyn LatentDecoder>, Box<dyn LatentEncoder>) =
            match (&vae, soft) {
                (Some(vae), _) => (
                    Box::new(
                        RestRecentredDecoder::new(
                            NeuralDecoder::new(vae.decoder.clone(), par),
                            NeuralDecoder::new(vae.decoder.clone(), par),
                            gain,
                            offset,
                        )
                        .map_err(|e| invalid(e.to_string()))?,
                    ),
                    Box::new(NeuralEncoder::new(vae.encoder.clone(), par)),
                ),
                (None, Some([sigma, pgain, mid])) => {
                    let d = || SoftSphereDecoder::new(sigma, pgain).with_presence(mid, 0.0);
                    (
                        Box::new(
                            RestRecentredDecoder::new(d(), d(), gain, offset)
                                .map_err(|e| invalid(e.to_string()))?,
                        ),
                        Box::new(CentroidEncoder),
                    )
                }
                (None, None) => return Err(invalid("no decoder".into())),
            };
        Ok(Agent::new(agent.clone(), decoder, encoder)?)
    };
    posner_probe::run_and_print(&config, &mut make)
}
