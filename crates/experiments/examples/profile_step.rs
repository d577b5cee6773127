//! Times one agent step at a batch size, split into the decoder's share
//! (timed inside the same steps) and the rest (development aid):
//! `cargo run --release -p aif-experiments --example profile_step -- weights/vae-quarter.bin 512 [reference|exact] [steps] [threads]`.
//!
//! Each agent sees a rendered scene with the red sphere at a Posner target
//! position (so the exact convention's red-region locator has work to do).

use aif_agent::{
    ActionMode, Agent, AgentConfig, LatentDecoder, NeuralDecoder, NeuralEncoder, Par, SenseFrame,
    TimedDecoder,
};
use aif_experiments::protocol::posner_trials;
use aif_experiments::{Condition, PositionRange};
use aif_filtering::{ComponentError, Convention};
use aif_scene::{Scene, SimulatedWorld, World};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// A decoder that costs nothing: a constant grey image, zero gradient (to
/// time the rest of the step alone).
struct Null;

impl LatentDecoder for Null {
    fn latent_dim(&self) -> usize {
        8
    }
    fn image_len(&self) -> usize {
        3072
    }
    fn decode(&mut self, _z: &[f32], _batch: usize, out: &mut [f32]) -> Result<(), ComponentError> {
        out.iter_mut().for_each(|v| *v = 0.8);
        Ok(())
    }
    fn decode_vjp(&mut self, _up: &[f32], out_z: &mut [f32]) -> Result<(), ComponentError> {
        out_z.iter_mut().for_each(|v| *v = 0.0);
        Ok(())
    }
}

fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args
        .first()
        .map_or("weights/vae-quarter.bin", |s| s.as_str());
    let batch: usize = args.get(1).map_or(Ok(512), |s| s.parse())?;
    let convention: Convention = args
        .get(2)
        .map_or(Ok(Convention::Reference), |s| s.parse())?;
    let steps: usize = args.get(3).map_or(Ok(10), |s| s.parse())?;
    let threads: usize = args.get(4).map_or(Ok(2), |s| s.parse())?;
    let (vae, _) = aif_decoder::Vae::load(std::path::Path::new(path))?;
    let par = aif_decoder::Par::rayon(threads);
    let spent = Arc::new(AtomicU64::new(0));
    let config = AgentConfig {
        convention,
        ..AgentConfig::default()
    };
    let mut agent = Agent::new(
        config,
        Box::new(TimedDecoder {
            inner: NeuralDecoder::new(vae.decoder.clone(), par),
            spent: spent.clone(),
        }),
        Box::new(NeuralEncoder::new(vae.encoder.clone(), par)),
    )?
    .with_par(Par::rayon(threads));
    // One rendered scene per agent: the sphere at a Posner target position.
    let specs = posner_trials(Condition::ALL[2], 0, batch, 0, &PositionRange::default(), 0);
    let mut worlds = Vec::with_capacity(batch);
    for s in &specs {
        let mut w = SimulatedWorld::new(Scene::paper(), 0.0, s.seed)?;
        w.set_object_position(0, s.target_position)?;
        w.sense()?;
        worlds.push(w);
    }
    let frames: Vec<SenseFrame<'_>> = worlds
        .iter()
        .map(|w| {
            let s = w.senses().ok_or("image not rendered")?;
            Ok(SenseFrame {
                image: s.image,
                camera_deg: [s.camera.pitch_deg, s.camera.yaw_deg],
                cue: [0.0; 3],
            })
        })
        .collect::<Result<_, Box<dyn std::error::Error + Send + Sync>>>()?;
    let modes = vec![ActionMode::None; batch];
    agent.init(&frames)?;
    agent.step(&frames, &modes)?;
    let mut per_step = Vec::new();
    let mut per_dec = Vec::new();
    for _ in 0..steps {
        spent.store(0, Ordering::Relaxed);
        let t = Instant::now();
        agent.step(&frames, &modes)?;
        per_step.push(t.elapsed().as_secs_f64());
        per_dec.push(spent.load(Ordering::Relaxed) as f64 * 1e-9);
    }
    // Median over steps of the step time and of its non-decoder part.
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut rest: Vec<f64> = per_step.iter().zip(&per_dec).map(|(s, d)| s - d).collect();
    let rest = median(&mut rest);
    let step = median(&mut per_step);
    let dec = median(&mut per_dec);
    let us = |s: f64| s * 1e6 / batch as f64;
    // The same step with a decoder that costs nothing: the rest alone (the
    // fastest of the steps: the least disturbed by other load).
    let mut null = Agent::new(
        AgentConfig {
            convention,
            ..AgentConfig::default()
        },
        Box::new(Null),
        Box::new(NeuralEncoder::new(vae.encoder.clone(), par)),
    )?
    .with_par(Par::rayon(threads));
    null.init(&frames)?;
    null.step(&frames, &modes)?;
    let mut fastest = f64::INFINITY;
    for _ in 0..steps.max(3) {
        let t = Instant::now();
        null.step(&frames, &modes)?;
        fastest = fastest.min(t.elapsed().as_secs_f64());
    }
    println!(
        "batch {batch} ({convention}, {threads} threads, median of {steps} steps): agent step {:.1} ms ({:.1} us/agent), decoder fwd+vjp {:.1} ms ({:.1}%), rest {:.1} ms ({:.1} us/agent); with a free decoder: {:.1} us/agent (fastest step)",
        step * 1e3,
        us(step),
        dec * 1e3,
        100.0 * dec / step,
        rest * 1e3,
        us(rest),
        us(fastest)
    );
    Ok(())
}
