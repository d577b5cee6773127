//! The transposed 2-D convolution.

use super::{
    accumulate_bias_grad, add_bias, chunk_samples, gemm_im2col, gemm_t_col2im, grow, BatchShape,
    WeightAt, WeightCopies,
};
use crate::error::check_len;
use crate::gemm::{gemm, Op};
use crate::kernels::im2col::{
    col2im, col2im_k4s2p1, im2col, interleave_phases, phase_cols, Geom, MAX_ROW, TAPS,
};
use crate::kernels::{self, ConvGeometry};
use crate::par::{for_sample_chunks, SyncPtr};
use crate::{Result, Scalar};
use faer::Par;

/// The 4x4/s2/p1 transposed conv forward runs by phases
/// ([`ConvTranspose2d`]) on input rows of at least `PHASE_MIN_WIDTH`
/// pixels: by phases is faster at 16x16 inputs, but slower on narrower
/// rows (per-row overheads of the shifted copies; docs/performance.md).
/// The choice depends on the image geometry only, never on the batch size:
/// the two paths sum in different orders, and a sample must get the same
/// bits whatever batch it is decoded in (at batch 1 the phases cost a
/// little more, for the weight permutation).
const PHASE_MIN_WIDTH: usize = 16;

/// Transposed 2-D convolution, `W: [in, out, k, k]` (PyTorch layout), as used
/// with `k = 4, stride = 2, pad = 1` (output `2H x 2W`):
/// `out[o, s*iy - p + ky, s*ix - p + kx] += W[i, o, ky, kx] * in[i, iy, ix]`.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvTranspose2d<T> {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Padding.
    pub pad: usize,
    /// `[in][out][k][k]` row-major (see [`ConvTranspose2d::weight`]).
    weight: Vec<T>,
    /// `[out]`.
    pub bias: Vec<T>,
    copies: WeightCopies<T>,
}

impl<T: Scalar> ConvTranspose2d<T> {
    /// A zero-initialised layer.
    pub fn new(cin: usize, cout: usize, k: usize, stride: usize, pad: usize) -> Self {
        ConvTranspose2d {
            cin,
            cout,
            k,
            stride,
            pad,
            weight: vec![T::ZERO; cin * cout * k * k],
            bias: vec![T::ZERO; cout],
            copies: WeightCopies::default(),
        }
    }

    /// Output size `(h-1)*s - 2p + k` (= `2h` for 4x4/s2/p1).
    pub fn out_hw(&self, h: usize, w: usize) -> (usize, usize) {
        let f = |v: usize| ((v.max(1) - 1) * self.stride + self.k).saturating_sub(2 * self.pad);
        (f(h), f(w))
    }

    /// Geometry of the equivalent convolution read on the output side.
    fn geom(&self, n: usize, h: usize, w: usize) -> Geom {
        let (ho, wo) = self.out_hw(h, w);
        Geom {
            c: self.cout,
            nt: n,
            h: ho,
            w: wo,
            k: self.k,
            s: self.stride.max(1),
            p: self.pad,
            ho: h,
            wo: w,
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

    /// `y [cout][n*ho*wo] = convT(x [cin][n*h*w])`: one GEMM `W^T x` per chunk, then col2im.
    pub fn forward(
        &self,
        x: &[T],
        shape: BatchShape,
        y: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        self.check_io(
            x.len(),
            y.len(),
            n,
            h,
            w,
            ("conv_transpose2d input", "conv_transpose2d output"),
        )?;
        let g = self.geom(n, h, w);
        let tg = self.geometry(n, h, w);
        let fast = self.k == 4 && self.stride == 2 && self.pad == 1 && w <= MAX_ROW;
        if fast && w >= PHASE_MIN_WIDTH {
            if !self.forward_direct(&tg, x, y, cols, par) {
                self.forward_phases(&tg, x, y, cols, par);
            }
            return Ok(());
        }
        let yp = SyncPtr(y.as_mut_ptr());
        gemm_t_col2im(
            x,
            &g,
            self.cin,
            (&self.weight, &self.copies),
            cols,
            par,
            // SAFETY: `y` holds cout * n * ho * wo elements (`check_io` above;
            // = 4 hw per sample for 4x4/s2/p1) and is borrowed exclusively; each
            // chunk's samples n0..n0+nc are its own.
            |cols, n0, nc, ip| unsafe {
                if fast {
                    col2im_k4s2p1(cols, &tg, (n0, nc), &self.bias, yp, ip)
                } else {
                    col2im(cols, &g, n0, nc, yp, ip)
                }
            },
        );
        if !fast {
            add_bias(y, &self.bias, n * g.h * g.w);
        }
        Ok(())
    }

    /// The geometry of a call on `n` inputs of `h x w`.
    fn geometry(&self, n: usize, h: usize, w: usize) -> ConvGeometry {
        ConvGeometry {
            n,
            c_in: self.cin,
            h,
            w,
            c_out: self.cout,
            k: self.k,
            stride: self.stride,
            pad: self.pad,
        }
    }

    /// The forward by a direct kernel where one applies
    /// ([`kernels::tconv_forward`]): the same bits as
    /// [`Self::forward_phases`]. Returns whether it ran. Shapes are checked
    /// by the caller.
    fn forward_direct(
        &self,
        g: &ConvGeometry,
        x: &[T],
        y: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> bool {
        kernels::tconv_forward(g, x, &self.weight, &self.bias, y, cols, par)
    }

    /// Forward of the 4x4 / stride 2 / pad 1 case by output phases: output
    /// pixel `(2m + a, 2j + b)` only sees the four kernel taps of phase
    /// `(a, b)`, i.e. each phase plane is a 2x2 convolution of the input.
    /// Per chunk of samples: the shifted inputs of all four phases
    /// ([`phase_cols`], contiguous row copies), one GEMM per phase
    /// (`cout x 4 cin` times `4 cin x pixels`, direct into a phase plane)
    /// and one pass interleaving the planes into the output with the bias.
    /// Compared to one GEMM to all `16 cout` kernel taps followed by a
    /// gather, the GEMMs have four times the depth and a quarter of the
    /// output, and the gather is gone. Shapes are checked by the caller.
    fn forward_phases(&self, g: &ConvGeometry, x: &[T], y: &mut [T], cols: &mut Vec<T>, par: Par) {
        let n = g.n;
        let (ci, co, hw) = (self.cin, self.cout, g.h * g.w);
        let kd = 4 * ci;
        let wlen = 16 * ci * co;
        grow(cols, wlen);
        // wp[(ph * co + o) * kd + t * ci + i] = W[i][o][ky][kx] for tap t of phase ph
        for (r, row) in cols[..wlen].chunks_exact_mut(ci).enumerate() {
            let (ph, o, t) = (r / (4 * co), (r / 4) % co, r % 4);
            let ky = TAPS[ph / 2][t / 2].0;
            let kx = TAPS[ph % 2][t % 2].0;
            for (i, v) in row.iter_mut().enumerate() {
                *v = self.weight[((i * co + o) * 4 + ky) * 4 + kx];
            }
        }
        let per = (16 * ci + 4 * co) * hw;
        let cn = chunk_samples(per, n);
        let yp = SyncPtr(y.as_mut_ptr());
        for_sample_chunks(
            par,
            n,
            cn,
            wlen,
            per * cn,
            cols,
            T::ZERO,
            |n0, nc, wp, buf, ip| {
                let m = nc * hw;
                let (xs, ps) = buf[..per * nc].split_at_mut(16 * ci * m);
                phase_cols(x, g, (n0, nc), xs, ip);
                for ph in 0..4 {
                    gemm(
                        &mut ps[ph * co * m..(ph + 1) * co * m],
                        m,
                        co,
                        m,
                        kd,
                        Op::n(&wp[ph * co * kd..(ph + 1) * co * kd], kd),
                        Op::n(&xs[ph * kd * m..(ph + 1) * kd * m], m),
                        false,
                        ip,
                    );
                }
                // SAFETY: `y` holds cout * n * 4hw elements (`check_io` in
                // `forward`, the only caller) and is borrowed exclusively; this
                // chunk's samples n0..n0+nc are its own.
                unsafe { interleave_phases(ps, g, (n0, nc), &self.bias, yp, ip) };
            },
        );
    }

    /// Input VJP: `dx = W (im2col dy)` (overwrites `dx`).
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
            (
                "conv_transpose2d input grad",
                "conv_transpose2d output grad",
            ),
        )?;
        let tg = self.geometry(n, h, w);
        if kernels::tconv_vjp(&tg, dy, &self.weight, dx, cols, par) {
            return Ok(());
        }
        self.backward_input_im2col(&tg, dy, dx, cols, par);
        Ok(())
    }

    /// [`Self::backward_input`] through an im2col of `dy` and one GEMM
    /// per chunk of samples (shapes checked by the caller).
    fn backward_input_im2col(
        &self,
        tg: &ConvGeometry,
        dy: &[T],
        dx: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) {
        let g = self.geom(tg.n, tg.h, tg.w);
        let weight = WeightAt::Slice(&self.weight, &self.copies);
        gemm_im2col(dy, &g, self.cin, weight, dx, cols, par);
    }

    /// [`ConvTranspose2d::backward_input`] and
    /// [`ConvTranspose2d::backward_params`] together, sharing one im2col of
    /// `dy` per chunk of samples (the chunks run in order, so that the
    /// parameter gradients are summed in a fixed order).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        x: &[T],
        dy: &[T],
        shape: BatchShape,
        dx: &mut [T],
        grad: &mut ConvTranspose2d<T>,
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
            ("conv_transpose2d input", "conv_transpose2d output grad"),
        )?;
        check_len("conv_transpose2d input grad", x.len(), dx.len())?;
        check_len(
            "conv_transpose2d weight grad",
            self.weight.len(),
            grad.weight.len(),
        )?;
        check_len(
            "conv_transpose2d bias grad",
            self.bias.len(),
            grad.bias.len(),
        )?;
        let g = self.geom(n, h, w);
        let hw = h * w;
        let okk = self.cout * self.k * self.k;
        let cn = chunk_samples(okk * hw, n);
        grow(cols, okk * cn * hw);
        let mut n0 = 0;
        while n0 < n {
            let nc = cn.min(n - n0);
            let cols = &mut cols[..okk * nc * hw];
            im2col(dy, &g, n0, nc, cols, par);
            gemm(
                &mut dx[n0 * hw..],
                n * hw,
                self.cin,
                nc * hw,
                okk,
                Op::n(&self.weight, okk),
                Op::n(cols, nc * hw),
                false,
                par,
            );
            gemm(
                grad.weight_mut(),
                okk,
                self.cin,
                okk,
                nc * hw,
                Op::n(&x[n0 * hw..], n * hw),
                Op::t(cols, nc * hw),
                true,
                par,
            );
            n0 += nc;
        }
        accumulate_bias_grad(&mut grad.bias, dy, n * g.h * g.w, par);
        Ok(())
    }

    /// Accumulates `grad.weight += x (im2col dy)^T`, `grad.bias += sum dy`.
    pub fn backward_params(
        &self,
        x: &[T],
        dy: &[T],
        shape: BatchShape,
        grad: &mut ConvTranspose2d<T>,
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
            ("conv_transpose2d input", "conv_transpose2d output grad"),
        )?;
        check_len(
            "conv_transpose2d weight grad",
            self.weight.len(),
            grad.weight.len(),
        )?;
        check_len(
            "conv_transpose2d bias grad",
            self.bias.len(),
            grad.bias.len(),
        )?;
        let g = self.geom(n, h, w);
        let hw = h * w;
        let okk = self.cout * self.k * self.k;
        let cn = chunk_samples(okk * hw, n);
        grow(cols, okk * cn * hw);
        let mut n0 = 0;
        while n0 < n {
            let nc = cn.min(n - n0);
            let cols = &mut cols[..okk * nc * hw];
            im2col(dy, &g, n0, nc, cols, par);
            gemm(
                grad.weight_mut(),
                okk,
                self.cin,
                okk,
                nc * hw,
                Op::n(&x[n0 * hw..], n * hw),
                Op::t(cols, nc * hw),
                true,
                par,
            );
            n0 += nc;
        }
        accumulate_bias_grad(&mut grad.bias, dy, n * g.h * g.w, par);
        Ok(())
    }
}

weight_accessors!(ConvTranspose2d, "[in][out][k][k]");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::{direct, direct_avx2};
    use crate::layers::test_util::{differing, relu_normals, signed_weights};
    use crate::rng::Rng;

    /// The definition: `y[o][s][2iy - 1 + ky][2ix - 1 + kx] += W[i][o][ky][kx] x[i][s][iy][ix]`.
    fn conv_transpose_naive(m: &ConvTranspose2d<f64>, x: &[f64], shape: BatchShape) -> Vec<f64> {
        let BatchShape { n, h, w } = shape;
        let (ho, wo) = m.out_hw(h, w);
        let (ci, co, k) = (m.cin, m.cout, m.k);
        let mut y = vec![0.0; co * n * ho * wo];
        for o in 0..co {
            for s in 0..n {
                for v in &mut y[(o * n + s) * ho * wo..(o * n + s + 1) * ho * wo] {
                    *v = m.bias[o];
                }
            }
        }
        for i in 0..ci {
            for o in 0..co {
                for s in 0..n {
                    for iy in 0..h {
                        for ix in 0..w {
                            let xv = x[((i * n + s) * h + iy) * w + ix];
                            for ky in 0..k {
                                for kx in 0..k {
                                    let oy = (m.stride * iy + ky) as isize - m.pad as isize;
                                    let ox = (m.stride * ix + kx) as isize - m.pad as isize;
                                    if oy < 0 || ox < 0 || oy >= ho as isize || ox >= wo as isize {
                                        continue;
                                    }
                                    y[((o * n + s) * ho + oy as usize) * wo + ox as usize] +=
                                        m.weight[((i * co + o) * k + ky) * k + kx] * xv;
                                }
                            }
                        }
                    }
                }
            }
        }
        y
    }

    /// Every forward path of the transposed conv: for 4x4/s2/p1 by phases
    /// (wide rows and large batches) or GEMM + gather, and the general
    /// GEMM + col2im of other kernels, strides and paddings; sequential and
    /// on two threads, against the definition.
    #[test]
    fn conv_transpose_phases_match_definition() {
        let mut rng = Rng::new(7);
        for case in 0..60 {
            let (ci, co) = (1 + rng.below(5), 1 + rng.below(5));
            let (n, h, w) = match case % 3 {
                0 | 2 => (1 + rng.below(4), 1 + rng.below(9), 1 + rng.below(9)),
                // the phase path
                _ => (2 + rng.below(2), 16 + rng.below(4), 16 + rng.below(4)),
            };
            let (k, stride, pad) = if case % 3 == 2 {
                // the general path
                let k = 2 + rng.below(2);
                (k, 1 + rng.below(2), rng.below(k))
            } else {
                (4, 2, 1)
            };
            let mut m = ConvTranspose2d::<f64>::new(ci, co, k, stride, pad);
            for v in m.weight.iter_mut().chain(m.bias.iter_mut()) {
                *v = rng.normal();
            }
            let x: Vec<f64> = (0..ci * n * h * w).map(|_| rng.normal()).collect();
            let want = conv_transpose_naive(&m, &x, BatchShape::new(n, h, w));
            for par in [Par::Seq, Par::rayon(2)] {
                let mut y = vec![f64::NAN; want.len()];
                m.forward(&x, BatchShape::new(n, h, w), &mut y, &mut vec![], par)
                    .unwrap();
                let err = y
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                assert!(
                    err < 1e-12,
                    "case {case} ({ci} {co} {n} {h} {w}): error {err}"
                );
            }
        }
    }

    /// The AVX2 transposed-conv kernels (CPUs without AVX-512) give the
    /// bits of the GEMM paths: forward by phases on 16-wide rows, VJP by
    /// the stride-2 im2col on 8- and 16-wide rows, at the narrow decoders'
    /// channel counts (4 and 8), the paper's last block (32 channels, the
    /// VJP at depth 512) and others they take, on one and two threads. Half the inputs are exact zeros; in the last case the
    /// weights are all negative and one sample's upstream vanishes, so a
    /// VJP sum started anywhere but at faer's `+0` would leave `-0`.
    #[test]
    fn avx2_tconv_kernels_have_the_bits_of_the_gemm_paths() {
        if !direct_avx2::available() {
            kernels::report_skip("the AVX2 tconv kernels", "has AVX-512F (or no AVX2/FMA)");
            return;
        }
        let mut rng = Rng::new(17);
        // (cin, cout, n, h, w)
        let shapes = [
            (4, 4, 3, 16, 16),
            (8, 8, 2, 8, 8),
            (8, 4, 2, 16, 16),
            (4, 8, 2, 5, 16),
            (8, 2, 3, 4, 8),
            (4, 6, 2, 8, 8),
            (32, 32, 2, 16, 16),
            (32, 16, 1, 8, 8),
            (4, 4, 2, 3, 8),
        ];
        let last = shapes.len() - 1;
        for (case, &(ci, co, n, h, w)) in shapes.iter().enumerate() {
            let mut m = ConvTranspose2d::<f32>::new(ci, co, 4, 2, 1);
            signed_weights(&mut rng, &mut m.weight, case == last);
            signed_weights(&mut rng, &mut m.bias, case == last);
            let x = relu_normals(&mut rng, ci * n * h * w);
            let mut dy = relu_normals(&mut rng, co * n * 4 * h * w);
            if case == last {
                for o in 0..co {
                    dy[(o * n + n - 1) * 4 * h * w..][..4 * h * w].fill(0.0);
                }
            }
            for par in [Par::Seq, Par::rayon(2)] {
                if w == 16 {
                    assert!(
                        direct_avx2::forward_applies(ci, co, w),
                        "case {case} takes the forward kernel"
                    );
                    let mut want = vec![f32::NAN; dy.len()];
                    m.forward_phases(&m.geometry(n, h, w), &x, &mut want, &mut vec![], par);
                    let mut got = vec![f32::NAN; dy.len()];
                    assert!(m.forward_direct(&m.geometry(n, h, w), &x, &mut got, &mut vec![], par));
                    assert_eq!(differing(&got, &want), 0, "forward, case {case}");
                }
                assert!(
                    direct_avx2::vjp_applies(ci, co, w),
                    "case {case} takes the VJP kernel"
                );
                let mut want = vec![f32::NAN; x.len()];
                m.backward_input_im2col(&m.geometry(n, h, w), &dy, &mut want, &mut vec![], par);
                let mut got = vec![f32::NAN; x.len()];
                m.backward_input(&dy, BatchShape::new(n, h, w), &mut got, &mut vec![], par)
                    .unwrap();
                assert_eq!(differing(&got, &want), 0, "VJP, case {case}");
            }
        }
        assert!(direct_avx2::forward_applies(4, 4, 16));
        assert!(
            !direct_avx2::forward_applies(4, 4, 8),
            "8-wide rows run the 16-tap forward"
        );
        assert!(!direct_avx2::vjp_applies(6, 4, 16));
        let wide = direct_avx2::MAX_CHANNELS * 2;
        assert!(!direct_avx2::vjp_applies(wide, wide, 16));
    }

    /// A transposed conv 4x4/s2/p1 with random `f32` weights, a random
    /// input of `n` samples of `h x 16` and a random output gradient.
    fn random_tconv_case(
        rng: &mut Rng,
        ci: usize,
        co: usize,
        n: usize,
        h: usize,
    ) -> (ConvTranspose2d<f32>, Vec<f32>, Vec<f32>) {
        let mut m = ConvTranspose2d::<f32>::new(ci, co, 4, 2, 1);
        for v in m.weight.iter_mut().chain(m.bias.iter_mut()) {
            *v = rng.normal() as f32;
        }
        let x = (0..ci * n * h * 16).map(|_| rng.normal() as f32).collect();
        let dy = (0..co * n * 4 * h * 16)
            .map(|_| rng.normal() as f32)
            .collect();
        (m, x, dy)
    }

    /// The direct AVX-512 kernels give the bits of the im2col + faer GEMM
    /// paths (forward by phases, VJP by the stride-2 im2col), including
    /// the paper's 32 channels at depth 512 (the VJP's 16 cout), and input
    /// channels in groups of 4 (the eighth width), on one and two threads.
    /// Without AVX-512 there is nothing to compare.
    #[test]
    fn direct_tconv_kernels_have_the_bits_of_the_gemm_paths() {
        if !direct::available() {
            kernels::report_skip("the direct AVX-512 kernels", "has no AVX-512F");
            return;
        }
        let mut rng = Rng::new(11);
        let shapes = [
            (32, 32, 1, 16),
            (32, 32, 3, 16),
            (8, 4, 2, 5),
            (16, 8, 1, 7),
            (4, 8, 5, 16),
            (4, 4, 3, 16),
            (12, 4, 2, 16),
        ];
        for (case, &(ci, co, n, h)) in shapes.iter().enumerate() {
            let (m, x, dy) = random_tconv_case(&mut rng, ci, co, n, h);
            for par in [Par::Seq, Par::rayon(2)] {
                let mut want = vec![f32::NAN; dy.len()];
                m.forward_phases(&m.geometry(n, h, 16), &x, &mut want, &mut vec![], par);
                let mut got = vec![f32::NAN; dy.len()];
                assert!(direct::forward_applies(ci, co, 16));
                assert!(m.forward_direct(&m.geometry(n, h, 16), &x, &mut got, &mut vec![], par));
                assert_eq!(differing(&got, &want), 0, "forward, case {case}");
                let mut want = vec![f32::NAN; x.len()];
                m.backward_input_im2col(&m.geometry(n, h, 16), &dy, &mut want, &mut vec![], par);
                let mut got = vec![f32::NAN; x.len()];
                if direct::vjp_applies(ci, co, 16) {
                    m.backward_input(&dy, BatchShape::new(n, h, 16), &mut got, &mut vec![], par)
                        .unwrap();
                    assert_eq!(differing(&got, &want), 0, "VJP, case {case}");
                }
            }
        }
        // groups of 8 input channels, or of 4 (the eighth width's 4, and
        // 12); other counts take the im2col path
        for ci in [4, 8, 12, 32] {
            assert!(direct::vjp_applies(ci, 4, 16), "{ci}");
        }
        assert!(!direct::vjp_applies(6, 8, 16));
    }
}
