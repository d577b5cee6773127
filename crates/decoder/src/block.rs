//! The pre-activation bottleneck residual block (downscale and upscale).
//!
//! ```text
//! main:  LN(cin) -> ReLU -> 1x1 (cin->mid) -> LN(mid) -> ReLU -> MID (mid->mid)
//!        -> LN(mid) -> ReLU -> 1x1 (mid->cout)
//! side:  LN(cin) -> ReLU -> 1x1 (cin->cout, stride 2 when down) [-> nearest x2 when up]
//! out  = main + side,   mid = cin / 2
//! ```
//! `MID` is a 3x3 stride-2 pad-1 conv (down), a 4x4 stride-2 pad-1
//! transposed conv (up) or a 3x3 stride-1 conv (same).

use crate::error::check_len;
use crate::layers::{
    sized, upsample2_nearest, upsample2_nearest_backward, BatchShape, Conv2d, ConvTranspose2d,
    LayerNorm,
};
use crate::par::SyncPtr;
use crate::{Error, Result, Scalar};
use faer::Par;

/// Which way a block scales the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum BlockKind {
    /// Same size (3x3 stride-1 middle conv, stride-1 skip).
    Same,
    /// Half size (3x3 stride-2 middle conv, stride-2 skip).
    Down,
    /// Double size (4x4 stride-2 transposed middle conv, skip upsampled x2).
    Up,
}

/// The middle layer of a block.
#[derive(Clone, Debug, PartialEq)]
pub enum MidConv<T> {
    /// Conv2d 3x3 (stride 1 or 2).
    Conv(Conv2d<T>),
    /// ConvTranspose2d 4x4 stride 2.
    Transposed(ConvTranspose2d<T>),
}

/// A residual block; field names follow the PyTorch tensor names
/// (`block.0`, `block.2`, ... , `id.0`, `id.2`).
#[derive(Clone, Debug, PartialEq)]
pub struct ResBlock<T> {
    /// Scaling kind.
    pub kind: BlockKind,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Bottleneck channels (`cin / 2`).
    pub mid: usize,
    /// `block.0`.
    pub norm0: LayerNorm<T>,
    /// `block.2`.
    pub conv2: Conv2d<T>,
    /// `block.3`.
    pub norm3: LayerNorm<T>,
    /// `block.5`.
    pub mid_conv: MidConv<T>,
    /// `block.6`.
    pub norm6: LayerNorm<T>,
    /// `block.8`.
    pub conv8: Conv2d<T>,
    /// `id.0`.
    pub id_norm: LayerNorm<T>,
    /// `id.2`.
    pub id_conv: Conv2d<T>,
}

/// Activations a block caches in its forward pass, and its backward scratch.
#[derive(Clone, Debug, Default)]
pub struct ResBlockCache<T> {
    n: usize,
    h: usize,
    w: usize,
    ready: bool,
    mean0: Vec<T>,
    rstd0: Vec<T>,
    r0: Vec<T>,
    /// conv2's output (norm3's input)
    h1: Vec<T>,
    mean3: Vec<T>,
    rstd3: Vec<T>,
    r3: Vec<T>,
    /// the middle conv's output (norm6's input)
    h4: Vec<T>,
    mean6: Vec<T>,
    rstd6: Vec<T>,
    r6: Vec<T>,
    rs: Vec<T>,
    tmp: Vec<T>,
    g1: Vec<T>,
    g2: Vec<T>,
    cols: Vec<T>,
    /// Forward passes may skip what only parameter gradients need (the
    /// ReLU outputs feeding the 1x1 convs): see [`ResBlockCache::set_input_vjp_only`].
    input_vjp_only: bool,
    /// The last forward kept the ReLU outputs (r0, rs, r6).
    relu_outputs_kept: bool,
}

impl<T> ResBlockCache<T> {
    internal! {
        /// With `true`, the forward passes of upscaling blocks keep only what
        /// the input VJP needs and run each norm together with the 1x1
        /// convolutions it feeds, pixel block by pixel block (same bits, less
        /// memory traffic); a backward with parameter gradients after such a
        /// forward is an error. Default `false`.
        fn set_input_vjp_only(&mut self, yes: bool) {
            self.input_vjp_only = yes;
        }
    }
}

/// Whether a pass may run the norms fused with their 1x1 convolutions by
/// pixel blocks of whole samples: not inside a batch-1 pass shared by two
/// cores, whose norms and products are split in halves instead (a block of
/// whole samples there is one block).
pub(crate) fn fused_schedule(par: Par) -> bool {
    !(crate::par::threads(par) > 1 && crate::par::pair_active())
}

/// `out[o][s] += nearest x2 of side[o][s]` for samples `s0..s0 + ns` of
/// every channel (`side [c][n][h][w]`, `out [c][n][2h][2w]`).
///
/// # Safety
/// `outp` must be valid for `c * n * 4hw` values whose samples
/// `s0..s0 + ns` are the caller's own during the call.
#[allow(clippy::too_many_arguments)]
unsafe fn upsample_add_samples<T: Scalar>(
    side: &[T],
    c: usize,
    n: usize,
    h: usize,
    w: usize,
    s0: usize,
    ns: usize,
    outp: crate::par::SyncPtr<T>,
) {
    let (hw, w2) = (h * w, 2 * w);
    for o in 0..c {
        for s in s0..s0 + ns {
            let src = &side[(o * n + s) * hw..][..hw];
            // SAFETY: `outp` holds c x n x 4hw values (caller's contract) and
            // o < c, s < s0 + ns <= n; sample s of channel o is the caller's own.
            let dst = unsafe { outp.slice((o * n + s) * 4 * hw, 4 * hw) };
            for yy in 0..2 * h {
                let srow = &src[(yy / 2) * w..][..w];
                for (pair, &v) in dst[yy * w2..][..w2].chunks_exact_mut(2).zip(srow) {
                    pair[0] += v;
                    pair[1] += v;
                }
            }
        }
    }
}

impl<T: Scalar> ResBlock<T> {
    /// A block with zero convolution weights and identity norms.
    pub fn new(kind: BlockKind, cin: usize, cout: usize) -> Self {
        let mid = (cin / 2).max(1);
        let (mid_conv, id_stride) = match kind {
            BlockKind::Same => (MidConv::Conv(Conv2d::new(mid, mid, 3, 1, 1)), 1),
            BlockKind::Down => (MidConv::Conv(Conv2d::new(mid, mid, 3, 2, 1)), 2),
            BlockKind::Up => (
                MidConv::Transposed(ConvTranspose2d::new(mid, mid, 4, 2, 1)),
                1,
            ),
        };
        ResBlock {
            kind,
            cin,
            cout,
            mid,
            norm0: LayerNorm::new(cin),
            conv2: Conv2d::new(cin, mid, 1, 1, 0),
            norm3: LayerNorm::new(mid),
            mid_conv,
            norm6: LayerNorm::new(mid),
            conv8: Conv2d::new(mid, cout, 1, 1, 0),
            id_norm: LayerNorm::new(cin),
            id_conv: Conv2d::new(cin, cout, 1, id_stride, 0),
        }
    }

    /// Output height and width for an `h x w` input.
    pub fn out_hw(&self, h: usize, w: usize) -> (usize, usize) {
        match self.kind {
            BlockKind::Same => (h, w),
            BlockKind::Down => (h.div_ceil(2), w.div_ceil(2)),
            BlockKind::Up => (2 * h, 2 * w),
        }
    }

    /// Forward pass of CNHW `x [cin][n*h*w]` into `out [cout][n*ho*wo]`,
    /// caching what the backward pass needs in `cache`.
    pub fn forward(
        &self,
        x: &[T],
        shape: BatchShape,
        out: &mut [T],
        cache: &mut ResBlockCache<T>,
        par: Par,
    ) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        let (ho, wo) = self.out_hw(h, w);
        let out_shape = BatchShape::new(n, ho, wo);
        let (p, p2) = (n * h * w, n * ho * wo);
        check_len("res-block input", self.cin * p, x.len())?;
        check_len("res-block output", self.cout * p2, out.len())?;
        let c = cache;
        c.ready = false;
        if self.kind == BlockKind::Up && c.input_vjp_only && fused_schedule(par) {
            self.forward_up_fused(x, shape, out, c, par)?;
            c.relu_outputs_kept = false;
            c.n = n;
            c.h = h;
            c.w = w;
            c.ready = true;
            return Ok(());
        }
        c.relu_outputs_kept = true;
        let (cin, mid, cout) = (self.cin, self.mid, self.cout);
        // the two branches' input norms in one pass (same input, shared statistics)
        {
            let r0 = sized(&mut c.r0, cin * p);
            let rs = sized(&mut c.rs, cin * p);
            self.norm0.forward_fused_pair(
                &self.id_norm,
                x,
                p,
                r0,
                rs,
                sized(&mut c.mean0, p),
                sized(&mut c.rstd0, p),
                true,
                par,
            )?;
        }
        // main path
        let h1 = sized(&mut c.h1, mid * p);
        self.conv2
            .forward(&c.r0[..cin * p], shape, h1, &mut c.cols, par)?;
        self.forward_middle(shape, c, par)?;
        self.norm6.forward_relu_into(
            &c.h4[..mid * p2],
            p2,
            &mut c.r6,
            &mut c.mean6,
            &mut c.rstd6,
            par,
        )?;
        self.conv8
            .forward(&c.r6[..mid * p2], out_shape, out, &mut c.cols, par)?;
        // side path
        match self.kind {
            BlockKind::Up => {
                let s2 = sized(&mut c.tmp, cout * p);
                self.id_conv
                    .forward(&c.rs[..cin * p], shape, s2, &mut c.cols, par)?;
                upsample2_nearest(&c.tmp[..cout * p], cout * n, h, w, out, true)?;
            }
            BlockKind::Down | BlockKind::Same => {
                let s2 = sized(&mut c.tmp, cout * p2);
                self.id_conv
                    .forward(&c.rs[..cin * p], shape, s2, &mut c.cols, par)?;
                for (o, &s) in out.iter_mut().zip(&c.tmp[..cout * p2]) {
                    *o += s;
                }
            }
        }
        c.n = n;
        c.h = h;
        c.w = w;
        c.ready = true;
        Ok(())
    }

    /// The middle of the main path: norm3 + ReLU of `h1` into `r3`, then
    /// the middle conv into `h4`.
    fn forward_middle(&self, shape: BatchShape, c: &mut ResBlockCache<T>, par: Par) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        let (ho, wo) = self.out_hw(h, w);
        let (p, p2, mid) = (n * h * w, n * ho * wo, self.mid);
        self.norm3.forward_relu_into(
            &c.h1[..mid * p],
            p,
            &mut c.r3,
            &mut c.mean3,
            &mut c.rstd3,
            par,
        )?;
        let h4 = sized(&mut c.h4, mid * p2);
        match &self.mid_conv {
            MidConv::Conv(m) => m.forward(&c.r3[..mid * p], shape, h4, &mut c.cols, par)?,
            MidConv::Transposed(m) => m.forward(&c.r3[..mid * p], shape, h4, &mut c.cols, par)?,
        }
        Ok(())
    }

    /// ReLU + norm3 backward over `p` pixels: `g2 = d h1` from `g1 = d r3`
    /// (accumulating norm3's parameter gradients into `grad` if given).
    fn norm3_backward(
        &self,
        p: usize,
        c: &mut ResBlockCache<T>,
        grad: Option<&mut LayerNorm<T>>,
        par: Par,
    ) -> Result<()> {
        let mid = self.mid;
        let g2 = sized(&mut c.g2, mid * p);
        self.norm3.backward_fused(
            &c.g1[..mid * p],
            Some(&c.r3[..mid * p]),
            &c.h1[..mid * p],
            &c.mean3[..p],
            &c.rstd3[..p],
            p,
            g2,
            false,
            grad,
            par,
        )
    }

    /// The forward of an upscaling block with each norm run together with
    /// the 1x1 convolutions it feeds, by pixel blocks of whole samples (the
    /// ReLU outputs stay in cache and are not kept), and the side path's
    /// upsampled sum added per block: every value as in the unfused
    /// forward (same sums, same order of the bias and side additions).
    fn forward_up_fused(
        &self,
        x: &[T],
        shape: BatchShape,
        out: &mut [T],
        c: &mut ResBlockCache<T>,
        par: Par,
    ) -> Result<()> {
        let BatchShape { n, h, w } = shape;
        let (ho, wo) = self.out_hw(h, w);
        let (hw, ohw) = (h * w, ho * wo);
        let (p, p2) = (n * hw, n * ohw);
        let (cin, mid, cout) = (self.cin, self.mid, self.cout);
        if !(self.conv2.pointwise() && self.conv8.pointwise() && self.id_conv.pointwise()) {
            return Err(Error::Config(
                "fused res-block forward needs 1x1 stride-1 convolutions".into(),
            ));
        }
        // (sized but not written: the unfused backward checks their lengths)
        sized(&mut c.r0, cin * p);
        sized(&mut c.rs, cin * p);
        sized(&mut c.r6, mid * p2);
        let h1p = SyncPtr(sized(&mut c.h1, mid * p).as_mut_ptr());
        let sp = SyncPtr(sized(&mut c.tmp, cout * p).as_mut_ptr());
        let (conv2, id_conv, conv8) = (&self.conv2, &self.id_conv, &self.conv8);
        self.norm0.forward_blocks(
            &[&self.norm0, &self.id_norm],
            x,
            p,
            hw,
            sized(&mut c.mean0, p),
            sized(&mut c.rstd0, p),
            true,
            par,
            0,
            // SAFETY: h1 (mid x p) and tmp (cout x p) were sized above, both
            // convs are pointwise (checked above), and `forward_blocks` hands
            // each call its own disjoint pixel columns p0..p0 + len.
            |p0, len, ys, _| unsafe {
                conv2.pointwise_block_forward(ys[0], len, h1p, p, p0);
                id_conv.pointwise_block_forward(ys[1], len, sp, p, p0);
            },
        )?;
        self.forward_middle(shape, c, par)?;
        let outp = SyncPtr(out.as_mut_ptr());
        let side = &c.tmp[..cout * p];
        self.norm6.forward_blocks(
            &[&self.norm6],
            &c.h4[..mid * p2],
            p2,
            ohw,
            sized(&mut c.mean6, p2),
            sized(&mut c.rstd6, p2),
            true,
            par,
            0,
            // SAFETY: `out` holds cout x p2 (`check_len` in `forward`), and
            // `forward_blocks` hands each call disjoint whole samples
            // p0 / ohw.. (its `sample_px` is ohw), so writes never overlap.
            |p0, len, ys, _| unsafe {
                conv8.pointwise_block_forward(ys[0], len, outp, p2, p0);
                upsample_add_samples(side, cout, n, h, w, p0 / ohw, len / ohw, outp);
            },
        )?;
        Ok(())
    }

    /// Backward pass from `dout [cout][n*ho*wo]` to `dx [cin][n*h*w]`
    /// (overwritten), using the activations of the last `forward` on `cache`
    /// and that forward's input `x` (the first norm's input, which the cache
    /// does not copy). With `grads`, parameter gradients are *accumulated*
    /// into it.
    pub fn backward(
        &self,
        x: &[T],
        dout: &[T],
        dx: &mut [T],
        cache: &mut ResBlockCache<T>,
        mut grads: Option<&mut ResBlock<T>>,
        par: Par,
    ) -> Result<()> {
        let c = cache;
        if !c.ready {
            return Err(Error::Workspace(
                "res-block backward called before forward".into(),
            ));
        }
        let (n, h, w) = (c.n, c.h, c.w);
        let (ho, wo) = self.out_hw(h, w);
        let in_shape = BatchShape::new(n, h, w);
        let out_shape = BatchShape::new(n, ho, wo);
        let (p, p2) = (n * h * w, n * ho * wo);
        let (cin, mid, cout) = (self.cin, self.mid, self.cout);
        check_len("res-block output grad", cout * p2, dout.len())?;
        check_len("res-block input", cin * p, x.len())?;
        check_len("res-block input grad", cin * p, dx.len())?;
        if grads.is_some() && !c.relu_outputs_kept {
            return Err(Error::Workspace(
                "res-block parameter gradients after a forward that kept only what the input \
                 VJP needs (set_input_vjp_only(false) on the workspace for training)"
                    .into(),
            ));
        }
        // A forward that kept no ReLU outputs leaves only the fused VJP
        // possible (the check above excludes parameter gradients then).
        if !c.relu_outputs_kept
            || (grads.is_none() && self.kind == BlockKind::Up && fused_schedule(par))
        {
            return self.input_vjp_up_fused(x, dout, dx, c, par);
        }
        // conv8
        let g1 = sized(&mut c.g1, mid * p2);
        self.conv8
            .backward_input(dout, out_shape, g1, &mut c.cols, par)?;
        if let Some(g) = grads.as_deref_mut() {
            self.conv8.backward_params(
                &c.r6[..mid * p2],
                dout,
                out_shape,
                &mut g.conv8,
                &mut c.cols,
                par,
            )?;
        }
        // ReLU + norm6
        let g2 = sized(&mut c.g2, mid * p2);
        let gn = grads.as_deref_mut().map(|g| &mut g.norm6);
        self.norm6.backward_fused(
            &c.g1[..mid * p2],
            Some(&c.r6[..mid * p2]),
            &c.h4[..mid * p2],
            &c.mean6[..p2],
            &c.rstd6[..p2],
            p2,
            g2,
            false,
            gn,
            par,
        )?;
        // middle conv
        let g1 = sized(&mut c.g1, mid * p);
        let g2 = &c.g2[..mid * p2];
        match (&self.mid_conv, grads.as_deref_mut()) {
            (MidConv::Conv(m), g) => {
                m.backward_input(g2, in_shape, g1, &mut c.cols, par)?;
                if let Some(g) = g {
                    if let MidConv::Conv(gm) = &mut g.mid_conv {
                        m.backward_params(&c.r3[..mid * p], g2, in_shape, gm, &mut c.cols, par)?;
                    }
                }
            }
            (MidConv::Transposed(m), Some(g)) => match &mut g.mid_conv {
                MidConv::Transposed(gm) => {
                    m.backward(&c.r3[..mid * p], g2, in_shape, g1, gm, &mut c.cols, par)?
                }
                MidConv::Conv(_) => {
                    return Err(Error::Config(
                        "res-block gradient has a different middle layer".into(),
                    ))
                }
            },
            (MidConv::Transposed(m), None) => {
                m.backward_input(g2, in_shape, g1, &mut c.cols, par)?;
            }
        }
        // ReLU + norm3
        self.norm3_backward(p, c, grads.as_deref_mut().map(|g| &mut g.norm3), par)?;
        // conv2
        let g1 = sized(&mut c.g1, cin * p);
        self.conv2
            .backward_input(&c.g2[..mid * p], in_shape, g1, &mut c.cols, par)?;
        if let Some(g) = grads.as_deref_mut() {
            self.conv2.backward_params(
                &c.r0[..cin * p],
                &c.g2[..mid * p],
                in_shape,
                &mut g.conv2,
                &mut c.cols,
                par,
            )?;
        }
        // side path: gradient at the skip conv's output
        let ds: &[T] = match self.kind {
            BlockKind::Up => {
                let ds = sized(&mut c.tmp, cout * p);
                upsample2_nearest_backward(dout, cout * n, h, w, ds)?;
                &c.tmp[..cout * p]
            }
            _ => dout,
        };
        let g2 = sized(&mut c.g2, cin * p);
        self.id_conv
            .backward_input(ds, in_shape, g2, &mut c.cols, par)?;
        if let Some(g) = grads.as_deref_mut() {
            self.id_conv.backward_params(
                &c.rs[..cin * p],
                ds,
                in_shape,
                &mut g.id_conv,
                &mut c.cols,
                par,
            )?;
        }
        // ReLU + norm0 (main) and ReLU + id norm (side) -> dx, in one pass
        let (gn0, gns) = match grads {
            Some(g) => (Some(&mut g.norm0), Some(&mut g.id_norm)),
            None => (None, None),
        };
        self.norm0.backward_fused_pair(
            &self.id_norm,
            &c.g1[..cin * p],
            Some(&c.r0[..cin * p]),
            &c.g2[..cin * p],
            Some(&c.rs[..cin * p]),
            x,
            &c.mean0[..p],
            &c.rstd0[..p],
            p,
            dx,
            false,
            gn0,
            gns,
            par,
        )?;
        Ok(())
    }

    /// The input VJP of an upscaling block with the 1x1 convolutions' VJPs
    /// computed per pixel block inside the norms' backward passes (the
    /// upstream of the norms never goes to memory): every value as in the
    /// unfused backward.
    fn input_vjp_up_fused(
        &self,
        x: &[T],
        dout: &[T],
        dx: &mut [T],
        c: &mut ResBlockCache<T>,
        par: Par,
    ) -> Result<()> {
        let (n, h, w) = (c.n, c.h, c.w);
        let (ho, wo) = self.out_hw(h, w);
        let in_shape = BatchShape::new(n, h, w);
        let (hw, ohw) = (h * w, ho * wo);
        let (p, p2) = (n * hw, n * ohw);
        let (cin, mid, cout) = (self.cin, self.mid, self.cout);
        let (conv2, id_conv, conv8) = (&self.conv2, &self.id_conv, &self.conv8);
        // conv8 + ReLU + norm6
        let g2 = sized(&mut c.g2, mid * p2);
        self.norm6.backward_blocks(
            &[(&self.norm6, true)],
            &c.h4[..mid * p2],
            &c.mean6[..p2],
            &c.rstd6[..p2],
            p2,
            ohw,
            g2,
            par,
            0,
            &|p0, len, dys, _| conv8.pointwise_block_vjp(dout, p2, p0, len, &mut dys[..mid * len]),
        )?;
        // middle conv
        let g1 = sized(&mut c.g1, mid * p);
        let g2 = &c.g2[..mid * p2];
        match &self.mid_conv {
            MidConv::Conv(m) => m.backward_input(g2, in_shape, g1, &mut c.cols, par)?,
            MidConv::Transposed(m) => m.backward_input(g2, in_shape, g1, &mut c.cols, par)?,
        }
        // ReLU + norm3
        self.norm3_backward(p, c, None, par)?;
        // side path gradient at the skip conv's output
        let ds = sized(&mut c.tmp, cout * p);
        upsample2_nearest_backward(dout, cout * n, h, w, ds)?;
        // conv2 and the skip conv + ReLUs + norm0 and the id norm -> dx
        let (dh1, ds) = (&c.g2[..mid * p], &c.tmp[..cout * p]);
        self.norm0.backward_blocks(
            &[(&self.norm0, true), (&self.id_norm, true)],
            x,
            &c.mean0[..p],
            &c.rstd0[..p],
            p,
            hw,
            dx,
            par,
            0,
            &|p0, len, dys, _| {
                let (a, b) = dys.split_at_mut(cin * len);
                conv2.pointwise_block_vjp(dh1, p, p0, len, a);
                id_conv.pointwise_block_vjp(ds, p, p0, len, &mut b[..cin * len]);
            },
        )?;
        Ok(())
    }
}
