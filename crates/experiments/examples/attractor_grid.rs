//! Where a low-presence belief settles on the empty scene: the visual free
//! energy `1/2 sum_pixels Pi(x) sum_colours (s - g(z))^2` of the shipped
//! decoder's image `g(u, v, z2, 0, ..., 0)` against the rendered empty
//! scene `s`, over a grid of believed positions `(u, v)` in `[-1, 1]^2`,
//! with the precision map of the reference convention
//! (`Pi = rho(x; A, focus) + rho(x; 1, centre)`, `pi_vis = 2`), for a focus
//! held at a cue, at its mirror image and absent (`A = 0`), and without
//! precision weighting. It prints each map's minimum and the gradient's
//! direction at the centre: the drift a long CTOA gives the position belief
//! (docs/findings-not-held.md, "The change that brought the endogenous
//! validity effect"). Then, along `v = 0.03` with the focus at the cue, it
//! sets that drift `-dF/du` beside the intention's pull back toward the
//! vanished cue belief (`k w_cue u`, `w_cue = softmax(0, z2)[1]`, MODEL.md
//! section 5): where they balance, `mu_dot = mu' = 0` with `e_mu = 0`, is
//! the resting place of the position belief the dynamics predict.
//!
//! `cargo run --release -p aif-experiments --example attractor_grid -- [weights] [z2] [A]`
//! (defaults `weights/vae-paper.bin`, `z2 = -1.8`, `A = 0.51`: the values at
//! the end of a CTOA of 600 steps).
use aif_decoder::{DecoderWorkspace, Par, Vae};
use aif_precision::{LogRbf, PixelGrid};
use aif_scene::{Orientation, Scene};

/// Grid points per axis.
const SIDE: usize = 41;

/// A focus of the precision map: `(amplitude, u_f, v_f)`; `None` for no
/// precision weighting at all.
type Focus = Option<(f64, f64, f64)>;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args.first().map_or("weights/vae-paper.bin", |s| s.as_str());
    let number = |i: usize, default: f64| -> Result<f64, Box<dyn std::error::Error>> {
        match args.get(i) {
            Some(s) => Ok(s
                .parse::<f64>()
                .map_err(|e| format!("argument {s:?}: {e}"))?),
            None => Ok(default),
        }
    };
    let (z2, amplitude) = (number(1, -1.8)?, number(2, 0.51)?);
    if !(0.0..=1.0).contains(&amplitude) {
        return Err(format!("amplitude {amplitude} lies outside [0, 1]").into());
    }
    let (vae, _) = Vae::load(std::path::Path::new(path))?;
    let arch = &vae.arch;
    let scene = Scene::paper();
    if arch.latent < 3 || arch.image_len() != scene.image_len() {
        return Err("the decoder's image is not the scene's 3 x 32 x 32 image".into());
    }
    let empty = scene.render_image(Orientation::new(0.0, 0.0)?)?;
    let grid = PixelGrid::paper();
    let cells = grid.cells();
    let rbf = LogRbf::default();
    // the cue of the traces in docs/findings-not-held.md and its mirror
    let cue = (-0.145, -0.32);
    let maps: [(&str, Focus); 4] = [
        ("no weighting", None),
        ("centre term only (A = 0)", Some((0.0, 0.0, 0.0))),
        ("focus at the cue", Some((amplitude, cue.0, cue.1))),
        ("focus at its mirror", Some((amplitude, -cue.0, -cue.1))),
    ];
    let precision = |focus: Focus| -> Vec<f64> {
        (0..cells)
            .map(|cell| {
                let (x, y) = grid.coords(cell);
                match focus {
                    None => 1.0,
                    Some((a, fu, fv)) => rbf.value(a, x - fu, y - fv) + rbf.value(1.0, x, y),
                }
            })
            .collect()
    };
    // every grid point's squared error per pixel (summed over colours)
    let mut ws = DecoderWorkspace::new(Par::Seq);
    let mut image = vec![0f32; arch.image_len()];
    let mut z = vec![0f32; arch.latent];
    let coord = |i: usize| -1.0 + 2.0 * i as f64 / (SIDE - 1) as f64;
    let mut errors = Vec::with_capacity(SIDE * SIDE);
    for iv in 0..SIDE {
        for iu in 0..SIDE {
            z[0] = coord(iu) as f32;
            z[1] = coord(iv) as f32;
            z[2] = z2 as f32;
            vae.decoder.forward(&z, 1, &mut ws, &mut image)?;
            let per_pixel: Vec<f64> = (0..cells)
                .map(|cell| {
                    (0..3)
                        .map(|ch| {
                            let e = f64::from(empty[ch * cells + cell] - image[ch * cells + cell]);
                            e * e
                        })
                        .sum()
                })
                .collect();
            errors.push(per_pixel);
        }
    }
    println!("{path}: latents (u, v, {z2}, 0, ...), {SIDE} x {SIDE} grid over [-1, 1]^2, amplitude {amplitude}");
    println!("map                          min at (u, v)     F min / centre / max     -grad F at the centre (u, v)");
    for (name, focus) in maps {
        let pi = precision(focus);
        let f: Vec<f64> = errors
            .iter()
            .map(|e| 0.5 * e.iter().zip(&pi).map(|(e, p)| e * p).sum::<f64>())
            .collect();
        let (best, fmin) =
            f.iter().enumerate().fold(
                (0, f64::INFINITY),
                |acc, (i, &v)| if v < acc.1 { (i, v) } else { acc },
            );
        let fmax = f.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let c = SIDE / 2;
        let at = |iu: usize, iv: usize| f[iv * SIDE + iu];
        let h = 2.0 * (coord(1) - coord(0));
        let grad = (
            -(at(c + 1, c) - at(c - 1, c)) / h,
            -(at(c, c + 1) - at(c, c - 1)) / h,
        );
        println!(
            "{name:28} ({:+.2}, {:+.2})      {fmin:.4} / {:.4} / {fmax:.4}     ({:+.4}, {:+.4})",
            coord(best % SIDE),
            coord(best / SIDE),
            at(c, c),
            grad.0,
            grad.1
        );
    }
    let at_cue = precision(Some((amplitude, cue.0, cue.1)));
    balance(&vae, (&empty, &at_cue), z2)?;
    Ok(())
}

/// The drift `-dF/du` against the intention's pull `k w_cue u` along
/// `v = 0.03`, and the first place where the pull wins.
fn balance(
    vae: &Vae<f32>,
    (empty, pi): (&[f32], &[f64]),
    z2: f64,
) -> Result<(), Box<dyn std::error::Error>> {
    let arch = &vae.arch;
    let cells = pi.len();
    let mut ws = DecoderWorkspace::new(Par::Seq);
    let mut image = vec![0f32; arch.image_len()];
    let mut z = vec![0f32; arch.latent];
    let mut free_energy = |u: f64| -> Result<f64, Box<dyn std::error::Error>> {
        z[0] = u as f32;
        z[1] = 0.03;
        z[2] = z2 as f32;
        vae.decoder.forward(&z, 1, &mut ws, &mut image)?;
        Ok((0..cells)
            .map(|cell| {
                let e2: f64 = (0..3)
                    .map(|ch| {
                        f64::from(empty[ch * cells + cell] - image[ch * cells + cell]).powi(2)
                    })
                    .sum();
                0.5 * pi[cell] * e2
            })
            .sum())
    };
    let k = aif_intentions::IntentionConfig::default().gain;
    let w_cue = z2.exp() / (1.0 + z2.exp());
    println!("along v = 0.03, focus at the cue: drift -dF/du against the pull k w_cue u (k = {k}, w_cue = {w_cue:.3})");
    let h = 0.01;
    let mut rest = None;
    for i in 0..=20 {
        let u = 0.05 * i as f64;
        let drift = -(free_energy(u + h)? - free_energy(u - h)?) / (2.0 * h);
        let pull = k * w_cue * u;
        println!("  u = {u:.2}: drift {drift:+.5}, pull {pull:.5}");
        if rest.is_none() && i > 0 && drift < pull {
            rest = Some(u);
        }
    }
    match rest {
        Some(u) => println!("the pull first exceeds the drift at u = {u:.2}"),
        None => println!("the drift exceeds the pull all the way to the edge"),
    }
    Ok(())
}
