//! Tracking a 1-D target with generalized filtering, using only
//! `aif-filtering` and a hand-written generative model (no decoder, no
//! images).
//!
//! A target oscillates, `x(t) = A sin(w t)`, and the agent senses its
//! position with Gaussian noise (explicit seed, inline RNG). The agent's
//! generative model knows the kind of motion (a harmonic oscillator of
//! angular frequency `w`) but not its phase or amplitude; its belief starts
//! at rest at 0. Every step descends the free energy
//! ([`GenerativeModel::step`] with [`UpdateRules::exact`]). The program
//! prints a table of the true position, the sense, the believed position and
//! velocity and the free energy, then the RMS tracking error, and exits with
//! an error if that error is not below the sense noise (so it doubles as a
//! check).
//!
//! Run:
//!
//! ```text
//! cargo run --release -p aif-filtering --example track_1d [-- --seed N]
//! ```
//!
//! # Generalized coordinates here
//!
//! The hidden state is `x = (p, v)`: position and velocity of the target.
//! The belief holds it in generalized coordinates of motion (SPM's DEM
//! convention), `mu~ = (mu, mu', mu'', mu''')`, each order a `(p, v)` pair:
//!
//! * `mu = (mu_p, mu_v)`: the believed position and velocity *now*;
//! * `mu' = (mu_p', mu_v')`: the believed *rate of change* of those (`mu_p'`
//!   is the belief about `dp/dt`, so it is the tracker's velocity estimate;
//!   `mu_v'` is about `dv/dt`); `mu''`, `mu'''`: the rates of change of
//!   those. They are beliefs in their own right, not differences of `mu`
//!   over time.
//!
//! The generative model has two parts:
//!
//! * a sense `s = p + noise`: an identity channel on `mu_p` with constant
//!   precision `Pi = 1 / sigma^2`; sensory error `e_s = s - mu_p`;
//! * dynamics `x' = f(x) = J x = (v, -w^2 p)`: velocity drives position, a
//!   spring pulls the velocity back. In generalized coordinates the flow
//!   predicts each order from the one below, `mu^[d+1] = J mu^[d]` (exact for
//!   a linear flow), one [`DynamicsTerm`] per link, with errors
//!   `e_d = mu^[d+1] - J mu^[d]` of precision `Gamma`.
//!
//! Free energy (constants dropped):
//! `F = 1/2 [Pi e_s^2 - ln Pi] + sum_d 1/2 [e_d^T Gamma e_d - ln|Gamma|]`.
//!
//! The belief update is `mu~_dot = D mu~ - dF/dmu~`, where `D` shifts the
//! orders up (`D (mu, mu', mu'', mu''') = (mu', mu'', mu''', 0)`): the
//! believed position moves at the believed rate `mu_p'` even with no error,
//! and the gradient corrects every order:
//!
//! ```text
//! mu^[d]_dot = mu^[d+1] + J^T Gamma e_d - Gamma e_(d-1)   (+ Pi e_s on mu_p)
//! ```
//!
//! (`mu^[4] = 0`, `e_(-1)` and `e_3` do not exist; [`GenerativeModel`]
//! assembles exactly these sums from the channel and the dynamics terms.)
//!
//! The sense only reaches `mu_p`; the dynamics carry the evidence on to the
//! velocity (`mu_p -> mu_v' -> mu_v -> mu_p'`), which is why the velocity
//! belief converges although velocity is never sensed. The top order is
//! believed constant (`D` gives it 0); with `w < 1` its true motion (of size
//! `w^4`) is small, so four orders describe the sinusoid well (with only two
//! the velocity estimate lags badly).

use aif_filtering::{
    Beliefs, ChannelTerm, ComponentResult, Dynamics, DynamicsTerm, GenerativeModel,
    IdentityChannel, Precision, UpdateRules,
};
use std::error::Error;
use std::process::ExitCode;

/// Target amplitude and angular frequency (rad/s; period 12.6 s).
const AMPLITUDE: f64 = 1.0;
const OMEGA: f64 = 0.5;
/// Temporal orders of the belief (position/velocity, their rates, ...).
const ORDERS: usize = 4;
/// Standard deviation of the position sense.
const SENSE_STD: f64 = 0.2;
/// Precision of the dynamics errors (position, velocity entries).
const GAMMA: [f64; 2] = [4.0, 4.0];
/// Euler step (s), number of steps (40 s), print every this many steps.
const DT: f64 = 0.01;
const STEPS: usize = 4000;
const PRINT_EVERY: usize = 200;
/// Default seed of the sense noise.
const SEED: u64 = 7;

/// Belief entries of the state.
const P: usize = 0;
const V: usize = 1;

/// A constant, belief- and sense-independent precision on `cells` cells.
struct ConstantPrecision {
    cells: usize,
    value: f64,
}

impl Precision for ConstantPrecision {
    fn cells(&self) -> usize {
        self.cells
    }
    fn precision(&self, _mu: &[f64], _sense: &[f64], out: &mut [f64]) -> ComponentResult {
        out.iter_mut().for_each(|p| *p = self.value);
        Ok(())
    }
    fn precision_vjp_belief(
        &self,
        _: &[f64],
        _: &[f64],
        _: &[f64],
        _: usize,
        out: &mut [f64],
    ) -> ComponentResult {
        out.iter_mut().for_each(|v| *v = 0.0);
        Ok(())
    }
    fn precision_vjp_sense(
        &self,
        _: &[f64],
        _: &[f64],
        _: &[f64],
        out: &mut [f64],
    ) -> ComponentResult {
        out.iter_mut().for_each(|v| *v = 0.0);
        Ok(())
    }
    // Constant: the filtering layer then skips the attention terms.
    fn depends_on_belief(&self) -> bool {
        false
    }
    fn depends_on_sense(&self) -> bool {
        false
    }
}

/// The harmonic oscillator `f(p, v) = (v, -w^2 p)`, predicting order `d + 1`
/// from order `d`, with one flow (`terms() == 1`).
struct Oscillator {
    omega2: f64,
    gamma: [f64; 2],
}

impl Dynamics for Oscillator {
    fn dim(&self) -> usize {
        2
    }
    fn terms(&self) -> usize {
        1
    }
    fn precision(&self, _term: usize) -> &[f64] {
        &self.gamma
    }
    fn flow(&self, _term: usize, _sample: usize, mu: &[f64], out: &mut [f64]) -> ComponentResult {
        out[P] = mu[V];
        out[V] = -self.omega2 * mu[P];
        Ok(())
    }
    /// `(df/dmu)^T u` with `df/dmu = [[0, 1], [-w^2, 0]]`.
    fn flow_vjp(
        &self,
        _term: usize,
        _sample: usize,
        _mu: &[f64],
        u: &[f64],
        out: &mut [f64],
    ) -> ComponentResult {
        out[P] = -self.omega2 * u[V];
        out[V] = u[P];
        Ok(())
    }
}

/// splitmix64: a tiny deterministic generator, enough for example noise.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `(0, 1]` (never 0, so `ln` below is finite).
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal by Box-Muller (one of the pair; simplicity over speed).
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

fn parse_seed() -> Result<u64, Box<dyn Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.as_slice() {
        [] => Ok(SEED),
        [flag, n] if flag == "--seed" => n
            .parse()
            .map_err(|e| format!("--seed: '{n}' is not an unsigned integer ({e})").into()),
        _ => Err(format!("usage: track_1d [--seed N] (got {args:?})").into()),
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn Error>> {
    let seed = parse_seed()?;
    let mut rng = SplitMix64(seed);

    // ORDERS orders (mu, mu', ...) of a two-entry state (p, v).
    let mut model = GenerativeModel::new(ORDERS, 2)?;
    model.add_channel(ChannelTerm {
        name: "position".into(),
        // g(mu) = mu_p: the sense predicts the believed position.
        channel: Box::new(IdentityChannel::new(2, vec![P])?),
        // The model's precision matches the true noise.
        precision: Box::new(ConstantPrecision {
            cells: 1,
            value: 1.0 / (SENSE_STD * SENSE_STD),
        }),
        weight: 1.0,
    })?;
    // e_d = mu^[d+1] - f(mu^[d]): one term per link between orders.
    for order in 0..ORDERS - 1 {
        model.add_dynamics(DynamicsTerm {
            name: format!("oscillator {order}->{}", order + 1),
            order,
            dynamics: Box::new(Oscillator {
                omega2: OMEGA * OMEGA,
                gamma: GAMMA,
            }),
        })?;
    }
    // Exact rules: mu~_dot = D mu~ - dF/dmu~, Euler step DT, no clipping.
    let rules = UpdateRules::exact(2, DT);

    // The belief starts at rest at 0; the target starts at 0 moving at A w.
    let mut beliefs = Beliefs::zeros(1, ORDERS, 2)?;
    let mut update = beliefs.clone();

    println!(
        "target x = {AMPLITUDE} sin({OMEGA} t), sense noise std {SENSE_STD}, seed {seed}, dt {DT}, \
         {ORDERS} orders"
    );
    println!(
        "{:>6} {:>8} {:>8} {:>8} {:>9} {:>9} {:>9}",
        "t", "true x", "sensed", "mu_p", "mu_p'", "true v", "F"
    );
    let settle = STEPS / 2;
    let (mut sq_pos, mut sq_vel, mut sq_sense) = (0.0, 0.0, 0.0);
    for k in 0..STEPS {
        let t = k as f64 * DT;
        let (x, v) = (
            AMPLITUDE * (OMEGA * t).sin(),
            AMPLITUDE * OMEGA * (OMEGA * t).cos(),
        );
        let s = x + SENSE_STD * rng.normal();
        let sense = [s];

        // F at the current belief and sense (the quantity this step descends).
        model.begin_step(&beliefs)?;
        let free_energy = model.free_energy(&beliefs, &[&sense])?[0];
        if k % PRINT_EVERY == 0 {
            println!(
                "{t:>6.2} {x:>8.3} {s:>8.3} {:>8.3} {:>9.3} {v:>9.3} {free_energy:>9.3}",
                beliefs.order(0, 0)[P],
                beliefs.order(0, 1)[P],
            );
        }
        // Errors after the belief has had half the run to lock on.
        if k >= settle {
            sq_pos += (beliefs.order(0, 0)[P] - x).powi(2);
            sq_vel += (beliefs.order(0, 1)[P] - v).powi(2);
            sq_sense += (s - x).powi(2);
        }

        model.step(&mut beliefs, &[&sense], &rules, &mut update)?;
    }
    let n = (STEPS - settle) as f64;
    let (rms_pos, rms_vel, rms_sense) = (
        (sq_pos / n).sqrt(),
        (sq_vel / n).sqrt(),
        (sq_sense / n).sqrt(),
    );
    println!(
        "RMS over t >= {:.1}: position error {rms_pos:.4} (raw sense {rms_sense:.4}, noise std {SENSE_STD}), \
         velocity error {rms_vel:.4} (velocity RMS {:.4})",
        settle as f64 * DT,
        AMPLITUDE * OMEGA / std::f64::consts::SQRT_2
    );
    // Written so that a NaN error also fails.
    if rms_pos.is_nan() || rms_pos >= SENSE_STD {
        return Err(format!(
            "tracking failed: RMS position error {rms_pos:.4} is not below the sense noise std {SENSE_STD}"
        )
        .into());
    }
    println!("ok: the belief tracks the target better than the raw sense");
    Ok(())
}
