//! Helpers of the analytic decoders' tests: the VJP against central
//! differences of `u . g(z)`, and a fixed pseudo-random upstream.

use aif_agent::LatentDecoder;
use proptest::prelude::*;

/// `u . g(z)` in f64 from the decoder's f32 pixels.
pub fn projected(d: &mut dyn LatentDecoder, z: &[f32], u: &[f32]) -> f64 {
    let mut out = vec![0.0f32; d.image_len()];
    d.decode(z, 1, &mut out).unwrap();
    out.iter().zip(u).map(|(&g, &u)| g as f64 * u as f64).sum()
}

/// The decoder's `J^T u` at `z` against central differences of `u . g` in
/// the first three latents, and zero for the rest (which the stand-ins
/// ignore).
///
/// Tolerance: the pixels are f32 (relative rounding 6e-8 on values below
/// 1), so `u . g` over 3072 terms with `|u| <= 1` carries a rounding error
/// of at most about 3072 x 6e-8 = 2e-4 in the worst case and about
/// sqrt(3072) x 6e-8 = 3e-6 typically; divided by `2h` = 1e-2 that is
/// 3e-4 typical. The truncation error `h^2 / 6 |d^3 (u . g)|` is about
/// 4e-6 / sigma^3 of the gradient's scale: 5e-4 for a blob of 0.2, 1.2e-3
/// for the narrowest drawn (0.15); the splice's weight is smooth away from
/// its two knots, which the draws avoid. The analytic sums run in f64 and are stored as f32
/// (6e-8). Tolerance: 5e-3 relative plus 2e-3 absolute, several times those
/// errors, far below what a dropped factor changes: a missing `1 - floor`
/// with floor up to 0.5, a missing `1 - k` on the pass-through, a dropped
/// `w'` term or a missing gain moves the result by a tenth or more of its
/// size in most cases.
pub fn check_vjp(d: &mut dyn LatentDecoder, z: &[f32], u: &[f32]) -> Result<(), TestCaseError> {
    let mut out = vec![0.0f32; d.image_len()];
    d.decode(z, 1, &mut out).unwrap();
    let mut vjp = vec![0.0f32; 8];
    d.decode_vjp(u, &mut vjp).unwrap();
    let h = 5e-3f32;
    for i in 0..8 {
        let (mut plus, mut minus) = (z.to_vec(), z.to_vec());
        plus[i] += h;
        minus[i] -= h;
        let fd = (projected(d, &plus, u) - projected(d, &minus, u)) / (plus[i] - minus[i]) as f64;
        let a = vjp[i] as f64;
        prop_assert!(
            (a - fd).abs() <= 5e-3 * fd.abs() + 2e-3,
            "latent {i}: analytic {a} against central difference {fd}"
        );
    }
    Ok(())
}

/// A fixed pseudo-random upstream in [-1, 1] (SplitMix64).
pub fn upstream(seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..3072)
        .map(|_| {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = s;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^= x >> 31;
            ((x >> 40) as f64 / (1u64 << 24) as f64 * 2.0 - 1.0) as f32
        })
        .collect()
}
