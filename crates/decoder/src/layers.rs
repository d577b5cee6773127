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

use crate::error::check_len;
use crate::gemm::{gemm, gemm_raw, Op};
use crate::lazy_copy::LazyCopy;
use crate::narrow_conv::{self, NarrowShape};
use crate::panels::Panels;
use crate::par::{for_each, for_sample_chunks, threads, SyncPtr};
use crate::{Result, Scalar};
use faer::Par;

/// Upper bound (elements) of an im2col buffer; larger batches are processed
/// in chunks of samples, each chunk still one GEMM. 2^18 values (1 MiB in
/// f32) keep a chunk's columns in the L2 cache between the GEMM and the
/// gather/scatter that produces or consumes them; much larger chunks slow
/// the transposed-conv VJP (docs/performance.md).
const COLS_CAP: usize = 1 << 18;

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

/// `dst.copy_from_slice(src)`, with the short lengths of small images
/// (1, 2, 4, 8, 16) copied inline instead of through a `memmove` call.
#[inline(always)]
fn copy_row<T: Copy>(dst: &mut [T], src: &[T]) {
    match dst.len() {
        0 => {}
        1 => dst[0] = src[0],
        2 => dst[..2].copy_from_slice(&src[..2]),
        4 => dst[..4].copy_from_slice(&src[..4]),
        8 => dst[..8].copy_from_slice(&src[..8]),
        16 => dst[..16].copy_from_slice(&src[..16]),
        32 => dst[..32].copy_from_slice(&src[..32]),
        _ => dst.copy_from_slice(src),
    }
}

/// Columns (pixels) per chunk of a pointwise convolution's GEMM.
const POINTWISE_COLS: usize = 4096;

/// Number of samples per chunk so that `rows_per_sample` elements per sample fit the cap.
fn chunk_samples(per_sample: usize, n: usize) -> usize {
    (COLS_CAP / per_sample.max(1)).clamp(1, n.max(1))
}

/// Where [`gemm_im2col`] finds its weight matrix.
#[derive(Clone, Copy)]
enum WeightAt<'a, T> {
    /// A slice of its own, with the copies derived from it.
    Slice(&'a [T], &'a WeightCopies<T>),
    /// The first `rows * kdim` elements of the working buffer (written
    /// there by the caller, e.g. permuted weights).
    Buffer,
}

/// `dst = weight . im2col(src)`: `dst` is `rows x n*hw` (row stride `n*hw`,
/// overwritten), `weight` is `rows x kdim` (row-major), and the im2col of
/// `src` with geometry `g` (`kdim x nc*hw` per chunk of `nc` samples) is
/// built chunk by chunk in `cols`, after the weights when they are kept
/// there. The convolution forward and both transposed-convolution input
/// VJPs are this product.
#[allow(clippy::too_many_arguments)]
fn gemm_im2col<T: Scalar>(
    src: &[T],
    g: &Geom,
    n: usize,
    hw: usize,
    rows: usize,
    kdim: usize,
    weight: WeightAt<'_, T>,
    dst: &mut [T],
    cols: &mut Vec<T>,
    par: Par,
) {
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
/// stride `n*hw`; `cols`: `kdim x nc*hw`), handed to
/// `scatter(cols, n0, nc, par)`, which adds it into the destination (a
/// col2im) and must touch only samples `n0..n0 + nc`. The convolution input
/// VJP and the transposed-convolution forward are this product.
#[allow(clippy::too_many_arguments)]
fn gemm_t_col2im<T: Scalar>(
    src: &[T],
    n: usize,
    hw: usize,
    inner: usize,
    kdim: usize,
    (weight, copies): (&[T], &WeightCopies<T>),
    cols: &mut Vec<T>,
    par: Par,
    scatter: impl Fn(&[T], usize, usize, Par) + Sync,
) {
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

/// Geometry of an im2col: a `c x h x w` image (batch `nt`) read by a `k x k`
/// window with stride `s` and padding `p`, giving `ho x wo` positions.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Geom {
    pub c: usize,
    pub nt: usize,
    pub h: usize,
    pub w: usize,
    pub k: usize,
    pub s: usize,
    pub p: usize,
    pub ho: usize,
    pub wo: usize,
}

/// Range of output columns `ox` whose input column `ox*s + kx - p` lies in `[0, w)`.
#[inline]
fn valid_range(wo: usize, w: usize, s: usize, kx: usize, p: usize) -> (usize, usize) {
    // ox*s + kx >= p  and  ox*s + kx < w + p
    let lo = if kx >= p { 0 } else { (p - kx).div_ceil(s) };
    let hi = if w + p > kx {
        ((w + p - kx - 1) / s + 1).min(wo)
    } else {
        0
    };
    (lo.min(hi), hi)
}

/// `cols[(c*k + ky)*k + kx][n*ho*wo + oy*wo + ox] = x[c][n0+n][oy*s-p+ky][ox*s-p+kx]` (0 outside).
pub(crate) fn im2col<T: Scalar>(x: &[T], g: &Geom, n0: usize, nc: usize, cols: &mut [T], par: Par) {
    if s2_fast(g) {
        return im2col_s2(x, g, n0, nc, cols, par);
    }
    let ohw = g.ho * g.wo;
    let row_len = nc * ohw;
    let rows = g.c * g.k * g.k;
    assert!(
        cols.len() >= rows * row_len,
        "im2col: cols holds {} values, the columns {}",
        cols.len(),
        rows * row_len
    );
    let cp = SyncPtr(cols.as_mut_ptr());
    for_each(par, rows, rows * row_len, |r| {
        // SAFETY: r < rows and `cols` holds rows * row_len values (asserted
        // above); task r alone takes row r.
        let dst = unsafe { cp.slice(r * row_len, row_len) };
        im2col_row(x, g, n0, nc, r, dst);
    });
}

fn im2col_row<T: Scalar>(x: &[T], g: &Geom, n0: usize, nc: usize, r: usize, dst: &mut [T]) {
    let (hw, ohw) = (g.h * g.w, g.ho * g.wo);
    let (ci, ky, kx) = (r / (g.k * g.k), (r / g.k) % g.k, r % g.k);
    let (lo, hi) = valid_range(g.wo, g.w, g.s, kx, g.p);
    for n in 0..nc {
        let src = &x[(ci * g.nt + n0 + n) * hw..][..hw];
        for oy in 0..g.ho {
            let d = &mut dst[n * ohw + oy * g.wo..][..g.wo];
            let iy = (oy * g.s + ky) as isize - g.p as isize;
            if iy < 0 || iy >= g.h as isize {
                d.fill(T::ZERO);
                continue;
            }
            let srow = &src[iy as usize * g.w..][..g.w];
            d[..lo].fill(T::ZERO);
            d[hi..].fill(T::ZERO);
            if g.s == 1 {
                let off = lo + kx - g.p;
                copy_row(&mut d[lo..hi], &srow[off..off + (hi - lo)]);
            } else {
                for (ox, dv) in d.iter_mut().enumerate().take(hi).skip(lo) {
                    *dv = srow[ox * g.s + kx - g.p];
                }
            }
        }
    }
}

/// Adjoint of [`im2col`]: `x[c][n0+n][..] = cols[..]` (scatter-add onto
/// zeroed samples `n0..n0+nc`), parallel over channels.
///
/// # Safety
/// `xp` must point to a buffer of at least `g.c * g.nt * g.h * g.w`
/// elements whose samples `n0..n0+nc` (of every channel) nothing else
/// accesses during the call.
unsafe fn col2im<T: Scalar>(cols: &[T], g: &Geom, n0: usize, nc: usize, xp: SyncPtr<T>, par: Par) {
    let hw = g.h * g.w;
    if s2_fast(g) {
        // SAFETY: `col2im_s2` has exactly this function's contract on `xp`
        // (samples n0..n0+nc of every channel ours), which our caller upholds.
        return unsafe { col2im_s2(cols, g, n0, nc, xp, par) };
    }
    let ohw = g.ho * g.wo;
    let row_len = nc * ohw;
    for_each(par, g.c, g.c * g.k * g.k * row_len, |ci| {
        // SAFETY: `xp` holds g.c x g.nt x hw (caller's contract) and ci < g.c;
        // samples n0..n0+nc of channel ci are ours and only task ci takes them.
        let dst_all = unsafe { xp.slice((ci * g.nt + n0) * hw, nc * hw) };
        dst_all.fill(T::ZERO);
        for ky in 0..g.k {
            for kx in 0..g.k {
                let row = ((ci * g.k + ky) * g.k + kx) * row_len;
                let srcr = &cols[row..row + row_len];
                let (lo, hi) = valid_range(g.wo, g.w, g.s, kx, g.p);
                for n in 0..nc {
                    let dst = &mut dst_all[n * hw..(n + 1) * hw];
                    for oy in 0..g.ho {
                        let d = &srcr[n * ohw + oy * g.wo..][..g.wo];
                        let iy = (oy * g.s + ky) as isize - g.p as isize;
                        if iy < 0 || iy >= g.h as isize {
                            continue;
                        }
                        let xrow = &mut dst[iy as usize * g.w..][..g.w];
                        if g.s == 1 {
                            let off = lo + kx - g.p;
                            for (xv, dv) in xrow[off..off + (hi - lo)].iter_mut().zip(&d[lo..hi]) {
                                *xv += *dv;
                            }
                        } else {
                            for (ox, dv) in d.iter().enumerate().take(hi).skip(lo) {
                                xrow[ox * g.s + kx - g.p] += *dv;
                            }
                        }
                    }
                }
            }
        }
    });
}

/// Zero padding on each side of the even/odd half-rows of the stride-2
/// im2col/col2im: with it every shifted copy is a full-length copy.
const S2_PAD: usize = 2;

/// Whether the stride-2 specialisations apply to `g`.
fn s2_fast(g: &Geom) -> bool {
    g.s == 2
        && g.w == 2 * g.wo
        && g.wo <= MAX_ROW
        && g.p < g.k
        && g.p <= 2 * S2_PAD
        && g.k - 1 - g.p <= 2 * S2_PAD + 1
}

/// Offset into a padded half-row (and which half) of kernel column `kx`.
#[inline(always)]
fn s2_tap(kx: usize, p: usize) -> (usize, usize) {
    let d = kx as isize - p as isize;
    (
        d.rem_euclid(2) as usize,
        (S2_PAD as isize + d.div_euclid(2)) as usize,
    )
}

/// Largest kernel of [`im2col_s2_fixed`].
const S2_MAX_K: usize = 8;

/// The rows `(ci, ky, kx = 0..k)` of [`im2col_s2`] for a fixed output
/// width `WO` (straight-line copies: for the 4x4 / pad 1 kernel straight
/// from the source row, else from stack half-rows with the tap offsets
/// computed once). Returns `false` (doing nothing) for `WO > 8` or
/// kernels over `S2_MAX_K`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn im2col_s2_fixed<T: Scalar, const WO: usize>(
    x: &[T],
    g: &Geom,
    n0: usize,
    nc: usize,
    ci: usize,
    ky: usize,
    rows: &mut [T],
) -> bool {
    const HL: usize = 8 + 2 * S2_PAD;
    let (hw, ohw, k) = (g.h * g.w, g.ho * g.wo, g.k);
    if WO > 8 || k > S2_MAX_K || g.wo != WO {
        return false;
    }
    let row_len = nc * ohw;
    let mut taps = [(0usize, 0usize); S2_MAX_K];
    for (kx, t) in taps.iter_mut().enumerate().take(k) {
        *t = s2_tap(kx, g.p);
    }
    let mut halves = [[T::ZERO; HL]; 2];
    for n in 0..nc {
        let src = &x[(ci * g.nt + n0 + n) * hw..][..hw];
        for oy in 0..g.ho {
            let off = n * ohw + oy * WO;
            let iy = (2 * oy + ky) as isize - g.p as isize;
            if iy < 0 || iy >= g.h as isize {
                for kx in 0..k {
                    rows[kx * row_len + off..][..WO].fill(T::ZERO);
                }
                continue;
            }
            let srow = &src[iy as usize * g.w..][..2 * WO];
            if k == 4 && g.p == 1 {
                // The 4x4/s2/p1 transposed conv's VJP: the four rows read
                // source columns 2j - 1, 2j, 2j + 1 and 2j + 2, straight
                // from the source row (staging it in `halves` would make
                // every copy wait for the scalar stores it overlaps). The
                // offsets must be constants: the same direct read with each
                // tap's range and offset computed at run time is more than
                // twice as slow (docs/performance.md), so the other kernels
                // (the encoder's) keep the halves.
                let (r0, rest) = rows[off..].split_at_mut(row_len);
                let (r1, rest) = rest.split_at_mut(row_len);
                let (r2, r3) = rest.split_at_mut(row_len);
                let (r0, r1, r2, r3) = (&mut r0[..WO], &mut r1[..WO], &mut r2[..WO], &mut r3[..WO]);
                r0[0] = T::ZERO;
                for j in 1..WO {
                    r0[j] = srow[2 * j - 1];
                }
                for j in 0..WO {
                    r1[j] = srow[2 * j];
                    r2[j] = srow[2 * j + 1];
                }
                for j in 0..WO - 1 {
                    r3[j] = srow[2 * j + 2];
                }
                r3[WO - 1] = T::ZERO;
                continue;
            }
            for j in 0..WO {
                halves[0][S2_PAD + j] = srow[2 * j];
                halves[1][S2_PAD + j] = srow[2 * j + 1];
            }
            for (kx, &(par_, s0)) in taps.iter().enumerate().take(k) {
                rows[kx * row_len + off..][..WO].copy_from_slice(&halves[par_][s0..s0 + WO]);
            }
        }
    }
    true
}

/// [`im2col`] specialised to stride 2 on an image of even width `2 * wo`:
/// each source row is split once into its even and odd columns (stored
/// with `S2_PAD` zeros on both sides), and the `k` rows `kx = 0..k` of one
/// `(c, ky)` are then full-length contiguous copies from the halves
/// (column `2 ox + kx - p` is entry `ox + (kx - p) div 2` of the even or
/// odd half) instead of `k` strided gathers.
fn im2col_s2<T: Scalar>(x: &[T], g: &Geom, n0: usize, nc: usize, cols: &mut [T], par: Par) {
    let (hw, ohw, k) = (g.h * g.w, g.ho * g.wo, g.k);
    let (wo, row_len) = (g.wo, nc * ohw);
    let hl = wo + 2 * S2_PAD;
    assert!(
        cols.len() >= g.c * k * k * row_len,
        "im2col: cols holds {} values, the columns {}",
        cols.len(),
        g.c * k * k * row_len
    );
    let cp = SyncPtr(cols.as_mut_ptr());
    for_each(par, g.c * k, g.c * k * k * row_len, |t| {
        let (ci, ky) = (t / k, t % k);
        // SAFETY: t < c k and `cols` holds c k k x row_len values (asserted
        // above); task t alone takes rows t k .. t k + k.
        let rows = unsafe { cp.slice(t * k * row_len, k * row_len) };
        if k <= S2_MAX_K {
            let done = match wo {
                1 => im2col_s2_fixed::<T, 1>(x, g, n0, nc, ci, ky, rows),
                2 => im2col_s2_fixed::<T, 2>(x, g, n0, nc, ci, ky, rows),
                4 => im2col_s2_fixed::<T, 4>(x, g, n0, nc, ci, ky, rows),
                8 => im2col_s2_fixed::<T, 8>(x, g, n0, nc, ci, ky, rows),
                // (from 16 on, the generic path is as fast)
                _ => false,
            };
            if done {
                return;
            }
        }
        T::with_scratch(2 * hl, |hbuf| {
            hbuf.fill(T::ZERO);
            let (even, odd) = hbuf.split_at_mut(hl);
            for n in 0..nc {
                let src = &x[(ci * g.nt + n0 + n) * hw..][..hw];
                for oy in 0..g.ho {
                    let off = n * ohw + oy * wo;
                    let iy = (2 * oy + ky) as isize - g.p as isize;
                    if iy < 0 || iy >= g.h as isize {
                        for kx in 0..k {
                            rows[kx * row_len + off..][..wo].fill(T::ZERO);
                        }
                        continue;
                    }
                    let srow = &src[iy as usize * g.w..][..g.w];
                    for ((e, o), pair) in even[S2_PAD..S2_PAD + wo]
                        .iter_mut()
                        .zip(odd[S2_PAD..S2_PAD + wo].iter_mut())
                        .zip(srow.chunks_exact(2))
                    {
                        *e = pair[0];
                        *o = pair[1];
                    }
                    for kx in 0..k {
                        let (par_, s0) = s2_tap(kx, g.p);
                        let half = if par_ == 0 { &*even } else { &*odd };
                        copy_row(&mut rows[kx * row_len + off..][..wo], &half[s0..s0 + wo]);
                    }
                }
            }
        });
    });
}

/// [`col2im`] for stride 2 on even widths: the `k` rows of one
/// `(c, ky)` that land on the same image row are summed into its padded
/// even and odd halves, which are then added interleaved (see [`im2col_s2`]).
///
/// # Safety
/// As for [`col2im`].
unsafe fn col2im_s2<T: Scalar>(
    cols: &[T],
    g: &Geom,
    n0: usize,
    nc: usize,
    xp: SyncPtr<T>,
    par: Par,
) {
    let (hw, ohw, k) = (g.h * g.w, g.ho * g.wo, g.k);
    let (wo, row_len) = (g.wo, nc * ohw);
    let hl = wo + 2 * S2_PAD;
    for_each(par, g.c, g.c * k * k * row_len, |ci| {
        // SAFETY: `xp` holds g.c x g.nt x hw (the contract of `col2im`) and
        // ci < g.c; samples n0..n0+nc of channel ci are task ci's alone.
        let dst_all = unsafe { xp.slice((ci * g.nt + n0) * hw, nc * hw) };
        dst_all.fill(T::ZERO);
        T::with_scratch(2 * hl, |hbuf| {
            let (even, odd) = hbuf.split_at_mut(hl);
            for ky in 0..k {
                let rows = &cols[(ci * k + ky) * k * row_len..(ci * k + ky + 1) * k * row_len];
                for n in 0..nc {
                    for oy in 0..g.ho {
                        let iy = (2 * oy + ky) as isize - g.p as isize;
                        if iy < 0 || iy >= g.h as isize {
                            continue;
                        }
                        even.fill(T::ZERO);
                        odd.fill(T::ZERO);
                        let off = n * ohw + oy * wo;
                        for kx in 0..k {
                            let (par_, s0) = s2_tap(kx, g.p);
                            let half = if par_ == 0 { &mut *even } else { &mut *odd };
                            let src = &rows[kx * row_len + off..][..wo];
                            for (hv, &v) in half[s0..s0 + wo].iter_mut().zip(src) {
                                *hv += v;
                            }
                        }
                        let xrow = &mut dst_all[n * hw + iy as usize * g.w..][..g.w];
                        for ((pair, &e), &o) in xrow
                            .chunks_exact_mut(2)
                            .zip(&even[S2_PAD..S2_PAD + wo])
                            .zip(&odd[S2_PAD..S2_PAD + wo])
                        {
                            pair[0] += e;
                            pair[1] += o;
                        }
                    }
                }
            }
        });
    });
}

/// `(kernel index, input offset)` pairs of a 4x4 / stride 2 / pad 1
/// transposed convolution feeding output phase 0 and 1 (along one axis):
/// output `2m + a` receives input `m + offset` through kernel index `k`.
pub(crate) const TAPS: [[(usize, isize); 2]; 2] = [[(1, 0), (3, -1)], [(2, 0), (0, 1)]];

/// The 4x4/s2/p1 transposed conv forward runs by phases
/// ([`ConvTranspose2d`]) on input rows of at least `PHASE_MIN_WIDTH`
/// pixels: by phases is faster at 16x16 inputs, but slower on narrower
/// rows (per-row overheads of the shifted copies; docs/performance.md).
/// The choice depends on the image geometry only, never on the batch size:
/// the two paths sum in different orders, and a sample must get the same
/// bits whatever batch it is decoded in (at batch 1 the phases cost a
/// little more, for the weight permutation).
const PHASE_MIN_WIDTH: usize = 16;

/// `dst[y][x] = src[y + dy][x + dx]` over an `h x w` plane, 0 where the
/// source pixel is outside it (`|dy| < h`, `|dx| < w`): one contiguous copy
/// of the plane shifted by `dy w + dx` (every pixel whose source is inside
/// lands right), the uncovered end zeroed, then the column whose source
/// wrapped around a row end (`x + dx` outside `0..w`) zeroed.
#[inline(always)]
fn shifted_plane<T: Scalar>(
    dst: &mut [T],
    src: &[T],
    (h, w): (usize, usize),
    dy: isize,
    dx: isize,
) {
    let hw = h * w;
    let (dst, src) = (&mut dst[..hw], &src[..hw]);
    let off = dy * w as isize + dx;
    let o = off.unsigned_abs().min(hw);
    if off >= 0 {
        dst[..hw - o].copy_from_slice(&src[o..]);
        dst[hw - o..].fill(T::ZERO);
    } else {
        dst[o..].copy_from_slice(&src[..hw - o]);
        dst[..o].fill(T::ZERO);
    }
    let wrapped = match dx {
        d if d < 0 => 0..d.unsigned_abs().min(w),
        d => w - (d as usize).min(w)..w,
    };
    if !wrapped.is_empty() {
        for row in dst.chunks_exact_mut(w) {
            row[wrapped.clone()].fill(T::ZERO);
        }
    }
}

/// The GEMM operands of the phase-decomposed transposed conv: row
/// `(ph * 4 + t) * c + i` of `xs` (`16 c` rows of `nc * h * w`) is input
/// channel `i` (samples `n0..n0+nc` of `x [c][nt][h][w]`) shifted by tap
/// `t = 2 ty + tx` of output phase `ph = 2 a + b` (offsets
/// `TAPS[a][ty].1`, `TAPS[b][tx].1`), zero outside the image.
#[allow(clippy::too_many_arguments)]
fn phase_cols<T: Scalar>(
    x: &[T],
    c: usize,
    nt: usize,
    h: usize,
    w: usize,
    n0: usize,
    nc: usize,
    xs: &mut [T],
    par: Par,
) {
    let (hw, m) = (h * w, nc * h * w);
    let xp = SyncPtr(xs.as_mut_ptr());
    for_each(par, 16 * c, 16 * c * m, |r| {
        let (ph, t, i) = (r / (4 * c), (r / c) % 4, r % c);
        let dy = TAPS[ph / 2][t / 2].1;
        let dx = TAPS[ph % 2][t % 2].1;
        // SAFETY: r < 16 c and the only caller passes `xs` split to exactly
        // 16 c x m (`split_at_mut(16 * ci * m)`); task r alone takes row r.
        let dst = unsafe { xp.slice(r * m, m) };
        for (s, plane) in dst.chunks_exact_mut(hw).enumerate() {
            let src = &x[(i * nt + n0 + s) * hw..][..hw];
            shifted_plane(plane, src, (h, w), dy, dx);
        }
    });
}

/// Writes the four phase planes `ps [(2a + b) * c + o][nc*h*w]` of a
/// transposed conv, plus the bias, interleaved into samples `n0..n0+nc` of
/// `y [c][nt][2h][2w]`: `y[o][s][2m + a][2j + b] = ps[2a + b][o][s][m][j] + bias[o]`.
///
/// # Safety
/// `yp` must point to at least `c * nt * 4 * h * w` elements whose samples
/// `n0..n0+nc` nothing else accesses during the call.
#[allow(clippy::too_many_arguments)]
unsafe fn interleave_phases<T: Scalar>(
    ps: &[T],
    c: usize,
    nt: usize,
    h: usize,
    w: usize,
    n0: usize,
    nc: usize,
    bias: &[T],
    yp: SyncPtr<T>,
    par: Par,
) {
    let (hw, m) = (h * w, nc * h * w);
    for_each(par, c, 4 * c * m, |o| {
        // SAFETY: `yp` holds c x nt x 4hw (caller's contract) and o < c;
        // samples n0..n0+nc of channel o are ours and task o's alone.
        let dst = unsafe { yp.slice((o * nt + n0) * 4 * hw, nc * 4 * hw) };
        let bv = bias[o];
        for s in 0..nc {
            for yy in 0..h {
                for a in 0..2 {
                    let out = &mut dst[s * 4 * hw + (2 * yy + a) * 2 * w..][..2 * w];
                    let off = s * hw + yy * w;
                    let p0 = &ps[(2 * a * c + o) * m + off..][..w];
                    let p1 = &ps[((2 * a + 1) * c + o) * m + off..][..w];
                    for (pair, (&u, &v)) in out.chunks_exact_mut(2).zip(p0.iter().zip(p1)) {
                        pair[0] = u + bv;
                        pair[1] = v + bv;
                    }
                }
            }
        }
    });
}

/// Longest input row of the specialised transposed-conv col2im.
const MAX_ROW: usize = 256;

/// One output plane (`2h x 2W`, one channel and sample) of
/// [`col2im_k4s2p1`] for input rows of a fixed width `W`, so that the
/// row loops compile to straight-line vector code; the 16 kernel-tap rows
/// of the plane start at `cols[base + (ky * 4 + kx) * row_len]`.
#[inline(always)]
fn k4s2p1_plane<T: Scalar, const W: usize>(
    cols: &[T],
    base: usize,
    row_len: usize,
    h: usize,
    bv: T,
    dst: &mut [T],
) {
    let hw = h * W;
    let seg = |ky: usize, kx: usize| &cols[base + (ky * 4 + kx) * row_len..][..hw];
    for m in 0..h {
        for a in 0..2 {
            let mut acc = [[bv; W]; 2];
            for &(ky, dy) in &TAPS[a] {
                let iy = m as isize + dy;
                if iy < 0 || iy >= h as isize {
                    continue;
                }
                let iy = iy as usize;
                for (b, accb) in acc.iter_mut().enumerate() {
                    for &(kx, dx) in &TAPS[b] {
                        let row: &[T; W] = match seg(ky, kx)[iy * W..(iy + 1) * W].try_into() {
                            Ok(r) => r,
                            Err(_) => continue, // (lengths match by construction)
                        };
                        match dx {
                            0 => {
                                for j in 0..W {
                                    accb[j] += row[j];
                                }
                            }
                            1 => {
                                for j in 0..W - 1 {
                                    accb[j] += row[j + 1];
                                }
                            }
                            _ => {
                                for j in 1..W {
                                    accb[j] += row[j - 1];
                                }
                            }
                        }
                    }
                }
            }
            let out = &mut dst[(2 * m + a) * 2 * W..(2 * m + a + 1) * 2 * W];
            for (j, pair) in out.chunks_exact_mut(2).enumerate() {
                pair[0] = acc[0][j];
                pair[1] = acc[1][j];
            }
        }
    }
}

/// col2im of a 4x4 / stride 2 / pad 1 transposed convolution written as a
/// gather: each output pixel `(2m+a, 2n+b)` is the bias plus the sum of the
/// four `cols` entries that land on it, so the output is written once
/// (no read-modify-write) and rows are read contiguously.
/// `cols [(o*4+ky)*4+kx][nc*h*w]`, output `y [c][nt][2h][2w]` (samples n0..n0+nc).
///
/// # Safety
/// `yp` must point to a buffer of at least `c * nt * 4 * h * w` elements,
/// of which samples `n0..n0+nc` (of every channel) are not accessed by
/// anything else during the call.
#[allow(clippy::too_many_arguments)]
unsafe fn col2im_k4s2p1<T: Scalar>(
    cols: &[T],
    c: usize,
    nt: usize,
    h: usize,
    w: usize,
    n0: usize,
    nc: usize,
    bias: &[T],
    yp: SyncPtr<T>,
    par: Par,
) {
    let (hw, ohw) = (h * w, 4 * h * w);
    let row_len = nc * hw;
    for_each(par, c, 16 * c * row_len, |o| {
        // SAFETY: `yp` holds c x nt x 4hw = ohw per sample (caller's contract)
        // and o < c; samples n0..n0+nc of channel o are task o's alone.
        let dst = unsafe { yp.slice((o * nt + n0) * ohw, nc * ohw) };
        let bv = bias[o];
        let fixed = |s: usize, dst: &mut [T]| {
            let base = o * 16 * row_len + s * hw;
            match w {
                1 => k4s2p1_plane::<T, 1>(cols, base, row_len, h, bv, dst),
                2 => k4s2p1_plane::<T, 2>(cols, base, row_len, h, bv, dst),
                4 => k4s2p1_plane::<T, 4>(cols, base, row_len, h, bv, dst),
                8 => k4s2p1_plane::<T, 8>(cols, base, row_len, h, bv, dst),
                16 => k4s2p1_plane::<T, 16>(cols, base, row_len, h, bv, dst),
                32 => k4s2p1_plane::<T, 32>(cols, base, row_len, h, bv, dst),
                _ => return false,
            }
            true
        };
        if (0..nc).all(|s| fixed(s, &mut dst[s * ohw..(s + 1) * ohw])) {
            return;
        }
        // (thread-local scratch: a zeroed stack array per task would cost
        // a memset per channel at batch 1)
        T::with_scratch(2 * MAX_ROW, |hbuf| {
            let (h0, h1) = hbuf.split_at_mut(MAX_ROW);
            let mut acc = [h0, h1];
            for s in 0..nc {
                for yy in 0..2 * h {
                    let (a, m) = (yy % 2, yy / 2);
                    for (b, accb) in acc.iter_mut().enumerate() {
                        let accb = &mut accb[..w];
                        accb.fill(bv);
                        for &(ky, dy) in &TAPS[a] {
                            let iy = m as isize + dy;
                            if iy < 0 || iy >= h as isize {
                                continue;
                            }
                            for &(kx, dx) in &TAPS[b] {
                                let row = &cols[((o * 4 + ky) * 4 + kx) * row_len
                                    + s * hw
                                    + iy as usize * w..][..w];
                                // accb[n] += row[n + dx] for 0 <= n + dx < w
                                match dx {
                                    0 => accb.iter_mut().zip(row).for_each(|(q, &v)| *q += v),
                                    1 => accb[..w - 1]
                                        .iter_mut()
                                        .zip(&row[1..])
                                        .for_each(|(q, &v)| *q += v),
                                    _ => accb[1..]
                                        .iter_mut()
                                        .zip(&row[..w - 1])
                                        .for_each(|(q, &v)| *q += v),
                                }
                            }
                        }
                    }
                    let out = &mut dst[s * ohw + yy * 2 * w..][..2 * w];
                    for (nn, pair) in out.chunks_exact_mut(2).enumerate() {
                        pair[0] = acc[0][nn];
                        pair[1] = acc[1][nn];
                    }
                }
            }
        });
    });
}

fn add_bias<T: Scalar>(y: &mut [T], bias: &[T], p: usize) {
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
fn accumulate_bias_grad<T: Scalar>(gb: &mut [T], dy: &[T], p: usize, par: Par) {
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
/// few-column products ([`crate::panels`]). Each is made on first use and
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
    fn of(&self, weight: &[T], cols: usize) -> &[T] {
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
    fn reset(&mut self) {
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

weight_accessors!(Linear, "[out][in]");
weight_accessors!(Conv2d, "[out][in][k][k]");
weight_accessors!(ConvTranspose2d, "[in][out][k][k]");

/// Fully connected layer `y = W x + b`, `W: [out, in]` (PyTorch layout).
/// Batched input is `[in][N]` (feature-major), output `[out][N]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear<T> {
    /// Input features.
    pub n_in: usize,
    /// Output features.
    pub n_out: usize,
    /// `[out][in]` row-major (see [`Linear::weight`]).
    weight: Vec<T>,
    /// `[out]`.
    pub bias: Vec<T>,
    copies: WeightCopies<T>,
}

impl<T: Scalar> Linear<T> {
    /// A zero-initialised layer.
    pub fn new(n_in: usize, n_out: usize) -> Self {
        Linear {
            n_in,
            n_out,
            weight: vec![T::ZERO; n_in * n_out],
            bias: vec![T::ZERO; n_out],
            copies: WeightCopies::default(),
        }
    }

    /// `y[out][N] = W x[in][N] + b`.
    pub fn forward(&self, x: &[T], n: usize, y: &mut [T], par: Par) -> Result<()> {
        check_len("linear input", self.n_in * n, x.len())?;
        check_len("linear output", self.n_out * n, y.len())?;
        gemm(
            y,
            n,
            self.n_out,
            n,
            self.n_in,
            self.copies.lhs(&self.weight, self.n_in),
            Op::n(x, n),
            false,
            par,
        );
        add_bias(y, &self.bias, n);
        Ok(())
    }

    /// `dx = W^T dy`.
    pub fn backward_input(&self, dy: &[T], n: usize, dx: &mut [T], par: Par) -> Result<()> {
        check_len("linear output grad", self.n_out * n, dy.len())?;
        check_len("linear input grad", self.n_in * n, dx.len())?;
        gemm(
            dx,
            n,
            self.n_in,
            n,
            self.n_out,
            self.copies.lhs_t(&self.weight, self.n_in, n),
            Op::n(dy, n),
            false,
            par,
        );
        Ok(())
    }

    /// `grad.weight += dy x^T`, `grad.bias += sum_n dy`.
    pub fn backward_params(
        &self,
        x: &[T],
        dy: &[T],
        n: usize,
        grad: &mut Linear<T>,
        par: Par,
    ) -> Result<()> {
        check_len("linear input", self.n_in * n, x.len())?;
        check_len("linear output grad", self.n_out * n, dy.len())?;
        check_len("linear weight grad", self.weight.len(), grad.weight.len())?;
        check_len("linear bias grad", self.bias.len(), grad.bias.len())?;
        gemm(
            grad.weight_mut(),
            self.n_in,
            self.n_out,
            self.n_in,
            n,
            Op::n(dy, n),
            Op::t(x, n),
            true,
            par,
        );
        accumulate_bias_grad(&mut grad.bias, dy, n, par);
        Ok(())
    }
}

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

    /// The shape for [`crate::narrow_conv`]'s direct kernels where they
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
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        x: &[T],
        n: usize,
        h: usize,
        w: usize,
        y: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        self.check_io(x.len(), y.len(), n, h, w, ("conv2d input", "conv2d output"))?;
        let g = self.geom(n, h, w);
        let ohw = g.ho * g.wo;
        let ckk = self.cin * self.k * self.k;
        if self.output_side() {
            return self.forward_output_side(x, n, h, w, y, cols, par);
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
            gemm_im2col(
                x,
                &g,
                n,
                ohw,
                self.cout,
                ckk,
                WeightAt::Slice(&self.weight, &self.copies),
                y,
                cols,
                par,
            );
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
    #[allow(clippy::too_many_arguments)]
    pub(crate) unsafe fn output_side_block_forward(
        &self,
        wperm: &[T],
        xb: &[T],
        (n, h, w): (usize, usize, usize),
        s0: usize,
        ns: usize,
        yp: SyncPtr<T>,
        t: &mut [T],
    ) {
        let (k, hw) = (self.k, h * w);
        let okk = self.cout * k * k;
        let m = ns * hw;
        if let (Some(shape), Some(wp), Some(xb32), Some(b32)) = (
            self.narrow_shape(h, w),
            T::as_f32(wperm),
            T::as_f32(xb),
            T::as_f32(&self.bias),
        ) {
            let y32 = yp.0 as *mut f32;
            for s in 0..ns {
                // SAFETY: T is f32 (`as_f32` succeeded above), `narrow_shape`
                // returned only if `applies()`; s0 + s < n, and sample s0 + s of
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
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn output_side_block_vjp(
        &self,
        wperm_t: &[T],
        dy: &[T],
        (n, h, w): (usize, usize, usize),
        s0: usize,
        ns: usize,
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
        if let (Some(shape), Some(wf), Some(dy32), Some(out32)) = (
            self.narrow_shape(h, w),
            T::as_f32(wperm_t),
            T::as_f32(dy),
            T::as_f32_mut(out),
        ) {
            let op = out32.as_mut_ptr();
            for s in 0..ns {
                // SAFETY: `narrow_shape` returned only if `applies()`; the kernel
                // writes channel i at s hw + i m, inside `out`, which holds
                // cin x ns hw values (asserted above).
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
    #[allow(clippy::too_many_arguments)]
    pub fn backward_input(
        &self,
        dy: &[T],
        n: usize,
        h: usize,
        w: usize,
        dx: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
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
        let ckk = self.cin * self.k * self.k;
        if self.output_side() {
            return self.backward_input_output_side(dy, n, h, w, dx, cols, par);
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
            n,
            ohw,
            self.cout,
            ckk,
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
    #[allow(clippy::too_many_arguments)]
    pub fn backward_params(
        &self,
        x: &[T],
        dy: &[T],
        n: usize,
        h: usize,
        w: usize,
        grad: &mut Conv2d<T>,
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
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
            return self.backward_params_output_side(x, dy, n, h, w, grad, cols, par);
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

/// `dst[y][x] += src[y + dy][x + dx]` where the source is inside the plane.
fn shift_add<T: Scalar>(src: &[T], dst: &mut [T], h: usize, w: usize, dy: isize, dx: isize) {
    let (x0, x1) = (
        (-dx).max(0) as usize,
        (w as isize - dx).clamp(0, w as isize) as usize,
    );
    if x0 >= x1 {
        return;
    }
    for yy in 0..h {
        let sy = yy as isize + dy;
        if sy < 0 || sy >= h as isize {
            continue;
        }
        let srow = &src[sy as usize * w..(sy as usize + 1) * w];
        let drow = &mut dst[yy * w..(yy + 1) * w];
        let sx0 = (x0 as isize + dx) as usize;
        for (d, &v) in drow[x0..x1].iter_mut().zip(&srow[sx0..sx0 + (x1 - x0)]) {
            *d += v;
        }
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

    #[allow(clippy::too_many_arguments)]
    fn forward_output_side(
        &self,
        x: &[T],
        n: usize,
        h: usize,
        w: usize,
        y: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let (k, hw) = (self.k, h * w);
        let okk = self.cout * k * k;
        let wlen = okk * self.cin;
        let cn = chunk_samples(okk * hw, n);
        grow(cols, wlen);
        self.permuted_weights(false, &mut cols[..wlen]);
        if let (Some(shape), Some(wp), Some(x32), Some(b32), Some(y32)) = (
            self.narrow_shape(h, w),
            T::as_f32(&cols[..wlen]),
            T::as_f32(x),
            T::as_f32(&self.bias),
            T::as_f32_mut(y),
        ) {
            narrow_conv::forward_batch(&shape, wp, b32, x32, n, y32, par);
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

    #[allow(clippy::too_many_arguments)]
    fn backward_input_output_side(
        &self,
        dy: &[T],
        n: usize,
        h: usize,
        w: usize,
        dx: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let (k, hw) = (self.k, h * w);
        let okk = self.cout * k * k;
        let wlen = okk * self.cin;
        grow(cols, wlen);
        self.permuted_weights(true, &mut cols[..wlen]);
        if let (Some(shape), Some(wf), Some(dy32), Some(dx32)) = (
            self.narrow_shape(h, w),
            T::as_f32(&cols[..wlen]),
            T::as_f32(dy),
            T::as_f32_mut(dx),
        ) {
            narrow_conv::vjp_batch(&shape, wf, dy32, n, dx32, par);
            return Ok(());
        }
        let g = self.grad_geom(n, h, w);
        gemm_im2col(
            dy,
            &g,
            n,
            hw,
            self.cin,
            okk,
            WeightAt::Buffer,
            dx,
            cols,
            par,
        );
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn backward_params_output_side(
        &self,
        x: &[T],
        dy: &[T],
        n: usize,
        h: usize,
        w: usize,
        grad: &mut Conv2d<T>,
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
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
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        x: &[T],
        n: usize,
        h: usize,
        w: usize,
        y: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        self.check_io(
            x.len(),
            y.len(),
            n,
            h,
            w,
            ("conv_transpose2d input", "conv_transpose2d output"),
        )?;
        let g = self.geom(n, h, w);
        let hw = h * w;
        let fast = self.k == 4 && self.stride == 2 && self.pad == 1 && w <= MAX_ROW;
        let okk = self.cout * self.k * self.k;
        if fast && w >= PHASE_MIN_WIDTH {
            if !self.forward_direct(x, n, h, w, y, cols, par) {
                self.forward_phases(x, n, h, w, y, cols, par);
            }
            return Ok(());
        }
        let yp = SyncPtr(y.as_mut_ptr());
        gemm_t_col2im(
            x,
            n,
            hw,
            self.cin,
            okk,
            (&self.weight, &self.copies),
            cols,
            par,
            // SAFETY: `y` holds cout * n * ho * wo elements (`check_io` above;
            // = 4 hw per sample for 4x4/s2/p1) and is borrowed exclusively; each
            // chunk's samples n0..n0+nc are its own.
            |cols, n0, nc, ip| unsafe {
                if fast {
                    col2im_k4s2p1(cols, self.cout, n, h, w, n0, nc, &self.bias, yp, ip)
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

    /// The forward by [`crate::direct`]'s kernel where it applies (`f32`,
    /// 16-pixel rows, AVX-512): the same bits as [`Self::forward_phases`].
    /// Returns whether it ran. Shapes are checked by the caller.
    #[allow(clippy::too_many_arguments)]
    fn forward_direct(
        &self,
        x: &[T],
        n: usize,
        h: usize,
        w: usize,
        y: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> bool {
        let wide = crate::direct::forward_applies(self.cin, self.cout, w);
        if !wide && !crate::direct_avx2::forward_applies(self.cin, self.cout, w) {
            return false;
        }
        match (
            T::as_f32(x),
            T::as_f32(&self.weight),
            T::as_f32(&self.bias),
            T::as_f32_mut(y),
            T::as_f32_vec(cols),
        ) {
            (Some(x), Some(wt), Some(b), Some(y), Some(cols)) => {
                let (ci, co) = (self.cin, self.cout);
                if wide {
                    crate::direct::tconv_forward(x, ci, co, n, h, wt, b, y, cols, par);
                } else {
                    crate::direct_avx2::tconv_forward(x, ci, co, n, h, wt, b, y, cols, par);
                }
                true
            }
            _ => false,
        }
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
    #[allow(clippy::too_many_arguments)]
    fn forward_phases(
        &self,
        x: &[T],
        n: usize,
        h: usize,
        w: usize,
        y: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) {
        let (ci, co, hw) = (self.cin, self.cout, h * w);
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
                phase_cols(x, ci, n, h, w, n0, nc, xs, ip);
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
                unsafe { interleave_phases(ps, co, n, h, w, n0, nc, &self.bias, yp, ip) };
            },
        );
    }

    /// Input VJP: `dx = W (im2col dy)` (overwrites `dx`).
    #[allow(clippy::too_many_arguments)]
    pub fn backward_input(
        &self,
        dy: &[T],
        n: usize,
        h: usize,
        w: usize,
        dx: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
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
        if self.k == 4 && self.stride == 2 && self.pad == 1 {
            if let (true, Some(dy), Some(wt), Some(dx), Some(cols)) = (
                crate::direct::vjp_applies(self.cin, self.cout, w),
                T::as_f32(dy),
                T::as_f32(&self.weight),
                T::as_f32_mut(dx),
                T::as_f32_vec(cols),
            ) {
                crate::direct::tconv_vjp(dy, self.cin, self.cout, n, h, wt, dx, cols, par);
                return Ok(());
            }
            if let (true, Some(dy), Some(wt), Some(dx), Some(cols)) = (
                crate::direct_avx2::vjp_applies(self.cin, self.cout, w),
                T::as_f32(dy),
                T::as_f32(&self.weight),
                T::as_f32_mut(dx),
                T::as_f32_vec(cols),
            ) {
                let (ci, co) = (self.cin, self.cout);
                crate::direct_avx2::tconv_vjp(dy, ci, co, n, h, w, wt, dx, cols, par);
                return Ok(());
            }
        }
        self.backward_input_im2col(dy, n, h, w, dx, cols, par);
        Ok(())
    }

    /// [`Self::backward_input`] through an im2col of `dy` and one GEMM
    /// per chunk of samples (shapes checked by the caller).
    #[allow(clippy::too_many_arguments)]
    fn backward_input_im2col(
        &self,
        dy: &[T],
        n: usize,
        h: usize,
        w: usize,
        dx: &mut [T],
        cols: &mut Vec<T>,
        par: Par,
    ) {
        let g = self.geom(n, h, w);
        let okk = self.cout * self.k * self.k;
        gemm_im2col(
            dy,
            &g,
            n,
            h * w,
            self.cin,
            okk,
            WeightAt::Slice(&self.weight, &self.copies),
            dx,
            cols,
            par,
        );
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
        n: usize,
        h: usize,
        w: usize,
        dx: &mut [T],
        grad: &mut ConvTranspose2d<T>,
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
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
    #[allow(clippy::too_many_arguments)]
    pub fn backward_params(
        &self,
        x: &[T],
        dy: &[T],
        n: usize,
        h: usize,
        w: usize,
        grad: &mut ConvTranspose2d<T>,
        cols: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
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

/// Positional norm: LayerNorm over the `c` channels at each pixel
/// (`eps = 1e-5`, biased variance), then `gamma[c] * xhat + beta[c]`.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerNorm<T> {
    /// Channels.
    pub c: usize,
    /// Variance epsilon.
    pub eps: f64,
    /// Scale `[c]`.
    pub gamma: Vec<T>,
    /// Shift `[c]`.
    pub beta: Vec<T>,
}

/// Pixels per block of the blocked norm loops (so that a block of all
/// channels stays in cache).
fn norm_block(c: usize) -> usize {
    (65536 / c.max(1)).clamp(16, 4096)
}

/// [`norm_block`], halved where needed so that a batch-1 pass on two cores
/// (with a [`crate::par::PairHelper`]) has two blocks to share, when
/// `may_split` (no per-block sums depend on the blocking).
fn norm_block_for(c: usize, p: usize, par: Par, may_split: bool) -> usize {
    let pb = norm_block(c);
    if may_split && p >= 32 && threads(par) > 1 && crate::par::pair_active() {
        pb.min(p.div_ceil(2))
    } else {
        pb
    }
}

const MAX_BLOCK: usize = 4096;

impl<T: Scalar> LayerNorm<T> {
    /// Identity-initialised norm (`gamma = 1`, `beta = 0`, `eps = 1e-5`).
    pub fn new(c: usize) -> Self {
        LayerNorm {
            c,
            eps: 1e-5,
            gamma: vec![T::ONE; c],
            beta: vec![T::ZERO; c],
        }
    }

    /// The scale `[c]` (PyTorch's `weight`).
    pub fn gamma(&self) -> &[T] {
        &self.gamma
    }

    /// `(gamma, beta)`, to change.
    pub fn tensors_mut(&mut self) -> [&mut Vec<T>; 2] {
        [&mut self.gamma, &mut self.beta]
    }

    /// Forward over `p` pixels of CNHW data `x [c][p]`: writes `y` and the
    /// statistics the backward pass needs with `x`, `mean [p]` and
    /// `rstd [p] = 1/sqrt(var + eps)` (the normalised input is recomputed
    /// from them, bitwise as here: one array fewer to write and keep).
    pub fn forward(
        &self,
        x: &[T],
        p: usize,
        y: &mut [T],
        mean: &mut [T],
        rstd: &mut [T],
    ) -> Result<()> {
        self.forward_fused(x, p, y, mean, rstd, false, Par::Seq)
    }

    /// [`LayerNorm::forward`], optionally followed by a ReLU (`y = max(., 0)`),
    /// blocked over pixels and parallel over pixel blocks when `par` says so.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_fused(
        &self,
        x: &[T],
        p: usize,
        y: &mut [T],
        mean: &mut [T],
        rstd: &mut [T],
        relu: bool,
        par: Par,
    ) -> Result<()> {
        check_len("layer-norm output", self.c * p, y.len())?;
        let outs = [(self, SyncPtr(y.as_mut_ptr()))];
        self.forward_impl(x, p, &outs, mean, rstd, relu, par)
    }

    /// [`Self::forward_fused`] with a ReLU, into workspace buffers: `y`
    /// (`c x p`), `mean` and `rstd` (`p`) are grown to fit first.
    pub(crate) fn forward_relu_into(
        &self,
        x: &[T],
        p: usize,
        y: &mut Vec<T>,
        mean: &mut Vec<T>,
        rstd: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let y = sized(y, self.c * p);
        self.forward_fused(x, p, y, sized(mean, p), sized(rstd, p), true, par)
    }

    /// Two norms of the same input in one pass (the two branches of a
    /// residual block): the statistics `mean` and `rstd` are shared, `y`
    /// gets `self`'s scale and shift and `y2` those of `other` (which must
    /// have the same channels and `eps`), each optionally through a ReLU.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_fused_pair(
        &self,
        other: &LayerNorm<T>,
        x: &[T],
        p: usize,
        y: &mut [T],
        y2: &mut [T],
        mean: &mut [T],
        rstd: &mut [T],
        relu: bool,
        par: Par,
    ) -> Result<()> {
        self.check_pair(other)?;
        check_len("layer-norm output", self.c * p, y.len())?;
        check_len("layer-norm second output", self.c * p, y2.len())?;
        let outs = [
            (self, SyncPtr(y.as_mut_ptr())),
            (other, SyncPtr(y2.as_mut_ptr())),
        ];
        self.forward_impl(x, p, &outs, mean, rstd, relu, par)
    }

    fn check_pair(&self, other: &LayerNorm<T>) -> Result<()> {
        check_len("paired layer-norm channels", self.c, other.c)?;
        check_len("paired layer-norm gamma", self.c, other.gamma.len())?;
        check_len("paired layer-norm beta", self.c, other.beta.len())?;
        if self.eps != other.eps {
            return Err(crate::Error::Config(format!(
                "paired layer norms with different eps ({} and {})",
                self.eps, other.eps
            )));
        }
        Ok(())
    }

    /// Shared forward: every `(norm, y)` of `outs` has `y` valid for
    /// `c * p` elements (checked by the callers).
    #[allow(clippy::too_many_arguments)]
    fn forward_impl(
        &self,
        x: &[T],
        p: usize,
        outs: &[(&LayerNorm<T>, SyncPtr<T>)],
        mean_out: &mut [T],
        rstd: &mut [T],
        relu: bool,
        par: Par,
    ) -> Result<()> {
        for (m, _) in outs {
            self.check_affine(m)?;
        }
        // (the blocking never changes a value: statistics are per pixel)
        let pb = norm_block_for(self.c, p, par, true);
        let mut dests = [(self, None), (self, None)];
        for (d, &(norm, yp)) in dests.iter_mut().zip(outs) {
            *d = (norm, Some(yp));
        }
        self.forward_core(
            x,
            p,
            pb,
            mean_out,
            rstd,
            par,
            &dests[..outs.len()],
            relu,
            0,
            |_, _, _| {},
        )
    }

    fn check_affine(&self, m: &LayerNorm<T>) -> Result<()> {
        check_len("layer-norm gamma", self.c, m.gamma.len())?;
        check_len("layer-norm beta", self.c, m.beta.len())
    }

    /// The forward by pixel blocks of whole samples (`sample_px` pixels
    /// each), handing every block's outputs to `consume(p0, len, ys)`,
    /// where `ys[k]` is the output of `norms[k]` (`[c][len]`, row stride
    /// `len`) for pixels `p0..p0 + len`, and a scratch of `scratch_per_px *
    /// len` values: the outputs never go to memory, so a consumer that
    /// works on pixel columns or whole samples (a 1x1 convolution, the
    /// head's 3x3) reads them from cache. Same statistics, same bits as
    /// [`Self::forward_fused`].
    /// The blocks run in parallel as `par` says; `consume` runs on the
    /// block's thread.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward_blocks(
        &self,
        norms: &[&LayerNorm<T>],
        x: &[T],
        p: usize,
        sample_px: usize,
        mean_out: &mut [T],
        rstd: &mut [T],
        relu: bool,
        par: Par,
        scratch_per_px: usize,
        consume: impl Fn(usize, usize, &[&[T]], &mut [T]) + Sync,
    ) -> Result<()> {
        for m in norms {
            self.check_pair(m)?;
        }
        let c = self.c;
        let k = norms.len();
        debug_assert!(k <= 2);
        let pb = whole_samples(norm_block(c), sample_px);
        let mut dests = [(self, None), (self, None)];
        for (d, &norm) in dests.iter_mut().zip(norms) {
            *d = (norm, None);
        }
        self.forward_core(
            x,
            p,
            pb,
            mean_out,
            rstd,
            par,
            &dests[..k],
            relu,
            k * c + scratch_per_px,
            |p0, len, extra| {
                let (ys, scratch) = extra.split_at_mut(k * c * len);
                let rows = c * len;
                match k {
                    0 => consume(p0, len, &[], scratch),
                    1 => consume(p0, len, &[&ys[..rows]], scratch),
                    _ => consume(p0, len, &[&ys[..rows], &ys[rows..2 * rows]], scratch),
                }
            },
        )
    }

    /// The blocked forward: per block of `pb` pixels (in parallel as `par`
    /// says), the statistics and the outputs of every `(norm, dest)` of
    /// `outs` (its scale and shift, through a ReLU when `relu`), then
    /// `done(p0, len, extra)`, with `extra` a scratch of `extra_per_px *
    /// len` values. `dest = Some(y)`: row `ci` of the block goes to
    /// `y[ci p + p0..][..len]` (a `[c][p]` buffer of the caller, checked by
    /// it); `None`: output `k` goes to the scratch's rows `extra[(k c +
    /// ci) len..][..len]` (the first `k` of `outs` are scratch outputs).
    #[allow(clippy::too_many_arguments)]
    fn forward_core(
        &self,
        x: &[T],
        p: usize,
        pb: usize,
        mean_out: &mut [T],
        rstd: &mut [T],
        par: Par,
        outs: &[(&LayerNorm<T>, Option<SyncPtr<T>>)],
        relu: bool,
        extra_per_px: usize,
        done: impl Fn(usize, usize, &mut [T]) + Sync,
    ) -> Result<()> {
        let c = self.c;
        check_len("layer-norm input", c * p, x.len())?;
        check_len("layer-norm mean cache", p, mean_out.len())?;
        check_len("layer-norm rstd cache", p, rstd.len())?;
        for (k, (norm, dest)) in outs.iter().enumerate() {
            self.check_affine(norm)?;
            if dest.is_none() && (k + 1) * c > extra_per_px {
                return Err(crate::Error::Config(format!(
                    "layer-norm scratch output {k} needs {} values per pixel, {extra_per_px} given",
                    (k + 1) * c
                )));
            }
        }
        let inv_c = T::from_f64(1.0 / c as f64);
        let eps = T::from_f64(self.eps);
        let pb = pb.clamp(1, MAX_BLOCK);
        let nb = p.div_ceil(pb);
        let (mp, rp) = (SyncPtr(mean_out.as_mut_ptr()), SyncPtr(rstd.as_mut_ptr()));
        for_each(par, nb, c * p, |b| {
            let p0 = b * pb;
            let len = pb.min(p - p0);
            // Stage the block's rows in a contiguous buffer: the rows of the
            // CNHW buffer are a power-of-two stride apart and would thrash
            // the caches across the strips below. Its rows are padded to a
            // stride of an odd number of cache lines' worth of 16 values
            // (`ld`), so that a strip's rows fall in different cache sets.
            let ld = stage_stride(len);
            T::with_scratch(c * ld + extra_per_px * len, |scratch| {
                let (buf, extra) = scratch.split_at_mut(c * ld);
                for (ci, row) in buf.chunks_exact_mut(ld).enumerate() {
                    row[..len].copy_from_slice(&x[ci * p + p0..ci * p + p0 + len]);
                }
                let ep = extra.as_mut_ptr();
                let mut rows = [NormRows {
                    gamma: &[][..],
                    beta: &[][..],
                    base: std::ptr::null_mut(),
                    stride: 0,
                }; 2];
                for (k, (r, (norm, dest))) in rows.iter_mut().zip(outs).enumerate() {
                    let (base, stride) = match dest {
                        // SAFETY: p0 = b pb < p, inside the caller's c x p
                        // output `y` (its size checked by the caller, as the
                        // doc above says); only block b writes its columns.
                        Some(y) => (unsafe { y.at(p0) }, p),
                        // SAFETY: (k + 1) c <= extra_per_px (checked above for
                        // scratch outputs), so k c len lies within `extra`.
                        None => (unsafe { ep.add(k * c * len) }, len),
                    };
                    *r = NormRows {
                        gamma: &norm.gamma,
                        beta: &norm.beta,
                        base,
                        stride,
                    };
                }
                let rows = &rows[..outs.len()];
                // SAFETY: `mean_out` and `rstd` hold p values (`check_len`
                // above), p0 + len <= p, and only block b takes [p0, p0 + len).
                let (mean, rs) = unsafe { (mp.slice(p0, len), rp.slice(p0, len)) };
                let mut j0 = 0;
                while j0 + NORM_STRIP <= len {
                    // SAFETY: j0 + NORM_STRIP <= len (loop bound), so every
                    // output row's columns j0.. of this strip lie in block b's
                    // own [p0, p0 + len) (or in its `extra` rows of len).
                    unsafe {
                        norm_strip(buf, ld, c, j0, NORM_STRIP, inv_c, eps, mean, rs, rows, relu)
                    };
                    j0 += NORM_STRIP;
                }
                if j0 < len {
                    // SAFETY: j0 < len and the strip is len - j0 columns wide,
                    // so it stays in block b's own columns (or `extra` rows).
                    unsafe {
                        norm_strip(buf, ld, c, j0, len - j0, inv_c, eps, mean, rs, rows, relu)
                    };
                }
                done(p0, len, extra);
            });
        });
        Ok(())
    }

    /// Input VJP: `dx = rstd * (g - mean_c g - xhat * mean_c(g * xhat))`
    /// with `g = gamma * dy`, `xhat` recomputed from the forward's input
    /// `x` and its `mean`, `rstd`. `s1`, `s2` are scratch of length `p`.
    #[allow(clippy::too_many_arguments)]
    pub fn backward_input(
        &self,
        dy: &[T],
        x: &[T],
        mean: &[T],
        rstd: &[T],
        p: usize,
        dx: &mut [T],
        s1: &mut [T],
        s2: &mut [T],
    ) -> Result<()> {
        check_len("layer-norm scratch", 2 * p, s1.len() + s2.len())?;
        self.backward_fused(dy, None, x, mean, rstd, p, dx, false, None, Par::Seq)
    }

    /// Fused backward of `[ReLU o] LayerNorm`: with `relu_out = Some(r)` (the
    /// ReLU's output in the forward pass with these `gamma`, `beta`) the
    /// upstream `dy` is first masked by `r > 0`; the mask is recomputed from
    /// `xhat` (itself recomputed from the forward's input `x`, `mean` and
    /// `rstd`) exactly as the forward computed `r` (bitwise the same, one
    /// array less to read), so only the length of `r` is used. Writes
    /// (or with `accumulate` adds) the input gradient to `dx`, and with
    /// `grad` accumulates the gamma/beta gradients.
    #[allow(clippy::too_many_arguments)]
    pub fn backward_fused(
        &self,
        dy: &[T],
        relu_out: Option<&[T]>,
        x: &[T],
        mean: &[T],
        rstd: &[T],
        p: usize,
        dx: &mut [T],
        accumulate: bool,
        grad: Option<&mut LayerNorm<T>>,
        par: Par,
    ) -> Result<()> {
        if let Some(r) = relu_out {
            check_len("relu output cache", self.c * p, r.len())?;
        }
        let branch = LnBranch {
            norm: self,
            dy,
            relu: relu_out.is_some(),
            grad,
        };
        let stats = NormStats { x, mean, rstd };
        self.backward_impl(&mut [branch], stats, p, dx, accumulate, par)
    }

    /// Backward of [`LayerNorm::forward_fused_pair`]: the input gradient of
    /// both branches (upstream `dy` through `self`, `dy2` through `other`,
    /// each masked by its ReLU output when given) in one pass, written (or
    /// with `accumulate` added) to `dx`; with `grad`/`grad2` the branches'
    /// gamma/beta gradients are accumulated.
    #[allow(clippy::too_many_arguments)]
    pub fn backward_fused_pair(
        &self,
        other: &LayerNorm<T>,
        dy: &[T],
        relu_out: Option<&[T]>,
        dy2: &[T],
        relu_out2: Option<&[T]>,
        x: &[T],
        mean: &[T],
        rstd: &[T],
        p: usize,
        dx: &mut [T],
        accumulate: bool,
        grad: Option<&mut LayerNorm<T>>,
        grad2: Option<&mut LayerNorm<T>>,
        par: Par,
    ) -> Result<()> {
        self.check_pair(other)?;
        for r in [relu_out, relu_out2].into_iter().flatten() {
            check_len("relu output cache", self.c * p, r.len())?;
        }
        let mut branches = [
            LnBranch {
                norm: self,
                dy,
                relu: relu_out.is_some(),
                grad,
            },
            LnBranch {
                norm: other,
                dy: dy2,
                relu: relu_out2.is_some(),
                grad: grad2,
            },
        ];
        let stats = NormStats { x, mean, rstd };
        self.backward_impl(&mut branches, stats, p, dx, accumulate, par)
    }

    #[allow(clippy::too_many_arguments)]
    fn backward_impl(
        &self,
        branches: &mut [LnBranch<'_, T>],
        stats: NormStats<'_, T>,
        p: usize,
        dx: &mut [T],
        accumulate: bool,
        par: Par,
    ) -> Result<()> {
        for br in branches.iter() {
            check_len("layer-norm output grad", self.c * p, br.dy.len())?;
        }
        // The parameter gradients are summed per block, so only a pass
        // without them may change the blocking.
        let may_split = branches.iter().all(|b| b.grad.is_none());
        let pb = norm_block_for(self.c, p, par, may_split);
        self.backward_core(branches, stats, p, pb, dx, accumulate, par, None)
    }

    /// The input VJP by pixel blocks of whole samples (`sample_px` pixels
    /// each) whose upstream gradients come from `produce(p0, len, dys)`,
    /// which fills `dys [branch][c][len]` (row stride `len`) for pixels
    /// `p0..p0 + len` on the block's thread, given a scratch of
    /// `scratch_per_px * len` values: the upstream never goes to
    /// memory. Same bits as [`Self::backward_fused`] (pair) given the
    /// same upstream. `relus[k]`: whether branch `k` had a ReLU after it.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward_blocks(
        &self,
        norms: &[(&LayerNorm<T>, bool)],
        x: &[T],
        mean: &[T],
        rstd: &[T],
        p: usize,
        sample_px: usize,
        dx: &mut [T],
        par: Par,
        scratch_per_px: usize,
        produce: &UpstreamBlocks<'_, T>,
    ) -> Result<()> {
        if norms.is_empty() || norms.len() > 2 {
            return Err(crate::Error::Config(format!(
                "blocked layer-norm backward with {} branches (1 or 2)",
                norms.len()
            )));
        }
        for &(norm, _) in norms {
            self.check_pair(norm)?;
        }
        let last = norms.len() - 1;
        let mut list = [0, last].map(|i| LnBranch {
            norm: norms[i].0,
            dy: &[],
            relu: norms[i].1,
            grad: None,
        });
        let n = norms.len();
        let pb = whole_samples(norm_block(self.c), sample_px);
        let stats = NormStats { x, mean, rstd };
        self.backward_core(
            &mut list[..n],
            stats,
            p,
            pb,
            dx,
            false,
            par,
            Some((produce, scratch_per_px)),
        )
    }

    /// The blocked backward (see [`Self::backward_impl`]); with `produce`,
    /// each block's upstream comes from it instead of the branches' `dy`.
    #[allow(clippy::too_many_arguments)]
    fn backward_core(
        &self,
        branches: &mut [LnBranch<'_, T>],
        stats: NormStats<'_, T>,
        p: usize,
        pb: usize,
        dx: &mut [T],
        accumulate: bool,
        par: Par,
        produce: Option<(&UpstreamBlocks<'_, T>, usize)>,
    ) -> Result<()> {
        let c = self.c;
        let NormStats { x, mean, rstd } = stats;
        check_len("layer-norm input", c * p, x.len())?;
        check_len("layer-norm mean cache", p, mean.len())?;
        check_len("layer-norm rstd cache", p, rstd.len())?;
        check_len("layer-norm input grad", c * p, dx.len())?;
        for br in branches.iter_mut() {
            check_len("layer-norm gamma", c, br.norm.gamma.len())?;
            check_len("layer-norm beta", c, br.norm.beta.len())?;
            if let Some(g) = br.grad.as_deref() {
                check_len("layer-norm gamma grad", c, g.gamma.len())?;
                check_len("layer-norm beta grad", c, g.beta.len())?;
            }
        }
        let inv_c = T::from_f64(1.0 / c as f64);
        let pb = pb.clamp(1, MAX_BLOCK);
        let nb = p.div_ceil(pb);
        let nbr = branches.len();
        // Parameter gradients are summed while each block's rows are staged
        // (no second pass over dy and xhat): per block and channel a partial
        // (sum dy' xhat, sum dy') in f64, added over the blocks in order
        // afterwards, a fixed order whatever the thread count. At most two
        // branches, held in arrays: the VJP path (no grads) allocates nothing.
        debug_assert!(branches.len() <= 2);
        let mut partials: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
        for (part, br) in partials.iter_mut().zip(branches.iter()) {
            if br.grad.is_some() {
                *part = vec![0.0; 2 * nb * c];
            }
        }
        let [p0_ptr, p1_ptr] = &mut partials;
        let partial_ptrs = [SyncPtr(p0_ptr.as_mut_ptr()), SyncPtr(p1_ptr.as_mut_ptr())];
        let branches_ref = &*branches;
        let dxp = SyncPtr(dx.as_mut_ptr());
        for_each(par, nb, c * p, |b| {
            let branches = branches_ref;
            let p0 = b * pb;
            let len = pb.min(p - p0);
            // Stage gamma * masked upstream (summed over the branches) and
            // xhat of the block contiguously (see forward_impl), reading
            // every global row once, row by row; then the per-pixel sums by
            // strips (in registers, see `strip_sums`) and the input gradient
            // row by row.
            let ld = stage_stride(len);
            let extra = produce.map_or(0, |(_, sp)| (nbr * c + sp) * len);
            T::with_scratch(2 * c * ld + extra, |buf| {
                let (gbuf, rest) = buf.split_at_mut(c * ld);
                let (xbuf, rest) = rest.split_at_mut(c * ld);
                let dy_len = if produce.is_some() { nbr * c * len } else { 0 };
                let (dyblk, pscratch) = rest.split_at_mut(dy_len);
                if let Some((f, _)) = produce {
                    f(p0, len, dyblk, pscratch);
                }
                let dyblk = &*dyblk;
                for (ci, (grow_, xrow)) in gbuf
                    .chunks_exact_mut(ld)
                    .zip(xbuf.chunks_exact_mut(ld))
                    .enumerate()
                {
                    let (grow_, xrow) = (&mut grow_[..len], &mut xrow[..len]);
                    let upstream = |k: usize| -> &[T] {
                        if produce.is_some() {
                            &dyblk[(k * c + ci) * len..][..len]
                        } else {
                            &branches[k].dy[ci * p + p0..ci * p + p0 + len]
                        }
                    };
                    let branch = |k: usize| BranchRow {
                        dy: upstream(k),
                        gamma: branches[k].norm.gamma[ci],
                        beta: branches[k].norm.beta[ci],
                        relu: branches[k].relu,
                    };
                    let rows = StagedRows {
                        x: &x[ci * p + p0..ci * p + p0 + len],
                        mean: &mean[p0..p0 + len],
                        rstd: &rstd[p0..p0 + len],
                        xhat: xrow,
                        g: grow_,
                    };
                    stage_norm_grad_row(rows, branch(0), (nbr == 2).then(|| branch(1)));
                    let xrow = &*xrow;
                    for (k, br) in branches.iter().enumerate() {
                        if br.grad.is_some() {
                            let (g, bt) = (br.norm.gamma[ci], br.norm.beta[ci]);
                            let relu = br.relu.then_some((g, bt));
                            let (sg, sb) = param_partial(upstream(k), xrow, relu);
                            // SAFETY: `br.grad` is Some, so partials[k] holds
                            // 2 nb c values; b < nb, ci < c, and only block b
                            // takes entries [2 (b c + ci), +2).
                            let slot = unsafe { partial_ptrs[k].slice(2 * (b * c + ci), 2) };
                            slot[0] = sg;
                            slot[1] = sb;
                        }
                    }
                }
                let staged = GradStaged {
                    g: gbuf,
                    xhat: xbuf,
                    ld,
                    c,
                    inv_c,
                };
                let mut s1 = [T::ZERO; MAX_BLOCK];
                let mut s2 = [T::ZERO; MAX_BLOCK];
                let mut j0 = 0;
                while j0 < len {
                    let w = NORM_STRIP.min(len - j0);
                    let (a, bb) = strip_sums(&staged, j0);
                    s1[j0..j0 + w].copy_from_slice(&a[..w]);
                    s2[j0..j0 + w].copy_from_slice(&bb[..w]);
                    j0 += NORM_STRIP;
                }
                let (s1, s2) = (&s1[..len], &s2[..len]);
                let rs = &rstd[p0..p0 + len];
                for (ci, (grow_, xrow)) in
                    gbuf.chunks_exact(ld).zip(xbuf.chunks_exact(ld)).enumerate()
                {
                    // SAFETY: `dx` holds c x p (`check_len` above), ci < c
                    // (c staged rows), p0 + len <= p; only block b takes them.
                    let o = unsafe { dxp.slice(ci * p + p0, len) };
                    let it = o
                        .iter_mut()
                        .zip(&xrow[..len])
                        .zip(rs)
                        .zip(s1)
                        .zip(s2)
                        .zip(&grow_[..len]);
                    if accumulate {
                        for (((((ov, &xv), &r), &a), &bb), &gv) in it {
                            *ov += r * (gv - a - xv * bb);
                        }
                    } else {
                        for (((((ov, &xv), &r), &a), &bb), &gv) in it {
                            *ov = r * (gv - a - xv * bb);
                        }
                    }
                }
            });
        });
        for (br, part) in branches.iter_mut().zip(&partials) {
            if let Some(g) = br.grad.as_deref_mut() {
                for ci in 0..c {
                    let (mut sg, mut sb) = (0.0f64, 0.0f64);
                    for blk in part.chunks_exact(2 * c) {
                        sg += blk[2 * ci];
                        sb += blk[2 * ci + 1];
                    }
                    g.gamma[ci] += T::from_f64(sg);
                    g.beta[ci] += T::from_f64(sb);
                }
            }
        }
        Ok(())
    }

    /// The normalised input `xhat [c][p] = (x - mean) * rstd` of a forward
    /// pass with these statistics (bitwise what the passes use).
    pub fn normalized(&self, x: &[T], mean: &[T], rstd: &[T], p: usize) -> Result<Vec<T>> {
        let c = self.c;
        check_len("layer-norm input", c * p, x.len())?;
        check_len("layer-norm mean cache", p, mean.len())?;
        check_len("layer-norm rstd cache", p, rstd.len())?;
        let mut xhat = vec![T::ZERO; c * p];
        for (row, xr) in xhat
            .chunks_exact_mut(p.max(1))
            .zip(x.chunks_exact(p.max(1)))
        {
            normalize_row(row, xr, mean, rstd);
        }
        Ok(xhat)
    }

    /// Accumulates `grad.gamma += sum_p dy * xhat`, `grad.beta += sum_p dy`.
    pub fn backward_params(
        &self,
        dy: &[T],
        xhat: &[T],
        p: usize,
        grad: &mut LayerNorm<T>,
    ) -> Result<()> {
        let c = self.c;
        check_len("layer-norm output grad", c * p, dy.len())?;
        check_len("layer-norm xhat cache", c * p, xhat.len())?;
        check_len("layer-norm gamma grad", c, grad.gamma.len())?;
        check_len("layer-norm beta grad", c, grad.beta.len())?;
        for ci in 0..c {
            let d = &dy[ci * p..(ci + 1) * p];
            let xh = &xhat[ci * p..(ci + 1) * p];
            let sg: f64 = d.iter().zip(xh).map(|(&a, &b)| (a * b).to_f64()).sum();
            let sb: f64 = d.iter().map(|v| v.to_f64()).sum();
            grad.gamma[ci] += T::from_f64(sg);
            grad.beta[ci] += T::from_f64(sb);
        }
        Ok(())
    }
}

/// What a norm's backward needs of its forward: the input and the per-pixel
/// statistics (`xhat` is recomputed from them).
#[derive(Clone, Copy)]
struct NormStats<'a, T> {
    x: &'a [T],
    mean: &'a [T],
    rstd: &'a [T],
}

/// `xhat = (x - mean) * rstd` over one row segment: the forward's and the
/// backward's one expression, so that both see the same bits.
#[inline(always)]
fn normalize_row<T: Scalar>(xhat: &mut [T], x: &[T], mean: &[T], rstd: &[T]) {
    for ((d, &v), (&m, &r)) in xhat.iter_mut().zip(x).zip(mean.iter().zip(rstd)) {
        *d = (v - m) * r;
    }
}

/// Pixels per strip of the blocked norm forward (two AVX2 vectors of f32):
/// a strip's statistics stay in registers across the channels.
const NORM_STRIP: usize = 16;

/// The staged rows' stride for a block of `len` pixels: `len` rounded up
/// to whole strips, plus one strip when that is an even number of strips
/// (an odd stride in strips spreads a strip's rows over the cache sets).
fn stage_stride(len: usize) -> usize {
    let strips = len.div_ceil(NORM_STRIP);
    (strips | 1) * NORM_STRIP
}

/// One output of [`norm_strip`]: its norm's `gamma`, `beta` (`[c]`) and
/// row `ci` at `base + ci * stride`.
#[derive(Clone, Copy)]
struct NormRows<'a, T> {
    gamma: &'a [T],
    beta: &'a [T],
    base: *mut T,
    stride: usize,
}

/// The norm forward on the columns `j0..j0 + w` (`w <= NORM_STRIP`) of a
/// block staged in `buf` (`c` rows of stride `ld`): the mean, the variance
/// and `rstd` per pixel (written to `mean[j0..]`, `rstd[j0..]`), then for
/// every channel `xhat = (x - mean) rstd` and each output's
/// `xhat gamma + beta` (through a ReLU when `relu`). Per pixel the
/// operations and their order are the per-pixel definition's: sums over
/// the channels in order from zero, `mean *= 1/c`, `rstd = 1 /
/// sqrt(var / c + eps)`.
///
/// # Safety
/// Every output's rows `base + ci * stride + j0..+w` must be valid for
/// writes and touched by no one else meanwhile.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn norm_strip<T: Scalar>(
    buf: &[T],
    ld: usize,
    c: usize,
    j0: usize,
    w: usize,
    inv_c: T,
    eps: T,
    mean_out: &mut [T],
    rstd_out: &mut [T],
    outs: &[NormRows<'_, T>],
    relu: bool,
) {
    const S: usize = NORM_STRIP;
    let w = w.min(S);
    let row = |ci: usize| -> &[T] { &buf[ci * ld + j0..ci * ld + j0 + S] };
    let mut m = [T::ZERO; S];
    for ci in 0..c {
        let r = row(ci);
        for l in 0..w {
            m[l] += r[l];
        }
    }
    for v in m[..w].iter_mut() {
        *v *= inv_c;
    }
    let mut var = [T::ZERO; S];
    for ci in 0..c {
        let r = row(ci);
        for l in 0..w {
            let dv = r[l] - m[l];
            var[l] += dv * dv;
        }
    }
    let mut rs = [T::ZERO; S];
    for l in 0..w {
        rs[l] = T::ONE / (var[l] * inv_c + eps).sqrt_s();
    }
    mean_out[j0..j0 + w].copy_from_slice(&m[..w]);
    rstd_out[j0..j0 + w].copy_from_slice(&rs[..w]);
    let mut xh = [T::ZERO; S];
    for ci in 0..c {
        let r = row(ci);
        // `normalize_row`'s expression (the backward recomputes it)
        for l in 0..w {
            xh[l] = (r[l] - m[l]) * rs[l];
        }
        for o in outs {
            // SAFETY: ci < c and w <= the strip's width: the caller guarantees
            // rows base + ci stride + j0..+w valid and ours alone.
            let y = unsafe { std::slice::from_raw_parts_mut(o.base.add(ci * o.stride + j0), w) };
            affine_row(y, &xh[..w], o.gamma[ci], o.beta[ci], relu);
        }
    }
}

/// `y = xhat * gamma + beta`, through a ReLU when `relu`.
#[inline(always)]
fn affine_row<T: Scalar>(y: &mut [T], xh: &[T], g: T, bt: T, relu: bool) {
    if relu {
        for (o, &xv) in y.iter_mut().zip(xh.iter()) {
            *o = (xv * g + bt).max_s(T::ZERO);
        }
    } else {
        for (o, &xv) in y.iter_mut().zip(xh.iter()) {
            *o = xv * g + bt;
        }
    }
}

/// `pb` rounded down to whole samples of `sample_px` pixels (at least one
/// sample, at most [`MAX_BLOCK`] pixels where a sample fits).
fn whole_samples(pb: usize, sample_px: usize) -> usize {
    let sp = sample_px.max(1);
    if sp > MAX_BLOCK {
        MAX_BLOCK
    } else {
        (pb.min(MAX_BLOCK) / sp).max(1) * sp
    }
}

/// Fills the upstream gradients `[branch][c][len]` of the pixel block
/// `p0..p0 + len` (arguments `p0, len, dys, scratch`) for
/// [`LayerNorm::backward_blocks`].
pub(crate) type UpstreamBlocks<'a, T> = dyn Fn(usize, usize, &mut [T], &mut [T]) + Sync + 'a;

/// One branch of a (paired) layer-norm backward.
struct LnBranch<'a, T> {
    norm: &'a LayerNorm<T>,
    dy: &'a [T],
    /// a ReLU followed the norm (its mask is recomputed from xhat)
    relu: bool,
    grad: Option<&'a mut LayerNorm<T>>,
}

/// One channel's row segments of a blocked layer-norm backward: the input
/// `x` with the pixels' `mean` and `rstd`, the staged `xhat` and `g`
/// (written).
struct StagedRows<'a, T> {
    x: &'a [T],
    mean: &'a [T],
    rstd: &'a [T],
    xhat: &'a mut [T],
    g: &'a mut [T],
}

/// One branch of a channel's row in [`stage_norm_grad_row`]: its upstream
/// row, its norm's `gamma` and `beta` for the channel, and whether a ReLU
/// followed the norm.
#[derive(Clone, Copy)]
struct BranchRow<'a, T> {
    dy: &'a [T],
    gamma: T,
    beta: T,
    relu: bool,
}

/// Stages one channel of [`LayerNorm::backward_core`] in one pass over its
/// pixels: `xhat = (x - mean) rstd`, `g = sum over branches of gamma dy`
/// (`dy` masked where a ReLU followed the norm and `xhat gamma + beta` is
/// not positive, the forward's `r > 0` recomputed), `s1 += g`, `s2 += g
/// xhat`: per element the same operations, in the same order, as a pass
/// of its own for each (same bits), reading and writing each row once.
#[inline(always)]
fn stage_norm_grad_row<T: Scalar>(
    rows: StagedRows<'_, T>,
    first: BranchRow<'_, T>,
    second: Option<BranchRow<'_, T>>,
) {
    let other = second.unwrap_or(first);
    match (first.relu, second.map(|s| s.relu)) {
        (false, None) => stage_row::<T, false, false, false>(rows, first, other),
        (true, None) => stage_row::<T, true, false, false>(rows, first, other),
        (false, Some(false)) => stage_row::<T, false, true, false>(rows, first, other),
        (false, Some(true)) => stage_row::<T, false, true, true>(rows, first, other),
        (true, Some(false)) => stage_row::<T, true, true, false>(rows, first, other),
        (true, Some(true)) => stage_row::<T, true, true, true>(rows, first, other),
    }
}

/// [`stage_norm_grad_row`] for one combination of ReLUs (`R0`, `R1`) and
/// branch count (`TWO`), which stand for the branches' `relu` flags and
/// the presence of `second` (ignored unless `TWO`).
#[inline(always)]
fn stage_row<T: Scalar, const R0: bool, const TWO: bool, const R1: bool>(
    rows: StagedRows<'_, T>,
    first: BranchRow<'_, T>,
    second: BranchRow<'_, T>,
) {
    let (d0, g0, b0) = (first.dy, first.gamma, first.beta);
    let (d1, g1, b1) = (second.dy, second.gamma, second.beta);
    let StagedRows {
        x,
        mean,
        rstd,
        xhat,
        g,
    } = rows;
    let len = xhat.len();
    let (x, mean, rstd, g, d0) = (
        &x[..len],
        &mean[..len],
        &rstd[..len],
        &mut g[..len],
        &d0[..len],
    );
    let d1 = if TWO { &d1[..len] } else { d0 };
    for j in 0..len {
        // `normalize_row`'s expression (the forward's xhat, bit for bit)
        let xv = (x[j] - mean[j]) * rstd[j];
        xhat[j] = xv;
        // The products are formed unconditionally and then selected: a
        // conditional load here becomes `vmaskmovps`, slow on AMD cores
        // (docs/performance.md); same values either way.
        let m0 = d0[j] * g0;
        let mut gv = if !R0 || xv * g0 + b0 > T::ZERO {
            m0
        } else {
            T::ZERO
        };
        if TWO {
            let m1 = d1[j] * g1;
            gv += if !R1 || xv * g1 + b1 > T::ZERO {
                m1
            } else {
                T::ZERO
            };
        }
        g[j] = gv;
    }
}

/// A block staged by [`LayerNorm::backward_core`]: `g` and `xhat`, `c` rows
/// of stride `ld` each, and `1 / c`.
struct GradStaged<'a, T> {
    g: &'a [T],
    xhat: &'a [T],
    ld: usize,
    c: usize,
    inv_c: T,
}

/// The per-pixel sums of the backward on the columns `j0..j0 +
/// NORM_STRIP` of a staged block: `s1 = sum g`, `s2 = sum g xhat` over
/// the channels in order from zero, both times `1/c` (the operations and
/// their order of the per-pixel definition). All lanes are
/// computed (a tail strip's padding lanes hold stale staged values; the
/// caller keeps only the real ones), so the loops have fixed trip counts
/// and stay in vector registers.
#[inline(always)]
fn strip_sums<T: Scalar>(st: &GradStaged<'_, T>, j0: usize) -> ([T; NORM_STRIP], [T; NORM_STRIP]) {
    const S: usize = NORM_STRIP;
    let (mut s1, mut s2) = ([T::ZERO; S], [T::ZERO; S]);
    for ci in 0..st.c {
        let o = ci * st.ld + j0;
        let g = first_lanes(&st.g[o..o + S]);
        let xh = first_lanes(&st.xhat[o..o + S]);
        for l in 0..S {
            s1[l] += g[l];
            s2[l] += g[l] * xh[l];
        }
    }
    for l in 0..S {
        s1[l] *= st.inv_c;
        s2[l] *= st.inv_c;
    }
    (s1, s2)
}

/// The first [`NORM_STRIP`] values of `s` as an array (`s` is at least that
/// long: staged rows are padded to whole strips).
#[inline(always)]
fn first_lanes<T>(s: &[T]) -> &[T; NORM_STRIP] {
    match s.first_chunk::<NORM_STRIP>() {
        Some(a) => a,
        None => panic!("a staged row shorter than one strip"),
    }
}

/// `(sum dy' xhat, sum dy')` over one staged row segment, with `dy'` =
/// `dy` masked by the ReLU after the norm when `relu` gives its
/// `(gamma, beta)` (mask `xhat * gamma + beta > 0`, i.e. `r > 0`, recomputed
/// exactly as the forward computed `r`). Summed in `T` with `L`
/// interleaved partial sums (vector lanes), then in `f64`.
fn param_partial<T: Scalar>(dy: &[T], xhat: &[T], relu: Option<(T, T)>) -> (f64, f64) {
    // Element `i` goes to lane `i % L`, each lane summed in order of `i`
    // (the runs of `L` whole, then the tail into the first lanes).
    let n = dy.len().min(xhat.len());
    let (dy_runs, dy_tail) = dy[..n].as_chunks::<PARTIAL_LANES>();
    let (x_runs, x_tail) = xhat[..n].as_chunks::<PARTIAL_LANES>();
    let masked = |d: T, x: T| match relu {
        Some((g, bt)) if x * g + bt > T::ZERO => d,
        Some(_) => T::ZERO,
        None => d,
    };
    let (mut sg, mut sb) = partial_runs_avx(dy_runs, x_runs, relu).unwrap_or_else(|| {
        let (mut sg, mut sb) = ([T::ZERO; PARTIAL_LANES], [T::ZERO; PARTIAL_LANES]);
        for (d, x) in dy_runs.iter().zip(x_runs) {
            for l in 0..PARTIAL_LANES {
                let m = masked(d[l], x[l]);
                sg[l] += m * x[l];
                sb[l] += m;
            }
        }
        (sg, sb)
    });
    for (l, (&d, &x)) in dy_tail.iter().zip(x_tail).enumerate() {
        let m = masked(d, x);
        sg[l] += m * x;
        sb[l] += m;
    }
    let (mut tg, mut tb) = (0.0f64, 0.0f64);
    for l in 0..PARTIAL_LANES {
        tg += sg[l].to_f64();
        tb += sb[l].to_f64();
    }
    (tg, tb)
}

/// Interleaved partial sums of [`param_partial`].
const PARTIAL_LANES: usize = 16;

/// The `(sum dy' xhat, sum dy')` lanes of [`param_partial`].
type Lanes<T> = ([T; PARTIAL_LANES], [T; PARTIAL_LANES]);

/// The lanes of [`param_partial`] over its whole runs, for `f32` with AVX
/// (two 8-wide vectors per lane array); `None` for other types or without
/// AVX. LLVM leaves the generic loop scalar: it pairs `(sg[l], sb[l])` into
/// two-element vectors and turns the ReLU mask into per-lane conditional
/// loads (docs/performance.md). The same operations
/// per element in the same order (a separate multiply and add for `x g +
/// beta`, no fused multiply-add; the mask a bitwise and, which gives `d` or
/// `+0` exactly as the select), so the same bits
/// (`norm_parameter_partials_have_the_bits_of_the_lane_definition`).
fn partial_runs_avx<T: Scalar>(
    dy: &[[T; PARTIAL_LANES]],
    xhat: &[[T; PARTIAL_LANES]],
    relu: Option<(T, T)>,
) -> Option<Lanes<T>> {
    #[cfg(target_arch = "x86_64")]
    {
        let d = T::as_f32(dy.as_flattened())?;
        let x = T::as_f32(xhat.as_flattened())?;
        if !std::arch::is_x86_feature_detected!("avx") {
            return None;
        }
        let relu = relu.map(|(g, bt)| (g.to_f32(), bt.to_f32()));
        // SAFETY: `runs` needs only AVX, detected by `is_x86_feature_detected!`
        // just above; its slices are safe references.
        let (g32, b32) = unsafe { partial_lanes_avx::runs(d, x, relu) };
        Some((g32.map(T::from_f32), b32.map(T::from_f32)))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (dy, xhat, relu);
        None
    }
}

#[cfg(target_arch = "x86_64")]
mod partial_lanes_avx {
    use super::PARTIAL_LANES;
    use std::arch::x86_64::*;

    /// Lanes `(sg, sb)` from zero: `sg[l] += m x`, `sb[l] += m` over the
    /// whole runs of 16 of `d`, `x`, with `m = d` masked by `x g + beta > 0`
    /// when `relu` is given.
    #[target_feature(enable = "avx")]
    pub(super) unsafe fn runs(
        d: &[f32],
        x: &[f32],
        relu: Option<(f32, f32)>,
    ) -> ([f32; PARTIAL_LANES], [f32; PARTIAL_LANES]) {
        let n = d.len().min(x.len()) / PARTIAL_LANES * PARTIAL_LANES;
        let (mut sg, mut sb) = ([0f32; PARTIAL_LANES], [0f32; PARTIAL_LANES]);
        // SAFETY: AVX is enabled on this fn (its caller detected it); the loop
        // loads 8 at i and i + 8 with i + 16 <= n <= min(d.len(), x.len()), and
        // the stores write at 0 and 8 of the 16-element `sg`, `sb`.
        unsafe {
            let (mut g0, mut g1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            let (mut b0, mut b1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            let (gamma, beta) = relu.unwrap_or((1.0, 0.0));
            let (gv, bv, zero) = (
                _mm256_set1_ps(gamma),
                _mm256_set1_ps(beta),
                _mm256_setzero_ps(),
            );
            let step = |acc_g: &mut __m256, acc_b: &mut __m256, i: usize| {
                let xv = _mm256_loadu_ps(x.as_ptr().add(i));
                let mut m = _mm256_loadu_ps(d.as_ptr().add(i));
                if relu.is_some() {
                    let r = _mm256_add_ps(_mm256_mul_ps(xv, gv), bv);
                    m = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(r, zero), m);
                }
                *acc_g = _mm256_add_ps(*acc_g, _mm256_mul_ps(m, xv));
                *acc_b = _mm256_add_ps(*acc_b, m);
            };
            let mut i = 0;
            while i < n {
                step(&mut g0, &mut b0, i);
                step(&mut g1, &mut b1, i + 8);
                i += PARTIAL_LANES;
            }
            _mm256_storeu_ps(sg.as_mut_ptr(), g0);
            _mm256_storeu_ps(sg.as_mut_ptr().add(8), g1);
            _mm256_storeu_ps(sb.as_mut_ptr(), b0);
            _mm256_storeu_ps(sb.as_mut_ptr().add(8), b1);
        }
        (sg, sb)
    }
}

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

    /// `(channels, pixels, pixels per sample)` of the norms' strip tests:
    /// one channel to 512, pixel counts with and without a tail strip,
    /// shorter than one strip, and over several blocks.
    const NORM_STRIP_CASES: [(usize, usize, usize); 8] = [
        (1, 40, 8),
        (3, 17, 17),
        (4, 4100, 1024),
        (8, 1000, 100),
        (16, 33, 1),
        (64, 2048, 64),
        (512, 300, 4),
        (32, 16, 16),
    ];

    /// Two norms of `c` channels with random affine parameters and an
    /// input of `c x p` values (mean 0.5, standard deviation 3).
    fn random_norm_pair(
        rng: &mut Rng,
        c: usize,
        p: usize,
    ) -> (LayerNorm<f32>, LayerNorm<f32>, Vec<f32>) {
        let mut norm = LayerNorm::<f32>::new(c);
        let mut other = LayerNorm::<f32>::new(c);
        for v in norm.gamma.iter_mut().chain(norm.beta.iter_mut()) {
            *v = rng.normal() as f32;
        }
        for v in other.gamma.iter_mut().chain(other.beta.iter_mut()) {
            *v = rng.normal() as f32;
        }
        let x = (0..c * p)
            .map(|_| 3.0 * rng.normal() as f32 + 0.5)
            .collect();
        (norm, other, x)
    }

    /// The norm forward by strips must give, per pixel, the bits of the
    /// definition computed one pixel at a time (sums over the channels in
    /// order from zero, `mean *= 1/c`, `rstd = 1/sqrt(var/c + eps)`, `xhat =
    /// (x - mean) rstd`, `y = xhat gamma + beta`, ReLU by `max_s`), in all
    /// three entry points (single, paired, by blocks of whole samples), for
    /// channel counts from 1 to 512 and pixel counts with and without a
    /// tail strip and over several blocks, on one thread and on two.
    #[test]
    fn norm_forward_has_the_bits_of_the_per_pixel_definition() {
        fn by_definition(
            norm: &LayerNorm<f32>,
            x: &[f32],
            p: usize,
            relu: bool,
        ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
            let c = norm.c;
            let inv_c = f32::from_f64(1.0 / c as f64);
            let eps = f32::from_f64(norm.eps);
            let (mut y, mut mean, mut rstd) = (vec![0f32; c * p], vec![0f32; p], vec![0f32; p]);
            for j in 0..p {
                let mut m = 0f32;
                for ci in 0..c {
                    m += x[ci * p + j];
                }
                m *= inv_c;
                let mut v = 0f32;
                for ci in 0..c {
                    let d = x[ci * p + j] - m;
                    v += d * d;
                }
                let r = 1.0 / (v * inv_c + eps).sqrt_s();
                for ci in 0..c {
                    let o = (x[ci * p + j] - m) * r * norm.gamma[ci] + norm.beta[ci];
                    y[ci * p + j] = if relu { o.max_s(0.0) } else { o };
                }
                (mean[j], rstd[j]) = (m, r);
            }
            (y, mean, rstd)
        }
        let mut rng = Rng::new(23);
        for (c, p, sample_px) in NORM_STRIP_CASES {
            let (norm, other, x) = random_norm_pair(&mut rng, c, p);
            for relu in [false, true] {
                let (ey, em, er) = by_definition(&norm, &x, p, relu);
                let (ey2, _, _) = by_definition(&other, &x, p, relu);
                for par in [Par::Seq, Par::rayon(2)] {
                    let what = format!("c {c}, p {p}, relu {relu}, {par:?}");
                    let (mut y, mut y2) = (vec![0f32; c * p], vec![0f32; c * p]);
                    let (mut m, mut r) = (vec![0f32; p], vec![0f32; p]);
                    norm.forward_fused(&x, p, &mut y, &mut m, &mut r, relu, par)
                        .unwrap();
                    assert!(
                        differing(&y, &ey) == 0
                            && differing(&m, &em) == 0
                            && differing(&r, &er) == 0,
                        "single, {what}"
                    );
                    y.fill(0.0);
                    norm.forward_fused_pair(
                        &other, &x, p, &mut y, &mut y2, &mut m, &mut r, relu, par,
                    )
                    .unwrap();
                    assert!(
                        differing(&y, &ey) == 0
                            && differing(&y2, &ey2) == 0
                            && differing(&r, &er) == 0,
                        "pair, {what}"
                    );
                    if p % sample_px != 0 {
                        continue;
                    }
                    let got = std::sync::Mutex::new((vec![0f32; c * p], vec![0f32; c * p]));
                    norm.forward_blocks(
                        &[&norm, &other],
                        &x,
                        p,
                        sample_px,
                        &mut m,
                        &mut r,
                        relu,
                        par,
                        3,
                        |p0, len, ys, scratch| {
                            assert_eq!(scratch.len(), 3 * len);
                            let mut g = got.lock().unwrap();
                            for ci in 0..c {
                                g.0[ci * p + p0..][..len]
                                    .copy_from_slice(&ys[0][ci * len..][..len]);
                                g.1[ci * p + p0..][..len]
                                    .copy_from_slice(&ys[1][ci * len..][..len]);
                            }
                        },
                    )
                    .unwrap();
                    let g = got.into_inner().unwrap();
                    assert!(
                        differing(&g.0, &ey) == 0
                            && differing(&g.1, &ey2) == 0
                            && differing(&m, &em) == 0,
                        "blocks, {what}"
                    );
                }
            }
        }
    }

    /// The norm backward by strips must give, per pixel, the bits of the
    /// definition computed one pixel at a time (`xhat = (x - mean) rstd`,
    /// `g = gamma dy` masked by the forward's `xhat gamma + beta > 0` where a
    /// ReLU followed, summed over the branches in order, `s1 = sum g`, `s2 =
    /// sum g xhat` over the channels in order from zero, both times `1/c`,
    /// `dx = rstd (g - s1 - xhat s2)`), written or added, in all three entry
    /// points (single, paired, by blocks with the upstream produced per
    /// block), for channel counts from 1 to 512, pixel counts with and
    /// without a tail strip and over several blocks, on one thread and two.
    #[test]
    fn norm_backward_has_the_bits_of_the_per_pixel_definition() {
        type Branch<'a> = (&'a LayerNorm<f32>, &'a [f32], bool);
        fn by_definition(
            branches: &[Branch<'_>],
            x: &[f32],
            mean: &[f32],
            rstd: &[f32],
            p: usize,
            base: &[f32],
        ) -> Vec<f32> {
            let c = branches[0].0.c;
            let inv_c = f32::from_f64(1.0 / c as f64);
            let mut dx = base.to_vec();
            let (mut g, mut xh) = (vec![0f32; c], vec![0f32; c]);
            for j in 0..p {
                let (mut s1, mut s2) = (0f32, 0f32);
                for ci in 0..c {
                    let xv = (x[ci * p + j] - mean[j]) * rstd[j];
                    let mut gv = 0f32;
                    for (k, &(norm, dy, relu)) in branches.iter().enumerate() {
                        let (gm, bt) = (norm.gamma[ci], norm.beta[ci]);
                        let passes = xv * gm + bt > 0.0;
                        let v = if relu && !passes {
                            0.0
                        } else {
                            dy[ci * p + j] * gm
                        };
                        gv = if k == 0 { v } else { gv + v };
                    }
                    (g[ci], xh[ci]) = (gv, xv);
                    s1 += gv;
                    s2 += gv * xv;
                }
                s1 *= inv_c;
                s2 *= inv_c;
                for ci in 0..c {
                    dx[ci * p + j] += rstd[j] * (g[ci] - s1 - xh[ci] * s2);
                }
            }
            dx
        }
        let mut rng = Rng::new(29);
        for (c, p, sample_px) in NORM_STRIP_CASES {
            let (norm, other, x) = random_norm_pair(&mut rng, c, p);
            let dy: Vec<f32> = (0..c * p).map(|_| rng.normal() as f32).collect();
            let dy2: Vec<f32> = (0..c * p).map(|_| rng.normal() as f32).collect();
            let base: Vec<f32> = (0..c * p).map(|_| rng.normal() as f32).collect();
            let zeros = vec![0f32; c * p];
            let (mut y, mut mean, mut rstd) = (vec![0f32; c * p], vec![0f32; p], vec![0f32; p]);
            norm.forward_fused(&x, p, &mut y, &mut mean, &mut rstd, false, Par::Seq)
                .unwrap();
            for (relu, relu2) in [(false, false), (true, false), (false, true), (true, true)] {
                let one = by_definition(&[(&norm, &dy, relu)], &x, &mean, &rstd, p, &zeros);
                let pair = [(&norm, &dy[..], relu), (&other, &dy2[..], relu2)];
                let two = by_definition(&pair, &x, &mean, &rstd, p, &zeros);
                let two_added = by_definition(&pair, &x, &mean, &rstd, p, &base);
                let r1 = relu.then_some(&y[..]);
                let r2 = relu2.then_some(&y[..]);
                for par in [Par::Seq, Par::rayon(2)] {
                    let what = format!("c {c}, p {p}, relu {relu} {relu2}, {par:?}");
                    let mut dx = vec![0f32; c * p];
                    norm.backward_fused(&dy, r1, &x, &mean, &rstd, p, &mut dx, false, None, par)
                        .unwrap();
                    assert_eq!(differing(&dx, &one), 0, "single, {what}");
                    norm.backward_fused_pair(
                        &other, &dy, r1, &dy2, r2, &x, &mean, &rstd, p, &mut dx, false, None, None,
                        par,
                    )
                    .unwrap();
                    assert_eq!(differing(&dx, &two), 0, "pair, {what}");
                    dx.copy_from_slice(&base);
                    norm.backward_fused_pair(
                        &other, &dy, r1, &dy2, r2, &x, &mean, &rstd, p, &mut dx, true, None, None,
                        par,
                    )
                    .unwrap();
                    assert_eq!(differing(&dx, &two_added), 0, "pair added, {what}");
                    if p % sample_px != 0 {
                        continue;
                    }
                    let produce = |p0: usize, len: usize, dys: &mut [f32], scratch: &mut [f32]| {
                        assert_eq!(scratch.len(), 2 * len);
                        for ci in 0..c {
                            dys[ci * len..][..len].copy_from_slice(&dy[ci * p + p0..][..len]);
                            dys[(c + ci) * len..][..len]
                                .copy_from_slice(&dy2[ci * p + p0..][..len]);
                        }
                    };
                    dx.fill(f32::NAN);
                    norm.backward_blocks(
                        &[(&norm, relu), (&other, relu2)],
                        &x,
                        &mean,
                        &rstd,
                        p,
                        sample_px,
                        &mut dx,
                        par,
                        2,
                        &produce,
                    )
                    .unwrap();
                    assert_eq!(differing(&dx, &two), 0, "blocks, {what}");
                }
            }
        }
    }

    /// [`param_partial`] runs its lanes over fixed-size runs; it must give
    /// the bits of the plain definition (element `i` into lane `i % 16`,
    /// in order of `i`), with and without the ReLU mask, for lengths with
    /// and without a tail.
    #[test]
    fn norm_parameter_partials_have_the_bits_of_the_lane_definition() {
        fn by_definition(dy: &[f32], x: &[f32], relu: Option<(f32, f32)>) -> (f64, f64) {
            let (mut sg, mut sb) = ([0f32; 16], [0f32; 16]);
            for (i, (&d, &xv)) in dy.iter().zip(x).enumerate() {
                let m = match relu {
                    Some((g, b)) if xv * g + b <= 0.0 => 0.0,
                    _ => d,
                };
                sg[i % 16] += m * xv;
                sb[i % 16] += m;
            }
            let tg = sg.iter().fold(0.0f64, |a, &v| a + v as f64);
            let tb = sb.iter().fold(0.0f64, |a, &v| a + v as f64);
            (tg, tb)
        }
        let mut rng = Rng::new(17);
        for len in [0usize, 1, 15, 16, 17, 31, 100, 1024, 4095] {
            let dy: Vec<f32> = (0..len).map(|_| rng.normal() as f32).collect();
            let x: Vec<f32> = (0..len).map(|_| rng.normal() as f32).collect();
            for relu in [None, Some((0.7f32, 0.1f32)), Some((-1.3, -0.2))] {
                let (g, b) = param_partial(&dy, &x, relu);
                let (eg, eb) = by_definition(&dy, &x, relu);
                assert_eq!(
                    g.to_bits(),
                    eg.to_bits(),
                    "gamma part, length {len}, {relu:?}"
                );
                assert_eq!(
                    b.to_bits(),
                    eb.to_bits(),
                    "beta part, length {len}, {relu:?}"
                );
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

    /// The definition: `y[o][s][2iy - 1 + ky][2ix - 1 + kx] += W[i][o][ky][kx] x[i][s][iy][ix]`.
    fn conv_transpose_naive(
        m: &ConvTranspose2d<f64>,
        x: &[f64],
        n: usize,
        h: usize,
        w: usize,
    ) -> Vec<f64> {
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
            let want = conv_transpose_naive(&m, &x, n, h, w);
            for par in [Par::Seq, Par::rayon(2)] {
                let mut y = vec![f64::NAN; want.len()];
                m.forward(&x, n, h, w, &mut y, &mut vec![], par).unwrap();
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

    thread_local! {
        /// Set by a test to take the GEMM paths where the direct kernels
        /// of [`crate::narrow_conv`] would run (on this thread's calls).
        pub(super) static GEMM_ONLY: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    }

    /// `len` standard normals with the negative ones set to exactly zero
    /// (as a ReLU's outputs): half the values are `+0`.
    fn relu_normals(rng: &mut Rng, len: usize) -> Vec<f32> {
        (0..len).map(|_| (rng.normal() as f32).max(0.0)).collect()
    }

    /// Weights of both signs (a difference of two [`relu_normals`]), or,
    /// `negative`, all at most -0.25 (every product with a `+0` is `-0`).
    fn signed_weights(rng: &mut Rng, w: &mut [f32], negative: bool) {
        let pairs = relu_normals(rng, 2 * w.len());
        for (v, pair) in w.iter_mut().zip(pairs.chunks_exact(2)) {
            *v = pair[0] - pair[1];
            if negative {
                *v = -v.abs() - 0.25;
            }
        }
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
        if !crate::narrow_conv::available() {
            eprintln!("skipped: this CPU has no AVX2/FMA, the direct head kernels never run");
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
                gemm_only(|| m.forward(&x, n, h, w, &mut want, &mut vec![], par)).unwrap();
                let mut got = vec![f32::NAN; co * n * hw];
                m.forward(&x, n, h, w, &mut got, &mut vec![], par).unwrap();
                assert_eq!(differing(&got, &want), 0, "forward, case {case}");
                let mut want_dx = vec![f32::NAN; ci * n * hw];
                gemm_only(|| m.backward_input(&dy, n, h, w, &mut want_dx, &mut vec![], par))
                    .unwrap();
                let mut got_dx = vec![f32::NAN; ci * n * hw];
                m.backward_input(&dy, n, h, w, &mut got_dx, &mut vec![], par)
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
                        m.output_side_block_forward(wf, &block, (n, h, w), s0, ns, sa, &mut scratch)
                    });
                    m.output_side_block_forward(wf, &block, (n, h, w), s0, ns, sb, &mut scratch);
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
                    m.output_side_block_vjp(wb, &dy, (n, h, w), s0, ns, &mut a, &mut scratch)
                });
                m.output_side_block_vjp(wb, &dy, (n, h, w), s0, ns, &mut b, &mut scratch);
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

    /// The AVX2 transposed-conv kernels (CPUs without AVX-512) give the
    /// bits of the GEMM paths: forward by phases on 16-wide rows, VJP by
    /// the stride-2 im2col on 8- and 16-wide rows, at the narrow decoders'
    /// channel counts (4 and 8), the paper's last block (32 channels, the
    /// VJP at depth 512) and others they take, on one and two threads. Half the inputs are exact zeros; in the last case the
    /// weights are all negative and one sample's upstream vanishes, so a
    /// VJP sum started anywhere but at faer's `+0` would leave `-0`.
    #[test]
    fn avx2_tconv_kernels_have_the_bits_of_the_gemm_paths() {
        if !crate::direct_avx2::available() {
            eprintln!(
                "skipped: this CPU has AVX-512F (or no AVX2/FMA), the AVX2 tconv kernels never run"
            );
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
                        crate::direct_avx2::forward_applies(ci, co, w),
                        "case {case} takes the forward kernel"
                    );
                    let mut want = vec![f32::NAN; dy.len()];
                    m.forward_phases(&x, n, h, w, &mut want, &mut vec![], par);
                    let mut got = vec![f32::NAN; dy.len()];
                    assert!(m.forward_direct(&x, n, h, w, &mut got, &mut vec![], par));
                    assert_eq!(differing(&got, &want), 0, "forward, case {case}");
                }
                assert!(
                    crate::direct_avx2::vjp_applies(ci, co, w),
                    "case {case} takes the VJP kernel"
                );
                let mut want = vec![f32::NAN; x.len()];
                m.backward_input_im2col(&dy, n, h, w, &mut want, &mut vec![], par);
                let mut got = vec![f32::NAN; x.len()];
                m.backward_input(&dy, n, h, w, &mut got, &mut vec![], par)
                    .unwrap();
                assert_eq!(differing(&got, &want), 0, "VJP, case {case}");
            }
        }
        assert!(crate::direct_avx2::forward_applies(4, 4, 16));
        assert!(
            !crate::direct_avx2::forward_applies(4, 4, 8),
            "8-wide rows run the 16-tap forward"
        );
        assert!(!crate::direct_avx2::vjp_applies(6, 4, 16));
        let wide = crate::direct_avx2::MAX_CHANNELS * 2;
        assert!(!crate::direct_avx2::vjp_applies(wide, wide, 16));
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

    fn differing(a: &[f32], b: &[f32]) -> usize {
        a.iter()
            .zip(b)
            .filter(|(u, v)| u.to_bits() != v.to_bits())
            .count()
    }

    /// The direct AVX-512 kernels give the bits of the im2col + faer GEMM
    /// paths (forward by phases, VJP by the stride-2 im2col), including
    /// the paper's 32 channels at depth 512 (the VJP's 16 cout), and input
    /// channels in groups of 4 (the eighth width), on one and two threads.
    /// Without AVX-512 there is nothing to compare.
    #[test]
    fn direct_tconv_kernels_have_the_bits_of_the_gemm_paths() {
        if !crate::direct::available() {
            eprintln!("skipped: this CPU has no AVX-512F, the direct kernels never run");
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
                m.forward_phases(&x, n, h, 16, &mut want, &mut vec![], par);
                let mut got = vec![f32::NAN; dy.len()];
                assert!(crate::direct::forward_applies(ci, co, 16));
                assert!(m.forward_direct(&x, n, h, 16, &mut got, &mut vec![], par));
                assert_eq!(differing(&got, &want), 0, "forward, case {case}");
                let mut want = vec![f32::NAN; x.len()];
                m.backward_input_im2col(&dy, n, h, 16, &mut want, &mut vec![], par);
                let mut got = vec![f32::NAN; x.len()];
                if crate::direct::vjp_applies(ci, co, 16) {
                    m.backward_input(&dy, n, h, 16, &mut got, &mut vec![], par)
                        .unwrap();
                    assert_eq!(differing(&got, &want), 0, "VJP, case {case}");
                }
            }
        }
        // groups of 8 input channels, or of 4 (the eighth width's 4, and
        // 12); other counts take the im2col path
        for ci in [4, 8, 12, 32] {
            assert!(crate::direct::vjp_applies(ci, 4, 16), "{ci}");
        }
        assert!(!crate::direct::vjp_applies(6, 8, 16));
    }
}
