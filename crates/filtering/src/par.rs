//! Explicit parallelism of the per-sample work of a step (faer's `Par`
//! style: a value passed in, no global setting).

use std::num::NonZeroUsize;
use std::ops::Range;

/// How many tasks the per-sample work of a batch is split into.
///
/// Samples are independent and every reduction runs in a fixed order within
/// a sample, so results are bit-identical whatever the parallelism (and
/// whatever other samples share the batch).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Par {
    /// On the calling thread.
    #[default]
    Seq,
    /// Split into this many contiguous ranges of samples, run on the current
    /// rayon thread pool (the global pool, or the one installed with
    /// `ThreadPool::install`).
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

    /// Number of tasks (1 for [`Par::Seq`]).
    pub fn degree(&self) -> usize {
        match self {
            Par::Seq => 1,
            Par::Rayon(n) => n.get(),
        }
    }

    /// Samples per task for a batch: the batch split into at most
    /// [`degree`](Self::degree) contiguous ranges of (nearly) equal size.
    pub fn chunk(&self, batch: usize) -> usize {
        batch.div_ceil(self.degree().max(1)).max(1)
    }

    /// The sample ranges of the tasks for a batch.
    pub fn ranges(&self, batch: usize) -> impl Iterator<Item = Range<usize>> {
        let chunk = self.chunk(batch);
        (0..batch.div_ceil(chunk)).map(move |t| t * chunk..((t + 1) * chunk).min(batch))
    }
}
