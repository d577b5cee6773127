//! Thin wrapper over faer's matrix product for row-major, strided buffers.

use crate::kernels::panels::Panels;
use crate::par::{join2, pair_active, threads, SyncPtr};
use crate::Scalar;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// Products with fewer multiply-accumulates run sequentially whatever `par`
/// says. 2^23 keeps every product of a batch-1 paper decoder pass (at most
/// 4.2 M) on one core: waking the second core for each of them costs more
/// than it saves (docs/performance.md); batch-1 passes share their products
/// through a [`crate::par::PairHelper`] instead (below).
const PAR_MIN_MACS: usize = 1 << 23;

/// Products with at least this many multiply-accumulates split in two
/// inside a batch-1 pass on two cores ([`crate::par::PairHelper`]);
/// the halves (at least 2^14) stay past faer's small-matrix kernels.
const PAIR_MIN_MACS: usize = 1 << 15;

/// Whether a product of `macs` multiply-accumulates splits in two between
/// the cores of a batch-1 pass (see [`PAIR_MIN_MACS`]); the panel products
/// of [`crate::kernels::panels`] split by the same rule.
pub(crate) fn splits_between_pair(macs: usize, par: Par) -> bool {
    macs >= PAIR_MIN_MACS && threads(par) > 1 && pair_active()
}

/// Column count up to which [`gemm_raw`] may compute through a column-major
/// scratch (see [`few_columns_through_scratch`]).
const SKINNY_N: usize = 16;

/// With faer's 256-bit kernels (24 rows by 4 columns for `f32`), the widest
/// few-column product that still goes through the scratch, and then only
/// with a transposed `lhs` (see [`few_columns_through_scratch`]).
const SCRATCH_MAX_N_256: usize = 8;

/// Whether a product of `n` columns (`2..=SKINNY_N`) goes through the
/// column-major scratch rather than straight to faer, whose row-major
/// destination makes it compute the transposed product (`lhs` becomes the
/// micro-kernel's broadcast operand, read in place, and the `n` columns its
/// vector rows).
///
/// With AVX-512 (96-row micro-kernel) the scratch always wins: the direct
/// product would run 96-row tiles over `n <= 16` rows. With 256-bit kernels
/// (24 rows) it wins only for a transposed `lhs` and few columns. A
/// row-major `lhs` in the scratch's orientation is packed by faer before
/// every call (a transposing copy of the whole weight matrix at batch 1),
/// which the direct orientation avoids (per-product timings in
/// docs/performance.md). Either way every element is the same
/// depth-ordered chain of fused multiply-adds in faer's main kernels, so
/// the choice changes no bit (`tests/api.rs`, `batch_size_never_changes_a_samples_bits*`).
fn few_columns_through_scratch(lhs_transposed: bool, n: usize) -> bool {
    avx512f() || (lhs_transposed && n <= SCRATCH_MAX_N_256)
}

/// Whether this machine has AVX-512F: faer then runs its 512-bit kernels,
/// and [`crate::kernels::direct`]'s kernels run.
pub(crate) fn avx512f() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// faer 0.24.4 (pinned) hands products of at most 16^3 multiply-accumulates
/// to its small-matrix kernels, whose sums depend on the orientation of the
/// destination; the few-columns path of [`gemm_raw`] reorients only larger
/// products, which go to faer's main kernels, whose sums do not. The one
/// exception is a single column, always computed as two (see `gemm_raw`).
/// Both checked bitwise by `tests/api.rs`,
/// `batch_size_never_changes_a_samples_bits*` (the first fails without the
/// size condition).
pub(crate) const FAER_NANO_MNK: usize = 16 * 16 * 16;

/// A row-major operand: `data` holds `rows x cols` (before transposition)
/// with `row_stride` elements between the starts of consecutive rows.
#[derive(Clone, Copy)]
pub(crate) struct Op<'a, T> {
    pub data: &'a [T],
    pub row_stride: usize,
    /// Use the transpose of the stored matrix.
    pub trans: bool,
    /// A packed copy of `op(stored)` for few-column products (a weight's;
    /// see [`crate::kernels::panels`]).
    pub panels: Option<&'a Panels<T>>,
}

impl<'a, T> Op<'a, T> {
    pub fn n(data: &'a [T], row_stride: usize) -> Self {
        Op {
            data,
            row_stride,
            trans: false,
            panels: None,
        }
    }
    pub fn t(data: &'a [T], row_stride: usize) -> Self {
        Op {
            data,
            row_stride,
            trans: true,
            panels: None,
        }
    }
    /// The same operand, with `panels` holding its packed copy (the
    /// caller keeps them for this operand alone).
    pub fn with_panels(self, panels: &'a Panels<T>) -> Self {
        Op {
            panels: Some(panels),
            ..self
        }
    }
}

impl<'a, T> Op<'a, T> {
    /// The operand without its first `h` rows (of `op(stored)`).
    fn rows_from(self, h: usize) -> Self {
        let off = if self.trans { h } else { h * self.row_stride };
        Op {
            data: &self.data[off..],
            panels: None,
            ..self
        }
    }
    /// The operand without its first `h` columns (of `op(stored)`).
    fn cols_from(self, h: usize) -> Self {
        let off = if self.trans { h * self.row_stride } else { h };
        Op {
            data: &self.data[off..],
            panels: None,
            ..self
        }
    }
}

fn view<T: Scalar>(op: Op<'_, T>, rows: usize, cols: usize) -> MatRef<'_, T> {
    if op.trans {
        MatRef::from_row_major_slice_with_stride(op.data, cols, rows, op.row_stride).transpose()
    } else {
        MatRef::from_row_major_slice_with_stride(op.data, rows, cols, op.row_stride)
    }
}

/// `dst[m x n] (+)= op(lhs)[m x k] * op(rhs)[k x n]`; `dst` row-major with
/// row stride `dst_rs`. Callers guarantee the slices are long enough (all
/// call sites check shapes before).
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm<T: Scalar>(
    dst: &mut [T],
    dst_rs: usize,
    m: usize,
    n: usize,
    k: usize,
    lhs: Op<'_, T>,
    rhs: Op<'_, T>,
    accumulate: bool,
    par: Par,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        (m - 1) * dst_rs + n <= dst.len() && (m == 1 || dst_rs >= n),
        "gemm destination of {} elements cannot hold {m} x {n} with row stride {dst_rs}",
        dst.len()
    );
    // SAFETY: `dst` is borrowed exclusively and holds the m x n matrix with
    // row stride dst_rs (asserted above).
    unsafe { gemm_raw(dst.as_mut_ptr(), dst_rs, m, n, k, lhs, rhs, accumulate, par) }
}

/// Small products do not pay for waking other threads.
fn serial_if_small(m: usize, n: usize, k: usize, par: Par) -> Par {
    if m * n * k < PAR_MIN_MACS {
        Par::Seq
    } else {
        par
    }
}

/// [`gemm`] into a destination given by a raw pointer, for
/// the per-chunk work of [`crate::layers`] where threads write disjoint
/// column ranges of one row-major matrix (which no `&mut [T]` can express
/// without overlapping slices).
///
/// # Safety
/// `dst` must be valid for reads and writes of the `m x n` matrix with row
/// stride `dst_rs` (elements `i * dst_rs + j`), and no other live reference
/// or thread may access those elements during the call.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_raw<T: Scalar>(
    dst: *mut T,
    dst_rs: usize,
    m: usize,
    n: usize,
    k: usize,
    lhs: Op<'_, T>,
    rhs: Op<'_, T>,
    accumulate: bool,
    par: Par,
) {
    if m == 0 || n == 0 {
        return;
    }
    if let Some(panels) = lhs.panels {
        // SAFETY: `product` has `gemm_raw`'s contract (`dst` valid and
        // exclusive for m x n with row stride dst_rs), which our caller upholds.
        let done = unsafe {
            crate::kernels::panels::product(
                dst,
                dst_rs,
                m,
                n,
                k,
                (lhs, panels),
                rhs,
                accumulate,
                par,
            )
        };
        if done {
            return;
        }
    }
    if k > 0 && splits_between_pair(m * n * k, par) {
        // Batch 1 on two cores: split the destination in two, along its
        // rows (each half reads half of `lhs`) when it has at least as many
        // rows as columns, else along its columns (half of `rhs`). Every
        // element's sum is computed by the same faer kernel in the same
        // order either way (the halves stay past `FAER_NANO_MNK`).
        let along_rows = m >= n;
        let len = if along_rows { m } else { n };
        if len >= 4 {
            let h = len / 2;
            // the second half: its destination offset, operands and shape
            let (offset, lhs2, rhs2, (m2, n2)) = if along_rows {
                (h * dst_rs, lhs.rows_from(h), rhs, (m - h, n))
            } else {
                (h, lhs, rhs.cols_from(h), (m, n - h))
            };
            let (m1, n1) = if along_rows { (h, n) } else { (m, h) };
            let sp = SyncPtr(dst);
            join2(
                // SAFETY: the first half is rows 0..m1, columns 0..n1 of the
                // caller's m x n destination at `dst`, disjoint from the second.
                || unsafe { gemm_raw(sp.at(0), dst_rs, m1, n1, k, lhs, rhs, accumulate, Par::Seq) },
                // SAFETY: `offset` (h rows or h columns in) lies inside the
                // caller's destination, and the m2 x n2 block from it is the
                // rest of it, disjoint from the first half.
                || unsafe {
                    gemm_raw(
                        sp.at(offset),
                        dst_rs,
                        m2,
                        n2,
                        k,
                        lhs2,
                        rhs2,
                        accumulate,
                        Par::Seq,
                    )
                },
            );
            return;
        }
    }
    if k > 0
        && (n == 1
            || (n <= SKINNY_N
                && m >= 2 * n
                && m * n * k > FAER_NANO_MNK
                && few_columns_through_scratch(lhs.trans, n)))
    {
        // Few columns (batch 1, 2x2 images): a row-major destination makes
        // faer run its micro-kernel (96 rows by 4 columns for f32 with
        // AVX-512) across the short dimension, mostly empty. Compute into a
        // column-major scratch instead and copy (where
        // `few_columns_through_scratch` says that is the faster way).
        //
        // A single column is computed as two equal columns: faer takes a
        // matrix-vector path for one column whose sums come out in another
        // order, so a sample decoded alone would differ in the last bits from
        // the same sample decoded in a batch. With two columns every batch
        // size goes through the same micro-kernel, whose sums run over the
        // depth in the same order whatever the orientation
        // (`batch_size_never_changes_a_samples_bits` in tests/api.rs).
        let cols = n.max(2);
        let rhs_len = if n == 1 { 2 * k } else { 0 };
        T::with_gemm_scratch(m * cols + rhs_len, |scratch| {
            let (tmp, rhs_copy) = scratch.split_at_mut(m * cols);
            let b = if n == 1 {
                let column = view(rhs, k, 1);
                for l in 0..k {
                    let v = column[(l, 0)];
                    rhs_copy[l] = v;
                    rhs_copy[k + l] = v;
                }
                MatRef::from_column_major_slice(&*rhs_copy, k, 2)
            } else {
                view(rhs, k, n)
            };
            let t = MatMut::from_column_major_slice_mut(tmp, m, cols);
            let ip = serial_if_small(m, cols, k, par);
            matmul(t, Accum::Replace, view(lhs, m, k), b, T::ONE, ip);
            for i in 0..m {
                // SAFETY: row i of the destination (n elements from
                // i * dst_rs) is valid and exclusively ours (caller's
                // guarantee).
                let row = unsafe { std::slice::from_raw_parts_mut(dst.add(i * dst_rs), n) };
                for (j, dv) in row.iter_mut().enumerate() {
                    let v = tmp[j * m + i];
                    if accumulate {
                        *dv += v;
                    } else {
                        *dv = v;
                    }
                }
            }
        });
        return;
    }
    let par = serial_if_small(m, n, k, par);
    // faer 0.24.4's `MatMut::from_row_major_slice_with_stride_mut` builds
    // the view with the strides swapped (column-major), which makes its GEMM
    // write out of bounds; the raw-parts constructor takes both strides.
    // SAFETY: the caller guarantees `dst` valid and exclusive for the m x n
    // matrix with row stride dst_rs, which is the view built here.
    let mut d = unsafe { MatMut::from_raw_parts_mut(dst, m, n, dst_rs as isize, 1) };
    if k == 0 {
        if !accumulate {
            d.fill(T::ZERO);
        }
        return;
    }
    let beta = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    matmul(d, beta, view(lhs, m, k), view(rhs, k, n), T::ONE, par);
}

#[cfg(test)]
mod tests {
    use super::*;
    /// Regression test for the faer 0.24.4 row-major strided destination bug
    /// (this shape wrote out of bounds through `from_row_major_slice_with_stride_mut`).
    #[test]
    fn row_major_destination() {
        let (m, n, k) = (32usize, 256usize, 64usize);
        let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 - 3.0).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 - 2.0).collect();
        let mut c = vec![0.0f32; m * n];
        for _ in 0..3 {
            gemm(
                &mut c,
                n,
                m,
                n,
                k,
                Op::n(&a, k),
                Op::n(&b, n),
                false,
                Par::Seq,
            );
        }
        for i in 0..m {
            for j in 0..n {
                let s: f32 = (0..k).map(|l| a[i * k + l] * b[l * n + j]).sum();
                assert_eq!(s, c[i * n + j]);
            }
        }
    }
}
