//! `cargo xtask config`: print the default experiment config, or check one.

use aif_experiments::experiment::ExperimentConfig;
use std::path::{Path, PathBuf};

/// Options of `cargo xtask config`.
#[derive(Debug, clap::Args)]
#[command(arg_required_else_help = true)]
pub struct ConfigArgs {
    /// Print the default config (TOML) to stdout
    #[arg(long)]
    pub print_default: bool,
    /// Parse and validate a config file, naming the first bad key
    #[arg(long, value_name = "FILE")]
    pub check: Option<PathBuf>,
}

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
pub fn config(args: &ConfigArgs) -> Result<(), String> {
    if let Some(p) = &args.check {
        let c = load(p)?;
        println!(
            "{}: ok ({} convention, {} Posner trials per condition at CTOAs {:?}, {} reach trials per mode, seed {})",
            p.display(),
            c.agent.convention,
            c.trials_per_condition,
            c.ctoas,
            c.reach_trials,
            c.seed
        );
    }
    if args.print_default {
        print!(
            "# Default experiment config (cargo xtask config --print-default).\n# Edit and pass with --config; unknown keys are errors.\n{}",
            to_toml(&ExperimentConfig::default())?
        );
    }
    Ok(())
}
