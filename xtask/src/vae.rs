//! `train-vae` and `eval-vae`: the visual generative model on renders of the scene.

use crate::progress::{hms, Progress};
use aif_decoder::train::{TrainConfig, Trainer};
use aif_decoder::{Architecture, DecoderWorkspace, EncoderWorkspace, Par, Vae};
use aif_experiments::protocol::mix_seed;
use aif_precision::{PixelGrid, RedRegionCentroid, SalienceLocator, REDNESS_THRESHOLD};
use aif_scene::{SamplingConfig, TrainingSampler, LABEL_LEN};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

const IMAGE_LEN: usize = 3 * 32 * 32;
const RENDER_CHUNK: usize = 512;
/// Seed stream of the evaluation renders: never used for training data
/// (training streams are `mix_seed(seed, chunk)` of the training seed).
pub const EVAL_SEED: u64 = 0xE7A1_5EED_0000_0001;

/// The architectures shipped in `weights/`, by name (see [`architecture`]).
pub const SHIPPED: [&str; 3] = ["paper", "quarter", "eighth"];

/// The shipped weights file of architecture `name`: `weights/vae-<name>.bin`.
pub fn shipped_weights(name: &str) -> String {
    format!("weights/vae-{name}.bin")
}

/// The network of architecture `name` (one of [`SHIPPED`]).
pub fn architecture(name: &str) -> Result<Architecture, String> {
    match name {
        "paper" => Ok(Architecture::paper()),
        "quarter" => Architecture::new(vec![8, 16, 32, 64, 128], 64, 8).map_err(|e| e.to_string()),
        "eighth" => Architecture::new(vec![4, 8, 16, 32, 64], 64, 8).map_err(|e| e.to_string()),
        other => Err(format!(
            "unknown architecture '{other}' (expected paper, quarter or eighth)"
        )),
    }
}

/// Renders `n` labelled images with the sampler, in parallel chunks whose
/// seeds depend only on (seed, chunk): the same data whatever the threads.
pub fn render_dataset(
    n: usize,
    seed: u64,
    config: SamplingConfig,
) -> Result<(Vec<f32>, Vec<f32>), String> {
    let mut images = vec![0.0f32; n * IMAGE_LEN];
    let mut labels = vec![0.0f32; n * LABEL_LEN];
    images
        .par_chunks_mut(RENDER_CHUNK * IMAGE_LEN)
        .zip(labels.par_chunks_mut(RENDER_CHUNK * LABEL_LEN))
        .enumerate()
        .try_for_each(|(k, (img, lab))| -> Result<(), String> {
            let mut sampler = TrainingSampler::new(config, mix_seed(seed, k as u64))
                .map_err(|e| e.to_string())?;
            for (i, chunk) in img.chunks_exact_mut(IMAGE_LEN).enumerate() {
                let info = sampler.next_into(chunk).map_err(|e| e.to_string())?;
                lab[i * LABEL_LEN..(i + 1) * LABEL_LEN].copy_from_slice(&info.label);
            }
            Ok(())
        })?;
    Ok((images, labels))
}

/// Options of `cargo xtask train-vae`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Width: paper (default), quarter or eighth (a quarter or an eighth of the channel widths); with --init-from, that file's
    #[arg(long, value_name = "NAME", value_parser = clap::builder::PossibleValuesParser::new(SHIPPED))]
    pub arch: Option<String>,
    /// Training images rendered
    #[arg(long, value_name = "N", default_value_t = 240_000, value_parser = crate::args::positive_usize())]
    pub images: usize,
    /// Epochs over them
    #[arg(long, value_name = "N", default_value_t = 5, value_parser = crate::args::positive_u64())]
    pub epochs: u64,
    /// Images per optimiser step
    #[arg(long, value_name = "N", default_value_t = 256, value_parser = crate::args::positive_usize())]
    pub batch: usize,
    /// Seed of data, initialisation and noise
    #[arg(long, value_name = "S", default_value_t = 0)]
    pub seed: u64,
    /// project (made the shipped paper-width model), conditional, reference (MODEL.md section 7), finetune (with --init-from: continue both networks, no blur or KL warm-up) or encoder-finetune (the same with the decoder held fixed); see docs/training.md
    #[arg(long, value_name = "NAME", default_value = "project", value_parser = clap::builder::PossibleValuesParser::new(RECIPES))]
    pub recipe: String,
    /// Start from this trained weights file (fresh optimiser) instead of a random initialisation; its architecture is used
    #[arg(long, value_name = "FILE")]
    pub init_from: Option<PathBuf>,
    /// Presence label of the faintest sphere (default -0.6; -1 closes the gap to the absent label)
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    pub faint_floor: Option<f64>,
    /// Blur (px) of the faintest sphere, scaled by 1 - opacity (default 0)
    #[arg(long, value_name = "PX", allow_negative_numbers = true)]
    pub faint_blur: Option<f64>,
    /// Label absent images with presence U(-1, this) (default -1: exactly -1)
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    pub absent_presence_max: Option<f64>,
    /// Weights file (default `weights/vae-<arch>.bin`)
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Checkpoint file (default `target/train-vae/<arch>.ckpt`)
    #[arg(long, value_name = "FILE")]
    pub checkpoint: Option<PathBuf>,
    /// Optimiser steps between checkpoints
    #[arg(long, value_name = "N", default_value_t = 100, value_parser = crate::args::positive_u64())]
    pub checkpoint_every: u64,
    /// Report directory (default `docs/training/<arch>`)
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Continue from the checkpoint
    #[arg(long)]
    pub resume: bool,
}

/// The names `train-vae --recipe` takes.
pub const RECIPES: [&str; 5] = [
    "project",
    "conditional",
    "reference",
    "finetune",
    "encoder-finetune",
];

/// The project's training recipe (documented in docs/training.md).
pub fn project_recipe(latent: usize, total_steps: u64) -> TrainConfig {
    let mut c = TrainConfig::recommended(latent);
    c.blur_anneal_steps = (total_steps / 3).max(1);
    c.kl_warmup_steps = (total_steps / 10).max(1);
    c.warmup_steps = c.warmup_steps.min((total_steps / 10).max(1));
    c.recon_var = 0.1;
    c
}

/// Fine-tuning the encoder of a trained model with its decoder held fixed,
/// so that what the agent predicts does not change: the project recipe's
/// loss without blur or KL warm-up, position priors tightened to 0.025
/// (four times the KL weight pulling `(z0, z1)` to the labels), and a short
/// warm-up to 3e-4 followed by a linear decay to 2% of it at the last step.
pub fn encoder_finetune_recipe(latent: usize, total_steps: u64) -> TrainConfig {
    let mut c = finetune_recipe(latent, total_steps);
    c.freeze_decoder = true;
    for s in c.prior_std.iter_mut().take(2) {
        *s = 0.025;
    }
    c
}

/// Continuing a trained model, encoder and decoder, on new data (e.g. other
/// sampler settings): the project recipe's loss without blur or KL warm-up
/// (both are for a network that starts from random weights, and they set a
/// trained one back), and a short warm-up to 3e-4 followed by a linear
/// decay to 2% of it at the last step.
pub fn finetune_recipe(latent: usize, total_steps: u64) -> TrainConfig {
    let mut c = project_recipe(latent, total_steps);
    c.blur_sigma_px = 0.0;
    c.kl_warmup_steps = 0;
    c.lr = 3e-4;
    c.warmup_steps = 200.min((total_steps / 10).max(1));
    c.lr_decay_end_step = total_steps;
    c.lr_final_factor = 0.02;
    c
}

/// The project recipe with the decoder trained on prior samples around the
/// labels in every latent: a conditional generator of the image given
/// position and presence (z3..z7 are noise it learns to ignore), and the
/// encoder trained by its KL to the labels alone (a regression). The
/// decoder's sphere then strengthens smoothly with `z2` (docs/training.md).
pub fn conditional_recipe(latent: usize, total_steps: u64) -> TrainConfig {
    let mut c = project_recipe(latent, total_steps);
    c.free_latents_as_noise_from = Some(0);
    c
}

#[derive(Serialize)]
struct LossRow {
    step: u64,
    epoch: u64,
    loss: f64,
    recon: f64,
    kl: f64,
    lr: f64,
    beta: f64,
    blur_px: f64,
}

fn write_csv(path: &Path, rows: &[LossRow]) -> Result<(), String> {
    let mut s = String::from("step,epoch,loss,recon,kl,lr,beta,blur_px\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{:.6},{:.6},{:.6},{:.3e},{:.4},{:.3}\n",
            r.step, r.epoch, r.loss, r.recon, r.kl, r.lr, r.beta, r.blur_px
        ));
    }
    std::fs::write(path, s).map_err(|e| format!("could not write {}: {e}", path.display()))
}

fn read_csv(path: &Path, before_step: u64) -> Vec<LossRow> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<f64> = l.split(',').filter_map(|x| x.parse().ok()).collect();
            (f.len() == 8 && (f[0] as u64) < before_step).then(|| LossRow {
                step: f[0] as u64,
                epoch: f[1] as u64,
                loss: f[2],
                recon: f[3],
                kl: f[4],
                lr: f[5],
                beta: f[6],
                blur_px: f[7],
            })
        })
        .collect()
}

/// `cargo xtask train-vae`; `given` is the options as typed, recorded in
/// the weights and the report.
pub fn train(args: &TrainArgs, given: &[String]) -> Result<(), String> {
    let base = match &args.init_from {
        Some(path) => Some(Vae::<f32>::load(path).map_err(|e| format!("--init-from: {e}"))?),
        None => None,
    };
    let arch_name = match (&base, args.arch.as_deref()) {
        (Some((vae, meta)), given) => {
            let name = meta.get("arch").cloned().unwrap_or_else(|| "custom".into());
            if let Some(g) = given {
                if architecture(g)? != vae.arch {
                    return Err(format!(
                        "--arch {g} differs from the architecture of --init-from ({})",
                        vae.arch
                    ));
                }
            }
            given.map_or(name, str::to_string)
        }
        (None, given) => given.unwrap_or("paper").to_string(),
    };
    let arch = match &base {
        Some((vae, _)) => vae.arch.clone(),
        None => architecture(&arch_name)?,
    };
    let (n, epochs, batch, seed, every) = (
        args.images,
        args.epochs,
        args.batch,
        args.seed,
        args.checkpoint_every,
    );
    crate::memory::check_fits(
        crate::memory::images_bytes(n),
        &format!("rendering {n} training images"),
    )?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("weights/vae-{arch_name}.bin")));
    let ckpt = args
        .checkpoint
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("target/train-vae/{arch_name}.ckpt")));
    let report = args
        .report
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("docs/training/{arch_name}")));
    crate::args::file_paths(&[("--out", &out), ("--checkpoint", &ckpt)])?;
    for dir in [ckpt.parent(), out.parent(), Some(report.as_path())]
        .into_iter()
        .flatten()
    {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("could not create {}: {e}", dir.display()))?;
    }
    let steps_per_epoch = n.div_ceil(batch) as u64;
    let total_steps = epochs * steps_per_epoch;
    let recipe = args.recipe.as_str();
    let mut config = match recipe {
        "conditional" => conditional_recipe(arch.latent, total_steps),
        "project" => project_recipe(arch.latent, total_steps),
        "reference" => TrainConfig::reference(arch.latent),
        "encoder-finetune" => encoder_finetune_recipe(arch.latent, total_steps),
        "finetune" => finetune_recipe(arch.latent, total_steps),
        other => {
            return Err(format!(
                "unknown recipe '{other}' (expected project, conditional, reference, finetune or encoder-finetune)"
            ))
        }
    };
    if matches!(recipe, "encoder-finetune" | "finetune") && base.is_none() {
        return Err(format!(
            "--recipe {recipe} needs --init-from <trained weights>"
        ));
    }
    config.batch_size = batch;
    config.seed = seed;
    let par = Par::rayon(rayon::current_num_threads());
    let command = format!("cargo xtask train-vae {}", given.join(" "));
    let mut meta = aif_decoder::weights::Metadata::new();
    meta.insert("command".into(), command.clone());
    meta.insert("recipe".into(), recipe.into());
    meta.insert("training_images".into(), n.to_string());
    if let (Some((_, base_meta)), Some(path)) = (&base, &args.init_from) {
        meta.insert("initialised_from".into(), path.display().to_string());
        for key in ["command", "images_seen"] {
            if let Some(v) = base_meta.get(key) {
                meta.insert(format!("initialised_from_{key}"), v.clone());
            }
        }
    }
    let mut trainer = if args.resume {
        let (t, _) = Trainer::load_checkpoint(&ckpt, par)
            .map_err(|e| format!("could not resume from {}: {e}", ckpt.display()))?;
        if t.vae.arch != arch {
            return Err(format!(
                "checkpoint {} holds another architecture ({})",
                ckpt.display(),
                t.vae.arch
            ));
        }
        eprintln!("resuming at step {} of {total_steps}", t.state.step);
        t
    } else if let Some((vae, _)) = base {
        Trainer::from_vae(vae, config, par).map_err(|e| e.to_string())?
    } else {
        Trainer::new(&arch, config, par).map_err(|e| e.to_string())?
    };
    let defaults = SamplingConfig::default();
    let sampling = SamplingConfig {
        faint_floor: args.faint_floor.unwrap_or(defaults.faint_floor),
        faint_blur_px: args.faint_blur.unwrap_or(defaults.faint_blur_px),
        absent_presence_max: args
            .absent_presence_max
            .unwrap_or(defaults.absent_presence_max),
        ..defaults
    };
    sampling
        .validate()
        .map_err(|e| format!("--faint-floor: {e}"))?;
    // The report directory records what made it.
    let record = serde_json::json!({
        "command": command,
        "recipe": recipe,
        "images": n,
        "epochs": epochs,
        "seed": seed,
        "train_config": &trainer.config,
        "sampling": sampling,
    });
    std::fs::write(
        report.join("training-config.json"),
        serde_json::to_string_pretty(&record).map_err(|e| e.to_string())?,
    )
    .map_err(|e| format!("could not write {}: {e}", report.display()))?;
    let t_render = std::time::Instant::now();
    eprintln!("rendering {n} training images ...");
    let (images, labels) = render_dataset(n, seed, sampling)?;
    eprintln!("rendered in {:.1} s", t_render.elapsed().as_secs_f64());
    let csv = report.join("losses.csv");
    let mut rows = read_csv(&csv, trainer.state.step);
    let mut progress = Progress::new(
        "train-vae",
        total_steps * batch as u64,
        trainer.state.step * batch as u64,
    );
    let (mut img, mut lab) = (
        vec![0.0f32; batch * IMAGE_LEN],
        vec![0.0f32; batch * LABEL_LEN],
    );
    let mut order: Vec<usize> = Vec::new();
    let mut order_epoch = u64::MAX;
    let mut epoch_sum = (0.0, 0.0, 0.0, 0usize);
    while trainer.state.step < total_steps {
        let step = trainer.state.step;
        let epoch = step / steps_per_epoch;
        if epoch != order_epoch {
            order = (0..n).collect();
            shuffle(&mut order, mix_seed(seed ^ 0x0DE5, epoch));
            order_epoch = epoch;
            epoch_sum = (0.0, 0.0, 0.0, 0);
        }
        let within = (step % steps_per_epoch) as usize;
        let idx = &order[within * batch..((within + 1) * batch).min(n)];
        let k = idx.len();
        for (j, &i) in idx.iter().enumerate() {
            img[j * IMAGE_LEN..(j + 1) * IMAGE_LEN]
                .copy_from_slice(&images[i * IMAGE_LEN..(i + 1) * IMAGE_LEN]);
            lab[j * LABEL_LEN..(j + 1) * LABEL_LEN]
                .copy_from_slice(&labels[i * LABEL_LEN..(i + 1) * LABEL_LEN]);
        }
        let c = trainer.config.clone();
        let parts = trainer
            .step(&img[..k * IMAGE_LEN], &lab[..k * LABEL_LEN])
            .map_err(|e| format!("training step {step}: {e}"))?;
        rows.push(LossRow {
            step,
            epoch: epoch + 1,
            loss: parts.loss,
            recon: parts.recon,
            kl: parts.kl,
            lr: c.lr_at(step),
            beta: c.beta_at(step),
            blur_px: c.blur_at(step),
        });
        epoch_sum = (
            epoch_sum.0 + parts.loss,
            epoch_sum.1 + parts.recon,
            epoch_sum.2 + parts.kl,
            epoch_sum.3 + 1,
        );
        progress.update(
            trainer.state.step * batch as u64,
            &format!(
                "epoch {} loss {:.2} (recon {:.2} kl {:.2})",
                epoch + 1,
                parts.loss,
                parts.recon,
                parts.kl
            ),
        );
        let epoch_end = trainer.state.step % steps_per_epoch == 0;
        if trainer.state.step % every == 0 || epoch_end || trainer.state.step == total_steps {
            trainer
                .save_checkpoint(&ckpt, &meta)
                .map_err(|e| e.to_string())?;
            write_csv(&csv, &rows)?;
        }
        if epoch_end {
            let m = epoch_sum.3.max(1) as f64;
            progress.println(&format!(
                "epoch {} done: mean loss {:.3} recon {:.3} kl {:.3} ({} elapsed)",
                epoch + 1,
                epoch_sum.0 / m,
                epoch_sum.1 / m,
                epoch_sum.2 / m,
                hms(progress.elapsed_s())
            ));
        }
    }
    progress.finish(total_steps * batch as u64, "done");
    let mut wmeta = trainer.metadata(&meta);
    wmeta.insert("arch".into(), arch_name.clone());
    trainer.vae.save(&out, &wmeta).map_err(|e| e.to_string())?;
    eprintln!(
        "wrote {} ({} images seen)",
        out.display(),
        trainer.state.images_seen
    );
    let eval = evaluate(&trainer.vae, 2000, EVAL_SEED)?;
    let text = serde_json::to_string_pretty(&eval).map_err(|e| e.to_string())?;
    std::fs::write(report.join("eval.json"), &text).map_err(|e| e.to_string())?;
    println!("{text}");
    let all_rows = read_csv(&csv, u64::MAX);
    write_loss_chart(&all_rows, &report.join("losses"))?;
    for p in write_figures(&trainer.vae, &report)? {
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

/// Loss curves (total, reconstruction, KL; per step, smoothed over 50 steps)
/// as `stem.png` / `stem.svg`.
fn write_loss_chart(rows: &[LossRow], stem: &Path) -> Result<(), String> {
    use aif_experiments::figures::{write_line_chart, Dash, LineChart, Series, PALETTE};
    let smooth = |f: &dyn Fn(&LossRow) -> f64| -> Vec<(f64, f64)> {
        let w = 50usize;
        let v: Vec<f64> = rows.iter().map(f).collect();
        (0..v.len())
            .step_by(10)
            .map(|i| {
                let lo = i.saturating_sub(w / 2);
                let hi = (i + w / 2).min(v.len());
                let m = v[lo..hi].iter().sum::<f64>() / (hi - lo).max(1) as f64;
                (rows[i].step as f64, m.max(1e-9).log10())
            })
            .collect()
    };
    let series = |label: &str, k: usize, f: &dyn Fn(&LossRow) -> f64| Series {
        label: label.into(),
        points: smooth(f),
        colour: PALETTE[k % PALETTE.len()],
        dash: Dash::Solid,
        width: 2,
    };
    let chart = LineChart {
        title: "VAE training losses (per image, 50-step moving mean)".into(),
        x_label: "optimiser step".into(),
        y_label: "log10 loss".into(),
        series: vec![
            series("total", 0, &|r| r.loss),
            series("reconstruction", 1, &|r| r.recon),
            series("KL", 2, &|r| r.kl),
        ],
        vlines: vec![],
    };
    write_line_chart(&chart, stem).map_err(|e| e.to_string())
}

fn shuffle(v: &mut [usize], seed: u64) {
    let mut s = seed;
    for i in (1..v.len()).rev() {
        s = mix_seed(s, i as u64);
        let j = (s % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

/// The figures of `eval-vae` (the field names are the keys of its JSON
/// output).
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// Median encoder position error, px (present images).
    pub median_px: f64,
    /// 95th percentile of the same.
    pub p95_px: f64,
    /// Fraction of images whose sign of the encoder's z2 matches presence.
    pub presence_accuracy: f64,
    /// Mean squared error of decode(encode mean) against the image.
    pub recon_mse: f64,
    /// `median_px` on the training distribution (with faint spheres).
    pub training_distribution_median_px: f64,
    /// `p95_px` on the training distribution.
    pub training_distribution_p95_px: f64,
    /// `presence_accuracy` on the training distribution (faint spheres
    /// near opacity 1/2 have labels near 0, so their sign is ambiguous).
    pub training_distribution_presence_accuracy: f64,
    /// Median distance between (u, v) and the red centroid of decode(u, v,
    /// +1, 0...), px, over the grid points whose decode shows red (`None`,
    /// `null` in JSON, when none does).
    pub decoder_median_px: Option<f64>,
    /// Largest of the same.
    pub decoder_max_px: Option<f64>,
    /// Grid points (of [`DECODER_GRID_POINTS`]) whose decode shows no red at
    /// all: a decoder that ignores its position latents, or draws no sphere.
    pub decoder_unplaced: usize,
    /// Every value of decode(u, v, -1, 0...) within 0.05 of 0.8, over the grid.
    pub absent_is_empty: bool,
    /// Red mass at fixed (u, v) non-decreasing as z2 goes from -1 to 1.
    pub presence_monotone: bool,
    /// Largest |value - 0.8| of the absent decodes.
    pub absent_max_deviation: f64,
    /// Median over the grid of each absent decode's largest deviation.
    pub absent_median_deviation: f64,
    /// Grid point (u, v) of the largest absent deviation.
    pub absent_worst_at: [f64; 2],
    /// Images evaluated.
    pub images: usize,
    /// Where the decoder's gradient moves a belief that is off a visible
    /// sphere, at several presence beliefs (see [`position_pull`]).
    pub position_pull: Vec<PresencePull>,
}

/// The direction of the belief update `-dF/dz` with
/// `F = 1/2 |s - decoder(z)|^2` (uniform precision) for an image `s` with a
/// visible sphere at `t` and a belief `z = (t + d (cos a, sin a), z2, 0,
/// ..., 0)` in four diagonal directions `a`: the agent's detection and
/// localisation signal at that presence belief, before any precision or
/// clipping.
#[derive(Clone, Debug, Serialize)]
pub struct PresencePull {
    /// Distance `d` of the belief from the sphere (normalized units; 1 = 16 px).
    pub distance: f64,
    /// The presence belief `z2`.
    pub presence: f64,
    /// Fraction of cases whose `(z0, z1)` update points toward the sphere
    /// (positive cosine with `t - z`).
    pub toward_sphere: f64,
    /// Mean of that cosine.
    pub mean_cosine: f64,
    /// Fraction of cases whose `z2` update is positive (presence rises).
    pub presence_rises: f64,
    /// Cases evaluated.
    pub cases: usize,
}

/// Seed of the sphere renders of [`position_pull`].
const PULL_SEED: u64 = 0x9011;

/// The belief update `-dF/dz` in `(z0, z1, z2)`, `F = 1/2 |s - g(z)|^2`,
/// for beliefs `(z0, z1, z2, 0, ..., 0)` against the images `image_of[j]`
/// of `images`: one decoder forward and one VJP per chunk of 256.
fn belief_moves(
    vae: &Vae<f32>,
    images: &[f32],
    image_of: &[usize],
    beliefs: &[([f32; 2], f32)],
    dws: &mut DecoderWorkspace<f32>,
) -> Result<Vec<[f64; 3]>, String> {
    let err = |e: aif_decoder::Error| e.to_string();
    let l = vae.arch.latent;
    let mut moves = Vec::with_capacity(beliefs.len());
    for (chunk, imgs) in beliefs.chunks(256).zip(image_of.chunks(256)) {
        let k = chunk.len();
        let mut z = vec![0.0f32; k * l];
        for (j, &(zp, presence)) in chunk.iter().enumerate() {
            z[j * l] = zp[0];
            z[j * l + 1] = zp[1];
            z[j * l + 2] = presence;
        }
        let mut g = vec![0.0f32; k * IMAGE_LEN];
        vae.decoder.forward(&z, k, dws, &mut g).map_err(err)?;
        for (gj, &i) in g.chunks_exact_mut(IMAGE_LEN).zip(imgs) {
            let s = &images[i * IMAGE_LEN..(i + 1) * IMAGE_LEN];
            for (gv, &sv) in gj.iter_mut().zip(s) {
                *gv -= sv; // dF/dg = g - s
            }
        }
        let mut grad = vec![0.0f32; k * l];
        vae.decoder.vjp_input(dws, &g, &mut grad).map_err(err)?;
        moves.extend(
            grad.chunks_exact(l)
                .map(|d| [-d[0] as f64, -d[1] as f64, -d[2] as f64]),
        );
    }
    Ok(moves)
}

/// [`PresencePull`] at distances 0.2, 0.4, 0.6 and `z2` = -1.2, -0.8,
/// -0.4, 0, 0.4, over `n` renders.
pub fn position_pull(vae: &Vae<f32>, n: usize, par: Par) -> Result<Vec<PresencePull>, String> {
    let (images, labels) = render_dataset(n, PULL_SEED, SamplingConfig::scene_renders())?;
    let present: Vec<usize> = (0..n)
        .filter(|&i| labels[i * LABEL_LEN + 2] > 0.0)
        .collect();
    let dirs = [(1.0f32, 1.0f32), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)];
    let mut dws = DecoderWorkspace::new(par);
    let mut rows = Vec::new();
    for (distance, presence) in [0.2f32, 0.4, 0.6]
        .into_iter()
        .flat_map(|d| [-1.2f32, -0.8, -0.4, 0.0, 0.4].map(|p| (d, p)))
    {
        let step = distance / std::f32::consts::SQRT_2;
        // One case per (image, direction): belief latents, the image, the target.
        let cases: Vec<(usize, [f32; 2], [f32; 2])> = present
            .iter()
            .flat_map(|&i| {
                let t = [labels[i * LABEL_LEN], labels[i * LABEL_LEN + 1]];
                dirs.iter().map(move |&(dx, dy)| {
                    let z = [
                        (t[0] + step * dx).clamp(-0.9, 0.9),
                        (t[1] + step * dy).clamp(-0.9, 0.9),
                    ];
                    (i, t, z)
                })
            })
            .collect();
        let beliefs: Vec<([f32; 2], f32)> = cases.iter().map(|&(_, _, z)| (z, presence)).collect();
        let image_of: Vec<usize> = cases.iter().map(|&(i, _, _)| i).collect();
        let moves = belief_moves(vae, &images, &image_of, &beliefs, &mut dws)?;
        let (mut toward, mut cos_sum, mut rises) = (0usize, 0.0f64, 0usize);
        for (&(_, t, zp), mv) in cases.iter().zip(&moves) {
            let to = [(t[0] - zp[0]) as f64, (t[1] - zp[1]) as f64];
            let norm = mv[0].hypot(mv[1]) * to[0].hypot(to[1]);
            let cos = if norm > 0.0 {
                (mv[0] * to[0] + mv[1] * to[1]) / norm
            } else {
                0.0
            };
            cos_sum += cos;
            toward += usize::from(cos > 0.0);
            rises += usize::from(mv[2] > 0.0);
        }
        let m = cases.len().max(1) as f64;
        rows.push(PresencePull {
            distance: distance as f64,
            presence: presence as f64,
            toward_sphere: toward as f64 / m,
            mean_cosine: cos_sum / m,
            presence_rises: rises as f64 / m,
            cases: cases.len(),
        });
    }
    Ok(rows)
}

/// The `q` quantile of finite sorted values, interpolated; `None` when there
/// are none.
fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    Some(sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64))
}

/// Points per side of `eval-vae`'s decoder probe grid (over [-0.9, 0.9],
/// 0.1 apart).
const DECODER_GRID_SIDE: usize = 19;

/// Points of `eval-vae`'s decoder probe grid.
pub const DECODER_GRID_POINTS: usize = DECODER_GRID_SIDE * DECODER_GRID_SIDE;

fn red_mass(img: &[f32]) -> f64 {
    let n = img.len() / 3;
    (0..n)
        .map(|c| (img[c] - img[n + c].max(img[2 * n + c])).max(0.0) as f64)
        .sum()
}

/// Evaluates a VAE on `n` fresh renders from `seed` and on decoder probes.
/// Encoder figures on one set of labelled images: median and p95 position
/// error (px, present images), presence accuracy, reconstruction MSE.
struct EncoderFigures {
    median_px: f64,
    p95_px: f64,
    presence_accuracy: f64,
    recon_mse: f64,
}

fn encoder_figures(
    vae: &Vae<f32>,
    images: &[f32],
    labels: &[f32],
    par: Par,
) -> Result<EncoderFigures, String> {
    let err = |e: aif_decoder::Error| e.to_string();
    let n = images.len() / IMAGE_LEN;
    let l = vae.arch.latent;
    let mut ews = EncoderWorkspace::new(par);
    let mut dws = DecoderWorkspace::new(par);
    let (mut mu, mut ls) = (vec![0.0f32; n * l], vec![0.0f32; n * l]);
    let mut recon = vec![0.0f32; n * IMAGE_LEN];
    for start in (0..n).step_by(256) {
        let k = (n - start).min(256);
        let (m, s) = (
            &mut mu[start * l..(start + k) * l],
            &mut ls[start * l..(start + k) * l],
        );
        vae.encoder
            .forward(
                &images[start * IMAGE_LEN..(start + k) * IMAGE_LEN],
                k,
                &mut ews,
                m,
                s,
            )
            .map_err(err)?;
        vae.decoder
            .forward(
                m,
                k,
                &mut dws,
                &mut recon[start * IMAGE_LEN..(start + k) * IMAGE_LEN],
            )
            .map_err(err)?;
    }
    let mut errors = Vec::new();
    let mut correct = 0;
    for i in 0..n {
        let (y, m) = (&labels[i * LABEL_LEN..], &mu[i * l..]);
        if (m[2] > 0.0) == (y[2] > 0.0) {
            correct += 1;
        }
        if y[2] > 0.0 {
            errors.push(16.0 * ((m[0] - y[0]) as f64).hypot((m[1] - y[1]) as f64));
        }
    }
    errors.sort_by(f64::total_cmp);
    let (Some(median_px), Some(p95_px)) = (percentile(&errors, 0.5), percentile(&errors, 0.95))
    else {
        return Err(format!(
            "none of the {n} renders shows a sphere, so the encoder's position error is undefined: evaluate more images (--images)"
        ));
    };
    let recon_mse = recon
        .iter()
        .zip(images)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum::<f64>()
        / recon.len() as f64;
    Ok(EncoderFigures {
        median_px,
        p95_px,
        presence_accuracy: correct as f64 / n.max(1) as f64,
        recon_mse,
    })
}

/// Evaluates a VAE on `n` fresh images of the seed `seed`.
///
/// The encoder figures that the VAE's criteria judge (docs/training.md)
/// are taken on renders of the scene (`SamplingConfig::scene_renders()`:
/// opaque spheres, what a camera sees); the same figures on the training
/// distribution, which adds the faint spheres (a training device whose
/// labels run through the sign change of the presence, so their sign is
/// ambiguous near opacity 1/2), are reported beside them.
pub fn evaluate(vae: &Vae<f32>, n: usize, seed: u64) -> Result<Evaluation, String> {
    let err = |e: aif_decoder::Error| e.to_string();
    let l = vae.arch.latent;
    // the figures read z0, z1 as the position and z2 as the presence of a
    // sphere in the scene's 3 x 32 x 32 renders
    if l < 3 || vae.arch.image_len() != IMAGE_LEN {
        return Err(format!(
            "eval-vae needs a latent of at least 3 (position z0, z1 and presence z2) and 3 x 32 x 32 images; this model has {}",
            vae.arch
        ));
    }
    let par = Par::rayon(rayon::current_num_threads());
    let mut dws = DecoderWorkspace::new(par);
    let (images, labels) = render_dataset(n, seed, SamplingConfig::scene_renders())?;
    let scene = encoder_figures(vae, &images, &labels, par)?;
    let (images, labels) = render_dataset(n, seed, SamplingConfig::default())?;
    let training = encoder_figures(vae, &images, &labels, par)?;
    // Decoder probes on the grid over [-0.9, 0.9]^2.
    let grid: Vec<[f32; 2]> = (0..DECODER_GRID_SIDE)
        .flat_map(|i| {
            (0..DECODER_GRID_SIDE).map(move |j| [-0.9 + 0.1 * i as f32, -0.9 + 0.1 * j as f32])
        })
        .collect();
    let decode = |z: &[f32], dws: &mut DecoderWorkspace<f32>| -> Result<Vec<f32>, String> {
        let k = z.len() / l;
        let mut out = vec![0.0f32; k * IMAGE_LEN];
        vae.decoder.forward(z, k, dws, &mut out).map_err(err)?;
        Ok(out)
    };
    let probe = |presence: f32| -> Vec<f32> {
        grid.iter()
            .flat_map(|&[u, v]| {
                let mut z = vec![0.0f32; l];
                z[0] = u;
                z[1] = v;
                z[2] = presence;
                z
            })
            .collect()
    };
    let present = decode(&probe(1.0), &mut dws)?;
    let locator = RedRegionCentroid::new(PixelGrid::paper(), REDNESS_THRESHOLD);
    let mut dec_err: Vec<f64> = grid
        .iter()
        .enumerate()
        .filter_map(|(k, &[u, v])| {
            let img: Vec<f64> = present[k * IMAGE_LEN..(k + 1) * IMAGE_LEN]
                .iter()
                .map(|&x| x as f64)
                .collect();
            locator
                .locate(&img)
                .map(|[cu, cv]| 16.0 * (cu - u as f64).hypot(cv - v as f64))
        })
        .filter(|d| d.is_finite())
        .collect();
    dec_err.sort_by(f64::total_cmp);
    let absent = decode(&probe(-1.0), &mut dws)?;
    let absent_dev: Vec<f64> = absent
        .chunks_exact(IMAGE_LEN)
        .map(|img| {
            img.iter()
                .map(|&x| (x - 0.8).abs() as f64)
                .fold(0.0, f64::max)
        })
        .collect();
    let absent_max_deviation = absent_dev.iter().copied().fold(0.0, f64::max);
    let absent_median_deviation = {
        let mut d = absent_dev.clone();
        d.sort_by(f64::total_cmp);
        percentile(&d, 0.5).unwrap_or(absent_max_deviation) // the grid is never empty
    };
    let worst = absent_dev
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or([0.0, 0.0], |(k, _)| [grid[k][0] as f64, grid[k][1] as f64]);
    let mut monotone = true;
    for &[u, v] in grid.iter().step_by(4) {
        let z: Vec<f32> = (0..=20)
            .flat_map(|s| {
                let mut z = vec![0.0f32; l];
                z[0] = u;
                z[1] = v;
                z[2] = -1.0 + 0.1 * s as f32;
                z
            })
            .collect();
        let imgs = decode(&z, &mut dws)?;
        let masses: Vec<f64> = imgs.chunks_exact(IMAGE_LEN).map(red_mass).collect();
        monotone &= masses.windows(2).all(|w| w[1] >= w[0] - 1e-3);
    }
    Ok(Evaluation {
        median_px: scene.median_px,
        p95_px: scene.p95_px,
        presence_accuracy: scene.presence_accuracy,
        recon_mse: scene.recon_mse,
        training_distribution_median_px: training.median_px,
        training_distribution_p95_px: training.p95_px,
        training_distribution_presence_accuracy: training.presence_accuracy,
        decoder_median_px: percentile(&dec_err, 0.5),
        decoder_max_px: dec_err.last().copied(),
        decoder_unplaced: grid.len() - dec_err.len(),
        absent_is_empty: absent_max_deviation <= 0.05,
        presence_monotone: monotone,
        absent_max_deviation,
        absent_median_deviation,
        absent_worst_at: worst,
        images: n,
        position_pull: position_pull(vae, (n / 10).max(8), par)?,
    })
}

/// The placement line of `eval-vae`'s text output.
fn placement_line(e: &Evaluation) -> String {
    match (e.decoder_median_px, e.decoder_max_px) {
        (Some(median), Some(max)) if e.decoder_unplaced == 0 => {
            format!("decoder placement: median {median:.3} px, max {max:.3} px")
        }
        (Some(median), Some(max)) => format!(
            "decoder placement: median {median:.3} px, max {max:.3} px over the {} grid points whose decode shows red; no red at {} of {DECODER_GRID_POINTS}",
            DECODER_GRID_POINTS - e.decoder_unplaced,
            e.decoder_unplaced
        ),
        _ => format!(
            "decoder placement: undefined, no red in the decode at any of the {DECODER_GRID_POINTS} grid points (z2 = +1)"
        ),
    }
}

/// Options of `cargo xtask eval-vae`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Weights file
    #[arg(long, value_name = "FILE", default_value = "weights/vae-paper.bin")]
    pub weights: PathBuf,
    /// Fresh renders to evaluate
    #[arg(long, value_name = "N", default_value_t = 2000, value_parser = crate::args::positive_usize())]
    pub images: usize,
    /// Print one JSON object
    #[arg(long)]
    pub json: bool,
    /// Also write recon-grid.png and presence-sweep.png into this directory
    #[arg(long, value_name = "DIR")]
    pub figures: Option<PathBuf>,
}

/// Writes two pictures of a VAE into `dir`: `recon-grid.png` (fresh
/// renders above their reconstructions) and `presence-sweep.png` (the
/// decoder's picture at three positions as the presence `z2` rises from -1
/// to 1, free latents 0: what the agent's detection relies on).
pub fn write_figures(vae: &Vae<f32>, dir: &Path) -> Result<Vec<PathBuf>, String> {
    use aif_experiments::figures::write_image_grid;
    std::fs::create_dir_all(dir).map_err(|e| format!("could not create {}: {e}", dir.display()))?;
    let err = |e: aif_decoder::Error| e.to_string();
    let l = vae.arch.latent;
    let k = 10;
    let (images, _) = render_dataset(k, EVAL_SEED ^ 0xF16, SamplingConfig::default())?;
    let par = Par::rayon(rayon::current_num_threads());
    let (mut ews, mut dws) = (EncoderWorkspace::new(par), DecoderWorkspace::new(par));
    let (mut mu, mut ls) = (vec![0.0f32; k * l], vec![0.0f32; k * l]);
    vae.encoder
        .forward(&images, k, &mut ews, &mut mu, &mut ls)
        .map_err(err)?;
    let mut recon = vec![0.0f32; k * IMAGE_LEN];
    vae.decoder
        .forward(&mu, k, &mut dws, &mut recon)
        .map_err(err)?;
    let mut grid: Vec<&[f32]> = images.chunks_exact(IMAGE_LEN).collect();
    grid.extend(recon.chunks_exact(IMAGE_LEN));
    let recon_path = dir.join("recon-grid.png");
    write_image_grid(
        &format!(
            "fresh renders (top) and reconstructions (bottom), {}",
            vae.arch
        ),
        &grid,
        32,
        k,
        &["render".into(), "reconstruction".into()],
        &[],
        4,
        &recon_path,
    )
    .map_err(|e| e.to_string())?;
    let positions = [[0.0f32, 0.0], [-0.5, 0.3], [0.6, -0.6]];
    let presences = [-1.0f32, -0.9, -0.8, -0.6, -0.4, -0.2, 0.0, 0.5, 1.0];
    let z: Vec<f32> = positions
        .iter()
        .flat_map(|p| {
            presences.iter().flat_map(move |&z2| {
                let mut z = vec![0.0f32; l];
                z[0] = p[0];
                z[1] = p[1];
                z[2] = z2;
                z
            })
        })
        .collect();
    let n = positions.len() * presences.len();
    let mut sweep = vec![0.0f32; n * IMAGE_LEN];
    vae.decoder
        .forward(&z, n, &mut dws, &mut sweep)
        .map_err(err)?;
    let sweep_path = dir.join("presence-sweep.png");
    write_image_grid(
        "decoded (z0, z1, z2, 0, ..., 0) as the presence z2 rises",
        &sweep.chunks_exact(IMAGE_LEN).collect::<Vec<_>>(),
        32,
        presences.len(),
        &positions
            .iter()
            .map(|p| format!("({:+.1}, {:+.1})", p[0], p[1]))
            .collect::<Vec<_>>(),
        &presences
            .iter()
            .map(|z2| format!("z2 {z2:+.1}"))
            .collect::<Vec<_>>(),
        4,
        &sweep_path,
    )
    .map_err(|e| e.to_string())?;
    Ok(vec![recon_path, sweep_path])
}

/// `cargo xtask eval-vae`.
pub fn eval(args: &EvalArgs) -> Result<(), String> {
    let path = &args.weights;
    let n = args.images;
    crate::memory::check_fits(
        crate::memory::images_bytes(n),
        &format!("rendering {n} images to evaluate"),
    )?;
    let (vae, meta) = Vae::load(path).map_err(|e| format!("could not load: {e}"))?;
    let e = evaluate(&vae, n, EVAL_SEED)?;
    if args.json {
        println!("{}", serde_json::to_string(&e).map_err(|e| e.to_string())?);
    } else {
        println!("weights {} ({})", path.display(), vae.arch);
        if let Some(c) = meta.get("command") {
            println!("made by: {c}");
        }
        if let Some(c) = meta.get("initialised_from_command") {
            println!("  from a network made by: {c}");
        }
        println!(
            "scene renders: encoder (z0, z1) error: median {:.3} px, p95 {:.3} px",
            e.median_px, e.p95_px
        );
        println!("presence accuracy: {:.4}", e.presence_accuracy);
        println!(
            "(training distribution, with faint spheres: median {:.3} px, p95 {:.3} px, presence accuracy {:.4})",
            e.training_distribution_median_px,
            e.training_distribution_p95_px,
            e.training_distribution_presence_accuracy
        );
        println!("reconstruction MSE: {:.5}", e.recon_mse);
        println!("{}", placement_line(&e));
        println!(
            "absent is empty: {} (max deviation {:.4} at ({:.1}, {:.1}); median over the grid {:.4})",
            e.absent_is_empty,
            e.absent_max_deviation,
            e.absent_worst_at[0],
            e.absent_worst_at[1],
            e.absent_median_deviation
        );
        println!("presence monotone: {}", e.presence_monotone);
        println!(
            "position pull (belief d off a visible sphere, uniform precision; -dF/dz of 1/2 |s - g(z)|^2):"
        );
        for r in &e.position_pull {
            println!(
                "  d {:.1} ({:4.1} px), z2 {:+.1}: (z0, z1) moves toward the sphere in {:5.1}% (mean cosine {:+.2}), z2 rises in {:5.1}% ({} cases)",
                r.distance,
                16.0 * r.distance,
                r.presence,
                100.0 * r.toward_sphere,
                r.mean_cosine,
                100.0 * r.presence_rises,
                r.cases
            );
        }
    }
    if let Some(dir) = &args.figures {
        for p in write_figures(&vae, dir)? {
            eprintln!("wrote {}", p.display());
        }
        let csv = dir.join("losses.csv");
        if csv.exists() {
            write_loss_chart(&read_csv(&csv, u64::MAX), &dir.join("losses"))?;
            eprintln!(
                "wrote {} from {}",
                dir.join("losses.png").display(),
                csv.display()
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use aif_decoder::rng::Rng;

    #[test]
    fn each_shipped_weights_file_has_the_architecture_of_its_name() {
        // The fast mode and the bench find a width by its name; a file of
        // another width would load as a shape error deep in the agent.
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let widths = [
            vec![32, 64, 128, 256, 512],
            vec![8, 16, 32, 64, 128],
            vec![4, 8, 16, 32, 64],
        ];
        for (name, widths) in SHIPPED.into_iter().zip(widths) {
            let arch = architecture(name).unwrap();
            assert_eq!(arch.widths, widths, "{name}");
            let path = root.join(shipped_weights(name));
            let loaded = Vae::<f32>::load_expecting(&path, &arch);
            assert!(loaded.is_ok(), "{}: {:?}", path.display(), loaded.err());
        }
        let other = architecture("sixteenth").unwrap_err();
        assert!(other.contains("paper, quarter or eighth"), "{other}");
    }

    #[test]
    fn models_the_figures_cannot_read_and_bad_arguments_are_errors_before_any_work() {
        // a latent of 2 has no presence entry: an error, not an index panic
        let arch = Architecture::new(vec![2, 4, 4, 4, 4], 8, 2).unwrap();
        let vae = Vae::<f32>::zeros(&arch).unwrap();
        let e = evaluate(&vae, 4, EVAL_SEED).unwrap_err();
        assert!(e.contains("latent of at least 3"), "{e}");
        for (option, zero) in [
            ("--checkpoint-every", "0"),
            ("--images", "0"),
            ("--epochs", "0"),
            ("--batch", "0"),
            ("--recipe", "other"),
        ] {
            let e = crate::args::tests::parse(&["train-vae", "--arch", "eighth", option, zero])
                .unwrap_err();
            assert!(
                e.contains(&format!("for '{option} <")),
                "{option} {zero}: {e}"
            );
        }
        let e = crate::args::tests::parse(&["eval-vae", "--images", "0"]).unwrap_err();
        assert!(e.contains("for '--images <N>'"), "{e}");
    }

    #[test]
    fn a_decoder_that_draws_no_sphere_gets_an_undefined_placement_not_a_nan() {
        // All-zero weights decode every latent to the same black image: no
        // red anywhere, so there is no centroid to measure. The figures must
        // say so (None / null and a count), never print NaN or infinity.
        let arch = Architecture::new(vec![2, 4, 4, 4, 4], 8, 8).unwrap();
        let vae = Vae::<f32>::zeros(&arch).unwrap();
        let e = evaluate(&vae, 24, EVAL_SEED).unwrap();
        assert_eq!(e.decoder_unplaced, DECODER_GRID_POINTS);
        assert_eq!((e.decoder_median_px, e.decoder_max_px), (None, None));
        let line = placement_line(&e);
        assert!(line.contains("undefined"), "{line}");
        let json = serde_json::to_string(&e).unwrap();
        assert!(json.contains("\"decoder_median_px\":null"), "{json}");
        for figure in [e.median_px, e.p95_px, e.recon_mse, e.absent_max_deviation] {
            assert!(figure.is_finite(), "{json}");
        }
        // A decoder that places some spheres reports over those, with the count.
        let mut partly = e.clone();
        (partly.decoder_median_px, partly.decoder_max_px) = (Some(0.5), Some(1.5));
        partly.decoder_unplaced = 10;
        let line = placement_line(&partly);
        assert!(
            line.contains("351 grid points") && line.contains("10 of 361"),
            "{line}"
        );
    }

    #[test]
    fn fine_tuning_recipes_drop_the_from_scratch_devices_and_differ_only_in_the_frozen_decoder() {
        // Blur and KL warm-up exist for random weights; a fine-tune that kept
        // them would first undo what the model it starts from has learned.
        let steps = 469;
        let base = project_recipe(8, steps);
        assert!(base.blur_sigma_px > 0.0 && base.blur_anneal_steps > 0);
        assert!(base.kl_warmup_steps > 0);
        let both = finetune_recipe(8, steps);
        assert_eq!(both.blur_sigma_px, 0.0);
        assert_eq!(both.kl_warmup_steps, 0);
        assert!(!both.freeze_decoder);
        assert_eq!(both.lr_decay_end_step, steps);
        assert!(both.lr < base.lr);
        assert_eq!(both.prior_std, base.prior_std);
        assert_eq!(both.recon_var, base.recon_var);
        let encoder = encoder_finetune_recipe(8, steps);
        assert!(encoder.freeze_decoder);
        assert_eq!(encoder.prior_std[..2], [0.025, 0.025]);
        assert_eq!(encoder.prior_std[2..], both.prior_std[2..]);
        let mut encoder_unfrozen = encoder.clone();
        encoder_unfrozen.freeze_decoder = false;
        encoder_unfrozen.prior_std = both.prior_std.clone();
        assert_eq!(encoder_unfrozen, both);
    }

    #[test]
    fn position_pull_covers_every_distance_and_presence_with_valid_fractions() {
        // A small random decoder on the 32 x 32 image: the figures are
        // meaningless, their shape and ranges are not.
        let arch = Architecture::new(vec![2, 4, 4, 4, 4], 8, 8).unwrap();
        let vae = Vae::<f32>::random(&arch, &mut Rng::new(3)).unwrap();
        let rows = position_pull(&vae, 12, Par::Seq).unwrap();
        assert_eq!(rows.len(), 15);
        let (images, labels) =
            render_dataset(12, PULL_SEED, SamplingConfig::scene_renders()).unwrap();
        assert_eq!(images.len(), 12 * IMAGE_LEN);
        let present = (0..12).filter(|&i| labels[i * LABEL_LEN + 2] > 0.0).count();
        assert!(present > 0, "no visible sphere among the renders");
        for r in &rows {
            assert_eq!(r.cases, 4 * present);
            assert!((0.0..=1.0).contains(&r.toward_sphere), "{r:?}");
            assert!((0.0..=1.0).contains(&r.presence_rises), "{r:?}");
            assert!((-1.0..=1.0).contains(&r.mean_cosine), "{r:?}");
        }
        let again = position_pull(&vae, 12, Par::Seq).unwrap();
        assert_eq!(
            format!("{rows:?}"),
            format!("{again:?}"),
            "not deterministic"
        );
    }

    #[test]
    fn belief_moves_are_minus_the_gradient_of_the_squared_error() {
        // Central differences of F = 1/2 |s - g(z)|^2 along z0, z1, z2,
        // computed with the same decoder cast to f64 (h = 1e-5: rounding
        // ~1e-16 F / h ~ 1e-9, truncation O(h^2); the ReLU kinks of a small
        // random decoder lie within 1e-3 of some beliefs, so a coarse step
        // would straddle them), against the f32 VJP (relative rounding
        // ~1e-5 over its sums). Tolerance: 1e-3 of the largest component.
        // Widths of 8 and more: a layer norm over 2 channels is a sign
        // function (its output is +-1), which would make F jump.
        let arch = Architecture::new(vec![8, 8, 16, 16, 16], 8, 8).unwrap();
        let vae = Vae::<f32>::random(&arch, &mut Rng::new(5)).unwrap();
        let vae64 = vae.cast::<f64>().unwrap();
        let (images, _) = render_dataset(3, PULL_SEED, SamplingConfig::scene_renders()).unwrap();
        let beliefs = [
            ([0.3f32, -0.2], -1.0f32),
            ([-0.5, 0.4], 0.2),
            ([0.0, 0.6], 0.8),
        ];
        let image_of = [0usize, 1, 2];
        let mut dws = DecoderWorkspace::new(Par::Seq);
        let moves = belief_moves(&vae, &images, &image_of, &beliefs, &mut dws).unwrap();
        let mut dws64 = DecoderWorkspace::<f64>::new(Par::Seq);
        let mut free_energy = |j: usize, z: [f64; 3]| {
            let mut lat = vec![0.0f64; arch.latent];
            lat[..3].copy_from_slice(&z);
            let mut g = vec![0.0f64; IMAGE_LEN];
            vae64.decoder.forward(&lat, 1, &mut dws64, &mut g).unwrap();
            let s = &images[image_of[j] * IMAGE_LEN..(image_of[j] + 1) * IMAGE_LEN];
            0.5 * g
                .iter()
                .zip(s)
                .map(|(&a, &b)| (a - b as f64).powi(2))
                .sum::<f64>()
        };
        let h = 1e-5f64;
        let mut worst = 0.0f64;
        for (j, &(zp, p)) in beliefs.iter().enumerate() {
            let z = [zp[0] as f64, zp[1] as f64, p as f64];
            let scale = moves[j].iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(scale > 0.0, "case {j}: no gradient at all");
            for q in 0..3 {
                let (mut up, mut down) = (z, z);
                up[q] += h;
                down[q] -= h;
                let fd = -(free_energy(j, up) - free_energy(j, down)) / (2.0 * h);
                let e = (fd - moves[j][q]).abs() / scale;
                worst = worst.max(e);
                assert!(
                    e <= 1e-3,
                    "case {j}, latent {q}: finite difference {fd:.6} vs VJP {:.6}",
                    moves[j][q]
                );
            }
        }
        println!(
            "belief moves vs finite differences: largest error {worst:.2e} of the largest component"
        );
    }
}
