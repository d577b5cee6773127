//! The paper's active-inference camera agent.
//!
//! This crate owns the composition: the belief layout of MODEL.md section 2
//! (from `aif-intentions`), the three sensory channels (cue and
//! proprioception as identity maps, vision through a VAE decoder adapted to
//! a [`SensoryChannel`](aif_filtering::SensoryChannel) by [`DecoderChannel`]),
//! their precisions, the intention dynamics, the update rules of the chosen
//! convention, and the action update (top-down or bottom-up overt
//! attention). [`Agent`] steps a lockstep batch of independent agents, so the
//! decoder runs one batched forward and one batched VJP per step.
//! [`AgentConfig`] holds every constant of MODEL.md sections 4-6 and loads
//! from TOML.
//!
//! It must not know about: the scene or trials (it sees [`SenseFrame`]s and
//! returns camera velocities), statistics, the command line.
//!
//! # Example
//!
//! ```
//! use aif_agent::AgentConfig;
//! let config = AgentConfig::default();
//! assert_eq!(config.dt, 0.4);
//! let text = config.to_toml().unwrap();
//! assert_eq!(AgentConfig::from_toml(&text).unwrap(), config);
//! assert!(AgentConfig::from_toml("dt = -1.0").is_err());
//! ```

mod agent;
mod calibration;
mod config;
mod error;
mod networks;
mod standin;

pub use agent::{generative_model, ActionMode, Agent, SenseFrame};
pub use aif_filtering::{BoundOrders, Par};
pub use calibration::{
    CalibrationSpec, ExcessBlob, PresenceLaw, PresenceSplice, RestExcessDecoder, REST_PRESENCE,
};
pub use config::{ActionConfig, AgentConfig, BeliefBounds};
pub use error::{AgentError, Result};
pub use networks::{
    DecoderChannel, LatentDecoder, LatentEncoder, NeuralDecoder, NeuralEncoder, TimedDecoder,
    DECODER_MAX_BATCH,
};
pub use standin::{CentroidEncoder, FaintSphereOverlay, RestRecentredDecoder, SoftSphereDecoder};
