//! The paper's experiments.
//!
//! This crate owns the trial protocols of MODEL.md section 8 (Posner cueing:
//! endogenous/exogenous x valid/invalid, CTOA; the overt reach task), their
//! seeded generation, the lockstep runner that joins the agent and the scene,
//! the metrics and statistics that decide the paper's findings, the figures
//! and the report.
//!
//! It must not know about: the command line or progress display (callers
//! pass a progress callback), the inside of the networks.
//!
//! # Example: the paper's plan, and one statistic
//!
//! ```
//! use aif_experiments::experiment::ExperimentConfig;
//! use aif_experiments::stats::mean_difference;
//!
//! let plan = ExperimentConfig::default().plan();
//! // 7 CTOAs x 4 conditions x 200 Posner trials + 2 x 500 reach trials.
//! assert_eq!(plan.len(), 7 * 4 * 200 + 2 * 500);
//! let slow = [130.0, 140.0, 150.0, 145.0];
//! let fast = [90.0, 100.0, 95.0, 105.0];
//! assert!(mean_difference(&slow, &fast, 0).positive());
//! ```

pub mod code_state;
pub mod decoder_config;
pub mod eccentricity;
mod error;
pub mod experiment;
pub mod figures;
pub mod precision_demo;
pub mod protocol;
pub mod reference_data;
pub mod report;
pub mod runner;
pub mod sensitivity;
pub mod stats;
pub mod viewer;

pub use error::{ExperimentError, Result};
pub use protocol::{Condition, CueKind, PositionRange, Task, Timeline, TrialSpec, Validity};
pub use runner::{
    run_trials, run_trials_with, Phase, Recorder, RunOptions, RunProgress, StepEstimate,
    StepRecord, TrialOutcome,
};
