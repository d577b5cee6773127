//! Generalized filtering for active inference.
//!
//! This crate owns the mathematics every model above it shares:
//!
//! * beliefs in generalized coordinates of motion ([`Beliefs`], any number of
//!   orders, batched) and the shift operator [`shift`];
//! * the Laplace-Gaussian free energy of any set of sensory channels with
//!   diagonal precisions that may depend on beliefs and senses, plus dynamics
//!   flows between orders ([`GenerativeModel::free_energy`]);
//! * the belief update of the paper's equation `belief_update`
//!   ([`GenerativeModel::belief_update`]) and explicit Euler integration
//!   with optional clipping ([`integrate`]);
//! * the boundaries, as traits: [`SensoryChannel`], [`Precision`],
//!   [`Dynamics`]; and the [`Convention`] value
//!   (`Exact` | `Reference`) with the [`UpdateRules`] it configures here.
//!
//! The action (overt attention) lives with the agent, which owns the
//! camera's sense model (`aif-agent`, checked there against central
//! differences of `F`); this crate's updates are the beliefs'.
//!
//! It must not know about: neural networks, images, the scene, the paper's
//! belief layout (which entry is the focus or the camera), intentions. Those
//! live in the crates above and reach this one only through the traits.
//!
//! # Example: a 1-D belief tracking a sense
//!
//! ```
//! use aif_filtering::*;
//!
//! /// Constant precision 2 on one cell.
//! struct Fixed;
//! impl Precision for Fixed {
//!     fn cells(&self) -> usize { 1 }
//!     fn precision(&self, _: &[f64], _: &[f64], out: &mut [f64]) -> ComponentResult {
//!         out[0] = 2.0;
//!         Ok(())
//!     }
//!     fn precision_vjp_belief(&self, _: &[f64], _: &[f64], _: &[f64], _: usize, out: &mut [f64]) -> ComponentResult {
//!         out.iter_mut().for_each(|v| *v = 0.0);
//!         Ok(())
//!     }
//!     fn precision_vjp_sense(&self, _: &[f64], _: &[f64], _: &[f64], out: &mut [f64]) -> ComponentResult {
//!         out.iter_mut().for_each(|v| *v = 0.0);
//!         Ok(())
//!     }
//!     fn depends_on_belief(&self) -> bool { false }
//!     fn depends_on_sense(&self) -> bool { false }
//! }
//!
//! # fn main() -> Result<()> {
//! let mut model = GenerativeModel::new(2, 1)?;
//! model.add_channel(ChannelTerm {
//!     name: "position".into(),
//!     channel: Box::new(IdentityChannel::new(1, vec![0])?),
//!     precision: Box::new(Fixed),
//!     weight: 1.0,
//! })?;
//! let rules = UpdateRules::exact(1, 0.1);
//! let mut beliefs = Beliefs::zeros(1, 2, 1)?;
//! let mut update = beliefs.clone();
//! for _ in 0..200 {
//!     model.step(&mut beliefs, &[&[1.0]], &rules, &mut update)?;
//! }
//! assert!((beliefs.order(0, 0)[0] - 1.0).abs() < 0.05);
//! # Ok(())
//! # }
//! ```
//!
//! See `examples/track_1d.rs` for a complete tracker: a belief in four
//! generalized orders following a noisy sinusoidal target, with its own
//! dynamics (`cargo run --release -p aif-filtering --example track_1d`).

mod convention;
mod error;
mod generalized;
mod identity;
mod model;
mod par;
mod traits;

pub use convention::{
    Bound, BoundOrders, Convention, ErrorRule, TraceRule, UpdateRules, REFERENCE_CLIP,
};
pub use error::{ComponentError, FilteringError, Result};
pub use generalized::{shift, Beliefs};
pub use identity::IdentityChannel;
pub use model::{integrate, ChannelState, ChannelTerm, DynamicsTerm, GenerativeModel};
pub use par::Par;
pub use traits::{ComponentResult, Dynamics, Precision, Scratch, SensoryChannel};
