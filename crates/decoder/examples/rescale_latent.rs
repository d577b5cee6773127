//! Re-expresses one latent of a VAE on an affine scale
//! ([`aif_decoder::Vae::rescale_latent`]): the new decoder reads `z` as the
//! old read `gain z + offset`, and the new encoder maps its posterior back.
//!
//! `cargo run --release -p aif-decoder --example rescale_latent -- IN INDEX GAIN OFFSET OUT`
use aif_decoder::Vae;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() != 5 {
        return Err("usage: rescale_latent IN INDEX GAIN OFFSET OUT".into());
    }
    let (mut vae, mut meta) = Vae::<f32>::load(Path::new(&a[0]))?;
    vae.rescale_latent(a[1].parse()?, a[2].parse()?, a[3].parse()?)?;
    meta.insert(
        "rescaled_latent".into(),
        format!(
            "index {} gain {} offset {} (from {})",
            a[1], a[2], a[3], a[0]
        ),
    );
    vae.save(Path::new(&a[4]), &meta)?;
    Ok(())
}
