//! The statistics on data with known answers.

use aif_experiments::stats::*;

#[test]
fn ranks_and_spearman() {
    assert_eq!(ranks(&[10.0, 30.0, 20.0, 20.0]), vec![1.0, 4.0, 2.5, 2.5]);
    let x: Vec<f64> = (0..50).map(|i| i as f64).collect();
    let y: Vec<f64> = x.iter().map(|v| v * v).collect();
    assert!((spearman(&x, &y) - 1.0).abs() < 1e-12, "monotone -> 1");
    let yr: Vec<f64> = y.iter().rev().cloned().collect();
    assert!((spearman(&x, &yr) + 1.0).abs() < 1e-12);
}

#[test]
fn bootstrap_intervals_cover_and_separate() {
    // Two samples 10 apart with spread 1..5: the CI excludes 0 and covers 10.
    let a: Vec<f64> = (0..200).map(|i| 110.0 + (i % 5) as f64).collect();
    let b: Vec<f64> = (0..200).map(|i| 100.0 + (i % 5) as f64).collect();
    let d = mean_difference(&a, &b, 1);
    assert!(
        (d.estimate - 10.0).abs() < 1e-9 && d.positive() && d.lo < 10.0 && d.hi > 10.0,
        "{d:?}"
    );
    // Same distribution: the CI straddles 0.
    let d = mean_difference(&b, &b, 2);
    assert!(d.lo < 0.0 && d.hi > 0.0, "{d:?}");
    // Deterministic for a seed.
    assert_eq!(mean_difference(&a, &b, 3), mean_difference(&a, &b, 3));
    let p = paired_difference(&a, &b, 4);
    assert!((p.estimate - 10.0).abs() < 1e-9 && (p.hi - p.lo) < 1e-9);
}

#[test]
fn slopes_and_smoothing() {
    let x: Vec<f64> = (0..100).map(|i| i as f64 / 10.0).collect();
    let y1: Vec<f64> = x
        .iter()
        .map(|v| 3.0 * v + 1.0 + (v * 7.0).sin() * 0.1)
        .collect();
    let y2: Vec<f64> = x.iter().map(|v| 1.0 * v + (v * 5.0).cos() * 0.1).collect();
    assert!((slope(&x, &y1) - 3.0).abs() < 0.05);
    let d = slope_difference((&x, &y1), (&x, &y2), 5);
    assert!(d.positive() && (d.estimate - 2.0).abs() < 0.1, "{d:?}");
    let s = gaussian_smooth(&[0.0, 0.0, 10.0, 0.0, 0.0], 1.0);
    assert!(s[2] < 10.0 && s[1] > 0.0 && (s.iter().sum::<f64>() - 10.0).abs() < 1.5);
    assert_eq!(gaussian_smooth(&[4.0; 7], 2.0), vec![4.0; 7]);
    let g = mean_spearman(&[(x.clone(), y1.clone()), (x.clone(), y2.clone())], 6);
    assert!(g.estimate > 0.9 && g.positive());
}
