//! Test helpers shared by the workspace's property tests (a dev-dependency
//! only): seeded proptest configurations, so a test run is reproducible, and
//! a per-quantity record of the largest finite-difference error seen.
//!
//! ```
//! let config = aif_testkit::proptest_config(256);
//! assert_eq!(config.cases, 256);
//! aif_testkit::record_error("example", 1e-9);
//! assert_eq!(aif_testkit::worst("example"), Some(1e-9));
//! ```

use proptest::test_runner::{Config, RngSeed};
use std::collections::BTreeMap;
use std::sync::Mutex;

/// The seed every property test runs with unless `AIF_PROPTEST_SEED` is set
/// (to a number, or to `random`).
pub const DEFAULT_SEED: u64 = 0x00A1_F5EE_D000_0001;

/// A proptest configuration with `cases` cases and a fixed seed; failures
/// are reported with their minimal input rather than persisted to files.
pub fn proptest_config(cases: u32) -> Config {
    let seed = match std::env::var("AIF_PROPTEST_SEED").as_deref() {
        Ok("random") => std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(DEFAULT_SEED, |d| d.as_nanos() as u64),
        Ok(v) => v.parse().unwrap_or(DEFAULT_SEED),
        Err(_) => DEFAULT_SEED,
    };
    Config {
        cases,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        ..Config::default()
    }
}

static WORST: Mutex<BTreeMap<&'static str, f64>> = Mutex::new(BTreeMap::new());

/// Records a relative finite-difference error of quantity `what`; prints the
/// new largest value when it grows (visible with `--nocapture`).
pub fn record_error(what: &'static str, err: f64) {
    if let Ok(mut w) = WORST.lock() {
        let e = w.entry(what).or_insert(0.0);
        if err > *e {
            *e = err;
            println!("{what}: largest relative FD error so far {err:.3e}");
        }
    }
}

/// The largest error recorded for `what`.
pub fn worst(what: &str) -> Option<f64> {
    WORST.lock().ok().and_then(|w| w.get(what).copied())
}
