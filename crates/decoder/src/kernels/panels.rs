//! Few-column products by a weight packed into row panels: the GEMMs of a
//! batch-1 decoder pass in its low-resolution blocks (2x2 and 4x4 images,
//! so 4 or 16 columns), in `f32` with AVX2 and FMA.
//!
//! Why: such a product streams a weight matrix of up to 4 MiB (the first
//! block's transposed conv) for only 4 or 16 columns, so it is bound by how
//! fast the weight arrives, not by arithmetic. Read in place, the weight
//! comes as `24`-float pieces of rows 1-16 KiB apart (faer then runs at
//! 10-26 GFLOP/s on `4096 x 4 x 256`); packed once into panels of
//! [`PANEL_ROWS`] rows, each panel's `k x 24` block is one contiguous
//! stream the prefetchers follow (59-77 GFLOP/s on the project machine,
//! one thread, the same shape, in a throwaway microbenchmark outside the
//! repository).
//!
//! Bits: every element is summed exactly as faer 0.24.4's main kernels sum
//! it: one fused multiply-add per depth index, in depth order, from zero,
//! over depth blocks of [`DEPTH_BLOCK`], the first block's sum written to
//! the destination and each later one's added to it in order. So a
//! sample's bits do not depend on whether its batch took this path (unit
//! tests below, bit for bit against faer, every decoder shape and random
//! ones). Products that accumulate into their destination (the parameter
//! gradients, whose `lhs` is no weight) keep faer's path.
//!
//! This module knows products and their operands only, not which layer
//! they serve.

use crate::gemm::{splits_between_pair, Op, FAER_NANO_MNK};
use crate::lazy_copy::LazyCopy;
use crate::par::{join2, SyncPtr};
use crate::Scalar;
use faer::Par;

/// Rows per panel (three 8-float vectors: with four columns, twelve
/// accumulators, the most the sixteen AVX2 registers hold beside the
/// loads).
pub(crate) const PANEL_ROWS: usize = 24;
/// faer 0.24.4's depth block (`kc = min(depth, 512)` in its x86 kernels).
const DEPTH_BLOCK: usize = 512;
/// How far ahead of its reads a panel stream prefetches: 3 KiB, about
/// thirty steps (a panel read cold from memory: 10.3-11.2 GB/s without,
/// 12.0-12.3 with, one thread, `4096 x 4 x 256`, the same microbenchmark;
/// 1 and 6 KiB ahead gave 11.8-12.3).
const PREFETCH_FLOATS: usize = 768;
/// Columns per pass over a panel.
const COLS: usize = 4;
/// Most columns a product may have to take this path (the 4x4 images of
/// batch 1; wider products reuse each weight often enough for faer).
pub(crate) const MAX_COLS: usize = 16;

/// A lazily packed copy of a weight's `op(W)` (`m x k`) in panels of
/// [`PANEL_ROWS`] rows (the last one 8 or 16 rows): panel `p` holds rows
/// `24 p..` as `k` runs of its rows, starting at element `24 p k`. Made on
/// the first few-column product that reads it; dropped whenever the weight
/// may change (the layers' mutable accessors).
#[derive(Clone, Default, PartialEq, Debug)]
pub(crate) struct Panels<T>(LazyCopy<T>);

impl<T: Scalar> Panels<T> {
    /// Forgets the packed copy (the weight is about to change).
    pub(crate) fn reset(&mut self) {
        self.0.reset();
    }

    /// The packed `op(lhs)` (`m x k`), made on the first call.
    fn packed(&self, lhs: Op<'_, T>, m: usize, k: usize) -> &[T] {
        self.0.get_or_make(|| {
            let mut out = vec![T::ZERO; m * k];
            let mut r0 = 0;
            while r0 < m {
                let rows = PANEL_ROWS.min(m - r0);
                let panel = &mut out[r0 * k..(r0 + rows) * k];
                for (l, run) in panel.chunks_exact_mut(rows).enumerate() {
                    for (r, v) in run.iter_mut().enumerate() {
                        let i = r0 + r;
                        *v = if lhs.trans {
                            lhs.data[l * lhs.row_stride + i]
                        } else {
                            lhs.data[i * lhs.row_stride + l]
                        };
                    }
                }
                r0 += rows;
            }
            out
        })
    }
}

/// Whether this machine runs the kernels (AVX2 and FMA).
fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        // (std caches the detection)
        !super::portable()
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether an `m x n x k` product in `T` takes [`product`].
pub(crate) fn applies<T: Scalar>(m: usize, n: usize, k: usize) -> bool {
    T::as_f32(&[]).is_some()
        && (1..=MAX_COLS).contains(&n)
        && m.is_multiple_of(8)
        && k > 0
        // smaller products stay with faer's small-matrix kernels, whose
        // sums follow another order
        && m * n * k > FAER_NANO_MNK
        && available()
}

/// `dst[m x n] = op(lhs)[m x k] * op(rhs)[k x n]` with `op(lhs)` read
/// from `panels` (packed on first use), `dst` row-major with row stride
/// `dst_rs`. Inside a batch-1 pass on two cores the panels are shared
/// between them. Returns `false` (and does nothing) where [`applies`] does
/// not hold or the product accumulates, so the caller takes faer's path.
///
/// # Safety
/// As [`crate::gemm::gemm_raw`]: `dst` valid for the `m x n` matrix with
/// row stride `dst_rs`, exclusively the caller's during the call; `lhs` and
/// `rhs` hold `op(lhs)` `m x k` and `op(rhs)` `k x n`.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn product<T: Scalar>(
    dst: *mut T,
    dst_rs: usize,
    m: usize,
    n: usize,
    k: usize,
    (lhs, panels): (Op<'_, T>, &Panels<T>),
    rhs: Op<'_, T>,
    accumulate: bool,
    par: Par,
) -> bool {
    if accumulate || !applies::<T>(m, n, k) {
        return false;
    }
    let packed = panels.packed(lhs, m, k);
    let (Some(packed), Some(rhs_data)) = (T::as_f32(packed), T::as_f32(rhs.data)) else {
        return false;
    };
    if packed.len() != m * k {
        // panels made for another shape: not this operand's (a caller's
        // mistake, caught in the tests); faer's path is still right
        debug_assert!(
            false,
            "panels of {} values for a {m} x {k} operand",
            packed.len()
        );
        return false;
    }
    let dst = SyncPtr(dst.cast::<f32>());
    let (b_rs, b_cs) = if rhs.trans {
        (1, rhs.row_stride)
    } else {
        (rhs.row_stride, 1)
    };
    let panel_count = m.div_ceil(PANEL_ROWS);
    let run = |p0: usize, p1: usize| {
        for p in p0..p1 {
            let r0 = p * PANEL_ROWS;
            let rows = PANEL_ROWS.min(m - r0);
            // SAFETY: `applies` checked AVX2+FMA (via `available`); rows
            // r0..r0 + rows of the caller's destination are valid, and the two
            // halves of `join2` take disjoint panels; `packed` is m x k (checked).
            unsafe {
                panel_product(
                    &packed[r0 * k..(r0 + rows) * k],
                    rows,
                    k,
                    (rhs_data, b_rs, b_cs),
                    n,
                    dst.at(r0 * dst_rs),
                    dst_rs,
                )
            }
        }
    };
    if panel_count >= 2 && splits_between_pair(m * n * k, par) {
        let h = panel_count / 2;
        join2(|| run(0, h), || run(h, panel_count));
    } else {
        run(0, panel_count);
    }
    true
}

/// One panel (`rows` of 8, 16 or 24) times all `n` columns, four at a time.
///
/// # Safety
/// `panel` holds `k` runs of `rows`; `rhs` element `(l, j)` is at
/// `l b_rs + j b_cs` for `l < k`, `j < n`; `dst` is valid for `rows` rows
/// of stride `dst_rs` and `n` columns.
#[allow(clippy::too_many_arguments)]
unsafe fn panel_product(
    panel: &[f32],
    rows: usize,
    k: usize,
    (rhs, b_rs, b_cs): (&[f32], usize, usize),
    n: usize,
    dst: *mut f32,
    dst_rs: usize,
) {
    let mut j0 = 0;
    while j0 < n {
        let nc = COLS.min(n - j0);
        let b = &rhs[j0 * b_cs..];
        // SAFETY: j0 < n and `dst` is valid for n columns (the contract).
        let d = unsafe { dst.add(j0) };
        macro_rules! go {
            ($v:literal, $nc:literal) => {
                // SAFETY: `rows` is 8 V, the panel holds k runs of it, and
                // columns j0..j0 + NC (NC = nc <= n - j0) of `rhs` and `dst`
                // are in this function's contract; AVX2 and FMA were checked
                // by `applies`, as `product`, the only caller, requires.
                unsafe { panel_cols::<$v, $nc>(panel, k, (b, b_rs, b_cs), d, dst_rs) }
            };
        }
        match (rows / 8, nc) {
            (3, 4) => go!(3, 4),
            (3, 3) => go!(3, 3),
            (3, 2) => go!(3, 2),
            (3, _) => go!(3, 1),
            (2, 4) => go!(2, 4),
            (2, 3) => go!(2, 3),
            (2, 2) => go!(2, 2),
            (2, _) => go!(2, 1),
            (_, 4) => go!(1, 4),
            (_, 3) => go!(1, 3),
            (_, 2) => go!(1, 2),
            (_, _) => go!(1, 1),
        }
        j0 += nc;
    }
}

/// `NC` columns of one panel of `8 V` rows.
///
/// # Safety
/// As [`panel_product`], for `NC` columns from `b` and `dst`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn panel_cols<const V: usize, const NC: usize>(
    panel: &[f32],
    k: usize,
    (b, b_rs, b_cs): (&[f32], usize, usize),
    dst: *mut f32,
    dst_rs: usize,
) {
    use std::arch::x86_64::*;
    debug_assert!(panel.len() >= k * 8 * V);
    debug_assert!(b.len() > (k - 1) * b_rs + (NC - 1) * b_cs);
    // the destination's running values: column j, rows 0..8V
    let mut d = [[0f32; 24]; NC];
    let a = panel.as_ptr();
    let bp = b.as_ptr();
    // SAFETY: AVX2 and FMA are enabled here and were detected by the caller
    // (the contract). The panel reads stay below k 8V (`panel` holds k runs
    // of 8V rows), the `b` reads at l b_rs + j b_cs for l < k, j < NC lie in
    // `b` (debug-asserted above), the stores to `d` write 8 lanes at 8v <
    // 24, and the writes to `dst` are rows r < 8V, columns j < NC of the
    // destination the contract gives us.
    unsafe {
        let mut l0 = 0;
        while l0 < k {
            let l1 = (l0 + DEPTH_BLOCK).min(k);
            let mut acc = [[_mm256_setzero_ps(); V]; NC];
            let mut ap = a.add(l0 * 8 * V);
            let mut brow = bp.add(l0 * b_rs);
            for _ in l0..l1 {
                // two lines ahead of every 32 V-byte step (a no-op past the end)
                let ahead = ap.wrapping_add(PREFETCH_FLOATS);
                _mm_prefetch::<_MM_HINT_T0>(ahead.cast::<i8>());
                _mm_prefetch::<_MM_HINT_T0>(ahead.wrapping_add(16).cast::<i8>());
                let mut av = [_mm256_setzero_ps(); V];
                for (v, x) in av.iter_mut().enumerate() {
                    *x = _mm256_loadu_ps(ap.add(8 * v));
                }
                for (j, accj) in acc.iter_mut().enumerate() {
                    let bj = _mm256_broadcast_ss(&*brow.add(j * b_cs));
                    for v in 0..V {
                        accj[v] = _mm256_fmadd_ps(av[v], bj, accj[v]);
                    }
                }
                ap = ap.add(8 * V);
                brow = brow.add(b_rs);
            }
            // faer writes the first depth block's sum and adds each later one
            let replace = l0 == 0;
            for (col, accj) in d.iter_mut().zip(&acc) {
                for (v, &s) in accj.iter().enumerate() {
                    let p = col.as_mut_ptr().add(8 * v);
                    let sum = if replace {
                        s
                    } else {
                        _mm256_add_ps(_mm256_loadu_ps(p), s)
                    };
                    _mm256_storeu_ps(p, sum);
                }
            }
            l0 = l1;
        }
        for (j, col) in d.iter().enumerate() {
            for (r, &v) in col.iter().take(8 * V).enumerate() {
                *dst.add(r * dst_rs + j) = v;
            }
        }
    }
}

/// Never called: [`available`] is false off x86-64.
#[cfg(not(target_arch = "x86_64"))]
unsafe fn panel_cols<const V: usize, const NC: usize>(
    _: &[f32],
    _: usize,
    _: (&[f32], usize, usize),
    _: *mut f32,
    _: usize,
) {
    unreachable!("the panel kernels run on x86-64 only")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gemm::gemm;
    use crate::rng::Rng;

    /// Values whose magnitudes spread over 2^-20..2^20 with both signs, so
    /// that any change in the order of the sums changes the bits.
    fn spread(len: usize, rng: &mut Rng) -> Vec<f32> {
        (0..len)
            .map(|_| {
                let e = (rng.uniform() * 40.0 - 20.0) as i32;
                let s = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
                s * (1.0 + rng.uniform() as f32) * 2f32.powi(e)
            })
            .collect()
    }

    /// Whether the kernels run here (else says why a test checks nothing).
    fn kernels_run() -> bool {
        let run = available();
        if !run {
            super::super::report_skip("the panel kernels", "has no AVX2 + FMA");
        }
        run
    }

    /// One product both ways; returns the number of differing elements.
    #[allow(clippy::too_many_arguments)]
    fn differing(
        m: usize,
        n: usize,
        k: usize,
        lhs_trans: bool,
        rhs_trans: bool,
        accumulate: bool,
        par: Par,
        rng: &mut Rng,
    ) -> usize {
        let a = spread(m * k, rng);
        let b = spread(k * n, rng);
        let lhs = if lhs_trans {
            Op::t(&a, m)
        } else {
            Op::n(&a, k)
        };
        let rhs = if rhs_trans {
            Op::t(&b, k)
        } else {
            Op::n(&b, n)
        };
        let start = spread(m * n, rng);
        let mut want = start.clone();
        gemm(&mut want, n, m, n, k, lhs, rhs, accumulate, Par::Seq);
        let mut got = start;
        let panels = Panels::default();
        // SAFETY: `got` holds m x n with row stride n; the operands hold
        // op(lhs) m x k and op(rhs) k x n.
        let took = unsafe {
            product(
                got.as_mut_ptr(),
                n,
                m,
                n,
                k,
                (lhs, &panels),
                rhs,
                accumulate,
                par,
            )
        };
        assert_eq!(took, !accumulate && applies::<f32>(m, n, k));
        if !took {
            return 0;
        }
        want.iter()
            .zip(&got)
            .filter(|(w, g)| w.to_bits() != g.to_bits())
            .count()
    }

    /// The decoder's few-column products at batch 1 (paper widths), in the
    /// orientations the layers use, and deep ones past faer's depth block.
    #[test]
    fn panel_products_have_the_bits_of_faer() {
        if !kernels_run() {
            return;
        }
        let mut rng = Rng::new(11);
        let shapes = [
            (4096, 4, 256, true),   // block 0 transposed conv forward
            (256, 4, 4096, false),  // block 0 transposed conv VJP
            (256, 4, 512, false),   // 1x1 forward
            (512, 4, 256, true),    // 1x1 VJP
            (2048, 16, 128, true),  // block 1
            (128, 16, 2048, false), // block 1 VJP
            (2048, 1, 64, false),   // linear
            (64, 1, 2048, true),    // linear VJP
            (64, 2, 1500, false),   // three depth blocks, the last short
            (8, 16, 1030, true),
            (16, 3, 700, false),
        ];
        for (m, n, k, lt) in shapes {
            for (rt, acc) in [(false, false), (false, true), (true, false)] {
                let bad = differing(m, n, k, lt, rt, acc, Par::Seq, &mut rng);
                assert_eq!(bad, 0, "{m} x {n} x {k}, lhs^T {lt}, rhs^T {rt}, acc {acc}");
            }
        }
    }

    /// Random shapes (rows a multiple of 8, up to 16 columns, depths up to
    /// 1200) in random orientations.
    #[test]
    fn random_panel_products_have_the_bits_of_faer() {
        if !kernels_run() {
            return;
        }
        let mut rng = Rng::new(5);
        let mut taken = 0;
        for _ in 0..60 {
            let m = 8 * (rng.below(40) + 1);
            let n = rng.below(MAX_COLS) + 1;
            let k = rng.below(1200) + 1;
            let (lt, rt, acc) = (
                rng.uniform() < 0.5,
                rng.uniform() < 0.5,
                rng.uniform() < 0.3,
            );
            let bad = differing(m, n, k, lt, rt, acc, Par::Seq, &mut rng);
            assert_eq!(bad, 0, "{m} x {n} x {k}, lhs^T {lt}, rhs^T {rt}, acc {acc}");
            taken += usize::from(!acc && applies::<f32>(m, n, k));
        }
        // most draws must really have run the kernels
        assert!(
            taken >= 30,
            "only {taken} of 60 products took the panel path"
        );
    }

    /// Inside a batch-1 pass on two cores the panels are shared: same bits.
    #[test]
    fn shared_panel_products_have_the_same_bits() {
        if !kernels_run() {
            return;
        }
        let helper = crate::par::PairHelper::start().expect("a thread");
        let mut rng = Rng::new(3);
        let par = Par::rayon(2);
        helper.scope(|| {
            for (m, n, k, lt) in [
                (4096, 4, 256, true),
                (256, 4, 4096, false),
                (2048, 16, 128, true),
            ] {
                let bad = differing(m, n, k, lt, false, false, par, &mut rng);
                assert_eq!(bad, 0, "{m} x {n} x {k}");
            }
        });
    }

    /// The packed copy is the weight's `op(W)`, and a reset drops it.
    #[test]
    fn panels_pack_op_w_and_reset_drops_them() {
        let (m, k) = (40, 3);
        let w: Vec<f32> = (0..m * k).map(|i| i as f32).collect();
        let mut p = Panels::default();
        let packed = p.packed(Op::n(&w, k), m, k).to_vec();
        // panel 0: rows 0..24, run l holds W[0..24][l]
        assert_eq!(packed[0], w[0]);
        assert_eq!(packed[1], w[k]);
        assert_eq!(packed[24], w[1]);
        // panel 1 (16 rows) starts at 24 k
        assert_eq!(packed[24 * k], w[24 * k]);
        assert_eq!(packed[24 * k + 16], w[24 * k + 1]);
        p.reset();
        // op(W) = 3 x 40, the transpose of `w` read as 40 x 3: element
        // (i, l) = w[3 l + i]; one panel of 3 rows
        let t = p.packed(Op::t(&w, 3), 3, m).to_vec();
        assert_eq!(t[1], w[1]);
        assert_eq!(t[3 * 7 + 2], w[3 * 7 + 2]);
        assert_ne!(t, packed);
    }
}
