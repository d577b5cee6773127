//! Explicit parallelism of the per-sample work of a step (faer's `Par`
//! style: a value passed in, no global setting).

use std::num::NonZeroUsize;
use std::ops::Range;

/// How the per-sample work of a batch is split over threads.
///
/// Samples are independent and every reduction runs in a fixed order within
/// a sample, so results are bit-identical whatever the parallelism (and
/// whatever other samples share the batch).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Par {
    /// On the calling thread.
    #[default]
    Seq,
    /// For this many threads: contiguous ranges of samples (see
    /// [`chunk`](Par::chunk)) run on the current rayon thread pool (the
    /// global pool, or the one installed with `ThreadPool::install`).
    Rayon(NonZeroUsize),
}

impl Par {
    /// `n` tasks on rayon; `n = 0` means one per thread of the current
    /// rayon pool (`rayon::current_num_threads()`).
    pub fn rayon(n: usize) -> Self {
        let n = if n == 0 {
            rayon::current_num_threads()
        } else {
            n
        };
        match NonZeroUsize::new(n) {
            Some(n) if n.get() > 1 => Par::Rayon(n),
            _ => Par::Seq,
        }
    }

    /// Number of threads (1 for [`Par::Seq`]).
    pub fn degree(&self) -> usize {
        match self {
            Par::Seq => 1,
            Par::Rayon(n) => n.get(),
        }
    }

    /// Samples per task for a batch: the batch split into contiguous ranges
    /// of (nearly) equal size, one for [`Par::Seq`] and four per thread for
    /// [`Par::Rayon`] (so that a thread slowed by other load does not hold
    /// the others up; results do not depend on the split).
    pub fn chunk(&self, batch: usize) -> usize {
        let tasks = match self {
            Par::Seq => 1,
            Par::Rayon(n) => 4 * n.get(),
        };
        batch.div_ceil(tasks).max(1)
    }

    /// The sample ranges of the tasks for a batch.
    pub fn ranges(&self, batch: usize) -> impl Iterator<Item = Range<usize>> {
        let chunk = self.chunk(batch);
        (0..batch.div_ceil(chunk)).map(move |t| t * chunk..((t + 1) * chunk).min(batch))
    }
}
