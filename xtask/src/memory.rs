//! Refuses, before any work starts, a run whose estimated memory does not fit
//! the machine's available memory (`MemAvailable` of `/proc/meminfo`; where
//! that cannot be read, nothing is refused).

/// Bytes the machine has available now, if the system says.
fn available_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

fn gib(bytes: u64) -> f64 {
    bytes as f64 / (1u64 << 30) as f64
}

/// `Err` naming `what` and both figures when `bytes` exceeds what is
/// available.
pub fn check_fits(bytes: u64, what: &str) -> Result<(), String> {
    check_fits_in(bytes, available_bytes(), what)
}

fn check_fits_in(bytes: u64, available: Option<u64>, what: &str) -> Result<(), String> {
    match available {
        Some(free) if bytes > free => Err(format!(
            "{what} needs about {:.1} GiB of memory, more than the {:.1} GiB available",
            gib(bytes),
            gib(free)
        )),
        _ => Ok(()),
    }
}

/// Bytes one trial holds while it runs in a lockstep batch (its agent's
/// beliefs, senses, predictions and precisions, its world and its image),
/// rounded up from the paper run's peak (`docs/performance.md`).
pub const BYTES_PER_ACTIVE_TRIAL: u64 = 600 << 10;

/// Estimated peak bytes of `reproduce` for `config`: its largest lockstep
/// batch (Posner and reach trials run apart, each in batches of at most
/// `batch_size`) at [`BYTES_PER_ACTIVE_TRIAL`], saturating.
pub fn reproduce_bytes(config: &aif_experiments::experiment::ExperimentConfig) -> u64 {
    let posner = (4 * config.ctoas.len() as u64).saturating_mul(config.trials_per_condition as u64);
    let reach = 2 * config.reach_trials as u64;
    let active = posner.max(reach).min(config.batch_size as u64);
    active.saturating_mul(BYTES_PER_ACTIVE_TRIAL)
}

/// Bytes of `n` rendered 3 x 32 x 32 f32 images with their 4 f32 labels,
/// saturating.
pub fn images_bytes(n: usize) -> u64 {
    (n as u64).saturating_mul((3 * 32 * 32 + 4) * 4)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_what_does_not_fit_and_names_it() {
        let e = check_fits_in(
            images_bytes(1_000_000_000),
            Some(8 << 30),
            "rendering 1000000000 images",
        )
        .unwrap_err();
        assert!(
            e.contains("rendering 1000000000 images")
                && e.contains("11459.0 GiB")
                && e.contains("8.0 GiB"),
            "{e}"
        );
        assert!(check_fits_in(images_bytes(2000), Some(8 << 30), "x").is_ok());
        // the paper's run fits a 24 GiB machine; a million trials per condition do not
        let mut c = aif_experiments::experiment::ExperimentConfig::default();
        assert!(check_fits_in(reproduce_bytes(&c), Some(20 << 30), "x").is_ok());
        c.trials_per_condition = 100_000;
        assert!(check_fits_in(reproduce_bytes(&c), Some(20 << 30), "x").is_err());
        // ... unless the batch is bounded
        c.batch_size = 5000;
        assert!(check_fits_in(reproduce_bytes(&c), Some(20 << 30), "x").is_ok());
        // without a figure from the system nothing is refused
        assert!(check_fits_in(u64::MAX, None, "x").is_ok());
    }
}
