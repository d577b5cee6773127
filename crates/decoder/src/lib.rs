//! placeholder
pub mod arch;
pub mod bench;
pub mod block;
pub mod error;
mod gemm;
pub mod import;
pub mod layers;
pub mod nets;
mod par;
pub mod rng;
pub mod scalar;
pub mod train;
pub mod weights;

pub use arch::Architecture;
pub use error::{Error, Result};
pub use faer::Par;
pub use nets::{Decoder, DecoderWorkspace, Encoder, EncoderWorkspace, Vae};
pub use scalar::Scalar;
