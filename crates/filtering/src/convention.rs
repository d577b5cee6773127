//! The two conventions of the model (MODEL.md section 9) as values, and the
//! update rules they configure in this layer.

use crate::error::{FilteringError, Result};
use serde::{Deserialize, Serialize};

/// Which gradients the model follows.
///
/// * `Exact`: the belief update is exactly `-dF/dmu~` (plus `D mu~`) and the
///   action update exactly `-dF/da`, for the free energy of
///   [`GenerativeModel::free_energy`](crate::GenerativeModel::free_energy).
/// * `Reference`: the departures of the published reference implementation
///   that produced the paper's figures (MODEL.md sections 4 and 6): mean trace
///   term, colour-mean error term, dampers, clipping, and (in the precision
///   layer) the focus-centre derivative and the salience centre.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Convention {
    /// Exact free-energy gradients.
    Exact,
    /// The reference implementation's departures.
    #[default]
    Reference,
}

impl std::str::FromStr for Convention {
    type Err = FilteringError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "exact" => Ok(Self::Exact),
            "reference" => Ok(Self::Reference),
            other => Err(FilteringError::InvalidParameter {
                name: "convention".into(),
                reason: format!("unknown convention '{other}' (expected 'exact' or 'reference')"),
            }),
        }
    }
}

impl std::fmt::Display for Convention {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Exact => "exact",
            Self::Reference => "reference",
        })
    }
}

/// How the trace term `1/2 Tr[Pi^-1 dPi/dmu]` is reduced over a channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TraceRule {
    /// `R/2 sum_c (d pi_c/dmu) / pi_c`: the exact trace over all
    /// `cells * replicas` entries.
    Sum,
    /// `1/2 mean_c (d pi_c/dmu) / pi_c` (reference: mean over pixels).
    MeanOverCells,
}

/// How the error term `-1/2 e^T (dPi/dmu) e` is reduced over a channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ErrorRule {
    /// `-1/2 sum_c (sum_r e_rc^2) d pi_c/dmu`: exact.
    Sum,
    /// `-1/2 sum_c ebar_c^2 d pi_c/dmu` with `ebar_c` the mean over replicas
    /// (colours) of the error of cell `c` (reference).
    ReplicaMeanSquared,
}

/// Update rules of one model: how the attention (precision-gradient) terms
/// are reduced, per-entry gains on them, clipping and integration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UpdateRules {
    /// Reduction of the trace term.
    pub trace: TraceRule,
    /// Reduction of the error term.
    pub error: ErrorRule,
    /// Multiplier of the trace term on each 0-th order belief entry (`dim`).
    pub trace_gain: Vec<f64>,
    /// Multiplier of the error term on each 0-th order belief entry (`dim`).
    pub error_gain: Vec<f64>,
    /// Elementwise clip of every order's update to `[-clip, clip]` before
    /// Euler integration (`None`: no clipping).
    pub clip: Option<f64>,
    /// Euler step.
    pub dt: f64,
    /// Clip of the whole state after every Euler step: every entry of every
    /// order to `[-bound, bound]` (`None`: no such clip). The reference's
    /// code state of the Posner task had it with bound 1 (MODEL.md section 10).
    pub state_clip: Option<f64>,
    /// Bounds applied after every step (after `state_clip`).
    pub bounds: Vec<Bound>,
}

/// Which temporal orders a [`Bound`] applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BoundOrders {
    /// The 0-th order (the state itself) only.
    Position,
    /// Every temporal order of the entry.
    All,
}

/// A bound `[lo, hi]` on one entry of the state, in the given orders.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bound {
    /// Entry index within one order.
    pub entry: usize,
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
    /// Orders it applies to.
    pub orders: BoundOrders,
}

impl UpdateRules {
    /// Exact rules: exact reductions, unit gains, no clipping, no bounds.
    pub fn exact(dim: usize, dt: f64) -> Self {
        Self {
            trace: TraceRule::Sum,
            error: ErrorRule::Sum,
            trace_gain: vec![1.0; dim],
            error_gain: vec![1.0; dim],
            clip: None,
            dt,
            state_clip: None,
            bounds: Vec::new(),
        }
    }

    /// Generic rules of a convention for a `dim`-entry state: `Exact` gives
    /// [`UpdateRules::exact`]; `Reference` gives the mean trace term, the
    /// colour-mean error term and clipping at 0.25 (MODEL.md section 6).
    /// Dampers on particular entries depend on the belief layout and are added
    /// by its owner with [`UpdateRules::with_damper`].
    pub fn for_convention(convention: Convention, dim: usize, dt: f64) -> Self {
        let exact = Self::exact(dim, dt);
        match convention {
            Convention::Exact => exact,
            Convention::Reference => Self {
                trace: TraceRule::MeanOverCells,
                error: ErrorRule::ReplicaMeanSquared,
                clip: Some(REFERENCE_CLIP),
                ..exact
            },
        }
    }

    /// Multiplies the attention terms of entry `entry` by the given gains.
    pub fn with_damper(mut self, entry: usize, trace_gain: f64, error_gain: f64) -> Self {
        if let Some(g) = self.trace_gain.get_mut(entry) {
            *g = trace_gain;
        }
        if let Some(g) = self.error_gain.get_mut(entry) {
            *g = error_gain;
        }
        self
    }

    /// Adds a bound on a 0-th order entry.
    pub fn with_bound(self, entry: usize, lo: f64, hi: f64) -> Self {
        self.with_bound_in(entry, lo, hi, BoundOrders::Position)
    }

    /// Adds a bound on an entry in the given orders.
    pub fn with_bound_in(mut self, entry: usize, lo: f64, hi: f64, orders: BoundOrders) -> Self {
        self.bounds.push(Bound {
            entry,
            lo,
            hi,
            orders,
        });
        self
    }

    /// Sets the clip of the whole state to `[-bound, bound]` after every
    /// step (`None`: off).
    pub fn with_state_clip(mut self, bound: Option<f64>) -> Self {
        self.state_clip = bound;
        self
    }

    /// Attention weights of one sample of one channel, written to `weights`
    /// (`2 * cells`): row 0 the trace-term weights, row 1 the error-term
    /// weights, such that the attention part of `-dF/dmu` is
    /// `sum_c row0_c d pi_c/dmu` (trace) and `sum_c row1_c d pi_c/dmu` (error).
    /// Exact rules: `row0_c = R / (2 pi_c)`, `row1_c = -1/2 sum_r e_rc^2`.
    /// `e`: the channel's `replicas * cells` errors; `pi`: its `cells` precisions.
    pub fn attention_weights(&self, e: &[f64], pi: &[f64], replicas: usize, weights: &mut [f64]) {
        let cells = pi.len();
        let (trace_w, error_w) = weights.split_at_mut(cells);
        let r = replicas as f64;
        // Loops per rule (no per-cell dispatch), the same expressions per cell.
        match self.trace {
            TraceRule::Sum => {
                for (t, p) in trace_w.iter_mut().zip(pi) {
                    *t = 0.5 * r / p;
                }
            }
            TraceRule::MeanOverCells => {
                for (t, p) in trace_w.iter_mut().zip(pi) {
                    *t = 0.5 / (cells as f64 * p);
                }
            }
        }
        let planes = || e.chunks_exact(cells).take(replicas);
        match self.error {
            ErrorRule::Sum => {
                // -1/2 sum_k e_k^2, summed over the replicas in order.
                error_w.iter_mut().for_each(|w| *w = 0.0);
                for plane in planes() {
                    for (w, x) in error_w.iter_mut().zip(plane) {
                        *w += x.powi(2);
                    }
                }
                error_w.iter_mut().for_each(|w| *w *= -0.5);
            }
            ErrorRule::ReplicaMeanSquared => {
                error_w.iter_mut().for_each(|w| *w = 0.0);
                for plane in planes() {
                    for (w, x) in error_w.iter_mut().zip(plane) {
                        *w += x;
                    }
                }
                for w in error_w.iter_mut() {
                    let mean = *w / r;
                    *w = -0.5 * mean * mean;
                }
            }
        }
    }

    /// Checks the rules against a state of `dim` entries.
    pub fn validate(&self, dim: usize) -> Result<()> {
        crate::error::check_len("trace_gain", dim, self.trace_gain.len())?;
        crate::error::check_len("error_gain", dim, self.error_gain.len())?;
        let bad = |name: &str, reason: String| {
            Err(FilteringError::InvalidParameter {
                name: name.into(),
                reason,
            })
        };
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad("dt", format!("must be finite and > 0, got {}", self.dt));
        }
        if let Some(c) = self.clip {
            if !(c.is_finite() && c > 0.0) {
                return bad("clip", format!("must be finite and > 0, got {c}"));
            }
        }
        if let Some(c) = self.state_clip {
            if !(c.is_finite() && c > 0.0) {
                return bad("state_clip", format!("must be finite and > 0, got {c}"));
            }
        }
        for b in &self.bounds {
            let Bound { entry, lo, hi, .. } = *b;
            if entry >= dim || lo.is_nan() || hi.is_nan() || lo > hi {
                return bad(
                    "bounds",
                    format!("bound ({entry}, {lo}, {hi}) invalid for dim {dim}"),
                );
            }
        }
        for g in self.trace_gain.iter().chain(&self.error_gain) {
            if !g.is_finite() {
                return bad("gain", format!("gains must be finite, got {g}"));
            }
        }
        Ok(())
    }
}

/// The reference implementation's clip of every update (MODEL.md section 6).
pub const REFERENCE_CLIP: f64 = 0.25;
