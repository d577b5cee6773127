//! The norm's parameter-gradient partial sums by AVX intrinsics.

use crate::Scalar;

/// Whether this machine runs the AVX lanes (and the portable paths are not
/// forced).
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !super::portable() && std::arch::is_x86_feature_detected!("avx")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Interleaved partial sums of the norm's parameter-gradient partials.
pub(crate) const PARTIAL_LANES: usize = 16;

/// The `(sum dy' xhat, sum dy')` lanes of the partials.
pub(crate) type Lanes<T> = ([T; PARTIAL_LANES], [T; PARTIAL_LANES]);

/// The lanes of the norm's parameter partials (`layers::norm`) over their whole runs, for `f32` with AVX
/// (two 8-wide vectors per lane array); `None` for other types or without
/// AVX, or with the portable paths forced. LLVM leaves the generic loop scalar: it pairs `(sg[l], sb[l])` into
/// two-element vectors and turns the ReLU mask into per-lane conditional
/// loads (docs/performance.md). The same operations
/// per element in the same order (a separate multiply and add for `x g +
/// beta`, no fused multiply-add; the mask a bitwise and, which gives `d` or
/// `+0` exactly as the select), so the same bits
/// (`norm_parameter_partials_have_the_bits_of_the_lane_definition`).
pub(super) fn partial_runs<T: Scalar>(
    dy: &[[T; PARTIAL_LANES]],
    xhat: &[[T; PARTIAL_LANES]],
    relu: Option<(T, T)>,
) -> Option<Lanes<T>> {
    #[cfg(target_arch = "x86_64")]
    {
        let d = T::as_f32(dy.as_flattened())?;
        let x = T::as_f32(xhat.as_flattened())?;
        if !available() {
            return None;
        }
        let relu = relu.map(|(g, bt)| (g.to_f32(), bt.to_f32()));
        // SAFETY: `runs` needs only AVX, detected by `is_x86_feature_detected!`
        // just above; its slices are safe references.
        let (g32, b32) = unsafe { partial_lanes_avx::runs(d, x, relu) };
        Some((g32.map(T::from_f32), b32.map(T::from_f32)))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (dy, xhat, relu);
        None
    }
}

#[cfg(target_arch = "x86_64")]
mod partial_lanes_avx {
    use super::PARTIAL_LANES;
    use std::arch::x86_64::*;

    /// Lanes `(sg, sb)` from zero: `sg[l] += m x`, `sb[l] += m` over the
    /// whole runs of 16 of `d`, `x`, with `m = d` masked by `x g + beta > 0`
    /// when `relu` is given.
    #[target_feature(enable = "avx")]
    pub(super) unsafe fn runs(
        d: &[f32],
        x: &[f32],
        relu: Option<(f32, f32)>,
    ) -> ([f32; PARTIAL_LANES], [f32; PARTIAL_LANES]) {
        let n = d.len().min(x.len()) / PARTIAL_LANES * PARTIAL_LANES;
        let (mut sg, mut sb) = ([0f32; PARTIAL_LANES], [0f32; PARTIAL_LANES]);
        // SAFETY: AVX is enabled on this fn (its caller detected it); the loop
        // loads 8 at i and i + 8 with i + 16 <= n <= min(d.len(), x.len()), and
        // the stores write at 0 and 8 of the 16-element `sg`, `sb`.
        unsafe {
            let (mut g0, mut g1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            let (mut b0, mut b1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            let (gamma, beta) = relu.unwrap_or((1.0, 0.0));
            let (gv, bv, zero) = (
                _mm256_set1_ps(gamma),
                _mm256_set1_ps(beta),
                _mm256_setzero_ps(),
            );
            let step = |acc_g: &mut __m256, acc_b: &mut __m256, i: usize| {
                let xv = _mm256_loadu_ps(x.as_ptr().add(i));
                let mut m = _mm256_loadu_ps(d.as_ptr().add(i));
                if relu.is_some() {
                    let r = _mm256_add_ps(_mm256_mul_ps(xv, gv), bv);
                    m = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(r, zero), m);
                }
                *acc_g = _mm256_add_ps(*acc_g, _mm256_mul_ps(m, xv));
                *acc_b = _mm256_add_ps(*acc_b, m);
            };
            let mut i = 0;
            while i < n {
                step(&mut g0, &mut b0, i);
                step(&mut g1, &mut b1, i + 8);
                i += PARTIAL_LANES;
            }
            _mm256_storeu_ps(sg.as_mut_ptr(), g0);
            _mm256_storeu_ps(sg.as_mut_ptr().add(8), g1);
            _mm256_storeu_ps(sb.as_mut_ptr(), b0);
            _mm256_storeu_ps(sb.as_mut_ptr().add(8), b1);
        }
        (sg, sb)
    }
}
