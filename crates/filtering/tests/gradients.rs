//! Finite-difference checks of the exact belief update against
//! the free energy computed by the same crate, with smooth random stand-ins
//! for the decoder (a tanh layer), the precision (an exponential of an affine
//! map of belief and sense) and the dynamics (tanh flows).

use aif_filtering::*;
use proptest::prelude::*;

/// SplitMix64: a tiny deterministic generator for the stand-ins' parameters.
struct Rng(u64);
impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn vec(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f64> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }
}

/// g(mu) = tanh(W mu + c), a smooth nonlinear stand-in for the decoder.
struct TanhChannel {
    dim: usize,
    cells: usize,
    replicas: usize,
    w: Vec<f64>,
    c: Vec<f64>,
}
impl TanhChannel {
    fn new(rng: &mut Rng, dim: usize, cells: usize, replicas: usize) -> Self {
        let l = cells * replicas;
        Self {
            dim,
            cells,
            replicas,
            w: rng.vec(l * dim, -1.0, 1.0),
            c: rng.vec(l, -0.5, 0.5),
        }
    }
    fn pre(&self, mu: &[f64], i: usize) -> f64 {
        self.c[i]
            + (0..self.dim)
                .map(|j| self.w[i * self.dim + j] * mu[j])
                .sum::<f64>()
    }
}
impl SensoryChannel for TanhChannel {
    fn belief_dim(&self) -> usize {
        self.dim
    }
    fn cells(&self) -> usize {
        self.cells
    }
    fn replicas(&self) -> usize {
        self.replicas
    }
    fn predict(&mut self, beliefs: &[f64], batch: usize, out: &mut [f64]) -> ComponentResult {
        let l = self.sense_dim();
        for b in 0..batch {
            let mu = &beliefs[b * self.dim..(b + 1) * self.dim];
            for i in 0..l {
                out[b * l + i] = self.pre(mu, i).tanh();
            }
        }
        Ok(())
    }
    fn vjp(
        &mut self,
        beliefs: &[f64],
        up: &[f64],
        batch: usize,
        out: &mut [f64],
    ) -> ComponentResult {
        let l = self.sense_dim();
        for b in 0..batch {
            let mu = &beliefs[b * self.dim..(b + 1) * self.dim];
            let o = &mut out[b * self.dim..(b + 1) * self.dim];
            o.iter_mut().for_each(|v| *v = 0.0);
            for i in 0..l {
                let t = self.pre(mu, i).tanh();
                let g = (1.0 - t * t) * up[b * l + i];
                for j in 0..self.dim {
                    o[j] += self.w[i * self.dim + j] * g;
                }
            }
        }
        Ok(())
    }
}

/// pi_c = exp(a_c . mu + beta_c mean_r s_rc + k_c): positive, smooth, and
/// dependent on both the belief and the sense.
struct ExpPrecision {
    dim: usize,
    cells: usize,
    replicas: usize,
    a: Vec<f64>,
    beta: Vec<f64>,
    k: Vec<f64>,
}
impl ExpPrecision {
    fn new(rng: &mut Rng, dim: usize, cells: usize, replicas: usize) -> Self {
        Self {
            dim,
            cells,
            replicas,
            a: rng.vec(cells * dim, -0.5, 0.5),
            beta: rng.vec(cells, -0.5, 0.5),
            k: rng.vec(cells, -0.5, 0.5),
        }
    }
    fn value(&self, mu: &[f64], s: &[f64], c: usize) -> f64 {
        let mean_s = (0..self.replicas)
            .map(|r| s[r * self.cells + c])
            .sum::<f64>()
            / self.replicas as f64;
        let lin: f64 = (0..self.dim)
            .map(|j| self.a[c * self.dim + j] * mu[j])
            .sum();
        (lin + self.beta[c] * mean_s + self.k[c]).exp()
    }
}
impl Precision for ExpPrecision {
    fn cells(&self) -> usize {
        self.cells
    }
    fn precision(&self, mu: &[f64], s: &[f64], out: &mut [f64]) -> ComponentResult {
        for (c, o) in out.iter_mut().enumerate() {
            *o = self.value(mu, s, c);
        }
        Ok(())
    }
    fn precision_vjp_belief(
        &self,
        mu: &[f64],
        s: &[f64],
        w: &[f64],
        rows: usize,
        out: &mut [f64],
    ) -> ComponentResult {
        out.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..self.cells {
            let p = self.value(mu, s, c);
            for r in 0..rows {
                for j in 0..self.dim {
                    out[r * self.dim + j] += w[r * self.cells + c] * p * self.a[c * self.dim + j];
                }
            }
        }
        Ok(())
    }
    fn precision_vjp_sense(
        &self,
        mu: &[f64],
        s: &[f64],
        w: &[f64],
        out: &mut [f64],
    ) -> ComponentResult {
        out.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..self.cells {
            let p = self.value(mu, s, c);
            for r in 0..self.replicas {
                out[r * self.cells + c] += w[c] * p * self.beta[c] / self.replicas as f64;
            }
        }
        Ok(())
    }
}

/// f_k(mu) = tanh(M_k mu) + c_k.
struct TanhDynamics {
    dim: usize,
    m: Vec<Vec<f64>>,
    c: Vec<Vec<f64>>,
    gamma: Vec<Vec<f64>>,
}
impl TanhDynamics {
    fn new(rng: &mut Rng, dim: usize, terms: usize) -> Self {
        Self {
            dim,
            m: (0..terms).map(|_| rng.vec(dim * dim, -1.0, 1.0)).collect(),
            c: (0..terms).map(|_| rng.vec(dim, -0.5, 0.5)).collect(),
            gamma: (0..terms).map(|_| rng.vec(dim, 0.1, 2.0)).collect(),
        }
    }
    fn pre(&self, k: usize, mu: &[f64], i: usize) -> f64 {
        (0..self.dim)
            .map(|j| self.m[k][i * self.dim + j] * mu[j])
            .sum()
    }
}
impl Dynamics for TanhDynamics {
    fn dim(&self) -> usize {
        self.dim
    }
    fn terms(&self) -> usize {
        self.m.len()
    }
    fn precision(&self, term: usize) -> &[f64] {
        &self.gamma[term]
    }
    fn flow(&self, k: usize, _b: usize, mu: &[f64], out: &mut [f64]) -> ComponentResult {
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.pre(k, mu, i).tanh() + self.c[k][i];
        }
        Ok(())
    }
    fn flow_vjp(
        &self,
        k: usize,
        _b: usize,
        mu: &[f64],
        v: &[f64],
        out: &mut [f64],
    ) -> ComponentResult {
        out.iter_mut().for_each(|o| *o = 0.0);
        for i in 0..self.dim {
            let t = self.pre(k, mu, i).tanh();
            for j in 0..self.dim {
                out[j] += self.m[k][i * self.dim + j] * (1.0 - t * t) * v[i];
            }
        }
        Ok(())
    }
}

struct Setup {
    model: GenerativeModel,
    beliefs: Beliefs,
    senses: Vec<Vec<f64>>,
}

fn setup(
    seed: u64,
    dim: usize,
    orders: usize,
    cells: usize,
    replicas: usize,
    batch: usize,
) -> Setup {
    let mut rng = Rng(seed);
    let mut model = GenerativeModel::new(orders, dim).unwrap();
    let shapes = [(cells, replicas), (cells + 1, 1)];
    let mut senses = Vec::new();
    for (n, &(c, r)) in shapes.iter().enumerate() {
        model
            .add_channel(ChannelTerm {
                name: format!("ch{n}"),
                channel: Box::new(TanhChannel::new(&mut rng, dim, c, r)),
                precision: Box::new(ExpPrecision::new(&mut rng, dim, c, r)),
                weight: rng.uniform(0.5, 1.5),
            })
            .unwrap();
        senses.push(rng.vec(batch * c * r, -1.0, 1.0));
    }
    for d in 0..orders - 1 {
        model
            .add_dynamics(DynamicsTerm {
                name: format!("dyn{d}"),
                order: d,
                dynamics: Box::new(TanhDynamics::new(&mut rng, dim, 2)),
            })
            .unwrap();
    }
    let beliefs =
        Beliefs::from_flat(batch, orders, dim, rng.vec(batch * orders * dim, -1.0, 1.0)).unwrap();
    Setup {
        model,
        beliefs,
        senses,
    }
}

fn refs(v: &[Vec<f64>]) -> Vec<&[f64]> {
    v.iter().map(|s| s.as_slice()).collect()
}

// Central differences in f64 with step h = 1e-5: the truncation error is
// O(h^2 |F'''|) ~ 1e-10 for these O(1)-curvature stand-ins and the round-off
// O(eps |F| / h) ~ 1e-16 * 1e2 / 1e-5 = 1e-9, so 1e-6 relative to
// max(1, |gradient|) leaves three orders of margin yet catches any missing
// or mis-scaled term (those are O(1e-2) or larger).
const H: f64 = 1e-5;
const TOL: f64 = 1e-6;

use aif_testkit::record_error;

proptest! {
    #![proptest_config(aif_testkit::proptest_config(256))]

    #[test]
    fn exact_belief_update_is_minus_free_energy_gradient(
        seed in any::<u64>(), dim in 1usize..6, orders in 1usize..4,
        cells in 1usize..6, replicas in 1usize..4,
    ) {
        let batch = 2;
        let Setup { mut model, beliefs, senses } = setup(seed, dim, orders, cells, replicas, batch);
        let senses = refs(&senses);
        let rules = UpdateRules::exact(dim, 0.1);
        model.begin_step(&beliefs).unwrap();
        let mut update = beliefs.clone();
        model.belief_update(&beliefs, &senses, &rules, &mut update).unwrap();
        for b in 0..batch {
            let mut shifted = vec![0.0; orders * dim];
            shift(beliefs.sample(b), orders, &mut shifted);
            for i in 0..orders * dim {
                let mut plus = beliefs.clone();
                plus.sample_mut(b)[i] += H;
                let mut minus = beliefs.clone();
                minus.sample_mut(b)[i] -= H;
                let fp = model.free_energy(&plus, &senses).unwrap()[b];
                let fm = model.free_energy(&minus, &senses).unwrap()[b];
                let minus_grad = -(fp - fm) / (2.0 * H);
                let analytic = update.sample(b)[i] - shifted[i];
                let err = (analytic - minus_grad).abs() / minus_grad.abs().max(1.0);
                record_error("filtering -dF/dmu", err);
                prop_assert!(err < TOL, "sample {b} entry {i}: update {analytic} vs -dF/dmu {minus_grad}");
            }
        }
    }
}

/// Under the reference rules the attention terms are the mean trace term and
/// the colour-mean error term of MODEL.md section 6, times the gains.
#[test]
fn reference_rules_reduce_attention_terms_as_specified() {
    let (dim, cells, replicas) = (4, 5, 3);
    let mut rng = Rng(7);
    let precision = ExpPrecision::new(&mut rng, dim, cells, replicas);
    let mut channel = TanhChannel::new(&mut rng, dim, cells, replicas);
    let mu = rng.vec(dim, -1.0, 1.0);
    let sense = rng.vec(cells * replicas, -1.0, 1.0);
    let mut model = GenerativeModel::new(2, dim).unwrap();
    model
        .add_channel(ChannelTerm {
            name: "vision".into(),
            channel: Box::new(TanhChannel {
                dim,
                cells,
                replicas,
                w: channel.w.clone(),
                c: channel.c.clone(),
            }),
            precision: Box::new(ExpPrecision {
                dim,
                cells,
                replicas,
                a: precision.a.clone(),
                beta: precision.beta.clone(),
                k: precision.k.clone(),
            }),
            weight: 1.0,
        })
        .unwrap();
    let beliefs = Beliefs::single(&[&mu, &vec![0.0; dim]]).unwrap();
    let trace_gain = [1.0, 0.1, 0.01, 1.0];
    let error_gain = [0.001, 1.0, 1.0, 0.5];
    let mut rules = UpdateRules::for_convention(Convention::Reference, dim, 0.4);
    for j in 0..dim {
        rules = rules.with_damper(j, trace_gain[j], error_gain[j]);
    }
    assert_eq!(rules.clip, Some(0.25));
    let mut update = beliefs.clone();
    model
        .belief_update(&beliefs, &[&sense], &rules, &mut update)
        .unwrap();

    // Expected, written out from the specification.
    let mut pred = vec![0.0; cells * replicas];
    channel.predict(&mu, 1, &mut pred).unwrap();
    let e: Vec<f64> = sense.iter().zip(&pred).map(|(s, p)| s - p).collect();
    let mut pi = vec![0.0; cells];
    precision.precision(&mu, &sense, &mut pi).unwrap();
    let up: Vec<f64> = (0..cells * replicas)
        .map(|i| pi[i % cells] * e[i])
        .collect();
    let mut lik = vec![0.0; dim];
    channel.vjp(&mu, &up, 1, &mut lik).unwrap();
    for j in 0..dim {
        let mut trace = 0.0;
        let mut error = 0.0;
        for c in 0..cells {
            let dpi = pi[c] * precision.a[c * dim + j];
            trace += 0.5 * dpi / pi[c] / cells as f64;
            let ebar = (0..replicas).map(|r| e[r * cells + c]).sum::<f64>() / replicas as f64;
            error += -0.5 * ebar * ebar * dpi;
        }
        let expected = lik[j] + trace_gain[j] * trace + error_gain[j] * error;
        let got = update.order(0, 0)[j];
        assert!(
            (got - expected).abs() < 1e-12,
            "entry {j}: {got} vs {expected}"
        );
    }
}

#[test]
fn integration_clips_then_bounds() {
    let rules = UpdateRules::for_convention(Convention::Reference, 2, 0.4).with_bound(1, 0.1, 1.0);
    let mut values = vec![0.0, 0.5, 0.0, 0.0];
    integrate(&mut values, &[10.0, 10.0, -0.1, 0.0], 2, 2, &rules).unwrap();
    assert!((values[0] - 0.1).abs() < 1e-15, "0.4 * clip(10) = 0.1");
    assert!((values[1] - 0.6).abs() < 1e-15);
    assert!((values[2] + 0.04).abs() < 1e-15);
    let mut values = vec![0.0, 0.95, 0.0, 0.0];
    integrate(&mut values, &[0.0, 0.25, 0.0, 0.0], 2, 2, &rules).unwrap();
    assert_eq!(values[1], 1.0, "bounded above");
}

/// The whole-state clip acts on every entry of every order after the Euler
/// step, and a bound in all orders clamps the entry's velocity too, after
/// the whole-state clip (MODEL.md section 6: clip the belief, then `A`).
#[test]
fn state_clip_and_all_order_bounds() {
    let rules = UpdateRules::exact(2, 1.0)
        .with_state_clip(Some(1.0))
        .with_bound_in(1, 0.1, 0.5, BoundOrders::All);
    // Two samples of two orders of two entries: [mu0, mu1, mu0', mu1'].
    let mut values = vec![0.75, 0.0, -0.75, 0.0, 0.0, 0.75, 0.0, -3.0];
    let update = [0.5, 0.0, -0.5, 0.0, -2.0, 0.0, 0.3, 0.0];
    integrate(&mut values, &update, 2, 2, &rules).unwrap();
    assert_eq!(values, vec![1.0, 0.1, -1.0, 0.1, -1.0, 0.5, 0.3, 0.1]);
    // Without the clip and with a 0-th order bound, velocities are free.
    let rules = UpdateRules::exact(2, 1.0).with_bound(1, 0.1, 0.5);
    let mut values = vec![0.75, 0.0, -0.75, -3.0];
    integrate(&mut values, &[0.5, 0.0, -0.5, 0.0], 2, 2, &rules).unwrap();
    assert_eq!(values, vec![1.25, 0.1, -1.25, -3.0]);
    // A non-positive clip is refused.
    let bad = UpdateRules::exact(2, 1.0).with_state_clip(Some(0.0));
    assert!(integrate(&mut values, &[0.0; 4], 2, 2, &bad).is_err());
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let Setup {
        mut model,
        beliefs,
        senses,
    } = setup(3, 3, 2, 4, 3, 2);
    let rules = UpdateRules::exact(3, 0.1);
    let mut update = beliefs.clone();
    // NaN in a sense.
    let mut nan = senses.clone();
    nan[0][5] = f64::NAN;
    let err = model
        .belief_update(&beliefs, &refs(&nan), &rules, &mut update)
        .unwrap_err();
    assert!(matches!(err, FilteringError::NonFinite { .. }), "{err}");
    assert!(err.to_string().contains("sense of channel 'ch0'"), "{err}");
    // Sense of the wrong length.
    let mut short = senses.clone();
    short[1].pop();
    let err = model.free_energy(&beliefs, &refs(&short)).unwrap_err();
    assert!(
        matches!(err, FilteringError::DimensionMismatch { .. }),
        "{err}"
    );
    // Wrong number of senses.
    assert!(model.free_energy(&beliefs, &refs(&senses[..1])).is_err());
    // Beliefs of another size.
    let other = Beliefs::zeros(2, 2, 4).unwrap();
    assert!(model.free_energy(&other, &refs(&senses)).is_err());
    // Non-finite beliefs and bad rules.
    assert!(Beliefs::from_flat(1, 1, 2, vec![0.0, f64::INFINITY]).is_err());
    let mut bad = rules.clone();
    bad.dt = -1.0;
    assert!(model
        .belief_update(&beliefs, &refs(&senses), &bad, &mut update)
        .is_err());
    bad = rules.clone();
    bad.trace_gain.pop();
    assert!(model
        .belief_update(&beliefs, &refs(&senses), &bad, &mut update)
        .is_err());
    // Unknown convention names.
    assert!("exactly".parse::<Convention>().is_err());
    assert_eq!(
        "Reference".parse::<Convention>().unwrap(),
        Convention::Reference
    );
}

#[test]
fn retain_drops_finished_samples() {
    let mut b = Beliefs::from_flat(3, 1, 2, vec![1.0, 1.0, 2.0, 2.0, 3.0, 3.0]).unwrap();
    b.retain(&[true, false, true]).unwrap();
    assert_eq!(b.batch(), 2);
    assert_eq!(b.as_slice(), &[1.0, 1.0, 3.0, 3.0]);
}

#[test]
fn append_copies_forks_samples_and_rejects_unknown_ones() {
    let mut b = Beliefs::from_flat(2, 2, 1, vec![1.0, 10.0, 2.0, 20.0]).unwrap();
    b.append_copies(&[1, 0, 1]).unwrap();
    assert_eq!(b.batch(), 5);
    assert_eq!(
        b.as_slice(),
        &[1.0, 10.0, 2.0, 20.0, 2.0, 20.0, 1.0, 10.0, 2.0, 20.0]
    );
    let before = b.clone();
    assert!(b.append_copies(&[0, 5]).is_err());
    assert_eq!(b, before, "a rejected fork leaves the batch unchanged");
}
