//! The position belief under the intention alone: endogenous Posner trials
//! with a blank decoder (it predicts the empty grey scene whatever the
//! latents, so its vector-Jacobian product is zero and only the intention and
//! the cue move `(z0, z1)`).
//!
//! `cargo run --release -p aif-experiments --example intention_relaxation -- [trials] [ctoa]`
//!
//! Prints, per trial, the projection of the position belief on the cue's
//! direction (`(z0, z1) . c / |c|`, normalized image units) at the end of the
//! cue, its largest value, and its smallest value over the CTOA: a negative
//! smallest value would mean the belief crossed the image centre toward the
//! mirror-image place (where invalid targets appear), the overshoot that could
//! make invalid targets faster at long CTOAs. It also prints the roots of the
//! linearised relaxation `s^2 + Gamma s + Gamma k w = 0` of MODEL.md
//! section 5 at the run's presence belief (real roots: overdamped, at most one
//! crossing, and none when the belief starts moving away from the centre).

use aif_agent::{Agent, AgentConfig, CentroidEncoder, LatentDecoder};
use aif_experiments::protocol::posner_trials;
use aif_experiments::*;
use aif_filtering::ComponentError;

/// Predicts the empty scene (grey 0.8) for every latent.
struct BlankDecoder;

impl LatentDecoder for BlankDecoder {
    fn latent_dim(&self) -> usize {
        8
    }
    fn image_len(&self) -> usize {
        3 * 32 * 32
    }
    fn decode(
        &mut self,
        _z: &[f32],
        _batch: usize,
        out: &mut [f32],
    ) -> std::result::Result<(), ComponentError> {
        out.iter_mut().for_each(|v| *v = 0.8);
        Ok(())
    }
    fn decode_vjp(
        &mut self,
        _upstream: &[f32],
        out_z: &mut [f32],
    ) -> std::result::Result<(), ComponentError> {
        out_z.iter_mut().for_each(|v| *v = 0.0);
        Ok(())
    }
}

/// Per trial: the cue direction and the projection of `(z0, z1)` on it per step.
#[derive(Default)]
struct Projections {
    cue: Vec<[f64; 2]>,
    steps: Vec<Vec<(Phase, f64, f64)>>,
}

impl Recorder for Projections {
    fn wants(&self, _spec: &TrialSpec) -> bool {
        true
    }
    fn record(&mut self, r: &StepRecord<'_>) {
        let id = r.spec.id;
        if self.cue.len() <= id {
            self.cue.resize(id + 1, [0.0; 2]);
            self.steps.resize(id + 1, Vec::new());
        }
        if r.phase == Phase::Cue {
            // The cue sense is the cued place in normalized image units.
            self.cue[id] = [r.cue[0], r.cue[1]];
        }
        let c = self.cue[id];
        let norm = (c[0] * c[0] + c[1] * c[1]).sqrt().max(1e-12);
        let along = (r.belief[5] * c[0] + r.belief[6] * c[1]) / norm;
        self.steps[id].push((r.phase, along, r.belief[7]));
    }
}

fn main() -> std::result::Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().map_or(Ok(10), |s| s.parse())?;
    let ctoa: usize = args.get(1).map_or(Ok(600), |s| s.parse())?;
    if n == 0 || ctoa == 0 {
        // With no trial or no CTOA step there is no onset to measure.
        return Err("trials and CTOA must both be at least 1".into());
    }
    let config = AgentConfig::default();
    let specs = posner_trials(Condition::ALL[0], ctoa, n, 0, &PositionRange::default(), 0);
    let mut agent = Agent::new(
        config.clone(),
        Box::new(BlankDecoder),
        Box::new(CentroidEncoder),
    )?;
    let mut rec = Projections::default();
    run_trials(
        &mut agent,
        &specs,
        &Timeline::default(),
        config.action.noise_variance,
        &mut |_, _| {},
        Some(&mut rec),
    )?;
    println!(
        "{} endogenous trials, CTOA {ctoa}, blank decoder; projection of (z0, z1) on the cue direction",
        specs.len()
    );
    println!("trial  |cue|  end of cue   max   min over CTOA   at onset   z2 at onset");
    let mut crossed = 0;
    let mut z2_onset = 0.0;
    for (id, steps) in rec.steps.iter().enumerate() {
        let c = rec.cue[id];
        let cue_end = steps
            .iter()
            .rposition(|s| s.0 == Phase::Cue)
            .map_or(f64::NAN, |i| steps[i].1);
        let ctoa_part: Vec<&(Phase, f64, f64)> =
            steps.iter().filter(|s| s.0 == Phase::Ctoa).collect();
        let max = steps.iter().map(|s| s.1).fold(f64::MIN, f64::max);
        let min = ctoa_part.iter().map(|s| s.1).fold(f64::MAX, f64::min);
        let onset = ctoa_part
            .last()
            .map_or((f64::NAN, f64::NAN), |s| (s.1, s.2));
        z2_onset += onset.1 / rec.steps.len() as f64;
        if min < 0.0 {
            crossed += 1;
        }
        println!(
            "{id:5}  {:.3}  {cue_end:10.4}  {max:.4}  {min:13.4}  {:9.4}  {:8.3}",
            (c[0] * c[0] + c[1] * c[1]).sqrt(),
            onset.0,
            onset.1
        );
    }
    println!(
        "{crossed} of {} trials crossed the centre during the CTOA",
        rec.steps.len()
    );
    let k = config.intentions.gain;
    let gamma = config.intentions.active_latent_precision;
    // After the cue: (w_old, w_cue) = softmax(mu_strength = 0, z2).
    let w = z2_onset.exp() / (1.0 + z2_onset.exp());
    let disc = gamma * gamma - 4.0 * gamma * k * w;
    println!(
        "linearised relaxation at z2 = {z2_onset:.3} (w_cue = {w:.3}, k = {k}, Gamma = {gamma}): discriminant {disc:.5}{}",
        if disc >= 0.0 {
            format!(
                ", real roots {:.5} and {:.5} per time unit (overdamped)",
                (-gamma + disc.sqrt()) / 2.0,
                (-gamma - disc.sqrt()) / 2.0
            )
        } else {
            ", complex roots (underdamped)".to_string()
        }
    );
    Ok(())
}
