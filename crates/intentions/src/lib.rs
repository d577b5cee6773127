//! Flexible intentions: the dynamics of the model's prior.
//!
//! This crate owns the intention trait ([`Intention`]: a target `h_k(mu)`),
//! the dynamics they induce with gain `k` and per-intention precisions
//! `Gamma_k` ([`IntentionDynamics`], an [`aif_filtering::Dynamics`]) with the
//! rule that selects the active intention, the paper's "attend the red
//! target" intention ([`AttendRedTarget`]), and the paper's belief layout
//! ([`BeliefLayout`], with the convention's update rules for that layout),
//! since the intentions are what give each entry its meaning.
//!
//! It must not know about: neural networks, images, precisions of the
//! senses, the scene. Camera geometry enters only as the three numbers of
//! [`PinholeAngles`].
//!
//! # Example: the target of a cued agent
//!
//! ```
//! use aif_intentions::{AttendRedConfig, AttendRedTarget, BeliefLayout as L, Intention};
//!
//! let mut mu = vec![0.0; L::DIM];
//! mu[L::CUE_U] = 0.5; // cue to the right ...
//! mu[L::CUE_STRENGTH] = 1.0; // ... switched on
//! mu[L::Z_PRESENCE] = -1.0;
//! mu[L::FOCUS_AMPLITUDE] = 1.0;
//! let mut h = vec![0.0; L::DIM];
//! AttendRedTarget::new(AttendRedConfig::default()).target(&mu, &mut h);
//! assert_eq!(h[L::FOCUS_U], 0.5); // the focus is pulled to the cue
//! assert!(h[L::Z_U] > 0.0 && h[L::Z_U] < 0.5); // the position belief partly
//! ```

mod attend_red;
mod error;
mod intention;
mod layout;

pub use attend_red::{AttendRedConfig, AttendRedTarget, IntentionConfig, PinholeAngles};
pub use error::{IntentionError, Result};
pub use intention::{Intention, IntentionDynamics};
pub use layout::{
    BeliefLayout, BeliefView, REFERENCE_ERROR_DAMPER_AMPLITUDE, REFERENCE_TRACE_DAMPER_AMPLITUDE,
    REFERENCE_TRACE_DAMPER_CENTRE,
};
