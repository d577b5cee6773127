//! Times one agent step at a batch size, split into the decoder's share and
//! the rest (development aid): `cargo run --release -p aif-experiments --example profile_step -- weights/vae-quarter.bin 512`.

use aif_agent::{
    ActionMode, Agent, AgentConfig, LatentDecoder, NeuralDecoder, NeuralEncoder, SenseFrame,
};
use aif_decoder::{Par, Vae};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args
        .first()
        .map_or("weights/vae-quarter.bin", |s| s.as_str());
    let batch: usize = args.get(1).map_or(Ok(512), |s| s.parse())?;
    let (vae, _) = Vae::load(std::path::Path::new(path))?;
    let par = Par::rayon(2);
    let mut agent = Agent::new(
        AgentConfig::default(),
        Box::new(NeuralDecoder::new(vae.decoder.clone(), par)),
        Box::new(NeuralEncoder::new(vae.encoder.clone(), par)),
    )?;
    let image = vec![0.8f32; 3072];
    let frames: Vec<SenseFrame<'_>> = (0..batch)
        .map(|_| SenseFrame {
            image: &image,
            camera_deg: [0.0; 2],
            cue: [0.0; 3],
        })
        .collect();
    let modes = vec![ActionMode::None; batch];
    agent.init(&frames)?;
    agent.step(&frames, &modes)?;
    let steps = 10;
    let t = Instant::now();
    for _ in 0..steps {
        agent.step(&frames, &modes)?;
    }
    let per_step = t.elapsed().as_secs_f64() / steps as f64;
    let mut dec = NeuralDecoder::new(vae.decoder.clone(), par);
    let z = vec![0.1f32; batch * 8];
    let mut out = vec![0.0f32; batch * 3072];
    let mut gz = vec![0.0f32; batch * 8];
    dec.decode(&z, batch, &mut out)?;
    let t = Instant::now();
    for _ in 0..steps {
        dec.decode(&z, batch, &mut out)?;
        dec.decode_vjp(&out, &mut gz)?;
    }
    let per_dec = t.elapsed().as_secs_f64() / steps as f64;
    println!(
        "batch {batch}: agent step {:.1} ms ({:.3} ms/agent), decoder fwd+vjp {:.1} ms ({:.1}%), rest {:.1} ms",
        per_step * 1e3,
        per_step * 1e3 / batch as f64,
        per_dec * 1e3,
        100.0 * per_dec / per_step,
        (per_step - per_dec) * 1e3
    );
    Ok(())
}
