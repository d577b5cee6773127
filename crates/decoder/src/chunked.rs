//! Whole-network chunking of a decoder batch: the batch is cut into chunks
//! of at most [`ChunkedDecoderWorkspace::chunk`] samples, and each chunk
//! goes through the entire decoder (forward, later its input VJP) on one
//! core, with a workspace of its own.
//!
//! Why: layer by layer, a large batch streams every activation through the
//! shared cache once per layer and synchronises the cores at every layer.
//! A chunk of a few dozen samples keeps its activations in its core's
//! cache from one layer to the next and needs no synchronisation at all;
//! the GEMMs are still batched (a chunk's columns are `samples x pixels`).
//!
//! Results: a sample's output and VJP do not depend on the chunk size, the
//! batch it is in or the thread count (the layers never choose a code path
//! by batch size; `tests/api.rs` checks the bits), so chunking changes the
//! speed and nothing else.

use crate::nets::{Decoder, DecoderWorkspace};
use crate::par::threads;
use crate::{Error, Result, Scalar};
use faer::Par;

/// Default samples per chunk: the paper decoder runs fastest at 16-32
/// samples per chunk and the quarter-width one at 32 (figures in
/// docs/performance.md).
pub const DEFAULT_CHUNK: usize = 32;

/// Workspaces of a chunked decoder pass (see the module docs).
#[derive(Debug)]
pub struct ChunkedDecoderWorkspace<T = f32> {
    par: Par,
    chunk: usize,
    parts: Vec<DecoderWorkspace<T>>,
    /// Layout of the last forward: batch size and samples per chunk.
    layout: Option<(usize, usize)>,
}

impl<T: Scalar> ChunkedDecoderWorkspace<T> {
    /// Chunks of at most `chunk` samples, shared out between the threads of
    /// `par` (one thread: the chunks run in order; a single chunk uses all
    /// of `par` inside its GEMMs). `chunk` must be at least 1.
    pub fn new(par: Par, chunk: usize) -> Result<Self> {
        if chunk == 0 {
            return Err(Error::Config(
                "chunked decoder: chunk size must be at least 1 sample".into(),
            ));
        }
        Ok(ChunkedDecoderWorkspace {
            par,
            chunk,
            parts: Vec::new(),
            layout: None,
        })
    }

    /// Chunks of at most [`DEFAULT_CHUNK`] samples.
    pub fn with_default_chunk(par: Par) -> Self {
        ChunkedDecoderWorkspace {
            par,
            chunk: DEFAULT_CHUNK,
            parts: Vec::new(),
            layout: None,
        }
    }

    /// Most samples per chunk.
    pub fn chunk(&self) -> usize {
        self.chunk
    }

    /// Parallelism.
    pub fn par(&self) -> Par {
        self.par
    }

    /// Batch size of the last forward pass (0 before the first).
    pub fn batch(&self) -> usize {
        self.layout.map_or(0, |(n, _)| n)
    }

    /// Samples per chunk for a batch of `n`: at most `chunk`, and as many
    /// chunks as keep every thread equally busy (a multiple of the thread
    /// count where there are enough samples).
    fn chunk_for(&self, n: usize) -> usize {
        let t = threads(self.par).max(1);
        let rounds = n.div_ceil(t * self.chunk).max(1);
        n.div_ceil(t * rounds).clamp(1, self.chunk)
    }
}

impl<T: Scalar> Decoder<T> {
    /// [`Decoder::forward`] in whole-network chunks (module docs): the same
    /// output bits, in less time at large batches.
    pub fn forward_chunked(
        &self,
        z: &[T],
        batch: usize,
        ws: &mut ChunkedDecoderWorkspace<T>,
        out: &mut [T],
    ) -> Result<()> {
        let a = &self.arch;
        self.check_forward_io(batch, z.len(), out.len())?;
        ws.layout = None;
        let c = ws.chunk_for(batch);
        let chunks = batch.div_ceil(c);
        let inner = inner_par(ws.par, chunks);
        if ws.parts.len() < chunks {
            ws.parts.resize_with(chunks, || {
                let mut p = DecoderWorkspace::new(inner);
                // (these workspaces never compute parameter gradients)
                p.set_input_vjp_only(true);
                p
            });
        }
        let parts = &mut ws.parts[..chunks];
        for p in parts.iter_mut() {
            p.set_par(inner);
        }
        let (l, il) = (a.latent, a.image_len());
        each_chunk(ws.par, parts, (z, c * l), (out, c * il), |p, zc, oc| {
            self.forward(zc, zc.len() / l, p, oc)
        })?;
        ws.layout = Some((batch, c));
        Ok(())
    }

    /// [`Decoder::vjp_input`] at the latents of the last
    /// [`Decoder::forward_chunked`] on `ws`.
    pub fn vjp_input_chunked(
        &self,
        ws: &mut ChunkedDecoderWorkspace<T>,
        upstream: &[T],
        out_z: &mut [T],
    ) -> Result<()> {
        let a = &self.arch;
        let (batch, c) = ws.layout.ok_or_else(|| {
            Error::Config("decoder VJP called before a forward pass on this workspace".into())
        })?;
        crate::error::check_len(
            "decoder VJP upstream (batch x 3 x S x S)",
            batch * a.image_len(),
            upstream.len(),
        )?;
        crate::error::check_len(
            "decoder VJP output (batch x latent)",
            batch * a.latent,
            out_z.len(),
        )?;
        let parts = &mut ws.parts[..batch.div_ceil(c)];
        let (l, il) = (a.latent, a.image_len());
        each_chunk(
            ws.par,
            parts,
            (upstream, c * il),
            (out_z, c * l),
            |p, gc, oz| self.vjp_input(p, gc, oz),
        )
    }
}

/// Runs `f(part, input chunk, output chunk)` for every part, the inputs and
/// outputs cut into chunks of the given lengths (the last may be shorter):
/// in order on the calling thread with one part or one thread in `par`,
/// else one part per rayon task.
fn each_chunk<T: Scalar>(
    par: Par,
    parts: &mut [DecoderWorkspace<T>],
    (input, in_chunk): (&[T], usize),
    (output, out_chunk): (&mut [T], usize),
    f: impl Fn(&mut DecoderWorkspace<T>, &[T], &mut [T]) -> Result<()> + Sync,
) -> Result<()> {
    let run = |(p, (i, o)): (&mut DecoderWorkspace<T>, (&[T], &mut [T]))| f(p, i, o);
    if parts.len() == 1 || threads(par) <= 1 {
        parts
            .iter_mut()
            .zip(input.chunks(in_chunk).zip(output.chunks_mut(out_chunk)))
            .try_for_each(run)
    } else {
        use rayon::prelude::*;
        parts
            .par_iter_mut()
            .zip(
                input
                    .par_chunks(in_chunk)
                    .zip(output.par_chunks_mut(out_chunk)),
            )
            .with_max_len(1)
            .try_for_each(run)
    }
}

/// Parallelism inside one chunk: all of `par` when there is one chunk,
/// else one thread per chunk.
fn inner_par(par: Par, chunks: usize) -> Par {
    if chunks == 1 {
        par
    } else {
        Par::Seq
    }
}
