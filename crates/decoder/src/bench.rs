//! Throughput benchmark of a decoder, the paper-size one by default.
//!
//! Per sample: forward and input VJP at batch 1 (the median of calls timed
//! one by one, each a forward then its VJP, as the agent steps, with their
//! mean beside it) and at a large batch (256), in one pass and in
//! whole-network chunks ([`crate::chunked`], as the agent runs it); the
//! achieved GFLOP/s (the forward costs [`Architecture::decoder_macs`]
//! multiply-accumulates per sample, 26.18 M for the paper's, and the VJP
//! the same again; 1 MAC = 2 FLOP); training images/s at the large batch;
//! and faer's f32 GEMM GFLOP/s on 2048 x 2048, measured in rounds beside
//! the chunked batch so that each ratio compares figures taken seconds
//! apart. The same rounds on one thread give one core against one core (a
//! diagnostic of what the second core adds, not a target).
//!
//! Run it with `cargo xtask bench decoder [--arch NAME] [--batch N]` or
//! `cargo run --release -p aif-decoder --example bench_decoder`. The
//! current figures, the targets ([`TARGETS`]) and the measurements behind
//! the decoder's design are in `docs/performance.md`.

use crate::chunked::{ChunkedDecoderWorkspace, DEFAULT_CHUNK};
use crate::nets::{DecoderWorkspace, Vae};
use crate::rng::Rng;
use crate::train::{TrainConfig, Trainer};
use crate::{Architecture, Result};
use faer::{Mat, Par};
use std::fmt;
use std::time::Instant;

/// What to measure.
#[derive(Clone, Debug)]
pub struct BenchConfig {
    /// Network (default: the paper's).
    pub arch: Architecture,
    /// Large batch size (default 256).
    pub batch: usize,
    /// Parallelism of the large-batch runs and of the GEMM reference.
    pub par_large: Par,
    /// Parallelism of the batch-1 run (two threads, as PyTorch's figure;
    /// a second batch-1 run on one thread is always reported beside it).
    pub par_small: Par,
    /// Minimum seconds spent per batch-1 measurement.
    pub min_seconds: f64,
    /// Repetitions of the large-batch forward/VJP and of the GEMM.
    pub reps: usize,
    /// Training steps timed (after one warm-up step).
    pub train_steps: usize,
    /// Samples per chunk of the chunked large-batch run
    /// ([`crate::chunked`], the path the agent uses).
    pub chunk: usize,
    /// GEMM size for the reference figure.
    pub gemm_n: usize,
    /// Rounds of (GEMM reference, chunked large batch) measured in turn;
    /// the report gives the round with the median ratio (the machines are
    /// noisy: a ratio from one round compares figures taken seconds apart).
    pub rounds: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig {
            arch: Architecture::paper(),
            batch: 256,
            par_large: Par::rayon(2),
            par_small: Par::rayon(2),
            min_seconds: 1.0,
            reps: 3,
            train_steps: 3,
            chunk: DEFAULT_CHUNK,
            gemm_n: 2048,
            rounds: 3,
        }
    }
}

/// Measured figures (times are per sample).
#[derive(Clone, Debug)]
pub struct BenchReport {
    /// Network measured.
    pub arch: Architecture,
    /// Large batch size.
    pub batch: usize,
    /// Forward MACs per sample.
    pub macs_per_sample: u64,
    /// Batch 1: forward, ms (median over the timed calls).
    pub b1_forward_ms: f64,
    /// Batch 1: input VJP, ms (median over the timed calls).
    pub b1_vjp_ms: f64,
    /// Batch 1: forward + VJP, ms, median over the timed calls (each call
    /// a forward then its VJP, as the agent steps).
    pub b1_median_total_ms: f64,
    /// Batch 1: forward + VJP, ms, mean over the same calls.
    pub b1_mean_total_ms: f64,
    /// Number of timed batch-1 calls.
    pub b1_calls: usize,
    /// Threads of the batch-1 run.
    pub b1_threads: usize,
    /// Batch 1 on one thread (`Par::Seq`): forward + VJP, ms (median over
    /// calls timed as for [`BenchReport::b1_median_total_ms`]).
    pub b1_seq_total_ms: f64,
    /// Large batch: forward, ms per sample.
    pub bn_forward_ms: f64,
    /// Large batch: input VJP, ms per sample.
    pub bn_vjp_ms: f64,
    /// Samples per chunk of the chunked run.
    pub chunk: usize,
    /// Large batch in whole-network chunks (one chunk per core, as the
    /// agent runs it): forward, ms per sample.
    pub bn_chunked_forward_ms: f64,
    /// The same: input VJP, ms per sample.
    pub bn_chunked_vjp_ms: f64,
    /// Every one-thread round's (GEMM GFLOP/s on one thread, chunked
    /// forward + VJP ms per sample on one thread): one core against one
    /// core, beside the two-core [`BenchReport::rounds`] the target uses.
    pub seq_rounds: Vec<(f64, f64)>,
    /// Training images per second at the large batch.
    pub train_images_per_s: f64,
    /// faer f32 GEMM GFLOP/s (n x n x n), of the median round.
    pub gemm_gflops: f64,
    /// Every round's (GEMM GFLOP/s, chunked forward + VJP ms per sample).
    pub rounds: Vec<(f64, f64)>,
}

impl BenchReport {
    /// Batch-1 forward + VJP, ms: the median over the timed calls (the
    /// figure the target uses; unlike a mean, it does not move with a few
    /// calls that other tenants of the machine preempt).
    pub fn b1_total_ms(&self) -> f64 {
        self.b1_median_total_ms
    }
    /// Large-batch forward + VJP, ms per sample.
    pub fn bn_total_ms(&self) -> f64 {
        self.bn_forward_ms + self.bn_vjp_ms
    }
    fn gflops(&self, ms: f64) -> f64 {
        2.0 * 2.0 * self.macs_per_sample as f64 / (ms * 1e-3) / 1e9
    }
    /// Chunked large-batch forward + VJP, ms per sample.
    pub fn bn_chunked_total_ms(&self) -> f64 {
        self.bn_chunked_forward_ms + self.bn_chunked_vjp_ms
    }
    /// Chunked large-batch forward + VJP GFLOP/s (the figure the targets use).
    pub fn bn_chunked_gflops(&self) -> f64 {
        self.gflops(self.bn_chunked_total_ms())
    }
    /// Every round's chunked large-batch GFLOP/s over that round's GEMM
    /// GFLOP/s (the reported figures are the median round's).
    pub fn round_ratios(&self) -> Vec<f64> {
        self.ratios(&self.rounds)
    }
    /// The same for the one-thread rounds ([`BenchReport::seq_rounds`]).
    pub fn seq_round_ratios(&self) -> Vec<f64> {
        self.ratios(&self.seq_rounds)
    }
    fn ratios(&self, rounds: &[(f64, f64)]) -> Vec<f64> {
        rounds.iter().map(|&(g, ms)| self.gflops(ms) / g).collect()
    }
    /// The one-thread round with the median ratio (NaN figures if there
    /// are no rounds; [`run`] always measures at least one).
    fn seq_median(&self) -> (f64, f64) {
        let costs: Vec<f64> = self.seq_rounds.iter().map(|&(g, ms)| g * ms).collect();
        median_index(&costs).map_or((f64::NAN, f64::NAN), |i| self.seq_rounds[i])
    }
    /// GEMM GFLOP/s on one thread, of the one-thread round with the median
    /// ratio.
    pub fn seq_gemm_gflops(&self) -> f64 {
        self.seq_median().0
    }
    /// Large batch in chunks on one thread (`Par::Seq`): forward + VJP, ms
    /// per sample, of the same round (shows how much the second core adds,
    /// and is robust to a busy machine).
    pub fn bn_seq_total_ms(&self) -> f64 {
        self.seq_median().1
    }
    /// Batch-1 forward + VJP GFLOP/s.
    pub fn b1_gflops(&self) -> f64 {
        self.gflops(self.b1_total_ms())
    }
    /// Large-batch forward + VJP GFLOP/s.
    pub fn bn_gflops(&self) -> f64 {
        self.gflops(self.bn_total_ms())
    }
}

/// PyTorch 2 (2 threads) on the project machine, paper-size decoder:
/// forward-plus-VJP ms per sample at batch 256 and at batch 1, and training
/// images/s at batch 256 (the report's comparison; docs/performance.md).
pub const PYTORCH_REFERENCE: (f64, f64, f64) = (4.09, 14.6, 119.0);

/// The decoder's speed targets: batch-256 forward + VJP at >= 60% of the
/// GEMM figure, batch-1 forward + VJP <= 2.5 ms, training >= 200 images/s.
pub const TARGETS: (f64, f64, f64) = (0.60, 2.5, 200.0);

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let g = self.gemm_gflops;
        writeln!(f, "decoder benchmark: {}", self.arch)?;
        writeln!(
            f,
            "  forward MACs per sample        {:.2} M (VJP the same again)",
            self.macs_per_sample as f64 / 1e6
        )?;
        writeln!(
            f,
            "  batch 1 ({} thread{}): forward {:.3} ms + VJP {:.3} ms; together {:.3} ms/sample  ({:.1} GFLOP/s, {:.0}% of GEMM)",
            self.b1_threads,
            if self.b1_threads == 1 { "" } else { "s" },
            self.b1_forward_ms,
            self.b1_vjp_ms,
            self.b1_total_ms(),
            self.b1_gflops(),
            100.0 * self.b1_gflops() / g
        )?;
        writeln!(
            f,
            "    (medians of {} calls, each a forward then its VJP; their mean {:.3} ms)",
            self.b1_calls, self.b1_mean_total_ms
        )?;
        writeln!(
            f,
            "  batch {}: forward {:.3} ms + VJP {:.3} ms = {:.3} ms/sample  ({:.1} GFLOP/s, {:.0}% of GEMM)",
            self.batch,
            self.bn_forward_ms,
            self.bn_vjp_ms,
            self.bn_total_ms(),
            self.bn_gflops(),
            100.0 * self.bn_gflops() / g
        )?;
        writeln!(
            f,
            "  batch {} in chunks of {} (one per core): forward {:.3} ms + VJP {:.3} ms = {:.3} ms/sample  ({:.1} GFLOP/s, {} of GEMM)",
            self.batch,
            self.chunk,
            self.bn_chunked_forward_ms,
            self.bn_chunked_vjp_ms,
            self.bn_chunked_total_ms(),
            self.bn_chunked_gflops(),
            percent_toward_zero(self.bn_chunked_gflops() / g)
        )?;
        if self.rounds.len() > 1 {
            writeln!(
                f,
                "    (median of {} rounds, each against its own GEMM figure: {})",
                self.rounds.len(),
                percents(&self.round_ratios())
            )?;
        }
        writeln!(
            f,
            "  batch 1 on one thread: {:.3} ms/sample  ({:.1} GFLOP/s)",
            self.b1_seq_total_ms,
            self.gflops(self.b1_seq_total_ms)
        )?;
        let (seq_gemm, seq_ms) = self.seq_median();
        let seq_gflops = self.gflops(seq_ms);
        writeln!(
            f,
            "  batch {} in chunks of {} on one thread: {:.3} ms/sample  ({:.1} GFLOP/s, {:.0}% of faer's one-thread GEMM, {:.1} GFLOP/s)",
            self.batch,
            self.chunk,
            seq_ms,
            seq_gflops,
            100.0 * seq_gflops / seq_gemm,
            seq_gemm
        )?;
        writeln!(
            f,
            "    (one core against one core, not the target; median of {} rounds: {})",
            self.seq_rounds.len(),
            percents(&self.seq_round_ratios())
        )?;
        writeln!(
            f,
            "  training at batch {}: {:.1} images/s",
            self.batch, self.train_images_per_s
        )?;
        writeln!(f, "  faer f32 GEMM reference:       {:.1} GFLOP/s", g)?;
        let (pt_bn, pt_b1, pt_train) = PYTORCH_REFERENCE;
        writeln!(
            f,
            "  vs PyTorch (2 threads): batch {} (chunked) x{:.2}, batch 1 x{:.2}, training x{:.2} (higher = faster)",
            self.batch,
            pt_bn / self.bn_chunked_total_ms(),
            pt_b1 / self.b1_total_ms(),
            self.train_images_per_s / pt_train
        )?;
        let (t_frac, t_b1, t_train) = TARGETS;
        let mark = |ok: bool| if ok { "met" } else { "not met" };
        let ratio = self.bn_chunked_gflops() / g;
        write!(
            f,
            "  targets: batch {} (chunked) >= {:.0}% of GEMM ({}: {}), batch 1 <= {} ms ({:.3} ms: {}), training >= {} img/s ({:.1}: {})",
            self.batch,
            100.0 * t_frac,
            percent_toward_zero(ratio),
            mark(ratio >= t_frac),
            t_b1,
            self.b1_total_ms(),
            mark(self.b1_total_ms() <= t_b1),
            t_train,
            self.train_images_per_s,
            mark(self.train_images_per_s >= t_train)
        )
    }
}

/// A ratio as a percentage with one decimal, rounded toward zero, so that
/// a figure just below a target (59.96% against 60%) never prints as the
/// target itself: what is printed is met exactly when the figure is
/// (for targets that are whole tenths of a percent).
pub fn percent_toward_zero(ratio: f64) -> String {
    format!("{:.1}%", (1000.0 * ratio).trunc() / 10.0)
}

/// Ratios as whole percentages, rounded toward zero as
/// [`percent_toward_zero`] (so a round listed beside a median never reads
/// higher than it), comma-separated.
pub fn percents(ratios: &[f64]) -> String {
    let each: Vec<String> = ratios
        .iter()
        .map(|r| format!("{:.0}%", (100.0 * r).trunc()))
        .collect();
    each.join(", ")
}

/// Seconds per call of `f` over `reps` calls after one warm-up call.
fn time<F: FnMut() -> Result<()>>(reps: usize, mut f: F) -> Result<f64> {
    f()?; // warm-up (sizes the workspaces)
    let reps = reps.max(1);
    let start = Instant::now();
    for _ in 0..reps {
        f()?;
    }
    Ok(start.elapsed().as_secs_f64() / reps as f64)
}

/// Seeded latents and upstream gradients of `batch` samples, and the
/// buffers for the decoder's outputs.
struct DecoderInputs {
    z: Vec<f32>,
    g: Vec<f32>,
    out: Vec<f32>,
    gz: Vec<f32>,
}

impl DecoderInputs {
    fn new(a: &Architecture, batch: usize) -> Self {
        let mut rng = Rng::new(1);
        DecoderInputs {
            z: (0..batch * a.latent).map(|_| rng.normal() as f32).collect(),
            g: (0..batch * a.image_len())
                .map(|_| rng.normal() as f32)
                .collect(),
            out: vec![0.0f32; batch * a.image_len()],
            gz: vec![0.0f32; batch * a.latent],
        }
    }
}

/// Batch-1 calls timed one by one, each a forward then its VJP.
struct CallTimes {
    forward_median_s: f64,
    vjp_median_s: f64,
    total_median_s: f64,
    total_mean_s: f64,
    calls: usize,
}

/// Times batch-1 calls (a forward, then its input VJP, as the agent steps)
/// one by one, for at least `min_seconds` and `min_calls` calls after one
/// warm-up call.
fn time_batch1_calls(
    vae: &Vae<f32>,
    par: Par,
    min_seconds: f64,
    min_calls: usize,
) -> Result<CallTimes> {
    let DecoderInputs {
        z,
        g,
        mut out,
        mut gz,
    } = DecoderInputs::new(&vae.arch, 1);
    let d = &vae.decoder;
    let mut ws = DecoderWorkspace::new(par);
    // (forward + input VJP only, as the agent runs it)
    ws.set_input_vjp_only(true);
    d.forward(&z, 1, &mut ws, &mut out)?;
    d.vjp_input(&mut ws, &g, &mut gz)?;
    let (mut fwd, mut vjp) = (Vec::new(), Vec::new());
    let start = Instant::now();
    while fwd.len() < min_calls.max(1) || start.elapsed().as_secs_f64() < min_seconds {
        let t0 = Instant::now();
        d.forward(&z, 1, &mut ws, &mut out)?;
        let t1 = Instant::now();
        d.vjp_input(&mut ws, &g, &mut gz)?;
        let t2 = Instant::now();
        fwd.push((t1 - t0).as_secs_f64());
        vjp.push((t2 - t1).as_secs_f64());
    }
    let mut total: Vec<f64> = fwd.iter().zip(&vjp).map(|(f, v)| f + v).collect();
    let total_mean_s = total.iter().sum::<f64>() / total.len() as f64;
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Ok(CallTimes {
        forward_median_s: median(&mut fwd),
        vjp_median_s: median(&mut vjp),
        total_median_s: median(&mut total),
        total_mean_s,
        calls: total.len(),
    })
}

/// Times `batch`-sample forward and VJP, in one pass or (with `chunk`) in
/// whole-network chunks; returns (forward s, VJP s) per call.
fn time_decoder(
    vae: &Vae<f32>,
    batch: usize,
    par: Par,
    chunk: Option<usize>,
    reps: usize,
) -> Result<(f64, f64)> {
    let DecoderInputs {
        z,
        g,
        mut out,
        mut gz,
    } = DecoderInputs::new(&vae.arch, batch);
    let d = &vae.decoder;
    if let Some(c) = chunk {
        let mut ws = ChunkedDecoderWorkspace::new(par, c)?;
        let tf = time(reps, || d.forward_chunked(&z, batch, &mut ws, &mut out))?;
        let tv = time(reps, || d.vjp_input_chunked(&mut ws, &g, &mut gz))?;
        return Ok((tf, tv));
    }
    let mut ws = DecoderWorkspace::new(par);
    // (forward + input VJP only, as the agent runs it)
    ws.set_input_vjp_only(true);
    let tf = time(reps, || d.forward(&z, batch, &mut ws, &mut out))?;
    let tv = time(reps, || d.vjp_input(&mut ws, &g, &mut gz))?;
    Ok((tf, tv))
}

/// faer f32 GEMM GFLOP/s on `n x n x n`.
pub fn gemm_gflops(n: usize, par: Par, reps: usize) -> f64 {
    let a = Mat::<f32>::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f32 * 0.1);
    let b = Mat::<f32>::from_fn(n, n, |i, j| ((i * 5 + j) % 13) as f32 * 0.1);
    let mut c = Mat::<f32>::zeros(n, n);
    faer::linalg::matmul::matmul(
        c.as_mut(),
        faer::Accum::Replace,
        a.as_ref(),
        b.as_ref(),
        1.0,
        par,
    );
    let start = Instant::now();
    for _ in 0..reps.max(1) {
        faer::linalg::matmul::matmul(
            c.as_mut(),
            faer::Accum::Replace,
            a.as_ref(),
            b.as_ref(),
            1.0,
            par,
        );
    }
    let t = start.elapsed().as_secs_f64() / reps.max(1) as f64;
    2.0 * (n as f64).powi(3) / t / 1e9
}

/// Index of the round whose decoder-to-GEMM ratio is the median, given
/// each round's `decoder seconds x GEMM GFLOP/s` (the ratio is
/// proportional to its inverse); `None` if there are no rounds.
fn median_index(costs: &[f64]) -> Option<usize> {
    let mut order: Vec<usize> = (0..costs.len()).collect();
    order.sort_by(|&i, &j| costs[j].total_cmp(&costs[i]));
    order.get(order.len() / 2).copied()
}

/// Runs the benchmark.
pub fn run(cfg: &BenchConfig) -> Result<BenchReport> {
    let a = &cfg.arch;
    let vae = Vae::<f32>::random(a, &mut Rng::new(0))?;
    let b1 = time_batch1_calls(&vae, cfg.par_small, cfg.min_seconds, 5)?;
    let b1_seq = time_batch1_calls(&vae, Par::Seq, cfg.min_seconds, 5)?;
    let (fnn, vn) = time_decoder(&vae, cfg.batch, cfg.par_large, None, cfg.reps)?;
    let bn = cfg.batch as f64;
    // (GEMM GFLOP/s, chunked forward s, chunked VJP s) per round
    let mut rounds = Vec::with_capacity(cfg.rounds.max(1));
    for _ in 0..cfg.rounds.max(1) {
        let g = gemm_gflops(cfg.gemm_n, cfg.par_large, cfg.reps);
        let (fc, vc) = time_decoder(&vae, cfg.batch, cfg.par_large, Some(cfg.chunk), cfg.reps)?;
        rounds.push((g, fc, vc));
    }
    let costs: Vec<f64> = rounds.iter().map(|&(g, f, v)| g * (f + v)).collect();
    // at least one round (rounds.max(1) above)
    let (gemm, fc, vc) = rounds[median_index(&costs).unwrap_or(0)];
    // the same rounds with one thread for both: (GEMM GFLOP/s, ms per sample)
    let mut seq_rounds = Vec::with_capacity(cfg.rounds.max(1));
    for _ in 0..cfg.rounds.max(1) {
        let g = gemm_gflops(cfg.gemm_n, Par::Seq, cfg.reps);
        let (f, v) = time_decoder(&vae, cfg.batch, Par::Seq, Some(cfg.chunk), cfg.reps.min(2))?;
        seq_rounds.push((g, (f + v) * 1e3 / cfg.batch as f64));
    }
    // training
    let mut tc = TrainConfig::reference(a.latent);
    tc.batch_size = cfg.batch;
    let mut trainer = Trainer::from_vae(vae, tc, cfg.par_large)?;
    let mut rng = Rng::new(2);
    let images: Vec<f32> = (0..cfg.batch * a.image_len())
        .map(|_| rng.uniform() as f32)
        .collect();
    let labels: Vec<f32> = (0..cfg.batch * a.latent)
        .map(|_| rng.normal() as f32)
        .collect();
    let tt = time(cfg.train_steps, || {
        trainer.step(&images, &labels).map(|_| ())
    })?;
    Ok(BenchReport {
        arch: a.clone(),
        batch: cfg.batch,
        macs_per_sample: a.decoder_macs(),
        b1_forward_ms: b1.forward_median_s * 1e3,
        b1_vjp_ms: b1.vjp_median_s * 1e3,
        b1_median_total_ms: b1.total_median_s * 1e3,
        b1_mean_total_ms: b1.total_mean_s * 1e3,
        b1_calls: b1.calls,
        b1_threads: crate::par::threads(cfg.par_small),
        b1_seq_total_ms: b1_seq.total_median_s * 1e3,
        bn_forward_ms: fnn * 1e3 / bn,
        bn_vjp_ms: vn * 1e3 / bn,
        chunk: cfg.chunk,
        bn_chunked_forward_ms: fc * 1e3 / bn,
        bn_chunked_vjp_ms: vc * 1e3 / bn,
        seq_rounds,
        train_images_per_s: bn / tt,
        gemm_gflops: gemm,
        rounds: rounds
            .iter()
            .map(|&(g, f, v)| (g, (f + v) * 1e3 / bn))
            .collect(),
    })
}

/// How the second half of a batch-1 pass's split products and loops runs
/// ([`pair_join_report`]).
pub use crate::par::{set_join_mode, JoinMode};

/// Batch-1 forward + input VJP on two threads with each [`JoinMode`], and
/// on one thread, timed in alternated rounds ([`pair_join_report`]).
#[derive(Clone, Debug)]
pub struct PairJoinReport {
    /// Forward MACs per sample of the decoder measured.
    pub macs: u64,
    /// Rounds measured.
    pub rounds: usize,
    /// Per mode (and `None` for one thread): the median over the rounds of
    /// each round's median ms per pass, and the median, smallest and
    /// largest of its ratios to the [`JoinMode::Helper`] figure of the same
    /// round.
    pub rows: Vec<(Option<JoinMode>, f64, [f64; 3])>,
}

/// Times a batch-1 pass (forward + input VJP, as the agent runs it) of
/// `arch` with random weights on two threads, with the second half of every
/// split product or loop run by each [`JoinMode`] in turn, and on one
/// thread, in `rounds` rounds of at least `min_seconds` per figure. The
/// mode is left at [`JoinMode::Helper`]. The decoder splits its batch-1
/// work in two only from `PAIR_MIN_PASS_MACS` (2^23) forward MACs, so only
/// the paper's width (26.2 M) exercises the modes.
pub fn pair_join_report(
    arch: &Architecture,
    min_seconds: f64,
    rounds: usize,
) -> Result<PairJoinReport> {
    let vae = Vae::<f32>::random(arch, &mut Rng::new(0))?;
    let modes = [
        Some(JoinMode::Helper),
        Some(JoinMode::RayonScope),
        Some(JoinMode::ThreadScope),
        None,
    ];
    let rounds = rounds.max(1);
    // ms per pass, [round][mode]
    let mut ms = vec![[0.0f64; 4]; rounds];
    for round in ms.iter_mut() {
        for (slot, mode) in round.iter_mut().zip(modes) {
            let par = match mode {
                Some(m) => {
                    set_join_mode(m);
                    Par::rayon(2)
                }
                None => Par::Seq,
            };
            let t = time_batch1_calls(&vae, par, min_seconds, 5);
            set_join_mode(JoinMode::Helper);
            *slot = t?.total_median_s * 1e3;
        }
    }
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let rows = modes
        .iter()
        .enumerate()
        .map(|(i, &mode)| {
            let ratios: Vec<f64> = ms.iter().map(|r| r[i] / r[0]).collect();
            let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = ratios.iter().copied().fold(0.0, f64::max);
            let m = med(ms.iter().map(|r| r[i]).collect());
            (mode, m, [med(ratios), lo, hi])
        })
        .collect();
    Ok(PairJoinReport {
        macs: arch.decoder_macs(),
        rounds,
        rows,
    })
}

impl fmt::Display for PairJoinReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "batch-1 forward + input VJP ({:.2} M MACs forward), median ms per pass, {} alternated rounds",
            self.macs as f64 / 1e6,
            self.rounds
        )?;
        for (mode, ms, [r, lo, hi]) in &self.rows {
            let what = match mode {
                Some(JoinMode::Helper) => "two threads, PairHelper (the decoder's)",
                Some(JoinMode::RayonScope) => "two threads, rayon::in_place_scope",
                Some(JoinMode::ThreadScope) => "two threads, std::thread::scope",
                None => "one thread",
            };
            writeln!(
                f,
                "  {what:<42} {ms:>7.3} ms   x{r:.2} of the PairHelper's ({lo:.2}-{hi:.2})"
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bench of a tiny decoder with `rounds` rounds (seconds to run).
    fn tiny_bench(rounds: usize) -> BenchConfig {
        BenchConfig {
            arch: Architecture::new(vec![4, 4, 8], 8, 8).unwrap(),
            batch: 4,
            min_seconds: 0.0,
            reps: 1,
            train_steps: 1,
            chunk: 2,
            gemm_n: 64,
            rounds,
            ..BenchConfig::default()
        }
    }

    #[test]
    fn percentages_just_below_a_target_do_not_print_as_the_target() {
        assert_eq!(percent_toward_zero(0.59996), "59.9%");
        assert_eq!(percent_toward_zero(0.6), "60.0%");
        assert_eq!(percent_toward_zero(0.60049), "60.0%");
        assert_eq!(percent_toward_zero(0.123456), "12.3%");
        assert_eq!(percent_toward_zero(1.0), "100.0%");
        assert_eq!(percents(&[0.59996, 0.6, 0.705]), "59%, 60%, 70%");
    }

    /// The targets line prints each figure beside its verdict, and a
    /// chunked ratio of 59.96% reads as below 60%, not as "60% (not met)".
    #[test]
    fn targets_line_shows_the_figure_it_judges() {
        let mut r = run(&tiny_bench(1)).unwrap();
        let targets = |r: &BenchReport| {
            r.to_string()
                .lines()
                .find(|l| l.contains("targets:"))
                .map(str::to_owned)
                .unwrap()
        };
        r.gemm_gflops = r.bn_chunked_gflops() / 0.59996;
        let below = targets(&r);
        assert!(below.contains("of GEMM (59.9%: not met)"), "{below}");
        r.gemm_gflops = r.bn_chunked_gflops() / 0.6125;
        let above = targets(&r);
        assert!(above.contains("of GEMM (61.2%: met)"), "{above}");
        let b1 = format!("({:.3} ms: ", r.b1_total_ms());
        assert!(above.contains(&b1), "{above}");
    }

    /// A tiny bench run: every figure positive and finite, the reported
    /// GEMM figure one of the rounds', and the rounds listed.
    #[test]
    fn bench_report_of_a_small_decoder() {
        let r = run(&tiny_bench(3)).unwrap();
        for v in [
            r.b1_total_ms(),
            r.b1_seq_total_ms,
            r.bn_total_ms(),
            r.bn_chunked_total_ms(),
            r.bn_seq_total_ms(),
            r.train_images_per_s,
            r.gemm_gflops,
        ] {
            assert!(v.is_finite() && v > 0.0, "figure {v}");
        }
        assert_eq!(r.rounds.len(), 3);
        // one core against one core: three rounds, the reported figure the
        // median round's, its GEMM one of the rounds'
        assert_eq!(r.seq_rounds.len(), 3);
        let mut seq = r.seq_round_ratios();
        seq.sort_by(f64::total_cmp);
        let seq_reported = r.gflops(r.bn_seq_total_ms()) / r.seq_gemm_gflops();
        assert!(
            (seq_reported - seq[1]).abs() <= 1e-12 * seq[1],
            "reported {seq_reported}, rounds {seq:?}"
        );
        assert!(r.seq_rounds.iter().any(|&(g, _)| g == r.seq_gemm_gflops()));
        assert!(r.rounds.iter().any(|&(g, _)| g == r.gemm_gflops));
        // the reported ratio is the median of the rounds' ratios
        let mut ratios = r.round_ratios();
        ratios.sort_by(f64::total_cmp);
        let reported = r.bn_chunked_gflops() / r.gemm_gflops;
        assert!(
            (reported - ratios[1]).abs() <= 1e-12 * ratios[1],
            "reported {reported}, rounds {ratios:?}"
        );
        let text = r.to_string();
        assert!(text.contains("median of 3 rounds"), "{text}");
        assert!(text.contains("batch 1 (2 threads)"), "{text}");
        assert!(text.contains("of faer's one-thread GEMM"), "{text}");
        // batch 1: medians of at least 5 timed calls, and their mean
        assert!(r.b1_calls >= 5, "{} calls", r.b1_calls);
        assert!(r.b1_mean_total_ms.is_finite() && r.b1_mean_total_ms > 0.0);
        assert!(
            text.contains(&format!("medians of {} calls", r.b1_calls)),
            "{text}"
        );
    }
}
