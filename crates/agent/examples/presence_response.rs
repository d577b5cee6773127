//! The decoder's detection response: how strongly a target some pixels from
//! the believed position moves the presence belief while it rests at the
//! whole-belief clip (`z2 = -1`). For each target distance `d` (px) and 8
//! directions it renders the target, sets the belief at the image centre
//! (`z = (0, 0, z2, 0, ..., 0)`, focus `A = 1` at the centre, no cue, camera
//! still, `mu' = 0`) and evaluates the reference convention's belief update
//! `mu_dot` (unclipped) of the agent's generative model: the presence drive
//! `mu_dot[z2]` and the position pull, `mu_dot[z0, z1]` along the direction
//! to the target (px per time unit). A target is found fast where the drive
//! is large and missed where it is not positive. The empty scene's drive is
//! the baseline. This is the calibration figure of docs/training.md.
//!
//! `cargo run --release -p aif-agent --example presence_response -- WEIGHTS [z2]`
use aif_agent::{generative_model, AgentConfig, NeuralDecoder};
use aif_decoder::{Par, Vae};
use aif_filtering::Beliefs;
use aif_intentions::BeliefLayout as L;
use aif_scene::{Orientation, Scene, ABSENT_POSITION};

type Error = Box<dyn std::error::Error>;

/// Directions per distance.
const DIRECTIONS: usize = 8;
/// Largest distance (px).
const MAX_PX: usize = 16;

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let weights = args
        .first()
        .ok_or("usage: presence_response WEIGHTS [z2]")?;
    let z2: f64 = match args.get(1) {
        Some(v) => v.parse()?,
        None => -1.0,
    };
    let (vae, _) = Vae::<f32>::load(std::path::Path::new(weights))?;
    let config = AgentConfig::default();
    let par = Par::rayon(0);
    let mut model = generative_model(&config, Box::new(NeuralDecoder::new(vae.decoder, par)))?;
    let rules = L::update_rules(config.convention, config.dt);
    let mut scene = Scene::paper();
    let camera = scene.camera;
    let f = camera.focal_px();
    let x = 4.0;
    // Sample 0: the empty scene; then (d, direction) pairs.
    let mut images: Vec<f64> = Vec::new();
    let mut cases: Vec<(usize, f64, f64)> = Vec::new();
    scene.set_position(0, ABSENT_POSITION)?;
    images.extend(
        scene
            .render_image(Orientation::default())?
            .iter()
            .map(|&v| v as f64),
    );
    for d in 0..=MAX_PX {
        for k in 0..DIRECTIONS {
            let a = (k as f64 + 0.5) * std::f64::consts::TAU / DIRECTIONS as f64;
            let (du, dv) = (d as f64 * a.cos(), d as f64 * a.sin());
            // Pinhole inverse at depth x (MODEL.md section 1).
            let y = -du * x / f;
            let z = 1.0 - dv * x / f;
            scene.set_position(0, [x, y, z])?;
            let image = scene.render_image(Orientation::default())?;
            images.extend(image.iter().map(|&v| v as f64));
            cases.push((d, a.cos(), a.sin()));
        }
    }
    let n = cases.len() + 1;
    let mut beliefs = Beliefs::zeros(n, 2, L::DIM)?;
    for b in 0..n {
        let mu = beliefs.order_mut(b, 0);
        mu[L::Z_PRESENCE] = z2;
        mu[L::FOCUS_AMPLITUDE] = 1.0;
    }
    let cue = vec![0.0; 3 * n];
    let prop = vec![0.0; 2 * n];
    let senses: [&[f64]; 3] = [&cue, &prop, &images];
    let mut update = beliefs.clone();
    model.begin_step(&beliefs)?;
    model.belief_update(&beliefs, &senses, &rules, &mut update)?;
    let drive = |b: usize| update.order(b, 0)[L::Z_PRESENCE];
    println!("weights {weights}, z2 = {z2}");
    println!("empty scene: presence drive {:+.5}", drive(0));
    println!("d_px  presence_drive(mean, min, max)  position_pull_px(mean)");
    for d in 0..=MAX_PX {
        let rows: Vec<(f64, f64)> = cases
            .iter()
            .enumerate()
            .filter(|(_, c)| c.0 == d)
            .map(|(i, &(_, ux, uy))| {
                let u = update.order(i + 1, 0);
                let pull = 16.0 * (u[L::Z_U] * ux + u[L::Z_V] * uy);
                (drive(i + 1), pull)
            })
            .collect();
        let mean =
            |v: &dyn Fn(&(f64, f64)) -> f64| rows.iter().map(v).sum::<f64>() / rows.len() as f64;
        let lo = rows.iter().map(|r| r.0).fold(f64::INFINITY, f64::min);
        let hi = rows.iter().map(|r| r.0).fold(f64::NEG_INFINITY, f64::max);
        println!(
            "{d:4}  {:+.5} ({:+.5}, {:+.5})  {:+.4}",
            mean(&|r| r.0),
            lo,
            hi,
            mean(&|r| r.1)
        );
    }
    Ok(())
}
