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

mod error;
pub mod experiment;
pub mod figures;
pub mod precision_demo;
pub mod protocol;
pub mod report;
pub mod runner;
pub mod stats;

pub use error::{ExperimentError, Result};
pub use protocol::{Condition, CueKind, PositionRange, Task, Timeline, TrialSpec, Validity};
pub use runner::{run_trials, Phase, Recorder, StepRecord, TrialOutcome};
