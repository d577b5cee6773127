//! Decoder distillation: a (smaller) student decoder learns to draw what a
//! trained teacher decoder draws, over the box of latents an agent visits.
//!
//! The agent uses its decoder only through `g(z)` and the input VJP
//! `J(z)^T u` (its prediction error and the error's pull on the belief), so a
//! student is as good as the teacher *for the agent* where both agree on `g`
//! and on `J`. The loss of a batch of `n` latent pairs `(z_i, z_i + h d_i)`
//! (`z_i` uniform in the box [`DistillConfig::latent_low`] ..
//! [`DistillConfig::latent_high`], `d_i` a random unit direction in the
//! first [`DistillConfig::derivative_latents`] latents) is, with
//! `a_i = s(z_i) - t(z_i)` and `b_i = s(z_i + h d_i) - t(z_i + h d_i)` the
//! student-minus-teacher images,
//!
//! ```text
//! output     = 1/(2n) sum_i (|a_i|^2 + |b_i|^2)
//! derivative = 1/(2n) sum_i |(b_i - a_i) / h|^2        (the directional derivative's mismatch)
//! loss       = output + lambda * derivative
//! ```
//!
//! The teacher's slopes span five orders of magnitude (mean squared slope
//! per image value about 1e-7 at presence -2, 1e-1 at +1 for the paper
//! decoder), and the agent's detection runs on the faint ones. With
//! [`DistillConfig::relative_floor`] `= Some(tau)` each pair's term is
//! made relative, with `T_i = |t(z_i + h d_i) - t(z_i)|^2 / (h^2 L)` the
//! teacher's mean squared slope over the `L` image values:
//!
//! ```text
//! derivative = 1/(2n) sum_i |(b_i - a_i) / h|^2 / (L (T_i + tau))
//! ```
//!
//! The teacher is anything that draws images from latents with its input
//! VJP ([`Teacher`]): a trained decoder ([`DecoderTeacher`]) or, for the
//! calibration of `docs/training.md`, a composite that is partly analytic.
//!
//! Every latent is drawn afresh from the trainer's RNG, so there is no data
//! set to overfit and the run is deterministic for a seed. Only the
//! student's decoder learns: its encoder (which the agent uses once, to read
//! its first belief) takes no step, not even the weight decay.

use crate::nets::{Decoder, DecoderWorkspace, Vae};
use crate::train::{TrainConfig, Trainer};
use crate::{Error, Result, Scalar};
use faer::Par;
use serde::{Deserialize, Serialize};

/// Most latents a direction of the derivative term may span.
pub const MAX_DERIVATIVE_LATENTS: usize = 16;

/// Where the latents are drawn and how the derivative term is weighted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DistillConfig {
    /// Lower corner of the latent box (one value per latent).
    pub latent_low: Vec<f64>,
    /// Upper corner of the latent box (equal to `latent_low` to hold a
    /// latent fixed).
    pub latent_high: Vec<f64>,
    /// Weight `lambda` of the directional-derivative term (0: outputs only).
    pub derivative_weight: f64,
    /// Finite-difference step `h` in latent units.
    pub derivative_step: f64,
    /// Directions are drawn in latents `0 .. derivative_latents`.
    pub derivative_latents: usize,
    /// `Some(tau)`: each pair's derivative mismatch is divided by the
    /// teacher's own mean squared slope along its direction plus `tau`
    /// (a relative error, so that the faint slopes of a nearly empty image
    /// weigh as much as a bright sphere's; see the module docs); `None`:
    /// the absolute mismatch.
    #[serde(default)]
    pub relative_floor: Option<f64>,
}

impl DistillConfig {
    /// The box of an agent with the supervised latents `z0, z1` (position),
    /// `z2` (presence) and the free latents held at 0: positions in
    /// [-1.25, 1.25] (the image spans [-1, 1]), presence in [-3, 2]
    /// (beliefs start near -1, drift to about -1.9 and detect at 0.1);
    /// derivative term weight 1 with step 0.05 along `z0..z2`.
    pub fn agent_box(latent: usize) -> Self {
        let mut lo = vec![0.0; latent];
        let mut hi = vec![0.0; latent];
        for (j, (l, h)) in lo.iter_mut().zip(hi.iter_mut()).enumerate().take(3) {
            (*l, *h) = if j < 2 { (-1.25, 1.25) } else { (-3.0, 2.0) };
        }
        DistillConfig {
            latent_low: lo,
            latent_high: hi,
            derivative_weight: 1.0,
            derivative_step: 0.05,
            derivative_latents: latent.min(3),
            relative_floor: None,
        }
    }

    /// Checks the box against a latent size.
    pub fn validate(&self, latent: usize) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.latent_low.len() != latent || self.latent_high.len() != latent {
            return bad(format!(
                "distillation box has {} / {} bounds for {latent} latents",
                self.latent_low.len(),
                self.latent_high.len()
            ));
        }
        for (j, (&l, &h)) in self.latent_low.iter().zip(&self.latent_high).enumerate() {
            if !(l.is_finite() && h.is_finite() && l <= h) {
                return bad(format!("distillation box of latent {j}: [{l}, {h}]"));
            }
        }
        if !(self.derivative_weight.is_finite() && self.derivative_weight >= 0.0) {
            return bad(format!(
                "derivative weight {} (must be finite and >= 0)",
                self.derivative_weight
            ));
        }
        if !(self.derivative_step.is_finite() && self.derivative_step > 0.0) {
            return bad(format!(
                "derivative step {} (must be finite and > 0)",
                self.derivative_step
            ));
        }
        if let Some(tau) = self.relative_floor {
            if !(tau.is_finite() && tau > 0.0) {
                return bad(format!("relative floor {tau} (must be finite and > 0)"));
            }
        }
        let most = latent.min(MAX_DERIVATIVE_LATENTS);
        if self.derivative_latents == 0 || self.derivative_latents > most {
            return bad(format!(
                "derivative latents {} (must be in 1..={most})",
                self.derivative_latents
            ));
        }
        Ok(())
    }
}

/// The loss of the module docs for `n` pairs whose student and teacher
/// images are `student`, `target` (`[2n][image_len]`: the `n` base points,
/// then the `n` moved ones), with its gradient with respect to `student`
/// written to `upstream`. Returns `(output, derivative)`.
fn pair_loss_and_upstream<T: Scalar>(
    student: &[T],
    target: &[T],
    n: usize,
    lambda: f64,
    h: f64,
    relative_floor: Option<f64>,
    upstream: &mut [T],
) -> (f64, f64) {
    let half = student.len() / 2;
    let il = half / n.max(1);
    let (inv_n, inv_h2) = (1.0 / n.max(1) as f64, 1.0 / (h * h));
    let (mut output, mut derivative) = (0.0f64, 0.0f64);
    let (g_base, g_moved) = upstream.split_at_mut(half);
    for i in 0..n {
        let r = i * il..(i + 1) * il;
        // the pair's weight: 1, or 1 / (L (T_i + tau))
        let w = match relative_floor {
            None => 1.0,
            Some(tau) => {
                let t_sq: f64 = r
                    .clone()
                    .map(|k| (target[half + k] - target[k]).to_f64().powi(2))
                    .sum();
                1.0 / (il as f64 * (t_sq * inv_h2 / il as f64 + tau))
            }
        };
        let mut pair = 0.0f64;
        for k in r {
            let a = (student[k] - target[k]).to_f64();
            let b = (student[half + k] - target[half + k]).to_f64();
            output += a * a + b * b;
            pair += (b - a) * (b - a) * inv_h2;
            let dd = lambda * w * (b - a) * inv_h2;
            g_base[k] = T::from_f64((a - dd) * inv_n);
            g_moved[k] = T::from_f64((b + dd) * inv_n);
        }
        derivative += w * pair;
    }
    (output * (0.5 * inv_n), derivative * (0.5 * inv_n))
}

/// The two terms of a distillation loss (means over the batch's pairs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DistillLoss {
    /// `output + lambda * derivative`.
    pub loss: f64,
    /// Output mismatch.
    pub output: f64,
    /// Directional-derivative mismatch (unweighted).
    pub derivative: f64,
}

/// How closely a student follows its teacher where an agent would use it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DistillEval {
    /// Latent points evaluated.
    pub points: usize,
    /// Root-mean-square student - teacher difference per image value.
    pub output_rms: f64,
    /// Largest absolute difference of any image value.
    pub output_max: f64,
    /// Median over points of `|J_s^T u - J_t^T u| / |J_t^T u|` in the
    /// supervised latents, with `u` the teacher's image at another random
    /// point minus its image at this one (an error image like the agent's).
    pub vjp_rel_median: f64,
    /// The same at the 90th percentile.
    pub vjp_rel_p90: f64,
    /// Median cosine between the student's and the teacher's VJP.
    pub vjp_cos_median: f64,
}

/// What a student learns from: a batched latent -> image map and the VJP of
/// its last batch with respect to the latents.
pub trait Teacher {
    /// Latent size.
    fn latent(&self) -> usize;
    /// Values per image.
    fn image_len(&self) -> usize;
    /// What it is, for error messages.
    fn describe(&self) -> String;
    /// Images of the `n` latents `z` (row-major) into `out`.
    fn forward(&mut self, z: &[f32], n: usize, out: &mut [f32]) -> Result<()>;
    /// `J(z)^T u` for each latent of the last `forward`, into `out`.
    fn vjp_input(&mut self, upstream: &[f32], out: &mut [f32]) -> Result<()>;
}

impl<T: Teacher + ?Sized> Teacher for Box<T> {
    fn latent(&self) -> usize {
        (**self).latent()
    }
    fn image_len(&self) -> usize {
        (**self).image_len()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn forward(&mut self, z: &[f32], n: usize, out: &mut [f32]) -> Result<()> {
        (**self).forward(z, n, out)
    }
    fn vjp_input(&mut self, upstream: &[f32], out: &mut [f32]) -> Result<()> {
        (**self).vjp_input(upstream, out)
    }
}

/// A trained decoder as a teacher.
pub struct DecoderTeacher {
    /// The teacher's decoder.
    pub decoder: Decoder<f32>,
    ws: DecoderWorkspace<f32>,
}

impl DecoderTeacher {
    /// Wraps `decoder`, run with the parallelism `par`.
    pub fn new(decoder: Decoder<f32>, par: Par) -> Self {
        // the teacher only runs forward and its input VJP: same bits, less
        // memory traffic than a training workspace
        let mut ws = DecoderWorkspace::new(par);
        ws.set_input_vjp_only(true);
        DecoderTeacher { decoder, ws }
    }
}

impl Teacher for DecoderTeacher {
    fn latent(&self) -> usize {
        self.decoder.arch.latent
    }
    fn image_len(&self) -> usize {
        self.decoder.arch.image_len()
    }
    fn describe(&self) -> String {
        self.decoder.arch.to_string()
    }
    fn forward(&mut self, z: &[f32], n: usize, out: &mut [f32]) -> Result<()> {
        self.decoder.forward(z, n, &mut self.ws, out)
    }
    fn vjp_input(&mut self, upstream: &[f32], out: &mut [f32]) -> Result<()> {
        self.decoder.vjp_input(&mut self.ws, upstream, out)
    }
}

/// A student decoder learning from a teacher (see the module docs).
pub struct Distiller<T: Teacher = DecoderTeacher> {
    /// The student's trainer (AdamW moments, schedule, RNG, checkpoints).
    pub trainer: Trainer,
    /// The teacher.
    pub teacher: T,
    /// The latent box and the derivative term.
    pub config: DistillConfig,
    z: Vec<f32>,
    target: Vec<f32>,
    student: Vec<f32>,
    upstream: Vec<f32>,
}

impl<T: Teacher> Distiller<T> {
    /// A distiller for `student` (a trained or fresh VAE; its encoder is kept)
    /// learning from `teacher`. The optimiser settings and the seed come from
    /// `train` (its VAE loss terms are not used); `train.batch_size` is the
    /// number of latent pairs per step.
    pub fn new(
        student: Vae<f32>,
        teacher: T,
        train: TrainConfig,
        config: DistillConfig,
        par: Par,
    ) -> Result<Self> {
        Self::from_trainer(Trainer::from_vae(student, train, par)?, teacher, config)
    }

    /// Continues from a trainer restored from a distillation checkpoint.
    pub fn from_trainer(trainer: Trainer, teacher: T, config: DistillConfig) -> Result<Self> {
        let sa = &trainer.vae.arch;
        if sa.latent != teacher.latent() || sa.image_len() != teacher.image_len() {
            return Err(Error::ArchitectureMismatch {
                expected: format!("a teacher with the student's latents and image ({sa})"),
                found: teacher.describe(),
            });
        }
        config.validate(sa.latent)?;
        Ok(Distiller {
            trainer,
            teacher,
            config,
            z: vec![],
            target: vec![],
            student: vec![],
            upstream: vec![],
        })
    }

    /// One optimiser step of the student's decoder.
    pub fn step(&mut self) -> Result<DistillLoss> {
        let arch = &self.trainer.vae.arch;
        let (l, il) = (arch.latent, arch.image_len());
        let n = self.trainer.config.batch_size;
        let c = &self.config;
        let h = c.derivative_step;
        // rows 0..n: z_i; rows n..2n: z_i + h d_i
        self.z.resize(2 * n * l, 0.0);
        let rng = &mut self.trainer.state.rng;
        let (base, moved) = self.z.split_at_mut(n * l);
        for i in 0..n {
            let zi = &mut base[i * l..(i + 1) * l];
            for (j, v) in zi.iter_mut().enumerate() {
                *v = rng.uniform_range(c.latent_low[j], c.latent_high[j]) as f32;
            }
            let mut d = [0.0f64; MAX_DERIVATIVE_LATENTS];
            let k = c.derivative_latents;
            let mut norm = 0.0;
            while norm < 1e-6 {
                norm = 0.0;
                for dj in d.iter_mut().take(k) {
                    *dj = rng.normal();
                    norm += *dj * *dj;
                }
            }
            let norm = norm.sqrt();
            let mi = &mut moved[i * l..(i + 1) * l];
            mi.copy_from_slice(zi);
            for (mj, dj) in mi.iter_mut().zip(d.iter().take(k)) {
                *mj += (h * dj / norm) as f32;
            }
        }
        self.target.resize(2 * n * il, 0.0);
        self.student.resize(2 * n * il, 0.0);
        self.upstream.resize(2 * n * il, 0.0);
        self.teacher.forward(&self.z, 2 * n, &mut self.target)?;
        let (student_vae, ws, grads) = self.trainer.parts_for_distillation();
        student_vae
            .decoder
            .forward(&self.z, 2 * n, &mut ws.dec, &mut self.student)?;
        let (output, derivative) = pair_loss_and_upstream(
            &self.student,
            &self.target,
            n,
            c.derivative_weight,
            h,
            c.relative_floor,
            &mut self.upstream,
        );
        grads.fill_zero();
        student_vae
            .decoder
            .backward(&mut ws.dec, &self.upstream, None, &mut grads.decoder)?;
        let loss = output + c.derivative_weight * derivative;
        if !loss.is_finite() {
            return Err(Error::Data(format!(
                "non-finite distillation loss at step {}",
                self.trainer.state.step
            )));
        }
        self.trainer.apply_decoder_step();
        Ok(DistillLoss {
            loss,
            output,
            derivative,
        })
    }

    /// Compares student and teacher at `points` latents of the box drawn
    /// from `seed` (not the trainer's RNG: the same points at every call).
    pub fn evaluate(&mut self, points: usize, seed: u64) -> Result<DistillEval> {
        let arch = &self.trainer.vae.arch;
        let (l, il) = (arch.latent, arch.image_len());
        if points < 2 {
            return Err(Error::Config(format!(
                "evaluate on {points} points (need at least 2)"
            )));
        }
        let mut rng = crate::rng::Rng::new(seed);
        let mut z = vec![0.0f32; points * l];
        for zi in z.chunks_mut(l) {
            for (j, v) in zi.iter_mut().enumerate() {
                *v =
                    rng.uniform_range(self.config.latent_low[j], self.config.latent_high[j]) as f32;
            }
        }
        // the step's workspaces (a fresh paper-width one would cost more in
        // page faults than the evaluation's arithmetic); every step runs its
        // own forward passes first, so nothing cached here is reused
        let (student, ws, _) = self.trainer.parts_for_distillation();
        let s_ws = &mut ws.dec;
        let (mut t, mut s) = (vec![0.0f32; points * il], vec![0.0f32; points * il]);
        self.teacher.forward(&z, points, &mut t)?;
        student.decoder.forward(&z, points, s_ws, &mut s)?;
        let (mut sq, mut max) = (0.0f64, 0.0f64);
        for (&x, &y) in s.iter().zip(&t) {
            let d = (x - y).abs() as f64;
            sq += d * d;
            max = max.max(d);
        }
        // u_i = t(z_{i+1}) - t(z_i): the error of believing z_i while seeing z_{i+1}
        let mut u = vec![0.0f32; points * il];
        for i in 0..points {
            let other = (i + 1) % points;
            for k in 0..il {
                u[i * il + k] = t[other * il + k] - t[i * il + k];
            }
        }
        let (mut gt, mut gs) = (vec![0.0f32; points * l], vec![0.0f32; points * l]);
        self.teacher.vjp_input(&u, &mut gt)?;
        student.decoder.vjp_input(s_ws, &u, &mut gs)?;
        let k = self.config.derivative_latents;
        let (mut rel, mut cos) = (Vec::with_capacity(points), Vec::with_capacity(points));
        for i in 0..points {
            let (mut dd, mut tt, mut ss, mut ts) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
            for j in 0..k {
                let (x, y) = (gs[i * l + j] as f64, gt[i * l + j] as f64);
                dd += (x - y) * (x - y);
                tt += y * y;
                ss += x * x;
                ts += x * y;
            }
            if tt > 0.0 {
                rel.push((dd / tt).sqrt());
            }
            if tt > 0.0 && ss > 0.0 {
                cos.push(ts / (tt * ss).sqrt());
            }
        }
        if rel.is_empty() || cos.is_empty() {
            return Err(Error::Data(
                "the teacher's VJP is zero at every evaluation point".into(),
            ));
        }
        let pct = |v: &mut Vec<f64>, q: f64| -> f64 {
            v.sort_by(f64::total_cmp);
            v[((v.len() - 1) as f64 * q).round() as usize]
        };
        Ok(DistillEval {
            points,
            output_rms: (sq / (points * il) as f64).sqrt(),
            output_max: max,
            vjp_rel_median: pct(&mut rel, 0.5),
            vjp_rel_p90: pct(&mut rel, 0.9),
            vjp_cos_median: pct(&mut cos, 0.5),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::weights::Metadata;
    use crate::Architecture;
    use proptest::prelude::*;

    /// The distillation loss of the module docs, straight from its formula.
    fn loss_of(
        student: &[f64],
        target: &[f64],
        n: usize,
        lambda: f64,
        h: f64,
        floor: Option<f64>,
    ) -> f64 {
        let half = student.len() / 2;
        let il = half / n;
        let mut l = 0.0;
        for i in 0..n {
            let r = i * il..(i + 1) * il;
            let t: f64 = r
                .clone()
                .map(|k| ((target[half + k] - target[k]) / h).powi(2))
                .sum::<f64>()
                / il as f64;
            let w = floor.map_or(1.0, |tau| 1.0 / (il as f64 * (t + tau)));
            for k in r {
                let a = student[k] - target[k];
                let b = student[half + k] - target[half + k];
                l += (a * a + b * b) / (2.0 * n as f64);
                l += lambda * w * ((b - a) / h).powi(2) / (2.0 * n as f64);
            }
        }
        l
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// The upstream gradient is the derivative of the loss: central
        /// differences of a quadratic are exact up to rounding, so with
        /// step 1e-4 on values of order 1 (loss up to ~1e3 for h = 0.05)
        /// f64 rounding leaves about 1e-16 * 1e3 / 1e-4 = 1e-9 absolute;
        /// the tolerance 1e-6 (relative to the gradient's scale) has room.
        #[test]
        fn upstream_is_the_gradient_of_the_pair_loss(
            seed in any::<u64>(),
            n in 1usize..4,
            len in 1usize..6,
            lambda in 0.0f64..2.0,
            h in 0.05f64..0.5,
            floor in proptest::option::of(1e-3f64..1.0),
        ) {
            let mut rng = Rng::new(seed);
            let student: Vec<f64> = (0..2 * n * len).map(|_| rng.uniform_range(-1.0, 1.0)).collect();
            let target: Vec<f64> = (0..2 * n * len).map(|_| rng.uniform_range(-1.0, 1.0)).collect();
            let mut g = vec![0.0; student.len()];
            let (out, der) = pair_loss_and_upstream(&student, &target, n, lambda, h, floor, &mut g);
            let l0 = loss_of(&student, &target, n, lambda, h, floor);
            prop_assert!((out + lambda * der - l0).abs() <= 1e-9 * l0.abs().max(1.0));
            let scale = g.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for k in 0..student.len() {
                let e = 1e-4;
                let (mut up, mut down) = (student.clone(), student.clone());
                up[k] += e;
                down[k] -= e;
                let fd = (loss_of(&up, &target, n, lambda, h, floor)
                    - loss_of(&down, &target, n, lambda, h, floor))
                    / (2.0 * e);
                prop_assert!((fd - g[k]).abs() <= 1e-6 * scale, "entry {k}: fd {fd} vs {}", g[k]);
            }
        }
    }

    fn small(widths: Vec<usize>, seed: u64) -> Vae<f32> {
        let arch = Architecture::new(widths, 8, 8).unwrap();
        Vae::random(&arch, &mut Rng::new(seed)).unwrap()
    }

    fn distiller(seed: u64) -> Distiller {
        let teacher = DecoderTeacher::new(small(vec![8, 16, 16], 1).decoder, Par::Seq);
        let student = small(vec![4, 8, 8], 2);
        let mut train = TrainConfig::reference(8);
        train.batch_size = 16;
        train.lr = 3e-3;
        train.warmup_steps = 5;
        train.seed = seed;
        Distiller::new(
            student,
            teacher,
            train,
            DistillConfig::agent_box(8),
            Par::Seq,
        )
        .unwrap()
    }

    fn encoder_values(d: &Distiller) -> Vec<Vec<f32>> {
        let tensors = d.trainer.vae.encoder.tensors();
        tensors.iter().map(|t| t.data.to_vec()).collect()
    }

    #[test]
    fn distillation_brings_the_student_to_the_teacher_and_leaves_its_encoder_alone() {
        let mut d = distiller(3);
        let encoder_before = encoder_values(&d);
        let before = d.evaluate(64, 9).unwrap();
        let first = d.step().unwrap();
        let mut last = first;
        for _ in 0..150 {
            last = d.step().unwrap();
        }
        let after = d.evaluate(64, 9).unwrap();
        // a random student starts far from a random teacher (another
        // architecture and seed); 150 steps must close most of the output gap
        assert!(
            after.output_rms < 0.5 * before.output_rms,
            "{before:?} -> {after:?}"
        );
        assert!(last.loss < first.loss, "{first:?} -> {last:?}");
        assert!(
            after.vjp_rel_median < before.vjp_rel_median,
            "{before:?} -> {after:?}"
        );
        assert_eq!(
            encoder_before,
            encoder_values(&d),
            "the encoder took a step"
        );
        assert_eq!(d.trainer.state.step, 151);
    }

    #[test]
    fn a_student_equal_to_its_teacher_evaluates_as_exact() {
        let vae = small(vec![4, 8, 8], 5);
        let mut train = TrainConfig::reference(8);
        train.batch_size = 4;
        let mut d = Distiller::new(
            vae.clone(),
            DecoderTeacher::new(vae.decoder.clone(), Par::Seq),
            train,
            DistillConfig::agent_box(8),
            Par::Seq,
        )
        .unwrap();
        let e = d.evaluate(16, 1).unwrap();
        assert_eq!(e.output_rms, 0.0);
        assert_eq!(e.vjp_rel_median, 0.0);
        assert!((e.vjp_cos_median - 1.0).abs() < 1e-12);
        // and its loss is zero
        assert_eq!(d.step().unwrap().loss, 0.0);
    }

    #[test]
    fn a_boxed_teacher_teaches_what_it_wraps() {
        let run = |boxed: bool| {
            let vae = small(vec![4, 8, 8], 5);
            let decoder = small(vec![8, 16, 16], 1).decoder;
            let mut train = TrainConfig::reference(8);
            train.batch_size = 4;
            let teacher: Box<dyn Teacher> =
                Box::new(DecoderTeacher::new(decoder.clone(), Par::Seq));
            let config = DistillConfig::agent_box(8);
            let (loss, eval) = if boxed {
                let mut d = Distiller::new(vae, teacher, train, config, Par::Seq).unwrap();
                (d.step().unwrap().loss, d.evaluate(8, 2).unwrap())
            } else {
                let t = DecoderTeacher::new(decoder, Par::Seq);
                let mut d = Distiller::new(vae, t, train, config, Par::Seq).unwrap();
                (d.step().unwrap().loss, d.evaluate(8, 2).unwrap())
            };
            (
                loss.to_bits(),
                eval.output_rms.to_bits(),
                eval.vjp_rel_median.to_bits(),
            )
        };
        assert_eq!(run(true), run(false));
    }

    #[test]
    fn resuming_from_a_checkpoint_continues_bit_identically() {
        let mut straight = distiller(7);
        for _ in 0..6 {
            straight.step().unwrap();
        }
        let mut first = distiller(7);
        for _ in 0..3 {
            first.step().unwrap();
        }
        let bytes = first.trainer.checkpoint_bytes(&Metadata::new()).unwrap();
        let (trainer, _) = Trainer::from_checkpoint_bytes(&bytes, Par::Seq).unwrap();
        let teacher = DecoderTeacher::new(small(vec![8, 16, 16], 1).decoder, Par::Seq);
        let mut resumed =
            Distiller::from_trainer(trainer, teacher, DistillConfig::agent_box(8)).unwrap();
        for _ in 0..3 {
            resumed.step().unwrap();
        }
        let flat = |v: &Vae<f32>| -> Vec<u32> {
            v.tensors()
                .iter()
                .flat_map(|t| t.data.iter().map(|x| x.to_bits()))
                .collect()
        };
        assert_eq!(flat(&straight.trainer.vae), flat(&resumed.trainer.vae));
    }

    #[test]
    fn bad_boxes_and_teachers_are_errors() {
        let mut c = DistillConfig::agent_box(8);
        c.latent_low[2] = 5.0;
        assert!(c.validate(8).is_err());
        let mut c = DistillConfig::agent_box(8);
        c.derivative_step = 0.0;
        assert!(c.validate(8).is_err());
        let mut c = DistillConfig::agent_box(8);
        c.derivative_weight = f64::NAN;
        assert!(c.validate(8).is_err());
        let mut c = DistillConfig::agent_box(8);
        c.relative_floor = Some(0.0);
        assert!(c.validate(8).is_err());
        assert!(DistillConfig::agent_box(8).validate(7).is_err());
        // a teacher drawing another image size
        let teacher = DecoderTeacher::new(small(vec![4, 8, 8, 8], 1).decoder, Par::Seq);
        let student = small(vec![4, 8, 8], 2);
        let r = Distiller::new(
            student,
            teacher,
            TrainConfig::reference(8),
            DistillConfig::agent_box(8),
            Par::Seq,
        );
        assert!(r.is_err());
    }
}
