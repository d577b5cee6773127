//! Direct (implicit-GEMM) AVX-512 kernels for the 4x4 / stride 2 / pad 1
//! transposed convolution on 16-pixel-wide inputs: its forward and its
//! input VJP, in `f32`, where the CPU has AVX-512F.
//!
//! Why: on 16x16 inputs (the last decoder block) the general path builds
//! an im2col buffer sixteen times the size of its input before each GEMM;
//! measured on the project machine (one thread, batch 32, paper widths),
//! building it took 43% of the layer's time. Here one image row of 16
//! pixels is one 512-bit vector, so every column of the virtual im2col
//! matrix is a plain (shifted) vector load from a zero-padded copy of the
//! input, and the products run straight from it.
//!
//! Bits: each output is summed exactly as the im2col path's faer GEMM sums
//! it (faer 0.24.4's micro-kernel: one fused multiply-add per depth index,
//! in depth order, from zero, for depths up to 512), and the bias is added
//! afterwards as there. Unit tests compare both paths bit for bit; a
//! machine without AVX-512 takes `direct_avx2` or the GEMM path and gets
//! the same numbers.
//!
//! This module knows the layer shapes only; it does not know which layer
//! of which network it serves.

use super::im2col::TAPS;
use super::ConvGeometry;
use crate::par::{for_each, SyncPtr};
use faer::Par;

/// Image row width the kernels handle (one 512-bit vector of `f32`).
pub(crate) const W: usize = 16;
/// Padded row: one zero on each side.
const WP: usize = W + 2;
/// Output channels per kernel call.
const CH: usize = 4;
/// Image rows per kernel call (forward: times two column phases).
const FWD_ROWS: usize = 3;
/// Image rows per kernel call (VJP).
const VJP_ROWS: usize = 3;
/// Input channels per VJP kernel call: groups of 8, or of 4 where the
/// input channels are not a multiple of 8 (the eighth-width decoder's 4).
const VCH: usize = 8;
/// The smaller VJP group.
const VCH_SMALL: usize = 4;

/// The VJP's input-channel group for `cin` channels (0: none fits).
fn vjp_group(cin: usize) -> usize {
    if cin.is_multiple_of(VCH) {
        VCH
    } else if cin.is_multiple_of(VCH_SMALL) {
        VCH_SMALL
    } else {
        0
    }
}
/// Largest depth (`4 cin` forward, `16 cout` VJP) whose faer sums are one
/// fused multiply-add per depth index in order (checked by the tests).
const MAX_DEPTH: usize = 512;

/// Whether this machine runs the kernels.
pub(crate) fn available() -> bool {
    !super::portable() && crate::gemm::avx512f()
}

/// Whether the forward kernel applies to a transposed conv of these
/// channels on `w`-wide inputs.
pub(crate) fn forward_applies(cin: usize, cout: usize, w: usize) -> bool {
    w == W && cout.is_multiple_of(CH) && cin > 0 && 4 * cin <= MAX_DEPTH && available()
}

/// Whether the VJP kernel applies (input width `w`).
pub(crate) fn vjp_applies(cin: usize, cout: usize, w: usize) -> bool {
    w == W && cin > 0 && vjp_group(cin) > 0 && cout > 0 && 16 * cout <= MAX_DEPTH && available()
}

/// Forward `y [cout][n][2h][32] = convT(x [cin][n][h][16]) + bias` with
/// `weight [cin][cout][4][4]`; `scratch` holds the padded input and the
/// packed weights (grown once). Callers check [`forward_applies`] and the
/// buffer lengths.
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
        forward_applies(cin, cout, W),
        "direct tconv forward: unsupported shape"
    );
    assert!(x.len() >= cin * n * h * W && y.len() >= cout * n * 4 * h * W);
    assert!(weight.len() >= cin * cout * 16 && bias.len() >= cout);
    let depth = 4 * cin;
    let groups = cout / CH;
    // packed[((a * groups + g) * depth + t * cin + i) * 8 + b * 4 + oo]
    //   = W[i][g*4+oo][ky][kx], (ky, kx) the taps t of phase (a, b)
    let wlen = 2 * groups * depth * 8;
    let plane = (h + 2) * WP;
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
                    let dst = &mut packed[((a * groups + g) * depth + t * cin + i) * 8..][..8];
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
    let (packed, xpad) = (&*packed, &xpad[..xlen]);
    let rows = n * h;
    let tiles = rows.div_ceil(FWD_ROWS);
    let yp = SyncPtr(y.as_mut_ptr());
    let geo = Geo { n, h, cin, cout };
    for_each(par, tiles, cin * cout * 16 * rows * W / 8, |tile| {
        let r0 = tile * FWD_ROWS;
        let nr = FWD_ROWS.min(rows - r0);
        for a in 0..2 {
            for g in 0..groups {
                let wv = &packed[(a * groups + g) * depth * 8..][..depth * 8];
                // SAFETY: AVX-512F was detected (`is_x86_feature_detected!` in
                // `gemm::avx512f`, via the `forward_applies` assert above); `y`'s
                // length is asserted, and this task alone owns global rows
                // r0..r0 + nr (nr <= FWD_ROWS matches R) of every channel.
                unsafe {
                    #[cfg(target_arch = "x86_64")]
                    match nr {
                        3 => avx512::fwd_tile::<3>(&geo, xpad, wv, bias, yp, r0, a, g),
                        2 => avx512::fwd_tile::<2>(&geo, xpad, wv, bias, yp, r0, a, g),
                        _ => avx512::fwd_tile::<1>(&geo, xpad, wv, bias, yp, r0, a, g),
                    }
                }
            }
        }
    });
}

/// Input VJP `dx [cin][n][h][16]` of the same transposed conv given
/// `dy [cout][n][2h][32]`: `dx[i][s][m][j] = sum_(o, ky, kx) W[i][o][ky][kx]
/// dy[o][s][2m + ky - 1][2j + kx - 1]` (zero outside), summed over
/// `(o, ky, kx)` in that order. Callers check [`vjp_applies`] and lengths.
pub(crate) fn tconv_vjp(
    g: &ConvGeometry,
    dy: &[f32],
    weight: &[f32],
    dx: &mut [f32],
    scratch: &mut Vec<f32>,
    par: Par,
) {
    let (cin, cout, n, h) = (g.c_in, g.c_out, g.n, g.h);
    assert!(
        vjp_applies(cin, cout, W),
        "direct tconv VJP: unsupported shape"
    );
    assert!(dy.len() >= cout * n * 4 * h * W && dx.len() >= cin * n * h * W);
    assert!(weight.len() >= cin * cout * 16);
    let depth = 16 * cout;
    let vch = vjp_group(cin);
    let groups = cin / vch;
    // packed[(g * depth + k) * vch + ii] = W[g*vch+ii][k], k = (o*4+ky)*4+kx
    let wlen = groups * depth * vch;
    // de-interleaved padded gradient: for every (o, s) and padded row
    // yy = 0..2h+2 (image row yy - 1), the even columns then the odd
    // columns, each as a padded row of WP (zero at both ends)
    let plane = (2 * h + 2) * 2 * WP;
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
        dst[..2 * WP].fill(0.0);
        dst[(2 * h + 1) * 2 * WP..].fill(0.0);
        let src = &dy[os * 4 * h * W..][..4 * h * W];
        for (yy, row) in src.chunks_exact(2 * W).enumerate() {
            let d = &mut dst[(yy + 1) * 2 * WP..][..2 * WP];
            d[0] = 0.0;
            d[WP - 1] = 0.0;
            d[WP] = 0.0;
            d[2 * WP - 1] = 0.0;
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX-512F was detected (`gemm::avx512f`, via the
            // `vjp_applies` assert above); `row` holds 2 W = 32 values
            // (`chunks_exact`), `d` 2 WP = 36 (the halves go to 1..17, 19..35).
            unsafe {
                avx512::split_even_odd(row, d)
            };
        }
    });
    let (packed, eo) = (&*packed, &*eo);
    let rows = n * h;
    let tiles = rows.div_ceil(VJP_ROWS);
    let dp = SyncPtr(dx.as_mut_ptr());
    let geo = Geo { n, h, cin, cout };
    for_each(par, tiles, cin * cout * 16 * rows * W / 8, |tile| {
        let r0 = tile * VJP_ROWS;
        let nr = VJP_ROWS.min(rows - r0);
        for g in 0..groups {
            let wv = &packed[g * depth * vch..][..depth * vch];
            // SAFETY: AVX-512F was detected (`gemm::avx512f`, via the
            // `vjp_applies` assert above), V matches `vch` (8 or 4), `dx`'s
            // length is asserted, and this task alone owns rows r0..r0 + nr.
            unsafe {
                #[cfg(target_arch = "x86_64")]
                match (vch, nr) {
                    (VCH, 3) => avx512::vjp_tile::<3, VCH>(&geo, eo, wv, dp, r0, g),
                    (VCH, 2) => avx512::vjp_tile::<2, VCH>(&geo, eo, wv, dp, r0, g),
                    (VCH, _) => avx512::vjp_tile::<1, VCH>(&geo, eo, wv, dp, r0, g),
                    (_, 3) => avx512::vjp_tile::<3, VCH_SMALL>(&geo, eo, wv, dp, r0, g),
                    (_, 2) => avx512::vjp_tile::<2, VCH_SMALL>(&geo, eo, wv, dp, r0, g),
                    _ => avx512::vjp_tile::<1, VCH_SMALL>(&geo, eo, wv, dp, r0, g),
                }
            }
        }
    });
}

/// `packed[(g depth + k) vch + ii] = weight[(g vch + ii) depth + k]`: the
/// VJP's weights `W[i][k]` (`k = (o 4 + ky) 4 + kx`) by groups of `vch`
/// input channels, the group's values for one depth index side by side.
pub(crate) fn pack_vjp_weights(
    weight: &[f32],
    cin: usize,
    depth: usize,
    vch: usize,
    packed: &mut [f32],
) {
    for g in 0..cin / vch {
        for k in 0..depth {
            for ii in 0..vch {
                packed[(g * depth + k) * vch + ii] = weight[(g * vch + ii) * depth + k];
            }
        }
    }
}

/// `planes` images of `h x 16` into `h+2 x 18` with a zero border.
pub(crate) fn pad_rows(x: &[f32], planes: usize, h: usize, xpad: &mut [f32]) {
    let plane = (h + 2) * WP;
    for (src, dst) in x
        .chunks_exact(h * W)
        .zip(xpad.chunks_exact_mut(plane))
        .take(planes)
    {
        dst[..WP].fill(0.0);
        dst[(h + 1) * WP..].fill(0.0);
        for (m, row) in src.chunks_exact(W).enumerate() {
            let d = &mut dst[(m + 1) * WP..][..WP];
            d[0] = 0.0;
            d[1..=W].copy_from_slice(row);
            d[WP - 1] = 0.0;
        }
    }
}

/// Shapes shared by the kernels (and by [`crate::kernels::direct_avx2`]'s).
pub(crate) struct Geo {
    pub n: usize,
    pub h: usize,
    pub cin: usize,
    pub cout: usize,
}

// (index loops over the register tiles read more plainly than iterators)
#[allow(clippy::needless_range_loop)]
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{Geo, CH, TAPS, W, WP};
    use crate::par::SyncPtr;
    use std::arch::x86_64::*;

    /// `R` image rows from global row `r0` (row `r = s h + m`), output
    /// rows `2m + a`, both column phases, output channels `4g..4g+4`.
    ///
    /// # Safety
    /// AVX-512F must be present; `xpad` is the padded input of
    /// [`super::tconv_forward`], `wv` this `(a, g)`'s packed weights, `yp`
    /// the output, of which these rows are the caller's own.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn fwd_tile<const R: usize>(
        geo: &Geo,
        xpad: &[f32],
        wv: &[f32],
        bias: &[f32],
        yp: SyncPtr<f32>,
        r0: usize,
        a: usize,
        g: usize,
    ) {
        let Geo { n, h, cin, .. } = *geo;
        let plane = (h + 2) * WP;
        // per row: offset of its padded row m + 1 in channel 0's plane
        let mut base = [0usize; R];
        for (r, b) in base.iter_mut().enumerate() {
            let (s, m) = ((r0 + r) / h, (r0 + r) % h);
            *b = s * plane + (m + 1) * WP + 1;
        }
        let mut acc = [[[_mm512_setzero_ps(); CH]; R]; 2];
        let xp = xpad.as_ptr();
        let wp = wv.as_ptr();
        for t in 0..4 {
            let dy = TAPS[a][t / 2].1;
            let dxs = [TAPS[0][t % 2].1, TAPS[1][t % 2].1];
            for i in 0..cin {
                let chan = (i * n) as isize * plane as isize + dy * WP as isize;
                // SAFETY: `wv` holds depth 8 = 4 cin 8 values and t < 4, i < cin,
                // so (t cin + i) 8 + 8 <= wv.len().
                let w8 = unsafe { wp.add((t * cin + i) * 8) };
                for (b, &dx) in dxs.iter().enumerate() {
                    for r in 0..R {
                        let off = base[r] as isize + chan + dx;
                        // SAFETY: AVX-512F is enabled here; TAPS offsets dy, dx
                        // are in -1..=1, so padded row m + 1 + dy < h + 2 of
                        // plane (i n + s) and columns 1 + dx..17 + dx <= 18 = WP.
                        let v = unsafe { _mm512_loadu_ps(xp.offset(off)) };
                        for oo in 0..CH {
                            // SAFETY: b CH + oo < 8, within the 8 values at `w8`.
                            let wgt = unsafe { _mm512_set1_ps(*w8.add(b * CH + oo)) };
                            acc[b][r][oo] = _mm512_fmadd_ps(v, wgt, acc[b][r][oo]);
                        }
                    }
                }
            }
        }
        let lo = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
        let hi = _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
        for r in 0..R {
            let (s, m) = ((r0 + r) / h, (r0 + r) % h);
            for oo in 0..CH {
                let o = g * CH + oo;
                let bv = _mm512_set1_ps(bias[o]);
                let even = acc[0][r][oo];
                let odd = acc[1][r][oo];
                let y0 = _mm512_add_ps(_mm512_permutex2var_ps(even, lo, odd), bv);
                let y1 = _mm512_add_ps(_mm512_permutex2var_ps(even, hi, odd), bv);
                let row = ((o * n + s) * 2 * h + 2 * m + a) * 2 * W;
                // SAFETY: o < cout, s < n, 2m + a < 2h: the 32 values from `row`
                // are inside `y` (cout n 2h 32, asserted by the caller) and
                // belong to this tile's own rows.
                unsafe {
                    _mm512_storeu_ps(yp.at(row), y0);
                    _mm512_storeu_ps(yp.at(row + W), y1);
                }
            }
        }
    }

    /// `d[1..17] = row[0, 2, .., 30]`, `d[WP + 1..WP + 17] = row[1, 3, .., 31]`.
    ///
    /// # Safety
    /// AVX-512F must be present; `row` holds at least 32 values and `d`
    /// at least `2 WP`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn split_even_odd(row: &[f32], d: &mut [f32]) {
        debug_assert!(row.len() >= 2 * W && d.len() >= 2 * WP);
        let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
        let odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
        // SAFETY: AVX-512F is enabled on this fn; the caller guarantees
        // `row` >= 2 W values (loads at 0 and W) and `d` >= 2 WP (stores of 16
        // at 1 and WP + 1 end at 2 WP - 1).
        unsafe {
            let u = _mm512_loadu_ps(row.as_ptr());
            let v = _mm512_loadu_ps(row.as_ptr().add(W));
            _mm512_storeu_ps(d.as_mut_ptr().add(1), _mm512_permutex2var_ps(u, even, v));
            _mm512_storeu_ps(
                d.as_mut_ptr().add(WP + 1),
                _mm512_permutex2var_ps(u, odd, v),
            );
        }
    }

    /// `R` rows of `dx` from global row `r0`, input channels `V g..V g+V`.
    ///
    /// # Safety
    /// AVX-512F must be present; `eo` is the de-interleaved padded
    /// gradient of [`super::tconv_vjp`], `wv` group `g`'s packed weights,
    /// `dp` the output, of which these rows are the caller's own.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn vjp_tile<const R: usize, const V: usize>(
        geo: &Geo,
        eo: &[f32],
        wv: &[f32],
        dp: SyncPtr<f32>,
        r0: usize,
        g: usize,
    ) {
        let Geo { n, h, cout, .. } = *geo;
        let plane = (2 * h + 2) * 2 * WP;
        // per row: offset of padded gradient row 2m (image row 2m - 1)
        let mut base = [0usize; R];
        for (r, b) in base.iter_mut().enumerate() {
            let (s, m) = ((r0 + r) / h, (r0 + r) % h);
            *b = s * plane + 2 * m * 2 * WP;
        }
        // kernel column kx reads (half, start): 2j + kx - 1 is odd column
        // j - 1, even j, odd j, even j + 1
        const TAP: [usize; 4] = [WP, 1, WP + 1, 2];
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        let ep = eo.as_ptr();
        let wp = wv.as_ptr();
        for o in 0..cout {
            let chan = o * n * plane;
            for ky in 0..4 {
                let rowoff = chan + ky * 2 * WP;
                for (kx, &tap) in TAP.iter().enumerate() {
                    // SAFETY: `wv` holds 16 cout V values and o < cout, ky, kx < 4,
                    // so the V values at `w4` are inside it.
                    let w4 = unsafe { wp.add(((o * 4 + ky) * 4 + kx) * V) };
                    for r in 0..R {
                        // SAFETY: AVX-512F is enabled here; padded row 2m + ky <=
                        // 2h + 1 of plane (o n + s) in `eo`, and tap + 16 <= 2 WP.
                        let v = unsafe { _mm512_loadu_ps(ep.add(base[r] + rowoff + tap)) };
                        for ii in 0..V {
                            // SAFETY: ii < V, within the V weights at `w4`.
                            let wgt = unsafe { _mm512_set1_ps(*w4.add(ii)) };
                            acc[r][ii] = _mm512_fmadd_ps(v, wgt, acc[r][ii]);
                        }
                    }
                }
            }
        }
        for r in 0..R {
            let (s, m) = ((r0 + r) / h, (r0 + r) % h);
            for ii in 0..V {
                let i = g * V + ii;
                // SAFETY: i < cin (g < cin / V), s < n, m < h: the 16 values are
                // row (i, s, m) of `dx` (length asserted), this tile's own row.
                unsafe { _mm512_storeu_ps(dp.at(((i * n + s) * h + m) * W), acc[r][ii]) };
            }
        }
    }
}
