//! Finite-difference checks of every layer's input VJP and parameter
//! gradients, of the residual blocks, of the whole encoder and decoder, and
//! of a whole training step's loss gradient.
//!
//! All checks run in `f64` (the layers are generic over the scalar) and
//! compare directional derivatives: for a random unit direction `v`,
//! `<grad, v>` against the central difference `(L(x + h v) - L(x - h v)) / 2h`.
//! In f64 the truncation error is O(h^2) ~ 1e-10 and the rounding error is
//! ~1e-16 |L| / h, so for well-scaled losses the relative error of a correct
//! gradient is < 1e-7. A wrong term gives errors of order 1e-2..1.
//! The tolerance is 1e-5 relative (see `fd_err` for the scale it is relative to).
//!
//! ReLU kinks: a difference straddling a kink is wrong by up to the kink's
//! jump. The check takes the best of h = 1e-5, 1e-6, 1e-7, 1e-8; it can only
//! fail spuriously if some ReLU input lies within ~1e-8 of 0 along the
//! path, which for the few thousand ReLUs here has probability ~1e-5 per
//! case (and the proptest RNG is deterministic, so a pass is reproducible).
//!
//! Case counts: 256 per single layer, 64 per residual block kind and per
//! whole-network check and for the training step.

use aif_decoder::block::{BlockKind, ResBlock, ResBlockCache};
use aif_decoder::layers::*;
use aif_decoder::nets::TensorMut;
use aif_decoder::rng::Rng;
use aif_decoder::train::{loss_and_grad, BatchRef, TrainWorkspace};
use aif_decoder::{Architecture, DecoderWorkspace, EncoderWorkspace, Par, Vae};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRng, TestRunner};
use std::cell::Cell;

const TOL: f64 = 1e-5;
const HS: [f64; 4] = [1e-5, 1e-6, 1e-7, 1e-8];

fn randv(rng: &mut Rng, n: usize, scale: f64) -> Vec<f64> {
    (0..n).map(|_| rng.normal() * scale).collect()
}

fn unit(rng: &mut Rng, n: usize) -> Vec<f64> {
    let v = randv(rng, n, 1.0);
    let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt().max(1e-300);
    v.into_iter().map(|a| a / norm).collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn axpy(x: &[f64], h: f64, v: &[f64]) -> Vec<f64> {
    x.iter().zip(v).map(|(a, b)| a + h * b).collect()
}

/// Best relative error of `analytic` (= `<grad, v>` for a unit `v` in
/// `dim` dimensions) against central differences of `f`: the error
/// `|fd - analytic|` divided by `max(|analytic|, |fd|, |grad| / sqrt(dim))`
/// (the last is the typical size of a directional derivative) plus the
/// f64 noise allowance `1e-4 (1 + |L|)` (so that, at tolerance 1e-5, an
/// absolute difference of 1e-9 (1 + |L|) always passes: the f64 rounding
/// noise of a central difference at h >= 1e-8 with terms of size up to
/// 100 |L|).
fn fd_err(analytic: f64, grad_norm: f64, dim: usize, f: &dyn Fn(f64) -> f64) -> f64 {
    let typical = grad_norm / (dim.max(1) as f64).sqrt();
    let allowance = 1e-4 * (1.0 + f(0.0).abs());
    HS.iter()
        .map(|&h| {
            let fd = (f(h) - f(-h)) / (2.0 * h);
            if std::env::var_os("FD_DEBUG").is_some() {
                eprintln!("h {h:e} fd {fd:e} an {analytic:e}");
            }
            (fd - analytic).abs() / (analytic.abs().max(fd.abs()).max(typical) + allowance)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Something with parameter tensors.
trait Params: Clone {
    fn params(&mut self) -> Vec<TensorMut<'_, f64>>;
    fn randomize(&mut self, rng: &mut Rng) {
        for t in self.params() {
            for v in t.data.iter_mut() {
                *v = rng.normal() * 0.5
                    + if t.shape.len() == 1 && t.name.ends_with("weight") {
                        1.0
                    } else {
                        0.0
                    };
            }
        }
    }
}
macro_rules! impl_params {
    ($($t:ty),*) => {$(
        impl Params for $t {
            fn params(&mut self) -> Vec<TensorMut<'_, f64>> {
                let mut v = vec![];
                self.push_tensors_mut("", &mut v);
                v
            }
        }
    )*};
}
impl_params!(
    Linear<f64>,
    Conv2d<f64>,
    ConvTranspose2d<f64>,
    LayerNorm<f64>,
    ResBlock<f64>
);
impl Params for Vae<f64> {
    fn params(&mut self) -> Vec<TensorMut<'_, f64>> {
        self.tensors_mut()
    }
}

/// Checks input VJP and parameter gradients of `loss(model, x)` given the
/// analytic `(dx, param grads)`; returns the worse of the two errors.
fn check<M: Params>(
    model: &M,
    x: &[f64],
    rng: &mut Rng,
    loss: &dyn Fn(&M, &[f64]) -> f64,
    grads: &(Vec<f64>, Option<M>),
) -> f64 {
    let mut worst = 0.0f64;
    if !x.is_empty() && !grads.0.is_empty() {
        let vx = unit(rng, x.len());
        let an = dot(&grads.0, &vx);
        let gn = dot(&grads.0, &grads.0).sqrt();
        worst = worst.max(fd_err(an, gn, x.len(), &|h| loss(model, &axpy(x, h, &vx))));
    }
    if let Some(g) = &grads.1 {
        let mut g = g.clone();
        let mut m0 = model.clone();
        let total: usize = m0.params().iter().map(|t| t.data.len()).sum();
        let dir = unit(rng, total);
        let gflat: Vec<f64> = g.params().iter().flat_map(|t| t.data.to_vec()).collect();
        let an = dot(&gflat, &dir);
        let f = |h: f64| {
            let mut m = model.clone();
            let mut k = 0;
            for t in m.params() {
                for v in t.data.iter_mut() {
                    *v += h * dir[k];
                    k += 1;
                }
            }
            loss(&m, x)
        };
        let gn = dot(&gflat, &gflat).sqrt();
        worst = worst.max(fd_err(an, gn, total, &f));
    }
    worst
}

fn run(name: &str, cases: u32, f: impl Fn(&mut Rng) -> f64) {
    if let Some(seed) = std::env::var("FD_SEED")
        .ok()
        .and_then(|s| s.parse::<u64>().ok())
    {
        println!("{name}: seed {seed}: error {:.3e}", f(&mut Rng::new(seed)));
        return;
    }
    let config = Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner = TestRunner::new_with_rng(
        config.clone(),
        TestRng::deterministic_rng(config.rng_algorithm),
    );
    let worst = Cell::new(0.0f64);
    let result = runner.run(&any::<u64>(), |seed| {
        let mut rng = Rng::new(seed);
        let e = f(&mut rng);
        worst.set(worst.get().max(e));
        prop_assert!(
            e <= TOL,
            "relative FD error {e:.3e} > {TOL:.0e} (seed {seed})"
        );
        Ok(())
    });
    println!(
        "{name:<40} {cases:>4} cases, largest relative FD error {:.2e} (tol {TOL:.0e})",
        worst.get()
    );
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
}

fn zeros_like<M: Params>(m: &M) -> M {
    let mut z = m.clone();
    for t in z.params() {
        t.data.iter_mut().for_each(|v| *v = 0.0);
    }
    z
}

#[test]
fn fd_linear() {
    run("linear", 256, |rng| {
        let (ni, no, n) = (1 + rng.below(6), 1 + rng.below(6), 1 + rng.below(4));
        let mut m = Linear::<f64>::new(ni, no);
        m.randomize(rng);
        let x = randv(rng, ni * n, 1.0);
        let g = randv(rng, no * n, 1.0);
        let loss = |m: &Linear<f64>, x: &[f64]| {
            let mut y = vec![0.0; no * n];
            m.forward(x, n, &mut y, Par::Seq).unwrap();
            dot(&y, &g)
        };
        let mut dx = vec![0.0; ni * n];
        m.backward_input(&g, n, &mut dx, Par::Seq).unwrap();
        let mut gm = zeros_like(&m);
        m.backward_params(&x, &g, n, &mut gm, Par::Seq).unwrap();
        check(&m, &x, rng, &loss, &(dx, Some(gm)))
    });
}

#[test]
fn fd_conv2d() {
    run("conv2d (3x3 s1/s2, 1x1 s1/s2)", 256, |rng| {
        let (k, s, p) = [(3, 1, 1), (3, 2, 1), (1, 1, 0), (1, 2, 0)][rng.below(4)];
        let (ci, co, n, h, w) = (
            1 + rng.below(4),
            1 + rng.below(4),
            1 + rng.below(3),
            1 + rng.below(7),
            1 + rng.below(7),
        );
        let mut m = Conv2d::<f64>::new(ci, co, k, s, p);
        m.randomize(rng);
        let (ho, wo) = m.out_hw(h, w);
        let shape = BatchShape::new(n, h, w);
        let x = randv(rng, ci * n * h * w, 1.0);
        let g = randv(rng, co * n * ho * wo, 1.0);
        let loss = |m: &Conv2d<f64>, x: &[f64]| {
            let mut y = vec![0.0; co * n * ho * wo];
            m.forward(x, shape, &mut y, &mut vec![], Par::Seq).unwrap();
            dot(&y, &g)
        };
        let mut dx = vec![0.0; x.len()];
        let mut cols = vec![];
        m.backward_input(&g, shape, &mut dx, &mut cols, Par::Seq)
            .unwrap();
        let mut gm = zeros_like(&m);
        m.backward_params(&x, &g, shape, &mut gm, &mut cols, Par::Seq)
            .unwrap();
        check(&m, &x, rng, &loss, &(dx, Some(gm)))
    });
}

/// FD check of a random 4x4 stride-2 transposed convolution of the given
/// sizes; with `fused`, the fused backward (one im2col for both gradients,
/// two threads) must also equal the separate ones to 1e-12.
fn check_conv_transpose(rng: &mut Rng, (ci, co, n, h, w): Dims, fused: bool) -> f64 {
    let mut m = ConvTranspose2d::<f64>::new(ci, co, 4, 2, 1);
    m.randomize(rng);
    let (ho, wo) = m.out_hw(h, w);
    assert_eq!((ho, wo), (2 * h, 2 * w));
    let shape = BatchShape::new(n, h, w);
    let x = randv(rng, ci * n * h * w, 1.0);
    let g = randv(rng, co * n * ho * wo, 1.0);
    let loss = |m: &ConvTranspose2d<f64>, x: &[f64]| {
        let mut y = vec![0.0; co * n * ho * wo];
        m.forward(x, shape, &mut y, &mut vec![], Par::Seq).unwrap();
        dot(&y, &g)
    };
    let mut dx = vec![0.0; x.len()];
    let mut cols = vec![];
    m.backward_input(&g, shape, &mut dx, &mut cols, Par::Seq)
        .unwrap();
    let mut gm = zeros_like(&m);
    m.backward_params(&x, &g, shape, &mut gm, &mut cols, Par::Seq)
        .unwrap();
    if fused {
        let (mut dx2, mut gm2) = (vec![0.0; x.len()], zeros_like(&m));
        m.backward(&x, &g, shape, &mut dx2, &mut gm2, &mut cols, Par::rayon(2))
            .unwrap();
        let close = |a: &[f64], b: &[f64]| {
            a.iter()
                .zip(b)
                .all(|(u, v)| (u - v).abs() <= 1e-12 * (1.0 + u.abs()))
        };
        assert!(close(&dx, &dx2) && close(gm.weight(), gm2.weight()) && close(&gm.bias, &gm2.bias));
    }
    check(&m, &x, rng, &loss, &(dx, Some(gm)))
}

/// Channels in, channels out, batch, height, width.
type Dims = (usize, usize, usize, usize, usize);

#[test]
fn fd_conv_transpose2d() {
    run("conv_transpose2d 4x4 s2 p1", 256, |rng| {
        let dims = (
            1 + rng.below(4),
            1 + rng.below(4),
            1 + rng.below(3),
            1 + rng.below(5),
            1 + rng.below(5),
        );
        check_conv_transpose(rng, dims, false)
    });
}

#[test]
fn fd_conv_transpose2d_phases() {
    // w >= 16 and n * h * w >= 512: the forward runs by output phases
    // (see layers/tconv.rs)
    run("conv_transpose2d 4x4 s2 p1, phase path", 32, |rng| {
        let dims = (
            1 + rng.below(3),
            1 + rng.below(3),
            2,
            16 + rng.below(3),
            16 + rng.below(3),
        );
        check_conv_transpose(rng, dims, true)
    });
}

#[test]
fn fd_layer_norm() {
    run("positional layer norm", 256, |rng| {
        let (c, p) = (2 + rng.below(5), 1 + rng.below(10)); // c = 1 is degenerate (output = beta)
        let mut m = LayerNorm::<f64>::new(c);
        m.randomize(rng);
        let x = randv(rng, c * p, 1.5);
        let g = randv(rng, c * p, 1.0);
        let fwd = |m: &LayerNorm<f64>, x: &[f64]| {
            let (mut y, mut mean, mut r) = (vec![0.0; c * p], vec![0.0; p], vec![0.0; p]);
            m.forward(x, p, &mut y, &mut mean, &mut r).unwrap();
            (y, mean, r)
        };
        let loss = |m: &LayerNorm<f64>, x: &[f64]| dot(&fwd(m, x).0, &g);
        let (_, mean, r) = fwd(&m, &x);
        let xh = m.normalized(&x, &mean, &r, p).unwrap();
        let mut dx = vec![0.0; c * p];
        m.backward_input(
            &g,
            &x,
            &mean,
            &r,
            p,
            &mut dx,
            &mut vec![0.0; p],
            &mut vec![0.0; p],
        )
        .unwrap();
        let mut gm = zeros_like(&m);
        m.backward_params(&g, &xh, p, &mut gm).unwrap();
        check(&m, &x, rng, &loss, &(dx, Some(gm)))
    });
}

#[test]
fn fused_norm_parameter_gradients_equal_the_plain_sums_over_many_pixel_blocks() {
    // The fused backward sums the gamma/beta gradients block by block while
    // it stages each pixel block (the FD tests above have one block only).
    // Over several blocks, with and without the ReLU mask, serial and on
    // two threads, it must equal the plain per-channel sums of
    // `backward_params` (the ReLU case against the masked upstream) to
    // f64 rounding (1e-12 relative: only the grouping of the sums differs),
    // and the thread count must not change a bit.
    let mut rng = Rng::new(7);
    for &(c, p) in &[(20usize, 3000usize), (64, 700), (3, 5000)] {
        let mut m = LayerNorm::<f64>::new(c);
        m.randomize(&mut rng);
        let x = randv(&mut rng, c * p, 1.5);
        let g = randv(&mut rng, c * p, 1.0);
        let (mut y, mut mean, mut r) = (vec![0.0; c * p], vec![0.0; p], vec![0.0; p]);
        m.forward_fused(&x, p, &mut y, &mut mean, &mut r, true, Par::Seq)
            .unwrap();
        let xh = m.normalized(&x, &mean, &r, p).unwrap();
        for relu in [false, true] {
            let masked: Vec<f64> = g
                .iter()
                .zip(&y)
                .map(|(&gv, &yv)| if !relu || yv > 0.0 { gv } else { 0.0 })
                .collect();
            let mut plain = LayerNorm::<f64>::new(c);
            plain.gamma.fill(0.0);
            m.backward_params(&masked, &xh, p, &mut plain).unwrap();
            let mut results = Vec::new();
            for par in [Par::Seq, Par::rayon(2)] {
                let mut fused = LayerNorm::<f64>::new(c);
                fused.gamma.fill(0.0);
                let mut dx = vec![0.0; c * p];
                m.backward_fused(
                    &g,
                    relu.then_some(&y[..]),
                    &x,
                    &mean,
                    &r,
                    p,
                    &mut dx,
                    false,
                    Some(&mut fused),
                    par,
                )
                .unwrap();
                for (what, a, b) in [
                    ("gamma", &fused.gamma, &plain.gamma),
                    ("beta", &fused.beta, &plain.beta),
                ] {
                    for (ci, (u, v)) in a.iter().zip(b.iter()).enumerate() {
                        assert!(
                            (u - v).abs() <= 1e-12 * v.abs().max(1.0),
                            "c {c}, p {p}, relu {relu}: {what}[{ci}] {u} vs {v}"
                        );
                    }
                }
                results.push((fused, dx));
            }
            assert_eq!(
                results[0], results[1],
                "the thread count changed the result"
            );
        }
    }
}

/// Two norms of one input (the residual block's branches) through ReLUs.
#[derive(Clone)]
struct LnPair(LayerNorm<f64>, LayerNorm<f64>);
impl Params for LnPair {
    fn params(&mut self) -> Vec<TensorMut<'_, f64>> {
        let mut v = vec![];
        self.0.push_tensors_mut("a.", &mut v);
        self.1.push_tensors_mut("b.", &mut v);
        v
    }
}

#[test]
fn fd_layer_norm_pair() {
    run("paired layer norm + relu (shared stats)", 256, |rng| {
        let (c, p) = (2 + rng.below(5), 1 + rng.below(10));
        let mut m = LnPair(LayerNorm::new(c), LayerNorm::new(c));
        m.randomize(rng);
        let x = randv(rng, c * p, 1.5);
        let (g1, g2) = (randv(rng, c * p, 1.0), randv(rng, c * p, 1.0));
        let fwd = |m: &LnPair, x: &[f64]| {
            let (mut y1, mut y2) = (vec![0.0; c * p], vec![0.0; c * p]);
            let (mut mean, mut r) = (vec![0.0; p], vec![0.0; p]);
            m.0.forward_fused_pair(
                &m.1,
                x,
                p,
                &mut y1,
                &mut y2,
                &mut mean,
                &mut r,
                true,
                Par::Seq,
            )
            .unwrap();
            (y1, y2, mean, r)
        };
        let loss = |m: &LnPair, x: &[f64]| {
            let (y1, y2, _, _) = fwd(m, x);
            dot(&y1, &g1) + dot(&y2, &g2)
        };
        let (y1, y2, mean, r) = fwd(&m, &x);
        // the pair is the two single norms
        for (norm, y) in [(&m.0, &y1), (&m.1, &y2)] {
            let (mut ys, mut ms, mut rs) = (vec![0.0; c * p], vec![0.0; p], vec![0.0; p]);
            norm.forward_fused(&x, p, &mut ys, &mut ms, &mut rs, true, Par::Seq)
                .unwrap();
            assert_eq!((&ys, &ms, &rs), (y, &mean, &r));
        }
        let mut dx = vec![0.0; c * p];
        let mut gm = zeros_like(&m);
        {
            let LnPair(ga, gb) = &mut gm;
            m.0.backward_fused_pair(
                &m.1,
                &g1,
                Some(&y1),
                &g2,
                Some(&y2),
                &x,
                &mean,
                &r,
                p,
                &mut dx,
                false,
                Some(ga),
                Some(gb),
                Par::Seq,
            )
            .unwrap();
        }
        check(&m, &x, rng, &loss, &(dx, Some(gm)))
    });
}

#[test]
fn fd_parameter_free_layers() {
    // ReLU, nearest x2 upsampling, global average pooling (no parameters).
    run("relu, upsample x2, global avg pool", 256, |rng| {
        let (cn, h, w) = (1 + rng.below(5), 1 + rng.below(5), 1 + rng.below(5));
        let x = randv(rng, cn * h * w, 1.0);
        let dummy = Linear::<f64>::new(0, 0);
        let gr = randv(rng, cn * h * w, 1.0);
        let gu = randv(rng, cn * 4 * h * w, 1.0);
        let gp = randv(rng, cn, 1.0);
        let loss = |_: &Linear<f64>, x: &[f64]| {
            let mut r = x.to_vec();
            relu_inplace(&mut r);
            let mut u = vec![0.0; cn * 4 * h * w];
            upsample2_nearest(x, cn, h, w, &mut u, false).unwrap();
            let mut p = vec![0.0; cn];
            global_avg_pool(x, cn, h * w, &mut p).unwrap();
            dot(&r, &gr) + dot(&u, &gu) + dot(&p, &gp)
        };
        let mut r = x.clone();
        relu_inplace(&mut r);
        let mut dx = gr.clone();
        relu_backward_inplace(&mut dx, &r).unwrap();
        let mut du = vec![0.0; x.len()];
        upsample2_nearest_backward(&gu, cn, h, w, &mut du).unwrap();
        let mut dp = vec![0.0; x.len()];
        global_avg_pool_backward(&gp, cn, h * w, &mut dp).unwrap();
        let d: Vec<f64> = (0..x.len()).map(|i| dx[i] + du[i] + dp[i]).collect();
        check(&dummy, &x, rng, &loss, &(d, None))
    });
}

#[test]
fn fd_res_blocks() {
    for kind in [BlockKind::Up, BlockKind::Down, BlockKind::Same] {
        run(&format!("res-block {kind:?}"), 64, |rng| {
            let (ci, co, n) = (2 * (1 + rng.below(4)), 1 + rng.below(6), 1 + rng.below(2));
            let (h, w) = (1 + rng.below(4), 1 + rng.below(4));
            let mut m = ResBlock::<f64>::new(kind, ci, co);
            m.randomize(rng);
            let (ho, wo) = m.out_hw(h, w);
            let x = randv(rng, ci * n * h * w, 1.0);
            let g = randv(rng, co * n * ho * wo, 1.0);
            let loss = |m: &ResBlock<f64>, x: &[f64]| {
                let mut y = vec![0.0; co * n * ho * wo];
                m.forward(
                    x,
                    BatchShape::new(n, h, w),
                    &mut y,
                    &mut ResBlockCache::default(),
                    Par::Seq,
                )
                .unwrap();
                dot(&y, &g)
            };
            let mut cache = ResBlockCache::default();
            let mut y = vec![0.0; co * n * ho * wo];
            m.forward(&x, BatchShape::new(n, h, w), &mut y, &mut cache, Par::Seq)
                .unwrap();
            let mut dx = vec![0.0; x.len()];
            let mut gm = zeros_like(&m);
            m.backward(&x, &g, &mut dx, &mut cache, Some(&mut gm), Par::Seq)
                .unwrap();
            // the VJP-only path must give the same input gradient
            let mut dx2 = vec![0.0; x.len()];
            m.backward(&x, &g, &mut dx2, &mut cache, None, Par::Seq)
                .unwrap();
            assert_eq!(dx, dx2);
            check(&m, &x, rng, &loss, &(dx, Some(gm)))
        });
    }
}

fn small_arch(rng: &mut Rng) -> Architecture {
    let widths = match rng.below(3) {
        0 => vec![4, 8],
        1 => vec![4, 8, 8],
        _ => vec![4, 6, 8, 8], // (a width of 2 gives 1-channel norms: output = beta = 0 at init, exactly on a ReLU kink)
    };
    Architecture::new(widths, 2 + rng.below(6), 1 + rng.below(4)).unwrap()
}

#[test]
fn fd_decoder() {
    run("decoder (VJP wrt z and param grads)", 64, |rng| {
        let arch = small_arch(rng);
        let n = 1 + rng.below(3);
        let vae = Vae::<f64>::random(&arch, rng).unwrap();
        let z = randv(rng, n * arch.latent, 1.0);
        let g = randv(rng, n * arch.image_len(), 1.0);
        let loss = |v: &Vae<f64>, z: &[f64]| {
            let mut out = vec![0.0; n * arch.image_len()];
            v.decoder
                .forward(z, n, &mut DecoderWorkspace::new(Par::Seq), &mut out)
                .unwrap();
            dot(&out, &g)
        };
        let mut ws = DecoderWorkspace::new(Par::Seq);
        let mut out = vec![0.0; n * arch.image_len()];
        vae.decoder.forward(&z, n, &mut ws, &mut out).unwrap();
        let mut gz = vec![0.0; z.len()];
        vae.decoder.vjp_input(&mut ws, &g, &mut gz).unwrap();
        let mut grads = Vae::<f64>::zeros(&arch).unwrap();
        let mut gz2 = vec![0.0; z.len()];
        vae.decoder
            .backward(&mut ws, &g, Some(&mut gz2), &mut grads.decoder)
            .unwrap();
        assert_eq!(gz, gz2);
        check(&vae, &z, rng, &loss, &(gz, Some(grads)))
    });
}

#[test]
fn fd_encoder() {
    run("encoder (VJP wrt image and param grads)", 64, |rng| {
        let arch = small_arch(rng);
        let n = 1 + rng.below(3);
        let vae = Vae::<f64>::random(&arch, rng).unwrap();
        let l = arch.latent;
        let x: Vec<f64> = (0..n * arch.image_len()).map(|_| rng.uniform()).collect();
        let (gm, gl) = (randv(rng, n * l, 1.0), randv(rng, n * l, 1.0));
        let loss = |v: &Vae<f64>, x: &[f64]| {
            let (mut mu, mut ls) = (vec![0.0; n * l], vec![0.0; n * l]);
            v.encoder
                .forward(x, n, &mut EncoderWorkspace::new(Par::Seq), &mut mu, &mut ls)
                .unwrap();
            dot(&mu, &gm) + dot(&ls, &gl)
        };
        let mut ws = EncoderWorkspace::new(Par::Seq);
        let (mut mu, mut ls) = (vec![0.0; n * l], vec![0.0; n * l]);
        vae.encoder
            .forward(&x, n, &mut ws, &mut mu, &mut ls)
            .unwrap();
        let mut gx = vec![0.0; x.len()];
        vae.encoder.vjp_input(&mut ws, &gm, &gl, &mut gx).unwrap();
        let mut grads = Vae::<f64>::zeros(&arch).unwrap();
        vae.encoder
            .backward(&mut ws, &gm, &gl, None, &mut grads.encoder)
            .unwrap();
        check(&vae, &x, rng, &loss, &(gx, Some(grads)))
    });
}

#[test]
fn a_frozen_decoder_gives_the_encoder_the_same_gradient_and_itself_none() {
    // Holding the decoder fixed (fine-tuning the encoder) must not change
    // the encoder's gradient: the reconstruction term reaches it through the
    // decoder's latent VJP either way. Same arithmetic in the same order,
    // so equal to a rounding error of f64 accumulation (1e-12 relative).
    for seed in 0..16u64 {
        let rng = &mut Rng::new(seed);
        let arch = small_arch(rng);
        let n = 1 + rng.below(3);
        let l = arch.latent;
        let vae = Vae::<f64>::random(&arch, rng).unwrap();
        let images: Vec<f64> = (0..n * arch.image_len()).map(|_| rng.uniform()).collect();
        let labels = randv(rng, n * l, 0.7);
        let eps = randv(rng, n * l, 1.0);
        let prior: Vec<f64> = (0..l).map(|_| rng.uniform_range(0.1, 1.5)).collect();
        let grads_with = |decoder_gradients: bool| {
            let mut g = Vae::<f64>::zeros(&arch).unwrap();
            let batch = BatchRef {
                images: &images,
                targets: &images,
                labels: &labels,
                eps: &eps,
                noise_from: l,
                decoder_gradients,
            };
            let parts = loss_and_grad(
                &vae,
                &mut g,
                &mut TrainWorkspace::new(Par::Seq),
                &batch,
                &prior,
                0.5,
                1.0,
            )
            .unwrap();
            (parts, g)
        };
        let (full_loss, full) = grads_with(true);
        let (frozen_loss, frozen) = grads_with(false);
        assert_eq!(full_loss, frozen_loss, "seed {seed}: the loss changed");
        for (a, b) in full.encoder.tensors().iter().zip(frozen.encoder.tensors()) {
            let scale = a.data.iter().fold(1e-30f64, |m, v| m.max(v.abs()));
            let worst = a
                .data
                .iter()
                .zip(b.data)
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
            assert!(
                worst <= 1e-12 * scale,
                "seed {seed}, {}: encoder gradient differs by {worst:.3e} (scale {scale:.3e})",
                a.name
            );
        }
        assert!(
            frozen
                .decoder
                .tensors()
                .iter()
                .all(|t| t.data.iter().all(|&v| v == 0.0)),
            "seed {seed}: a frozen decoder received parameter gradients"
        );
    }
}

#[test]
fn fd_training_step() {
    // The gradient of the whole beta-VAE loss (reconstruction + KL through
    // the reparameterisation) with respect to every parameter.
    run("training loss gradient wrt parameters", 64, |rng| {
        let arch = small_arch(rng);
        let n = 1 + rng.below(3);
        let l = arch.latent;
        let vae = Vae::<f64>::random(&arch, rng).unwrap();
        let images: Vec<f64> = (0..n * arch.image_len()).map(|_| rng.uniform()).collect();
        let targets: Vec<f64> = images.iter().map(|v| v * 0.9 + 0.05).collect();
        let labels = randv(rng, n * l, 0.7);
        let eps = randv(rng, n * l, 1.0);
        let prior: Vec<f64> = (0..l).map(|_| rng.uniform_range(0.1, 1.5)).collect();
        let (rv, beta) = (rng.uniform_range(0.05, 2.0), rng.uniform_range(0.0, 3.0));
        // Half the cases train the last latents as noise (the decoder sees
        // prior samples there and they take no reconstruction gradient).
        let noise_from = if rng.below(2) == 0 {
            l
        } else {
            rng.below(l + 1)
        };
        let batch = BatchRef {
            images: &images,
            targets: &targets,
            labels: &labels,
            eps: &eps,
            noise_from,
            decoder_gradients: true,
        };
        let loss = |v: &Vae<f64>, _: &[f64]| {
            let mut g = Vae::<f64>::zeros(&arch).unwrap();
            loss_and_grad(
                v,
                &mut g,
                &mut TrainWorkspace::new(Par::Seq),
                &batch,
                &prior,
                rv,
                beta,
            )
            .unwrap()
            .loss
        };
        let mut grads = Vae::<f64>::zeros(&arch).unwrap();
        loss_and_grad(
            &vae,
            &mut grads,
            &mut TrainWorkspace::new(Par::Seq),
            &batch,
            &prior,
            rv,
            beta,
        )
        .unwrap();
        check(&vae, &[], rng, &loss, &(vec![], Some(grads)))
    });
}
