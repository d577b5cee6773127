//! Tests of the intention dynamics, the attend-red-target intention and the
//! layout's update rules.

use aif_filtering::*;
use aif_intentions::*;
use proptest::prelude::*;

/// A constant precision on every cell (stand-in; the real ones live in the
/// precision crate, which this crate must not depend on).
struct Constant(usize, f64);
impl Precision for Constant {
    fn cells(&self) -> usize {
        self.0
    }
    fn precision(&self, _: &[f64], _: &[f64], out: &mut [f64]) -> ComponentResult {
        out.iter_mut().for_each(|v| *v = self.1);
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
    fn depends_on_belief(&self) -> bool {
        false
    }
    fn depends_on_sense(&self) -> bool {
        false
    }
}

/// Smooth stand-in for the decoder: each of 6 "pixels" is sin(z . w_i).
struct SineLatent;
impl SensoryChannel for SineLatent {
    fn belief_dim(&self) -> usize {
        BeliefLayout::DIM
    }
    fn cells(&self) -> usize {
        6
    }
    fn predict(&mut self, beliefs: &[f64], batch: usize, out: &mut [f64]) -> ComponentResult {
        for b in 0..batch {
            let mu = &beliefs[b * 16..(b + 1) * 16];
            for i in 0..6 {
                out[b * 6 + i] = (0..8)
                    .map(|j| mu[5 + j] * ((i * 8 + j) as f64 * 0.37).sin())
                    .sum::<f64>()
                    .sin();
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
        out.iter_mut().for_each(|v| *v = 0.0);
        for b in 0..batch {
            let mu = &beliefs[b * 16..(b + 1) * 16];
            for i in 0..6 {
                let z: f64 = (0..8)
                    .map(|j| mu[5 + j] * ((i * 8 + j) as f64 * 0.37).sin())
                    .sum();
                for j in 0..8 {
                    out[b * 16 + 5 + j] +=
                        z.cos() * ((i * 8 + j) as f64 * 0.37).sin() * up[b * 6 + i];
                }
            }
        }
        Ok(())
    }
}

fn paper_model() -> GenerativeModel {
    let mut model = GenerativeModel::new(2, BeliefLayout::DIM).unwrap();
    for (name, idx) in [("cue", vec![0, 1, 2]), ("proprioception", vec![3, 4])] {
        let n = idx.len();
        model
            .add_channel(ChannelTerm {
                name: name.into(),
                channel: Box::new(IdentityChannel::new(16, idx).unwrap()),
                precision: Box::new(Constant(n, 0.5)),
                weight: 1.0,
            })
            .unwrap();
    }
    model
        .add_channel(ChannelTerm {
            name: "vision".into(),
            channel: Box::new(SineLatent),
            precision: Box::new(Constant(6, 2.0)),
            weight: 1.0,
        })
        .unwrap();
    model
        .add_dynamics(DynamicsTerm {
            name: "intentions".into(),
            order: 0,
            dynamics: Box::new(IntentionConfig::default().build().unwrap()),
        })
        .unwrap();
    model
}

use aif_testkit::record_error;

fn belief_strategy() -> impl Strategy<Value = Vec<f64>> {
    (
        prop::collection::vec(-1.0f64..1.0, 3),
        prop::collection::vec(-30.0f64..30.0, 2),
        prop::collection::vec(-1.5f64..1.5, 8),
        0.1f64..1.0,
        prop::collection::vec(-1.0f64..1.0, 2),
        prop::collection::vec(-0.5f64..0.5, 16),
    )
        .prop_map(|(cue, cam, z, a, f, vel)| {
            let mut v: Vec<f64> = cue
                .into_iter()
                .chain(cam)
                .chain(z)
                .chain([a])
                .chain(f)
                .collect();
            v.extend(vel);
            v
        })
}

proptest! {
    #![proptest_config(aif_testkit::proptest_config(256))]

    /// With the intention targets frozen at the step's start (MODEL.md
    /// section 5), the exact belief update is -dF/dmu~ (minus the shift).
    /// Central differences, h = 1e-6: F is O(10^2..10^3) here (camera errors
    /// of tens of degrees), so round-off is ~1e-16 * 1e3 / 1e-6 = 1e-7 and
    /// truncation ~h^2 = 1e-12; tolerance 1e-5 relative to max(1, |grad|).
    #[test]
    fn exact_update_with_intentions_is_minus_gradient(
        s1 in belief_strategy(), s2 in belief_strategy(),
        senses in prop::collection::vec(-1.0f64..1.0, 22),
    ) {
        let mut model = paper_model();
        let beliefs = Beliefs::from_flat(2, 2, 16, s1.into_iter().chain(s2).collect()).unwrap();
        let cue = &senses[0..6];
        let prop = [senses[6] * 30.0, senses[7] * 30.0, senses[8] * 30.0, senses[9] * 30.0];
        let vision = &senses[10..22];
        let senses: [&[f64]; 3] = [cue, &prop, vision];
        let rules = BeliefLayout::update_rules(Convention::Exact, 0.4);
        model.begin_step(&beliefs).unwrap();
        let mut update = beliefs.clone();
        model.belief_update(&beliefs, &senses, &rules, &mut update).unwrap();
        let h = 1e-6;
        for b in 0..2 {
            let mut shifted = vec![0.0; 32];
            shift(beliefs.sample(b), 2, &mut shifted);
            for i in 0..32 {
                let mut p = beliefs.clone();
                p.sample_mut(b)[i] += h;
                let mut m = beliefs.clone();
                m.sample_mut(b)[i] -= h;
                let g = -(model.free_energy(&p, &senses).unwrap()[b] - model.free_energy(&m, &senses).unwrap()[b]) / (2.0 * h);
                let a = update.sample(b)[i] - shifted[i];
                record_error("intentions -dF/dmu", (a - g).abs() / g.abs().max(1.0));
                prop_assert!((a - g).abs() <= 1e-5 * g.abs().max(1.0), "sample {b} entry {i}: {a} vs {g}");
            }
        }
    }
}

#[test]
fn camera_target_centres_the_believed_sphere() {
    let cam = PinholeAngles::default();
    assert!((cam.focal_px() - 19.07).abs() < 0.01);
    assert_eq!(cam.offset_deg(0.0, 0.0), [0.0, 0.0]);
    // Right of centre -> turn right (negative yaw); below -> look down (positive pitch).
    let [pitch, yaw] = cam.offset_deg(0.5, 0.5);
    let expected = (8.0f64).atan2(cam.focal_px()).to_degrees();
    assert!(
        (pitch - expected).abs() < 1e-12 && (yaw + expected).abs() < 1e-12,
        "{pitch} {yaw}"
    );

    let mut mu = vec![0.0; 16];
    mu[BeliefLayout::PITCH_DEG] = 3.0;
    mu[BeliefLayout::Z_U] = 0.5;
    mu[BeliefLayout::Z_V] = 0.5;
    mu[BeliefLayout::Z_PRESENCE] = 0.5;
    let mut h = vec![0.0; 16];
    AttendRedTarget::new(AttendRedConfig::default()).target(&mu, &mut h);
    assert!((h[BeliefLayout::PITCH_DEG] - (3.0 + expected)).abs() < 1e-12);
    assert!((h[BeliefLayout::YAW_DEG] + expected).abs() < 1e-12);
}

#[test]
fn camera_target_waits_for_a_present_sphere() {
    let expected = (8.0f64)
        .atan2(PinholeAngles::default().focal_px())
        .to_degrees();
    let mut mu = vec![0.0; 16];
    mu[BeliefLayout::PITCH_DEG] = 3.0;
    mu[BeliefLayout::YAW_DEG] = -2.0;
    mu[BeliefLayout::Z_U] = 0.5;
    mu[BeliefLayout::Z_V] = 0.5;
    let mut h = vec![0.0; 16];
    let waits = AttendRedTarget::new(AttendRedConfig::default());
    let eager = AttendRedTarget::new(AttendRedConfig {
        camera_waits_for_presence: false,
        ..AttendRedConfig::default()
    });
    // At and below presence 0 the waiting camera holds its pose (the
    // reference turns only toward a sphere believed visible, z2 > 0).
    for presence in [-1.0, -0.2, 0.0] {
        mu[BeliefLayout::Z_PRESENCE] = presence;
        waits.target(&mu, &mut h);
        assert_eq!(
            [h[BeliefLayout::PITCH_DEG], h[BeliefLayout::YAW_DEG]],
            [3.0, -2.0],
            "presence {presence}"
        );
        eager.target(&mu, &mut h);
        assert!((h[BeliefLayout::PITCH_DEG] - (3.0 + expected)).abs() < 1e-12);
        assert!((h[BeliefLayout::YAW_DEG] - (-2.0 - expected)).abs() < 1e-12);
    }
    mu[BeliefLayout::Z_PRESENCE] = 0.01;
    waits.target(&mu, &mut h);
    assert!((h[BeliefLayout::PITCH_DEG] - (3.0 + expected)).abs() < 1e-12);
    assert!((h[BeliefLayout::YAW_DEG] - (-2.0 - expected)).abs() < 1e-12);
}

#[test]
fn focus_and_latent_targets_follow_the_reference_rules() {
    let intention = AttendRedTarget::new(AttendRedConfig::default());
    let mut mu = vec![0.0; 16];
    mu[BeliefLayout::CUE_U] = 0.6;
    mu[BeliefLayout::CUE_V] = -0.4;
    mu[BeliefLayout::FOCUS_U] = 0.1;
    mu[BeliefLayout::FOCUS_V] = 0.2;
    mu[BeliefLayout::FOCUS_AMPLITUDE] = 0.8;
    mu[BeliefLayout::Z_U] = -0.2;
    mu[BeliefLayout::Z_PRESENCE] = 0.3;
    mu[8] = 0.7; // z3: a free latent keeps its value
    let mut h = vec![0.0; 16];
    // Cue off (strength 0.05 <= 0.1): the focus centre holds.
    mu[BeliefLayout::CUE_STRENGTH] = 0.05;
    intention.target(&mu, &mut h);
    assert_eq!([h[14], h[15]], [0.1, 0.2]);
    assert!((h[13] - (0.1 * 0.05 - 0.05 * 0.8)).abs() < 1e-15);
    // Cue on: the focus centre is pulled to the cue.
    mu[BeliefLayout::CUE_STRENGTH] = 1.0;
    intention.target(&mu, &mut h);
    assert_eq!([h[14], h[15]], [0.6, -0.4]);
    let w_cue = 0.3f64.exp() / (1.0f64.exp() + 0.3f64.exp());
    assert!((h[BeliefLayout::Z_U] - ((1.0 - w_cue) * -0.2 + w_cue * 0.6)).abs() < 1e-12);
    assert_eq!(h[8], 0.7);
    assert_eq!(&h[0..3], &mu[0..3], "no intention error on the cue");
}

#[test]
fn reference_rules_are_those_of_model_section_6() {
    let r = BeliefLayout::update_rules(Convention::Reference, 0.4);
    assert_eq!(r.trace, TraceRule::MeanOverCells);
    assert_eq!(r.error, ErrorRule::ReplicaMeanSquared);
    assert_eq!(r.clip, Some(0.25));
    assert_eq!(r.dt, 0.4);
    for j in 0..16 {
        let (t, e) = match j {
            13 => (0.1, 0.001),
            14 | 15 => (0.01, 1.0),
            _ => (1.0, 1.0),
        };
        assert_eq!((r.trace_gain[j], r.error_gain[j]), (t, e), "entry {j}");
    }
    let a_bound = |orders| Bound {
        entry: 13,
        lo: 0.1,
        hi: 1.0,
        orders,
    };
    assert_eq!(r.bounds, vec![a_bound(BoundOrders::Position)]);
    let both = BeliefLayout::update_rules_with(Convention::Reference, 0.4, BoundOrders::All);
    assert_eq!(both.bounds, vec![a_bound(BoundOrders::All)]);
    let x = BeliefLayout::update_rules(Convention::Exact, 0.4);
    assert_eq!(
        (x.trace, x.error, x.clip),
        (TraceRule::Sum, ErrorRule::Sum, None)
    );
    assert!(x.trace_gain.iter().chain(&x.error_gain).all(|g| *g == 1.0));
    assert_eq!(
        x.bounds,
        vec![a_bound(BoundOrders::Position)],
        "A is clipped to [0.1, 1] in both"
    );
}

#[test]
fn precisions_follow_the_active_intention() {
    let dynamics = IntentionConfig::default().build().unwrap();
    let g = dynamics.precision(0);
    assert_eq!(g.len(), 16);
    for (j, v) in g.iter().enumerate() {
        let expected = if (5..13).contains(&j) { 0.1 } else { 1.0 };
        assert_eq!(*v, expected);
    }
    struct Stay;
    impl Intention for Stay {
        fn name(&self) -> &str {
            "stay"
        }
        fn target(&self, mu: &[f64], out: &mut [f64]) {
            out.copy_from_slice(mu)
        }
    }
    let mut two = IntentionConfig::default()
        .build()
        .unwrap()
        .with(Box::new(Stay));
    assert_eq!(two.precision(1), &[1e-10; 16][..]);
    two.set_active(1).unwrap();
    assert_eq!(two.precision(0), &[1e-10; 16][..]);
    assert!(two.set_active(2).is_err());
}

#[test]
fn misuse_is_an_error_not_a_panic() {
    let mut d = IntentionConfig::default().build().unwrap();
    let mut out = vec![0.0; 16];
    assert!(
        d.flow(0, 0, &[0.0; 16], &mut out).is_err(),
        "flow before begin_step"
    );
    assert!(
        d.begin_step(&[0.0; 10], 2, 1).is_err(),
        "wrong belief length"
    );
    let bad = IntentionConfig {
        gain: f64::NAN,
        ..Default::default()
    };
    assert!(bad.build().is_err());
    let bad = IntentionConfig {
        inactive_precision: 0.0,
        ..Default::default()
    };
    assert!(bad.build().is_err());
}
