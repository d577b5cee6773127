//! Profiling aid: repeated paper-size decoder forward + VJP at one batch size.
//! `cargo run --release -p aif-decoder --example profile_decoder -- [batch] [reps] [threads] [width divisor] [chunk]`
//! (divisor 4: the quarter-width fast-mode decoder; chunk > 0: whole-network
//! chunks of that many samples, `Decoder::forward_chunked`, as the agent runs).
use aif_decoder::rng::Rng;
use aif_decoder::{Architecture, ChunkedDecoderWorkspace, DecoderWorkspace, Par, Vae};
use std::time::Instant;

fn main() -> aif_decoder::Result<()> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let (batch, reps, threads) = (
        *args.first().unwrap_or(&256),
        *args.get(1).unwrap_or(&5),
        *args.get(2).unwrap_or(&2),
    );
    let par = if threads > 1 {
        Par::rayon(threads)
    } else {
        Par::Seq
    };
    let div = (*args.get(3).unwrap_or(&1)).max(1);
    let paper = Architecture::paper();
    let arch = Architecture::new(
        paper.widths.iter().map(|w| (w / div).max(1)).collect(),
        paper.hidden, // the shipped quarter model keeps the hidden width 64
        paper.latent,
    )?;
    let vae = Vae::<f32>::random(&arch, &mut Rng::new(0))?;
    let mut rng = Rng::new(1);
    let z: Vec<f32> = (0..batch * arch.latent)
        .map(|_| rng.normal() as f32)
        .collect();
    let g: Vec<f32> = (0..batch * arch.image_len())
        .map(|_| rng.normal() as f32)
        .collect();
    let (mut out, mut gz) = (
        vec![0.0f32; batch * arch.image_len()],
        vec![0.0f32; batch * arch.latent],
    );
    let chunk = *args.get(4).unwrap_or(&0);
    let mut ws = DecoderWorkspace::new(par);
    ws.set_input_vjp_only(true);
    let mut cws = ChunkedDecoderWorkspace::new(par, chunk.max(1))?;
    let (mut tf, mut tv) = (0.0, 0.0);
    for r in 0..=reps {
        let t0 = Instant::now();
        if chunk > 0 {
            vae.decoder.forward_chunked(&z, batch, &mut cws, &mut out)?;
        } else {
            vae.decoder.forward(&z, batch, &mut ws, &mut out)?;
        }
        let t1 = Instant::now();
        if chunk > 0 {
            vae.decoder.vjp_input_chunked(&mut cws, &g, &mut gz)?;
        } else {
            vae.decoder.vjp_input(&mut ws, &g, &mut gz)?;
        }
        if r > 0 {
            tf += (t1 - t0).as_secs_f64();
            tv += t1.elapsed().as_secs_f64();
        }
    }
    let per = |t: f64| t / reps as f64 / batch as f64 * 1e3;
    println!(
        "batch {batch}: forward {:.3} ms/sample, vjp {:.3} ms/sample",
        per(tf),
        per(tv)
    );
    Ok(())
}
