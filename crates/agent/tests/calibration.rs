//! The calibration teacher's pieces: the rest-excess picture and the
//! presence splice against central differences of `u . g(z)`, their exact
//! values at rest and across the splice, and the spec's parser.

use aif_agent::{
    CalibrationSpec, ExcessBlob, LatentDecoder, PresenceSplice, RestExcessDecoder,
    SoftSphereDecoder, REST_PRESENCE,
};
use proptest::prelude::*;

mod common;

use common::{check_vjp, upstream};

/// A rest-excess picture spliced onto a soft sphere over presence 0.1 .. 1.
fn spliced() -> PresenceSplice<RestExcessDecoder, SoftSphereDecoder> {
    PresenceSplice::new(
        RestExcessDecoder::new(vec![blob(0.2, 4.0, 0.5)]),
        SoftSphereDecoder::new(0.25, 2.0),
        0.1,
        1.0,
    )
    .unwrap()
}

fn blob(sigma: f64, presence_gain: f64, gain: f64) -> ExcessBlob {
    ExcessBlob {
        sigma,
        presence_gain,
        presence_mid: 0.5,
        gain,
        offset: 0.2,
    }
}

proptest! {
    #![proptest_config(aif_testkit::proptest_config(48))]

    /// Two blobs whose sigmoids are steep enough for every term to matter.
    #[test]
    fn rest_excess_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 3),
        z2 in -2.0f32..2.0,
        s1 in 0.15f64..0.5, s2 in 0.15f64..0.5,
        g1 in 0.5f64..2.0, g2 in 0.5f64..2.0,
        seed in any::<u64>(),
    ) {
        let mut d = RestExcessDecoder::new(vec![blob(s1, 2.0, g1), blob(s2, 1.0, g2)]);
        let latents = [z[0], z[1], z2, z[2], 0.3, -0.2, 0.1, 0.0];
        check_vjp(&mut d, &latents, &upstream(seed))?;
    }

    /// A rest-excess picture spliced onto a soft sphere, on both sides of
    /// the splice and inside it (away from its knots).
    #[test]
    fn presence_splice_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 3),
        a in -1.0f64..0.5, width in 1.0f64..2.0, t in -0.4f64..1.4,
        sigma in 0.15f64..0.5,
        seed in any::<u64>(),
    ) {
        let b = a + width;
        let z2 = a + t * width;
        prop_assume!((z2 - a).abs() > 0.02 && (z2 - b).abs() > 0.02);
        let low = RestExcessDecoder::new(vec![blob(sigma, 2.0, 1.0)]);
        let high = SoftSphereDecoder::new(0.25, 2.0);
        let mut d = PresenceSplice::new(low, high, a, b).unwrap();
        let latents = [z[0], z[1], z2 as f32, z[2], 0.3, -0.2, 0.1, 0.0];
        check_vjp(&mut d, &latents, &upstream(seed))?;
    }

    /// At the resting presence the picture is the background, wherever the
    /// sphere is believed to be.
    #[test]
    fn rest_excess_draws_the_background_at_rest(
        z0 in -1.2f32..1.2, z1 in -1.2f32..1.2,
        s1 in 0.05f64..0.5, g1 in 0.01f64..2.0, off in -2.0f64..1.0,
    ) {
        let b = ExcessBlob { sigma: s1, presence_gain: 4.0, presence_mid: 0.5, gain: g1, offset: off };
        let mut d = RestExcessDecoder::new(vec![b, blob(0.2, 1.0, 0.3)]);
        let mut out = vec![0.0f32; 3072];
        d.decode(&[z0, z1, REST_PRESENCE as f32, 0.0, 0.0, 0.0, 0.0, 0.0], 1, &mut out).unwrap();
        prop_assert!(out.iter().all(|&v| v == 0.8f32));
    }
}

#[test]
fn the_excess_is_red_at_the_believed_position_and_falls_with_distance() {
    let mut d = RestExcessDecoder::new(vec![blob(0.2, 4.0, 0.2)]);
    let mut out = vec![0.0f32; 3072];
    // believed at the centre of pixel (row 16, col 16), presence above rest
    let c = 2.0 * 16.5 / 32.0 - 1.0;
    d.decode(&[c, c, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1, &mut out)
        .unwrap();
    let red: Vec<f32> = (16..32).map(|col| out[16 * 32 + col]).collect();
    let green: Vec<f32> = (16..32).map(|col| out[1024 + 16 * 32 + col]).collect();
    assert!(red[0] > 0.8 && green[0] < 0.8, "{} {}", red[0], green[0]);
    assert!(red.windows(2).all(|w| w[0] > w[1] || w[1] == 0.8));
    assert!(green.windows(2).all(|w| w[0] < w[1] || w[1] == 0.8));
}

#[test]
fn the_splice_is_the_low_picture_below_and_the_high_one_above() {
    let picture = |d: &mut dyn LatentDecoder, z2: f32| {
        let mut out = vec![0.0f32; 3072];
        d.decode(&[0.2, -0.1, z2, 0.0, 0.0, 0.0, 0.0, 0.0], 1, &mut out)
            .unwrap();
        out
    };
    let mut low = RestExcessDecoder::new(vec![blob(0.2, 4.0, 0.5)]);
    let mut high = SoftSphereDecoder::new(0.25, 2.0);
    let mut s = spliced();
    assert_eq!(picture(&mut s, 0.05), picture(&mut low, 0.05));
    assert_eq!(picture(&mut s, 1.2), picture(&mut high, 1.2));
    let (mid, l, h) = (
        picture(&mut s, 0.55),
        picture(&mut low, 0.55),
        picture(&mut high, 0.55),
    );
    // half way the weight is 1/2
    for k in 0..3072 {
        let want = 0.5 * (l[k] as f64 + h[k] as f64);
        assert!((mid[k] as f64 - want).abs() < 1e-6, "value {k}");
    }
    assert!((s.weight(0.55).0 - 0.5).abs() < 1e-12);
}

#[test]
fn a_batch_across_the_splice_gives_each_latent_its_own_vjp() {
    // one latent below the splice (where the high decoder is skipped alone)
    // and one inside it: the batch must give what each gives alone
    let z = [
        [0.1f32, 0.2, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
        [-0.3, 0.1, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0],
    ];
    let u = upstream(3);
    let mut alone = Vec::new();
    for zb in &z {
        let mut d = spliced();
        let mut out = vec![0.0f32; 3072];
        d.decode(zb, 1, &mut out).unwrap();
        let mut g = vec![0.0f32; 8];
        d.decode_vjp(&u, &mut g).unwrap();
        alone.extend(g);
    }
    let mut d = spliced();
    let mut out = vec![0.0f32; 2 * 3072];
    d.decode(&z.concat(), 2, &mut out).unwrap();
    let mut g = vec![0.0f32; 16];
    d.decode_vjp(&[u.clone(), u].concat(), &mut g).unwrap();
    assert_eq!(g, alone);
    assert!(alone[2] != 0.0 && alone[10] != 0.0);
}

#[test]
fn the_fitted_spec_parses() {
    let f = CalibrationSpec::fitted();
    assert_eq!(f.to_string(), CalibrationSpec::FITTED);
    assert_eq!(f.blobs.len(), 3);
    assert!(f.validate().is_ok());
}

#[test]
fn an_infinite_width_is_a_uniform_tint_without_a_position_gradient() {
    let tint = ExcessBlob {
        sigma: f64::INFINITY,
        presence_gain: 2.0,
        presence_mid: 0.5,
        gain: 1.0,
        offset: 0.0,
    };
    let mut d = RestExcessDecoder::new(vec![tint]);
    let mut out = vec![0.0f32; 3072];
    d.decode(&[0.4, -0.3, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0], 1, &mut out)
        .unwrap();
    assert!(out[..1024].iter().all(|&v| v == out[0]) && out[0] > 0.8);
    let mut g = vec![0.0f32; 8];
    d.decode_vjp(&upstream(7), &mut g).unwrap();
    assert_eq!((g[0], g[1]), (0.0, 0.0));
    assert!(g[2] != 0.0);
    let spec: CalibrationSpec = "inf:2:0.5:1:0@0.1:1".parse().unwrap();
    assert!(spec.blobs[0].sigma.is_infinite());
    assert!("NaN:2:0.5:1:0@0.1:1".parse::<CalibrationSpec>().is_err());
}

#[test]
fn specs_parse_print_and_refuse_bad_numbers() {
    let s: CalibrationSpec = "0.23:4:0.5:0.11:-0.89+0.1:4:0.5:0.2:-0.8@0.1:1"
        .parse()
        .unwrap();
    assert_eq!(s.blobs.len(), 2);
    assert_eq!(s.blobs[1].gain, 0.2);
    assert_eq!((s.splice_low, s.splice_high), (0.1, 1.0));
    assert_eq!(s.to_string().parse::<CalibrationSpec>().unwrap(), s);
    for bad in [
        "0.23:4:0.5:0.11:-0.89",
        "0.23:4:0.5:0.11@0.1:1",
        "0.23:4:0.5:0.11:x@0.1:1",
        "-0.23:4:0.5:0.11:-0.89@0.1:1",
        "0.23:4:0.5:0:-0.89@0.1:1",
        "0.23:4:0.5:0.11:NaN@0.1:1",
        "0.23:4:0.5:0.11:-0.89@1:0.1",
        "0.23:4:0.5:0.11:-0.89@0.1",
        "@0.1:1",
    ] {
        assert!(bad.parse::<CalibrationSpec>().is_err(), "{bad} parsed");
    }
    let low = RestExcessDecoder::new(vec![blob(0.2, 4.0, 0.5)]);
    assert!(PresenceSplice::new(low, SoftSphereDecoder::new(0.25, 2.0), 1.0, 1.0).is_err());
}
