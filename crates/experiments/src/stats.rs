//! Statistics that decide the findings: means, bootstrap confidence
//! intervals (seeded), rank correlations, Gaussian smoothing along an order.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Number of bootstrap resamples.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// Mean (NaN for an empty slice).
pub fn mean(x: &[f64]) -> f64 {
    if x.is_empty() {
        f64::NAN
    } else {
        x.iter().sum::<f64>() / x.len() as f64
    }
}

/// A point estimate with a percentile-bootstrap 95% interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The estimate on the data.
    pub estimate: f64,
    /// 2.5th percentile of the bootstrap distribution.
    pub lo: f64,
    /// 97.5th percentile.
    pub hi: f64,
}

impl Interval {
    /// True when the whole interval is above zero.
    pub fn positive(&self) -> bool {
        self.lo > 0.0
    }
    /// `estimate [lo, hi]`; in words where a part is undefined (a group
    /// with no detected trials has no mean; one value has no spread to
    /// resample), so that no NaN reaches a report.
    pub fn describe(&self, digits: usize) -> String {
        if !self.estimate.is_finite() {
            return "undefined (a group without values)".into();
        }
        if !(self.lo.is_finite() && self.hi.is_finite()) {
            return format!(
                "{:.d$} [no interval: too few values]",
                self.estimate,
                d = digits
            );
        }
        format!(
            "{:.d$} [{:.d$}, {:.d$}]",
            self.estimate,
            self.lo,
            self.hi,
            d = digits
        )
    }
}

fn percentile_interval(estimate: f64, mut boots: Vec<f64>) -> Interval {
    boots.retain(|v| v.is_finite());
    if boots.is_empty() {
        return Interval {
            estimate,
            lo: f64::NAN,
            hi: f64::NAN,
        };
    }
    boots.sort_by(f64::total_cmp);
    let at = |q: f64| boots[((q * (boots.len() - 1) as f64).round() as usize).min(boots.len() - 1)];
    Interval {
        estimate,
        lo: at(0.025),
        hi: at(0.975),
    }
}

fn resample(rng: &mut ChaCha8Rng, x: &[f64], out: &mut Vec<f64>) {
    out.clear();
    out.extend((0..x.len()).map(|_| x[rng.random_range(0..x.len())]));
}

/// `mean(a) - mean(b)` for independent samples, with a bootstrap 95% CI.
pub fn mean_difference(a: &[f64], b: &[f64], seed: u64) -> Interval {
    let estimate = mean(a) - mean(b);
    if a.is_empty() || b.is_empty() {
        return Interval {
            estimate,
            lo: f64::NAN,
            hi: f64::NAN,
        };
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut ra, mut rb) = (Vec::new(), Vec::new());
    let boots = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            resample(&mut rng, a, &mut ra);
            resample(&mut rng, b, &mut rb);
            mean(&ra) - mean(&rb)
        })
        .collect();
    percentile_interval(estimate, boots)
}

/// Mean of paired differences `a_i - b_i`, with a bootstrap 95% CI.
pub fn paired_difference(a: &[f64], b: &[f64], seed: u64) -> Interval {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let estimate = mean(&d);
    if d.is_empty() {
        return Interval {
            estimate,
            lo: f64::NAN,
            hi: f64::NAN,
        };
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut r = Vec::new();
    let boots = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            resample(&mut rng, &d, &mut r);
            mean(&r)
        })
        .collect();
    percentile_interval(estimate, boots)
}

/// Average ranks (ties share their mean rank).
pub fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = avg;
        }
        i = j + 1;
    }
    r
}

fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
        syy += (b - my).powi(2);
    }
    sxy / (sxx * syy).sqrt()
}

/// Spearman's rank correlation.
pub fn spearman(x: &[f64], y: &[f64]) -> f64 {
    if x.len() < 3 {
        return f64::NAN;
    }
    pearson(&ranks(x), &ranks(y))
}

/// One bootstrap resample of the pairs `(x_i, y_i)`.
fn resample_pairs(rng: &mut ChaCha8Rng, x: &[f64], y: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    (0..n)
        .map(|_| {
            let k = rng.random_range(0..n.max(1));
            (x[k], y[k])
        })
        .unzip()
}

/// Mean of the Spearman correlations of several groups of (x, y) pairs, with
/// a bootstrap 95% CI that resamples pairs within each group.
pub fn mean_spearman(groups: &[(Vec<f64>, Vec<f64>)], seed: u64) -> Interval {
    let estimate = mean(
        &groups
            .iter()
            .map(|(x, y)| spearman(x, y))
            .collect::<Vec<_>>(),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let boots = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            let rs: Vec<f64> = groups
                .iter()
                .map(|(x, y)| {
                    let (bx, by) = resample_pairs(&mut rng, x, y);
                    spearman(&bx, &by)
                })
                .collect();
            mean(&rs)
        })
        .collect();
    percentile_interval(estimate, boots)
}

/// Least-squares slope of y on x.
pub fn slope(x: &[f64], y: &[f64]) -> f64 {
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
    }
    sxy / sxx
}

/// `slope(a) - slope(b)` of two independent samples of (x, y), with a
/// bootstrap 95% CI resampling pairs.
pub fn slope_difference(a: (&[f64], &[f64]), b: (&[f64], &[f64]), seed: u64) -> Interval {
    let estimate = slope(a.0, a.1) - slope(b.0, b.1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draw = |x: &[f64], y: &[f64]| -> f64 {
        let (bx, by) = resample_pairs(&mut rng, x, y);
        slope(&bx, &by)
    };
    let boots = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| draw(a.0, a.1) - draw(b.0, b.1))
        .collect();
    percentile_interval(estimate, boots)
}

/// Gaussian smoothing of `y` along its order (sigma in samples), with the
/// kernel renormalised at the ends.
pub fn gaussian_smooth(y: &[f64], sigma: f64) -> Vec<f64> {
    let radius = (3.0 * sigma).ceil() as isize;
    (0..y.len() as isize)
        .map(|i| {
            let (mut s, mut w) = (0.0, 0.0);
            for k in -radius..=radius {
                let j = i + k;
                if j >= 0 && (j as usize) < y.len() {
                    let g = (-(k * k) as f64 / (2.0 * sigma * sigma)).exp();
                    s += g * y[j as usize];
                    w += g;
                }
            }
            s / w
        })
        .collect()
}
