//! beta-VAE training with per-image supervised prior means, AdamW, linear LR
//! warm-up, optional gradient clipping, KL warm-up and a blurred-target
//! schedule; deterministic for a seed; checkpoint and resume.
//!
//! # Loss (per image, averaged over the batch)
//!
//! ```text
//! z        = mu + exp(log_std) * eps,            eps ~ N(0, I)
//! recon    = sum_pixels (decoder(z) - target)^2 / (2 recon_var)
//! KL       = sum_j [ ln s_j - log_std_j + (exp(2 log_std_j) + (mu_j - y_j)^2) / (2 s_j^2) - 1/2 ]
//! loss     = recon + beta_t * KL
//! ```
//! with `y` the image's label vector (the prior mean) and `s_j` the prior
//! standard deviation of latent `j` ([`TrainConfig::prior_std`]).
//! `log_std` is used **consistently as the log of a standard deviation**,
//! both in the reparameterisation and in the KL. (The reference PyTorch code
//! sampled with `exp(log_std)` as a standard deviation but read `log_std` as a
//! log *variance* in its KL; this crate does not reproduce that mix.)
//! `target` is the input image, optionally Gaussian-blurred with a width that
//! anneals to zero ([`TrainConfig::blur_sigma_px`]); `beta_t` ramps linearly
//! from 0 to `beta` over [`TrainConfig::kl_warmup_steps`] (0 = no ramp).

use crate::nets::{DecoderWorkspace, EncoderWorkspace, TensorRef, Vae};
use crate::rng::Rng;
use crate::{Architecture, Error, Result, Scalar};
use faer::Par;
use serde::{Deserialize, Serialize};

/// Training hyper-parameters. [`TrainConfig::reference`] is the reference
/// recipe of MODEL.md section 7; [`TrainConfig::recommended`] adds the
/// prototype's findings (tight priors, blurred targets early on).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Images per optimiser step (reference: 256).
    pub batch_size: usize,
    /// Peak learning rate (reference: 1e-3).
    pub lr: f64,
    /// AdamW decoupled weight decay (reference: 1e-4).
    pub weight_decay: f64,
    /// Adam beta1 (PyTorch default 0.9).
    pub adam_beta1: f64,
    /// Adam beta2 (PyTorch default 0.999).
    pub adam_beta2: f64,
    /// Adam epsilon (PyTorch default 1e-8).
    pub adam_eps: f64,
    /// Linear LR warm-up length in steps (reference: 1000).
    pub warmup_steps: u64,
    /// LR factor at step 0 of the warm-up (reference: 0.01).
    pub warmup_start_factor: f64,
    /// KL weight beta (reference: 2).
    pub beta: f64,
    /// Steps over which beta ramps from 0 to `beta` (0 = constant; reference: 0).
    pub kl_warmup_steps: u64,
    /// Prior standard deviation per latent (reference: 1 for all).
    pub prior_std: Vec<f64>,
    /// Variance of the Gaussian reconstruction likelihood (reference: 1).
    pub recon_var: f64,
    /// Initial blur (Gaussian sigma, pixels) of the reconstruction target (0 = off).
    pub blur_sigma_px: f64,
    /// Steps over which the blur anneals linearly to 0.
    pub blur_anneal_steps: u64,
    /// Clip the global gradient norm to this value (None = no clipping).
    pub grad_clip_norm: Option<f64>,
    /// Seed of the initialisation, the shuffling and the noise.
    pub seed: u64,
    /// Train the latents from this index on as nuisance noise (the decoder
    /// sees prior samples there, see [`BatchRef::noise_from`]); `None`: the
    /// standard VAE. The agent follows the decoder's gradient in every
    /// latent, so latents the decoder uses but the task does not name give
    /// it a way to explain a sensation away without changing its presence
    /// or position belief.
    #[serde(default)]
    pub free_latents_as_noise_from: Option<usize>,
    /// Hold the decoder fixed: only the encoder learns (the decoder's
    /// latent VJP still carries the reconstruction gradient to it). For
    /// fine-tuning the encoder of a trained model without changing what the
    /// decoder draws (reference: false).
    #[serde(default)]
    pub freeze_decoder: bool,
    /// After the warm-up the learning rate falls linearly to
    /// `lr * lr_final_factor` at this step and stays there (0 = constant
    /// learning rate; reference: 0).
    #[serde(default)]
    pub lr_decay_end_step: u64,
    /// Final learning-rate factor of the linear decay (in [0, 1]; reference: 1).
    #[serde(default = "one")]
    pub lr_final_factor: f64,
}

fn one() -> f64 {
    1.0
}

impl TrainConfig {
    /// The reference recipe (MODEL.md section 7) for `latent` latents.
    pub fn reference(latent: usize) -> Self {
        TrainConfig {
            batch_size: 256,
            lr: 1e-3,
            weight_decay: 1e-4,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            warmup_steps: 1000,
            warmup_start_factor: 0.01,
            beta: 2.0,
            kl_warmup_steps: 0,
            prior_std: vec![1.0; latent],
            recon_var: 1.0,
            blur_sigma_px: 0.0,
            blur_anneal_steps: 0,
            grad_clip_norm: None,
            seed: 0,
            free_latents_as_noise_from: None,
            freeze_decoder: false,
            lr_decay_end_step: 0,
            lr_final_factor: 1.0,
        }
    }

    /// The reference recipe with the prototype's findings (MODEL.md section
    /// 7): prior std 0.05 on the three supervised latents and 0.1 on the
    /// free ones, targets blurred with sigma 5 px annealed to 0 over 2000
    /// steps, gradient norm clipped to 100.
    pub fn recommended(latent: usize) -> Self {
        let mut c = Self::reference(latent);
        c.prior_std = (0..latent)
            .map(|j| if j < 3 { 0.05 } else { 0.1 })
            .collect();
        c.blur_sigma_px = 5.0;
        c.blur_anneal_steps = 2000;
        c.grad_clip_norm = Some(100.0);
        c
    }

    /// Checks the configuration against an architecture.
    pub fn validate(&self, arch: &Architecture) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.batch_size == 0 || self.batch_size > 1 << 16 {
            return bad(format!("batch size {} out of range", self.batch_size));
        }
        if self.prior_std.len() != arch.latent {
            return bad(format!(
                "prior_std has {} entries for {} latents",
                self.prior_std.len(),
                arch.latent
            ));
        }
        let positive = |v: f64| v > 0.0 && v.is_finite();
        if !self.prior_std.iter().all(|&s| positive(s)) || !positive(self.recon_var) {
            return bad("prior std and reconstruction variance must be positive".into());
        }
        let non_negative = |v: f64| v >= 0.0 && v.is_finite();
        if !non_negative(self.lr) || !non_negative(self.beta) || !non_negative(self.blur_sigma_px) {
            return bad("lr, beta and blur must be non-negative".into());
        }
        if !(0.0..=1.0).contains(&self.lr_final_factor) {
            return bad(format!(
                "final learning-rate factor {} is not in [0, 1]",
                self.lr_final_factor
            ));
        }
        Ok(())
    }

    /// Learning rate at optimiser step `step` (0-based): linear warm-up
    /// from `warmup_start_factor * lr` to `lr` over `warmup_steps`, then,
    /// if `lr_decay_end_step` lies beyond the warm-up, a linear decay to
    /// `lr * lr_final_factor` at that step.
    pub fn lr_at(&self, step: u64) -> f64 {
        if self.warmup_steps == 0 || step >= self.warmup_steps {
            let (start, end) = (self.warmup_steps, self.lr_decay_end_step);
            if end <= start {
                return self.lr;
            }
            let t = ((step - start) as f64 / (end - start) as f64).min(1.0);
            return self.lr * (1.0 + (self.lr_final_factor - 1.0) * t);
        }
        let f = self.warmup_start_factor
            + (1.0 - self.warmup_start_factor) * step as f64 / self.warmup_steps as f64;
        self.lr * f
    }

    /// KL weight at step `step`.
    pub fn beta_at(&self, step: u64) -> f64 {
        if self.kl_warmup_steps == 0 {
            self.beta
        } else {
            self.beta * (step as f64 / self.kl_warmup_steps as f64).min(1.0)
        }
    }

    /// Target blur sigma (pixels) at step `step`.
    pub fn blur_at(&self, step: u64) -> f64 {
        if self.blur_sigma_px <= 0.0 {
            return 0.0;
        }
        if self.blur_anneal_steps == 0 {
            return self.blur_sigma_px;
        }
        self.blur_sigma_px * (1.0 - step as f64 / self.blur_anneal_steps as f64).max(0.0)
    }
}

/// A source of training images and labels (e.g. the scene renderer).
pub trait BatchProvider {
    /// Number of images in one epoch.
    fn len(&self) -> usize;
    /// True when the source has no images.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Writes the images `[k][3][S][S]` (values as the network sees them)
    /// and label vectors `[k][latent]` (the prior means) of the samples
    /// `indices` (each `< len()`), `k = indices.len()`.
    fn fill(&mut self, indices: &[usize], images: &mut [f32], labels: &mut [f32]) -> Result<()>;
}

/// Images and labels held in memory.
#[derive(Clone, Debug)]
pub struct InMemoryData {
    /// `[n][image_len]`.
    pub images: Vec<f32>,
    /// `[n][latent]`.
    pub labels: Vec<f32>,
    /// Values per image.
    pub image_len: usize,
    /// Values per label.
    pub latent: usize,
}

impl BatchProvider for InMemoryData {
    fn len(&self) -> usize {
        self.images.len() / self.image_len.max(1)
    }
    fn fill(&mut self, indices: &[usize], images: &mut [f32], labels: &mut [f32]) -> Result<()> {
        let (il, l) = (self.image_len, self.latent);
        if images.len() != indices.len() * il || labels.len() != indices.len() * l {
            return Err(Error::Data("batch buffers of the wrong size".into()));
        }
        for (k, &i) in indices.iter().enumerate() {
            let src = self
                .images
                .get(i * il..(i + 1) * il)
                .ok_or_else(|| Error::Data(format!("index {i} out of range")))?;
            images[k * il..(k + 1) * il].copy_from_slice(src);
            let lab = self
                .labels
                .get(i * l..(i + 1) * l)
                .ok_or_else(|| Error::Data(format!("label {i} out of range")))?;
            labels[k * l..(k + 1) * l].copy_from_slice(lab);
        }
        Ok(())
    }
}

/// Loss terms of one batch (means over its images).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossParts {
    /// Total `recon + beta_t * kl`.
    pub loss: f64,
    /// Reconstruction term.
    pub recon: f64,
    /// KL term (unweighted).
    pub kl: f64,
}

/// Buffers of one training step.
#[derive(Clone, Debug)]
pub struct TrainWorkspace<T = f32> {
    /// Encoder workspace.
    pub enc: EncoderWorkspace<T>,
    /// Decoder workspace.
    pub dec: DecoderWorkspace<T>,
    mu: Vec<T>,
    ls: Vec<T>,
    z: Vec<T>,
    xhat: Vec<T>,
    g_img: Vec<T>,
    g_z: Vec<T>,
    g_mu: Vec<T>,
    g_ls: Vec<T>,
}

impl<T: Scalar> TrainWorkspace<T> {
    /// Empty buffers; GEMMs use `par`.
    pub fn new(par: Par) -> Self {
        TrainWorkspace {
            enc: EncoderWorkspace::new(par),
            dec: DecoderWorkspace::new(par),
            mu: vec![],
            ls: vec![],
            z: vec![],
            xhat: vec![],
            g_img: vec![],
            g_z: vec![],
            g_mu: vec![],
            g_ls: vec![],
        }
    }
}

/// One batch's inputs to [`loss_and_grad`].
pub struct BatchRef<'a, T> {
    /// Encoder input `[n][image_len]`.
    pub images: &'a [T],
    /// Reconstruction target `[n][image_len]` (the images, possibly blurred).
    pub targets: &'a [T],
    /// Prior means `[n][latent]`.
    pub labels: &'a [T],
    /// Reparameterisation noise `[n][latent]`.
    pub eps: &'a [T],
    /// Latents from this index on reach the decoder as prior noise
    /// (`label + prior_std * eps`) instead of the encoder's sample, and take
    /// no reconstruction gradient: the decoder learns to ignore them and the
    /// encoder's outputs there fall to the prior. `latent` (or more) is the
    /// standard VAE. See [`TrainConfig::free_latents_as_noise_from`].
    pub noise_from: usize,
    /// Accumulate the decoder's parameter gradients (false: the decoder
    /// runs its latent VJP only and `grads.decoder` is left untouched; see
    /// [`TrainConfig::freeze_decoder`]).
    pub decoder_gradients: bool,
}

/// Loss of a batch and its gradient with respect to every parameter
/// (**accumulated** into `grads`, which the caller zeroes).
pub fn loss_and_grad<T: Scalar>(
    vae: &Vae<T>,
    grads: &mut Vae<T>,
    ws: &mut TrainWorkspace<T>,
    batch: &BatchRef<'_, T>,
    prior_std: &[f64],
    recon_var: f64,
    beta: f64,
) -> Result<LossParts> {
    let a = &vae.arch;
    let (l, il) = (a.latent, a.image_len());
    let n = batch.images.len() / il.max(1);
    if n == 0 || batch.images.len() != n * il {
        return Err(Error::ShapeMismatch {
            what: "training images".into(),
            expected: n.max(1) * il,
            got: batch.images.len(),
        });
    }
    crate::error::check_len("training targets", n * il, batch.targets.len())?;
    crate::error::check_len("training labels", n * l, batch.labels.len())?;
    crate::error::check_len("training noise", n * l, batch.eps.len())?;
    crate::error::check_len("prior std", l, prior_std.len())?;
    for v in [
        &mut ws.mu,
        &mut ws.ls,
        &mut ws.z,
        &mut ws.g_z,
        &mut ws.g_mu,
        &mut ws.g_ls,
    ] {
        v.resize(n * l, T::ZERO);
    }
    ws.xhat.resize(n * il, T::ZERO);
    ws.g_img.resize(n * il, T::ZERO);
    vae.encoder
        .forward(batch.images, n, &mut ws.enc, &mut ws.mu, &mut ws.ls)?;
    for i in 0..n * l {
        ws.z[i] = if i % l >= batch.noise_from {
            batch.labels[i] + T::from_f64(prior_std[i % l]) * batch.eps[i]
        } else {
            ws.mu[i] + ws.ls[i].exp_s() * batch.eps[i]
        };
    }
    vae.decoder.forward(&ws.z, n, &mut ws.dec, &mut ws.xhat)?;
    let inv_n = 1.0 / n as f64;
    let mut recon = 0.0f64;
    let sr = T::from_f64(inv_n / recon_var);
    for ((g, &xh), &t) in ws.g_img.iter_mut().zip(&ws.xhat).zip(batch.targets) {
        let d = xh - t;
        recon += d.to_f64() * d.to_f64();
        *g = d * sr;
    }
    recon *= 0.5 / recon_var * inv_n;
    if batch.decoder_gradients {
        vae.decoder.backward(
            &mut ws.dec,
            &ws.g_img,
            Some(&mut ws.g_z),
            &mut grads.decoder,
        )?;
    } else {
        vae.decoder.vjp_input(&mut ws.dec, &ws.g_img, &mut ws.g_z)?;
    }
    let mut kl = 0.0f64;
    for i in 0..n {
        for (j, &sp) in prior_std.iter().enumerate() {
            let k = i * l + j;
            let (mu, ls, y) = (
                ws.mu[k].to_f64(),
                ws.ls[k].to_f64(),
                batch.labels[k].to_f64(),
            );
            let var_q = (2.0 * ls).exp();
            let sp2 = sp * sp;
            kl += sp.ln() - ls + (var_q + (mu - y) * (mu - y)) / (2.0 * sp2) - 0.5;
            let sq = ls.exp();
            // Noise latents do not depend on the encoder: no reconstruction gradient.
            let gz = if j >= batch.noise_from {
                0.0
            } else {
                ws.g_z[k].to_f64()
            };
            ws.g_mu[k] = T::from_f64(gz + beta * inv_n * (mu - y) / sp2);
            ws.g_ls[k] =
                T::from_f64(gz * batch.eps[k].to_f64() * sq + beta * inv_n * (var_q / sp2 - 1.0));
        }
    }
    kl *= inv_n;
    vae.encoder
        .backward(&mut ws.enc, &ws.g_mu, &ws.g_ls, None, &mut grads.encoder)?;
    Ok(LossParts {
        loss: recon + beta * kl,
        recon,
        kl,
    })
}

/// Gaussian blur (sigma in pixels) of `n` images `[c][s][s]` in place,
/// separable, weights renormalised at the borders. `tmp` is scratch.
pub fn blur_images(
    images: &mut [f32],
    n: usize,
    c: usize,
    s: usize,
    sigma: f64,
    tmp: &mut Vec<f32>,
) {
    if sigma < 0.3 || s == 0 {
        return;
    }
    let r = ((3.0 * sigma).ceil() as usize).min(s);
    let k: Vec<f64> = (0..=2 * r)
        .map(|i| (-((i as f64 - r as f64).powi(2)) / (2.0 * sigma * sigma)).exp())
        .collect();
    tmp.resize(s * s, 0.0);
    for plane in images.chunks_exact_mut(s * s).take(n * c) {
        for pass in 0..2 {
            for y in 0..s {
                for x in 0..s {
                    let (mut acc, mut wsum) = (0.0f64, 0.0f64);
                    for (t, &kw) in k.iter().enumerate() {
                        let o = t as isize - r as isize;
                        let (yy, xx) = if pass == 0 {
                            (y as isize, x as isize + o)
                        } else {
                            (y as isize + o, x as isize)
                        };
                        if yy >= 0 && xx >= 0 && (yy as usize) < s && (xx as usize) < s {
                            acc += kw * plane[yy as usize * s + xx as usize] as f64;
                            wsum += kw;
                        }
                    }
                    tmp[y * s + x] = (acc / wsum) as f32;
                }
            }
            plane.copy_from_slice(&tmp[..s * s]);
        }
    }
}

/// Losses of one epoch (means over its batches, weighted by batch size).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    /// Epoch number (1-based, counting resumed epochs).
    pub epoch: u64,
    /// Optimiser steps so far.
    pub steps: u64,
    /// Mean loss terms over the epoch.
    pub mean: LossParts,
}

/// Optimiser and schedule state, everything needed to resume exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimiser steps taken.
    pub step: u64,
    /// Epochs completed.
    pub epoch: u64,
    /// Images processed.
    pub images_seen: u64,
    /// The generator for shuffling and noise.
    pub rng: Rng,
}

/// A VAE under training with its AdamW moments.
pub struct Trainer {
    /// Hyper-parameters.
    pub config: TrainConfig,
    /// The network.
    pub vae: Vae<f32>,
    /// Adam first moments (same shapes as the network).
    pub adam_m: Vae<f32>,
    /// Adam second moments.
    pub adam_v: Vae<f32>,
    /// Step counters and RNG.
    pub state: TrainState,
    grads: Vae<f32>,
    ws: TrainWorkspace<f32>,
    buf_img: Vec<f32>,
    buf_tgt: Vec<f32>,
    buf_lab: Vec<f32>,
    buf_eps: Vec<f32>,
    blur_tmp: Vec<f32>,
}

impl Trainer {
    /// A freshly initialised network (PyTorch-default init from the seed).
    pub fn new(arch: &Architecture, config: TrainConfig, par: Par) -> Result<Self> {
        config.validate(arch)?;
        let mut rng = Rng::new(config.seed);
        let vae = Vae::random(arch, &mut rng)?;
        Self::from_parts(
            vae,
            config,
            TrainState {
                step: 0,
                epoch: 0,
                images_seen: 0,
                rng,
            },
            None,
            par,
        )
    }

    /// Continues training an existing network (fresh optimiser state).
    pub fn from_vae(vae: Vae<f32>, config: TrainConfig, par: Par) -> Result<Self> {
        let rng = Rng::new(config.seed ^ 0x005e_ed0f_7a1e);
        Self::from_parts(
            vae,
            config,
            TrainState {
                step: 0,
                epoch: 0,
                images_seen: 0,
                rng,
            },
            None,
            par,
        )
    }

    pub(crate) fn from_parts(
        vae: Vae<f32>,
        config: TrainConfig,
        state: TrainState,
        moments: Option<(Vae<f32>, Vae<f32>)>,
        par: Par,
    ) -> Result<Self> {
        config.validate(&vae.arch)?;
        let (adam_m, adam_v) = match moments {
            Some(mv) => mv,
            None => (Vae::zeros(&vae.arch)?, Vae::zeros(&vae.arch)?),
        };
        Ok(Trainer {
            grads: Vae::zeros(&vae.arch)?,
            config,
            vae,
            adam_m,
            adam_v,
            state,
            ws: TrainWorkspace::new(par),
            buf_img: vec![],
            buf_tgt: vec![],
            buf_lab: vec![],
            buf_eps: vec![],
            blur_tmp: vec![],
        })
    }

    /// One optimiser step on a batch (`images [n][image_len]`, `labels [n][latent]`).
    pub fn step(&mut self, images: &[f32], labels: &[f32]) -> Result<LossParts> {
        let a = self.vae.arch.clone();
        let n = images.len() / a.image_len();
        if n == 0 || images.len() != n * a.image_len() || labels.len() != n * a.latent {
            return Err(Error::Data(format!(
                "batch of {} image values and {} label values does not fit images of {} and labels of {}",
                images.len(),
                labels.len(),
                a.image_len(),
                a.latent
            )));
        }
        let step = self.state.step;
        self.buf_tgt.clear();
        self.buf_tgt.extend_from_slice(images);
        let s = a.image_size();
        blur_images(
            &mut self.buf_tgt,
            n,
            a.image_channels,
            s,
            self.config.blur_at(step),
            &mut self.blur_tmp,
        );
        self.buf_eps.resize(n * a.latent, 0.0);
        for e in &mut self.buf_eps {
            *e = self.state.rng.normal() as f32;
        }
        self.grads.fill_zero();
        let parts = loss_and_grad(
            &self.vae,
            &mut self.grads,
            &mut self.ws,
            &BatchRef {
                images,
                targets: &self.buf_tgt,
                labels,
                eps: &self.buf_eps,
                noise_from: self.config.free_latents_as_noise_from.unwrap_or(a.latent),
                decoder_gradients: !self.config.freeze_decoder,
            },
            &self.config.prior_std,
            self.config.recon_var,
            self.config.beta_at(step),
        )?;
        if !parts.loss.is_finite() {
            return Err(Error::Data(format!("non-finite loss at step {step}")));
        }
        self.apply_adamw(step);
        self.state.step += 1;
        self.state.images_seen += n as u64;
        Ok(parts)
    }

    /// The parallelism the trainer's GEMMs use.
    pub fn par(&self) -> Par {
        self.ws.dec.par()
    }

    /// The network, the step's workspace and the (caller-zeroed) gradient
    /// buffers, for a loss computed outside this module
    /// ([`crate::distill`]).
    pub(crate) fn parts_for_distillation(
        &mut self,
    ) -> (&Vae<f32>, &mut TrainWorkspace<f32>, &mut Vae<f32>) {
        (&self.vae, &mut self.ws, &mut self.grads)
    }

    /// An AdamW step of the decoder's tensors alone from the gradients in
    /// `grads.decoder` (the encoder takes no step, not even the weight
    /// decay), counting one batch of `config.batch_size` samples.
    pub(crate) fn apply_decoder_step(&mut self) {
        let step = self.state.step;
        let skip = self.vae.encoder.tensors().len();
        self.apply_adamw_to(step, skip, usize::MAX);
        self.state.step += 1;
        self.state.images_seen += self.config.batch_size as u64;
    }

    fn apply_adamw(&mut self, step: u64) {
        // A frozen decoder takes no step (not even the weight decay): only
        // the encoder's tensors, which come first, are updated.
        let trained = if self.config.freeze_decoder {
            self.vae.encoder.tensors().len()
        } else {
            usize::MAX
        };
        self.apply_adamw_to(step, 0, trained);
    }

    /// AdamW on the tensors `skip .. skip + take` of [`Vae::tensors`]
    /// (encoder first, then decoder); the global-norm clip sees every
    /// gradient.
    fn apply_adamw_to(&mut self, step: u64, skip: usize, take: usize) {
        let c = &self.config;
        let mut scale = 1.0f64;
        if let Some(max) = c.grad_clip_norm {
            let sq: f64 = self
                .grads
                .tensors()
                .iter()
                .flat_map(|t| t.data.iter())
                .map(|&g| g as f64 * g as f64)
                .sum();
            let norm = sq.sqrt();
            if norm > max && norm > 0.0 {
                scale = max / norm;
            }
        }
        let lr = c.lr_at(step);
        let t = (step + 1) as i32;
        let (b1, b2) = (c.adam_beta1, c.adam_beta2);
        let bc1 = 1.0 - b1.powi(t);
        let bc2 = 1.0 - b2.powi(t);
        let decay = (1.0 - lr * c.weight_decay) as f32;
        let step_size = (lr / bc1) as f32;
        let bc2_sqrt = bc2.sqrt() as f32;
        let (b1f, b2f, epsf, scalef) = (b1 as f32, b2 as f32, c.adam_eps as f32, scale as f32);
        let grads: Vec<TensorRef<'_, f32>> = self.grads.tensors();
        for (((p, m), v), g) in self
            .vae
            .tensors_mut()
            .into_iter()
            .zip(self.adam_m.tensors_mut())
            .zip(self.adam_v.tensors_mut())
            .zip(grads)
            .skip(skip)
            .take(take)
        {
            for (((pv, mv), vv), &gv) in p
                .data
                .iter_mut()
                .zip(m.data.iter_mut())
                .zip(v.data.iter_mut())
                .zip(g.data)
            {
                let gv = gv * scalef;
                *pv *= decay;
                *mv = b1f * *mv + (1.0 - b1f) * gv;
                *vv = b2f * *vv + (1.0 - b2f) * gv * gv;
                *pv -= step_size * *mv / (vv.sqrt() / bc2_sqrt + epsf);
            }
        }
    }

    /// One epoch over `data` in an order shuffled by the trainer's RNG.
    pub fn train_epoch(&mut self, data: &mut dyn BatchProvider) -> Result<EpochStats> {
        let len = data.len();
        if len == 0 {
            return Err(Error::Data("empty training set".into()));
        }
        let a = self.vae.arch.clone();
        let mut order: Vec<usize> = (0..len).collect();
        self.state.rng.shuffle(&mut order);
        let (mut sum, mut count) = (LossParts::default(), 0usize);
        for idx in order.chunks(self.config.batch_size) {
            let k = idx.len();
            let mut img = std::mem::take(&mut self.buf_img);
            let mut lab = std::mem::take(&mut self.buf_lab);
            img.resize(k * a.image_len(), 0.0);
            lab.resize(k * a.latent, 0.0);
            let r = data
                .fill(idx, &mut img, &mut lab)
                .and_then(|_| self.step(&img, &lab));
            self.buf_img = img;
            self.buf_lab = lab;
            let p = r?;
            sum.loss += p.loss * k as f64;
            sum.recon += p.recon * k as f64;
            sum.kl += p.kl * k as f64;
            count += k;
        }
        self.state.epoch += 1;
        let c = count as f64;
        Ok(EpochStats {
            epoch: self.state.epoch,
            steps: self.state.step,
            mean: LossParts {
                loss: sum.loss / c,
                recon: sum.recon / c,
                kl: sum.kl / c,
            },
        })
    }

    /// `epochs` epochs; returns each epoch's losses.
    pub fn train(
        &mut self,
        data: &mut dyn BatchProvider,
        epochs: usize,
    ) -> Result<Vec<EpochStats>> {
        (0..epochs).map(|_| self.train_epoch(data)).collect()
    }
}

impl Trainer {
    /// Metadata recorded in files written by this trainer, plus `extra`.
    pub fn metadata(&self, extra: &crate::weights::Metadata) -> crate::weights::Metadata {
        let mut m = extra.clone();
        m.insert("seed".into(), self.config.seed.to_string());
        m.insert("images_seen".into(), self.state.images_seen.to_string());
        m.insert("steps".into(), self.state.step.to_string());
        m.insert("epochs".into(), self.state.epoch.to_string());
        m
    }

    /// The network as a weights file image (with the trainer's metadata).
    pub fn weights_bytes(&self, extra: &crate::weights::Metadata) -> Result<Vec<u8>> {
        self.vae.to_weights_bytes(&self.metadata(extra))
    }

    /// A checkpoint image: weights, Adam moments, step counters, RNG state
    /// and configuration. Resuming from it continues bit-identically.
    pub fn checkpoint_bytes(&self, extra: &crate::weights::Metadata) -> Result<Vec<u8>> {
        let p = crate::weights::checkpoint_payload(
            &self.vae,
            &self.adam_m,
            &self.adam_v,
            &self.state,
            &self.config,
            &self.metadata(extra),
        );
        crate::weights::encode_container(crate::weights::KIND_CHECKPOINT, &p)
    }

    /// Writes a checkpoint file.
    pub fn save_checkpoint(
        &self,
        path: &std::path::Path,
        extra: &crate::weights::Metadata,
    ) -> Result<()> {
        crate::weights::write_file(path, &self.checkpoint_bytes(extra)?)
    }

    /// Restores a trainer from a checkpoint image.
    pub fn from_checkpoint_bytes(
        bytes: &[u8],
        par: Par,
    ) -> Result<(Self, crate::weights::Metadata)> {
        let (vae, m, v, state, config, meta) = crate::weights::checkpoint_from_bytes(bytes)?;
        Ok((
            Self::from_parts(vae, config, state, Some((m, v)), par)?,
            meta,
        ))
    }

    /// Restores a trainer from a checkpoint file; errors name the file.
    pub fn load_checkpoint(
        path: &std::path::Path,
        par: Par,
    ) -> Result<(Self, crate::weights::Metadata)> {
        Self::from_checkpoint_bytes(&crate::weights::read_path(path)?, par)
            .map_err(|e| crate::weights::in_file(path, e))
    }
}
