//! The spatial extent of the decoder's low-presence derivatives: with the
//! believed position at the image centre and presence `Z2`, the presence
//! derivative `(g(0, 0, Z2 + h) - g(0, 0, Z2)) / h` per colour and the
//! magnitude of the position derivative `dg/dz0`, averaged over rings of
//! 1 px around the centre (`h = 0.02`). The presence drive of
//! `presence_response` is the overlap of the first with a target's error,
//! so its reach in pixels is this profile's width (docs/training.md).
//!
//! `cargo run --release -p aif-agent --example decoder_radial -- WEIGHTS [Z2]`
use aif_decoder::{DecoderWorkspace, Par, Vae};

type Error = Box<dyn std::error::Error>;

/// Finite-difference step in the latent.
const H: f32 = 0.02;

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let weights = args.first().ok_or("usage: decoder_radial WEIGHTS [Z2]")?;
    let z2: f32 = match args.get(1) {
        Some(v) => v.parse()?,
        None => -1.0,
    };
    let (vae, _) = Vae::<f32>::load(std::path::Path::new(weights))?;
    let (latent, side) = (vae.arch.latent, vae.arch.image_size());
    let cells = side * side;
    if latent < 3 || vae.arch.image_len() != 3 * cells {
        return Err("the decoder needs latents (u, v, presence, ...) and RGB images".into());
    }
    // Three latents: the base, presence + h, position + h.
    let mut z = vec![0.0f32; 3 * latent];
    for s in 0..3 {
        z[s * latent + 2] = z2;
    }
    z[latent + 2] += H;
    z[2 * latent] += H;
    let mut out = vec![0.0f32; 3 * 3 * cells];
    vae.decoder
        .forward(&z, 3, &mut DecoderWorkspace::new(Par::Seq), &mut out)?;
    let (base, rest) = out.split_at(3 * cells);
    let (presence, position) = rest.split_at(3 * cells);
    let rings = side;
    let mut sums = vec![[0.0f64; 5]; rings];
    let centre = side as f64 / 2.0;
    for y in 0..side {
        for x in 0..side {
            let r = (x as f64 + 0.5 - centre).hypot(y as f64 + 0.5 - centre) as usize;
            let p = y * side + x;
            let ring = &mut sums[r.min(rings - 1)];
            let mut position_sq = 0.0;
            for c in 0..3 {
                let k = c * cells + p;
                ring[c] += ((presence[k] - base[k]) / H) as f64;
                position_sq += (((position[k] - base[k]) / H) as f64).powi(2);
            }
            ring[3] += position_sq.sqrt();
            ring[4] += 1.0;
        }
    }
    println!("weights {weights}, z2 = {z2}");
    println!("r_px  dR/dz2   dG/dz2   dB/dz2   |dg/dz0|");
    for (r, s) in sums.iter().enumerate().filter(|(_, s)| s[4] > 0.0) {
        let n = s[4];
        println!(
            "{r:4}  {:+.5} {:+.5} {:+.5}  {:.5}",
            s[0] / n,
            s[1] / n,
            s[2] / n,
            s[3] / n
        );
    }
    Ok(())
}
