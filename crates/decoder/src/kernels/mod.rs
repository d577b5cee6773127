//! The crate's own kernels, and the one place that picks the SIMD ones.
//!
//! The portable kernels ([`im2col`]) move data around faer's GEMMs: the
//! im2col and col2im of the convolutions and the transposed convolution's
//! phase gathers. The SIMD kernels ([`direct`] and [`direct_avx2`] for the
//! 4x4 stride-2 transposed convolution, [`narrow_conv`] for the head's
//! narrowing convolution, [`panels`] for the few-column products of a
//! batch-1 pass, and the norm's parameter-gradient lanes) each compute what
//! a portable path computes, bit for bit: the unit tests next to each layer
//! and in each kernel's module compare the two.
//!
//! The layers reach the SIMD kernels only through the dispatch functions
//! here ([`tconv_forward`], [`tconv_vjp`], [`narrow_forward_batch`],
//! [`narrow_vjp_batch`], [`narrow_forward_samples`],
//! [`narrow_vjp_samples`], [`norm_param_lanes`]; the panels through
//! `gemm`). Each checks that the scalar is `f32`, that the shape suits the
//! kernel and that the CPU runs it, runs it, and returns whether it ran;
//! the layer takes its portable path when it did not.
//!
//! # Forcing the portable paths
//!
//! With the environment variable `AIF_DECODER_PORTABLE` set to anything but
//! the empty string or `0` (read once, when a pass first asks), none of the
//! SIMD kernels runs, whatever the CPU: every layer takes its portable path,
//! which gives the same bits. faer's GEMM still picks its own kernels for
//! the CPU at run time; only this crate's kernels are switched off. The
//! unit tests that compare a SIMD kernel with its portable path then say
//! that they skipped.

use crate::par::SyncPtr;
use crate::Scalar;
use faer::Par;
use std::sync::OnceLock;

pub(crate) mod direct;
pub(crate) mod direct_avx2;
pub(crate) mod im2col;
pub(crate) mod narrow_conv;
mod norm_lanes;
pub(crate) mod panels;

pub(crate) use narrow_conv::NarrowShape;
pub(crate) use norm_lanes::{Lanes, PARTIAL_LANES};

/// The environment variable that forces the portable paths.
pub const PORTABLE_ENV: &str = "AIF_DECODER_PORTABLE";

/// Whether `AIF_DECODER_PORTABLE` forces the portable paths (read on the
/// first call, then fixed for the process).
pub fn portable() -> bool {
    static PORTABLE: OnceLock<bool> = OnceLock::new();
    *PORTABLE
        .get_or_init(|| std::env::var_os(PORTABLE_ENV).is_some_and(|v| !v.is_empty() && v != "0"))
}

/// Prints why a test that compares `kernels` with their portable path
/// does not compare them: the switch is on, or the CPU lacks `needs`.
#[cfg(test)]
pub(crate) fn report_skip(kernels: &str, cpu: &str) {
    if portable() {
        eprintln!("skipped: {PORTABLE_ENV} is set, so {kernels} never run");
    } else {
        eprintln!("skipped: this CPU {cpu}, so {kernels} never run");
    }
}

/// The shape of one convolution or transposed-convolution call: a batch of
/// `n` inputs of `c_in x h x w`, `c_out` output channels, a `k x k` kernel
/// with stride `stride` and zero padding `pad`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ConvGeometry {
    pub n: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
}

impl ConvGeometry {
    /// Whether the layer is the decoder's 4x4 / stride 2 / pad 1 transposed
    /// convolution, the only one the direct kernels take.
    fn is_k4s2p1(&self) -> bool {
        (self.k, self.stride, self.pad) == (4, 2, 1)
    }
}

/// The 4x4 / stride 2 / pad 1 transposed convolution's forward `y =
/// convT(x) + bias` (`weight [c_in][c_out][4][4]`) by [`direct`]'s AVX-512
/// kernel or, without AVX-512, [`direct_avx2`]'s, where one applies: the
/// bits of the layer's forward by phases. Returns whether it ran.
pub(crate) fn tconv_forward<T: Scalar>(
    g: &ConvGeometry,
    x: &[T],
    weight: &[T],
    bias: &[T],
    y: &mut [T],
    scratch: &mut Vec<T>,
    par: Par,
) -> bool {
    if !g.is_k4s2p1() {
        return false;
    }
    let wide = direct::forward_applies(g.c_in, g.c_out, g.w);
    if !wide && !direct_avx2::forward_applies(g.c_in, g.c_out, g.w) {
        return false;
    }
    match (
        T::as_f32(x),
        T::as_f32(weight),
        T::as_f32(bias),
        T::as_f32_mut(y),
        T::as_f32_vec(scratch),
    ) {
        (Some(x), Some(wt), Some(b), Some(y), Some(scratch)) => {
            if wide {
                direct::tconv_forward(g, x, wt, b, y, scratch, par);
            } else {
                direct_avx2::tconv_forward(g, x, wt, b, y, scratch, par);
            }
            true
        }
        _ => false,
    }
}

/// The 4x4 / stride 2 / pad 1 transposed convolution's input VJP `dx =
/// W (im2col dy)` by [`direct`]'s AVX-512 kernel, else by
/// [`direct_avx2`]'s, where one applies: the bits of the layer's im2col
/// path. Returns whether it ran.
pub(crate) fn tconv_vjp<T: Scalar>(
    g: &ConvGeometry,
    dy: &[T],
    weight: &[T],
    dx: &mut [T],
    scratch: &mut Vec<T>,
    par: Par,
) -> bool {
    if !g.is_k4s2p1() {
        return false;
    }
    if let (true, Some(dy), Some(wt), Some(dx), Some(scratch)) = (
        direct::vjp_applies(g.c_in, g.c_out, g.w),
        T::as_f32(dy),
        T::as_f32(weight),
        T::as_f32_mut(dx),
        T::as_f32_vec(scratch),
    ) {
        direct::tconv_vjp(g, dy, wt, dx, scratch, par);
        return true;
    }
    if let (true, Some(dy), Some(wt), Some(dx), Some(scratch)) = (
        direct_avx2::vjp_applies(g.c_in, g.c_out, g.w),
        T::as_f32(dy),
        T::as_f32(weight),
        T::as_f32_mut(dx),
        T::as_f32_vec(scratch),
    ) {
        direct_avx2::tconv_vjp(g, dy, wt, dx, scratch, par);
        return true;
    }
    false
}

/// The head's narrowing convolution forward over a batch of `n` samples
/// by [`narrow_conv`]'s kernel (`weights` permuted for the output-side
/// forward): the bits of the layer's output-side GEMM path. `shape` is
/// `Some` only where the kernel applies. Returns whether it ran.
pub(crate) fn narrow_forward_batch<T: Scalar>(
    shape: Option<NarrowShape>,
    weights: &[T],
    bias: &[T],
    x: &[T],
    n: usize,
    y: &mut [T],
    par: Par,
) -> bool {
    if let (Some(shape), Some(wp), Some(x32), Some(b32), Some(y32)) = (
        shape,
        T::as_f32(weights),
        T::as_f32(x),
        T::as_f32(bias),
        T::as_f32_mut(y),
    ) {
        narrow_conv::forward_batch(&shape, wp, b32, x32, n, y32, par);
        return true;
    }
    false
}

/// The head's narrowing convolution input VJP over a batch of `n` samples
/// by [`narrow_conv`]'s kernel (`weights` permuted and flipped for the
/// output-side VJP): the bits of the layer's GEMM path. Returns whether
/// it ran.
pub(crate) fn narrow_vjp_batch<T: Scalar>(
    shape: Option<NarrowShape>,
    weights: &[T],
    dy: &[T],
    n: usize,
    dx: &mut [T],
    par: Par,
) -> bool {
    if let (Some(shape), Some(wf), Some(dy32), Some(dx32)) =
        (shape, T::as_f32(weights), T::as_f32(dy), T::as_f32_mut(dx))
    {
        narrow_conv::vjp_batch(&shape, wf, dy32, n, dx32, par);
        return true;
    }
    false
}

/// Samples `s0..s0 + ns` of the `n`-sample output-side forward from
/// their input `xb [c_in][ns*hw]`, by [`narrow_conv`]'s kernel, into the
/// `c_out x n x hw` output at `yp`. Returns whether it ran.
///
/// # Safety
/// `yp` must be valid for the `c_out x n x hw` output, whose samples
/// `s0..s0 + ns` are the caller's own during the call.
pub(crate) unsafe fn narrow_forward_samples<T: Scalar>(
    shape: Option<NarrowShape>,
    weights: &[T],
    bias: &[T],
    xb: &[T],
    (n, s0, ns): (usize, usize, usize),
    yp: SyncPtr<T>,
) -> bool {
    let (Some(shape), Some(wp), Some(xb32), Some(b32)) =
        (shape, T::as_f32(weights), T::as_f32(xb), T::as_f32(bias))
    else {
        return false;
    };
    let hw = shape.h * shape.w;
    let m = ns * hw;
    let y32 = yp.0 as *mut f32;
    for s in 0..ns {
        // SAFETY: T is f32 (`as_f32` succeeded above), and `shape` is `Some`
        // only where `applies()` holds; s0 + s < n, and sample s0 + s of
        // every channel (stride n hw) is the caller's by contract.
        unsafe {
            narrow_conv::forward_sample(
                &shape,
                wp,
                b32,
                &xb32[s * hw..],
                m,
                y32.add((s0 + s) * hw),
                n * hw,
            )
        };
    }
    true
}

/// Samples `s0..s0 + ns` of the `n`-sample output-side input VJP into
/// `out [c_in][ns*hw]`, by [`narrow_conv`]'s kernel. Returns whether it
/// ran.
pub(crate) fn narrow_vjp_samples<T: Scalar>(
    shape: Option<NarrowShape>,
    weights: &[T],
    dy: &[T],
    (n, s0, ns): (usize, usize, usize),
    out: &mut [T],
) -> bool {
    let (Some(shape), Some(wf), Some(dy32), Some(out32)) =
        (shape, T::as_f32(weights), T::as_f32(dy), T::as_f32_mut(out))
    else {
        return false;
    };
    let hw = shape.h * shape.w;
    let m = ns * hw;
    // the kernel writes `out` through a raw pointer
    assert!(
        out32.len() >= shape.cin * m,
        "output-side VJP: out holds {} values, the gradient {}",
        out32.len(),
        shape.cin * m
    );
    let op = out32.as_mut_ptr();
    for s in 0..ns {
        // SAFETY: `shape` is `Some` only where `applies()` holds; the kernel
        // writes channel i at s hw + i m, inside `out`, which holds
        // c_in x ns hw values (asserted above).
        unsafe {
            narrow_conv::vjp_sample(
                &shape,
                wf,
                &dy32[(s0 + s) * hw..],
                n * hw,
                op.add(s * hw),
                m,
            )
        };
    }
    true
}

/// The lanes of the norm's parameter-gradient partials over whole runs of
/// [`PARTIAL_LANES`] (see `layers::norm`), by AVX intrinsics for `f32`:
/// the bits of the portable loop. `None` where they do not run.
pub(crate) fn norm_param_lanes<T: Scalar>(
    dy: &[[T; PARTIAL_LANES]],
    xhat: &[[T; PARTIAL_LANES]],
    relu: Option<(T, T)>,
) -> Option<Lanes<T>> {
    norm_lanes::partial_runs(dy, xhat, relu)
}

/// Whether [`norm_param_lanes`] runs its AVX lanes on this machine.
#[cfg(test)]
pub(crate) fn norm_lanes_available() -> bool {
    norm_lanes::available()
}
