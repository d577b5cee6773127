//! Which decoders give the inhibition-of-return crossover? Posner trials with
//! an analytic decoder whose low-presence picture is a faint sphere at
//! `(z0, z1)` of a chosen strength, so the property the crossover would
//! need (a faint predicted sphere that the precision around the cued place
//! pushes away) can be varied directly.
//!
//! `cargo run --release -p aif-experiments --example faint_sphere_posner -- TRIALS SIGMA GAIN MID FLOOR [CTOA ...]`
//!
//! or, with the trained VAE and the same faint sphere added to its picture
//! at every presence (`k(x) = FLOOR exp(...)` blended over the decoder's
//! image; the VAE's encoder initialises the beliefs):
//!
//! `cargo run --release -p aif-experiments --example faint_sphere_posner -- --weights W TRIALS SIGMA FLOOR [CTOA ...]`
//!
//! The analytic decoder ([`aif_agent::SoftSphereDecoder`] with
//! `with_presence(MID, FLOOR)`) draws grey 0.8 blended toward pure red by
//! `k(x) = p(z2) exp(-|x - (z0, z1)|^2 / (2 SIGMA^2))`, with
//! `p(z2) = FLOOR + (1 - FLOOR) sigmoid(GAIN (z2 - MID))` (normalized image
//! units; the image spans [-1, 1]); the overlay on the VAE is
//! [`aif_agent::FaintSphereOverlay`]. Beliefs start from the red-centroid
//! encoder stand-in (`z2` = -1 on an empty image). Prints, per CTOA, each
//! condition's mean RT over detected trials with its miss rate, valid -
//! invalid per cue type with the report's bootstrap 95% interval
//! (`stats::mean_difference`, seed 0), and the onset belief's mean and
//! standard deviation along the cue direction.

use aif_agent::{
    Agent, AgentConfig, CentroidEncoder, FaintSphereOverlay, LatentDecoder, LatentEncoder,
    NeuralDecoder, NeuralEncoder, SoftSphereDecoder,
};
use aif_decoder::{Par, Vae};
use aif_experiments::protocol::{normalized_position, posner_trials};
use aif_experiments::stats::{mean, mean_difference};
use aif_experiments::*;
use aif_scene::{Camera, Scene};

/// The position belief at the last step before the target, projected on the
/// cue's direction from the image centre (normalized image units): negative
/// on the mirror-image side, where invalid targets appear.
struct OnsetProjection {
    camera: Camera,
    /// Per trial: the unit cue direction and the latest projection.
    along: Vec<Option<([f64; 2], f64)>>,
}

impl Recorder for OnsetProjection {
    fn wants(&self, _spec: &TrialSpec) -> bool {
        true
    }
    fn record(&mut self, r: &StepRecord<'_>) {
        if r.phase != Phase::Ctoa {
            return;
        }
        let id = r.spec.id;
        if self.along.len() <= id {
            self.along.resize(id + 1, None);
        }
        let (c, _) = *self.along[id].get_or_insert_with(|| {
            // The cue's place seen from the zero orientation (cues are in
            // view: the protocol draws them there).
            let c = normalized_position(&self.camera, r.spec.cue_position).unwrap_or([0.0; 2]);
            let norm = c[0].hypot(c[1]).max(1e-12);
            ([c[0] / norm, c[1] / norm], 0.0)
        });
        self.along[id] = Some((c, r.belief[5] * c[0] + r.belief[6] * c[1]));
    }
}

/// Sample standard deviation (0 for fewer than two values).
fn standard_deviation(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return 0.0;
    }
    let m = mean(x);
    (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
}

fn main() -> std::result::Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let weights = if args.first().map(String::as_str) == Some("--weights") {
        if args.len() < 2 {
            return Err("--weights needs a path".into());
        }
        let w = args.remove(1);
        args.remove(0);
        Some(w)
    } else {
        None
    };
    let fixed = if weights.is_some() { 3 } else { 5 };
    if args.len() < fixed {
        return Err("usage: faint_sphere_posner TRIALS SIGMA GAIN MID FLOOR [CTOA ...] | --weights W TRIALS SIGMA FLOOR [CTOA ...]".into());
    }
    let n: usize = args[0].parse()?;
    let sigma: f64 = args[1].parse()?;
    let floor: f64 = args[fixed - 1].parse()?;
    if !(sigma > 0.0 && (0.0..1.0).contains(&floor)) {
        return Err("SIGMA must be positive and FLOOR in [0, 1)".into());
    }
    let (decoder, encoder): (Box<dyn LatentDecoder>, Box<dyn LatentEncoder>) = match &weights {
        Some(path) => {
            let (vae, _) = Vae::<f32>::load(std::path::Path::new(path))?;
            let par = Par::rayon(2);
            println!("weights {path}: sigma {sigma} floor {floor}");
            (
                Box::new(
                    FaintSphereOverlay::new(
                        NeuralDecoder::new(vae.decoder.clone(), par),
                        sigma,
                        floor,
                    )
                    .map_err(|e| e.to_string())?,
                ),
                Box::new(NeuralEncoder::new(vae.encoder, par)),
            )
        }
        None => {
            println!(
                "sigma {} gain {} mid {} floor {}",
                args[1], args[2], args[3], args[4]
            );
            (
                Box::new(
                    SoftSphereDecoder::new(sigma, args[2].parse()?)
                        .with_presence(args[3].parse()?, floor),
                ),
                Box::new(CentroidEncoder),
            )
        }
    };
    let ctoas: Vec<usize> = if args.len() > fixed {
        args[fixed..]
            .iter()
            .map(|s| s.parse())
            .collect::<std::result::Result<_, _>>()?
    } else {
        vec![100, 600]
    };
    let config = AgentConfig::default();
    let mut agent = Agent::new(config.clone(), decoder, encoder)?;
    for ctoa in ctoas {
        let mut specs = Vec::new();
        for c in Condition::ALL {
            specs.extend(posner_trials(
                c,
                ctoa,
                n,
                0,
                &PositionRange::default(),
                specs.len(),
            ));
        }
        let mut onset = OnsetProjection {
            camera: Scene::paper().camera,
            along: Vec::new(),
        };
        let outcomes = run_trials(
            &mut agent,
            &specs,
            &Timeline::default(),
            config.action.noise_variance,
            &mut |_, _| {},
            Some(&mut onset),
        )?;
        let rts = |c: Condition| -> (Vec<f64>, usize) {
            let of: Vec<&TrialOutcome> = outcomes
                .iter()
                .filter(|o| matches!(o.spec.task, Task::Posner { condition, .. } if condition == c))
                .collect();
            let rt: Vec<f64> = of
                .iter()
                .filter_map(|o| o.reaction_time.map(|r| r as f64))
                .collect();
            let misses = of.len() - rt.len();
            (rt, misses)
        };
        let mut line = format!("CTOA {ctoa:4}:");
        let mut rt_of = Vec::new();
        for c in Condition::ALL {
            let (rt, misses) = rts(c);
            if rt.is_empty() {
                line += &format!(" {} all {misses} missed", c.name());
            } else {
                line += &format!(" {} {:6.1} ({misses} missed)", c.name(), mean(&rt));
            }
            rt_of.push(rt);
        }
        for (name, v, i) in [("endo", 0, 1), ("exo", 2, 3)] {
            if rt_of[v].is_empty() || rt_of[i].is_empty() {
                line += &format!(" | {name} valid-invalid undefined");
            } else {
                let d = mean_difference(&rt_of[v], &rt_of[i], 0);
                line += &format!(
                    " | {name} valid-invalid {:+6.1} [{:+.1}, {:+.1}]",
                    d.estimate, d.lo, d.hi
                );
            }
        }
        println!("{line}");
        for kind in [CueKind::Endogenous, CueKind::Exogenous] {
            let along: Vec<f64> = specs
                .iter()
                .filter(
                    |s| matches!(s.task, Task::Posner { condition, .. } if condition.cue == kind),
                )
                .filter_map(|s| onset.along.get(s.id).copied().flatten().map(|(_, a)| a))
                .collect();
            let mirror = along.iter().filter(|a| **a < 0.0).count();
            println!(
                "  {kind:?}: belief at onset along the cue direction: mean {:+.3}, sd {:.3}; on the mirror side in {mirror} of {}",
                mean(&along),
                standard_deviation(&along),
                along.len()
            );
        }
    }
    Ok(())
}
