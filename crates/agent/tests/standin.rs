//! The analytic stand-in decoders: their vector-Jacobian products against
//! central differences of `u . g(z)`, and the overlay's input checks.

use aif_agent::{FaintSphereOverlay, LatentDecoder, RestRecentredDecoder, SoftSphereDecoder};
use proptest::prelude::*;

mod common;

use common::{check_vjp, upstream};

proptest! {
    #![proptest_config(aif_testkit::proptest_config(48))]

    /// The soft sphere with a presence floor and an offset sigmoid.
    #[test]
    fn soft_sphere_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 3),
        z2 in -2.0f32..2.0,
        sigma in 0.2f64..0.5, gain in 0.5f64..4.0, mid in -1.0f64..2.0, floor in 0.0f64..0.5,
        seed in any::<u64>(),
    ) {
        let mut d = SoftSphereDecoder::new(sigma, gain).with_presence(mid, floor);
        let latents = [z[0], z[1], z2, z[2], 0.3, -0.2, 0.1, 0.0];
        check_vjp(&mut d, &latents, &upstream(seed))?;
    }

    /// The faint-sphere overlay over a soft sphere: the inner decoder's VJP
    /// reaches the latents through `1 - k`, and the blob adds its own.
    #[test]
    fn faint_sphere_overlay_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 2),
        z2 in -2.0f32..2.0,
        sigma in 0.2f64..0.5, strength in 0.0f64..0.5,
        seed in any::<u64>(),
    ) {
        let inner = SoftSphereDecoder::new(0.25, 2.0);
        let mut d = FaintSphereOverlay::new(inner, sigma, strength).unwrap();
        let latents = [z[0], z[1], z2, 0.0, 0.0, 0.0, 0.0, 0.0];
        check_vjp(&mut d, &latents, &upstream(seed))?;
    }

    /// The recentred decoder over a soft sphere with a presence floor (so
    /// the rest reading draws a position-dependent faint blob that the
    /// recentring removes): the presence part through `gain`, the position
    /// part as the difference of the two readings. The tolerance reasoning
    /// of `check_vjp` holds with the gain (below 2) on the presence slope.
    #[test]
    fn recentred_decoder_vjp_matches_central_differences(
        z in prop::collection::vec(-0.8f32..0.8, 2),
        z2 in -1.0f32..1.0,
        gain in 0.3f64..2.0, offset in -1.0f64..1.0, floor in 0.0f64..0.3,
        seed in any::<u64>(),
    ) {
        let inner = || SoftSphereDecoder::new(0.3, 2.0).with_presence(0.5, floor);
        let mut d = RestRecentredDecoder::new(inner(), inner(), gain, offset).unwrap();
        let latents = [z[0], z[1], z2, 0.0, 0.0, 0.0, 0.0, 0.0];
        check_vjp(&mut d, &latents, &upstream(seed))?;
    }
}

/// At the resting presence (`z2 = -1`) the recentred decoder draws exactly
/// the background wherever the believed position is, while the inner
/// decoder draws its faint blob there; bad parameters are errors.
#[test]
fn recentred_decoder_draws_the_background_at_rest() {
    let inner = || SoftSphereDecoder::new(0.3, 2.0).with_presence(0.5, 0.1);
    let mut d = RestRecentredDecoder::new(inner(), inner(), 0.7, 0.3).unwrap();
    for (u, v) in [(0.0f32, 0.0f32), (0.5, -0.3), (-0.9, 0.8)] {
        let z = [u, v, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mut out = vec![0.0f32; 3072];
        d.decode(&z, 1, &mut out).unwrap();
        assert!(out.iter().all(|&p| (p - 0.8).abs() < 1e-6), "at ({u}, {v})");
        let mut plain = vec![0.0f32; 3072];
        inner().decode(&z, 1, &mut plain).unwrap();
        assert!(
            plain.iter().any(|&p| (p - 0.8).abs() > 1e-2),
            "the inner blob"
        );
    }
    assert!(RestRecentredDecoder::new(inner(), inner(), 0.0, 0.0).is_err());
    assert!(RestRecentredDecoder::new(inner(), inner(), 1.0, f64::NAN).is_err());
}

/// The blob strength at the blob's centre pixel equals the documented
/// `p(z2) = floor + (1 - floor) sigmoid(gain (z2 - mid))`; with floor and
/// mid 0 that is the plain `sigmoid(gain z2)` of the stand-in before
/// `with_presence` existed. Read off the green channel, `(1 - p) grey`.
/// Tolerance 1e-6: the pixel is an f32 below 1 (rounding 6e-8), divided
/// by grey 0.8. A dropped `1 - floor` moves `p` by `floor sigmoid(..)`,
/// from 2.5e-6 (floor 0.02, z2 = -3) to 0.23 (floor 0.3, z2 = 1.2); a sign
/// slip in `z2 - mid` by 0.046 at the first of those.
#[test]
fn presence_follows_its_formula() {
    // Pixel (16, 16) has its centre at 2 x 16.5 / 32 - 1 = 0.03125 in both
    // axes (exact in f32), so the blob's profile there is exp(0) = 1.
    let centre = 16 * 32 + 16;
    for (gain, mid, floor) in [(4.0, 0.0, 0.0), (2.0, 1.5, 0.02), (0.5, -1.0, 0.3)] {
        for z2 in [-3.0f32, -0.7, 0.0, 1.2] {
            let z = [0.03125f32, 0.03125, z2, 0.0, 0.0, 0.0, 0.0, 0.0];
            let mut d = SoftSphereDecoder::new(0.2, gain).with_presence(mid, floor);
            let mut img = vec![0.0f32; 3072];
            d.decode(&z, 1, &mut img).unwrap();
            let p = 1.0 - img[1024 + centre] as f64 / d.grey;
            let expected = floor + (1.0 - floor) / (1.0 + (-gain * (z2 as f64 - mid)).exp());
            assert!(
                (p - expected).abs() < 1e-6,
                "gain {gain}, mid {mid}, floor {floor}, z2 {z2}: p {p} against {expected}"
            );
        }
    }
}

#[test]
fn overlay_of_strength_zero_leaves_the_picture_and_vjp_unchanged() {
    let z = [0.3f32, -0.2, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0];
    let u = upstream(7);
    let mut plain = SoftSphereDecoder::new(0.2, 4.0);
    let mut over = FaintSphereOverlay::new(SoftSphereDecoder::new(0.2, 4.0), 0.3, 0.0).unwrap();
    let (mut a, mut b) = (vec![0.0f32; 3072], vec![0.0f32; 3072]);
    plain.decode(&z, 1, &mut a).unwrap();
    over.decode(&z, 1, &mut b).unwrap();
    assert_eq!(a, b);
    let (mut ga, mut gb) = (vec![0.0f32; 8], vec![0.0f32; 8]);
    plain.decode_vjp(&u, &mut ga).unwrap();
    over.decode_vjp(&u, &mut gb).unwrap();
    assert_eq!(ga, gb);
}

#[test]
fn overlay_draws_a_faint_red_sphere_on_an_empty_picture() {
    // Presence -3: the inner soft sphere is nearly invisible (p = 6e-6).
    let z = [0.5f32, -0.25, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut over = FaintSphereOverlay::new(SoftSphereDecoder::new(0.2, 4.0), 0.3, 0.05).unwrap();
    let mut img = vec![0.0f32; 3072];
    over.decode(&z, 1, &mut img).unwrap();
    // Pixel nearest (0.5, -0.25): column 24 (centre 0.53), row 12 (-0.22).
    let at = 12 * 32 + 24;
    let red = img[at] - (img[1024 + at] + img[2048 + at]) / 2.0;
    let far = img[31 * 32] - (img[1024 + 31 * 32] + img[2048 + 31 * 32]) / 2.0;
    // At the centre k ~ 0.05 x 0.99: redness (1 - k) 0 + k = ~0.05 above grey.
    assert!((red - 0.05).abs() < 0.005, "redness at the blob {red}");
    assert!(far.abs() < 1e-3, "redness far from the blob {far}");
}

#[test]
fn overlay_rejects_bad_parameters() {
    for (sigma, strength) in [
        (0.0, 0.1),
        (-1.0, 0.1),
        (f64::NAN, 0.1),
        (0.3, 1.0),
        (0.3, -0.1),
    ] {
        let e = FaintSphereOverlay::new(SoftSphereDecoder::new(0.2, 4.0), sigma, strength);
        assert!(e.is_err(), "sigma {sigma}, strength {strength} accepted");
    }
}
