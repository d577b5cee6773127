//! Explicit data parallelism for the element-wise parts (norms, im2col),
//! driven by the same `Par` value as the GEMMs. No global state beyond
//! rayon's thread pool, which faer's `Par::Rayon` also uses.

use faer::Par;

/// A raw pointer that may be shared across the tasks of one parallel loop,
/// each of which touches a disjoint part of the buffer.
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr<T>(pub *mut T);
// SAFETY: users only create disjoint sub-slices from it inside one
// parallel loop while the owning `&mut [T]` is borrowed for that loop.
unsafe impl<T: Send> Send for SyncPtr<T> {}
unsafe impl<T: Send> Sync for SyncPtr<T> {}

impl<T> SyncPtr<T> {
    /// The pointer `off` elements in (a method, so that closures capture
    /// the whole `SyncPtr` rather than its raw field).
    ///
    /// # Safety
    /// `off` must lie within the buffer (or one past its end).
    #[inline]
    pub unsafe fn at(self, off: usize) -> *mut T {
        // SAFETY: guaranteed by the caller.
        unsafe { self.0.add(off) }
    }

    /// # Safety
    /// `off + len` must lie within the buffer, and no other live slice may
    /// overlap `[off, off + len)`.
    #[inline]
    pub unsafe fn slice<'a>(self, off: usize, len: usize) -> &'a mut [T] {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(off), len) }
    }
}

/// Number of threads `par` asks for.
pub(crate) fn threads(par: Par) -> usize {
    match par {
        Par::Seq => 1,
        Par::Rayon(n) => n.get(),
    }
}

/// Runs `f(i)` for `i in 0..n`, in parallel when `par` has several threads
/// and `work` (a rough element count, at least 2^17, so that the
/// element-wise passes of a batch-1 decoder, up to 2^15 values, stay on one
/// core; measured together with `gemm`'s `PAR_MIN_MACS`) makes it worthwhile.
pub(crate) fn for_each(par: Par, n: usize, work: usize, f: impl Fn(usize) + Sync + Send) {
    let t = threads(par);
    if t <= 1 || n <= 1 || work < 1 << 17 {
        (0..n).for_each(f);
    } else {
        use rayon::prelude::*;
        let min_len = n.div_ceil(4 * t).max(1);
        (0..n).into_par_iter().with_min_len(min_len).for_each(f);
    }
}

/// Runs `f(n0, nc, shared, scratch, inner_par)` on consecutive chunks of
/// at most `cn` samples covering `0..n`, where `shared = &buf[..base]`
/// (filled by the caller) and `scratch` is `scratch_len` elements of
/// `buf` after it.
///
/// With several threads in `par` and at least two samples, the chunks
/// (made small enough that every thread gets some) are shared out
/// dynamically between `threads(par)` tasks, each with its own scratch,
/// and `f` gets `Par::Seq`: a chunk's GEMM and its im2col/col2im then run
/// on one core, in that core's cache, with no synchronisation inside.
/// Otherwise the chunks run in order on the calling thread with
/// `inner_par = par`. `f` must only write data owned by its chunk, so that
/// its result does not depend on which thread runs it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn for_sample_chunks<T: Copy + Send + Sync>(
    par: Par,
    n: usize,
    cn: usize,
    base: usize,
    scratch_len: usize,
    buf: &mut Vec<T>,
    zero: T,
    f: impl Fn(usize, usize, &[T], &mut [T], Par) + Sync,
) {
    let t = threads(par);
    let cn = cn.clamp(1, n.max(1));
    let scratch_len = scratch_len.max(1);
    if t <= 1 || n < 2 {
        if buf.len() < base + scratch_len {
            buf.resize(base + scratch_len, zero);
        }
        let (shared, rest) = buf.split_at_mut(base);
        let mut n0 = 0;
        while n0 < n {
            let nc = cn.min(n - n0);
            f(n0, nc, shared, &mut rest[..scratch_len], par);
            n0 += nc;
        }
        return;
    }
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let cn = cn.min(n.div_ceil(t));
    let chunks = n.div_ceil(cn);
    let tasks = t.min(chunks);
    if buf.len() < base + tasks * scratch_len {
        buf.resize(base + tasks * scratch_len, zero);
    }
    let (shared, rest) = buf.split_at_mut(base);
    let shared = &*shared;
    let next = AtomicUsize::new(0);
    rest[..tasks * scratch_len]
        .par_chunks_mut(scratch_len)
        .for_each(|part| loop {
            let c = next.fetch_add(1, Ordering::Relaxed);
            if c >= chunks {
                break;
            }
            let n0 = c * cn;
            f(n0, cn.min(n - n0), shared, part, Par::Seq);
        });
}
