//! Profiling aid: training steps of the paper-size VAE at one batch size.
//! `cargo run --release -p aif-decoder --example profile_training -- [batch] [steps] [threads]`
use aif_decoder::rng::Rng;
use aif_decoder::train::{TrainConfig, Trainer};
use aif_decoder::{Architecture, Par};
use std::time::Instant;

fn main() -> aif_decoder::Result<()> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let (batch, steps, threads) = (
        *args.first().unwrap_or(&256),
        *args.get(1).unwrap_or(&3),
        *args.get(2).unwrap_or(&2),
    );
    let par = if threads > 1 {
        Par::rayon(threads)
    } else {
        Par::Seq
    };
    let arch = Architecture::paper();
    let mut cfg = TrainConfig::reference(arch.latent);
    cfg.batch_size = batch;
    let mut t = Trainer::new(&arch, cfg, par)?;
    let mut rng = Rng::new(2);
    let images: Vec<f32> = (0..batch * arch.image_len())
        .map(|_| rng.uniform() as f32)
        .collect();
    let labels: Vec<f32> = (0..batch * arch.latent)
        .map(|_| rng.normal() as f32)
        .collect();
    t.step(&images, &labels)?;
    let t0 = Instant::now();
    for _ in 0..steps {
        t.step(&images, &labels)?;
    }
    let dt = t0.elapsed().as_secs_f64() / steps as f64;
    println!(
        "batch {batch}: {:.1} ms/step, {:.1} images/s",
        dt * 1e3,
        batch as f64 / dt
    );
    Ok(())
}
