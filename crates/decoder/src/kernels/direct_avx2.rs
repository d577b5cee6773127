//! Direct (implicit-GEMM) AVX2/FMA kernels for the 4x4 / stride 2 / pad 1
//! transposed convolution of the narrow decoders' late blocks: its
//! forward on 16-pixel-wide inputs and its input VJP on 8- or 16-pixel-wide
//! inputs, in `f32`, for CPUs without AVX-512 (where [`crate::kernels::direct`]
//! runs instead).
//!
//! Why: with 4-8 channels (the eighth and quarter widths) the general
//! path's shifted copies (four phase planes forward, a stride-2 im2col of
//! sixteen times the input in the VJP) cost more than its products, whose
//! depth is only 16-128. Here an image row is one or two 256-bit vectors
//! and every column of the virtual im2col matrix is a shifted vector load
//! from a zero-padded copy of the input (forward) or from even/odd
//! de-interleaved copies of the upstream gradient (VJP).
//!
//! Bits: each output is summed as the GEMM paths' faer 0.24.4 micro-kernel
//! sums it (one fused multiply-add per depth index, in depth order, from
//! zero, for depths up to 512; the forward's depth is `(tap, input
//! channel)` of its phase, the VJP's `(output channel, ky, kx)`), and the
//! forward's bias is added afterwards as there. Unit tests compare both
//! paths bit for bit.
//!
//! This module knows the layer shapes only; it does not know which layer
//! of which network it serves.

use super::direct::{pack_vjp_weights, pad_rows, Geo};
use super::im2col::TAPS;
use super::ConvGeometry;
use crate::par::{for_each, SyncPtr};
use faer::Par;

/// `f32` lanes of one vector.
const LANES: usize = 8;
/// Input row width of the forward kernel (two vectors).
const FWD_W: usize = 16;
/// Output channels per forward register tile (times two column phases
/// and two vectors: eight accumulators).
const CH: usize = 2;
/// Largest depth whose faer sums are one fused multiply-add per depth
/// index in order (as [`crate::kernels::direct`]).
const MAX_DEPTH: usize = 512;
/// Largest channel count (input and output) the kernels take: measured,
/// see the decoder's bench notes (wider layers keep the GEMM paths).
pub(crate) const MAX_CHANNELS: usize = 32;

/// Whether this machine runs the kernels (AVX2 and FMA, and no AVX-512F:
/// there the AVX-512 kernels of [`crate::kernels::direct`] take these shapes).
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !super::portable()
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && !crate::gemm::avx512f()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether the forward kernel applies to a transposed conv of these
/// channels on `w`-wide inputs.
pub(crate) fn forward_applies(cin: usize, cout: usize, w: usize) -> bool {
    w == FWD_W
        && cout.is_multiple_of(CH)
        && cin > 0
        && cin <= MAX_CHANNELS
        && cout <= MAX_CHANNELS
        && 4 * cin <= MAX_DEPTH
        && available()
}

/// The VJP's input-channel group for `cin` channels on `w`-wide rows
/// (eight accumulators: 4 channels by two vectors, or 8 by one), 0 where
/// none fits.
fn vjp_group(cin: usize, w: usize) -> usize {
    match w {
        16 if cin.is_multiple_of(4) => 4,
        8 if cin.is_multiple_of(8) => 8,
        8 if cin.is_multiple_of(4) => 4,
        _ => 0,
    }
}

/// Whether the VJP kernel applies (input width `w`).
pub(crate) fn vjp_applies(cin: usize, cout: usize, w: usize) -> bool {
    vjp_group(cin, w) > 0
        && cin <= MAX_CHANNELS
        && cout > 0
        && cout <= MAX_CHANNELS
        && 16 * cout <= MAX_DEPTH
        && available()
}

/// Forward `y [cout][n][2h][32] = convT(x [cin][n][h][16]) + bias` with
/// `weight [cin][cout][4][4]`, by output phases: the sum of output pixel
/// `(2m + a, 2j + b)` runs over the phase's taps `t` and the input
/// channels, in that order. `scratch` holds the packed weights and the
/// padded input (grown once). Callers check [`forward_applies`].
pub(crate) fn tconv_forward(
    g: &ConvGeometry,
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    y: &mut [f32],
    scratch: &mut Vec<f32>,
    par: Par,
) {
    let (cin, cout, n, h) = (g.c_in, g.c_out, g.n, g.h);
    assert!(
        forward_applies(cin, cout, FWD_W),
        "AVX2 tconv forward: unsupported shape"
    );
    let w = FWD_W;
    assert!(x.len() >= cin * n * h * w && y.len() >= cout * n * 4 * h * w);
    assert!(weight.len() >= cin * cout * 16 && bias.len() >= cout);
    let depth = 4 * cin;
    let groups = cout / CH;
    // packed[((a * groups + g) * depth + t * cin + i) * 2 CH + b * CH + oo]
    //   = W[i][g CH + oo][ky][kx], (ky, kx) the tap t of phase (a, b)
    let wlen = 2 * groups * depth * 2 * CH;
    let wp = w + 2;
    let plane = (h + 2) * wp;
    let xlen = cin * n * plane;
    if scratch.len() < wlen + xlen {
        scratch.resize(wlen + xlen, 0.0);
    }
    let (packed, xpad) = scratch.split_at_mut(wlen);
    for a in 0..2 {
        for g in 0..groups {
            for t in 0..4 {
                let ky = TAPS[a][t / 2].0;
                for i in 0..cin {
                    let dst =
                        &mut packed[((a * groups + g) * depth + t * cin + i) * 2 * CH..][..2 * CH];
                    for b in 0..2 {
                        let kx = TAPS[b][t % 2].0;
                        for oo in 0..CH {
                            let o = g * CH + oo;
                            dst[b * CH + oo] = weight[((i * cout + o) * 4 + ky) * 4 + kx];
                        }
                    }
                }
            }
        }
    }
    pad_rows(x, cin * n, h, &mut xpad[..xlen]);
    let (packed, xpad) = (&*packed, &*xpad);
    let rows = n * h;
    let yp = SyncPtr(y.as_mut_ptr());
    let geo = Geo { n, h, cin, cout };
    for_each(par, rows, cin * cout * 16 * rows * w / 4, |r| {
        for a in 0..2 {
            for g in 0..groups {
                let wv = &packed[(a * groups + g) * depth * 2 * CH..][..depth * 2 * CH];
                #[cfg(target_arch = "x86_64")]
                // SAFETY: AVX2 and FMA were detected (`is_x86_feature_detected!`
                // in `available`, via the `forward_applies` assert above); `y`'s
                // length is asserted and task r alone owns output rows 2m, 2m + 1
                // of image row r; `xpad`, `wv` are the padded input and weights.
                unsafe {
                    avx2::fwd_row(&geo, xpad, wv, bias, yp, r, a, g)
                };
            }
        }
    });
}

/// Input VJP `dx [cin][n][h][w]` (`w` 8 or 16) of the same transposed conv
/// given `dy [cout][n][2h][2w]`: `dx[i][s][m][j] = sum_(o, ky, kx)
/// W[i][o][ky][kx] dy[o][s][2m + ky - 1][2j + kx - 1]` (zero outside),
/// summed over `(o, ky, kx)` in that order. Callers check [`vjp_applies`].
pub(crate) fn tconv_vjp(
    g: &ConvGeometry,
    dy: &[f32],
    weight: &[f32],
    dx: &mut [f32],
    scratch: &mut Vec<f32>,
    par: Par,
) {
    let (cin, cout, n, h, w) = (g.c_in, g.c_out, g.n, g.h, g.w);
    assert!(
        vjp_applies(cin, cout, w),
        "AVX2 tconv VJP: unsupported shape"
    );
    assert!(dy.len() >= cout * n * 4 * h * w && dx.len() >= cin * n * h * w);
    assert!(weight.len() >= cin * cout * 16);
    let depth = 16 * cout;
    let vch = vjp_group(cin, w);
    let groups = cin / vch;
    // packed[(g * depth + k) * vch + ii] = W[g vch + ii][k], k = (o 4 + ky) 4 + kx
    let wlen = groups * depth * vch;
    // de-interleaved padded gradient: for every (o, s) and padded row
    // yy = 0..2h+2 (image row yy - 1), the even columns then the odd
    // columns, each a padded half-row of w + 2 (zero at both ends)
    let hp = w + 2;
    let plane = (2 * h + 2) * 2 * hp;
    let dlen = cout * n * plane;
    if scratch.len() < wlen + dlen {
        scratch.resize(wlen + dlen, 0.0);
    }
    let (packed, eo) = scratch.split_at_mut(wlen);
    pack_vjp_weights(weight, cin, depth, vch, packed);
    let eo = &mut eo[..dlen];
    let ep = SyncPtr(eo.as_mut_ptr());
    for_each(par, cout * n, dlen, |os| {
        // SAFETY: os < cout n and `eo` is exactly cout n planes (`dlen`),
        // borrowed exclusively; task os alone takes plane os.
        let dst = unsafe { ep.slice(os * plane, plane) };
        // zero the padding (first and last padded rows, both ends of
        // every half-row); `split_even_odd` writes the rest
        dst[..2 * hp].fill(0.0);
        dst[(2 * h + 1) * 2 * hp..].fill(0.0);
        for half in dst.chunks_exact_mut(hp) {
            half[0] = 0.0;
            half[hp - 1] = 0.0;
        }
        let src = &dy[os * 4 * h * w..][..4 * h * w];
        for (yy, row) in src.chunks_exact(2 * w).enumerate() {
            let d = &mut dst[(yy + 1) * 2 * hp..][..2 * hp];
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX2 was detected (`available`, via the `vjp_applies`
            // assert above); `row` holds 2w values (`chunks_exact`) and `d`
            // 2 hp = 2w + 4, with w 8 or 16 (`vjp_group`).
            unsafe {
                avx2::split_even_odd(row, w, d)
            };
        }
    });
    let (packed, eo) = (&*packed, &*eo);
    let rows = n * h;
    let dp = SyncPtr(dx.as_mut_ptr());
    let geo = Geo { n, h, cin, cout };
    for_each(par, rows, cin * cout * 16 * rows * w / 4, |r| {
        for g in 0..groups {
            let wv = &packed[g * depth * vch..][..depth * vch];
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX2 and FMA were detected (`available`, via the
            // `vjp_applies` assert above); (V, 8 NV) matches (vch, w) of
            // `vjp_group`, `dx`'s length is asserted, task r alone owns row r.
            unsafe {
                match (w, vch) {
                    (16, _) => avx2::vjp_row::<4, 2>(&geo, eo, wv, dp, r, g),
                    (_, 8) => avx2::vjp_row::<8, 1>(&geo, eo, wv, dp, r, g),
                    _ => avx2::vjp_row::<4, 1>(&geo, eo, wv, dp, r, g),
                }
            };
        }
    });
}

// (index loops over the register tiles read more plainly than iterators)
#[allow(clippy::needless_range_loop)]
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Geo, CH, FWD_W, LANES, TAPS};
    use crate::par::SyncPtr;
    use std::arch::x86_64::*;

    /// Image row `r` (`r = s h + m`), output rows `2m + a`, both column
    /// phases, output channels `CH g..CH g + CH`.
    ///
    /// # Safety
    /// AVX2 and FMA must be present; `xpad` is the padded input of
    /// [`super::tconv_forward`], `wv` this `(a, g)`'s packed weights, `yp`
    /// the output, of which these rows are the caller's own.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn fwd_row(
        geo: &Geo,
        xpad: &[f32],
        wv: &[f32],
        bias: &[f32],
        yp: SyncPtr<f32>,
        r: usize,
        a: usize,
        g: usize,
    ) {
        let Geo { n, h, cin, .. } = *geo;
        const WP: usize = FWD_W + 2;
        let plane = (h + 2) * WP;
        let (s, m) = (r / h, r % h);
        let base = (s * plane + (m + 1) * WP + 1) as isize;
        // acc[b][v][oo]: column phase b, vector v of the row, channel oo
        let mut acc = [[[_mm256_setzero_ps(); CH]; 2]; 2];
        let xp = xpad.as_ptr();
        let wp = wv.as_ptr();
        for t in 0..4 {
            let dy = TAPS[a][t / 2].1;
            let dxs = [TAPS[0][t % 2].1, TAPS[1][t % 2].1];
            for i in 0..cin {
                let chan = (i * n * plane) as isize + dy * WP as isize;
                // SAFETY: `wv` holds depth 2 CH = 4 cin 2 CH values and t < 4,
                // i < cin, so the 2 CH values at `w4` are inside it.
                let w4 = unsafe { wp.add((t * cin + i) * 2 * CH) };
                for (b, &dx) in dxs.iter().enumerate() {
                    let off = base + chan + dx;
                    for v in 0..2 {
                        // SAFETY: AVX is enabled here; TAPS offsets dy, dx are
                        // in -1..=1: padded row m + 1 + dy < h + 2 of plane
                        // (i n + s), columns 1 + dx + 8 v..+8 within 0..WP.
                        let x = unsafe { _mm256_loadu_ps(xp.offset(off + (v * LANES) as isize)) };
                        for oo in 0..CH {
                            // SAFETY: b CH + oo < 2 CH, within the weights at `w4`.
                            let wgt = unsafe { _mm256_broadcast_ss(&*w4.add(b * CH + oo)) };
                            acc[b][v][oo] = _mm256_fmadd_ps(x, wgt, acc[b][v][oo]);
                        }
                    }
                }
            }
        }
        for oo in 0..CH {
            let o = g * CH + oo;
            let bv = _mm256_set1_ps(bias[o]);
            let row = ((o * n + s) * 2 * h + 2 * m + a) * 2 * FWD_W;
            for v in 0..2 {
                let (even, odd) = (acc[0][v][oo], acc[1][v][oo]);
                let lo = _mm256_unpacklo_ps(even, odd);
                let hi = _mm256_unpackhi_ps(even, odd);
                let y0 = _mm256_add_ps(_mm256_permute2f128_ps(lo, hi, 0x20), bv);
                let y1 = _mm256_add_ps(_mm256_permute2f128_ps(lo, hi, 0x31), bv);
                // SAFETY: o < cout, s < n, 2m + a < 2h: the 32-value output row
                // (o, s, 2m + a) lies in `y` (asserted by the caller) and is
                // this task's; v < 2 writes its columns 16 v .. 16 v + 16.
                unsafe {
                    _mm256_storeu_ps(yp.at(row + 2 * LANES * v), y0);
                    _mm256_storeu_ps(yp.at(row + 2 * LANES * v + LANES), y1);
                }
            }
        }
    }

    /// `d[1..w+1]` = the even columns of `row` (`2w` values), `d[w + 3..
    /// 2w + 3]` the odd ones.
    ///
    /// # Safety
    /// AVX2 must be present; `row` holds `2w` values (`w` 8 or 16) and `d`
    /// at least `2w + 4`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn split_even_odd(row: &[f32], w: usize, d: &mut [f32]) {
        debug_assert!(row.len() >= 2 * w && d.len() >= 2 * w + 4 && w.is_multiple_of(LANES));
        let hp = w + 2;
        for v in 0..w / LANES {
            // SAFETY: AVX2 is enabled on this fn; v < w / 8 keeps the loads
            // (16 v + 16 <= 2w) in `row` and the stores (hp + 1 + 8 v + 8 <=
            // 2w + 3) in `d`, whose lengths the caller guarantees.
            unsafe {
                let u = _mm256_loadu_ps(row.as_ptr().add(2 * LANES * v));
                let z = _mm256_loadu_ps(row.as_ptr().add(2 * LANES * v + LANES));
                let even = _mm256_castpd_ps(_mm256_permute4x64_pd(
                    _mm256_castps_pd(_mm256_shuffle_ps(u, z, 0x88)),
                    0xD8,
                ));
                let odd = _mm256_castpd_ps(_mm256_permute4x64_pd(
                    _mm256_castps_pd(_mm256_shuffle_ps(u, z, 0xDD)),
                    0xD8,
                ));
                _mm256_storeu_ps(d.as_mut_ptr().add(1 + LANES * v), even);
                _mm256_storeu_ps(d.as_mut_ptr().add(hp + 1 + LANES * v), odd);
            }
        }
    }

    /// Row `r` of `dx` (`NV` vectors wide), input channels `V g..V g + V`.
    ///
    /// # Safety
    /// AVX2 and FMA must be present; `eo` is the de-interleaved padded
    /// gradient of [`super::tconv_vjp`] for rows `8 NV` wide, `wv` group
    /// `g`'s packed weights, `dp` the output, of which this row is the
    /// caller's own.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn vjp_row<const V: usize, const NV: usize>(
        geo: &Geo,
        eo: &[f32],
        wv: &[f32],
        dp: SyncPtr<f32>,
        r: usize,
        g: usize,
    ) {
        let Geo { n, h, cout, .. } = *geo;
        let w = NV * LANES;
        let hp = w + 2;
        let plane = (2 * h + 2) * 2 * hp;
        let (s, m) = (r / h, r % h);
        // offset of padded gradient row 2m (image row 2m - 1)
        let base = s * plane + 2 * m * 2 * hp;
        // kernel column kx reads (half, start): 2j + kx - 1 is odd column
        // j - 1, even j, odd j, even j + 1
        let tap = [hp, 1, hp + 1, 2];
        let mut acc = [[_mm256_setzero_ps(); NV]; V];
        let ep = eo.as_ptr();
        let wp = wv.as_ptr();
        for o in 0..cout {
            let chan = o * n * plane;
            for ky in 0..4 {
                let rowoff = base + chan + ky * 2 * hp;
                for (kx, &tp) in tap.iter().enumerate() {
                    // SAFETY: `wv` holds 16 cout V values and o < cout, ky, kx < 4,
                    // so the V values at `wk` are inside it.
                    let wk = unsafe { wp.add(((o * 4 + ky) * 4 + kx) * V) };
                    let mut d = [_mm256_setzero_ps(); NV];
                    for v in 0..NV {
                        // SAFETY: AVX is enabled here; padded row 2m + ky <= 2h + 1
                        // of plane (o n + s) in `eo`, and tp + 8 NV <= 2 hp.
                        d[v] = unsafe { _mm256_loadu_ps(ep.add(rowoff + tp + v * LANES)) };
                    }
                    for ii in 0..V {
                        // SAFETY: ii < V, within the V weights at `wk`.
                        let wgt = unsafe { _mm256_broadcast_ss(&*wk.add(ii)) };
                        for v in 0..NV {
                            acc[ii][v] = _mm256_fmadd_ps(d[v], wgt, acc[ii][v]);
                        }
                    }
                }
            }
        }
        for ii in 0..V {
            let i = g * V + ii;
            for v in 0..NV {
                // SAFETY: i < cin (g < cin / V), s < n, m < h, 8 v + 8 <= w: row
                // (i, s, m) of `dx` (length asserted) and this task's own.
                unsafe {
                    _mm256_storeu_ps(dp.at(((i * n + s) * h + m) * w + v * LANES), acc[ii][v])
                };
            }
        }
    }
}
