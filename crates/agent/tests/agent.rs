//! The composed agent: exact gradients through the whole model, batching,
//! configuration and input errors (with the analytic stand-in decoder).

use aif_agent::*;
use aif_filtering::{shift, Beliefs, Convention};
use aif_intentions::BeliefLayout as L;
use proptest::prelude::*;

fn exact_config() -> AgentConfig {
    AgentConfig {
        convention: Convention::Exact,
        ..AgentConfig::default()
    }
}

/// A grey image with a soft red blob at normalized (u, v) of strength s.
fn blob_image(u: f64, v: f64, s: f64) -> Vec<f32> {
    let mut d = SoftSphereDecoder::new(0.15, 4.0);
    let mut out = vec![0.0f32; 3072];
    let mut z = [0.0f32; 8];
    z[0] = u as f32;
    z[1] = v as f32;
    z[2] = s as f32;
    d.decode(&z, 1, &mut out).unwrap();
    out
}

proptest! {
    #![proptest_config(aif_testkit::proptest_config(64))]

    /// The whole paper model under the exact convention: belief update minus
    /// the shift equals -dF/dmu~ by central differences (intention targets
    /// frozen). 64 cases (each differentiates 32 entries through 1024-pixel
    /// channels). The decoder channel talks f32 to the network, so the
    /// analytic VJP carries f32 rounding (~1e-7 relative per term, ~1e-4 of
    /// the result after 3072-term sums) and F is computed from f32 pixels.
    /// With h = 1e-3 a pixel moves by ~5e-3, far above its f32 resolution
    /// (6e-8), so the difference quotient's rounding error is ~1e-5 relative;
    /// its truncation error h^2/6 F''' is ~2e-4 relative for the stand-in's
    /// 0.2-wide blob. Tolerance: 1e-3 relative plus 1e-3 absolute.
    #[test]
    fn exact_agent_update_is_minus_free_energy_gradient(
        z in prop::collection::vec(-0.8f64..0.8, 3), a in 0.1f64..1.0,
        f in prop::collection::vec(-0.8f64..0.8, 2), tu in -0.7f64..0.7, tv in -0.7f64..0.7,
        cam in prop::collection::vec(-10.0f64..10.0, 4), cue in prop::collection::vec(-1.0f64..1.0, 3),
        vel in prop::collection::vec(-0.2f64..0.2, 16),
    ) {
        let config = exact_config();
        let mut model = generative_model(&config, Box::new(SoftSphereDecoder::new(0.2, 4.0))).unwrap();
        let mut mu = vec![0.0; 16];
        mu[L::CUE].copy_from_slice(&cue);
        mu[3] = cam[0];
        mu[4] = cam[1];
        mu[5] = z[0];
        mu[6] = z[1];
        mu[7] = z[2];
        mu[13] = a;
        mu[14] = f[0];
        mu[15] = f[1];
        let beliefs = Beliefs::single(&[&mu, &vel]).unwrap();
        let image: Vec<f64> = blob_image(tu, tv, 2.0).iter().map(|&v| v as f64).collect();
        let senses: [&[f64]; 3] = [&[0.3, -0.2, 1.0], &[cam[2], cam[3]], &image];
        let rules = L::update_rules(Convention::Exact, 0.4);
        model.begin_step(&beliefs).unwrap();
        let mut update = beliefs.clone();
        model.belief_update(&beliefs, &senses, &rules, &mut update).unwrap();
        let mut shifted = vec![0.0; 32];
        shift(beliefs.sample(0), 2, &mut shifted);
        let h = 1e-3;
        for i in 0..32 {
            let mut p = beliefs.clone();
            p.sample_mut(0)[i] += h;
            let mut m = beliefs.clone();
            m.sample_mut(0)[i] -= h;
            let g = -(model.free_energy(&p, &senses).unwrap()[0] - model.free_energy(&m, &senses).unwrap()[0]) / (2.0 * h);
            let got = update.sample(0)[i] - shifted[i];
            prop_assert!((got - g).abs() <= 1e-3 + 1e-3 * g.abs(), "entry {}: update {} vs -dF/dmu {}", i, got, g);
        }
    }
}

proptest! {
    #![proptest_config(aif_testkit::proptest_config(48))]

    /// The top-down action is `-dF/da` through the next proprioceptive
    /// sense: the camera turns by `dt a` degrees a step, so `ds/da = dt I`
    /// and `-dF/da = -dt dF/ds_prop`, which is the reference's formula
    /// `a_dot = -dt pi_prop (s_prop - mu_prop)` (MODEL.md section 6) with its
    /// channel weight 1. Checked in both conventions against central
    /// differences of the agent's own F in the sensed camera angles, after
    /// a few steps of turning. F is quadratic in `s_prop`, so the central
    /// difference is exact up to rounding: F (about 1e3 from the image
    /// term) carries 1e-13 absolute rounding, 5e-11 after dividing by
    /// `2h = 2e-3`; the action's own arithmetic is exact to 1e-15. Tolerance
    /// 1e-7 absolute plus 1e-7 relative; a dropped `dt` moves the result by
    /// 60% and a sign slip by 200%.
    #[test]
    fn top_down_action_is_minus_the_free_energy_gradient_in_the_action(
        pitch in -5.0f64..5.0, yaw in -5.0f64..5.0,
        u in -0.6f64..0.6, v in -0.6f64..0.6,
        steps in 0usize..4, reference in any::<bool>(),
    ) {
        let convention = if reference { Convention::Reference } else { Convention::Exact };
        let image = blob_image(u, v, 3.0);
        let at = |camera_deg: [f64; 2]| {
            vec![SenseFrame { image: &image, camera_deg, cue: [0.0; 3] }]
        };
        let mut agent = standin_agent(AgentConfig { convention, ..AgentConfig::default() });
        agent.init(&at([0.0, 0.0])).unwrap();
        for _ in 0..steps {
            agent.step(&at([0.5 * pitch, 0.5 * yaw]), &[ActionMode::TopDown]).unwrap();
        }
        let before = agent.actions()[0];
        let dt = agent.config().dt;
        let h = 1e-3;
        let mut d_f = [0.0; 2];
        for (k, g) in d_f.iter_mut().enumerate() {
            let (mut plus, mut minus) = ([pitch, yaw], [pitch, yaw]);
            plus[k] += h;
            minus[k] -= h;
            let f_plus = agent.free_energy(&at(plus)).unwrap()[0];
            let f_minus = agent.free_energy(&at(minus)).unwrap()[0];
            *g = (f_plus - f_minus) / (2.0 * h);
        }
        let after = agent.step(&at([pitch, yaw]), &[ActionMode::TopDown]).unwrap()[0];
        let limit = agent.config().action.limit;
        prop_assume!(after.iter().all(|a| a.abs() < limit));
        for k in 0..2 {
            let a_dot = (after[k] - before[k]) / dt;
            let want = -dt * d_f[k];
            prop_assert!(
                (a_dot - want).abs() <= 1e-7 + 1e-7 * want.abs(),
                "{convention}, axis {k}: a_dot {a_dot} against -dt dF/ds {want}"
            );
        }
    }
}

fn frames<'a>(images: &'a [Vec<f32>], cue: [f64; 3]) -> Vec<SenseFrame<'a>> {
    images
        .iter()
        .map(|image| SenseFrame {
            image,
            camera_deg: [0.0, 0.0],
            cue,
        })
        .collect()
}

fn standin_agent(config: AgentConfig) -> Agent {
    Agent::new(
        config,
        Box::new(SoftSphereDecoder::new(0.2, 4.0)),
        Box::new(CentroidEncoder),
    )
    .unwrap()
}

/// Steps three agents (one per action mode) `steps` times in one batch made
/// by `batch_agent`, and each alone in an agent made by `single_agent`, and
/// asserts equal beliefs and actions (bit for bit).
fn assert_batch_equals_single(
    batch_agent: impl Fn() -> Agent,
    single_agent: impl Fn() -> Agent,
    steps: usize,
    what: &str,
) {
    let images: Vec<Vec<f32>> = [(0.3, -0.2), (-0.5, 0.1), (0.0, 0.6)]
        .iter()
        .map(|&(u, v)| blob_image(u, v, 2.0))
        .collect();
    let modes = [ActionMode::None, ActionMode::BottomUp, ActionMode::TopDown];
    let run = |agent: &mut Agent, images: &[Vec<f32>], modes: &[ActionMode]| {
        agent.init(&frames(images, [0.1, 0.1, 1.0])).unwrap();
        for _ in 0..steps {
            agent.step(&frames(images, [0.1, 0.1, 1.0]), modes).unwrap();
        }
    };
    let mut batch = batch_agent();
    run(&mut batch, &images, &modes);
    for (k, image) in images.iter().enumerate() {
        let mut single = single_agent();
        run(&mut single, std::slice::from_ref(image), &modes[k..k + 1]);
        assert_eq!(
            single.beliefs().sample(0),
            batch.beliefs().sample(k),
            "agent {k}, {what}"
        );
        assert_eq!(single.actions()[0], batch.actions()[k], "agent {k}, {what}");
    }
}

/// Agents stepped in one batch follow exactly the trajectories they follow alone.
#[test]
fn batch_equals_single_agents() {
    let make = || standin_agent(AgentConfig::default());
    assert_batch_equals_single(make, make, 20, "stand-in decoder");
}

/// The same with a (small, random) neural decoder, plain and in chunks of 2:
/// the decoder gives a sample the same bits whatever batch it is in, so a
/// trial's numbers do not depend on which other trials run beside it (the
/// lockstep runner's batch shrinks as trials end, down to 1).
#[test]
fn batch_equals_single_agents_with_a_neural_decoder() {
    use aif_decoder::rng::Rng;
    use aif_decoder::{Architecture, Vae};
    let arch = Architecture::new(vec![4, 4, 8, 8, 16], 16, 8).unwrap();
    let vae = Vae::<f32>::random(&arch, &mut Rng::new(2)).unwrap();
    let agent = |chunk: usize| {
        let decoder =
            NeuralDecoder::with_chunk(vae.decoder.clone(), aif_decoder::Par::rayon(2), chunk)
                .unwrap();
        Agent::new(
            AgentConfig::default(),
            Box::new(decoder),
            Box::new(CentroidEncoder),
        )
        .unwrap()
    };
    for chunk in [32, 2] {
        assert_batch_equals_single(
            || agent(chunk),
            || agent(1),
            10,
            &format!("neural decoder in chunks of {chunk}"),
        );
    }
    assert!(NeuralDecoder::with_chunk(vae.decoder.clone(), aif_decoder::Par::Seq, 0).is_err());
}

/// Initialisation follows MODEL.md section 2 and A is clipped after a step.
#[test]
fn init_sets_the_layout_and_amplitude_is_clipped() {
    let images = vec![blob_image(0.25, -0.5, 3.0)];
    let mut agent = standin_agent(AgentConfig::default());
    agent.init(&frames(&images, [0.2, 0.3, 1.0])).unwrap();
    let v = agent.view(0);
    assert_eq!(v.cue_position(), [0.2, 0.3]);
    assert_eq!(v.focus_amplitude(), 2.0, "A = pi_vis = 2 at init");
    assert!((v.target_position()[0] - 0.25).abs() < 0.05 && v.presence() == 1.0);
    assert!(agent.beliefs().order(0, 1).iter().all(|&x| x == 0.0));
    agent
        .step(&frames(&images, [0.2, 0.3, 1.0]), &[ActionMode::None])
        .unwrap();
    assert_eq!(agent.view(0).focus_amplitude(), 1.0, "clipped to [0.1, 1]");
}

/// The belief bounds of the code states (MODEL.md section 10): the
/// whole-belief clip holds every entry of both orders in `[-1, 1]` (the
/// camera belief starts at 10 degrees, the presence at the encoder's 1);
/// the amplitude clipped in all orders holds `mu'[A]` at 0.1 or more, where
/// its 0-th order bound alone lets the intention's pull make it negative.
#[test]
fn whole_belief_clip_and_amplitude_orders() {
    let images = [blob_image(0.25, -0.5, 3.0)];
    let run = |bounds: BeliefBounds| {
        let mut agent = standin_agent(AgentConfig {
            bounds,
            ..AgentConfig::default()
        });
        let f = vec![SenseFrame {
            image: &images[0],
            camera_deg: [10.0, -10.0],
            cue: [0.2, 0.3, 1.0],
        }];
        agent.init(&f).unwrap();
        agent.step(&f, &[ActionMode::None]).unwrap();
        (
            agent.beliefs().order(0, 0).to_vec(),
            agent.beliefs().order(0, 1).to_vec(),
        )
    };
    let clipped = run(BeliefBounds {
        whole_belief_clip: true,
        whole_belief_bound: 1.0,
        amplitude_clip: BoundOrders::All,
    });
    for (k, x) in clipped.0.iter().chain(&clipped.1).enumerate() {
        assert!((-1.0..=1.0).contains(x), "entry {k}: {x}");
    }
    assert_eq!(clipped.1[L::FOCUS_AMPLITUDE], 0.1, "mu'[A] at its floor");
    let free = run(BeliefBounds {
        whole_belief_clip: false,
        whole_belief_bound: 1.0,
        amplitude_clip: BoundOrders::Position,
    });
    assert!(
        free.0[L::PITCH_DEG] > 9.0,
        "no clip: {}",
        free.0[L::PITCH_DEG]
    );
    assert!(
        free.1[L::FOCUS_AMPLITUDE] < 0.0,
        "0-th order bound only: mu'[A] = {}",
        free.1[L::FOCUS_AMPLITUDE]
    );
    assert_eq!(free.0[L::FOCUS_AMPLITUDE], 1.0);
    let bad = AgentConfig {
        bounds: BeliefBounds {
            whole_belief_bound: 0.0,
            ..BeliefBounds::default()
        },
        ..AgentConfig::default()
    };
    let err = bad.validate().unwrap_err();
    assert!(err.to_string().contains("whole_belief_bound"), "{err}");
}

/// Top-down action turns the camera toward a believed target to the right.
#[test]
fn top_down_action_turns_toward_the_target() {
    let images = vec![blob_image(0.6, 0.0, 3.0)];
    let mut agent = standin_agent(AgentConfig::default());
    agent.init(&frames(&images, [0.0; 3])).unwrap();
    let mut a = [0.0; 2];
    for _ in 0..30 {
        a = agent
            .step(&frames(&images, [0.0; 3]), &[ActionMode::TopDown])
            .unwrap()[0];
    }
    assert!(
        a[1] < -0.05,
        "yaw velocity should be negative (turn right): {a:?}"
    );
    let limit = agent.config().action.limit;
    assert!(a.iter().all(|v| v.abs() <= limit));
}

/// Bottom-up action (both conventions) turns toward red off the centre.
#[test]
fn bottom_up_action_turns_toward_red() {
    for convention in [Convention::Reference, Convention::Exact] {
        let images = vec![blob_image(0.5, 0.0, 3.0)];
        let mut agent = standin_agent(AgentConfig {
            convention,
            ..AgentConfig::default()
        });
        let mut empty = standin_agent(AgentConfig {
            convention,
            ..AgentConfig::default()
        });
        // The belief says "nothing there": the red is an error to look at.
        let grey = vec![blob_image(0.0, 0.0, -20.0)];
        agent.init(&frames(&grey, [0.0; 3])).unwrap();
        empty.init(&frames(&grey, [0.0; 3])).unwrap();
        let a = agent
            .step(&frames(&images, [0.0; 3]), &[ActionMode::BottomUp])
            .unwrap()[0];
        println!("{convention}: bottom-up a = {a:?}");
        assert!(a[1] < 0.0, "{convention}: turn right toward the red: {a:?}");
        let b = empty
            .step(&frames(&grey, [0.0; 3]), &[ActionMode::BottomUp])
            .unwrap()[0];
        assert!(b[1].abs() < 1e-9, "{convention}: nothing to look at: {b:?}");
    }
}

#[test]
fn configuration_round_trips_and_names_bad_keys() {
    let config = AgentConfig::default();
    let text = config.to_toml().unwrap();
    assert_eq!(AgentConfig::from_toml(&text).unwrap(), config);
    let err = AgentConfig::from_toml("dt = 0.4\nbogus = 1")
        .unwrap_err()
        .to_string();
    assert!(err.contains("bogus"), "{err}");
    let err = AgentConfig::from_toml("[visual]\nrbf_width = -2.0")
        .unwrap_err()
        .to_string();
    assert!(err.contains("rbf_width"), "{err}");
    let err = AgentConfig::from_toml("[action]\nlimit = 0.0")
        .unwrap_err()
        .to_string();
    assert!(err.contains("action.limit"), "{err}");
    assert!(AgentConfig::from_toml("convention = \"sideways\"").is_err());
}

#[test]
fn bad_input_is_an_error() {
    let images = vec![blob_image(0.0, 0.0, -3.0); 2];
    let mut agent = standin_agent(AgentConfig::default());
    assert!(agent.init(&[]).is_err());
    agent.init(&frames(&images, [0.0; 3])).unwrap();
    assert!(
        agent
            .step(&frames(&images[..1], [0.0; 3]), &[ActionMode::None])
            .is_err(),
        "one frame for two agents"
    );
    let mut nan = images.clone();
    nan[1][7] = f32::NAN;
    let err = agent
        .step(&frames(&nan, [0.0; 3]), &[ActionMode::None; 2])
        .unwrap_err();
    assert!(err.to_string().contains("agent 1"), "{err}");
    let short = vec![vec![0.8f32; 100]];
    assert!(agent
        .step(&frames(&short, [0.0; 3]), &[ActionMode::None])
        .is_err());
    assert!("sideways".parse::<ActionMode>().is_err());
}
