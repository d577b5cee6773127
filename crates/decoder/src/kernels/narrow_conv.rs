//! Direct AVX2/FMA kernels for the narrowing stride-1 "same" convolution
//! (the decoder's head: 3x3, `cin` -> 3 channels on 32-pixel rows): its
//! forward and its input VJP, in `f32`, one sample at a time.
//!
//! Why: the head's output-side form ([`crate::layers::Conv2d`]) makes a
//! product of `cout k k` rows (27) by the pixels and then adds shifted
//! rows of it into the output; its VJP builds an im2col matrix of the
//! same 27 rows. At the fast mode's widths the depth of those products is
//! 4 (eighth width) or 8 (quarter), so the layer was bound by writing and
//! re-reading those 27-row buffers, nine times the image (perf, one
//! thread, batch 512 in chunks of 32, eighth width: the head's two
//! products and their buffers took about 29% of the decoder's samples). Here
//! every output vector is summed in registers from a zero-padded copy of
//! one sample's input (a few KiB): a 3x3 tap is a shifted vector load.
//!
//! Bits: each product sum is formed exactly as the GEMM path's faer 0.24.4
//! micro-kernel forms it (one fused multiply-add per depth index, in depth
//! order, from zero; depths up to 512), the bias first and the taps added
//! in the order of the shifted adds. Taps that fall on the zero padding
//! add `+0`, which changes no value the GEMM path produces (an FMA chain
//! from `+0` never yields `-0`, and the centre tap is always inside).
//! Unit tests compare both paths bit for bit; a machine without AVX2/FMA
//! takes the GEMM path and gets the same numbers.
//!
//! This module knows the layer's shape only; it does not know which layer
//! of which network it serves.

use crate::par::{for_each, SyncPtr};
use faer::Par;
use std::cell::RefCell;

/// `f32` lanes of one 256-bit vector.
const LANES: usize = 8;
/// Largest depth (`cin` forward, `cout k k` VJP) whose faer sums are one
/// fused multiply-add per depth index in order (as [`crate::kernels::direct`]).
const MAX_DEPTH: usize = 512;

thread_local! {
    /// One sample's zero-padded input planes (grown once per thread).
    static PADDED: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Whether this machine runs the kernels.
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !super::portable()
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// A narrowing "same" convolution's shape: `cin -> cout` channels, an odd
/// `k x k` kernel with padding `k / 2`, on `h x w` images.
#[derive(Clone, Copy, Debug)]
pub(crate) struct NarrowShape {
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub h: usize,
    pub w: usize,
}

impl NarrowShape {
    /// Whether the kernels apply (and this machine runs them): rows a whole
    /// number of vectors, both depths within [`MAX_DEPTH`].
    pub(crate) fn applies(&self) -> bool {
        self.w > 0
            && self.h > 0
            && self.w.is_multiple_of(LANES)
            && self.k % 2 == 1
            && self.cin > 0
            && self.cout > 0
            && self.cin <= MAX_DEPTH
            && self.cout * self.k * self.k <= MAX_DEPTH
            && available()
    }

    fn pad(&self) -> usize {
        self.k / 2
    }

    fn padded_w(&self) -> usize {
        self.w + 2 * self.pad()
    }

    fn padded_plane(&self) -> usize {
        (self.h + 2 * self.pad()) * self.padded_w()
    }
}

/// Copies `c` channels (channel `i` at `src[i * cs..][..h w]`) into
/// zero-padded planes.
fn fill_padded(s: &NarrowShape, c: usize, src: &[f32], cs: usize, dst: &mut [f32]) {
    let (p, wp, plane) = (s.pad(), s.padded_w(), s.padded_plane());
    for i in 0..c {
        let ch = &src[i * cs..][..s.h * s.w];
        let pl = &mut dst[i * plane..(i + 1) * plane];
        // only the padding is zeroed; the rows are copied over the rest
        pl[..p * wp].fill(0.0);
        pl[(s.h + p) * wp..].fill(0.0);
        for (y, row) in ch.chunks_exact(s.w).enumerate() {
            let r = &mut pl[(y + p) * wp..][..wp];
            r[..p].fill(0.0);
            r[p..p + s.w].copy_from_slice(row);
            r[p + s.w..].fill(0.0);
        }
    }
}

/// Forward of one sample: output channel `o` at `y[o * ycs..][..h w]` is
/// `bias[o]` plus, tap by tap (`(ky, kx)` in order), the sum over the
/// input channels of `wperm[((o k + ky) k + kx) cin + i] x_i(shifted)`,
/// where channel `i` of the input is `x[i * xcs..][..h w]`.
///
/// # Safety
/// `y` must be valid for writes of channel `o`'s `h w` values at
/// `y + o * ycs` for every `o < cout`, owned by the caller during the
/// call; `shape.applies()` must hold.
pub(crate) unsafe fn forward_sample(
    s: &NarrowShape,
    wperm: &[f32],
    bias: &[f32],
    x: &[f32],
    xcs: usize,
    y: *mut f32,
    ycs: usize,
) {
    debug_assert!(s.applies());
    assert!(wperm.len() >= s.cout * s.k * s.k * s.cin && bias.len() >= s.cout);
    PADDED.with(|cell| {
        let mut buf = cell.borrow_mut();
        let need = s.cin * s.padded_plane();
        if buf.len() < need {
            buf.resize(need, 0.0);
        }
        fill_padded(s, s.cin, x, xcs, &mut buf);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller guarantees `s.applies()`, whose `available()`
        // ran `is_x86_feature_detected!` for AVX2 and FMA, and `y`; `buf` holds
        // the cin padded planes and `wperm`/`bias` their lengths (asserted above).
        unsafe {
            avx2::forward(s, wperm, bias, &buf, y, ycs)
        };
    });
}

/// Input VJP of one sample: input channel `i` at `dx[i * dxcs..][..h w]`
/// is the sum, over `j = (o k + a) k + b` in order, of
/// `wflip[i (cout k k) + j] dy_o(y + a - pad, x + b - pad)` (zero outside
/// the image), where output channel `o` of the upstream is
/// `dy[o * dycs..][..h w]`: the bits of the im2col product by the flipped
/// weights ([`crate::layers::Conv2d`]'s output-side VJP).
///
/// # Safety
/// `dx` must be valid for writes of channel `i`'s `h w` values at
/// `dx + i * dxcs` for every `i < cin`, owned by the caller during the
/// call; `shape.applies()` must hold.
pub(crate) unsafe fn vjp_sample(
    s: &NarrowShape,
    wflip: &[f32],
    dy: &[f32],
    dycs: usize,
    dx: *mut f32,
    dxcs: usize,
) {
    debug_assert!(s.applies());
    assert!(wflip.len() >= s.cin * s.cout * s.k * s.k);
    PADDED.with(|cell| {
        let mut buf = cell.borrow_mut();
        let need = s.cout * s.padded_plane();
        if buf.len() < need {
            buf.resize(need, 0.0);
        }
        fill_padded(s, s.cout, dy, dycs, &mut buf);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller guarantees `s.applies()` (AVX2 and FMA detected
        // by `available()`) and `dx`; `buf` holds the cout padded planes and
        // `wflip` its length (asserted above).
        unsafe {
            avx2::vjp(s, wflip, &buf, dx, dxcs)
        };
    });
}

/// [`forward_sample`] over a batch: `x [cin][n][h w]` to `y [cout][n][h w]`,
/// samples shared between the threads of `par`.
pub(crate) fn forward_batch(
    s: &NarrowShape,
    wperm: &[f32],
    bias: &[f32],
    x: &[f32],
    n: usize,
    y: &mut [f32],
    par: Par,
) {
    let np = n * s.h * s.w;
    assert!(s.applies() && x.len() >= s.cin * np && y.len() >= s.cout * np);
    let yp = SyncPtr(y.as_mut_ptr());
    let macs = s.cout * s.k * s.k * s.cin * np;
    for_each(par, n, macs, |smp| {
        let off = smp * s.h * s.w;
        // SAFETY: `y` holds cout x n h w values and `s.applies()` (both
        // asserted above); sample smp's h w values of every channel (at
        // off + o np) are this task's alone.
        unsafe { forward_sample(s, wperm, bias, &x[off..], np, yp.at(off), np) }
    });
}

/// [`vjp_sample`] over a batch: `dy [cout][n][h w]` to `dx [cin][n][h w]`,
/// samples shared between the threads of `par`.
pub(crate) fn vjp_batch(
    s: &NarrowShape,
    wflip: &[f32],
    dy: &[f32],
    n: usize,
    dx: &mut [f32],
    par: Par,
) {
    let np = n * s.h * s.w;
    assert!(s.applies() && dy.len() >= s.cout * np && dx.len() >= s.cin * np);
    let dp = SyncPtr(dx.as_mut_ptr());
    let macs = s.cout * s.k * s.k * s.cin * np;
    for_each(par, n, macs, |smp| {
        let off = smp * s.h * s.w;
        // SAFETY: `dx` holds cin x n h w values and `s.applies()` (both
        // asserted above); sample smp's h w values of every channel (at
        // off + i np) are this task's alone.
        unsafe { vjp_sample(s, wflip, &dy[off..], np, dp.at(off), np) }
    });
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{NarrowShape, LANES};
    use std::arch::x86_64::*;

    /// Forward rows of `NO` output channels from `o0`, `NV` vectors from
    /// pixel `x0` of row `yy`: the taps' sums for all `NO` channels are
    /// formed side by side (each input vector loaded once), each one the
    /// chain over the input channels from `+0`, added to the bias in tap
    /// order.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn forward_block<const NO: usize, const NV: usize>(
        s: &NarrowShape,
        wperm: &[f32],
        bias: &[f32],
        pp: *const f32,
        (o0, yy, x0): (usize, usize, usize),
        y: *mut f32,
        ycs: usize,
    ) {
        let (k, cin, wp, plane) = (s.k, s.cin, s.padded_w(), s.padded_plane());
        let mut acc = [[_mm256_setzero_ps(); NV]; NO];
        for (q, a) in acc.iter_mut().enumerate() {
            *a = [_mm256_set1_ps(bias[o0 + q]); NV];
        }
        for ky in 0..k {
            for kx in 0..k {
                let mut t = [[_mm256_setzero_ps(); NV]; NO];
                let base = (yy + ky) * wp + x0 + kx;
                for i in 0..cin {
                    // SAFETY: `padded` holds cin planes (i < cin) of
                    // h + 2 pad rows; yy + ky < h + 2 pad, x0 + kx < w + 2 pad.
                    let src = unsafe { pp.add(i * plane + base) };
                    let mut xv = [_mm256_setzero_ps(); NV];
                    for (v, xr) in xv.iter_mut().enumerate() {
                        // SAFETY: AVX is enabled on this fn; the caller's loop
                        // keeps x0 + 8 NV <= w, so x0 + kx + 8 NV <= w + 2 pad
                        // (kx <= 2 pad): the 8 values lie in row yy + ky.
                        *xr = unsafe { _mm256_loadu_ps(src.add(v * LANES)) };
                    }
                    for (q, tq) in t.iter_mut().enumerate() {
                        // SAFETY: `wperm` holds cout k k cin weights (asserted
                        // in `forward_sample`), and o0 + q < cout (`forward`
                        // takes NO = 3 only when cout - o0 >= 3), ky, kx < k, i < cin.
                        let wv = _mm256_broadcast_ss(unsafe {
                            wperm.get_unchecked((((o0 + q) * k + ky) * k + kx) * cin + i)
                        });
                        for (tv, xr) in tq.iter_mut().zip(&xv) {
                            *tv = _mm256_fmadd_ps(wv, *xr, *tv);
                        }
                    }
                }
                for (aq, tq) in acc.iter_mut().zip(&t) {
                    for (av, tv) in aq.iter_mut().zip(tq) {
                        *av = _mm256_add_ps(*av, *tv);
                    }
                }
            }
        }
        for (q, aq) in acc.iter().enumerate() {
            // SAFETY: o0 + q < cout and yy < h, x0 < w: within channel
            // o0 + q's h w values, which `forward_sample`'s caller guarantees.
            let dst = unsafe { y.add((o0 + q) * ycs + yy * s.w + x0) };
            for (v, av) in aq.iter().enumerate() {
                // SAFETY: x0 + 8 NV <= w (the loop in `forward`), so the 8
                // values stay in row yy of channel o0 + q, the caller's own.
                unsafe { _mm256_storeu_ps(dst.add(v * LANES), *av) };
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn forward(
        s: &NarrowShape,
        wperm: &[f32],
        bias: &[f32],
        padded: &[f32],
        y: *mut f32,
        ycs: usize,
    ) {
        let pp = padded.as_ptr();
        let mut o0 = 0;
        while o0 < s.cout {
            let three = s.cout - o0 >= 3;
            for yy in 0..s.h {
                let mut x0 = 0;
                while x0 < s.w {
                    let wide = s.w - x0 >= 2 * LANES;
                    let at = (o0, yy, x0);
                    // SAFETY: AVX2+FMA are enabled here (and were detected by
                    // the caller's `applies()`); o0 + NO <= cout, x0 + 8 NV <= w
                    // (w is a multiple of 8), yy < h: the block's bounds.
                    unsafe {
                        match (three, wide) {
                            (true, true) => forward_block::<3, 2>(s, wperm, bias, pp, at, y, ycs),
                            (true, false) => forward_block::<3, 1>(s, wperm, bias, pp, at, y, ycs),
                            (false, true) => forward_block::<1, 2>(s, wperm, bias, pp, at, y, ycs),
                            (false, false) => forward_block::<1, 1>(s, wperm, bias, pp, at, y, ycs),
                        }
                    }
                    x0 += if wide { 2 * LANES } else { LANES };
                }
            }
            o0 += if three { 3 } else { 1 };
        }
    }

    /// VJP rows of `NI` input channels from `i0`, `NV` vectors from pixel
    /// `x0` of row `yy`: each upstream vector is loaded once for all `NI`
    /// channels; each output is the chain over `(o, a, b)` from `+0`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn vjp_block<const NI: usize, const NV: usize>(
        s: &NarrowShape,
        wflip: &[f32],
        pp: *const f32,
        (i0, yy, x0): (usize, usize, usize),
        dx: *mut f32,
        dxcs: usize,
    ) {
        let (k, wp, plane) = (s.k, s.padded_w(), s.padded_plane());
        let okk = s.cout * k * k;
        let mut acc = [[_mm256_setzero_ps(); NV]; NI];
        for o in 0..s.cout {
            for a in 0..k {
                for b in 0..k {
                    let j = (o * k + a) * k + b;
                    // SAFETY: `padded` holds cout planes (o < cout) of
                    // h + 2 pad rows; yy + a < h + 2 pad, x0 + b < w + 2 pad.
                    let src = unsafe { pp.add(o * plane + (yy + a) * wp + x0 + b) };
                    let mut dv = [_mm256_setzero_ps(); NV];
                    for (v, dr) in dv.iter_mut().enumerate() {
                        // SAFETY: AVX is enabled on this fn; `vjp` keeps
                        // x0 + 8 NV <= w, so x0 + b + 8 NV <= w + 2 pad (b <= 2 pad):
                        // the 8 values lie in row yy + a of plane o.
                        *dr = unsafe { _mm256_loadu_ps(src.add(v * LANES)) };
                    }
                    for (q, aq) in acc.iter_mut().enumerate() {
                        // SAFETY: `wflip` holds cin cout k k weights (asserted
                        // in `vjp_sample`), i0 + q < cin (`vjp` takes NI = 4 only
                        // when cin - i0 >= 4) and j < cout k k.
                        let wv =
                            _mm256_broadcast_ss(unsafe { wflip.get_unchecked((i0 + q) * okk + j) });
                        for (av, dr) in aq.iter_mut().zip(&dv) {
                            *av = _mm256_fmadd_ps(wv, *dr, *av);
                        }
                    }
                }
            }
        }
        for (q, aq) in acc.iter().enumerate() {
            // SAFETY: i0 + q < cin and yy < h, x0 < w: within channel
            // i0 + q's h w values, which `vjp_sample`'s caller guarantees.
            let dst = unsafe { dx.add((i0 + q) * dxcs + yy * s.w + x0) };
            for (v, av) in aq.iter().enumerate() {
                // SAFETY: x0 + 8 NV <= w (the loop in `vjp`), so the 8 values
                // stay in row yy of channel i0 + q, the caller's own.
                unsafe { _mm256_storeu_ps(dst.add(v * LANES), *av) };
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn vjp(
        s: &NarrowShape,
        wflip: &[f32],
        padded: &[f32],
        dx: *mut f32,
        dxcs: usize,
    ) {
        let pp = padded.as_ptr();
        let mut i0 = 0;
        while i0 < s.cin {
            let four = s.cin - i0 >= 4;
            for yy in 0..s.h {
                let mut x0 = 0;
                while x0 < s.w {
                    let wide = s.w - x0 >= 2 * LANES;
                    let at = (i0, yy, x0);
                    // SAFETY: AVX2+FMA are enabled here (and were detected by
                    // the caller's `applies()`); i0 + NI <= cin, x0 + 8 NV <= w
                    // (w is a multiple of 8), yy < h: the block's bounds.
                    unsafe {
                        match (four, wide) {
                            (true, true) => vjp_block::<4, 2>(s, wflip, pp, at, dx, dxcs),
                            (true, false) => vjp_block::<4, 1>(s, wflip, pp, at, dx, dxcs),
                            (false, true) => vjp_block::<1, 2>(s, wflip, pp, at, dx, dxcs),
                            (false, false) => vjp_block::<1, 1>(s, wflip, pp, at, dx, dxcs),
                        }
                    }
                    x0 += if wide { 2 * LANES } else { LANES };
                }
            }
            i0 += if four { 4 } else { 1 };
        }
    }
}
