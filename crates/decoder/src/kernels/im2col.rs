//! The portable data movement around the convolutions' GEMMs: im2col and
//! col2im (with stride-2 specialisations), the 4x4 stride-2 transposed
//! convolution's phase gathers and gather-form col2im, and shifted adds.
//! Activations are CNHW (see [`crate::layers`]).

use super::ConvGeometry;
use crate::par::{for_each, SyncPtr};
use crate::Scalar;
use faer::Par;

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
pub(crate) unsafe fn col2im<T: Scalar>(
    cols: &[T],
    g: &Geom,
    n0: usize,
    nc: usize,
    xp: SyncPtr<T>,
    par: Par,
) {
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

/// The GEMM operands of the phase-decomposed transposed conv of geometry
/// `g`: row `(ph * 4 + t) * c + i` of `xs` (`16 c` rows of `nc * h * w`,
/// `c = g.c_in`) is input channel `i` (samples `n0..n0+nc` of `x
/// [c][n][h][w]`) shifted by tap `t = 2 ty + tx` of output phase `ph = 2 a
/// + b` (offsets `TAPS[a][ty].1`, `TAPS[b][tx].1`), zero outside the image.
pub(crate) fn phase_cols<T: Scalar>(
    x: &[T],
    g: &ConvGeometry,
    (n0, nc): (usize, usize),
    xs: &mut [T],
    par: Par,
) {
    let (c, nt, h, w) = (g.c_in, g.n, g.h, g.w);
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
/// transposed conv of geometry `g` (`c = g.c_out`), plus the bias,
/// interleaved into samples `n0..n0+nc` of `y [c][n][2h][2w]`:
/// `y[o][s][2m + a][2j + b] = ps[2a + b][o][s][m][j] + bias[o]`.
///
/// # Safety
/// `yp` must point to at least `c * n * 4 * h * w` elements whose samples
/// `n0..n0+nc` nothing else accesses during the call.
pub(crate) unsafe fn interleave_phases<T: Scalar>(
    ps: &[T],
    g: &ConvGeometry,
    (n0, nc): (usize, usize),
    bias: &[T],
    yp: SyncPtr<T>,
    par: Par,
) {
    let (c, nt, h, w) = (g.c_out, g.n, g.h, g.w);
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
pub(crate) const MAX_ROW: usize = 256;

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
/// `cols [(o*4+ky)*4+kx][nc*h*w]`, output `y [c][n][2h][2w]` (samples
/// n0..n0+nc, `c = g.c_out`).
///
/// # Safety
/// `yp` must point to a buffer of at least `c * n * 4 * h * w` elements,
/// of which samples `n0..n0+nc` (of every channel) are not accessed by
/// anything else during the call.
pub(crate) unsafe fn col2im_k4s2p1<T: Scalar>(
    cols: &[T],
    g: &ConvGeometry,
    (n0, nc): (usize, usize),
    bias: &[T],
    yp: SyncPtr<T>,
    par: Par,
) {
    let (c, nt, h, w) = (g.c_out, g.n, g.h, g.w);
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

/// `dst[y][x] += src[y + dy][x + dx]` where the source is inside the plane.
pub(crate) fn shift_add<T: Scalar>(
    src: &[T],
    dst: &mut [T],
    h: usize,
    w: usize,
    dy: isize,
    dx: isize,
) {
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
