//! The 2-D convolution.

use super::{
    accumulate_bias_grad, add_bias, chunk_samples, gemm_im2col, gemm_t_col2im, grow, BatchShape,
    WeightAt, WeightCopies,
};
use crate::error::check_len;
use crate::gemm::{gemm, gemm_raw, Op};
use crate::kernels::im2col::{col2im, im2col, shift_add, Geom};
use crate::kernels::{self, NarrowShape};
use crate::par::{for_each, for_sample_chunks, SyncPtr};
use crate::{Result, Scalar};
use faer::Par;

/// Columns (pixels) per chunk of a pointwise convolution's GEMM.
const POINTWISE_COLS: usize = 4096;

/// 2-D convolution (cross-correlation), `W: [out, in, k, k]`, square kernel,
/// stride `stride`, zero padding `pad`. Covers 3x3/s1/"same", 3x3/s2/p1 and
/// 1x1 with stride 1 or 2.
#[derive(Clone, Debug, PartialEq)]
pub struct Conv2d<T> {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on each side.
    pub pad: usize,
    /// `[out][in][k][k]` row-major (see [`Conv2d::weight`]).
    weight: Vec<T>,
    /// `[out]`.
    pub bias: Vec<T>,
    copies: WeightCopies<T>,
}

impl<T: Scalar> Conv2d<T> {
    /// A zero-initialised layer.
    pub fn new(cin: usize, cout: usize, k: usize, stride: usize, pad: usize) -> Self {
        Conv2d {
            cin,
            cout,
            k,
            stride,
            pad,
            weight: vec![T::ZERO; cout * cin * k * k],
            bias: vec![T::ZERO; cout],
            copies: WeightCopies::default(),
        }
    }

    /// `W^T` (`[in][k][k]` by `[out]`) as the `lhs` of a product with `n`
    /// columns (see [`WeightCopies::lhs_t`]).
    fn weight_transposed(&self, n: usize) -> Op<'_, T> {
        self.copies
            .lhs_t(&self.weight, self.cin * self.k * self.k, n)
    }

    /// Output height and width for an `h x w` input.
    pub fn out_hw(&self, h: usize, w: usize) -> (usize, usize) {
        let s = self.stride.max(1);
        (
            (h + 2 * self.pad).saturating_sub(self.k) / s + 1,
            (w + 2 * self.pad).saturating_sub(self.k) / s + 1,
        )
    }

    /// Stride-1 "same" convolutions that narrow the channels (the decoder's
    /// last 3x3 conv, 32 -> 3) are cheaper computed on the output side: one
    /// GEMM to `cout*k*k` rows, then shifted adds (forward), and im2col of
    /// the narrow gradient (backward), instead of an im2col of `cin*k*k` rows.
    pub(crate) fn output_side(&self) -> bool {
        self.k > 1 && self.stride == 1 && 2 * self.pad + 1 == self.k && self.cout < self.cin
    }

    /// The shape for [`crate::kernels::narrow_conv`]'s direct kernels where they
    /// take this output-side convolution on `h x w` images (`f32` only,
    /// checked by the callers' casts): the same bits as the GEMM path.
    fn narrow_shape(&self, h: usize, w: usize) -> Option<NarrowShape> {
        let s = NarrowShape {
            cin: self.cin,
            cout: self.cout,
            k: self.k,
            h,
            w,
        };
        #[cfg(test)]
        if tests::GEMM_ONLY.with(|g| g.get()) {
            return None;
        }
        (self.output_side() && s.applies()).then_some(s)
    }

    pub(crate) fn pointwise(&self) -> bool {
        self.k == 1 && self.stride == 1 && self.pad == 0
    }

    fn geom(&self, n: usize, h: usize, w: usize) -> Geom {
        let (ho, wo) = self.out_hw(h, w);
        Geom {
            c: self.cin,
            nt: n,
            h,
            w,
            k: self.k,
            s: self.stride.max(1),
            p: self.pad,
            ho,
            wo,
        }
    }

    fn check_io(
        &self,
        x_len: usize,
        y_len: usize,
        n: usize,
        h: usize,
        w: usize,
        what: (&str, &str),
    ) -> Result<()> {
        let (ho, wo) = self.out_hw(h, w);
        check_len(what.0, self.cin * n * h * w, x_len)?;
        check_len(what.1, self.cout * n * ho * wo, y_len)
    }

    /// `y [cout][n*ho*wo] = conv(x [cin][n*h*w])` (CNHW layout).
    pub fn forward(
        &self,
        x: &[T],
        shape: BatchShape,
        y: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        self.check_io(x.len(), y.len(), n, h, w, ("conv2d input", "conv2d output"))?;
        let g = self.geom(n, h, w);
        let ohw = g.ho * g.wo;
        if self.output_side() {
            return self.forward_output_side(x, shape, y, cols, par);
        }
        if self.pointwise() {
            let yp = SyncPtr(y.as_mut_ptr());
            let cn = (POINTWISE_COLS / ohw).max(1);
            for_sample_chunks(par, n, cn, 0, 0, cols, T::ZERO, |n0, nc, _, _, ip| {
                // SAFETY: `y` holds cout * n * ohw elements (`check_io` above)
                // and is borrowed exclusively; the cout x nc*ohw block at column
                // n0*ohw is this chunk's alone.
                unsafe {
                    gemm_raw(
                        yp.at(n0 * ohw),
                        n * ohw,
                        self.cout,
                        nc * ohw,
                        self.cin,
                        self.copies.lhs(&self.weight, self.cin),
                        Op::n(&x[n0 * ohw..], n * h * w),
                        false,
                        ip,
                    )
                };
            });
        } else {
            let weight = WeightAt::Slice(&self.weight, &self.copies);
            gemm_im2col(x, &g, self.cout, weight, y, cols, par);
        }
        add_bias(y, &self.bias, n * ohw);
        Ok(())
    }

    /// A 1x1 stride-1 forward on one block of pixels: `y[o][p0 + j] =
    /// sum_i W[o][i] xb[i][j] + bias[o]` for `j < len`, with `xb [cin][len]`
    /// and `y` of row stride `p`: the sums and the bias of
    /// [`Conv2d::forward`] for those pixels, bit for bit.
    ///
    /// # Safety
    /// `yp` must be valid for `cout` rows of stride `p`, of which columns
    /// `p0..p0 + len` are the caller's own during the call; the layer must
    /// be pointwise and `xb` hold `cin * len` values.
    pub(crate) unsafe fn pointwise_block_forward(
        &self,
        xb: &[T],
        len: usize,
        yp: SyncPtr<T>,
        p: usize,
        p0: usize,
    ) {
        debug_assert!(self.pointwise() && xb.len() >= self.cin * len);
        // SAFETY: the caller guarantees `yp` valid for cout rows of stride p
        // with columns p0..p0 + len its own: exactly the block the GEMM writes
        // from `yp.at(p0)` and the bias loop's `slice(o * p + p0, len)` touch.
        unsafe {
            gemm_raw(
                yp.at(p0),
                p,
                self.cout,
                len,
                self.cin,
                self.copies.lhs(&self.weight, self.cin),
                Op::n(xb, len),
                false,
                Par::Seq,
            );
            for (o, &b) in self.bias.iter().enumerate() {
                for v in yp.slice(o * p + p0, len) {
                    *v += b;
                }
            }
        }
    }

    /// The input VJP of a 1x1 stride-1 conv for one block of pixels:
    /// `out[i][j] = sum_o W[o][i] dy[o][p0 + j]` (`out [cin][len]`, `dy`
    /// of row stride `p`), bit for bit [`Conv2d::backward_input`]'s.
    pub(crate) fn pointwise_block_vjp(
        &self,
        dy: &[T],
        p: usize,
        p0: usize,
        len: usize,
        out: &mut [T],
    ) {
        debug_assert!(self.pointwise());
        gemm(
            out,
            len,
            self.cin,
            len,
            self.cout,
            self.weight_transposed(len),
            Op::n(&dy[p0..], p),
            false,
            Par::Seq,
        );
    }

    /// The permuted weights of the output-side forward (`flip` false) or
    /// input VJP (`flip` true), in `out` (grown as needed).
    pub(crate) fn output_side_weights(&self, flip: bool, out: &mut Vec<T>) -> usize {
        let wlen = self.cout * self.k * self.k * self.cin;
        grow(out, wlen);
        self.permuted_weights(flip, &mut out[..wlen]);
        wlen
    }

    /// The output-side forward of samples `s0..s0 + ns` (of `n`, images
    /// `h x w`) from their input `xb [cin][ns*hw]`, with the weights of
    /// [`Conv2d::output_side_weights`]`(false)` and a scratch `t` of
    /// `cout k k ns hw` values: bit for bit [`Conv2d::forward`]'s output
    /// for those samples.
    ///
    /// # Safety
    /// `yp` must be valid for the `cout x n x hw` output, whose samples
    /// `s0..s0 + ns` are the caller's own during the call.
    pub(crate) unsafe fn output_side_block_forward(
        &self,
        wperm: &[T],
        xb: &[T],
        (n, h, w): (usize, usize, usize),
        (s0, ns): (usize, usize),
        yp: SyncPtr<T>,
        t: &mut [T],
    ) {
        let (k, hw) = (self.k, h * w);
        let okk = self.cout * k * k;
        let m = ns * hw;
        let shape = self.narrow_shape(h, w);
        // SAFETY: `yp` is valid for the cout x n x hw output with samples
        // s0..s0 + ns ours (this function's contract, passed on).
        if unsafe { kernels::narrow_forward_samples(shape, wperm, &self.bias, xb, (n, s0, ns), yp) }
        {
            return;
        }
        let t = &mut t[..okk * m];
        gemm(
            t,
            m,
            okk,
            m,
            self.cin,
            Op::n(wperm, self.cin),
            Op::n(xb, m),
            false,
            Par::Seq,
        );
        for o in 0..self.cout {
            // SAFETY: `yp` holds cout x n x hw (caller's contract), o < cout,
            // and samples s0..s0 + ns (m = ns hw values) of channel o are ours.
            let dst = unsafe { yp.slice((o * n + s0) * hw, m) };
            dst.fill(self.bias[o]);
            for s in 0..ns {
                for ky in 0..k {
                    for kx in 0..k {
                        let row = &t[((o * k + ky) * k + kx) * m + s * hw..][..hw];
                        let (dy, dx) = (
                            ky as isize - self.pad as isize,
                            kx as isize - self.pad as isize,
                        );
                        shift_add(row, &mut dst[s * hw..(s + 1) * hw], h, w, dy, dx);
                    }
                }
            }
        }
    }

    /// The output-side input VJP of samples `s0..s0 + ns` into `out
    /// [cin][ns*hw]`, with the weights of
    /// [`Conv2d::output_side_weights`]`(true)` and a scratch `cols` of
    /// `cout k k ns hw` values: bit for bit [`Conv2d::backward_input`]'s.
    pub(crate) fn output_side_block_vjp(
        &self,
        wperm_t: &[T],
        dy: &[T],
        (n, h, w): (usize, usize, usize),
        (s0, ns): (usize, usize),
        out: &mut [T],
        cols: &mut [T],
    ) {
        let hw = h * w;
        let okk = self.cout * self.k * self.k;
        let m = ns * hw;
        // the narrow kernel writes `out` through a raw pointer
        assert!(
            out.len() >= self.cin * m,
            "output-side VJP: out holds {} values, the gradient {}",
            out.len(),
            self.cin * m
        );
        let shape = self.narrow_shape(h, w);
        if kernels::narrow_vjp_samples(shape, wperm_t, dy, (n, s0, ns), out) {
            return;
        }
        let g = self.grad_geom(n, h, w);
        let cols = &mut cols[..okk * m];
        im2col(dy, &g, s0, ns, cols, Par::Seq);
        gemm(
            out,
            m,
            self.cin,
            m,
            okk,
            Op::n(wperm_t, okk),
            Op::n(cols, m),
            false,
            Par::Seq,
        );
    }

    /// Input VJP: `dx = conv(.)^T dy` (overwrites `dx`).
    pub fn backward_input(
        &self,
        dy: &[T],
        shape: BatchShape,
        dx: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        self.check_io(
            dx.len(),
            dy.len(),
            n,
            h,
            w,
            ("conv2d input grad", "conv2d output grad"),
        )?;
        let g = self.geom(n, h, w);
        let ohw = g.ho * g.wo;
        if self.output_side() {
            return self.backward_input_output_side(dy, shape, dx, cols, par);
        }
        let dxp = SyncPtr(dx.as_mut_ptr());
        if self.pointwise() {
            let cn = (POINTWISE_COLS / ohw).max(1);
            for_sample_chunks(par, n, cn, 0, 0, cols, T::ZERO, |n0, nc, _, _, ip| {
                // SAFETY: `dx` holds cin * n * hw elements (`check_io` above)
                // and is borrowed exclusively; the cin x nc*hw block at column
                // n0*hw is this chunk's alone.
                unsafe {
                    gemm_raw(
                        dxp.at(n0 * ohw),
                        n * ohw,
                        self.cin,
                        nc * ohw,
                        self.cout,
                        self.weight_transposed(nc * ohw),
                        Op::n(&dy[n0 * ohw..], n * ohw),
                        false,
                        ip,
                    )
                };
            });
            return Ok(());
        }
        gemm_t_col2im(
            dy,
            &g,
            self.cout,
            (&self.weight, &self.copies),
            cols,
            par,
            // SAFETY: `dx` holds g.c x g.nt x hw = cin * n * hw elements
            // (`check_io` above) and is borrowed exclusively; each chunk's
            // samples n0..n0+nc are its own.
            |cols, n0, nc, ip| unsafe { col2im(cols, &g, n0, nc, dxp, ip) },
        );
        Ok(())
    }

    /// Accumulates `grad.weight += dy (im2col x)^T`, `grad.bias += sum dy`.
    pub fn backward_params(
        &self,
        x: &[T],
        dy: &[T],
        shape: BatchShape,
        grad: &mut Conv2d<T>,
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        self.check_io(
            x.len(),
            dy.len(),
            n,
            h,
            w,
            ("conv2d input", "conv2d output grad"),
        )?;
        check_len("conv2d weight grad", self.weight.len(), grad.weight.len())?;
        check_len("conv2d bias grad", self.bias.len(), grad.bias.len())?;
        let g = self.geom(n, h, w);
        let ohw = g.ho * g.wo;
        let ckk = self.cin * self.k * self.k;
        if self.output_side() {
            return self.backward_params_output_side(x, dy, shape, grad, cols, par);
        }
        if self.pointwise() {
            gemm(
                grad.weight_mut(),
                self.cin,
                self.cout,
                self.cin,
                n * ohw,
                Op::n(dy, n * ohw),
                Op::t(x, n * ohw),
                true,
                par,
            );
        } else {
            let cn = chunk_samples(ckk * ohw, n);
            grow(cols, ckk * cn * ohw);
            let mut n0 = 0;
            while n0 < n {
                let nc = cn.min(n - n0);
                let cols = &mut cols[..ckk * nc * ohw];
                im2col(x, &g, n0, nc, cols, par);
                gemm(
                    grad.weight_mut(),
                    ckk,
                    self.cout,
                    ckk,
                    nc * ohw,
                    Op::n(&dy[n0 * ohw..], n * ohw),
                    Op::t(cols, nc * ohw),
                    true,
                    par,
                );
                n0 += nc;
            }
        }
        accumulate_bias_grad(&mut grad.bias, dy, n * ohw, par);
        Ok(())
    }
}

impl<T: Scalar> Conv2d<T> {
    /// Weights as `[(o*k + ky)*k + kx][i]` (or, `flip`ped, as
    /// `[i][(o*k + a)*k + b]` with `a = k-1-ky`, `b = k-1-kx`).
    fn permuted_weights(&self, flip: bool, out: &mut [T]) {
        let (k, ci, co) = (self.k, self.cin, self.cout);
        for o in 0..co {
            for i in 0..ci {
                for ky in 0..k {
                    for kx in 0..k {
                        let v = self.weight[((o * ci + i) * k + ky) * k + kx];
                        if flip {
                            out[i * co * k * k + (o * k + (k - 1 - ky)) * k + (k - 1 - kx)] = v;
                        } else {
                            out[((o * k + ky) * k + kx) * ci + i] = v;
                        }
                    }
                }
            }
        }
    }

    /// im2col of the output gradient with the flipped-kernel geometry.
    fn grad_geom(&self, n: usize, h: usize, w: usize) -> Geom {
        Geom {
            c: self.cout,
            nt: n,
            h,
            w,
            k: self.k,
            s: 1,
            p: self.k - 1 - self.pad,
            ho: h,
            wo: w,
        }
    }

    fn forward_output_side(
        &self,
        x: &[T],
        shape: BatchShape,
        y: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        let (k, hw) = (self.k, h * w);
        let okk = self.cout * k * k;
        let wlen = okk * self.cin;
        let cn = chunk_samples(okk * hw, n);
        grow(cols, wlen);
        self.permuted_weights(false, &mut cols[..wlen]);
        let shape = self.narrow_shape(h, w);
        if kernels::narrow_forward_batch(shape, &cols[..wlen], &self.bias, x, n, y, par) {
            return Ok(());
        }
        let yp = SyncPtr(y.as_mut_ptr());
        for_sample_chunks(
            par,
            n,
            cn,
            wlen,
            okk * cn * hw,
            cols,
            T::ZERO,
            |n0, nc, wr, t, ip| {
                let t = &mut t[..okk * nc * hw];
                gemm(
                    t,
                    nc * hw,
                    okk,
                    nc * hw,
                    self.cin,
                    Op::n(wr, self.cin),
                    Op::n(&x[n0 * hw..], n * hw),
                    false,
                    ip,
                );
                let t = &*t;
                for_each(ip, self.cout, okk * nc * hw, |o| {
                    // SAFETY: `y` holds cout * n * hw elements (`check_io` in
                    // `Conv2d::forward`), o < cout, and samples n0..n0+nc of
                    // channel o are this chunk's and this task's alone.
                    let dst = unsafe { yp.slice((o * n + n0) * hw, nc * hw) };
                    dst.fill(self.bias[o]);
                    for s in 0..nc {
                        for ky in 0..k {
                            for kx in 0..k {
                                let row = &t[((o * k + ky) * k + kx) * nc * hw + s * hw..][..hw];
                                let (dy, dx) = (
                                    ky as isize - self.pad as isize,
                                    kx as isize - self.pad as isize,
                                );
                                shift_add(row, &mut dst[s * hw..(s + 1) * hw], h, w, dy, dx);
                            }
                        }
                    }
                });
            },
        );
        Ok(())
    }

    fn backward_input_output_side(
        &self,
        dy: &[T],
        shape: BatchShape,
        dx: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        let k = self.k;
        let okk = self.cout * k * k;
        let wlen = okk * self.cin;
        grow(cols, wlen);
        self.permuted_weights(true, &mut cols[..wlen]);
        let shape = self.narrow_shape(h, w);
        if kernels::narrow_vjp_batch(shape, &cols[..wlen], dy, n, dx, par) {
            return Ok(());
        }
        let g = self.grad_geom(n, h, w);
        gemm_im2col(dy, &g, self.cin, WeightAt::Buffer, dx, cols, par);
        Ok(())
    }

    fn backward_params_output_side(
        &self,
        x: &[T],
        dy: &[T],
        shape: BatchShape,
        grad: &mut Conv2d<T>,
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        let (k, hw) = (self.k, h * w);
        let okk = self.cout * k * k;
        let wlen = okk * self.cin;
        let cn = chunk_samples(okk * hw, n);
        grow(cols, wlen + okk * cn * hw);
        let (gacc, c2) = cols.split_at_mut(wlen);
        gacc.fill(T::ZERO);
        let g = self.grad_geom(n, h, w);
        let mut n0 = 0;
        while n0 < n {
            let nc = cn.min(n - n0);
            let c2 = &mut c2[..okk * nc * hw];
            im2col(dy, &g, n0, nc, c2, par);
            // G[i][(o, a, b)] += sum_p x[i][p] c2[(o, a, b)][p]
            gemm(
                gacc,
                okk,
                self.cin,
                okk,
                nc * hw,
                Op::n(&x[n0 * hw..], n * hw),
                Op::t(c2, nc * hw),
                true,
                par,
            );
            n0 += nc;
        }
        let (ci, co) = (self.cin, self.cout);
        let grad_weight = grad.weight_mut();
        for o in 0..co {
            for i in 0..ci {
                for ky in 0..k {
                    for kx in 0..k {
                        grad_weight[((o * ci + i) * k + ky) * k + kx] +=
                            gacc[i * okk + (o * k + (k - 1 - ky)) * k + (k - 1 - kx)];
                    }
                }
            }
        }
        accumulate_bias_grad(&mut grad.bias, dy, n * hw, par);
        Ok(())
    }
}

weight_accessors!(Conv2d, "[out][in][k][k]");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::test_util::{differing, relu_normals, signed_weights};
    use crate::rng::Rng;

    thread_local! {
        /// Set by a test to take the GEMM paths where the direct kernels
        /// of [`crate::kernels::narrow_conv`] would run (on this thread's calls).
        pub(super) static GEMM_ONLY: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    }

    /// Runs `f` with the narrow convolution's GEMM paths forced.
    fn gemm_only<R>(f: impl FnOnce() -> R) -> R {
        GEMM_ONLY.with(|g| g.set(true));
        let r = f();
        GEMM_ONLY.with(|g| g.set(false));
        r
    }

    /// The direct kernels of the decoder's head conv (narrowing, stride-1
    /// "same") give the bits of the output-side GEMM paths: forward and
    /// input VJP, whole-batch and per block of samples (the fused head),
    /// at the three shipped widths' head (4, 8, 32 -> 3 channels on
    /// 32 x 32), at other channel counts, kernel sizes and row widths
    /// (one vector, a partial register block), on one and two threads.
    /// Half the inputs are exact zeros (the ReLU's outputs), and in the
    /// last case the weights are all negative and the last sample's input
    /// and upstream vanish, so every product there is `-0`: a sum started
    /// from `-0` or from the first product instead of faer's `+0` would
    /// leave `-0` in the VJP and be caught.
    #[test]
    fn narrow_conv_kernels_have_the_bits_of_the_gemm_paths() {
        if !crate::kernels::narrow_conv::available() {
            crate::kernels::report_skip("the direct head kernels", "has no AVX2/FMA");
            return;
        }
        let mut rng = Rng::new(5);
        // (cin, cout, k, n, h, w)
        let shapes = [
            (4, 3, 3, 3, 32, 32),
            (8, 3, 3, 2, 32, 32),
            (32, 3, 3, 2, 32, 32),
            (5, 2, 3, 2, 7, 8),
            (6, 4, 5, 2, 9, 40),
            (16, 1, 3, 1, 4, 16),
            (4, 3, 3, 2, 8, 16),
        ];
        let last = shapes.len() - 1;
        for (case, &(ci, co, k, n, h, w)) in shapes.iter().enumerate() {
            let mut m = Conv2d::<f32>::new(ci, co, k, 1, k / 2);
            signed_weights(&mut rng, &mut m.weight, case == last);
            signed_weights(&mut rng, &mut m.bias, false);
            assert!(
                m.narrow_shape(h, w).is_some(),
                "case {case} takes the kernels"
            );
            let hw = h * w;
            let (mut x, mut dy) = (
                relu_normals(&mut rng, ci * n * hw),
                relu_normals(&mut rng, co * n * hw),
            );
            if case == last {
                for (c, buf) in [(ci, &mut x), (co, &mut dy)] {
                    for i in 0..c {
                        buf[(i * n + n - 1) * hw..][..hw].fill(0.0);
                    }
                }
            }
            for par in [Par::Seq, Par::rayon(2)] {
                let mut want = vec![f32::NAN; co * n * hw];
                gemm_only(|| m.forward(&x, BatchShape::new(n, h, w), &mut want, &mut vec![], par))
                    .unwrap();
                let mut got = vec![f32::NAN; co * n * hw];
                m.forward(&x, BatchShape::new(n, h, w), &mut got, &mut vec![], par)
                    .unwrap();
                assert_eq!(differing(&got, &want), 0, "forward, case {case}");
                let mut want_dx = vec![f32::NAN; ci * n * hw];
                gemm_only(|| {
                    m.backward_input(
                        &dy,
                        BatchShape::new(n, h, w),
                        &mut want_dx,
                        &mut vec![],
                        par,
                    )
                })
                .unwrap();
                let mut got_dx = vec![f32::NAN; ci * n * hw];
                m.backward_input(&dy, BatchShape::new(n, h, w), &mut got_dx, &mut vec![], par)
                    .unwrap();
                assert_eq!(differing(&got_dx, &want_dx), 0, "VJP, case {case}");
                // the fused head's per-block calls: samples 1..n (or 0..1)
                let (s0, ns) = if n > 1 { (1, n - 1) } else { (0, 1) };
                let block: Vec<f32> = (0..ci)
                    .flat_map(|i| x[i * n * hw + s0 * hw..][..ns * hw].to_vec())
                    .collect();
                let t_len = co * k * k * ns * hw;
                let mut scratch = vec![0.0; t_len];
                let (mut wf, mut wb) = (vec![], vec![]);
                let (lf, lb) = (
                    m.output_side_weights(false, &mut wf),
                    m.output_side_weights(true, &mut wb),
                );
                let (wf, wb) = (&wf[..lf], &wb[..lb]);
                let (mut ya, mut yb) = (vec![f32::NAN; want.len()], vec![f32::NAN; want.len()]);
                // SAFETY: `ya`, `yb` hold cout x n hw values (`want.len()`), are
                // borrowed by nothing else, and s0 + ns <= n: the contract.
                unsafe {
                    let (sa, sb) = (SyncPtr(ya.as_mut_ptr()), SyncPtr(yb.as_mut_ptr()));
                    gemm_only(|| {
                        m.output_side_block_forward(
                            wf,
                            &block,
                            (n, h, w),
                            (s0, ns),
                            sa,
                            &mut scratch,
                        )
                    });
                    m.output_side_block_forward(wf, &block, (n, h, w), (s0, ns), sb, &mut scratch);
                }
                assert_eq!(differing(&ya, &yb), 0, "block forward, case {case}");
                // and both equal the whole-batch forward on those samples
                for o in 0..co {
                    let r = (o * n + s0) * hw..(o * n + s0 + ns) * hw;
                    assert_eq!(
                        differing(&ya[r.clone()], &want[r]),
                        0,
                        "block vs batch, case {case}"
                    );
                }
                let (mut a, mut b) = (vec![f32::NAN; ci * ns * hw], vec![f32::NAN; ci * ns * hw]);
                gemm_only(|| {
                    m.output_side_block_vjp(wb, &dy, (n, h, w), (s0, ns), &mut a, &mut scratch)
                });
                m.output_side_block_vjp(wb, &dy, (n, h, w), (s0, ns), &mut b, &mut scratch);
                assert_eq!(differing(&a, &b), 0, "block VJP, case {case}");
                assert!(a.iter().all(|v| v.is_finite()), "block VJP, case {case}");
            }
        }
        // rows that are not whole vectors, and widening convs, take the GEMM path
        assert!(Conv2d::<f32>::new(4, 3, 3, 1, 1)
            .narrow_shape(32, 12)
            .is_none());
        assert!(Conv2d::<f32>::new(3, 4, 3, 1, 1)
            .narrow_shape(32, 32)
            .is_none());
    }
}
