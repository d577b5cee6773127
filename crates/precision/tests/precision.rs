//! Finite-difference checks of every precision derivative, the floors, the
//! reference departures and the paper's precision figure.

use aif_filtering::*;
use aif_precision::*;
use proptest::prelude::*;

const FOCUS: FocusIndices = FocusIndices {
    amplitude: 0,
    u: 1,
    v: 2,
};

fn visual(convention: Convention) -> FlooredSum {
    VisualPrecisionConfig::default()
        .build(convention, PixelGrid::paper(), FOCUS)
        .unwrap()
}

/// A grey image with an anti-aliased red disk of radius `r` px at pixel
/// centre `(cx, cy)` (supersampled 8 x 8), or none when `r == 0`.
fn red_disk(cx: f64, cy: f64, r: f64) -> Vec<f64> {
    let mut img = vec![0.8; 3 * 1024];
    for row in 0..32 {
        for col in 0..32 {
            let mut cov = 0.0;
            for sy in 0..8 {
                for sx in 0..8 {
                    let x = col as f64 + (sx as f64 + 0.5) / 8.0;
                    let y = row as f64 + (sy as f64 + 0.5) / 8.0;
                    if (x - cx).powi(2) + (y - cy).powi(2) <= r * r {
                        cov += 1.0 / 64.0;
                    }
                }
            }
            let c = row * 32 + col;
            img[c] = 0.8 + 0.2 * cov;
            img[1024 + c] = 0.8 * (1.0 - cov);
            img[2048 + c] = 0.8 * (1.0 - cov);
        }
    }
    img
}

fn eval(p: &FlooredSum, mu: &[f64], s: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; 1024];
    p.precision(mu, s, &mut out).unwrap();
    out
}

// Derivative checks use central differences with h = 1e-6 on f64 values of
// order 1: truncation ~h^2 |rho'''| <= 1e-12 * 1e4 (rho''' grows like
// 1/arg^3 near the log floor 0.01) = 1e-8, round-off ~1e-16 / 1e-6 = 1e-10
// per cell; sums over 1024 cells with O(1) weights stay below 1e-6, so a
// tolerance of 1e-5 relative to max(1, |derivative|) is safe yet far below
// any real error (a missing factor or sign is O(1)). Cells whose forward
// and backward differences disagree straddle a floor (a kink of the floored
// function, where no derivative exists) and get weight 0.
const H: f64 = 1e-6;
const TOL: f64 = 1e-5;

use aif_testkit::record_error;

/// Per-cell central differences of the precision along `dir`, and the
/// smoothness mask.
fn fd_cells(
    p: &FlooredSum,
    mu: &[f64],
    s: &[f64],
    dmu: &[f64],
    ds: &[f64],
) -> (Vec<f64>, Vec<bool>) {
    let shift = |k: f64| -> (Vec<f64>, Vec<f64>) {
        (
            mu.iter().zip(dmu).map(|(m, d)| m + k * d).collect(),
            s.iter().zip(ds).map(|(m, d)| m + k * d).collect(),
        )
    };
    let (mp, sp) = shift(H);
    let (mm, sm) = shift(-H);
    let (p0, pp, pm) = (eval(p, mu, s), eval(p, &mp, &sp), eval(p, &mm, &sm));
    let central: Vec<f64> = (0..1024).map(|c| (pp[c] - pm[c]) / (2.0 * H)).collect();
    let smooth = (0..1024)
        .map(|c| {
            let fwd = (pp[c] - p0[c]) / H;
            let bwd = (p0[c] - pm[c]) / H;
            (fwd - bwd).abs() < 1e-3 * (1.0 + central[c].abs())
        })
        .collect();
    (central, smooth)
}

proptest! {
    #![proptest_config(aif_testkit::proptest_config(256))]

    /// d Pi / d mu of the foveal + salience precision (both conventions)
    /// against finite differences; the reference centre derivative is exactly
    /// -1/A^2 times the analytic one, its amplitude derivative analytic.
    #[test]
    fn belief_derivatives_match_finite_differences(
        a in 0.1f64..1.0, u in -1.0f64..1.0, v in -1.0f64..1.0,
        cx in -2.0f64..34.0, cy in -2.0f64..34.0, red in prop::bool::ANY,
        seed in any::<u64>(),
    ) {
        let mu = [a, u, v];
        let s = red_disk(cx, cy, if red { 3.0 } else { 0.0 });
        let mut state = seed;
        let mut next = move || { state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0 };
        let weights: Vec<f64> = (0..1024).map(|_| next()).collect();
        let exact = visual(Convention::Exact);
        let reference = visual(Convention::Reference);
        for j in 0..3 {
            let mut dmu = [0.0; 3];
            dmu[j] = 1.0;
            for (name, p) in [("exact", &exact), ("reference", &reference)] {
                let (fd, smooth) = fd_cells(p, &mu, &s, &dmu, &[0.0; 3072]);
                let w: Vec<f64> = (0..1024).map(|c| if smooth[c] { weights[c] } else { 0.0 }).collect();
                let expected: f64 = (0..1024).map(|c| w[c] * fd[c]).sum();
                let mut grad = [0.0; 3];
                p.precision_vjp_belief(&mu, &s, &w, 1, &mut grad).unwrap();
                let got = if name == "reference" && j > 0 { grad[j] * -(a * a) } else { grad[j] };
                record_error("precision dPi/dmu", (got - expected).abs() / expected.abs().max(1.0));
                prop_assert!((got - expected).abs() <= TOL * expected.abs().max(1.0),
                    "{name} entry {j}: analytic {got} vs fd {expected}");
            }
        }
        // Reference centre derivative = -1/A^2 x analytic, amplitude
        // derivative unchanged (same weights, foveal fields alone so the
        // floors gate the same cells).
        let foveal = |rule| FlooredSum::new(1024, 1.0, PRECISION_FLOOR).unwrap().with(Box::new(
            FovealField::new(PixelGrid::paper(), LogRbf::default(), FOCUS, rule)));
        let mut ge = [0.0; 3];
        let mut gr = [0.0; 3];
        foveal(CentreDerivative::Analytic).precision_vjp_belief(&mu, &s, &weights, 1, &mut ge).unwrap();
        foveal(CentreDerivative::Reference).precision_vjp_belief(&mu, &s, &weights, 1, &mut gr).unwrap();
        prop_assert_eq!(gr[0], ge[0]);
        for j in 1..3 {
            prop_assert!((gr[j] + ge[j] / (a * a)).abs() <= 1e-12 * ge[j].abs().max(1.0), "entry {}: {} vs {}", j, gr[j], ge[j]);
        }
    }

    /// d Pi / d s through the red centroid r(s) (exact convention) against
    /// finite differences along random image directions.
    #[test]
    fn sense_derivatives_match_finite_differences(
        a in 0.1f64..1.0, u in -1.0f64..1.0, v in -1.0f64..1.0,
        cx in 3.0f64..29.0, cy in 3.0f64..29.0, r in 1.5f64..5.0, seed in any::<u64>(),
    ) {
        let mu = [a, u, v];
        let s = red_disk(cx, cy, r);
        let p = visual(Convention::Exact);
        let mut state = seed;
        let mut next = move || { state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0 };
        let weights: Vec<f64> = (0..1024).map(|_| next()).collect();
        // Perturb only the pixels of the red region (a perturbation elsewhere
        // that crossed the threshold would change the region: no derivative).
        let region = RedRegionCentroid::new(PixelGrid::paper(), REDNESS_THRESHOLD).region(&s).unwrap();
        let mut ds = vec![0.0; 3072];
        for &c in &region.cells {
            for plane in 0..3 {
                ds[plane * 1024 + c] = next();
            }
        }
        let (fd, smooth) = fd_cells(&p, &mu, &s, &[0.0; 3], &ds);
        let w: Vec<f64> = (0..1024).map(|c| if smooth[c] { weights[c] } else { 0.0 }).collect();
        let expected: f64 = (0..1024).map(|c| w[c] * fd[c]).sum();
        let mut grad = vec![0.0; 3072];
        p.precision_vjp_sense(&mu, &s, &w, &mut grad).unwrap();
        let got: f64 = grad.iter().zip(&ds).map(|(g, d)| g * d).sum();
        record_error("precision dPi/ds", (got - expected).abs() / expected.abs().max(1.0));
        prop_assert!((got - expected).abs() <= TOL * expected.abs().max(1.0), "analytic {got} vs fd {expected}");
    }
}

/// The floors: no focus in [-1, 1]^2 and no amplitude in [0.1, 1] gives NaN
/// or a non-positive precision, and every derivative is finite.
#[test]
fn floors_keep_precisions_positive_and_finite() {
    let images = [
        red_disk(0.0, 0.0, 0.0),
        red_disk(2.0, 30.0, 3.0),
        red_disk(16.0, 16.0, 6.0),
    ];
    let ones = vec![1.0; 2048];
    let mut checked = 0;
    for convention in [Convention::Exact, Convention::Reference] {
        let p = visual(convention);
        for iu in 0..=20 {
            for iv in 0..=20 {
                for ia in 0..=9 {
                    let mu = [
                        0.1 + 0.1 * ia as f64,
                        -1.0 + 0.1 * iu as f64,
                        -1.0 + 0.1 * iv as f64,
                    ];
                    for s in &images {
                        let pi = eval(&p, &mu, s);
                        assert!(
                            pi.iter().all(|v| v.is_finite() && *v >= PRECISION_FLOOR),
                            "{convention} {mu:?}"
                        );
                        let mut g = [0.0; 6];
                        p.precision_vjp_belief(&mu, s, &ones, 2, &mut g).unwrap();
                        assert!(
                            g.iter().all(|v| v.is_finite()),
                            "{convention} {mu:?}: {g:?}"
                        );
                        let mut gs = vec![0.0; 3072];
                        p.precision_vjp_sense(&mu, s, &ones[..1024], &mut gs)
                            .unwrap();
                        assert!(gs.iter().all(|v| v.is_finite()));
                        checked += 1;
                    }
                }
            }
        }
    }
    println!("floors: {checked} (convention, focus, amplitude, image) points finite and >= {PRECISION_FLOOR}");
}

/// The salience term is absent without red under the exact convention and
/// always present at the image centre under the reference convention.
#[test]
fn salience_term_follows_the_convention() {
    let mu = [0.5, 0.0, 0.0];
    let grey = red_disk(0.0, 0.0, 0.0);
    let rbf = LogRbf::default();
    let centre = |p: &[f64]| p[16 * 32 + 16];
    let (x, y) = PixelGrid::paper().coords(16 * 32 + 16);
    let foveal = rbf.value(0.5, x, y);
    assert!((centre(&eval(&visual(Convention::Exact), &mu, &grey)) - foveal).abs() < 1e-12);
    let both = foveal + rbf.value(1.0, x, y);
    assert!((centre(&eval(&visual(Convention::Reference), &mu, &grey)) - both).abs() < 1e-12);
    // With red at pixel (8.5, 8.5) the exact salience is centred there.
    let img = red_disk(8.5, 8.5, 3.0);
    let r = RedRegionCentroid::new(PixelGrid::paper(), REDNESS_THRESHOLD)
        .locate(&img)
        .unwrap();
    let expected = 2.0 * 8.5 / 32.0 - 1.0;
    assert!(
        (r[0] - expected).abs() < 0.05 / 16.0 && (r[1] - expected).abs() < 0.05 / 16.0,
        "{r:?}"
    );
    let pi = eval(&visual(Convention::Exact), &mu, &img);
    let c = 16 * 32 + 16;
    let (x, y) = PixelGrid::paper().coords(c);
    assert!((pi[c] - foveal - rbf.value(1.0, x - r[0], y - r[1])).abs() < 1e-12);
}

/// The red centroid recovers sub-pixel disk centres.
#[test]
fn red_centroid_is_sub_pixel_accurate() {
    let locator = RedRegionCentroid::new(PixelGrid::paper(), REDNESS_THRESHOLD);
    let mut worst: f64 = 0.0;
    for i in 0..40 {
        let cx = 4.0 + 0.61 * i as f64;
        let cy = 27.0 - 0.53 * i as f64;
        let r = locator.locate(&red_disk(cx, cy, 3.0)).unwrap();
        let (px, py) = ((r[0] + 1.0) * 16.0, (r[1] + 1.0) * 16.0);
        worst = worst.max((px - cx).hypot(py - cy));
    }
    println!("red centroid: worst error {worst:.4} px");
    assert!(worst < 0.05, "{worst}");
    assert!(locator.locate(&red_disk(0.0, 0.0, 0.0)).is_none());
    // Two blobs: the larger one wins.
    let mut img = red_disk(8.0, 8.0, 2.0);
    let big = red_disk(24.0, 24.0, 4.0);
    for c in 0..1024 {
        if big[c] > 0.8 {
            img[c] = big[c];
            img[1024 + c] = big[1024 + c];
            img[2048 + c] = big[2048 + c];
        }
    }
    let r = locator.locate(&img).unwrap();
    assert!(r[0] > 0.4 && r[1] > 0.4, "{r:?}");
}

#[test]
fn bad_parameters_and_beliefs_are_errors() {
    assert!(FlooredSum::new(4, f64::NAN, 0.01).is_err());
    assert!(FlooredSum::new(4, 1.0, 0.0).is_err());
    assert!(FlooredSum::uniform(4, -0.5).is_err());
    assert!(PixelGrid::new(1, 32, GridConvention::PixelCentres).is_err());
    let bad = VisualPrecisionConfig {
        rbf_width: -1.0,
        ..Default::default()
    };
    assert!(bad
        .build(Convention::Exact, PixelGrid::paper(), FOCUS)
        .is_err());
    let bad = VisualPrecisionConfig {
        log_floor: 1.5,
        ..Default::default()
    };
    assert!(bad.validate().is_err());
    let p = visual(Convention::Reference);
    let grey = vec![0.8; 3072];
    let mut out = vec![0.0; 1024];
    assert!(
        p.precision(&[0.0, 0.0, 0.0], &grey, &mut out).is_err(),
        "A = 0 under the reference 1/A^2"
    );
    assert!(p.precision(&[1.0, f64::NAN, 0.0], &grey, &mut out).is_err());
    assert!(
        p.precision(&[1.0, 0.0], &grey, &mut out).is_err(),
        "belief too short"
    );
    assert!(p
        .precision(&[1.0, 0.0, 0.0], &grey, &mut out[..10])
        .is_err());
    let mut g = [0.0; 3];
    assert!(p
        .precision_vjp_belief(&[1.0, 0.0, 0.0], &grey, &[1.0; 10], 1, &mut g)
        .is_err());
    let u = FlooredSum::uniform(3, 0.5).unwrap();
    u.precision(&[], &[], &mut out[..3]).unwrap();
    assert_eq!(&out[..3], &[0.5; 3]);
}

proptest! {
    #![proptest_config(aif_testkit::proptest_config(32))]
    /// The per-thread-scratch path (`precision_keep`, then
    /// `precision_vjp_belief_kept`) gives exactly the values of the plain
    /// trait methods, with one scratch reused across points, conventions and
    /// images (red or not), and a stale scratch never leaks into a result.
    #[test]
    fn kept_path_is_bit_identical_to_the_plain_path(
        a in 0.1f64..1.0, u in -1.0f64..1.0, v in -1.0f64..1.0,
        cx in 4.0f64..28.0, cy in 4.0f64..28.0, r in prop::sample::select(vec![0.0, 1.5, 3.0]),
    ) {
        let mut scratch = Scratch::default();
        let mu = [a, u, v];
        let s = red_disk(cx, cy, r);
        for convention in [Convention::Exact, Convention::Reference] {
            let p = visual(convention);
            let plain = eval(&p, &mu, &s);
            let mut kept = vec![0.0; 1024];
            p.precision_keep(&mu, &s, &mut kept, &mut scratch).unwrap();
            prop_assert_eq!(
                plain.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                kept.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
            let w: Vec<f64> = (0..2048).map(|i| ((i * 37 % 101) as f64 - 50.0) / 50.0).collect();
            let mut g_plain = vec![0.0; 6];
            let mut g_kept = vec![0.0; 6];
            p.precision_vjp_belief(&mu, &s, &w, 2, &mut g_plain).unwrap();
            p.precision_vjp_belief_kept(&mu, &s, &w, 2, &mut g_kept, &mut scratch).unwrap();
            prop_assert_eq!(
                g_plain.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                g_kept.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
        }
    }
}

#[test]
fn logarithm_is_within_one_ulp_of_libm() {
    let mut worst = 0u64;
    for i in 0..200_000u64 {
        let x = 1e-3 + i as f64 * 5e-6;
        let d = (ln(x).to_bits() as i64 - x.ln().to_bits() as i64).unsigned_abs();
        worst = worst.max(d);
    }
    assert!(worst <= 1, "ln differs from libm by {worst} ulp");
    assert_eq!(ln(1.0), 0.0);
}

/// `gate_by_precision` (from the precision, in place) equals `gate` (from
/// the recomputed raw sum), on foci that put some cells on the floor and
/// some off it; bad lengths are errors.
#[test]
fn gating_from_the_precision_equals_gating_from_the_raw_sum() {
    let s = red_disk(20.0, 12.0, 3.0);
    let weights: Vec<f64> = (0..2048)
        .map(|i| ((i * 37) % 101) as f64 / 50.0 - 1.0)
        .collect();
    let mut on_floor = 0;
    for convention in [Convention::Exact, Convention::Reference] {
        let p = visual(convention);
        for mu in [[1.0, 0.0, 0.0], [0.1, -1.0, 1.0], [0.4, 0.9, -0.9]] {
            let pi = eval(&p, &mu, &s);
            on_floor += pi.iter().filter(|v| **v <= PRECISION_FLOOR).count();
            let expected = p.gate(&mu, &s, &weights, 2).unwrap();
            let mut got = weights.clone();
            p.gate_by_precision(&pi, &mut got).unwrap();
            assert_eq!(got, expected, "{convention} {mu:?}");
        }
        let mut w = weights.clone();
        assert!(p.gate_by_precision(&[1.0; 10], &mut w).is_err());
        assert!(p
            .gate_by_precision(&eval(&p, &[1.0, 0.0, 0.0], &s), &mut w[..1000])
            .is_err());
    }
    assert!(
        on_floor > 0,
        "no cell on the floor: the test would not see the gate"
    );
}
