//! What the decoder draws as the presence latent `z2` rises: for latents
//! `(u, v, z2, 0, 0, 0, 0, 0)`, `z2` from -2 to 1, the redness
//! `R - (G + B) / 2` of the predicted image at the pixel of `(u, v)`
//! (`p = (n + 1) * 16`, `u` the column) and at the top-left corner, and its
//! slope in `z2` at the believed pixel (the gradient a detection climbs).
//! `cargo run --release -p aif-decoder --example presence_sweep -- [weights] [u] [v]`
//! (default `weights/vae-paper.bin`, `u = v = 0`).
use aif_decoder::{DecoderWorkspace, Par, Vae};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args.first().map_or("weights/vae-paper.bin", |s| s.as_str());
    let coord = |i: usize| -> Result<f32, Box<dyn std::error::Error>> {
        match args.get(i) {
            Some(s) => Ok(s
                .parse::<f32>()
                .map_err(|e| format!("coordinate {s:?}: {e}"))?),
            None => Ok(0.0),
        }
    };
    let (u, v) = (coord(1)?, coord(2)?);
    if !(-1.0..=1.0).contains(&u) || !(-1.0..=1.0).contains(&v) {
        return Err(format!("(u, v) = ({u}, {v}) lies outside the image ([-1, 1])").into());
    }
    let (vae, _) = Vae::load(std::path::Path::new(path))?;
    let arch = &vae.arch;
    if arch.latent < 3 || arch.image_channels != 3 {
        return Err("needs a latent of at least 3 entries and an RGB image".into());
    }
    let s = arch.image_size();
    let to_px = |n: f32| (((n + 1.0) * s as f32 / 2.0) as usize).min(s - 1);
    let (col, row) = (to_px(u), to_px(v));
    let mut ws = DecoderWorkspace::new(Par::Seq);
    let mut image = vec![0f32; arch.image_len()];
    let mut z = vec![0f32; arch.latent];
    println!("{path}: belief (u, v) = ({u}, {v}), pixel (row {row}, column {col})");
    println!("   z2   redness there   at the corner   slope there (per unit z2)");
    let mut last: Option<(f32, f32)> = None;
    for i in 0..=12 {
        let z2 = -2.0 + 0.25 * i as f32;
        z[0] = u;
        z[1] = v;
        z[2] = z2;
        vae.decoder.forward(&z, 1, &mut ws, &mut image)?;
        let redness = |r: usize, c: usize| {
            let at = |ch: usize| image[(ch * s + r) * s + c];
            at(0) - 0.5 * (at(1) + at(2))
        };
        let here = redness(row, col);
        let slope = last.map_or(String::from("-"), |(z_prev, r_prev)| {
            format!("{:.4}", (here - r_prev) / (z2 - z_prev))
        });
        println!(
            "{z2:6.2}   {here:+.4}          {:+.4}         {slope}",
            redness(0, 0)
        );
        last = Some((z2, here));
    }
    Ok(())
}
