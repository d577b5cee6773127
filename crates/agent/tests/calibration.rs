//! The calibration teacher's pieces: the rest-excess picture and the
//! presence splice against central differences of `u . g(z)`, their exact
//! values at rest and across the splice, and the spec's parser.

use aif_agent::{
    CalibrationSpec, ExcessBlob, LatentDecoder, PresenceLaw, PresenceSplice, RestExcessDecoder,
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

/// The `(z0, z1, z2)` part of the VJP of `blobs`' picture at `z`, taken
/// at the error a red target makes on the grey scene where `inside(row,
/// col)` (no target where it never holds).
fn red_target_gradient(
    blobs: Vec<ExcessBlob>,
    z: [f32; 8],
    inside: impl Fn(usize, usize) -> bool,
) -> [f32; 3] {
    let mut d = RestExcessDecoder::new(blobs);
    let mut out = vec![0.0f32; 3072];
    d.decode(&z, 1, &mut out).unwrap();
    let error: Vec<f32> = (0..3072)
        .map(|i| {
            let (ch, px) = (i / 1024, i % 1024);
            let sensed = if inside(px / 32, px % 32) {
                [1.0, 0.0, 0.0][ch]
            } else {
                0.8
            };
            sensed - out[i]
        })
        .collect();
    let mut g = vec![0.0f32; 8];
    d.decode_vjp(&error, &mut g).unwrap();
    [g[0], g[1], g[2]]
}

fn blob(sigma: f64, presence_gain: f64, gain: f64) -> ExcessBlob {
    ExcessBlob::sigmoid(sigma, presence_gain, 0.5, gain, 0.2)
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

    /// A sigmoid blob, a saturating power-law one and a pure power-law tint,
    /// each in its own colour, above rest (the power law's only kink is at
    /// rest, which the draws keep clear of).
    #[test]
    fn power_law_and_coloured_blobs_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 3),
        z2 in -0.95f32..1.0,
        s1 in 0.15f64..0.5, s2 in 0.15f64..0.5,
        c in 0.05f64..1.0, e in 1.5f64..3.0, half in 0.2f64..1.0,
        colour in prop::array::uniform3(0.0f64..1.0),
        seed in any::<u64>(),
    ) {
        let mut d = RestExcessDecoder::new(vec![
            blob(s1, 2.0, 1.0).with_colour(colour),
            ExcessBlob::power(s2, c, e, half),
            ExcessBlob::power(f64::INFINITY, c, e, f64::INFINITY).with_colour([0.8, 1.0, 0.6]),
        ]);
        let latents = [z[0], z[1], z2, z[2], 0.3, -0.2, 0.1, 0.0];
        check_vjp(&mut d, &latents, &upstream(seed))?;
    }

    /// A power-law tint with a strength at rest, above rest and below it
    /// (the draws keep clear of the kink at rest), beside a sigmoid blob.
    #[test]
    fn sinking_tint_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 3),
        above in -0.95f32..1.0, below in -3.0f32..-1.05, pick in any::<bool>(),
        s1 in 0.15f64..0.5,
        c in 0.05f64..1.0, e in 1.5f64..3.0, half in 0.2f64..1.0,
        tint in 0.01f64..0.3, scale in 0.3f64..3.0,
        seed in any::<u64>(),
    ) {
        let mut d = RestExcessDecoder::new(vec![
            blob(s1, 2.0, 1.0),
            ExcessBlob::sinking_power(f64::INFINITY, c, e, half, tint, scale)
                .with_colour([0.8, 1.0, 0.6]),
        ]);
        let z2 = if pick { above } else { below };
        let latents = [z[0], z[1], z2, z[2], 0.3, -0.2, 0.1, 0.0];
        check_vjp(&mut d, &latents, &upstream(seed))?;
    }

    /// A blob drawn only below rest, as a uniform tint and as a blob, beside
    /// a sigmoid blob, below rest and above it (the draws keep clear of the
    /// kink at rest).
    #[test]
    fn below_rest_blob_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 3),
        above in -0.95f32..1.0, below in -3.0f32..-1.05, pick in any::<bool>(),
        s1 in 0.15f64..0.5, wide in 0.3f64..1.5,
        slope in 0.001f64..0.5,
        seed in any::<u64>(),
    ) {
        let mut d = RestExcessDecoder::new(vec![
            blob(s1, 2.0, 1.0),
            ExcessBlob::below_rest(f64::INFINITY, slope),
            ExcessBlob::below_rest(wide, slope).with_colour([0.6, 0.9, 0.7]),
        ]);
        let z2 = if pick { above } else { below };
        let latents = [z[0], z[1], z2, z[2], 0.3, -0.2, 0.1, 0.0];
        check_vjp(&mut d, &latents, &upstream(seed))?;
    }

    /// A below-rest law: no strength and no slope at rest and above, a
    /// negative strength of `slope` per presence unit below.
    #[test]
    fn a_below_rest_law_is_blank_from_rest_up_and_linear_below(
        up in 0.0f64..3.0, d in 0.001f64..3.0, slope in 0.001f64..1.0,
    ) {
        let law = ExcessBlob::below_rest(f64::INFINITY, slope).law;
        prop_assert_eq!(law.strength(REST_PRESENCE + up), (0.0, 0.0));
        let (s, ds) = law.strength(REST_PRESENCE - d);
        // d is exact in binary only up to rounding of REST - d + 1
        prop_assert!((s + slope * d).abs() <= 1e-12 && ds == slope, "{s} {ds}");
    }

    /// Above rest the empty scene pulls a sinking tint's presence exactly as
    /// it pulls the plain power law's (`s ds/dz2` is the same); at rest it
    /// does not pull; below rest it pushes the presence down.
    #[test]
    fn a_sinking_tint_pulls_like_the_power_law_above_rest_and_sinks_below(
        z2 in -0.999f64..2.0, d in 0.001f64..3.0,
        c in 0.05f64..1.0, e in 1.5f64..3.0, half in 0.2f64..1.0,
        tint in 0.01f64..0.3, scale in 0.3f64..3.0,
    ) {
        let plain = ExcessBlob::power(f64::INFINITY, c, e, half).law;
        let sinking = ExcessBlob::sinking_power(f64::INFINITY, c, e, half, tint, scale).law;
        let (h, dh) = plain.strength(z2);
        let (t, dt) = sinking.strength(z2);
        // a relative tolerance of 1e-12: the two products differ by the
        // rounding of one square root and one division
        prop_assert!((t * dt - h * dh).abs() <= 1e-12 * (h * dh).abs().max(1e-300), "{t} {dt} {h} {dh}");
        prop_assert!(t >= tint && t >= h);
        let (t0, dt0) = sinking.strength(REST_PRESENCE);
        prop_assert_eq!((t0, dt0), (tint, 0.0));
        let (tb, dtb) = sinking.strength(REST_PRESENCE - d);
        prop_assert!(tb > 0.0 && dtb > 0.0 && tb < tint, "{tb} {dtb}");
        prop_assert!((dtb - tb / scale).abs() <= 1e-15);
    }

    /// A fixed-strength wide blob beside a sigmoid one, at any presence.
    #[test]
    fn constant_blob_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 3),
        z2 in -2.0f32..2.0,
        s1 in 0.15f64..0.5, wide in 0.3f64..1.5, k in 0.01f64..0.5,
        seed in any::<u64>(),
    ) {
        let mut d = RestExcessDecoder::new(vec![blob(s1, 2.0, 1.0), ExcessBlob::constant(wide, k)]);
        let latents = [z[0], z[1], z2, z[2], 0.3, -0.2, 0.1, 0.0];
        check_vjp(&mut d, &latents, &upstream(seed))?;
    }

    /// A fixed-strength wide blob below rest beside a sigmoid one, on both
    /// sides of rest (away from the step at rest, which finite differences
    /// across it would see and the VJP, a derivative, does not).
    #[test]
    fn sunk_blob_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 3),
        above in -0.95f32..1.0, below in -3.0f32..-1.05, pick in any::<bool>(),
        s1 in 0.15f64..0.5, wide in 0.3f64..1.5, k in 0.001f64..0.5,
        seed in any::<u64>(),
    ) {
        let mut d = RestExcessDecoder::new(vec![blob(s1, 2.0, 1.0), ExcessBlob::sunk(wide, k)]);
        let z2 = if pick { above } else { below };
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
        let b = ExcessBlob::sigmoid(s1, 4.0, 0.5, g1, off);
        let p = ExcessBlob::power(s1, 0.3, 2.0, 0.4).with_colour([0.8, 1.0, 0.6]);
        let mut d = RestExcessDecoder::new(vec![b, blob(0.2, 1.0, 0.3), p]);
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
    assert_eq!(f.blobs.len(), 5);
    assert!(f.validate().is_ok());
    // the drag sinks below rest and a red tint below rest answers a target;
    // neither pulls at rest, where the Posner task's clip holds the presence
    assert!(matches!(
        f.blobs[3].law,
        PresenceLaw::Power { rest_tint, .. } if rest_tint > 0.0
    ));
    assert!(matches!(f.blobs[4].law, PresenceLaw::BelowRest { .. }));
    assert_eq!(f.blobs[4].colour, [1.0, 0.0, 0.0]);
    for b in &f.blobs[3..] {
        assert_eq!(b.law.strength(-1.0).1, 0.0, "{b}");
        assert!(b.law.strength(-1.2).1 > 0.0, "{b}");
    }
}

#[test]
fn an_infinite_width_is_a_uniform_tint_without_a_position_gradient() {
    let tint = ExcessBlob::sigmoid(f64::INFINITY, 2.0, 0.5, 1.0, 0.0);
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
    assert_eq!(s.blobs[1], ExcessBlob::sigmoid(0.1, 4.0, 0.5, 0.2, -0.8));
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
        "0.2@0.1:1",
        "0.2:0.1:0.5@0.1:1",
        "0.2:0.1:2:0@0.1:1",
        "0.2:-0.1:2@0.1:1",
        "0.2:0.1:2~1,1@0.1:1",
        "0.2:0.1:2~1,1,1.5@0.1:1",
        "0.2:0.1:2~red@0.1:1",
    ] {
        assert!(bad.parse::<CalibrationSpec>().is_err(), "{bad} parsed");
    }
    let low = RestExcessDecoder::new(vec![blob(0.2, 4.0, 0.5)]);
    assert!(PresenceSplice::new(low, SoftSphereDecoder::new(0.25, 2.0), 1.0, 1.0).is_err());
}

#[test]
fn sinking_power_specs_round_trip_and_refuse_bad_numbers() {
    let text = "0.2:4:0.5:0.1:-0.9+inf:0.5:3:0.3:0.05:1.5~0.8,1,0.6@0.1:1";
    let s: CalibrationSpec = text.parse().unwrap();
    assert_eq!(
        s.blobs[1],
        ExcessBlob::sinking_power(f64::INFINITY, 0.5, 3.0, 0.3, 0.05, 1.5)
            .with_colour([0.8, 1.0, 0.6])
    );
    assert_eq!(s.to_string(), text);
    let unsaturated = "inf:0.5:3:inf:0.05:1.5@0.1:1";
    assert_eq!(
        unsaturated.parse::<CalibrationSpec>().unwrap().to_string(),
        unsaturated
    );
    for bad in [
        "inf:0.5:3:0.3:-0.05:1.5@0.1:1",
        "inf:0.5:3:0.3:1.5:1.5@0.1:1",
        "inf:0.5:3:0.3:0.05:0@0.1:1",
        "inf:0.5:3:0.3:0.05:inf@0.1:1",
    ] {
        let e = bad.parse::<CalibrationSpec>().unwrap_err();
        assert!(e.contains("sink scale"), "{bad}: {e}");
    }
}

#[test]
fn power_law_specs_and_colours_round_trip() {
    let text = "0.2:4:0.5:0.1:-0.9+inf:0.1:2:0.4~0.8,1,0.6+0.15:0.3:2.5@0.1:1";
    let s: CalibrationSpec = text.parse().unwrap();
    assert_eq!(s.blobs[0], ExcessBlob::sigmoid(0.2, 4.0, 0.5, 0.1, -0.9));
    assert_eq!(
        s.blobs[1],
        ExcessBlob::power(f64::INFINITY, 0.1, 2.0, 0.4).with_colour([0.8, 1.0, 0.6])
    );
    assert_eq!(s.blobs[2], ExcessBlob::power(0.15, 0.3, 2.5, f64::INFINITY));
    assert_eq!(s.to_string(), text);
}

/// The power law has neither strength nor slope at rest, so it leaves the
/// response to a target at rest to the sigmoid blobs; it saturates at
/// `coefficient half^exponent`.
#[test]
fn a_power_law_blob_is_flat_at_rest_and_saturates() {
    let strength_at = |d: &mut RestExcessDecoder, z2: f32| {
        let mut out = vec![0.0f32; 3072];
        d.decode(&[0.0, 0.0, z2, 0.0, 0.0, 0.0, 0.0, 0.0], 1, &mut out)
            .unwrap();
        // a uniform tint toward green: the green channel's excess
        (out[1024] as f64 - 0.8f32 as f64) / 0.2
    };
    let mut d = RestExcessDecoder::new(vec![
        ExcessBlob::power(f64::INFINITY, 0.5, 2.0, 0.3).with_colour([0.8, 1.0, 0.8])
    ]);
    assert_eq!(strength_at(&mut d, REST_PRESENCE as f32), 0.0);
    assert_eq!(strength_at(&mut d, -1.5), 0.0);
    let mut g = vec![0.0f32; 8];
    let mut out = vec![0.0f32; 3072];
    d.decode(&[0.0, 0.0, -0.999, 0.0, 0.0, 0.0, 0.0, 0.0], 1, &mut out)
        .unwrap();
    d.decode_vjp(&upstream(5), &mut g).unwrap();
    assert!(g[2].abs() < 1e-3, "slope just above rest: {}", g[2]);
    // half way to saturation at `half` above rest: 0.5 x 0.09 / 2
    let at_half = strength_at(&mut d, (REST_PRESENCE + 0.3) as f32);
    assert!((at_half - 0.0225).abs() < 1e-6, "{at_half}");
    let far = strength_at(&mut d, 30.0);
    assert!((far - 0.045).abs() < 1e-4, "{far}");
}

/// A blob in a colour orthogonal to the sphere's contrast with the
/// background gets no push from a red target under it: its presence
/// gradient is its own empty-scene pull, `sum k dk/dz2 |colour - grey|^2`.
#[test]
fn a_target_does_not_push_a_blob_orthogonal_to_its_colour() {
    let mut d = RestExcessDecoder::new(vec![ExcessBlob::power(
        f64::INFINITY,
        0.5,
        2.0,
        f64::INFINITY,
    )
    .with_colour([0.8, 1.0, 0.6])]);
    let z = [0.0f32, 0.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut out = vec![0.0f32; 3072];
    d.decode(&z, 1, &mut out).unwrap();
    // upstream = sensed - predicted, with a red square on the grey scene
    let error = |red_square: bool| -> Vec<f32> {
        (0..3072)
            .map(|i| {
                let (ch, px) = (i / 1024, i % 1024);
                let inside = red_square && (px / 32) / 4 == 4 && (px % 32) / 4 == 4;
                let sensed = if inside { [1.0, 0.0, 0.0][ch] } else { 0.8 };
                sensed - out[i]
            })
            .collect()
    };
    let mut empty = vec![0.0f32; 8];
    let mut target = vec![0.0f32; 8];
    d.decode_vjp(&error(false), &mut empty).unwrap();
    d.decode_vjp(&error(true), &mut target).unwrap();
    assert!(
        empty[2] < 0.0,
        "the empty scene pulls presence down: {}",
        empty[2]
    );
    assert!(
        (target[2] - empty[2]).abs() < 1e-4 * empty[2].abs(),
        "{} against {}",
        target[2],
        empty[2]
    );
}

/// A fixed-strength blob has no presence derivative, draws its faint excess
/// at rest too, and pulls the position belief toward a red target far from
/// it, where a presence-dependent blob at rest gives no pull at all.
#[test]
fn a_constant_blob_pulls_the_position_toward_a_far_target_at_rest() {
    let spec: CalibrationSpec = "0.2:4:0.5:0.16:-0.84+0.5:0.02@0.1:1".parse().unwrap();
    assert_eq!(spec.blobs[1], ExcessBlob::constant(0.5, 0.02));
    assert_eq!(spec.to_string(), "0.2:4:0.5:0.16:-0.84+0.5:0.02@0.1:1");
    for bad in ["0.5:0@0.1:1", "0.5:1.5@0.1:1", "0.5:nan@0.1:1"] {
        let e = bad.parse::<CalibrationSpec>().unwrap_err();
        assert!(e.contains("constant strength"), "{bad}: {e}");
    }
    // Belief at the centre, at rest; a red square 10 px to the right.
    let z = [0.0f32, 0.0, REST_PRESENCE as f32, 0.0, 0.0, 0.0, 0.0, 0.0];
    let pull = |blobs: Vec<ExcessBlob>| {
        red_target_gradient(blobs, z, |row, col| {
            (14..18).contains(&row) && (24..28).contains(&col)
        })
    };
    let sigmoid_only = pull(vec![ExcessBlob::sigmoid(0.2, 4.0, 0.5, 0.16, -0.84)]);
    assert_eq!(
        [sigmoid_only[0], sigmoid_only[1]],
        [0.0, 0.0],
        "no pull at rest"
    );
    let with_wide = pull(vec![
        ExcessBlob::sigmoid(0.2, 4.0, 0.5, 0.16, -0.84),
        ExcessBlob::constant(0.5, 0.02),
    ]);
    // toward the target: +u (columns), next to nothing along v
    assert!(with_wide[0] > 0.0, "{with_wide:?}");
    assert!(with_wide[1].abs() < 0.05 * with_wide[0], "{with_wide:?}");
    // alone it has no presence derivative, only the pull
    let alone = pull(vec![ExcessBlob::constant(0.5, 0.02)]);
    assert_eq!(alone[2], 0.0, "{alone:?}");
    assert!(alone[0] > 0.0, "{alone:?}");
}

#[test]
fn a_sunk_blob_pulls_the_position_toward_a_far_target_below_rest_only() {
    let text = "0.2:4:0.5:0.16:-0.84+0.5:0.002:sunk@0.1:1";
    let spec: CalibrationSpec = text.parse().unwrap();
    assert_eq!(spec.blobs[1], ExcessBlob::sunk(0.5, 0.002));
    assert_eq!(spec.to_string(), text);
    for bad in [
        "0.5:0:sunk@0.1:1",
        "0.5:1.5:sunk@0.1:1",
        "0.5:nan:sunk@0.1:1",
        "0.5:sunk@0.1:1",
    ] {
        assert!(bad.parse::<CalibrationSpec>().is_err(), "{bad}");
    }
    let e = "0.5:1.5:sunk@0.1:1".parse::<CalibrationSpec>().unwrap_err();
    assert!(e.contains("strength below rest"), "{e}");
    // a red square 10 px to the right of a belief at the centre
    let target = |row: usize, col: usize| (14..18).contains(&row) && (24..28).contains(&col);
    let at = |z2: f32| [0.0f32, 0.0, z2, 0.0, 0.0, 0.0, 0.0, 0.0];
    let rest = REST_PRESENCE as f32;
    let sunk = || vec![ExcessBlob::sunk(0.5, 0.002)];
    // at rest and above: blank, no pull
    for z2 in [rest, rest + 0.3] {
        assert_eq!(red_target_gradient(sunk(), at(z2), target), [0.0; 3]);
    }
    // below rest: toward the target along u, none along v, no presence push
    let g = red_target_gradient(sunk(), at(rest - 0.4), target);
    assert!(g[0] > 0.0, "{g:?}");
    assert!(g[1].abs() < 0.05 * g[0], "{g:?}");
    assert_eq!(g[2], 0.0, "{g:?}");
    // the same pull at any depth
    assert_eq!(red_target_gradient(sunk(), at(rest - 1.5), target), g);
}

#[test]
fn below_rest_specs_round_trip_and_refuse_bad_numbers() {
    let text = "0.2:4:0.5:0.1:-0.9+inf:0.005:below+0.5:0.01:below~0.6,0.9,0.7@0.1:1";
    let s: CalibrationSpec = text.parse().unwrap();
    assert_eq!(s.blobs[1], ExcessBlob::below_rest(f64::INFINITY, 0.005));
    assert_eq!(
        s.blobs[2],
        ExcessBlob::below_rest(0.5, 0.01).with_colour([0.6, 0.9, 0.7])
    );
    assert_eq!(s.to_string(), text);
    for bad in [
        "inf:0:below@0.1:1",
        "inf:-0.1:below@0.1:1",
        "inf:nan:below@0.1:1",
    ] {
        let e = bad.parse::<CalibrationSpec>().unwrap_err();
        assert!(e.contains("below-rest slope"), "{bad}: {e}");
    }
    let e = "inf:0.1:0.2:below@0.1:1"
        .parse::<CalibrationSpec>()
        .unwrap_err();
    assert!(e.contains("numbers"), "{e}");
}

/// Below rest a red uniform tint drawn only there answers a red target
/// with the same push on the presence wherever the target is, and gives
/// the position belief no pull; in an empty scene it pushes the presence
/// back up toward rest; at rest it does nothing.
#[test]
fn a_below_rest_red_tint_answers_a_target_anywhere_and_the_empty_scene_restores_rest() {
    let grad = |z2: f32, square: Option<(usize, usize)>| {
        red_target_gradient(
            vec![ExcessBlob::below_rest(f64::INFINITY, 0.01)],
            [0.0, 0.0, z2, 0.0, 0.0, 0.0, 0.0, 0.0],
            |row, col| square.is_some_and(|(r, c)| row / 4 == r && col / 4 == c),
        )
    };
    let z2 = (REST_PRESENCE - 0.5) as f32;
    let empty = grad(z2, None);
    let near = grad(z2, Some((4, 4)));
    let far = grad(z2, Some((0, 7)));
    assert!(empty[2] > 0.0, "the empty scene restores rest: {empty:?}");
    assert!(
        near[2] > empty[2],
        "a target pushes the presence up: {near:?}"
    );
    // the same 4 x 4 square anywhere: the same push, to rounding
    assert!(
        (near[2] - far[2]).abs() <= 1e-5 * near[2].abs(),
        "{near:?} {far:?}"
    );
    for g in [empty, near, far] {
        assert_eq!(
            (g[0], g[1]),
            (0.0, 0.0),
            "a uniform tint has no position gradient"
        );
    }
    assert_eq!(grad(REST_PRESENCE as f32, Some((4, 4))), [0.0; 3]);
}
