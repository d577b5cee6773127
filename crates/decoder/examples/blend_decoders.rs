//! Interpolates two decoders of one architecture in weight space:
//! `W = (1 - t) W_base + t W_toward`, with the base model's encoder.
//!
//! `cargo run --release -p aif-decoder --example blend_decoders -- BASE TOWARD T OUT`
use aif_decoder::Vae;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() != 4 {
        return Err("usage: blend_decoders BASE TOWARD T OUT".into());
    }
    let (mut base, mut meta) = Vae::<f32>::load(Path::new(&a[0]))?;
    let (toward, _) = Vae::<f32>::load_expecting(Path::new(&a[1]), &base.arch)?;
    let t: f32 = a[2].parse()?;
    for (dst, src) in base
        .decoder
        .tensors_mut()
        .into_iter()
        .zip(toward.decoder.tensors())
    {
        for (d, s) in dst.data.iter_mut().zip(src.data) {
            *d = (1.0 - t) * *d + t * s;
        }
    }
    meta.insert(
        "command".into(),
        format!("blend_decoders {} {} {} {}", a[0], a[1], a[2], a[3]),
    );
    base.save(Path::new(&a[3]), &meta)?;
    Ok(())
}
