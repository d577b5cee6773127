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
//! condition's mean RT over detected trials with its miss rate, and valid -
//! invalid per cue type with a normal-approximation 95% interval (a probe,
//! not the report's bootstrap).

use aif_agent::{
    Agent, AgentConfig, CentroidEncoder, FaintSphereOverlay, LatentDecoder, LatentEncoder,
    NeuralDecoder, NeuralEncoder, SoftSphereDecoder,
};
use aif_decoder::{Par, Vae};
use aif_experiments::protocol::posner_trials;
use aif_experiments::*;

/// The position belief at the last step before the target, projected on the
/// cue's direction from the image centre (normalized image units): negative
/// on the mirror-image side, where invalid targets appear.
#[derive(Default)]
struct OnsetProjection {
    along: Vec<Option<f64>>,
}

impl Recorder for OnsetProjection {
    fn wants(&self, _spec: &TrialSpec) -> bool {
        true
    }
    fn record(&mut self, r: &StepRecord<'_>) {
        if r.phase != Phase::Ctoa {
            return;
        }
        // Zero orientation: u_n = f (-y) / (16 x), v_n = -f (z - 1) / (16 x).
        let f = 32.0 / (2.0 * (1.396_263_4f64 / 2.0).tan());
        let [x, y, z] = r.spec.cue_position;
        let c = [f * -y / (16.0 * x), -f * (z - 1.0) / (16.0 * x)];
        let norm = (c[0] * c[0] + c[1] * c[1]).sqrt().max(1e-12);
        let id = r.spec.id;
        if self.along.len() <= id {
            self.along.resize(id + 1, None);
        }
        self.along[id] = Some((r.belief[5] * c[0] + r.belief[6] * c[1]) / norm);
    }
}

fn mean_and_variance(x: &[f64]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let m = x.iter().sum::<f64>() / n;
    let v = x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, v / n)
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
        let mut onset = OnsetProjection::default();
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
        let mut means = Vec::new();
        for c in Condition::ALL {
            let (rt, misses) = rts(c);
            if rt.is_empty() {
                line += &format!(" {} all {misses} missed", c.name());
                means.push(None);
            } else {
                let (m, v) = mean_and_variance(&rt);
                line += &format!(" {} {m:6.1} ({misses} missed)", c.name());
                means.push(Some((m, v)));
            }
        }
        for (name, v, i) in [("endo", 0, 1), ("exo", 2, 3)] {
            match (means[v], means[i]) {
                (Some(v), Some(i)) => {
                    let d = v.0 - i.0;
                    let half = 1.96 * (v.1 + i.1).sqrt();
                    line += &format!(
                        " | {name} valid-invalid {d:+6.1} [{:+.1}, {:+.1}]",
                        d - half,
                        d + half
                    );
                }
                _ => line += &format!(" | {name} valid-invalid undefined"),
            }
        }
        println!("{line}");
        for kind in [CueKind::Endogenous, CueKind::Exogenous] {
            let along: Vec<f64> = specs
                .iter()
                .filter(
                    |s| matches!(s.task, Task::Posner { condition, .. } if condition.cue == kind),
                )
                .filter_map(|s| onset.along.get(s.id).copied().flatten())
                .collect();
            let (m, v) = mean_and_variance(&along);
            let mirror = along.iter().filter(|a| **a < 0.0).count();
            println!(
                "  {kind:?}: belief at onset along the cue direction {m:+.3} +- {:.3}; on the mirror side in {mirror} of {}",
                1.96 * v.sqrt(),
                along.len()
            );
        }
    }
    Ok(())
}
