//! The encoder, the decoder and the VAE that pairs them.

use crate::arch::Architecture;
use crate::block::{BlockKind, MidConv, ResBlock, ResBlockCache};
use crate::error::check_len;
use crate::layers::{
    cnhw_to_nchw, global_avg_pool, global_avg_pool_backward, nchw_to_cnhw, relu_backward_inplace,
    relu_inplace, sized, BatchShape, Conv2d, ConvTranspose2d, LayerNorm, Linear,
};
use crate::par::{threads, PairHelper, SyncPtr};
use crate::rng::Rng;
use crate::{Error, Result, Scalar};
use faer::Par;

/// A named parameter tensor (read-only view), PyTorch state-dict naming.
#[derive(Debug)]
pub struct TensorRef<'a, T> {
    /// State-dict name, e.g. `decoder.net.4.block.5.weight`.
    pub name: String,
    /// PyTorch shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: &'a [T],
}

/// A named parameter tensor (mutable view).
#[derive(Debug)]
pub struct TensorMut<'a, T> {
    /// State-dict name.
    pub name: String,
    /// PyTorch shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: &'a mut Vec<T>,
}

macro_rules! tensor_lists {
    ($($ty:ident => |$s:ident| [($wname:expr, $wshape:expr, $w:ident), ($bname:expr, $bshape:expr, $b:ident)]);* $(;)?) => {
        $(
        impl<T: Scalar> $ty<T> {
            /// Appends this layer's tensors (names prefixed by `prefix`).
            pub fn push_tensors<'a>(&'a self, prefix: &str, out: &mut Vec<TensorRef<'a, T>>) {
                let $s = self;
                out.push(TensorRef { name: format!("{prefix}{}", $wname), shape: $wshape, data: $s.$w() });
                out.push(TensorRef { name: format!("{prefix}{}", $bname), shape: $bshape, data: &$s.$b });
            }
            /// Appends this layer's tensors mutably (through
            /// `tensors_mut`, which drops the layer's derived copies).
            pub fn push_tensors_mut<'a>(&'a mut self, prefix: &str, out: &mut Vec<TensorMut<'a, T>>) {
                let shapes = { let $s = &*self; [$wshape, $bshape] };
                let [ws, bs] = shapes;
                let [w, b] = self.tensors_mut();
                out.push(TensorMut { name: format!("{prefix}{}", $wname), shape: ws, data: w });
                out.push(TensorMut { name: format!("{prefix}{}", $bname), shape: bs, data: b });
            }
        }
        )*
    };
}

tensor_lists! {
    Linear => |s| [("weight", vec![s.n_out, s.n_in], weight), ("bias", vec![s.n_out], bias)];
    Conv2d => |s| [("weight", vec![s.cout, s.cin, s.k, s.k], weight), ("bias", vec![s.cout], bias)];
    ConvTranspose2d => |s| [("weight", vec![s.cin, s.cout, s.k, s.k], weight), ("bias", vec![s.cout], bias)];
    LayerNorm => |s| [("weight", vec![s.c], gamma), ("bias", vec![s.c], beta)];
}

impl<T: Scalar> ResBlock<T> {
    /// Appends the block's tensors (`block.0`, `block.2`, ..., `id.2`).
    pub fn push_tensors<'a>(&'a self, prefix: &str, out: &mut Vec<TensorRef<'a, T>>) {
        self.norm0.push_tensors(&format!("{prefix}block.0."), out);
        self.conv2.push_tensors(&format!("{prefix}block.2."), out);
        self.norm3.push_tensors(&format!("{prefix}block.3."), out);
        match &self.mid_conv {
            MidConv::Conv(m) => m.push_tensors(&format!("{prefix}block.5."), out),
            MidConv::Transposed(m) => m.push_tensors(&format!("{prefix}block.5."), out),
        }
        self.norm6.push_tensors(&format!("{prefix}block.6."), out);
        self.conv8.push_tensors(&format!("{prefix}block.8."), out);
        self.id_norm.push_tensors(&format!("{prefix}id.0."), out);
        self.id_conv.push_tensors(&format!("{prefix}id.2."), out);
    }

    /// Appends the block's tensors mutably.
    pub fn push_tensors_mut<'a>(&'a mut self, prefix: &str, out: &mut Vec<TensorMut<'a, T>>) {
        self.norm0
            .push_tensors_mut(&format!("{prefix}block.0."), out);
        self.conv2
            .push_tensors_mut(&format!("{prefix}block.2."), out);
        self.norm3
            .push_tensors_mut(&format!("{prefix}block.3."), out);
        match &mut self.mid_conv {
            MidConv::Conv(m) => m.push_tensors_mut(&format!("{prefix}block.5."), out),
            MidConv::Transposed(m) => m.push_tensors_mut(&format!("{prefix}block.5."), out),
        }
        self.norm6
            .push_tensors_mut(&format!("{prefix}block.6."), out);
        self.conv8
            .push_tensors_mut(&format!("{prefix}block.8."), out);
        self.id_norm
            .push_tensors_mut(&format!("{prefix}id.0."), out);
        self.id_conv
            .push_tensors_mut(&format!("{prefix}id.2."), out);
    }
}

/// PyTorch's default initialisation: weights and biases uniform in
/// `+-1/sqrt(fan_in)` with `fan_in = prod(shape[1..])` of the weight
/// (for a transposed conv PyTorch also uses dimension 1, i.e. `out*k*k`),
/// LayerNorm scale 1 and shift 0.
fn init_tensors<T: Scalar>(tensors: Vec<TensorMut<'_, T>>, rng: &mut Rng) {
    let mut bound = 1.0f64;
    let mut last_was_norm = false;
    for t in tensors {
        if t.name.ends_with("weight") {
            if t.shape.len() == 1 {
                last_was_norm = true;
                t.data.iter_mut().for_each(|v| *v = T::ONE);
            } else {
                last_was_norm = false;
                let fan_in: usize = t.shape[1..].iter().product();
                bound = 1.0 / (fan_in.max(1) as f64).sqrt();
                t.data
                    .iter_mut()
                    .for_each(|v| *v = T::from_f64(rng.uniform_range(-bound, bound)));
            }
        } else if last_was_norm {
            t.data.iter_mut().for_each(|v| *v = T::ZERO);
        } else {
            t.data
                .iter_mut()
                .for_each(|v| *v = T::from_f64(rng.uniform_range(-bound, bound)));
        }
    }
}

fn zero_all<T: Scalar>(tensors: Vec<TensorMut<'_, T>>) {
    for t in tensors {
        t.data.iter_mut().for_each(|v| *v = T::ZERO);
    }
}

fn fp_arch_check(
    ready: bool,
    ws_arch: &Option<Architecture>,
    arch: &Architecture,
    what: &str,
) -> Result<()> {
    match ws_arch {
        Some(a) if ready && a == arch => Ok(()),
        _ => Err(Error::Workspace(format!(
            "{what}: no forward pass of this network on this workspace yet"
        ))),
    }
}

// ---------------------------------------------------------------- decoder

/// The decoder: latent `z` (batch x latent) to image (batch x 3 x S x S).
///
/// Layers (PyTorch names `decoder.net.<i>`): 0 Linear latent->hidden, 1 ReLU,
/// 2 Linear hidden->4*wB, 3 reshape to `wB x 2 x 2`, 4.. up blocks, then
/// LayerNorm(w0), ReLU, Conv2d 3x3 w0->3.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoder<T = f32> {
    /// Architecture.
    pub arch: Architecture,
    /// `net.0`.
    pub fc0: Linear<T>,
    /// `net.2`.
    pub fc2: Linear<T>,
    /// `net.4 ..`.
    pub blocks: Vec<ResBlock<T>>,
    /// `net.(4+B)`.
    pub norm: LayerNorm<T>,
    /// `net.(6+B)`.
    pub conv: Conv2d<T>,
}

/// Reusable buffers of a decoder: the activations of the last forward pass
/// (for the VJP) and scratch. Sized by the batch on first use; calls with the
/// same batch size then allocate nothing.
#[derive(Clone, Debug)]
pub struct DecoderWorkspace<T = f32> {
    par: Par,
    batch: usize,
    arch: Option<Architecture>,
    ready: bool,
    zt: Vec<T>,
    h0: Vec<T>,
    v: Vec<T>,
    xs: Vec<Vec<T>>,
    caches: Vec<ResBlockCache<T>>,
    mean_n: Vec<T>,
    rstd_n: Vec<T>,
    r_n: Vec<T>,
    img: Vec<T>,
    g_img: Vec<T>,
    g_rn: Vec<T>,
    g_xs: Vec<Vec<T>>,
    g_v: Vec<T>,
    g_h0: Vec<T>,
    g_a0: Vec<T>,
    g_zt: Vec<T>,
    cols: Vec<T>,
    pair: PairSlot,
    input_vjp_only: bool,
    /// The last forward ran the head's norm fused with its conv (and did
    /// not keep the norm's ReLU output).
    head_fused: bool,
}

/// Batch-1 passes of decoders with at least this many forward MACs per
/// sample share their work with a second core. The paper's decoder (26.2 M)
/// gains from it; below this size the hand-offs cost more than the halves
/// save: the quarter-width decoder (1.8 M) is slower with the helper even
/// with no product split, the element-wise halves alone (docs/performance.md).
const PAIR_MIN_PASS_MACS: u64 = 1 << 23;

/// The workspace's [`PairHelper`] thread, started by the first batch-1 pass
/// on several threads. A clone starts its own.
#[derive(Default)]
struct PairSlot(Option<std::sync::Arc<PairHelper>>);

impl Clone for PairSlot {
    fn clone(&self) -> Self {
        PairSlot(None)
    }
}

impl std::fmt::Debug for PairSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "PairHelper"
        } else {
            "none"
        })
    }
}

impl<T: Scalar> DecoderWorkspace<T> {
    /// The helper thread for a batch-1 pass (`one`) of a decoder of `arch`
    /// (if at least `PAIR_MIN_PASS_MACS`) on several threads, started on
    /// first use; `None` otherwise.
    fn pair_helper(
        &mut self,
        one: bool,
        arch: &Architecture,
    ) -> Option<std::sync::Arc<PairHelper>> {
        if !one || threads(self.par) < 2 || arch.decoder_macs() < PAIR_MIN_PASS_MACS {
            return None;
        }
        if self.pair.0.is_none() {
            self.pair.0 = PairHelper::start().map(std::sync::Arc::new);
        }
        self.pair.0.clone()
    }

    /// An empty workspace whose GEMMs use `par` (e.g. `Par::Seq` or `Par::rayon(2)`).
    pub fn new(par: Par) -> Self {
        DecoderWorkspace {
            par,
            batch: 0,
            arch: None,
            ready: false,
            zt: vec![],
            h0: vec![],
            v: vec![],
            xs: vec![],
            caches: vec![],
            mean_n: vec![],
            rstd_n: vec![],
            r_n: vec![],
            img: vec![],
            g_img: vec![],
            g_rn: vec![],
            g_xs: vec![],
            g_v: vec![],
            g_h0: vec![],
            g_a0: vec![],
            g_zt: vec![],
            cols: vec![],
            pair: PairSlot::default(),
            input_vjp_only: false,
            head_fused: false,
        }
    }

    internal! {
        /// With `true`, forward passes keep only what [`Decoder::vjp_input`]
        /// needs and run the blocks' norms fused with the 1x1 convolutions
        /// they feed (same bits, less memory traffic); [`Decoder::backward`]
        /// with parameter gradients then returns an error. For workspaces that
        /// never train (the agent's). Default `false`.
        fn set_input_vjp_only(&mut self, yes: bool) {
            self.input_vjp_only = yes;
        }
    }

    /// Parallelism used by this workspace's GEMMs.
    pub fn par(&self) -> Par {
        self.par
    }

    /// Changes the parallelism.
    pub fn set_par(&mut self, par: Par) {
        self.par = par;
    }

    /// Batch size of the last forward pass (0 before any).
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Activation after decoder layer `after_index` (PyTorch layer list
    /// position) of the last forward pass and, when a VJP/backward has run
    /// since, the gradient there. Returned as `(channels, pixels, activation,
    /// grad)` in CNHW layout (`[c][batch][pixels]`). `None` for positions
    /// that are not stored.
    pub fn stage(&self, after_index: usize) -> Option<(usize, usize, &[T], &[T])> {
        let a = self.arch.as_ref().filter(|_| self.ready)?;
        let (b, n) = (a.blocks(), self.batch);
        let side = |j: usize| 2usize << j; // input side of block j
        let (c, hw, act, grad): (usize, usize, &Vec<T>, &Vec<T>) = match after_index {
            1 => (a.hidden, 1, &self.h0, &self.g_h0),
            3 => (a.deepest(), 4, &self.xs[0], &self.g_xs[0]),
            i if i >= 4 && i < 4 + b => {
                let j = i - 4;
                let s = side(j + 1);
                (
                    a.widths[b - 1 - j],
                    s * s,
                    &self.xs[j + 1],
                    &self.g_xs[j + 1],
                )
            }
            i if i == 5 + b => (a.widths[0], a.image_size().pow(2), &self.r_n, &self.g_rn),
            i if i == 6 + b => (
                a.image_channels,
                a.image_size().pow(2),
                &self.img,
                &self.g_img,
            ),
            _ => return None,
        };
        let len = c * n * hw;
        let act = act.get(..len)?;
        let grad = grad.get(..len).unwrap_or(&[]);
        Some((c, hw, act, grad))
    }
}

impl<T: Scalar> Decoder<T> {
    /// A decoder of architecture `arch` with every parameter zero (also
    /// the norms' scales), e.g. as a gradient accumulator.
    pub fn zeros(arch: &Architecture) -> Result<Self> {
        arch.validate()?;
        let b = arch.blocks();
        let blocks = (0..b)
            .map(|j| ResBlock::new(BlockKind::Up, arch.widths[b - j], arch.widths[b - 1 - j]))
            .collect();
        let mut d = Decoder {
            arch: arch.clone(),
            fc0: Linear::new(arch.latent, arch.hidden),
            fc2: Linear::new(arch.hidden, arch.deepest() * 4),
            blocks,
            norm: LayerNorm::new(arch.widths[0]),
            conv: Conv2d::new(arch.widths[0], arch.image_channels, 3, 1, 1),
        };
        zero_all(d.tensors_mut());
        Ok(d)
    }

    /// A decoder with PyTorch-default random initialisation from `rng`.
    pub fn random(arch: &Architecture, rng: &mut Rng) -> Result<Self> {
        let mut d = Self::zeros(arch)?;
        init_tensors(d.tensors_mut(), rng);
        Ok(d)
    }

    /// All parameter tensors in PyTorch state-dict order and naming.
    pub fn tensors(&self) -> Vec<TensorRef<'_, T>> {
        let mut out = vec![];
        let b = self.blocks.len();
        self.fc0.push_tensors("decoder.net.0.", &mut out);
        self.fc2.push_tensors("decoder.net.2.", &mut out);
        for (j, blk) in self.blocks.iter().enumerate() {
            blk.push_tensors(&format!("decoder.net.{}.", 4 + j), &mut out);
        }
        self.norm
            .push_tensors(&format!("decoder.net.{}.", 4 + b), &mut out);
        self.conv
            .push_tensors(&format!("decoder.net.{}.", 6 + b), &mut out);
        out
    }

    /// All parameter tensors, mutably.
    pub fn tensors_mut(&mut self) -> Vec<TensorMut<'_, T>> {
        let mut out = vec![];
        let b = self.blocks.len();
        self.fc0.push_tensors_mut("decoder.net.0.", &mut out);
        self.fc2.push_tensors_mut("decoder.net.2.", &mut out);
        for (j, blk) in self.blocks.iter_mut().enumerate() {
            blk.push_tensors_mut(&format!("decoder.net.{}.", 4 + j), &mut out);
        }
        self.norm
            .push_tensors_mut(&format!("decoder.net.{}.", 4 + b), &mut out);
        self.conv
            .push_tensors_mut(&format!("decoder.net.{}.", 6 + b), &mut out);
        out
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.tensors().iter().map(|t| t.data.len()).sum()
    }

    /// Decodes `batch` latents `z [batch][latent]` into images
    /// `out [batch][3][S][S]`, caching the activations in `ws` for
    /// [`Decoder::vjp_input`] / [`Decoder::backward`].
    pub fn forward(
        &self,
        z: &[T],
        batch: usize,
        ws: &mut DecoderWorkspace<T>,
        out: &mut [T],
    ) -> Result<()> {
        // batch 1 on several threads: the second core takes half of every
        // product and loop (bitwise the same result)
        match ws.pair_helper(batch == 1, &self.arch) {
            Some(helper) => helper.scope(|| self.forward_pass(z, batch, ws, out)),
            None => self.forward_pass(z, batch, ws, out),
        }
    }

    fn forward_pass(
        &self,
        z: &[T],
        batch: usize,
        ws: &mut DecoderWorkspace<T>,
        out: &mut [T],
    ) -> Result<()> {
        let a = &self.arch;
        self.check_forward_io(batch, z.len(), out.len())?;
        let (n, par, b) = (batch, ws.par, self.blocks.len());
        ws.ready = false;
        let zt = sized(&mut ws.zt, a.latent * n);
        for (i, row) in z.chunks_exact(a.latent).enumerate() {
            for (j, &v) in row.iter().enumerate() {
                zt[j * n + i] = v;
            }
        }
        let h0 = sized(&mut ws.h0, a.hidden * n);
        self.fc0.forward(&ws.zt[..a.latent * n], n, h0, par)?;
        relu_inplace(h0);
        let wb = a.deepest();
        let v = sized(&mut ws.v, 4 * wb * n);
        self.fc2.forward(&ws.h0[..a.hidden * n], n, v, par)?;
        if ws.xs.len() != b + 1 {
            ws.xs.resize_with(b + 1, Vec::new);
            ws.g_xs.resize_with(b + 1, Vec::new);
        }
        if ws.caches.len() != b {
            ws.caches.resize_with(b, ResBlockCache::default);
        }
        for c in &mut ws.caches {
            c.set_input_vjp_only(ws.input_vjp_only);
        }
        {
            // reshape: x0[c][n][s] = v[c*4 + s][n]
            let x0 = sized(&mut ws.xs[0], wb * n * 4);
            for c in 0..wb {
                for s in 0..4 {
                    let vrow = &ws.v[(c * 4 + s) * n..(c * 4 + s + 1) * n];
                    for (i, &val) in vrow.iter().enumerate() {
                        x0[(c * n + i) * 4 + s] = val;
                    }
                }
            }
        }
        let mut side = 2;
        for (j, blk) in self.blocks.iter().enumerate() {
            let (lo, hi) = ws.xs.split_at_mut(j + 1);
            let x_in = &lo[j][..blk.cin * n * side * side];
            let out_b = sized(&mut hi[0], blk.cout * n * 4 * side * side);
            blk.forward(
                x_in,
                BatchShape::new(n, side, side),
                out_b,
                &mut ws.caches[j],
                par,
            )?;
            side *= 2;
        }
        let (w0, p, hw) = (a.widths[0], n * side * side, side * side);
        ws.head_fused = self.head_fuses(ws);
        if ws.head_fused {
            // the head's norm and conv by pixel blocks of whole samples (the
            // norm's output stays in cache): the same bits
            // (sized but not written: an unfused backward checks its length)
            sized(&mut ws.r_n, w0 * p);
            let wlen = self.conv.output_side_weights(false, &mut ws.cols);
            let wperm = &ws.cols[..wlen];
            let ip = SyncPtr(sized(&mut ws.img, a.image_channels * p).as_mut_ptr());
            let conv = &self.conv;
            let okk = conv.cout * conv.k * conv.k;
            self.norm.forward_blocks(
                &[&self.norm],
                &ws.xs[b][..w0 * p],
                p,
                hw,
                sized(&mut ws.mean_n, p),
                sized(&mut ws.rstd_n, p),
                true,
                par,
                okk,
                // SAFETY: `img` was sized to image_channels x p values (the
                // head conv's cout), and `forward_blocks` (sample_px = hw) gives
                // each call disjoint whole samples p0 / hw.. of it.
                |p0, len, ys, t| unsafe {
                    conv.output_side_block_forward(
                        wperm,
                        ys[0],
                        (n, side, side),
                        (p0 / hw, len / hw),
                        ip,
                        t,
                    )
                },
            )?;
        } else {
            self.norm.forward_relu_into(
                &ws.xs[b][..w0 * p],
                p,
                &mut ws.r_n,
                &mut ws.mean_n,
                &mut ws.rstd_n,
                par,
            )?;
            let img = sized(&mut ws.img, a.image_channels * p);
            self.conv.forward(
                &ws.r_n[..w0 * p],
                BatchShape::new(n, side, side),
                img,
                &mut ws.cols,
                par,
            )?;
        }
        let img = &ws.img[..a.image_channels * p];
        cnhw_to_nchw(img, n, a.image_channels, side * side, out);
        ws.batch = n;
        if ws.arch.as_ref() != Some(a) {
            ws.arch = Some(a.clone());
        }
        ws.ready = true;
        Ok(())
    }

    /// Whether passes on `ws` run the head's norm fused with its conv.
    fn head_fuses(&self, ws: &DecoderWorkspace<T>) -> bool {
        ws.input_vjp_only && crate::block::fused_schedule(ws.par) && self.conv.output_side()
    }

    /// Shapes of a forward pass: `batch > 0`, `z` of `batch x latent` and
    /// `out` of `batch x image_len` values.
    pub(crate) fn check_forward_io(
        &self,
        batch: usize,
        z_len: usize,
        out_len: usize,
    ) -> Result<()> {
        let a = &self.arch;
        if batch == 0 {
            return Err(Error::Config("decoder forward: batch size 0".into()));
        }
        check_len("decoder input z (batch x latent)", batch * a.latent, z_len)?;
        check_len(
            "decoder output image (batch x 3 x S x S)",
            batch * a.image_len(),
            out_len,
        )
    }

    /// Vector-Jacobian product `out_z [batch][latent] = J^T upstream` at the
    /// latents of the last [`Decoder::forward`] on `ws`
    /// (`upstream [batch][3][S][S]`). No parameter gradients.
    pub fn vjp_input(
        &self,
        ws: &mut DecoderWorkspace<T>,
        upstream: &[T],
        out_z: &mut [T],
    ) -> Result<()> {
        self.backward_impl(ws, upstream, Some(out_z), None)
    }

    /// Full backward pass: accumulates parameter gradients of
    /// `<upstream, decoder(z)>` into `grads` (a decoder of the same
    /// architecture, e.g. from [`Decoder::zeros`]) and, if given, writes the
    /// latent gradient to `out_z`.
    pub fn backward(
        &self,
        ws: &mut DecoderWorkspace<T>,
        upstream: &[T],
        out_z: Option<&mut [T]>,
        grads: &mut Decoder<T>,
    ) -> Result<()> {
        if grads.arch != self.arch {
            return Err(Error::ArchitectureMismatch {
                expected: self.arch.to_string(),
                found: grads.arch.to_string(),
            });
        }
        self.backward_impl(ws, upstream, out_z, Some(grads))
    }

    fn backward_impl(
        &self,
        ws: &mut DecoderWorkspace<T>,
        upstream: &[T],
        out_z: Option<&mut [T]>,
        grads: Option<&mut Decoder<T>>,
    ) -> Result<()> {
        // as in `forward`: a batch-1 input VJP shares its work with a second core
        let one = ws.batch == 1 && grads.is_none();
        match ws.pair_helper(one, &self.arch) {
            Some(helper) => helper.scope(|| self.backward_pass(ws, upstream, out_z, grads)),
            None => self.backward_pass(ws, upstream, out_z, grads),
        }
    }

    /// The head's backward (conv, then ReLU + norm into `ws.g_xs[last]`)
    /// after an unfused forward, with `ws.g_img` holding the upstream.
    fn head_backward(
        &self,
        ws: &mut DecoderWorkspace<T>,
        mut grads: Option<&mut Decoder<T>>,
    ) -> Result<()> {
        let a = &self.arch;
        let (n, par, b) = (ws.batch, ws.par, self.blocks.len());
        let side = a.image_size();
        let (w0, p, ic) = (a.widths[0], n * side * side, a.image_channels);
        let g_rn = sized(&mut ws.g_rn, w0 * p);
        self.conv.backward_input(
            &ws.g_img[..ic * p],
            BatchShape::new(n, side, side),
            g_rn,
            &mut ws.cols,
            par,
        )?;
        if let Some(g) = grads.as_deref_mut() {
            self.conv.backward_params(
                &ws.r_n[..w0 * p],
                &ws.g_img[..ic * p],
                BatchShape::new(n, side, side),
                &mut g.conv,
                &mut ws.cols,
                par,
            )?;
        }
        let gx = sized(&mut ws.g_xs[b], w0 * p);
        let gn = grads.map(|g| &mut g.norm);
        self.norm.backward_fused(
            &ws.g_rn[..w0 * p],
            Some(&ws.r_n[..w0 * p]),
            &ws.xs[b][..w0 * p],
            &ws.mean_n[..p],
            &ws.rstd_n[..p],
            p,
            gx,
            false,
            gn,
            par,
        )?;
        Ok(())
    }

    fn backward_pass(
        &self,
        ws: &mut DecoderWorkspace<T>,
        upstream: &[T],
        out_z: Option<&mut [T]>,
        mut grads: Option<&mut Decoder<T>>,
    ) -> Result<()> {
        fp_arch_check(ws.ready, &ws.arch, &self.arch, "decoder VJP")?;
        let a = &self.arch;
        let (n, par, b) = (ws.batch, ws.par, self.blocks.len());
        check_len(
            "decoder upstream gradient (batch x 3 x S x S)",
            n * a.image_len(),
            upstream.len(),
        )?;
        if let Some(oz) = out_z.as_deref() {
            check_len(
                "decoder latent gradient (batch x latent)",
                n * a.latent,
                oz.len(),
            )?;
        }
        let side = a.image_size();
        let (w0, p, ic) = (a.widths[0], n * side * side, a.image_channels);
        if grads.is_some() && ws.head_fused {
            return Err(Error::Workspace(
                "decoder parameter gradients after a forward that kept only what the input VJP \
                 needs (set_input_vjp_only(false) on the workspace for training)"
                    .into(),
            ));
        }
        let g_img = sized(&mut ws.g_img, ic * p);
        nchw_to_cnhw(upstream, n, ic, side * side, g_img);
        // the forward's choice decides: a fused forward did not write the
        // norm's output (and parameter gradients were refused above)
        if ws.head_fused {
            let hw = side * side;
            let wlen = self.conv.output_side_weights(true, &mut ws.cols);
            let wperm_t = &ws.cols[..wlen];
            let g_img = &ws.g_img[..ic * p];
            let conv = &self.conv;
            let okk = conv.cout * conv.k * conv.k;
            let gx = sized(&mut ws.g_xs[b], w0 * p);
            self.norm.backward_blocks(
                &[(&self.norm, true)],
                &ws.xs[b][..w0 * p],
                &ws.mean_n[..p],
                &ws.rstd_n[..p],
                p,
                hw,
                gx,
                par,
                okk,
                &|p0, len, dys, cols| {
                    conv.output_side_block_vjp(
                        wperm_t,
                        g_img,
                        (n, side, side),
                        (p0 / hw, len / hw),
                        &mut dys[..w0 * len],
                        cols,
                    )
                },
            )?;
        } else {
            self.head_backward(ws, grads.as_deref_mut())?;
        }
        let mut s = side / 2;
        for j in (0..b).rev() {
            let blk = &self.blocks[j];
            let (lo, hi) = ws.g_xs.split_at_mut(j + 1);
            let dout = &hi[0][..blk.cout * n * 4 * s * s];
            let dx = sized(&mut lo[j], blk.cin * n * s * s);
            blk.backward(
                &ws.xs[j][..blk.cin * n * s * s],
                dout,
                dx,
                &mut ws.caches[j],
                grads.as_deref_mut().map(|g| &mut g.blocks[j]),
                par,
            )?;
            s /= 2;
        }
        let wb = a.deepest();
        let g_v = sized(&mut ws.g_v, 4 * wb * n);
        for c in 0..wb {
            for s in 0..4 {
                for i in 0..n {
                    g_v[(c * 4 + s) * n + i] = ws.g_xs[0][(c * n + i) * 4 + s];
                }
            }
        }
        let g_h0 = sized(&mut ws.g_h0, a.hidden * n);
        self.fc2
            .backward_input(&ws.g_v[..4 * wb * n], n, g_h0, par)?;
        if let Some(g) = grads.as_deref_mut() {
            self.fc2.backward_params(
                &ws.h0[..a.hidden * n],
                &ws.g_v[..4 * wb * n],
                n,
                &mut g.fc2,
                par,
            )?;
        }
        let g_a0 = sized(&mut ws.g_a0, a.hidden * n);
        g_a0.copy_from_slice(&ws.g_h0[..a.hidden * n]);
        relu_backward_inplace(g_a0, &ws.h0[..a.hidden * n])?;
        let g_zt = sized(&mut ws.g_zt, a.latent * n);
        self.fc0
            .backward_input(&ws.g_a0[..a.hidden * n], n, g_zt, par)?;
        if let Some(g) = grads {
            self.fc0.backward_params(
                &ws.zt[..a.latent * n],
                &ws.g_a0[..a.hidden * n],
                n,
                &mut g.fc0,
                par,
            )?;
        }
        if let Some(oz) = out_z {
            for i in 0..n {
                for j in 0..a.latent {
                    oz[i * a.latent + j] = ws.g_zt[j * n + i];
                }
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------- encoder

/// The encoder: image (batch x 3 x S x S) to `mu` and `log_std` (batch x latent each).
///
/// Layers (`encoder.net.<i>`): 0 Conv2d 3x3 3->w0, 1..=B down blocks, then
/// LayerNorm(wB), ReLU, global average pool, flatten, Linear wB->hidden,
/// ReLU, Linear hidden->2*latent (`mu` = first half, `log_std` = second half).
/// `log_std` is the log of the posterior *standard deviation*.
#[derive(Clone, Debug, PartialEq)]
pub struct Encoder<T = f32> {
    /// Architecture.
    pub arch: Architecture,
    /// `net.0`.
    pub conv: Conv2d<T>,
    /// `net.1 ..= net.B`.
    pub blocks: Vec<ResBlock<T>>,
    /// `net.(B+1)`.
    pub norm: LayerNorm<T>,
    /// `net.(B+5)`.
    pub fc1: Linear<T>,
    /// `net.(B+7)`.
    pub fc2: Linear<T>,
}

/// Reusable buffers of an encoder (see [`DecoderWorkspace`]).
#[derive(Clone, Debug)]
pub struct EncoderWorkspace<T = f32> {
    par: Par,
    batch: usize,
    arch: Option<Architecture>,
    ready: bool,
    x_in: Vec<T>,
    xs: Vec<Vec<T>>,
    caches: Vec<ResBlockCache<T>>,
    mean_n: Vec<T>,
    rstd_n: Vec<T>,
    r_n: Vec<T>,
    pooled: Vec<T>,
    h1: Vec<T>,
    out: Vec<T>,
    g_out: Vec<T>,
    g_h1: Vec<T>,
    g_a1: Vec<T>,
    g_pooled: Vec<T>,
    g_rn: Vec<T>,
    g_xs: Vec<Vec<T>>,
    g_in: Vec<T>,
    cols: Vec<T>,
}

impl<T: Scalar> EncoderWorkspace<T> {
    /// An empty workspace whose GEMMs use `par`.
    pub fn new(par: Par) -> Self {
        EncoderWorkspace {
            par,
            batch: 0,
            arch: None,
            ready: false,
            x_in: vec![],
            xs: vec![],
            caches: vec![],
            mean_n: vec![],
            rstd_n: vec![],
            r_n: vec![],
            pooled: vec![],
            h1: vec![],
            out: vec![],
            g_out: vec![],
            g_h1: vec![],
            g_a1: vec![],
            g_pooled: vec![],
            g_rn: vec![],
            g_xs: vec![],
            g_in: vec![],
            cols: vec![],
        }
    }

    /// Parallelism used by this workspace's GEMMs.
    pub fn par(&self) -> Par {
        self.par
    }

    /// Changes the parallelism.
    pub fn set_par(&mut self, par: Par) {
        self.par = par;
    }

    /// Batch size of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Activation (and gradient, after a VJP) after encoder layer
    /// `after_index`, as `(channels, pixels, activation, grad)` in CNHW.
    pub fn stage(&self, after_index: usize) -> Option<(usize, usize, &[T], &[T])> {
        let a = self.arch.as_ref().filter(|_| self.ready)?;
        let (b, n, s) = (a.blocks(), self.batch, a.image_size());
        let (c, hw, act, grad): (usize, usize, &Vec<T>, &Vec<T>) = match after_index {
            i if i <= b => {
                let side = s >> i;
                (a.widths[i], side * side, &self.xs[i], &self.g_xs[i])
            }
            i if i == b + 4 => (a.deepest(), 1, &self.pooled, &self.g_pooled),
            i if i == b + 6 => (a.hidden, 1, &self.h1, &self.g_h1),
            i if i == b + 7 => (2 * a.latent, 1, &self.out, &self.g_out),
            _ => return None,
        };
        let len = c * n * hw;
        let act = act.get(..len)?;
        let grad = grad.get(..len).unwrap_or(&[]);
        Some((c, hw, act, grad))
    }
}

impl<T: Scalar> Encoder<T> {
    /// An encoder of architecture `arch` with every parameter zero.
    pub fn zeros(arch: &Architecture) -> Result<Self> {
        arch.validate()?;
        let b = arch.blocks();
        let mut e = Encoder {
            arch: arch.clone(),
            conv: Conv2d::new(arch.image_channels, arch.widths[0], 3, 1, 1),
            blocks: (0..b)
                .map(|i| ResBlock::new(BlockKind::Down, arch.widths[i], arch.widths[i + 1]))
                .collect(),
            norm: LayerNorm::new(arch.deepest()),
            fc1: Linear::new(arch.deepest(), arch.hidden),
            fc2: Linear::new(arch.hidden, 2 * arch.latent),
        };
        zero_all(e.tensors_mut());
        Ok(e)
    }

    /// An encoder with PyTorch-default random initialisation.
    pub fn random(arch: &Architecture, rng: &mut Rng) -> Result<Self> {
        let mut e = Self::zeros(arch)?;
        init_tensors(e.tensors_mut(), rng);
        Ok(e)
    }

    /// All parameter tensors in PyTorch state-dict order and naming.
    pub fn tensors(&self) -> Vec<TensorRef<'_, T>> {
        let mut out = vec![];
        let b = self.blocks.len();
        self.conv.push_tensors("encoder.net.0.", &mut out);
        for (i, blk) in self.blocks.iter().enumerate() {
            blk.push_tensors(&format!("encoder.net.{}.", 1 + i), &mut out);
        }
        self.norm
            .push_tensors(&format!("encoder.net.{}.", b + 1), &mut out);
        self.fc1
            .push_tensors(&format!("encoder.net.{}.", b + 5), &mut out);
        self.fc2
            .push_tensors(&format!("encoder.net.{}.", b + 7), &mut out);
        out
    }

    /// All parameter tensors, mutably.
    pub fn tensors_mut(&mut self) -> Vec<TensorMut<'_, T>> {
        let mut out = vec![];
        let b = self.blocks.len();
        self.conv.push_tensors_mut("encoder.net.0.", &mut out);
        for (i, blk) in self.blocks.iter_mut().enumerate() {
            blk.push_tensors_mut(&format!("encoder.net.{}.", 1 + i), &mut out);
        }
        self.norm
            .push_tensors_mut(&format!("encoder.net.{}.", b + 1), &mut out);
        self.fc1
            .push_tensors_mut(&format!("encoder.net.{}.", b + 5), &mut out);
        self.fc2
            .push_tensors_mut(&format!("encoder.net.{}.", b + 7), &mut out);
        out
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.tensors().iter().map(|t| t.data.len()).sum()
    }

    /// Encodes `batch` images `image [batch][3][S][S]` into
    /// `mu [batch][latent]` and `log_std [batch][latent]`, caching
    /// activations in `ws`.
    pub fn forward(
        &self,
        image: &[T],
        batch: usize,
        ws: &mut EncoderWorkspace<T>,
        mu: &mut [T],
        log_std: &mut [T],
    ) -> Result<()> {
        let a = &self.arch;
        if batch == 0 {
            return Err(Error::Config("encoder forward: batch size 0".into()));
        }
        check_len(
            "encoder input image (batch x 3 x S x S)",
            batch * a.image_len(),
            image.len(),
        )?;
        check_len(
            "encoder mu output (batch x latent)",
            batch * a.latent,
            mu.len(),
        )?;
        check_len(
            "encoder log_std output (batch x latent)",
            batch * a.latent,
            log_std.len(),
        )?;
        let (n, par, b) = (batch, ws.par, self.blocks.len());
        ws.ready = false;
        let s = a.image_size();
        let (ic, l) = (a.image_channels, a.latent);
        let x_in = sized(&mut ws.x_in, ic * n * s * s);
        nchw_to_cnhw(image, n, ic, s * s, x_in);
        if ws.xs.len() != b + 1 {
            ws.xs.resize_with(b + 1, Vec::new);
            ws.g_xs.resize_with(b + 1, Vec::new);
        }
        if ws.caches.len() != b {
            ws.caches.resize_with(b, ResBlockCache::default);
        }
        let x0 = sized(&mut ws.xs[0], a.widths[0] * n * s * s);
        self.conv.forward(
            &ws.x_in[..ic * n * s * s],
            BatchShape::new(n, s, s),
            x0,
            &mut ws.cols,
            par,
        )?;
        let mut side = s;
        for (i, blk) in self.blocks.iter().enumerate() {
            let (lo, hi) = ws.xs.split_at_mut(i + 1);
            let (ho, _) = blk.out_hw(side, side);
            let x_i = &lo[i][..blk.cin * n * side * side];
            let out_b = sized(&mut hi[0], blk.cout * n * ho * ho);
            blk.forward(
                x_i,
                BatchShape::new(n, side, side),
                out_b,
                &mut ws.caches[i],
                par,
            )?;
            side = ho;
        }
        let (wb, p) = (a.deepest(), n * side * side);
        self.norm.forward_relu_into(
            &ws.xs[b][..wb * p],
            p,
            &mut ws.r_n,
            &mut ws.mean_n,
            &mut ws.rstd_n,
            par,
        )?;
        let pooled = sized(&mut ws.pooled, wb * n);
        global_avg_pool(&ws.r_n[..wb * p], wb * n, side * side, pooled)?;
        let h1 = sized(&mut ws.h1, a.hidden * n);
        self.fc1.forward(&ws.pooled[..wb * n], n, h1, par)?;
        relu_inplace(h1);
        let out = sized(&mut ws.out, 2 * l * n);
        self.fc2.forward(&ws.h1[..a.hidden * n], n, out, par)?;
        for i in 0..n {
            for j in 0..l {
                mu[i * l + j] = out[j * n + i];
                log_std[i * l + j] = out[(l + j) * n + i];
            }
        }
        ws.batch = n;
        if ws.arch.as_ref() != Some(a) {
            ws.arch = Some(a.clone());
        }
        ws.ready = true;
        Ok(())
    }

    /// VJP: `out_image = d<g_mu, mu> + <g_log_std, log_std> / d image` at the
    /// images of the last forward on `ws`. No parameter gradients.
    pub fn vjp_input(
        &self,
        ws: &mut EncoderWorkspace<T>,
        g_mu: &[T],
        g_log_std: &[T],
        out_image: &mut [T],
    ) -> Result<()> {
        self.backward_impl(ws, g_mu, g_log_std, Some(out_image), None)
    }

    /// Full backward: accumulates parameter gradients into `grads` and, if
    /// given, writes the image gradient.
    pub fn backward(
        &self,
        ws: &mut EncoderWorkspace<T>,
        g_mu: &[T],
        g_log_std: &[T],
        out_image: Option<&mut [T]>,
        grads: &mut Encoder<T>,
    ) -> Result<()> {
        if grads.arch != self.arch {
            return Err(Error::ArchitectureMismatch {
                expected: self.arch.to_string(),
                found: grads.arch.to_string(),
            });
        }
        self.backward_impl(ws, g_mu, g_log_std, out_image, Some(grads))
    }

    fn backward_impl(
        &self,
        ws: &mut EncoderWorkspace<T>,
        g_mu: &[T],
        g_log_std: &[T],
        out_image: Option<&mut [T]>,
        mut grads: Option<&mut Encoder<T>>,
    ) -> Result<()> {
        fp_arch_check(ws.ready, &ws.arch, &self.arch, "encoder VJP")?;
        let a = &self.arch;
        let (n, par, b, l) = (ws.batch, ws.par, self.blocks.len(), a.latent);
        check_len("encoder mu gradient (batch x latent)", n * l, g_mu.len())?;
        check_len(
            "encoder log_std gradient (batch x latent)",
            n * l,
            g_log_std.len(),
        )?;
        if let Some(oi) = out_image.as_deref() {
            check_len(
                "encoder image gradient (batch x 3 x S x S)",
                n * a.image_len(),
                oi.len(),
            )?;
        }
        let g_out = sized(&mut ws.g_out, 2 * l * n);
        for i in 0..n {
            for j in 0..l {
                g_out[j * n + i] = g_mu[i * l + j];
                g_out[(l + j) * n + i] = g_log_std[i * l + j];
            }
        }
        let g_h1 = sized(&mut ws.g_h1, a.hidden * n);
        self.fc2
            .backward_input(&ws.g_out[..2 * l * n], n, g_h1, par)?;
        if let Some(g) = grads.as_deref_mut() {
            self.fc2.backward_params(
                &ws.h1[..a.hidden * n],
                &ws.g_out[..2 * l * n],
                n,
                &mut g.fc2,
                par,
            )?;
        }
        let g_a1 = sized(&mut ws.g_a1, a.hidden * n);
        g_a1.copy_from_slice(&ws.g_h1[..a.hidden * n]);
        relu_backward_inplace(g_a1, &ws.h1[..a.hidden * n])?;
        let wb = a.deepest();
        let g_pooled = sized(&mut ws.g_pooled, wb * n);
        self.fc1
            .backward_input(&ws.g_a1[..a.hidden * n], n, g_pooled, par)?;
        if let Some(g) = grads.as_deref_mut() {
            self.fc1.backward_params(
                &ws.pooled[..wb * n],
                &ws.g_a1[..a.hidden * n],
                n,
                &mut g.fc1,
                par,
            )?;
        }
        let bottom = a.image_size() >> b;
        let p = n * bottom * bottom;
        let g_rn = sized(&mut ws.g_rn, wb * p);
        global_avg_pool_backward(&ws.g_pooled[..wb * n], wb * n, bottom * bottom, g_rn)?;
        let s_img = a.image_size();
        let gx = sized(&mut ws.g_xs[b], wb * p);
        let gn = grads.as_deref_mut().map(|g| &mut g.norm);
        self.norm.backward_fused(
            &ws.g_rn[..wb * p],
            Some(&ws.r_n[..wb * p]),
            &ws.xs[b][..wb * p],
            &ws.mean_n[..p],
            &ws.rstd_n[..p],
            p,
            gx,
            false,
            gn,
            par,
        )?;
        let mut side = bottom;
        for i in (0..b).rev() {
            let blk = &self.blocks[i];
            let sin = side * 2;
            let (lo, hi) = ws.g_xs.split_at_mut(i + 1);
            let dout = &hi[0][..blk.cout * n * side * side];
            let dx = sized(&mut lo[i], blk.cin * n * sin * sin);
            blk.backward(
                &ws.xs[i][..blk.cin * n * sin * sin],
                dout,
                dx,
                &mut ws.caches[i],
                grads.as_deref_mut().map(|g| &mut g.blocks[i]),
                par,
            )?;
            side = sin;
        }
        let (w0, ic) = (a.widths[0], a.image_channels);
        let pin = n * s_img * s_img;
        if let Some(g) = grads {
            self.conv.backward_params(
                &ws.x_in[..ic * pin],
                &ws.g_xs[0][..w0 * pin],
                BatchShape::new(n, s_img, s_img),
                &mut g.conv,
                &mut ws.cols,
                par,
            )?;
        }
        if let Some(oi) = out_image {
            let g_in = sized(&mut ws.g_in, ic * pin);
            self.conv.backward_input(
                &ws.g_xs[0][..w0 * pin],
                BatchShape::new(n, s_img, s_img),
                g_in,
                &mut ws.cols,
                par,
            )?;
            cnhw_to_nchw(g_in, n, ic, s_img * s_img, oi);
        }
        Ok(())
    }
}

// ---------------------------------------------------------------- VAE

/// Encoder and decoder of one architecture.
#[derive(Clone, Debug, PartialEq)]
pub struct Vae<T = f32> {
    /// Architecture of both networks.
    pub arch: Architecture,
    /// The encoder.
    pub encoder: Encoder<T>,
    /// The decoder.
    pub decoder: Decoder<T>,
}

impl<T: Scalar> Vae<T> {
    /// All parameters zero (also the norms' scales): a gradient accumulator.
    pub fn zeros(arch: &Architecture) -> Result<Self> {
        Ok(Vae {
            arch: arch.clone(),
            encoder: Encoder::zeros(arch)?,
            decoder: Decoder::zeros(arch)?,
        })
    }

    /// PyTorch-default random initialisation (encoder first, then decoder).
    pub fn random(arch: &Architecture, rng: &mut Rng) -> Result<Self> {
        Ok(Vae {
            arch: arch.clone(),
            encoder: Encoder::random(arch, rng)?,
            decoder: Decoder::random(arch, rng)?,
        })
    }

    /// Re-expresses latent `index` on an affine scale: the returned network's
    /// decoder reads a latent `z` as the original read `gain z + offset`, and
    /// its encoder's posterior of that latent is the original's mapped back,
    /// mean `(mu - offset) / gain` and standard deviation divided by `gain`.
    /// Exact in the first decoder layer and the encoder's head; every other
    /// weight is unchanged. `gain` must be finite and positive, `offset`
    /// finite.
    pub fn rescale_latent(&mut self, index: usize, gain: f64, offset: f64) -> Result<()> {
        let l = self.arch.latent;
        if index >= l {
            return Err(Error::Config(format!(
                "latent index {index} out of range (latent size {l})"
            )));
        }
        if !(gain.is_finite() && gain > 0.0 && offset.is_finite()) {
            return Err(Error::Config(format!(
                "latent rescaling needs a finite gain > 0 and a finite offset, got gain {gain}, offset {offset}"
            )));
        }
        // Decoder: W z' + b with z' = gain z + offset.
        let fc0 = &mut self.decoder.fc0;
        let n_in = fc0.n_in;
        let [w, b] = fc0.tensors_mut();
        for (row, bias) in w.chunks_exact_mut(n_in).zip(b.iter_mut()) {
            let c = row[index].to_f64();
            *bias = T::from_f64(bias.to_f64() + offset * c);
            row[index] = T::from_f64(gain * c);
        }
        // Encoder head: rows `index` (mean) and `l + index` (log std).
        let fc2 = &mut self.encoder.fc2;
        let n_in = fc2.n_in;
        let [w, b] = fc2.tensors_mut();
        for v in &mut w[index * n_in..(index + 1) * n_in] {
            *v = T::from_f64(v.to_f64() / gain);
        }
        b[index] = T::from_f64((b[index].to_f64() - offset) / gain);
        b[l + index] = T::from_f64(b[l + index].to_f64() - gain.ln());
        Ok(())
    }

    /// Adds `shift[j]` to the encoder's posterior mean of latent `j` for
    /// every image (the head's mean bias; the decoder and the posterior's
    /// standard deviation are unchanged). `shift` has one finite entry per
    /// latent.
    pub fn shift_encoder_mean(&mut self, shift: &[f64]) -> Result<()> {
        let l = self.arch.latent;
        if shift.len() != l {
            return Err(Error::Config(format!(
                "encoder mean shift has {} entries, the latent {l}",
                shift.len()
            )));
        }
        if let Some(bad) = shift.iter().find(|v| !v.is_finite()) {
            return Err(Error::Config(format!(
                "encoder mean shift {bad} is not finite"
            )));
        }
        let [_, b] = self.encoder.fc2.tensors_mut();
        for (bias, s) in b[..l].iter_mut().zip(shift) {
            *bias = T::from_f64(bias.to_f64() + s);
        }
        Ok(())
    }

    /// All tensors: encoder's, then decoder's.
    pub fn tensors(&self) -> Vec<TensorRef<'_, T>> {
        let mut v = self.encoder.tensors();
        v.extend(self.decoder.tensors());
        v
    }

    /// All tensors, mutably.
    pub fn tensors_mut(&mut self) -> Vec<TensorMut<'_, T>> {
        let mut v = self.encoder.tensors_mut();
        v.extend(self.decoder.tensors_mut());
        v
    }

    /// Sets every parameter to zero (e.g. to clear a gradient accumulator).
    pub fn fill_zero(&mut self) {
        for t in self.tensors_mut() {
            t.data.iter_mut().for_each(|v| *v = T::ZERO);
        }
    }

    /// The same network in another scalar type (e.g. `f64` for tests).
    pub fn cast<U: Scalar>(&self) -> Result<Vae<U>> {
        let mut out = Vae::<U>::zeros(&self.arch)?;
        for (dst, src) in out.tensors_mut().into_iter().zip(self.tensors()) {
            for (d, s) in dst.data.iter_mut().zip(src.data) {
                *d = U::from_f64(s.to_f64());
            }
        }
        Ok(out)
    }
}
