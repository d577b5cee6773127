//! Beliefs in generalized coordinates of motion and the shift operator `D`.
//!
//! A generalized belief `mu~ = (mu, mu', mu'', ...)` stacks `orders` temporal
//! orders of a `dim`-element state (SPM's DEM convention: order `d` is the
//! `d`-th temporal derivative). [`Beliefs`] holds a *batch* of independent
//! generalized beliefs (one per simulated agent or trial) in one flat buffer,
//! laid out sample-major, then order, then entry:
//! `values[(sample * orders + order) * dim + entry]`.

use crate::error::{check_finite, check_len, FilteringError, Result};
use serde::{Deserialize, Serialize};

/// A batch of generalized beliefs (`batch` samples x `orders` x `dim`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Beliefs {
    batch: usize,
    orders: usize,
    dim: usize,
    values: Vec<f64>,
}

impl Beliefs {
    /// All-zero beliefs. `orders` must be at least 1 and `dim` at least 1.
    pub fn zeros(batch: usize, orders: usize, dim: usize) -> Result<Self> {
        if orders == 0 || dim == 0 {
            return Err(FilteringError::InvalidParameter {
                name: "orders/dim".into(),
                reason: format!("need at least one order and one entry (got {orders} x {dim})"),
            });
        }
        Ok(Self {
            batch,
            orders,
            dim,
            values: vec![0.0; batch * orders * dim],
        })
    }

    /// Builds a batch from a flat buffer in the layout of the module docs.
    pub fn from_flat(batch: usize, orders: usize, dim: usize, values: Vec<f64>) -> Result<Self> {
        let mut beliefs = Self::zeros(0, orders, dim)?;
        check_len("beliefs", batch * orders * dim, values.len())?;
        check_finite("beliefs", &values)?;
        beliefs.batch = batch;
        beliefs.values = values;
        Ok(beliefs)
    }

    /// Builds a one-sample belief from its orders, lowest first.
    pub fn single(orders: &[&[f64]]) -> Result<Self> {
        let dim = orders.first().map_or(0, |o| o.len());
        let mut beliefs = Self::zeros(1, orders.len(), dim)?;
        for (d, values) in orders.iter().enumerate() {
            check_len("belief order", dim, values.len())?;
            beliefs.order_mut(0, d).copy_from_slice(values);
        }
        check_finite("beliefs", &beliefs.values)?;
        Ok(beliefs)
    }

    /// Number of samples.
    pub fn batch(&self) -> usize {
        self.batch
    }
    /// Number of temporal orders.
    pub fn orders(&self) -> usize {
        self.orders
    }
    /// Entries per order.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Entries per sample (`orders * dim`).
    pub fn sample_len(&self) -> usize {
        self.orders * self.dim
    }
    /// The flat buffer.
    pub fn as_slice(&self) -> &[f64] {
        &self.values
    }
    /// The flat buffer, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.values
    }
    /// All orders of one sample (`orders * dim` values).
    pub fn sample(&self, sample: usize) -> &[f64] {
        let n = self.sample_len();
        &self.values[sample * n..(sample + 1) * n]
    }
    /// All orders of one sample, mutable.
    pub fn sample_mut(&mut self, sample: usize) -> &mut [f64] {
        let n = self.sample_len();
        &mut self.values[sample * n..(sample + 1) * n]
    }
    /// Order `order` of sample `sample`.
    pub fn order(&self, sample: usize, order: usize) -> &[f64] {
        let start = (sample * self.orders + order) * self.dim;
        &self.values[start..start + self.dim]
    }
    /// Order `order` of sample `sample`, mutable.
    pub fn order_mut(&mut self, sample: usize, order: usize) -> &mut [f64] {
        let start = (sample * self.orders + order) * self.dim;
        &mut self.values[start..start + self.dim]
    }

    /// Copies order `order` of every sample into `out` (`batch * dim`, sample-major).
    pub fn gather_order(&self, order: usize, out: &mut [f64]) -> Result<()> {
        check_len("gathered order", self.batch * self.dim, out.len())?;
        for b in 0..self.batch {
            out[b * self.dim..(b + 1) * self.dim].copy_from_slice(self.order(b, order));
        }
        Ok(())
    }

    /// Keeps only the samples whose `keep` flag is true, in order (used when
    /// finished trials drop out of a lockstep batch).
    pub fn retain(&mut self, keep: &[bool]) -> Result<()> {
        check_len("retain mask", self.batch, keep.len())?;
        let n = self.sample_len();
        let mut write = 0;
        for (read, &k) in keep.iter().enumerate() {
            if k {
                if write != read {
                    self.values.copy_within(read * n..(read + 1) * n, write * n);
                }
                write += 1;
            }
        }
        self.values.truncate(write * n);
        self.batch = write;
        Ok(())
    }

    /// Appends a copy of each sample in `sources` (indices into the batch as
    /// it is before the call), in that order: sample `batch + k` becomes a
    /// copy of sample `sources[k]`. Used to fork a trial whose history is
    /// shared by several others (the lockstep runner).
    pub fn append_copies(&mut self, sources: &[usize]) -> Result<()> {
        let n = self.sample_len();
        if let Some(&bad) = sources.iter().find(|&&s| s >= self.batch) {
            return Err(FilteringError::InvalidParameter {
                name: "append_copies".into(),
                reason: format!("sample {bad} out of a batch of {}", self.batch),
            });
        }
        self.values.reserve(sources.len() * n);
        for &s in sources {
            self.values.extend_from_within(s * n..(s + 1) * n);
        }
        self.batch += sources.len();
        Ok(())
    }
}

/// The shift operator `D`: `D (mu, mu', ..., mu^[n-1]) = (mu', mu'', ..., mu^[n-1], 0)`,
/// applied to one sample's `orders * dim` values.
///
/// ```
/// let mu = [1.0, 2.0, /* order 1 */ 3.0, 4.0];
/// let mut out = [0.0; 4];
/// aif_filtering::shift(&mu, 2, &mut out);
/// assert_eq!(out, [3.0, 4.0, 0.0, 0.0]);
/// ```
pub fn shift(sample: &[f64], orders: usize, out: &mut [f64]) {
    let dim = sample.len() / orders.max(1);
    let n = dim * orders.saturating_sub(1);
    out[..n].copy_from_slice(&sample[dim..dim + n]);
    out[n..].iter_mut().for_each(|v| *v = 0.0);
}
