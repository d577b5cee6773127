//! The boundaries between layers: every model part above this crate is one of
//! these traits, so a decoder, a small test network and an analytic stand-in
//! are interchangeable.

use crate::error::ComponentError;

/// Result type of trait implementations.
pub type ComponentResult<T = ()> = std::result::Result<T, ComponentError>;

/// A sensory channel: the generative mapping `g(mu)` from the 0-th order
/// belief to one sense, and its vector-Jacobian product.
///
/// The sense has `sense_dim()` entries arranged as `replicas()` consecutive
/// blocks of `cells()` entries (channel-first images: 3 colour planes of
/// 32 x 32 pixels give `cells = 1024`, `replicas = 3`). A [`Precision`] gives
/// one value per cell, shared by its replicas.
///
/// Calls are batched: `beliefs` holds `batch` rows of `belief_dim()` values.
/// Contract: `vjp` is always called after `predict` with the same beliefs, so
/// an implementation may reuse activations cached by `predict`.
pub trait SensoryChannel {
    /// Length of the belief vector (0-th order) the channel reads.
    fn belief_dim(&self) -> usize;
    /// Number of precision cells.
    fn cells(&self) -> usize;
    /// Number of entries sharing each cell's precision.
    fn replicas(&self) -> usize {
        1
    }
    /// Length of the sense (`cells * replicas`).
    fn sense_dim(&self) -> usize {
        self.cells() * self.replicas()
    }
    /// Writes `g(mu_b)` for every sample into `out` (`batch * sense_dim`).
    fn predict(&mut self, beliefs: &[f64], batch: usize, out: &mut [f64]) -> ComponentResult;
    /// Largest batch the model passes to one `predict`/`vjp` pair: the model
    /// splits larger batches into sub-batches of at most this size (predict,
    /// errors, vjp per sub-batch), so that a network's activation memory
    /// stays bounded. Default: no limit.
    fn max_batch(&self) -> usize {
        usize::MAX
    }
    /// Parallelism the channel may use for its own per-sample work (format
    /// conversions); set by [`GenerativeModel::set_par`](crate::GenerativeModel::set_par).
    /// Default: ignored.
    fn set_par(&mut self, par: crate::Par) {
        let _ = par;
    }
    /// Whether the channel takes the likelihood upstream in f32 through
    /// [`vjp_f32`](Self::vjp_f32) (a network computing in f32): the model
    /// then writes `alpha Pi e` rounded once to f32 (the values a conversion
    /// inside `vjp` would give) and skips the f64 buffer. Default: false.
    fn upstream_f32(&self) -> bool {
        false
    }
    /// [`vjp`](Self::vjp) with an f32 upstream; called only when
    /// [`upstream_f32`](Self::upstream_f32) is true.
    fn vjp_f32(
        &mut self,
        beliefs: &[f64],
        upstream: &[f32],
        batch: usize,
        out: &mut [f64],
    ) -> ComponentResult {
        let _ = (beliefs, upstream, batch, out);
        Err("this channel takes an f64 upstream (upstream_f32 is false)".into())
    }
    /// Writes `(dg/dmu)^T v_b` for every sample into `out` (`batch * belief_dim`),
    /// `upstream` holding the `v_b` (`batch * sense_dim`).
    fn vjp(
        &mut self,
        beliefs: &[f64],
        upstream: &[f64],
        batch: usize,
        out: &mut [f64],
    ) -> ComponentResult;
}

/// Per-thread working memory of the per-sample methods of a [`Precision`]
/// ([`Precision::precision_keep`], [`Precision::precision_vjp_belief_kept`]):
/// the model gives each task of a step its own, reused across samples and
/// steps. Its content between calls is the implementation's business.
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    /// Real-valued scratch.
    pub values: Vec<f64>,
    /// Index scratch.
    pub indices: Vec<usize>,
}

/// A diagonal precision `Pi(mu, s)`, one positive value per cell, that may
/// depend on the 0-th order belief and on the channel's sense. Calls are per
/// sample (`mu`: `belief_dim`, `sense`: the channel's `sense_dim`); the model
/// calls them for different samples from several threads at once (hence
/// `Sync`, and scratch passed in rather than kept inside).
pub trait Precision {
    /// Number of cells (must equal the channel's).
    fn cells(&self) -> usize;
    /// Writes `pi_c(mu, s)` for every cell into `out` (`cells`). Values must be
    /// finite and strictly positive.
    fn precision(&self, mu: &[f64], sense: &[f64], out: &mut [f64]) -> ComponentResult;
    /// Like [`precision`](Self::precision), and may leave in `scratch` what
    /// [`precision_vjp_belief_kept`](Self::precision_vjp_belief_kept) needs at
    /// the same point (derivative factors computed with the values), so that
    /// nothing is evaluated twice. `scratch` is the calling thread's working
    /// memory, reused across samples and steps (sized once, then no
    /// allocation). Must give exactly the values of `precision`.
    fn precision_keep(
        &self,
        mu: &[f64],
        sense: &[f64],
        out: &mut [f64],
        scratch: &mut Scratch,
    ) -> ComponentResult {
        let _ = scratch;
        self.precision(mu, sense, out)
    }
    /// [`precision_vjp_belief`](Self::precision_vjp_belief) at the `(mu,
    /// sense)` of the last [`precision_keep`](Self::precision_keep) call with
    /// this `scratch` (the caller guarantees it; same values exactly).
    fn precision_vjp_belief_kept(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        rows: usize,
        out: &mut [f64],
        scratch: &mut Scratch,
    ) -> ComponentResult {
        let _ = scratch;
        self.precision_vjp_belief(mu, sense, weights, rows, out)
    }
    /// Vector-Jacobian products with respect to the belief for `rows` weight
    /// vectors at once: `out[r * dim + j] = sum_c weights[r * cells + c] d pi_c / d mu_j`.
    fn precision_vjp_belief(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        rows: usize,
        out: &mut [f64],
    ) -> ComponentResult;
    /// Vector-Jacobian product with respect to the sense:
    /// `out[i] = sum_c weights[c] d pi_c / d s_i` (`out`: `sense_dim`).
    fn precision_vjp_sense(
        &self,
        mu: &[f64],
        sense: &[f64],
        weights: &[f64],
        out: &mut [f64],
    ) -> ComponentResult;
    /// True when the precision depends on the belief (skips work when false).
    fn depends_on_belief(&self) -> bool {
        true
    }
    /// True when the precision depends on the sense (skips work when false).
    fn depends_on_sense(&self) -> bool {
        true
    }
}

/// Dynamics of the generalized prior: `terms()` flows `f_k`, each predicting
/// order `d + 1` from order `d` with constant diagonal precision `Gamma_k`;
/// the dynamics error of term `k` is `e_k = mu^[d+1] - f_k(mu^[d])`.
/// Flexible intentions are the model's instance (one term per intention).
///
/// `begin_step` is called once per inference step with the current beliefs,
/// before any `flow`; an implementation may freeze quantities there (the
/// intention targets `h_k(mu)` are held fixed within a step), and the free
/// energy is then defined with those quantities fixed.
pub trait Dynamics {
    /// Length of the state.
    fn dim(&self) -> usize;
    /// Number of flows.
    fn terms(&self) -> usize;
    /// Freezes step-constant quantities for every sample (`beliefs`: the
    /// batch's full generalized beliefs, `batch * orders * dim`).
    fn begin_step(&mut self, beliefs: &[f64], orders: usize, batch: usize) -> ComponentResult {
        let _ = (beliefs, orders, batch);
        Ok(())
    }
    /// The diagonal of `Gamma_k` (`dim` values, > 0).
    fn precision(&self, term: usize) -> &[f64];
    /// `f_k(mu_b)` into `out` (`dim`), for sample `sample` of the batch.
    fn flow(&self, term: usize, sample: usize, mu: &[f64], out: &mut [f64]) -> ComponentResult;
    /// `(d f_k / d mu)^T v` into `out` (`dim`).
    fn flow_vjp(
        &self,
        term: usize,
        sample: usize,
        mu: &[f64],
        v: &[f64],
        out: &mut [f64],
    ) -> ComponentResult;
}
