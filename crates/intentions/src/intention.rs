//! Flexible intentions and their dynamics (the paper's eq. system_dynamics).

use crate::error::{IntentionError, Result};
use aif_filtering::{ComponentResult, Dynamics};

/// A flexible intention: a target state `h(mu)` computed from the current
/// belief (Priorelli's flexible intentions). The dynamics it induces is
/// `f(mu) = gain (h(mu) - mu)`.
pub trait Intention: Send {
    /// Name used in reports.
    fn name(&self) -> &str;
    /// Writes `h(mu)` into `out` (`mu.len()` entries).
    fn target(&self, mu: &[f64], out: &mut [f64]);
}

/// A set of intentions with a common gain, per-intention precisions and one
/// active intention, implementing [`Dynamics`] on order 0 -> 1.
///
/// Each step, [`Dynamics::begin_step`] computes and freezes every target
/// `h_k(mu_b)` of every sample; within the step `f_k(mu) = gain (h_k - mu)`
/// with `h_k` held fixed, so `d f_k / d mu = -gain I` (MODEL.md section 5:
/// differentiating through `h` makes the camera target's slope of about
/// 48 deg per unit of `z0` a stiff term).
///
/// Precision rule: the active intention has precision `active_precision`
/// (its own diagonal), every other intention `inactive_precision` on every
/// entry (reference: 1e-10, i.e. switched off).
pub struct IntentionDynamics {
    dim: usize,
    gain: f64,
    intentions: Vec<Box<dyn Intention>>,
    active_precision: Vec<f64>,
    inactive_precision: Vec<f64>,
    active: usize,
    frozen: Vec<f64>,
    frozen_batch: usize,
}

impl IntentionDynamics {
    /// Intentions over a `dim`-entry state with the given gain and active
    /// precision; the first intention is active.
    pub fn new(
        dim: usize,
        gain: f64,
        active_precision: Vec<f64>,
        inactive_precision: f64,
    ) -> Result<Self> {
        if !(gain.is_finite() && gain >= 0.0) {
            return Err(IntentionError::InvalidParameter {
                name: "gain".into(),
                reason: format!("must be finite and >= 0, got {gain}"),
            });
        }
        if active_precision.len() != dim {
            return Err(IntentionError::DimensionMismatch {
                what: "active intention precision".into(),
                expected: dim,
                found: active_precision.len(),
            });
        }
        for (name, v) in active_precision
            .iter()
            .map(|v| ("active intention precision", *v))
            .chain([("inactive intention precision", inactive_precision)])
        {
            if !(v.is_finite() && v > 0.0) {
                return Err(IntentionError::InvalidParameter {
                    name: name.into(),
                    reason: format!("must be finite and > 0, got {v}"),
                });
            }
        }
        Ok(Self {
            dim,
            gain,
            intentions: Vec::new(),
            active_precision,
            inactive_precision: vec![inactive_precision; dim],
            active: 0,
            frozen: Vec::new(),
            frozen_batch: 0,
        })
    }

    /// Adds an intention.
    pub fn with(mut self, intention: Box<dyn Intention>) -> Self {
        self.intentions.push(intention);
        self
    }

    /// Selects the active intention.
    pub fn set_active(&mut self, index: usize) -> Result<()> {
        if index >= self.intentions.len() {
            return Err(IntentionError::InvalidParameter {
                name: "active intention".into(),
                reason: format!(
                    "index {index}, but there are {} intentions",
                    self.intentions.len()
                ),
            });
        }
        self.active = index;
        Ok(())
    }

    /// The active intention's index.
    pub fn active(&self) -> usize {
        self.active
    }

    /// The gain.
    pub fn gain(&self) -> f64 {
        self.gain
    }

    /// The intentions.
    pub fn intentions(&self) -> &[Box<dyn Intention>] {
        &self.intentions
    }

    /// The target of intention `term` frozen for sample `sample`.
    pub fn frozen_target(&self, term: usize, sample: usize) -> Result<&[f64]> {
        if sample >= self.frozen_batch {
            return Err(IntentionError::NotFrozen {
                frozen: self.frozen_batch,
                sample,
            });
        }
        let start = (sample * self.intentions.len() + term) * self.dim;
        Ok(&self.frozen[start..start + self.dim])
    }
}

impl Dynamics for IntentionDynamics {
    fn dim(&self) -> usize {
        self.dim
    }
    fn terms(&self) -> usize {
        self.intentions.len()
    }
    fn begin_step(&mut self, beliefs: &[f64], orders: usize, batch: usize) -> ComponentResult {
        let (n, k) = (self.dim, self.intentions.len());
        if beliefs.len() != batch * orders * n {
            return Err(Box::new(IntentionError::DimensionMismatch {
                what: "beliefs given to begin_step".into(),
                expected: batch * orders * n,
                found: beliefs.len(),
            }));
        }
        self.frozen.clear();
        self.frozen.resize(batch * k * n, 0.0);
        for b in 0..batch {
            let mu = &beliefs[b * orders * n..b * orders * n + n];
            for (t, intention) in self.intentions.iter().enumerate() {
                let start = (b * k + t) * n;
                intention.target(mu, &mut self.frozen[start..start + n]);
            }
        }
        self.frozen_batch = batch;
        Ok(())
    }
    fn precision(&self, term: usize) -> &[f64] {
        if term == self.active {
            &self.active_precision
        } else {
            &self.inactive_precision
        }
    }
    fn flow(&self, term: usize, sample: usize, mu: &[f64], out: &mut [f64]) -> ComponentResult {
        let h = self.frozen_target(term, sample)?;
        for ((o, h), m) in out.iter_mut().zip(h).zip(mu) {
            *o = self.gain * (h - m);
        }
        Ok(())
    }
    fn flow_vjp(
        &self,
        _term: usize,
        _sample: usize,
        _mu: &[f64],
        v: &[f64],
        out: &mut [f64],
    ) -> ComponentResult {
        for (o, v) in out.iter_mut().zip(v) {
            *o = -self.gain * v;
        }
        Ok(())
    }
}
