//! # aif-decoder: the visual generative model (a convolutional VAE) on faer
//!
//! This crate owns
//!
//! * the **layers** ([`layers`]): linear, 2-D convolution (3x3 stride 1/2,
//!   1x1 stride 1/2), 4x4 stride-2 transposed convolution, positional norm
//!   (LayerNorm over channels per pixel), ReLU, nearest x2 upsampling, global
//!   average pooling, and the pre-activation bottleneck residual block
//!   ([`block`]), each with a batched forward pass, an input vector-Jacobian
//!   product and parameter gradients;
//! * the **encoder and decoder** ([`Encoder`], [`Decoder`], [`Vae`]) of the
//!   paper's architecture, with configurable widths ([`Architecture`]);
//! * **training** ([`train`]): beta-VAE loss with per-image supervised prior
//!   means, AdamW, warm-ups, checkpoint and resume; **distillation**
//!   ([`distill`]): a smaller decoder taught to match a trained one, in its
//!   outputs and directional derivatives, over a box of latents;
//! * the **weights file format** ([`weights`], documented in
//!   `docs/weights-format.md`) and an **importer** for PyTorch exports
//!   ([`import`]);
//! * a **benchmark** (`bench`, with the `bench-internals` feature, which
//!   `cargo xtask bench` enables).
//!
//! It knows nothing of active inference, beliefs, precisions or the scene:
//! it maps latents to images and back, and gives the vector-Jacobian
//! products an agent needs. Training data come through the
//! [`train::BatchProvider`] trait.
//!
//! ## Numerics and performance
//!
//! Everything runs in `f32` (the layers are generic over [`Scalar`] so that
//! the tests can check gradients in `f64`). Activations are stored
//! channel-major over the batch (see [`layers`]), so that a convolution
//! over a batch is a few large GEMMs through faer (im2col/col2im over
//! chunks of samples sized for the L2 cache), not a loop over samples.
//! Parallelism is an explicit [`Par`] held by each workspace, never global
//! state: with several threads, the chunks of a convolution run on
//! different cores (each GEMM on one thread), and the norms run in
//! parallel over pixel blocks (`docs/performance.md` has the measured
//! effect of these choices). Workspaces ([`DecoderWorkspace`],
//! [`EncoderWorkspace`]) keep the activations of the last forward pass for
//! the VJP and only grow, so repeated calls with the same batch size do not
//! allocate. [`ChunkedDecoderWorkspace`] runs a large batch as
//! whole-network chunks, one per core ([`chunked`]): what the agent uses.
//! A sample's output bits never depend on the batch, chunk or thread count
//! it is computed in (no layer picks its algorithm by batch size;
//! `tests/api.rs`).
//!
//! The outputs and VJPs match the PyTorch reference to ~2e-6 relative
//! (`tests/conformance_reference_vae.rs`).
//!
//! ## SIMD kernels and the portable paths
//!
//! Where the CPU has the instruction set, a few layers run kernels of this
//! crate's own (AVX-512 or AVX2 transposed convolutions, an AVX2 narrowing
//! 3x3 convolution for the head, AVX2 few-column products at batch 1, AVX
//! sums in the norm's parameter gradients), each giving the bits of the
//! portable path it replaces (unit tests compare the two). Setting the
//! environment variable `AIF_DECODER_PORTABLE=1` (any value but empty or
//! `0`; read once per process) switches them all off, so that every layer
//! takes its portable path: for checking those bits on any machine, or for
//! ruling the kernels out when chasing a problem. faer's GEMM still picks
//! its own kernels for the CPU. `docs/performance.md` has the figures.
//!
//! ## Example
//!
//! ```
//! use aif_decoder::{rng::Rng, Architecture, DecoderWorkspace, Par, Vae};
//!
//! // a small network (the paper's is `Architecture::paper()`)
//! let arch = Architecture::new(vec![8, 16, 16], 16, 8)?; // 8x8 images
//! let vae = Vae::<f32>::random(&arch, &mut Rng::new(0))?;
//!
//! let batch = 2;
//! let z = vec![0.1f32; batch * arch.latent];
//! let mut image = vec![0.0f32; batch * arch.image_len()];
//! let mut ws = DecoderWorkspace::new(Par::Seq);
//! vae.decoder.forward(&z, batch, &mut ws, &mut image)?;
//!
//! // J^T g at the same latents, reusing the activations cached in `ws`
//! let upstream = vec![1.0f32; image.len()];
//! let mut grad_z = vec![0.0f32; z.len()];
//! vae.decoder.vjp_input(&mut ws, &upstream, &mut grad_z)?;
//!
//! // shape mismatches are errors, not panics
//! assert!(vae.decoder.forward(&z[..3], batch, &mut ws, &mut image).is_err());
//! # Ok::<(), aif_decoder::Error>(())
//! ```

/// Declares a method `pub` with the `bench-internals` feature and
/// `pub(crate)` without it: the internals (the fused norm passes, the
/// input-VJP-only workspaces) that the crate's benchmarks, profiling
/// examples and tests call, but downstream users do not see.
macro_rules! internal {
    ($(#[$meta:meta])* fn $($rest:tt)*) => {
        #[cfg(feature = "bench-internals")]
        $(#[$meta])* pub fn $($rest)*
        #[cfg(not(feature = "bench-internals"))]
        $(#[$meta])* pub(crate) fn $($rest)*
    };
}

pub mod arch;
#[cfg(feature = "bench-internals")]
pub mod bench;
pub mod block;
pub mod chunked;
pub mod distill;
pub mod error;
mod gemm;
pub mod import;
mod kernels;
pub mod layers;
mod lazy_copy;
pub mod nets;
mod par;
pub mod rng;
pub mod scalar;
pub mod train;
pub mod weights;

pub use arch::Architecture;
pub use chunked::ChunkedDecoderWorkspace;
pub use error::{Error, Result};
pub use faer::Par;
pub use nets::{Decoder, DecoderWorkspace, Encoder, EncoderWorkspace, Vae};
pub use scalar::Scalar;
