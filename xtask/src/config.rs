//! `cargo xtask config`: print the default experiment config, or check one.

use crate::args::{help, Args, Spec};
use aif_experiments::experiment::ExperimentConfig;
use std::path::Path;

const SPEC: Spec = &[
    (
        "print-default",
        false,
        "print the default config (TOML) to stdout",
    ),
    (
        "check",
        true,
        "parse and validate a config file, naming the first bad key",
    ),
];

/// Reads and validates an experiment config TOML; errors name the file and
/// the key (unknown keys and out-of-range values are refused).
pub fn load(path: &Path) -> Result<ExperimentConfig, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("could not read the config {}: {e}", path.display()))?;
    let config = toml::from_str::<ExperimentConfig>(&text)
        .map_err(|e| format!("could not parse the config {}: {e}", path.display()))?;
    config
        .validate()
        .map_err(|e| format!("config {}: {e}", path.display()))?;
    Ok(config)
}

/// The config as TOML.
pub fn to_toml(config: &ExperimentConfig) -> Result<String, String> {
    toml::to_string_pretty(config).map_err(|e| format!("could not encode the config: {e}"))
}

/// `cargo xtask config`.
pub fn config(argv: &[String]) -> Result<(), String> {
    const SUMMARY: &str = "experiment configs (TOML): every duration, trial count, model constant, the convention and the seed; used by `reproduce --config F` and `trial --config F`";
    if argv.iter().any(|a| a == "--help") || argv.is_empty() {
        print!("{}", help("config", SUMMARY, SPEC));
        return Ok(());
    }
    let args = Args::parse(argv, SPEC)?;
    if let Some(p) = args.get("check") {
        let c = load(Path::new(p))?;
        println!(
            "{p}: ok ({} convention, {} Posner trials per condition at CTOAs {:?}, {} reach trials per mode, seed {})",
            c.agent.convention, c.trials_per_condition, c.ctoas, c.reach_trials, c.seed
        );
    }
    if args.flag("print-default") {
        print!(
            "# Default experiment config (cargo xtask config --print-default).\n# Edit and pass with --config; unknown keys are errors.\n{}",
            to_toml(&ExperimentConfig::default())?
        );
    }
    Ok(())
}
