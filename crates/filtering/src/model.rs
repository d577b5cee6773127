//! The Laplace-Gaussian free energy of a set of sensory channels and
//! dynamics flows, and the belief and action updates that descend it.

use crate::convention::{BoundOrders, UpdateRules};
use crate::error::{check_finite, check_len, ComponentError, FilteringError, Result};
use crate::generalized::{shift, Beliefs};
use crate::par::Par;
use crate::traits::{Dynamics, Precision, Scratch, SensoryChannel};
use rayon::prelude::*;

/// One sensory channel of the model with its precision and weight.
pub struct ChannelTerm {
    /// Name used in errors and reports.
    pub name: String,
    /// The generative mapping.
    pub channel: Box<dyn SensoryChannel + Send>,
    /// Its precision.
    pub precision: Box<dyn Precision + Send + Sync>,
    /// Weight `alpha` multiplying the channel's whole free-energy term.
    pub weight: f64,
}

/// One dynamics component of the model, linking order `order` to `order + 1`.
pub struct DynamicsTerm {
    /// Name used in errors and reports.
    pub name: String,
    /// Lower order `d` of the flows (`e_k = mu^[d+1] - f_k(mu^[d])`).
    pub order: usize,
    /// The flows.
    pub dynamics: Box<dyn Dynamics + Send>,
}

/// Read-only view of one channel's last evaluation (batch-major buffers).
#[derive(Debug, Clone, Copy)]
pub struct ChannelState<'a> {
    /// `g(mu)` (`batch * sense_dim`).
    pub prediction: &'a [f64],
    /// `e = s - g(mu)` (`batch * sense_dim`).
    pub error: &'a [f64],
    /// `pi` (`batch * cells`).
    pub precision: &'a [f64],
}

/// Scratch buffers reused across steps (no allocation after warm-up).
#[derive(Default)]
struct ChannelBuffers {
    prediction: Vec<f64>,
    error: Vec<f64>,
    precision: Vec<f64>,
    /// Likelihood upstream `alpha Pi e` of one sub-batch.
    upstream: Vec<f64>,
    /// The same in f32, for channels that take it so (`upstream_f32`).
    upstream32: Vec<f32>,
    vjp: Vec<f64>,
    /// Attention terms of the belief update, per sample (`batch * dim`).
    attention: Vec<f64>,
}

/// What went wrong first in one task of a per-sample pass.
enum PassFailure {
    Precision { cell: usize, value: f64 },
    Component(ComponentError),
}

/// Working memory of one task of the per-sample pass (one per thread).
#[derive(Default)]
struct TaskScratch {
    precision: Scratch,
    weights: Vec<f64>,
    attention: Vec<f64>,
    /// First non-finite sense entry (flat index in the channel's batch).
    sense_failure: Option<(usize, f64)>,
    /// First non-finite prediction entry (flat index).
    prediction_failure: Option<(usize, f64)>,
    failure: Option<PassFailure>,
}

impl TaskScratch {
    fn failed(&self) -> bool {
        self.sense_failure.is_some() || self.prediction_failure.is_some() || self.failure.is_some()
    }
}

#[derive(Default)]
struct Workspace {
    mu0: Vec<f64>,
    channels: Vec<ChannelBuffers>,
    tasks: Vec<TaskScratch>,
    flow: Vec<f64>,
    dyn_error: Vec<f64>,
    dyn_vjp: Vec<f64>,
}

/// The per-sample work of one channel for one task's samples: errors
/// `e = s - g`, precisions (checked), and with update rules the likelihood
/// upstream `alpha Pi e` and the attention terms of the belief update.
struct Pass<'a> {
    precision: &'a (dyn Precision + Send + Sync),
    weight: f64,
    dim: usize,
    cells: usize,
    replicas: usize,
    rules: Option<&'a UpdateRules>,
    attention: bool,
}

/// The precision of a likelihood upstream buffer: `alpha Pi e` is computed
/// in f64 and rounded once to the buffer's type.
trait Upstream: Copy + Send + Sync {
    fn from_f64(v: f64) -> Self;
}
impl Upstream for f64 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
}
impl Upstream for f32 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}

/// Whether every entry is finite: `0 * x` is NaN exactly for the non-finite
/// ones, summed in 8 independent lanes (vectorizes; no branch per entry).
#[inline]
fn all_finite(x: &[f64]) -> bool {
    let mut acc = [0.0f64; 8];
    let chunks = x.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v * 0.0;
        }
    }
    acc.iter().sum::<f64>() + tail.iter().map(|v| v * 0.0).sum::<f64>() == 0.0
}

/// Whether every entry is finite and `> 0` (`0 < v < inf` is false for
/// NaN), in 8 independent lanes without a branch per entry (vectorizes).
#[inline]
fn all_positive_finite(x: &[f64]) -> bool {
    let ok = |v: f64| (v > 0.0) & (v < f64::INFINITY);
    let mut lanes = [true; 8];
    let chunks = x.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for (l, &v) in lanes.iter_mut().zip(c) {
            *l &= ok(v);
        }
    }
    lanes.iter().all(|&l| l) && tail.iter().all(|&v| ok(v))
}

impl Pass<'_> {
    /// Samples `first..` (global index, for error reports); the slices hold
    /// exactly this task's samples (`up`: its part of the sub-batch upstream).
    #[allow(clippy::too_many_arguments)]
    fn run<U: Upstream>(
        &self,
        first: usize,
        mu0: &[f64],
        sense: &[f64],
        prediction: &[f64],
        error: &mut [f64],
        precision: &mut [f64],
        up: &mut [U],
        attention: &mut [f64],
        ts: &mut TaskScratch,
    ) {
        let (dim, cells) = (self.dim, self.cells);
        let l = cells * self.replicas;
        let n = precision.len() / cells;
        for b in 0..n {
            let s = &sense[b * l..(b + 1) * l];
            let p = &prediction[b * l..(b + 1) * l];
            let e = &mut error[b * l..(b + 1) * l];
            for ((e, s), p) in e.iter_mut().zip(s).zip(p) {
                *e = s - p;
            }
            if !all_finite(e) {
                if ts.sense_failure.is_none() {
                    if let Some(i) = s.iter().position(|v| !v.is_finite()) {
                        ts.sense_failure = Some(((first + b) * l + i, s[i]));
                    }
                }
                if ts.prediction_failure.is_none() {
                    if let Some(i) = p.iter().position(|v| !v.is_finite()) {
                        ts.prediction_failure = Some(((first + b) * l + i, p[i]));
                    }
                }
            }
            if ts.failed() {
                continue;
            }
            let mu = &mu0[b * dim..(b + 1) * dim];
            let pi = &mut precision[b * cells..(b + 1) * cells];
            if let Err(e) = self.precision.precision_keep(mu, s, pi, &mut ts.precision) {
                ts.failure = Some(PassFailure::Component(e));
                continue;
            }
            let bad = if all_positive_finite(pi) {
                None // the common case: no entry to look for
            } else {
                pi.iter().position(|p| !(p.is_finite() && *p > 0.0))
            };
            if let Some(c) = bad {
                ts.failure = Some(PassFailure::Precision {
                    cell: c,
                    value: pi[c],
                });
                continue;
            }
            let Some(rules) = self.rules else {
                continue;
            };
            let up = &mut up[b * l..(b + 1) * l];
            for (u, e) in up.chunks_exact_mut(cells).zip(e.chunks_exact(cells)) {
                for ((u, &p), &e) in u.iter_mut().zip(pi.iter()).zip(e) {
                    *u = U::from_f64(self.weight * p * e);
                }
            }
            if !self.attention {
                continue;
            }
            set_len(&mut ts.weights, 2 * cells);
            set_len(&mut ts.attention, 2 * dim);
            rules.attention_weights(e, pi, self.replicas, &mut ts.weights);
            if let Err(e) = self.precision.precision_vjp_belief_kept(
                mu,
                s,
                &ts.weights,
                2,
                &mut ts.attention,
                &mut ts.precision,
            ) {
                ts.failure = Some(PassFailure::Component(e));
                continue;
            }
            let o = &mut attention[b * dim..(b + 1) * dim];
            for j in 0..dim {
                o[j] = self.weight
                    * (rules.trace_gain[j] * ts.attention[j]
                        + rules.error_gain[j] * ts.attention[dim + j]);
            }
        }
    }
}

/// The first failure of a pass, by kind (non-finite senses, then
/// predictions, then precisions), each the first in sample order.
fn pass_result(name: &str, tasks: &mut [TaskScratch]) -> Result<()> {
    if let Some((index, value)) = tasks.iter().find_map(|t| t.sense_failure) {
        return Err(FilteringError::NonFinite {
            what: format!("sense of channel '{name}'"),
            index,
            value,
        });
    }
    if let Some((index, value)) = tasks.iter().find_map(|t| t.prediction_failure) {
        return Err(FilteringError::NonFinite {
            what: format!("prediction of channel '{name}'"),
            index,
            value,
        });
    }
    if let Some(f) = tasks.iter_mut().find_map(|t| t.failure.take()) {
        return Err(match f {
            PassFailure::Precision { cell, value } => FilteringError::InvalidPrecision {
                channel: name.to_string(),
                cell,
                value,
            },
            PassFailure::Component(source) => FilteringError::Component {
                component: "precision",
                name: name.to_string(),
                source,
            },
        });
    }
    Ok(())
}

/// Runs the pass over samples `range` of the batch, split into the tasks of
/// `par` (contiguous sample ranges; each task owns one scratch).
#[allow(clippy::too_many_arguments)]
fn run_pass<U: Upstream>(
    pass: &Pass<'_>,
    par: Par,
    range: std::ops::Range<usize>,
    mu0: &[f64],
    sense: &[f64],
    buf: &mut ChannelBuffers,
    up: &mut [U],
    tasks: &mut Vec<TaskScratch>,
) {
    let (dim, cells) = (pass.dim, pass.cells);
    let l = cells * pass.replicas;
    let n = range.len();
    let chunk = par.chunk(n);
    let ntasks = n.div_ceil(chunk);
    if tasks.len() < ntasks {
        tasks.resize_with(ntasks, TaskScratch::default);
    }
    for t in tasks.iter_mut() {
        t.sense_failure = None;
        t.prediction_failure = None;
        t.failure = None;
    }
    let r = range.clone();
    let mu0 = &mu0[r.start * dim..r.end * dim];
    let sense = &sense[r.start * l..r.end * l];
    let pred = &buf.prediction[r.start * l..r.end * l];
    let err = &mut buf.error[r.start * l..r.end * l];
    let pi = &mut buf.precision[r.start * cells..r.end * cells];
    let up = &mut up[..n * l];
    let att = &mut buf.attention[r.start * dim..r.end * dim];
    let tasks = &mut tasks[..ntasks];
    let first = r.start;
    if ntasks == 1 {
        pass.run(first, mu0, sense, pred, err, pi, up, att, &mut tasks[0]);
        return;
    }
    mu0.par_chunks(chunk * dim)
        .zip(sense.par_chunks(chunk * l))
        .zip(pred.par_chunks(chunk * l))
        .zip(err.par_chunks_mut(chunk * l))
        .zip(pi.par_chunks_mut(chunk * cells))
        .zip(up.par_chunks_mut(chunk * l))
        .zip(att.par_chunks_mut(chunk * dim))
        .zip(tasks.par_iter_mut())
        .enumerate()
        .for_each(|(t, (((((((mu, s), p), e), pi), up), att), ts))| {
            pass.run(first + t * chunk, mu, s, p, e, pi, up, att, ts);
        });
}

fn resize(v: &mut Vec<f64>, n: usize) {
    v.clear();
    v.resize(n, 0.0);
}

/// Sets the length of a buffer that is overwritten entirely before it is
/// read (no zeroing pass when the length is unchanged).
fn set_len(v: &mut Vec<f64>, n: usize) {
    v.resize(n, 0.0);
}

/// A generative model in generalized coordinates: sensory channels observing
/// the 0-th order and dynamics flows between consecutive orders.
///
/// Free energy of one sample (MODEL.md section 3, constants dropped):
///
/// `F = sum_ch alpha_ch/2 [e_s^T Pi_s e_s - ln|Pi_s|] + sum_k 1/2 [e_k^T Gamma_k e_k - ln|Gamma_k|]`
///
/// with `e_s = s - g(mu)` and `e_k = mu^[d+1] - f_k(mu^[d])`.
pub struct GenerativeModel {
    dim: usize,
    orders: usize,
    channels: Vec<ChannelTerm>,
    dynamics: Vec<DynamicsTerm>,
    par: Par,
    ws: Workspace,
}

impl GenerativeModel {
    /// A model with no channels and no dynamics over `orders` x `dim` beliefs.
    pub fn new(orders: usize, dim: usize) -> Result<Self> {
        if orders == 0 || dim == 0 {
            return Err(FilteringError::InvalidParameter {
                name: "orders/dim".into(),
                reason: format!("need at least one order and one entry (got {orders} x {dim})"),
            });
        }
        Ok(Self {
            dim,
            orders,
            channels: Vec::new(),
            dynamics: Vec::new(),
            par: Par::Seq,
            ws: Workspace::default(),
        })
    }

    /// Sets the parallelism of the per-sample work (errors, precisions and
    /// their derivatives, attention terms), and passes it to every channel.
    /// Results do not depend on it (see [`Par`]).
    pub fn set_par(&mut self, par: Par) {
        self.par = par;
        for term in &mut self.channels {
            term.channel.set_par(par);
        }
    }

    /// The parallelism of the per-sample work.
    pub fn par(&self) -> Par {
        self.par
    }

    /// Adds a sensory channel; checks that its sizes agree with the model.
    pub fn add_channel(&mut self, term: ChannelTerm) -> Result<()> {
        check_len(
            &format!("belief_dim of channel '{}'", term.name),
            self.dim,
            term.channel.belief_dim(),
        )?;
        check_len(
            &format!("cells of the precision of channel '{}'", term.name),
            term.channel.cells(),
            term.precision.cells(),
        )?;
        if term.channel.cells() == 0 || term.channel.replicas() == 0 {
            return Err(FilteringError::InvalidParameter {
                name: format!("cells of channel '{}'", term.name),
                reason: "a channel needs at least one cell and one replica".into(),
            });
        }
        if !term.weight.is_finite() || term.weight < 0.0 {
            return Err(FilteringError::InvalidParameter {
                name: format!("weight of channel '{}'", term.name),
                reason: format!("must be finite and >= 0, got {}", term.weight),
            });
        }
        let mut term = term;
        term.channel.set_par(self.par);
        self.channels.push(term);
        self.ws.channels.push(ChannelBuffers::default());
        Ok(())
    }

    /// Adds a dynamics component; checks its order and sizes.
    pub fn add_dynamics(&mut self, term: DynamicsTerm) -> Result<()> {
        check_len(
            &format!("dim of dynamics '{}'", term.name),
            self.dim,
            term.dynamics.dim(),
        )?;
        if term.order + 1 >= self.orders {
            return Err(FilteringError::InvalidParameter {
                name: format!("order of dynamics '{}'", term.name),
                reason: format!(
                    "links order {} to {}, but the model has {} orders",
                    term.order,
                    term.order + 1,
                    self.orders
                ),
            });
        }
        for k in 0..term.dynamics.terms() {
            let gamma = term.dynamics.precision(k);
            check_len(
                &format!("Gamma_{k} of '{}'", term.name),
                self.dim,
                gamma.len(),
            )?;
            if let Some(c) = gamma.iter().position(|g| !(g.is_finite() && *g > 0.0)) {
                return Err(FilteringError::InvalidParameter {
                    name: format!("Gamma_{k} of '{}'", term.name),
                    reason: format!("entry {c} is {}, must be finite and > 0", gamma[c]),
                });
            }
        }
        self.dynamics.push(term);
        Ok(())
    }

    /// Entries per order.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Number of temporal orders.
    pub fn orders(&self) -> usize {
        self.orders
    }
    /// The channels, in the order senses must be given.
    pub fn channels(&self) -> &[ChannelTerm] {
        &self.channels
    }
    /// Mutable access to the channels (e.g. to swap a weight).
    pub fn channels_mut(&mut self) -> &mut [ChannelTerm] {
        &mut self.channels
    }
    /// The dynamics components.
    pub fn dynamics(&self) -> &[DynamicsTerm] {
        &self.dynamics
    }
    /// Mutable access to the dynamics components.
    pub fn dynamics_mut(&mut self) -> &mut [DynamicsTerm] {
        &mut self.dynamics
    }

    /// Predictions, errors and precisions of channel `index` from the last
    /// evaluation ([`free_energy`](Self::free_energy),
    /// or [`belief_update`](Self::belief_update)), for the whole batch.
    pub fn channel_state(&self, index: usize) -> Option<ChannelState<'_>> {
        let buf = self.ws.channels.get(index)?;
        Some(ChannelState {
            prediction: &buf.prediction,
            error: &buf.error,
            precision: &buf.precision,
        })
    }

    /// Freezes the step-constant quantities of every dynamics component
    /// (intention targets) at the given beliefs. Call once per step before
    /// [`belief_update`](Self::belief_update); [`free_energy`](Self::free_energy)
    /// uses the frozen quantities.
    pub fn begin_step(&mut self, beliefs: &Beliefs) -> Result<()> {
        self.check_beliefs(beliefs)?;
        for term in &mut self.dynamics {
            term.dynamics
                .begin_step(beliefs.as_slice(), beliefs.orders(), beliefs.batch())
                .map_err(|source| FilteringError::Component {
                    component: "dynamics",
                    name: term.name.clone(),
                    source,
                })?;
        }
        Ok(())
    }

    fn check_beliefs(&self, beliefs: &Beliefs) -> Result<()> {
        check_len("belief dim", self.dim, beliefs.dim())?;
        check_len("belief orders", self.orders, beliefs.orders())?;
        check_finite("beliefs", beliefs.as_slice())
    }

    /// Checks the senses' lengths (finiteness is checked by the per-sample pass).
    fn check_senses(&self, senses: &[&[f64]], batch: usize) -> Result<()> {
        check_len(
            "number of senses (one per channel)",
            self.channels.len(),
            senses.len(),
        )?;
        for (term, s) in self.channels.iter().zip(senses) {
            let expected = batch * term.channel.sense_dim();
            if s.len() != expected {
                return Err(FilteringError::DimensionMismatch {
                    what: format!("sense of channel '{}'", term.name),
                    expected,
                    found: s.len(),
                });
            }
        }
        Ok(())
    }

    /// Predictions, errors and precisions of every channel for the batch
    /// and, with `rules`, the belief update's likelihood terms `J^T alpha Pi e`
    /// (into each channel's `vjp`) and attention terms (into `attention`).
    ///
    /// Per channel and per sub-batch of at most the channel's
    /// [`max_batch`](SensoryChannel::max_batch): one batched `predict`, the
    /// per-sample pass (split over the tasks of `par`), one batched `vjp`.
    /// Errors within a sub-batch are reported by kind (non-finite sense, then
    /// prediction, then precision), each at its first sample.
    fn evaluate_channels(
        &mut self,
        beliefs: &Beliefs,
        senses: &[&[f64]],
        rules: Option<&UpdateRules>,
    ) -> Result<()> {
        self.check_beliefs(beliefs)?;
        let batch = beliefs.batch();
        self.check_senses(senses, batch)?;
        let dim = self.dim;
        let par = self.par;
        set_len(&mut self.ws.mu0, batch * dim);
        beliefs.gather_order(0, &mut self.ws.mu0)?;
        for ((term, buf), sense) in self
            .channels
            .iter_mut()
            .zip(&mut self.ws.channels)
            .zip(senses)
        {
            let l = term.channel.sense_dim();
            let cells = term.channel.cells();
            let sub = term.channel.max_batch().max(1).min(batch.max(1));
            set_len(&mut buf.prediction, batch * l);
            set_len(&mut buf.error, batch * l);
            set_len(&mut buf.precision, batch * cells);
            let f32_up = rules.is_some() && term.channel.upstream_f32();
            if f32_up {
                buf.upstream32.resize(sub * l, 0.0);
            } else {
                set_len(&mut buf.upstream, sub * l);
            }
            set_len(&mut buf.attention, batch * dim);
            set_len(&mut buf.vjp, batch * dim);
            let pass = Pass {
                precision: term.precision.as_ref(),
                weight: term.weight,
                dim,
                cells,
                replicas: term.channel.replicas(),
                rules,
                attention: term.precision.depends_on_belief(),
            };
            let mut start = 0;
            while start < batch {
                let end = (start + sub).min(batch);
                let n = end - start;
                term.channel
                    .predict(
                        &self.ws.mu0[start * dim..end * dim],
                        n,
                        &mut buf.prediction[start * l..end * l],
                    )
                    .map_err(|source| FilteringError::Component {
                        component: "channel",
                        name: term.name.clone(),
                        source,
                    })?;
                let (mut up64, mut up32) = (
                    std::mem::take(&mut buf.upstream),
                    std::mem::take(&mut buf.upstream32),
                );
                if f32_up {
                    run_pass(
                        &pass,
                        par,
                        start..end,
                        &self.ws.mu0,
                        sense,
                        buf,
                        &mut up32,
                        &mut self.ws.tasks,
                    );
                } else {
                    run_pass(
                        &pass,
                        par,
                        start..end,
                        &self.ws.mu0,
                        sense,
                        buf,
                        &mut up64,
                        &mut self.ws.tasks,
                    );
                }
                (buf.upstream, buf.upstream32) = (up64, up32);
                pass_result(&term.name, &mut self.ws.tasks)?;
                if rules.is_some() {
                    let mu = &self.ws.mu0[start * dim..end * dim];
                    let out = &mut buf.vjp[start * dim..end * dim];
                    if f32_up {
                        term.channel.vjp_f32(mu, &buf.upstream32[..n * l], n, out)
                    } else {
                        term.channel.vjp(mu, &buf.upstream[..n * l], n, out)
                    }
                    .map_err(|source| FilteringError::Component {
                        component: "channel",
                        name: term.name.clone(),
                        source,
                    })?;
                }
                start = end;
            }
        }
        Ok(())
    }

    /// Free energy of every sample (MODEL.md section 3), with the dynamics'
    /// step-constant quantities as frozen by the last
    /// [`begin_step`](Self::begin_step).
    pub fn free_energy(&mut self, beliefs: &Beliefs, senses: &[&[f64]]) -> Result<Vec<f64>> {
        self.evaluate_channels(beliefs, senses, None)?;
        let batch = beliefs.batch();
        let mut energy = vec![0.0; batch];
        for (term, buf) in self.channels.iter().zip(&self.ws.channels) {
            let l = term.channel.sense_dim();
            let cells = term.channel.cells();
            let replicas = term.channel.replicas() as f64;
            for (b, f) in energy.iter_mut().enumerate() {
                let e = &buf.error[b * l..(b + 1) * l];
                let pi = &buf.precision[b * cells..(b + 1) * cells];
                let mut quad = 0.0;
                for (i, ei) in e.iter().enumerate() {
                    quad += pi[i % cells] * ei * ei;
                }
                let logdet: f64 = pi.iter().map(|p| p.ln()).sum::<f64>() * replicas;
                *f += 0.5 * term.weight * (quad - logdet);
            }
        }
        let dim = self.dim;
        resize(&mut self.ws.flow, dim);
        for term in &self.dynamics {
            for k in 0..term.dynamics.terms() {
                let gamma = term.dynamics.precision(k);
                let logdet: f64 = gamma.iter().map(|g| g.ln()).sum();
                for (b, f) in energy.iter_mut().enumerate() {
                    term.dynamics
                        .flow(k, b, beliefs.order(b, term.order), &mut self.ws.flow)
                        .map_err(|source| FilteringError::Component {
                            component: "dynamics",
                            name: term.name.clone(),
                            source,
                        })?;
                    let next = beliefs.order(b, term.order + 1);
                    let quad: f64 = (0..dim)
                        .map(|j| {
                            let e = next[j] - self.ws.flow[j];
                            gamma[j] * e * e
                        })
                        .sum();
                    *f += 0.5 * (quad - logdet);
                }
            }
        }
        Ok(energy)
    }

    /// The belief update of the paper's eq. (belief_update) for every sample:
    /// `mu~_dot = D mu~ - dF/dmu~` under exact rules, i.e.
    /// `mu_dot = mu' + J^T Pi e + (df/dmu)^T Gamma e_mu + 1/2 Tr[Pi^-1 dPi/dmu] - 1/2 e^T dPi/dmu e`
    /// and `mu'_dot = -Gamma e_mu` for two orders. The rules' trace/error
    /// reductions and gains apply to the attention terms. Written into `out`
    /// (same shape as `beliefs`); not clipped (see [`integrate`]).
    pub fn belief_update(
        &mut self,
        beliefs: &Beliefs,
        senses: &[&[f64]],
        rules: &UpdateRules,
        out: &mut Beliefs,
    ) -> Result<()> {
        rules.validate(self.dim)?;
        let batch = beliefs.batch();
        let (dim, orders) = (self.dim, self.orders);
        check_len("update batch", batch, out.batch())?;
        check_len("update orders", orders, out.orders())?;
        check_len("update dim", dim, out.dim())?;
        self.evaluate_channels(beliefs, senses, Some(rules))?;
        for b in 0..batch {
            shift(beliefs.sample(b), orders, out.sample_mut(b));
        }
        for (term, buf) in self.channels.iter().zip(&self.ws.channels) {
            let attention = term.precision.depends_on_belief();
            for b in 0..batch {
                let o = out.order_mut(b, 0);
                let v = &buf.vjp[b * dim..(b + 1) * dim];
                for j in 0..dim {
                    o[j] += v[j];
                }
                if attention {
                    let a = &buf.attention[b * dim..(b + 1) * dim];
                    for j in 0..dim {
                        o[j] += a[j];
                    }
                }
            }
        }
        // Dynamics: backward error (df/dmu)^T Gamma e on order d, forward
        // error -Gamma e on order d + 1.
        resize(&mut self.ws.flow, dim);
        resize(&mut self.ws.dyn_error, dim);
        resize(&mut self.ws.dyn_vjp, dim);
        for term in &self.dynamics {
            let d = term.order;
            for k in 0..term.dynamics.terms() {
                let gamma = term.dynamics.precision(k);
                for b in 0..batch {
                    let mu_d = beliefs.order(b, d);
                    term.dynamics
                        .flow(k, b, mu_d, &mut self.ws.flow)
                        .map_err(|source| FilteringError::Component {
                            component: "dynamics",
                            name: term.name.clone(),
                            source,
                        })?;
                    let next = beliefs.order(b, d + 1);
                    for j in 0..dim {
                        self.ws.dyn_error[j] = gamma[j] * (next[j] - self.ws.flow[j]);
                    }
                    term.dynamics
                        .flow_vjp(k, b, mu_d, &self.ws.dyn_error, &mut self.ws.dyn_vjp)
                        .map_err(|source| FilteringError::Component {
                            component: "dynamics",
                            name: term.name.clone(),
                            source,
                        })?;
                    let sample = out.sample_mut(b);
                    for j in 0..dim {
                        sample[d * dim + j] += self.ws.dyn_vjp[j];
                        sample[(d + 1) * dim + j] -= self.ws.dyn_error[j];
                    }
                }
            }
        }
        check_finite("belief update", out.as_slice())
    }

    /// One inference step: [`begin_step`](Self::begin_step),
    /// [`belief_update`](Self::belief_update) into `update`, then
    /// [`integrate`] with the rules.
    pub fn step(
        &mut self,
        beliefs: &mut Beliefs,
        senses: &[&[f64]],
        rules: &UpdateRules,
        update: &mut Beliefs,
    ) -> Result<()> {
        self.begin_step(beliefs)?;
        self.belief_update(beliefs, senses, rules, update)?;
        integrate(
            beliefs.as_mut_slice(),
            update.as_slice(),
            self.dim,
            self.orders,
            rules,
        )
    }
}

/// Explicit Euler step of a batch of generalized beliefs (flat layout of
/// [`Beliefs`]): `x += dt clip(x_dot)` elementwise (clip only if the rules
/// set one), then the rules' whole-state clip (if set), then their bounds.
pub fn integrate(
    values: &mut [f64],
    update: &[f64],
    dim: usize,
    orders: usize,
    rules: &UpdateRules,
) -> Result<()> {
    check_len("update", values.len(), update.len())?;
    rules.validate(dim)?;
    for (x, u) in values.iter_mut().zip(update) {
        let u = match rules.clip {
            Some(c) => u.clamp(-c, c),
            None => *u,
        };
        *x += rules.dt * u;
    }
    if let Some(c) = rules.state_clip {
        for x in values.iter_mut() {
            *x = x.clamp(-c, c);
        }
    }
    let n = dim * orders;
    if n > 0 {
        for sample in values.chunks_exact_mut(n) {
            for b in &rules.bounds {
                let count = match b.orders {
                    BoundOrders::Position => 1,
                    BoundOrders::All => orders,
                };
                for o in 0..count {
                    let x = &mut sample[o * dim + b.entry];
                    *x = x.clamp(b.lo, b.hi);
                }
            }
        }
    }
    check_finite("beliefs after integration", values)
}

#[cfg(test)]
mod tests {
    use super::{all_finite, all_positive_finite};
    use proptest::prelude::*;

    /// A value of each kind the checks must tell apart.
    fn special() -> impl Strategy<Value = f64> {
        prop_oneof![
            Just(0.0),
            Just(-0.0),
            Just(-1e-300),
            Just(f64::MIN_POSITIVE),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(f64::NAN),
            Just(f64::MAX),
        ]
    }

    proptest! {
        /// The branch-free lane checks agree with the plain per-entry
        /// predicates for every length (tails included) and wherever a
        /// special value sits.
        #[test]
        fn lane_checks_agree_with_the_plain_predicates(
            mut x in proptest::collection::vec(1e-6f64..1e6, 0..40),
            specials in proptest::collection::vec((any::<prop::sample::Index>(), special()), 0..3),
        ) {
            for (at, v) in specials {
                if !x.is_empty() {
                    let i = at.index(x.len());
                    x[i] = v;
                }
            }
            prop_assert_eq!(all_finite(&x), x.iter().all(|v| v.is_finite()));
            prop_assert_eq!(
                all_positive_finite(&x),
                x.iter().all(|p| p.is_finite() && *p > 0.0)
            );
        }
    }
}
