//! The identity sensory channel: predicts selected entries of the belief.
//! The model's cue and proprioceptive channels are of this kind.

use crate::error::{FilteringError, Result};
use crate::traits::{ComponentResult, SensoryChannel};

/// `g(mu) = (mu[i_0], mu[i_1], ...)`.
#[derive(Debug, Clone)]
pub struct IdentityChannel {
    belief_dim: usize,
    indices: Vec<usize>,
}

impl IdentityChannel {
    /// Reads `indices` of a `belief_dim`-entry belief.
    pub fn new(belief_dim: usize, indices: Vec<usize>) -> Result<Self> {
        if let Some(&i) = indices.iter().find(|&&i| i >= belief_dim) {
            return Err(FilteringError::InvalidParameter {
                name: "identity channel index".into(),
                reason: format!("index {i} out of range for a belief of {belief_dim} entries"),
            });
        }
        if indices.is_empty() {
            return Err(FilteringError::InvalidParameter {
                name: "identity channel index".into(),
                reason: "a channel must read at least one entry".into(),
            });
        }
        Ok(Self {
            belief_dim,
            indices,
        })
    }

    /// The belief entries read.
    pub fn indices(&self) -> &[usize] {
        &self.indices
    }
}

impl SensoryChannel for IdentityChannel {
    fn belief_dim(&self) -> usize {
        self.belief_dim
    }
    fn cells(&self) -> usize {
        self.indices.len()
    }
    fn predict(&mut self, beliefs: &[f64], batch: usize, out: &mut [f64]) -> ComponentResult {
        let (n, l) = (self.belief_dim, self.indices.len());
        for b in 0..batch {
            for (k, &i) in self.indices.iter().enumerate() {
                out[b * l + k] = beliefs[b * n + i];
            }
        }
        Ok(())
    }
    fn vjp(
        &mut self,
        _beliefs: &[f64],
        upstream: &[f64],
        batch: usize,
        out: &mut [f64],
    ) -> ComponentResult {
        let (n, l) = (self.belief_dim, self.indices.len());
        out.iter_mut().for_each(|v| *v = 0.0);
        for b in 0..batch {
            for (k, &i) in self.indices.iter().enumerate() {
                out[b * n + i] += upstream[b * l + k];
            }
        }
        Ok(())
    }
}
