//! Explicit data parallelism for the element-wise parts (norms, im2col),
//! driven by the same `Par` value as the GEMMs. No global state beyond
//! rayon's thread pool, which faer's `Par::Rayon` also uses.

use faer::Par;

/// A raw pointer that may be shared across the tasks of one parallel loop,
/// each of which touches a disjoint part of the buffer.
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr<T>(pub *mut T);
// SAFETY: a `SyncPtr` only stands in for a `&mut [T]` borrowed for one
// parallel loop, and every dereference goes through the unsafe `at`/`slice`,
// whose callers must keep each task to a disjoint part; moving that access
// to another thread is sound as `T: Send`.
unsafe impl<T: Send> Send for SyncPtr<T> {}
// SAFETY: shared `&SyncPtr` gives no access by itself (copying the pointer
// is all it allows); the unsafe `at`/`slice` carry the disjointness
// obligation, so tasks of one loop may share it for `T: Send`.
unsafe impl<T: Send> Sync for SyncPtr<T> {}

impl<T> SyncPtr<T> {
    /// The pointer `off` elements in (a method, so that closures capture
    /// the whole `SyncPtr` rather than its raw field).
    ///
    /// # Safety
    /// `off` must lie within the buffer (or one past its end).
    #[inline]
    pub unsafe fn at(self, off: usize) -> *mut T {
        // SAFETY: the caller guarantees `off` within the buffer (or one past
        // its end), which is `add`'s requirement.
        unsafe { self.0.add(off) }
    }

    /// # Safety
    /// `off + len` must lie within the buffer, and no other live slice may
    /// overlap `[off, off + len)`.
    #[inline]
    pub unsafe fn slice<'a>(self, off: usize, len: usize) -> &'a mut [T] {
        // SAFETY: the caller guarantees `[off, off + len)` inside the live
        // buffer and overlapped by no other live slice during 'a.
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

/// Element-wise loops of at least this many values split in two inside a
/// [`PairHelper::scope`] (2^11: the helper takes a half in well under a
/// microsecond, so only loops of a microsecond or so stay whole).
const PAIR_MIN_WORK: usize = 1 << 11;

/// Runs `f(i)` for `i in 0..n`: in two halves on two cores inside a
/// [`PairHelper::scope`]; otherwise in parallel when `par` has several
/// threads and `work` (a rough element count, at least 2^17, so that the
/// element-wise passes of a batch-1 decoder, up to 2^15 values, stay on one
/// core; measured together with `gemm`'s `PAR_MIN_MACS`) makes it worthwhile.
pub(crate) fn for_each(par: Par, n: usize, work: usize, f: impl Fn(usize) + Sync + Send) {
    let t = threads(par);
    if t > 1 && n > 1 && work >= PAIR_MIN_WORK && pair::active() {
        let h = n / 2;
        join2(|| (0..h).for_each(&f), || (h..n).for_each(&f));
    } else if t <= 1 || n <= 1 || work < 1 << 17 {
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

/// A second core for batch-1 passes.
///
/// At batch 1 there is no second sample to give the other core, and rayon
/// (which faer's parallel GEMM also uses) puts idle workers to sleep within
/// microseconds, so that every one of a pass's ~80 short products and
/// element-wise loops paid a wake-up and the pass got slower on two threads
/// than on one. A [`PairHelper`] (owned by a decoder workspace) is instead a
/// thread that spins while passes run and parks after a short idle time;
/// [`join2`] posts one half of a split product or loop to it and, if it has
/// not picked the half up by the time the caller is done with its own half,
/// runs it on the caller (so a parked or descheduled helper never costs a
/// wait).
///
/// The split never changes a result: every call site computes disjoint
/// outputs whose values do not depend on which half (or thread) computes
/// them.
mod pair {
    use std::any::Any;
    use std::cell::Cell;
    use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::{Arc, Mutex, OnceLock};
    use std::time::{Duration, Instant};

    type Job = dyn Fn() + Sync;
    type Payload = Box<dyn Any + Send>;

    /// How long the helper spins for the next job before it parks.
    const SPIN: Duration = Duration::from_micros(200);

    pub(super) struct Shared {
        /// Number of jobs posted.
        posted: AtomicUsize,
        /// Number of jobs claimed (by the helper or, when it was late, by
        /// the caller); job `s` is claimed by moving this from `s - 1` to `s`.
        claimed: AtomicUsize,
        /// Number of jobs the helper has finished.
        done: AtomicUsize,
        parked: AtomicBool,
        stop: AtomicBool,
        /// The posted job: written by the caller before it bumps `posted`,
        /// read by whoever claims it; the caller does not return before the
        /// job has run.
        job: Mutex<Option<&'static Job>>,
        panic: Mutex<Option<Payload>>,
        /// The helper thread (to unpark it).
        me: OnceLock<std::thread::Thread>,
    }

    thread_local! {
        /// The helper of the pass running on this thread, if any.
        static CURRENT: Cell<Option<&'static Shared>> = const { Cell::new(None) };
    }

    /// The helper thread of one workspace; stopped and joined on drop.
    pub(crate) struct PairHelper {
        shared: Arc<Shared>,
        thread: Option<std::thread::JoinHandle<()>>,
    }

    impl PairHelper {
        /// Starts the helper thread (`None` if the system refuses a thread:
        /// the passes then run on one core).
        pub(crate) fn start() -> Option<Self> {
            let shared = Arc::new(Shared {
                posted: AtomicUsize::new(0),
                claimed: AtomicUsize::new(0),
                done: AtomicUsize::new(0),
                parked: AtomicBool::new(false),
                stop: AtomicBool::new(false),
                job: Mutex::new(None),
                panic: Mutex::new(None),
                me: OnceLock::new(),
            });
            let theirs = Arc::clone(&shared);
            let thread = std::thread::Builder::new()
                .name("aif-decoder-pair".into())
                .spawn(move || theirs.serve())
                .ok()?;
            Some(PairHelper {
                shared,
                thread: Some(thread),
            })
        }

        /// Runs `f` with this helper serving [`join`] calls on this thread.
        pub(crate) fn scope<R>(&self, f: impl FnOnce() -> R) -> R {
            struct Reset(Option<&'static Shared>);
            impl Drop for Reset {
                fn drop(&mut self) {
                    CURRENT.with(|c| c.set(self.0));
                }
            }
            // SAFETY: the 'static reference lives only in this thread's
            // `CURRENT`, which `Reset` restores when this call ends (also on
            // unwind), while `self` and its `Arc<Shared>` stay borrowed.
            let shared: &'static Shared =
                unsafe { std::mem::transmute::<&Shared, &'static Shared>(&self.shared) };
            let _reset = Reset(CURRENT.with(|c| c.replace(Some(shared))));
            f()
        }
    }

    impl Drop for PairHelper {
        fn drop(&mut self) {
            self.shared.stop.store(true, Ordering::SeqCst);
            if let Some(t) = self.thread.take() {
                t.thread().unpark();
                let _ = t.join();
            }
        }
    }

    impl Shared {
        fn serve(&self) {
            let _ = self.me.set(std::thread::current());
            let mut seen = 0;
            let mut idle_since = Instant::now();
            let mut spins = 0u32;
            loop {
                let s = self.posted.load(Ordering::Acquire);
                if s != seen {
                    seen = s;
                    if self
                        .claimed
                        .compare_exchange(s - 1, s, Ordering::AcqRel, Ordering::Acquire)
                        .is_ok()
                    {
                        let job = self.job.lock().map(|j| *j).unwrap_or(None);
                        if let Some(job) = job {
                            if let Err(p) = catch_unwind(AssertUnwindSafe(job)) {
                                if let Ok(mut slot) = self.panic.lock() {
                                    *slot = Some(p);
                                }
                            }
                        }
                        self.done.store(s, Ordering::Release);
                    }
                    idle_since = Instant::now();
                    continue;
                }
                if self.stop.load(Ordering::Acquire) {
                    return;
                }
                spins = spins.wrapping_add(1);
                if !spins.is_multiple_of(256) {
                    std::hint::spin_loop();
                } else if idle_since.elapsed() < SPIN {
                    // let another thread in if the cores are oversubscribed
                    std::thread::yield_now();
                } else {
                    self.parked.store(true, Ordering::SeqCst);
                    if self.posted.load(Ordering::SeqCst) == seen
                        && !self.stop.load(Ordering::SeqCst)
                    {
                        std::thread::park();
                    }
                    self.parked.store(false, Ordering::SeqCst);
                    idle_since = Instant::now();
                }
            }
        }

        /// Runs `a` here and `b` on the helper (or here, if the helper is
        /// late); returns when both are done.
        fn run<'a>(&self, a: impl FnOnce(), b: &'a (dyn Fn() + Sync + 'a)) {
            // SAFETY: the job is run only by whoever claims post `s`, and this
            // function does not return (panics of `a`, `b` are caught) before
            // running it itself or seeing `done == s`, so `b` outlives every use.
            let job: &'static Job =
                unsafe { std::mem::transmute::<&'a (dyn Fn() + Sync + 'a), &'static Job>(b) };
            match self.job.lock() {
                Ok(mut slot) => *slot = Some(job),
                Err(_) => {
                    a();
                    b();
                    return;
                }
            }
            let s = self.posted.load(Ordering::Relaxed) + 1;
            self.posted.store(s, Ordering::SeqCst);
            if self.parked.load(Ordering::SeqCst) {
                if let Some(t) = self.me.get() {
                    t.unpark();
                }
            }
            let mine = catch_unwind(AssertUnwindSafe(a));
            let late = self
                .claimed
                .compare_exchange(s - 1, s, Ordering::AcqRel, Ordering::Acquire)
                .is_ok();
            let theirs = if late {
                catch_unwind(AssertUnwindSafe(b)).err()
            } else {
                let mut spins = 0u32;
                while self.done.load(Ordering::Acquire) != s {
                    spins = spins.wrapping_add(1);
                    if spins.is_multiple_of(256) {
                        std::thread::yield_now();
                    } else {
                        std::hint::spin_loop();
                    }
                }
                self.panic.lock().ok().and_then(|mut p| p.take())
            };
            if let Ok(mut slot) = self.job.lock() {
                *slot = None;
            }
            if let Err(p) = mine {
                resume_unwind(p);
            }
            if let Some(p) = theirs {
                resume_unwind(p);
            }
        }
    }

    pub(super) fn active() -> bool {
        CURRENT.with(|c| c.get()).is_some()
    }

    pub(super) fn join(a: impl FnOnce(), b: impl Fn() + Sync) {
        match CURRENT.with(|c| c.get()) {
            #[cfg(feature = "bench-internals")]
            Some(h) => match super::join_mode() {
                super::JoinMode::Helper => h.run(a, &b),
                super::JoinMode::RayonScope => rayon::in_place_scope(|s| {
                    let b = &b;
                    s.spawn(move |_| b());
                    a();
                }),
                super::JoinMode::ThreadScope => std::thread::scope(|s| {
                    let b = &b;
                    s.spawn(b);
                    a();
                }),
            },
            #[cfg(not(feature = "bench-internals"))]
            Some(h) => h.run(a, &b),
            None => {
                a();
                b();
            }
        }
    }
}

pub(crate) use pair::PairHelper;

/// What runs the second half of a batch-1 pass's split products and loops
/// (the decoder's `join2` inside a `PairHelper` scope): for the benchmark
/// that weighs the helper against the scoped threads of rayon and of `std`
/// (`bench::pair_join_report`), which sets it.
#[cfg(feature = "bench-internals")]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JoinMode {
    /// The spinning `PairHelper` thread (what the decoder uses).
    Helper,
    /// A task spawned into rayon's pool (`rayon::in_place_scope`).
    RayonScope,
    /// A thread spawned for the half (`std::thread::scope`).
    ThreadScope,
}

#[cfg(feature = "bench-internals")]
static JOIN_MODE: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Sets how the split halves of batch-1 passes run, for the whole process.
#[cfg(feature = "bench-internals")]
pub fn set_join_mode(mode: JoinMode) {
    JOIN_MODE.store(mode as u8, std::sync::atomic::Ordering::Relaxed);
}

/// The mode [`set_join_mode`] set last ([`JoinMode::Helper`] until then).
#[cfg(feature = "bench-internals")]
fn join_mode() -> JoinMode {
    match JOIN_MODE.load(std::sync::atomic::Ordering::Relaxed) {
        1 => JoinMode::RayonScope,
        2 => JoinMode::ThreadScope,
        _ => JoinMode::Helper,
    }
}

/// Whether a batch-1 pass with a [`PairHelper`] is running on this thread
/// (the GEMMs then split in two and the norms use at least two blocks).
pub(crate) fn pair_active() -> bool {
    pair::active()
}

/// Runs `a` and `b`: on two cores inside a [`PairHelper::scope`], else one
/// after the other.
pub(crate) fn join2(a: impl FnOnce(), b: impl Fn() + Sync) {
    pair::join(a, b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::panic::{catch_unwind, AssertUnwindSafe};
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Every half runs exactly once, whoever runs it (the helper, or the
    /// caller when the helper is late or parked: the pauses let it park).
    #[test]
    fn join2_runs_each_half_once() {
        let helper = PairHelper::start().expect("a thread");
        let (a, b) = (AtomicUsize::new(0), AtomicUsize::new(0));
        helper.scope(|| {
            assert!(pair_active());
            for i in 0..2000 {
                join2(
                    || {
                        a.fetch_add(1, Ordering::Relaxed);
                    },
                    || {
                        b.fetch_add(1, Ordering::Relaxed);
                    },
                );
                if i % 500 == 0 {
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
            }
        });
        assert!(!pair_active());
        assert_eq!(a.load(Ordering::Relaxed), 2000);
        assert_eq!(b.load(Ordering::Relaxed), 2000);
    }

    /// A panic in either half reaches the caller after both halves ended,
    /// and the helper serves the next pass.
    #[test]
    fn join2_propagates_panics_and_keeps_serving() {
        let helper = PairHelper::start().expect("a thread");
        for which in [0, 1] {
            let r = catch_unwind(AssertUnwindSafe(|| {
                helper.scope(|| {
                    join2(
                        || assert!(which != 0, "first half"),
                        || assert!(which != 1, "second half"),
                    )
                })
            }));
            assert!(r.is_err(), "the panic of half {which} was lost");
            assert!(!pair_active(), "the scope outlived its panic");
        }
        let sum = AtomicUsize::new(0);
        helper.scope(|| {
            for_each(Par::rayon(2), 64, 1 << 12, |i| {
                sum.fetch_add(i, Ordering::Relaxed);
            })
        });
        assert_eq!(sum.load(Ordering::Relaxed), 64 * 63 / 2);
    }
}
