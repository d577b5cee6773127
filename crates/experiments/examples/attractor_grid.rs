//! Where a low-presence belief settles on the empty scene: the visual free
//! energy `1/2 sum_pixels Pi(x) sum_colours (s - g(z))^2` of the shipped
//! decoder's image `g(u, v, z2, 0, ..., 0)` against the rendered empty
//! scene `s`, over a grid of believed positions `(u, v)` in `[-1, 1]^2`,
//! with the agent's precision map of the reference convention
//! (`Pi = (pi_vis / 2) [rho(x; A, focus) + rho(x; 1, centre)]`, `pi_vis =
//! 2`, built by `aif_precision::VisualPrecisionConfig`), for a focus
//! held at a cue, at its mirror image and absent (`A = 0`), and without
//! precision weighting. It prints each map's minimum and the gradient's
//! direction at the centre: the drift a long CTOA gives the position belief
//! (docs/findings-not-held.md, "The change that brought the endogenous
//! validity effect"). Then, along `v = 0.03` with the focus at the cue, it
//! sets that drift `-dF/du` beside the intention's pull back toward the
//! vanished cue belief (`k (h(z0) - z0)` of the attend-red intention with a
//! zero cue belief, i.e. `-k w_cue u`, `w_cue = softmax(0, z2)[1]`, MODEL.md
//! section 5): where they balance, `mu_dot = mu' = 0` with `e_mu = 0`, is
//! the resting place of the position belief the dynamics predict.
//!
//! `cargo run --release -p aif-experiments --example attractor_grid -- [weights] [z2] [A]`
//! (defaults `weights/vae-paper.bin`, `z2 = -1.8`, `A = 0.51`: the values at
//! the end of a CTOA of 600 steps).
use aif_decoder::{DecoderWorkspace, Par, Vae};
use aif_filtering::{Convention, Precision};
use aif_intentions::{AttendRedTarget, BeliefLayout as L, Intention, IntentionConfig};
use aif_precision::{FocusIndices, PixelGrid, PrecisionField, VisualPrecisionConfig};
use aif_scene::{Orientation, Scene};

/// Grid points per axis.
const SIDE: usize = 41;

/// A precision map to weight the squared errors by.
#[derive(Clone, Copy)]
enum Map {
    /// No precision weighting at all.
    Unweighted,
    /// The salience term `rho(x; 1, centre)` alone (no focus).
    CentreOnly,
    /// The whole visual precision with the focus `(A, u_f, v_f)`.
    Focus(f64, f64, f64),
}

type Error = Box<dyn std::error::Error>;

/// The decoder's image at a believed position against the empty scene.
struct Probe {
    vae: Vae<f32>,
    empty: Vec<f32>,
    z2: f32,
    ws: DecoderWorkspace<f32>,
    image: Vec<f32>,
    z: Vec<f32>,
}

impl Probe {
    /// Per pixel, the squared error summed over the colours, for latents
    /// `(u, v, z2, 0, ...)`.
    fn squared_errors(&mut self, u: f64, v: f64) -> Result<Vec<f64>, Error> {
        self.z[0] = u as f32;
        self.z[1] = v as f32;
        self.z[2] = self.z2;
        self.vae
            .decoder
            .forward(&self.z, 1, &mut self.ws, &mut self.image)?;
        let cells = self.image.len() / 3;
        Ok((0..cells)
            .map(|cell| {
                (0..3)
                    .map(|ch| {
                        f64::from(self.empty[ch * cells + cell] - self.image[ch * cells + cell])
                            .powi(2)
                    })
                    .sum()
            })
            .collect())
    }

    /// `F` at `(u, v)` (see [`weighted`]).
    fn free_energy(&mut self, u: f64, v: f64, pi: &[f64]) -> Result<f64, Error> {
        Ok(weighted(&self.squared_errors(u, v)?, pi))
    }
}

/// `F = 1/2 sum_pixels Pi e^2` from per-pixel squared errors.
fn weighted(e2: &[f64], pi: &[f64]) -> f64 {
    0.5 * e2.iter().zip(pi).map(|(e, p)| e * p).sum::<f64>()
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args.first().map_or("weights/vae-paper.bin", |s| s.as_str());
    let number = |i: usize, default: f64| -> Result<f64, Error> {
        match args.get(i) {
            Some(s) => Ok(s
                .parse::<f64>()
                .map_err(|e| format!("argument {s:?}: {e}"))?),
            None => Ok(default),
        }
    };
    let (z2, amplitude) = (number(1, -1.8)?, number(2, 0.51)?);
    if !(amplitude > 0.0 && amplitude <= 1.0) {
        return Err(format!("amplitude {amplitude} lies outside (0, 1]").into());
    }
    let (vae, _) = Vae::load(std::path::Path::new(path))?;
    let scene = Scene::paper();
    if vae.arch.latent < 3 || vae.arch.image_len() != scene.image_len() {
        return Err("the decoder's image is not the scene's 3 x 32 x 32 image".into());
    }
    let mut probe = Probe {
        empty: scene.render_image(Orientation::new(0.0, 0.0)?)?,
        z2: z2 as f32,
        ws: DecoderWorkspace::new(Par::Seq),
        image: vec![0f32; vae.arch.image_len()],
        z: vec![0f32; vae.arch.latent],
        vae,
    };
    // the agent's own visual precision of the reference convention
    // (`(pi_vis / 2) [rho(x; A, focus) + rho(x; 1, centre)]`, floored),
    // read from a belief holding only the focus
    let focus_entries = FocusIndices {
        amplitude: L::FOCUS_AMPLITUDE,
        u: L::FOCUS_U,
        v: L::FOCUS_V,
    };
    let visual = VisualPrecisionConfig::default().build(
        Convention::Reference,
        PixelGrid::paper(),
        focus_entries,
    )?;
    let salience =
        VisualPrecisionConfig::default().salience(Convention::Reference, PixelGrid::paper())?;
    let sense: Vec<f64> = probe.empty.iter().map(|&v| f64::from(v)).collect();
    // the cue of the traces in docs/findings-not-held.md and its mirror
    let cue = (-0.145, -0.32);
    let maps = [
        ("no weighting", Map::Unweighted),
        ("centre term only (A = 0)", Map::CentreOnly),
        ("focus at the cue", Map::Focus(amplitude, cue.0, cue.1)),
        ("focus at its mirror", Map::Focus(amplitude, -cue.0, -cue.1)),
    ];
    let mu = [0.0; L::DIM];
    let precision = |map: Map| -> Result<Vec<f64>, Error> {
        let mut pi = vec![0.0; visual.cells()];
        match map {
            Map::Unweighted => pi.fill(1.0),
            Map::CentreOnly => salience.add_values(&mu, &sense, &mut pi)?,
            Map::Focus(a, fu, fv) => {
                let mut mu = mu;
                mu[L::FOCUS_AMPLITUDE] = a;
                mu[L::FOCUS_U] = fu;
                mu[L::FOCUS_V] = fv;
                visual.evaluate(&mu, &sense, &mut pi)?;
            }
        }
        Ok(pi)
    };
    // every grid point's squared errors, weighted below by each map
    let coord = |i: usize| -1.0 + 2.0 * i as f64 / (SIDE - 1) as f64;
    let mut errors = Vec::with_capacity(SIDE * SIDE);
    for iv in 0..SIDE {
        for iu in 0..SIDE {
            errors.push(probe.squared_errors(coord(iu), coord(iv))?);
        }
    }
    println!("{path}: latents (u, v, {z2}, 0, ...), {SIDE} x {SIDE} grid over [-1, 1]^2, amplitude {amplitude}");
    println!("map                          min at (u, v)     F min / centre / max     -grad F at the centre (u, v)");
    for (name, map) in maps {
        let pi = precision(map)?;
        let f: Vec<f64> = errors.iter().map(|e2| weighted(e2, &pi)).collect();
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
    let at_cue = precision(Map::Focus(amplitude, cue.0, cue.1))?;
    balance(&mut probe, &at_cue, z2)
}

/// The drift `-dF/du` against the intention's pull along `v = 0.03`, and
/// the first place where the pull wins.
fn balance(probe: &mut Probe, pi: &[f64], z2: f64) -> Result<(), Error> {
    let config = IntentionConfig::default();
    let intention = AttendRedTarget::new(config.attend_red);
    let v = 0.03;
    // `f = k (h - mu)` on z0 with the cue belief and strength at zero
    let pull = |u: f64| {
        let mut mu = [0.0; L::DIM];
        mu[L::Z_U] = u;
        mu[L::Z_V] = v;
        mu[L::Z_PRESENCE] = z2;
        let mut h = [0.0; L::DIM];
        intention.target(&mu, &mut h);
        config.gain * (h[L::Z_U] - u)
    };
    println!("along v = {v}, focus at the cue: drift -dF/du against the intention's pull k (h - z0) (k = {})", config.gain);
    let h = 0.01;
    let mut rest = None;
    for i in 0..=20 {
        let u = 0.05 * i as f64;
        let drift =
            -(probe.free_energy(u + h, v, pi)? - probe.free_energy(u - h, v, pi)?) / (2.0 * h);
        let back = 0.0 - pull(u);
        println!("  u = {u:.2}: drift {drift:+.5}, pull back {back:.5}");
        if rest.is_none() && i > 0 && drift < back {
            rest = Some(u);
        }
    }
    match rest {
        Some(u) => println!("the pull first exceeds the drift at u = {u:.2}"),
        None => println!("the drift exceeds the pull all the way to the edge"),
    }
    Ok(())
}
