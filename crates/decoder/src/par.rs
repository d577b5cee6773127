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
/// and `work` (a rough element count) makes it worthwhile.
pub(crate) fn for_each(par: Par, n: usize, work: usize, f: impl Fn(usize) + Sync + Send) {
    let t = threads(par);
    if t <= 1 || n <= 1 || work < 1 << 15 {
        (0..n).for_each(f);
    } else {
        use rayon::prelude::*;
        let min_len = n.div_ceil(4 * t).max(1);
        (0..n).into_par_iter().with_min_len(min_len).for_each(f);
    }
}
