//! The visual generative model as a sensory channel: anything that decodes
//! a latent into an image and back-propagates through it.

use aif_decoder::{ChunkedDecoderWorkspace, Decoder, Encoder, EncoderWorkspace, Par};
use aif_filtering::{ComponentError, ComponentResult, SensoryChannel};
use rayon::prelude::*;
use std::ops::Range;

/// Largest batch the visual channel passes to one decoder call: the model
/// splits larger batches into sub-batches of this size (bounded activation
/// memory whatever the number of agents stepped together).
pub const DECODER_MAX_BATCH: usize = 512;

/// `dst[i] = f(src[i])` for two equal-length buffers of `per_sample`-value
/// samples, split over the tasks of `par` (elementwise: results do not
/// depend on the split).
pub(crate) fn par_map<S: Copy + Sync, D: Send>(
    par: aif_filtering::Par,
    per_sample: usize,
    src: &[S],
    dst: &mut [D],
    f: impl Fn(S) -> D + Sync,
) {
    let n = src.len().min(dst.len());
    let (src, dst) = (&src[..n], &mut dst[..n]);
    let batch = n / per_sample.max(1);
    let chunk = par.chunk(batch.max(1)) * per_sample.max(1);
    if par.degree() == 1 || batch < 2 {
        dst.iter_mut().zip(src).for_each(|(d, &s)| *d = f(s));
        return;
    }
    dst.par_chunks_mut(chunk)
        .zip(src.par_chunks(chunk))
        .for_each(|(d, s)| d.iter_mut().zip(s).for_each(|(d, &s)| *d = f(s)));
}

/// Wraps a [`LatentDecoder`] and adds the wall time spent in its calls to a
/// shared counter (nanoseconds): how benchmarks split an agent step into the
/// decoder's share and the rest.
pub struct TimedDecoder<D> {
    /// The decoder timed.
    pub inner: D,
    /// Nanoseconds spent in `decode` and `decode_vjp` so far.
    pub spent: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl<D: LatentDecoder> TimedDecoder<D> {
    fn timed<R>(&mut self, f: impl FnOnce(&mut D) -> R) -> R {
        let t = std::time::Instant::now();
        let r = f(&mut self.inner);
        self.spent.fetch_add(
            t.elapsed().as_nanos() as u64,
            std::sync::atomic::Ordering::Relaxed,
        );
        r
    }
}

impl<D: LatentDecoder> LatentDecoder for TimedDecoder<D> {
    fn latent_dim(&self) -> usize {
        self.inner.latent_dim()
    }
    fn image_len(&self) -> usize {
        self.inner.image_len()
    }
    fn decode(&mut self, z: &[f32], batch: usize, out: &mut [f32]) -> Result<(), ComponentError> {
        self.timed(|d| d.decode(z, batch, out))
    }
    fn decode_vjp(&mut self, upstream: &[f32], out_z: &mut [f32]) -> Result<(), ComponentError> {
        self.timed(|d| d.decode_vjp(upstream, out_z))
    }
}

/// A latent -> image model with its input vector-Jacobian product (the VAE
/// decoder, a small test network or an analytic stand-in).
pub trait LatentDecoder: Send {
    /// Latent size.
    fn latent_dim(&self) -> usize;
    /// Values per image (`3 x 32 x 32`).
    fn image_len(&self) -> usize;
    /// Decodes `batch` latents (`batch x latent`) into `out` (`batch x image_len`).
    fn decode(&mut self, z: &[f32], batch: usize, out: &mut [f32]) -> Result<(), ComponentError>;
    /// `J^T upstream` at the latents of the last `decode` (`out_z`: `batch x latent`).
    fn decode_vjp(&mut self, upstream: &[f32], out_z: &mut [f32]) -> Result<(), ComponentError>;
}

/// An image -> latent-mean model (used to initialise the beliefs).
pub trait LatentEncoder: Send {
    /// Latent size.
    fn latent_dim(&self) -> usize;
    /// Values per image.
    fn image_len(&self) -> usize;
    /// Posterior means of `batch` images into `out` (`batch x latent`).
    fn encode_mean(
        &mut self,
        images: &[f32],
        batch: usize,
        out: &mut [f32],
    ) -> Result<(), ComponentError>;
}

/// The VAE decoder of `aif-decoder` with its reusable workspace.
pub struct NeuralDecoder {
    decoder: Decoder<f32>,
    ws: ChunkedDecoderWorkspace<f32>,
}

impl NeuralDecoder {
    /// Wraps a decoder; `par` is the parallelism of its GEMMs. The batch
    /// runs in whole-network chunks of
    /// [`aif_decoder::chunked::DEFAULT_CHUNK`] samples, one chunk
    /// per core (the same bits as one pass over the batch, faster).
    pub fn new(decoder: Decoder<f32>, par: Par) -> Self {
        Self {
            decoder,
            ws: ChunkedDecoderWorkspace::with_default_chunk(par),
        }
    }

    /// [`NeuralDecoder::new`] with chunks of at most `chunk` samples
    /// (an error for 0).
    pub fn with_chunk(
        decoder: Decoder<f32>,
        par: Par,
        chunk: usize,
    ) -> Result<Self, ComponentError> {
        Ok(Self {
            decoder,
            ws: ChunkedDecoderWorkspace::new(par, chunk)?,
        })
    }
}

impl LatentDecoder for NeuralDecoder {
    fn latent_dim(&self) -> usize {
        self.decoder.arch.latent
    }
    fn image_len(&self) -> usize {
        self.decoder.arch.image_len()
    }
    fn decode(&mut self, z: &[f32], batch: usize, out: &mut [f32]) -> Result<(), ComponentError> {
        Ok(self.decoder.forward_chunked(z, batch, &mut self.ws, out)?)
    }
    fn decode_vjp(&mut self, upstream: &[f32], out_z: &mut [f32]) -> Result<(), ComponentError> {
        Ok(self
            .decoder
            .vjp_input_chunked(&mut self.ws, upstream, out_z)?)
    }
}

/// The VAE encoder of `aif-decoder` with its reusable workspace.
pub struct NeuralEncoder {
    encoder: Encoder<f32>,
    ws: EncoderWorkspace<f32>,
    log_std: Vec<f32>,
}

impl NeuralEncoder {
    /// Wraps an encoder.
    pub fn new(encoder: Encoder<f32>, par: Par) -> Self {
        Self {
            encoder,
            ws: EncoderWorkspace::new(par),
            log_std: Vec::new(),
        }
    }
}

impl LatentEncoder for NeuralEncoder {
    fn latent_dim(&self) -> usize {
        self.encoder.arch.latent
    }
    fn image_len(&self) -> usize {
        self.encoder.arch.image_len()
    }
    fn encode_mean(
        &mut self,
        images: &[f32],
        batch: usize,
        out: &mut [f32],
    ) -> Result<(), ComponentError> {
        self.log_std.resize(batch * self.encoder.arch.latent, 0.0);
        Ok(self
            .encoder
            .forward(images, batch, &mut self.ws, out, &mut self.log_std)?)
    }
}

/// The visual channel: `g(mu) = decoder(mu[latent])`, a channel-first image
/// of `cells = pixels` and `replicas = 3` colours. Converts the filtering
/// layer's f64 to the network's f32 and back (split over the tasks of its
/// [`Par`](aif_filtering::Par)).
///
/// Asks the model for sub-batches of at most [`DECODER_MAX_BATCH`]
/// ([`SensoryChannel::max_batch`]); called with a larger batch anyway, it
/// decodes it in sub-batches and re-decodes each earlier sub-batch before
/// its VJP (same values, more work).
pub struct DecoderChannel {
    decoder: Box<dyn LatentDecoder>,
    belief_dim: usize,
    latent: Range<usize>,
    replicas: usize,
    par: aif_filtering::Par,
    max_batch: usize,
    batch: usize,
    z: Vec<f32>,
    image: Vec<f32>,
    upstream: Vec<f32>,
    grad_z: Vec<f32>,
}

impl DecoderChannel {
    /// A channel reading `latent` of a `belief_dim`-entry belief.
    pub fn new(
        decoder: Box<dyn LatentDecoder>,
        belief_dim: usize,
        latent: Range<usize>,
    ) -> Result<Self, String> {
        if latent.len() != decoder.latent_dim() || latent.end > belief_dim {
            return Err(format!(
                "decoder latent size {} does not fit belief entries {latent:?} of {belief_dim}",
                decoder.latent_dim()
            ));
        }
        if !decoder.image_len().is_multiple_of(3) {
            return Err(format!(
                "decoder image length {} is not 3 colour planes",
                decoder.image_len()
            ));
        }
        Ok(Self {
            decoder,
            belief_dim,
            latent,
            replicas: 3,
            par: aif_filtering::Par::Seq,
            max_batch: DECODER_MAX_BATCH,
            batch: 0,
            z: Vec::new(),
            image: Vec::new(),
            upstream: Vec::new(),
            grad_z: Vec::new(),
        })
    }

    /// The same channel with another largest decoder batch (at least 1).
    pub fn with_max_batch(mut self, max_batch: usize) -> Self {
        self.max_batch = max_batch.max(1);
        self
    }
}

impl SensoryChannel for DecoderChannel {
    fn belief_dim(&self) -> usize {
        self.belief_dim
    }
    fn cells(&self) -> usize {
        self.decoder.image_len() / self.replicas
    }
    fn replicas(&self) -> usize {
        self.replicas
    }
    fn max_batch(&self) -> usize {
        self.max_batch
    }
    fn set_par(&mut self, par: aif_filtering::Par) {
        self.par = par;
    }
    fn predict(&mut self, beliefs: &[f64], batch: usize, out: &mut [f64]) -> ComponentResult {
        let (n, l) = (self.belief_dim, self.latent.len());
        let len = self.decoder.image_len();
        if beliefs.len() < batch * n || out.len() < batch * len {
            return Err(format!(
                "decoder channel: {batch} samples need {} belief and {} output values, got {} and {}",
                batch * n,
                batch * len,
                beliefs.len(),
                out.len()
            )
            .into());
        }
        self.z.clear();
        for b in 0..batch {
            let row = &beliefs[b * n..(b + 1) * n];
            self.z
                .extend(row[self.latent.clone()].iter().map(|&v| v as f32));
        }
        debug_assert_eq!(self.z.len(), batch * l);
        let sub = self.max_batch.min(batch.max(1));
        self.image.resize(sub * len, 0.0);
        let mut start = 0;
        while start < batch {
            let end = (start + sub).min(batch);
            let m = end - start;
            self.decoder
                .decode(&self.z[start * l..end * l], m, &mut self.image[..m * len])?;
            par_map(
                self.par,
                len,
                &self.image[..m * len],
                &mut out[start * len..end * len],
                |v| v as f64,
            );
            start = end;
        }
        self.batch = batch;
        Ok(())
    }
    fn upstream_f32(&self) -> bool {
        true
    }
    fn vjp_f32(
        &mut self,
        _beliefs: &[f64],
        upstream: &[f32],
        batch: usize,
        out: &mut [f64],
    ) -> ComponentResult {
        self.vjp_any(upstream, batch, out)
    }
    fn vjp(
        &mut self,
        _beliefs: &[f64],
        upstream: &[f64],
        batch: usize,
        out: &mut [f64],
    ) -> ComponentResult {
        self.vjp_any(upstream, batch, out)
    }
}

/// An upstream the decoder channel can feed to the f32 network.
trait Upstream: Copy + Send + Sync {
    fn to_f32(self) -> f32;
    /// The slice itself when it is already f32.
    fn as_f32(s: &[Self]) -> Option<&[f32]>;
}
impl Upstream for f64 {
    fn to_f32(self) -> f32 {
        self as f32
    }
    fn as_f32(_: &[Self]) -> Option<&[f32]> {
        None
    }
}
impl Upstream for f32 {
    fn to_f32(self) -> f32 {
        self
    }
    fn as_f32(s: &[Self]) -> Option<&[f32]> {
        Some(s)
    }
}

impl DecoderChannel {
    /// The VJP for an f64 upstream (converted to f32) or an f32 one (used
    /// as it is).
    fn vjp_any<U: Upstream>(
        &mut self,
        upstream: &[U],
        batch: usize,
        out: &mut [f64],
    ) -> ComponentResult {
        let (n, l) = (self.belief_dim, self.latent.len());
        let len = self.decoder.image_len();
        if batch != self.batch || upstream.len() < batch * len || out.len() < batch * n {
            return Err(format!(
                "decoder channel: vjp of {batch} samples after a predict of {} (upstream {}, output {})",
                self.batch,
                upstream.len(),
                out.len()
            )
            .into());
        }
        let sub = self.max_batch.min(batch.max(1));
        if U::as_f32(&[]).is_none() {
            self.upstream.resize(sub * len, 0.0);
        }
        self.grad_z.resize(batch * l, 0.0);
        // The last sub-batch's activations are live; earlier ones are decoded again.
        let count = batch.div_ceil(sub);
        for k in (0..count).rev() {
            let (start, end) = (k * sub, ((k + 1) * sub).min(batch));
            let m = end - start;
            if k + 1 != count {
                self.image.resize(sub * len, 0.0);
                self.decoder
                    .decode(&self.z[start * l..end * l], m, &mut self.image[..m * len])?;
            }
            let up = &upstream[start * len..end * len];
            let up: &[f32] = match U::as_f32(up) {
                Some(f) => f,
                None => {
                    par_map(self.par, len, up, &mut self.upstream[..m * len], U::to_f32);
                    &self.upstream[..m * len]
                }
            };
            self.decoder
                .decode_vjp(up, &mut self.grad_z[start * l..end * l])?;
        }
        out[..batch * n].iter_mut().for_each(|v| *v = 0.0);
        for b in 0..batch {
            for (k, j) in self.latent.clone().enumerate() {
                out[b * n + j] = self.grad_z[b * l + k] as f64;
            }
        }
        Ok(())
    }
}
