//! The layers: linear, 2-D convolution, 4x4 stride-2 transposed convolution,
//! positional norm (LayerNorm over channels at each pixel), ReLU, nearest x2
//! upsampling and global average pooling.
//!
//! # Layout
//!
//! Activations are stored **channel-major over the whole batch** ("CNHW"):
//! element `(n, c, y, x)` of a batch of `N` images of `C x H x W` lives at
//! `((c * N + n) * H + y) * W + x`. A `C x (N*H*W)` row-major matrix is then
//! exactly the activation, so a 1x1 convolution on a batch is one GEMM
//! `[out, in] x [in, N*H*W]`, and im2col/col2im produce and consume the same
//! layout. The public network API (encoder, decoder) takes and returns the
//! usual NCHW/row-major-per-sample buffers and converts at the edges.
//!
//! Every layer has a batched `forward`, a `backward_input` (the input
//! vector-Jacobian product, no parameter gradients) and a `backward_params`
//! that *accumulates* parameter gradients. Scratch buffers are passed in as
//! `&mut Vec<T>` and only grow, so repeated calls with the same batch size do
//! not allocate.
//!
//! The layers live in `linear.rs`, `conv.rs`, `tconv.rs` and `norm.rs`;
//! the element-wise layers and the products shared by the convolutions
//! are here. Where a SIMD kernel may take a call, the layer asks one
//! dispatch function of the crate's `kernels` module and takes its portable
//! path when that declines (see the crate docs on `AIF_DECODER_PORTABLE`).

use crate::error::check_len;
use crate::gemm::{gemm, gemm_raw, Op};
use crate::kernels::im2col::{im2col, Geom};
use crate::kernels::panels::Panels;
use crate::lazy_copy::LazyCopy;
use crate::par::{for_each, for_sample_chunks, SyncPtr};
use crate::{Result, Scalar};
use faer::Par;

/// Upper bound (elements) of an im2col buffer; larger batches are processed
/// in chunks of samples, each chunk still one GEMM. 2^18 values (1 MiB in
/// f32) keep a chunk's columns in the L2 cache between the GEMM and the
/// gather/scatter that produces or consumes them; much larger chunks slow
/// the transposed-conv VJP (docs/performance.md).
pub(crate) const COLS_CAP: usize = 1 << 18;

/// A batch of `n` images of `h x w` pixels: the shape of a convolution's
/// input (its channels are the layer's).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchShape {
    /// Images in the batch.
    pub n: usize,
    /// Rows of each image.
    pub h: usize,
    /// Columns of each image.
    pub w: usize,
}

impl BatchShape {
    /// `n` images of `h x w`.
    pub fn new(n: usize, h: usize, w: usize) -> Self {
        BatchShape { n, h, w }
    }
}

/// Grows `v` to at least `len` values (zeros), never shrinking it.
pub(crate) fn grow<T: Scalar>(v: &mut Vec<T>, len: usize) {
    if v.len() < len {
        v.resize(len, T::ZERO);
    }
}

/// The first `len` values of a workspace buffer, grown to hold them.
pub(crate) fn sized<T: Scalar>(v: &mut Vec<T>, len: usize) -> &mut [T] {
    grow(v, len);
    &mut v[..len]
}

/// Number of samples per chunk so that `rows_per_sample` elements per sample fit the cap.
pub(crate) fn chunk_samples(per_sample: usize, n: usize) -> usize {
    (COLS_CAP / per_sample.max(1)).clamp(1, n.max(1))
}

/// Where [`gemm_im2col`] finds its weight matrix.
#[derive(Clone, Copy)]
pub(crate) enum WeightAt<'a, T> {
    /// A slice of its own, with the copies derived from it.
    Slice(&'a [T], &'a WeightCopies<T>),
    /// The first `rows * kdim` elements of the working buffer (written
    /// there by the caller, e.g. permuted weights).
    Buffer,
}

/// `dst = weight . im2col(src)`: `dst` is `rows x n*hw` (row stride `n*hw`,
/// overwritten), `weight` is `rows x kdim` (row-major), and the im2col of
/// `src` with geometry `g` (`kdim x nc*hw` per chunk of `nc` samples, `n =
/// g.nt`, `hw = g.ho g.wo`, `kdim = g.c g.k g.k`) is built chunk by chunk
/// in `cols`, after the weights when they are kept there. The convolution
/// forward and both transposed-convolution input VJPs are this product.
pub(crate) fn gemm_im2col<T: Scalar>(
    src: &[T],
    g: &Geom,
    rows: usize,
    weight: WeightAt<'_, T>,
    dst: &mut [T],
    cols: &mut Vec<T>,
    par: Par,
) {
    let (n, hw, kdim) = (g.nt, g.ho * g.wo, g.c * g.k * g.k);
    // the raw writes below rely on it: checked once per call
    assert!(
        dst.len() >= rows * n * hw,
        "gemm_im2col: dst holds {} values, the product {}",
        dst.len(),
        rows * n * hw
    );
    let base = match weight {
        WeightAt::Slice(..) => 0,
        WeightAt::Buffer => rows * kdim,
    };
    let cn = chunk_samples(kdim * hw, n);
    let dp = SyncPtr(dst.as_mut_ptr());
    for_sample_chunks(
        par,
        n,
        cn,
        base,
        kdim * cn * hw,
        cols,
        T::ZERO,
        |n0, nc, shared, cols, ip| {
            let cols = &mut cols[..kdim * nc * hw];
            im2col(src, g, n0, nc, cols, ip);
            let w = match weight {
                WeightAt::Slice(w, copies) => copies.lhs(w, kdim),
                WeightAt::Buffer => Op::n(shared, kdim),
            };
            // SAFETY: `dst` (rows x n*hw, asserted above) is exclusively
            // borrowed, and the rows x nc*hw block at column n0*hw is this
            // chunk's alone.
            unsafe {
                gemm_raw(
                    dp.at(n0 * hw),
                    n * hw,
                    rows,
                    nc * hw,
                    kdim,
                    w,
                    Op::n(cols, nc * hw),
                    false,
                    ip,
                )
            };
        },
    );
}

/// The dual of [`gemm_im2col`]: per chunk of `nc` samples, `cols =
/// weight^T . src` (`weight`: `inner x kdim` row-major, with its
/// derived copies (see [`WeightCopies`]); `src`: `inner x n*hw`, row
/// stride `n*hw`; `cols`: `kdim x nc*hw`, with `n = g.nt`, `hw = g.ho
/// g.wo` and `kdim = g.c g.k g.k` of the col2im geometry `g`), handed to
/// `scatter(cols, n0, nc, par)`, which adds it into the destination (a
/// col2im) and must touch only samples `n0..n0 + nc`. The convolution input
/// VJP and the transposed-convolution forward are this product.
pub(crate) fn gemm_t_col2im<T: Scalar>(
    src: &[T],
    g: &Geom,
    inner: usize,
    (weight, copies): (&[T], &WeightCopies<T>),
    cols: &mut Vec<T>,
    par: Par,
    scatter: impl Fn(&[T], usize, usize, Par) + Sync,
) {
    let (n, hw, kdim) = (g.nt, g.ho * g.wo, g.c * g.k * g.k);
    let cn = chunk_samples(kdim * hw, n);
    for_sample_chunks(
        par,
        n,
        cn,
        0,
        kdim * cn * hw,
        cols,
        T::ZERO,
        |n0, nc, _, cols, ip| {
            let cols = &mut cols[..kdim * nc * hw];
            gemm(
                cols,
                nc * hw,
                kdim,
                nc * hw,
                inner,
                copies.lhs_t(weight, kdim, nc * hw),
                Op::n(&src[n0 * hw..], n * hw),
                false,
                ip,
            );
            scatter(cols, n0, nc, ip);
        },
    );
}

/// `y[o][..p] += bias[o]` for every channel `o`.
pub(crate) fn add_bias<T: Scalar>(y: &mut [T], bias: &[T], p: usize) {
    for (o, &b) in bias.iter().enumerate() {
        for v in &mut y[o * p..(o + 1) * p] {
            *v += b;
        }
    }
}

/// `gb[o] += sum of dy[o][0..p]`, each channel's sum one `f64` chain in
/// order of the pixels, from `-0.0` as `f64`'s `Sum`. Channels go in groups
/// of [`BIAS_GROUP`] whose chains advance together (one chain at a time
/// waits on the latency of every add; docs/performance.md), the groups
/// shared between the threads of `par`; each channel's chain is
/// unchanged, so are the bits.
pub(crate) fn accumulate_bias_grad<T: Scalar>(gb: &mut [T], dy: &[T], p: usize, par: Par) {
    let c = gb.len();
    let gp = SyncPtr(gb.as_mut_ptr());
    for_each(par, c.div_ceil(BIAS_GROUP), c * p, |grp| {
        let c0 = grp * BIAS_GROUP;
        let cn = BIAS_GROUP.min(c - c0);
        // A short last group reads its first row again in the missing
        // places (those sums are dropped): one fixed-width loop, whose
        // chains the compiler interleaves (a loop of `cn` is slower).
        let rows: [&[T]; BIAS_GROUP] = std::array::from_fn(|k| {
            let o = c0 + if k < cn { k } else { 0 };
            &dy[o * p..(o + 1) * p]
        });
        let mut s = [-0.0f64; BIAS_GROUP];
        #[allow(clippy::needless_range_loop)] // pixel-major across the rows
        for i in 0..p {
            for k in 0..BIAS_GROUP {
                s[k] += rows[k][i].to_f64();
            }
        }
        // SAFETY: c0 + cn <= c = gb.len() (`cn` is clamped), `gb` is borrowed
        // exclusively, and group `grp` alone takes entries c0..c0 + cn.
        let g = unsafe { gp.slice(c0, cn) };
        for (gv, &sk) in g.iter_mut().zip(&s) {
            *gv += T::from_f64(sk);
        }
    });
}

/// Channels whose bias-gradient sums run side by side.
const BIAS_GROUP: usize = 8;

/// The copies derived from a layer's weight matrix `W`: its transpose
/// `W^T` (row-major) and the panels of `W` and of `W^T` for the
/// few-column products ([`crate::kernels::panels`]). Each is made on first use and
/// all are kept until the weight is next borrowed mutably (the layers'
/// `weight_mut` and `tensors_mut` reset them together, and the weight
/// itself is private, so no stale copy can be read).
///
/// Why the transpose: the products by `W^T` (the input VJPs of the linear
/// and convolution layers, and the transposed convolution's forward) would
/// otherwise read `W` transposed in place, which faer multiplies markedly
/// slower than the same matrix stored row-major (`examples/gemm_orientation`;
/// figures in docs/performance.md). faer's kernels sum every element over
/// the depth in the same order whatever the storage of `lhs`, so the copy
/// changes no bit (the unit test
/// `transposed_copy_has_the_bits_of_the_in_place_read`).
///
/// Only products of at least [`TRANSPOSED_COPY_MIN_N`] columns use the
/// copy. A batch-1 pass, whose largest weights meet 4 or 16 columns
/// (blocks 0 and 1), is bound by the bandwidth of the weights, and a second
/// row-major copy read by faer makes it slower; it reads the weights'
/// panels instead, streamed by a kernel of its own.
#[derive(Clone, Default, PartialEq, Debug)]
pub(crate) struct WeightCopies<T> {
    /// `W^T`, row-major.
    transposed: LazyCopy<T>,
    /// `W` packed for the few-column products.
    panels: Panels<T>,
    /// `W^T` packed for the few-column products.
    transposed_panels: Panels<T>,
}

/// Fewest columns of a product by `W^T` that uses [`WeightCopies`]'
/// transposed copy (more than the few-column products of batch 1 in
/// blocks 0 and 1).
const TRANSPOSED_COPY_MIN_N: usize = 17;

impl<T: Scalar> WeightCopies<T> {
    /// `W^T` (`cols x rows`, row-major) of `weight` (`rows x cols`,
    /// row-major, `rows = weight.len() / cols`), made on the first call.
    pub(crate) fn of(&self, weight: &[T], cols: usize) -> &[T] {
        self.transposed.get_or_make(|| {
            let cols = cols.max(1);
            let rows = weight.len() / cols;
            let mut t = vec![T::ZERO; rows * cols];
            for (r, row) in weight.chunks_exact(cols).enumerate() {
                for (c, &v) in row.iter().enumerate() {
                    t[c * rows + r] = v;
                }
            }
            t
        })
    }

    /// `W` as the `lhs` of a product, for `weight` (`rows x cols`,
    /// row-major), with its panels for the few-column products.
    pub(crate) fn lhs<'a>(&'a self, weight: &'a [T], cols: usize) -> Op<'a, T> {
        Op::n(weight, cols).with_panels(&self.panels)
    }

    /// `W^T` as the `lhs` of a product with `n` columns, for `weight`
    /// (`rows x cols`, row-major): the transposed copy when the product has
    /// more than [`TRANSPOSED_COPY_MIN_N`]` - 1` columns, else `weight` read
    /// transposed in place (the copy is then not made), with the panels of
    /// `W^T` for the few-column products.
    pub(crate) fn lhs_t<'a>(&'a self, weight: &'a [T], cols: usize, n: usize) -> Op<'a, T> {
        if n >= TRANSPOSED_COPY_MIN_N {
            Op::n(self.of(weight, cols), weight.len() / cols.max(1))
        } else {
            Op::t(weight, cols).with_panels(&self.transposed_panels)
        }
    }

    /// Forgets every copy (the weight is about to change).
    pub(crate) fn reset(&mut self) {
        self.transposed.reset();
        self.panels.reset();
        self.transposed_panels.reset();
    }
}

/// The weight accessors of a layer whose weight has [`WeightCopies`]:
/// every mutable borrow drops the copies.
macro_rules! weight_accessors {
    ($ty:ident, $layout:literal) => {
        impl<T: Scalar> $ty<T> {
            #[doc = concat!("The weight `", $layout, "`, row-major.")]
            pub fn weight(&self) -> &[T] {
                &self.weight
            }

            /// The weight, to change (drops the copies derived from it).
            pub fn weight_mut(&mut self) -> &mut Vec<T> {
                self.copies.reset();
                &mut self.weight
            }

            /// `(weight, bias)`, to change (drops the copies derived from it).
            pub fn tensors_mut(&mut self) -> [&mut Vec<T>; 2] {
                self.copies.reset();
                [&mut self.weight, &mut self.bias]
            }
        }
    };
}

// (declared after `weight_accessors!`, which the layers' modules use)
mod conv;
mod linear;
mod norm;
mod tconv;

pub use conv::Conv2d;
pub use linear::Linear;
pub use norm::LayerNorm;
pub use tconv::ConvTranspose2d;

/// ReLU in place: `x = max(x, 0)`.
pub fn relu_inplace<T: Scalar>(x: &mut [T]) {
    for v in x {
        *v = v.max_s(T::ZERO);
    }
}

/// ReLU VJP in place given the ReLU's *output* `y`: `dy *= (y > 0)`
/// (the gradient is 1 where the input is > 0, and input > 0 iff output > 0).
pub fn relu_backward_inplace<T: Scalar>(dy: &mut [T], y: &[T]) -> Result<()> {
    check_len("relu grad", y.len(), dy.len())?;
    for (d, &v) in dy.iter_mut().zip(y) {
        if v <= T::ZERO {
            *d = T::ZERO;
        }
    }
    Ok(())
}

/// Nearest-neighbour x2 upsampling of CNHW `x [c][n][h][w]`, *added* into
/// `y [c][n][2h][2w]` when `accumulate`, else written.
pub fn upsample2_nearest<T: Scalar>(
    x: &[T],
    cn: usize,
    h: usize,
    w: usize,
    y: &mut [T],
    accumulate: bool,
) -> Result<()> {
    check_len("upsample input", cn * h * w, x.len())?;
    check_len("upsample output", cn * 4 * h * w, y.len())?;
    let w2 = 2 * w;
    for i in 0..cn {
        let src = &x[i * h * w..(i + 1) * h * w];
        let dst = &mut y[i * 4 * h * w..(i + 1) * 4 * h * w];
        for yy in 0..2 * h {
            let srow = &src[(yy / 2) * w..(yy / 2 + 1) * w];
            let drow = &mut dst[yy * w2..(yy + 1) * w2];
            if accumulate {
                for (pair, &v) in drow.chunks_exact_mut(2).zip(srow) {
                    pair[0] += v;
                    pair[1] += v;
                }
            } else {
                for (pair, &v) in drow.chunks_exact_mut(2).zip(srow) {
                    pair[0] = v;
                    pair[1] = v;
                }
            }
        }
    }
    Ok(())
}

/// VJP of [`upsample2_nearest`]: `dx[c][n][y][x] = sum of the 2x2 block of dy`.
pub fn upsample2_nearest_backward<T: Scalar>(
    dy: &[T],
    cn: usize,
    h: usize,
    w: usize,
    dx: &mut [T],
) -> Result<()> {
    check_len("upsample output grad", cn * 4 * h * w, dy.len())?;
    check_len("upsample input grad", cn * h * w, dx.len())?;
    let w2 = 2 * w;
    for i in 0..cn {
        let src = &dy[i * 4 * h * w..(i + 1) * 4 * h * w];
        let dst = &mut dx[i * h * w..(i + 1) * h * w];
        for yy in 0..h {
            let top = &src[2 * yy * w2..(2 * yy + 1) * w2];
            let bottom = &src[(2 * yy + 1) * w2..(2 * yy + 2) * w2];
            let drow = &mut dst[yy * w..(yy + 1) * w];
            for ((d, t), b) in drow
                .iter_mut()
                .zip(top.chunks_exact(2))
                .zip(bottom.chunks_exact(2))
            {
                *d = t[0] + t[1] + b[0] + b[1];
            }
        }
    }
    Ok(())
}

/// Global average pool of CNHW `x [c][n][hw]` into `y [c][n]`.
pub fn global_avg_pool<T: Scalar>(x: &[T], cn: usize, hw: usize, y: &mut [T]) -> Result<()> {
    check_len("avg-pool input", cn * hw, x.len())?;
    check_len("avg-pool output", cn, y.len())?;
    let inv = T::from_f64(1.0 / hw as f64);
    for (i, o) in y.iter_mut().enumerate() {
        let mut s = T::ZERO;
        for &v in &x[i * hw..(i + 1) * hw] {
            s += v;
        }
        *o = s * inv;
    }
    Ok(())
}

/// VJP of [`global_avg_pool`]: `dx = dy / hw` broadcast.
pub fn global_avg_pool_backward<T: Scalar>(
    dy: &[T],
    cn: usize,
    hw: usize,
    dx: &mut [T],
) -> Result<()> {
    check_len("avg-pool output grad", cn, dy.len())?;
    check_len("avg-pool input grad", cn * hw, dx.len())?;
    let inv = T::from_f64(1.0 / hw as f64);
    for (i, &d) in dy.iter().enumerate() {
        dx[i * hw..(i + 1) * hw].fill(d * inv);
    }
    Ok(())
}

/// Converts `n` samples of `c x hw` from NCHW (per-sample row-major) to CNHW.
pub fn nchw_to_cnhw<T: Copy>(src: &[T], n: usize, c: usize, hw: usize, dst: &mut [T]) {
    for ni in 0..n {
        for ci in 0..c {
            dst[(ci * n + ni) * hw..(ci * n + ni + 1) * hw]
                .copy_from_slice(&src[(ni * c + ci) * hw..(ni * c + ci + 1) * hw]);
        }
    }
}

/// Converts `n` samples of `c x hw` from CNHW to NCHW.
pub fn cnhw_to_nchw<T: Copy>(src: &[T], n: usize, c: usize, hw: usize, dst: &mut [T]) {
    for ni in 0..n {
        for ci in 0..c {
            dst[(ni * c + ci) * hw..(ni * c + ci + 1) * hw]
                .copy_from_slice(&src[(ci * n + ni) * hw..(ci * n + ni + 1) * hw]);
        }
    }
}

/// Helpers of the layers' unit tests.
#[cfg(test)]
pub(crate) mod test_util {
    use crate::rng::Rng;

    /// `len` standard normals with the negative ones set to exactly zero
    /// (as a ReLU's outputs): half the values are `+0`.
    pub(crate) fn relu_normals(rng: &mut Rng, len: usize) -> Vec<f32> {
        (0..len).map(|_| (rng.normal() as f32).max(0.0)).collect()
    }

    /// Weights of both signs (a difference of two [`relu_normals`]), or,
    /// `negative`, all at most -0.25 (every product with a `+0` is `-0`).
    pub(crate) fn signed_weights(rng: &mut Rng, w: &mut [f32], negative: bool) {
        let pairs = relu_normals(rng, 2 * w.len());
        for (v, pair) in w.iter_mut().zip(pairs.chunks_exact(2)) {
            *v = pair[0] - pair[1];
            if negative {
                *v = -v.abs() - 0.25;
            }
        }
    }

    pub(crate) fn differing(a: &[f32], b: &[f32]) -> usize {
        a.iter()
            .zip(b)
            .filter(|(u, v)| u.to_bits() != v.to_bits())
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// [`WeightCopies`]' transposed copy rests on faer summing every element over the
    /// depth in the same order whatever the storage of `lhs`: the product
    /// with the row-major copy must have the bits of the product with the
    /// weight read transposed in place, for the decoder's shapes (wide,
    /// few-column, deep) and odd ones, on one thread and on two.
    #[test]
    fn transposed_copy_has_the_bits_of_the_in_place_read() {
        let mut rng = Rng::new(9);
        let shapes = [
            (4096usize, 64usize, 256usize),
            (2048, 128, 128),
            (1024, 256, 64),
            (32, 2048, 32),
            (512, 128, 256),
            (64, 32, 2048),
            (4096, 4, 256),
            (2048, 16, 128),
            (48, 17, 4096),
            (300, 7, 999),
            (27, 33, 5),
        ];
        for (m, n, k) in shapes {
            // the stored weight is `k x m` (as a transposed conv's `[in][out k k]`)
            let w: Vec<f32> = (0..k * m).map(|_| rng.normal() as f32).collect();
            let x: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
            let copy = WeightCopies::default();
            for par in [Par::Seq, Par::rayon(2)] {
                let (mut a, mut b) = (vec![0f32; m * n], vec![0f32; m * n]);
                gemm(&mut a, n, m, n, k, Op::t(&w, m), Op::n(&x, n), false, par);
                let lhs = Op::n(copy.of(&w, m), k);
                gemm(&mut b, n, m, n, k, lhs, Op::n(&x, n), false, par);
                let differing = a.iter().zip(&b).filter(|(p, q)| p.to_bits() != q.to_bits());
                assert_eq!(differing.count(), 0, "{m} x {n} x {k}, {par:?}");
            }
        }
    }

    /// [`accumulate_bias_grad`] runs channels side by side and on several
    /// threads; each channel must keep the bits of its own chain of `f64`
    /// additions in pixel order. Checked in `f64` with magnitudes spread
    /// over 2^-40..2^40, so that the sums round and another order of
    /// additions gives other bits (in `f32` the final rounding to `f32`
    /// hides most order changes, and sums of values of one scale are exact).
    #[test]
    fn bias_gradients_have_the_bits_of_one_chain_per_channel() {
        let mut rng = Rng::new(23);
        for (c, p) in [(1usize, 5usize), (7, 33), (8, 100), (20, 257), (64, 1024)] {
            let dy: Vec<f64> = (0..c * p)
                .map(|_| rng.normal() * (80.0 * rng.uniform() - 40.0).exp2())
                .collect();
            let start: Vec<f64> = (0..c).map(|_| rng.normal()).collect();
            let expected: Vec<f64> = (0..c)
                .map(|o| start[o] + dy[o * p..(o + 1) * p].iter().sum::<f64>())
                .collect();
            for par in [Par::Seq, Par::rayon(2)] {
                let mut gb = start.clone();
                accumulate_bias_grad(&mut gb, &dy, p, par);
                for (o, (a, e)) in gb.iter().zip(&expected).enumerate() {
                    assert_eq!(
                        a.to_bits(),
                        e.to_bits(),
                        "channel {o} of {c}, {p} pixels, {par:?}"
                    );
                }
            }
        }
    }
}
