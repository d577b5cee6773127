//! The positional norm (LayerNorm over the channels at each pixel).

use super::sized;
use crate::error::check_len;
use crate::kernels::{self, PARTIAL_LANES};
use crate::par::{for_each, threads, SyncPtr};
use crate::{Result, Scalar};
use faer::Par;

/// Positional norm: LayerNorm over the `c` channels at each pixel
/// (`eps = 1e-5`, biased variance), then `gamma[c] * xhat + beta[c]`.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerNorm<T> {
    /// Channels.
    pub c: usize,
    /// Variance epsilon.
    pub eps: f64,
    /// Scale `[c]`.
    pub gamma: Vec<T>,
    /// Shift `[c]`.
    pub beta: Vec<T>,
}

/// Pixels per block of the blocked norm loops (so that a block of all
/// channels stays in cache).
fn norm_block(c: usize) -> usize {
    (65536 / c.max(1)).clamp(16, 4096)
}

/// [`norm_block`], halved where needed so that a batch-1 pass on two cores
/// (with a [`crate::par::PairHelper`]) has two blocks to share, when
/// `may_split` (no per-block sums depend on the blocking).
fn norm_block_for(c: usize, p: usize, par: Par, may_split: bool) -> usize {
    let pb = norm_block(c);
    if may_split && p >= 32 && threads(par) > 1 && crate::par::pair_active() {
        pb.min(p.div_ceil(2))
    } else {
        pb
    }
}

const MAX_BLOCK: usize = 4096;

impl<T: Scalar> LayerNorm<T> {
    /// Identity-initialised norm (`gamma = 1`, `beta = 0`, `eps = 1e-5`).
    pub fn new(c: usize) -> Self {
        LayerNorm {
            c,
            eps: 1e-5,
            gamma: vec![T::ONE; c],
            beta: vec![T::ZERO; c],
        }
    }

    /// The scale `[c]` (PyTorch's `weight`).
    pub fn gamma(&self) -> &[T] {
        &self.gamma
    }

    /// `(gamma, beta)`, to change.
    pub fn tensors_mut(&mut self) -> [&mut Vec<T>; 2] {
        [&mut self.gamma, &mut self.beta]
    }

    /// Forward over `p` pixels of CNHW data `x [c][p]`: writes `y` and the
    /// statistics the backward pass needs with `x`, `mean [p]` and
    /// `rstd [p] = 1/sqrt(var + eps)` (the normalised input is recomputed
    /// from them, bitwise as here: one array fewer to write and keep).
    pub fn forward(
        &self,
        x: &[T],
        p: usize,
        y: &mut [T],
        mean: &mut [T],
        rstd: &mut [T],
    ) -> Result<()> {
        self.forward_fused(x, p, y, mean, rstd, false, Par::Seq)
    }

    internal! {
        /// [`LayerNorm::forward`], optionally followed by a ReLU (`y = max(., 0)`),
        /// blocked over pixels and parallel over pixel blocks when `par` says so.
        #[allow(clippy::too_many_arguments)]
        fn forward_fused(
            &self,
            x: &[T],
            p: usize,
            y: &mut [T],
            mean: &mut [T],
            rstd: &mut [T],
            relu: bool,
            par: Par,
        ) -> Result<()> {
            check_len("layer-norm output", self.c * p, y.len())?;
            let outs = [(self, SyncPtr(y.as_mut_ptr()))];
            self.forward_impl(x, p, &outs, mean, rstd, relu, par)
        }
    }

    /// [`Self::forward_fused`] with a ReLU, into workspace buffers: `y`
    /// (`c x p`), `mean` and `rstd` (`p`) are grown to fit first.
    pub(crate) fn forward_relu_into(
        &self,
        x: &[T],
        p: usize,
        y: &mut Vec<T>,
        mean: &mut Vec<T>,
        rstd: &mut Vec<T>,
        par: Par,
    ) -> Result<()> {
        let y = sized(y, self.c * p);
        self.forward_fused(x, p, y, sized(mean, p), sized(rstd, p), true, par)
    }

    internal! {
        /// Two norms of the same input in one pass (the two branches of a
        /// residual block): the statistics `mean` and `rstd` are shared, `y`
        /// gets `self`'s scale and shift and `y2` those of `other` (which must
        /// have the same channels and `eps`), each optionally through a ReLU.
        #[allow(clippy::too_many_arguments)]
        fn forward_fused_pair(
            &self,
            other: &LayerNorm<T>,
            x: &[T],
            p: usize,
            y: &mut [T],
            y2: &mut [T],
            mean: &mut [T],
            rstd: &mut [T],
            relu: bool,
            par: Par,
        ) -> Result<()> {
            self.check_pair(other)?;
            check_len("layer-norm output", self.c * p, y.len())?;
            check_len("layer-norm second output", self.c * p, y2.len())?;
            let outs = [
                (self, SyncPtr(y.as_mut_ptr())),
                (other, SyncPtr(y2.as_mut_ptr())),
            ];
            self.forward_impl(x, p, &outs, mean, rstd, relu, par)
        }
    }

    fn check_pair(&self, other: &LayerNorm<T>) -> Result<()> {
        check_len("paired layer-norm channels", self.c, other.c)?;
        check_len("paired layer-norm gamma", self.c, other.gamma.len())?;
        check_len("paired layer-norm beta", self.c, other.beta.len())?;
        if self.eps != other.eps {
            return Err(crate::Error::Config(format!(
                "paired layer norms with different eps ({} and {})",
                self.eps, other.eps
            )));
        }
        Ok(())
    }

    /// Shared forward: every `(norm, y)` of `outs` has `y` valid for
    /// `c * p` elements (checked by the callers).
    #[allow(clippy::too_many_arguments)]
    fn forward_impl(
        &self,
        x: &[T],
        p: usize,
        outs: &[(&LayerNorm<T>, SyncPtr<T>)],
        mean_out: &mut [T],
        rstd: &mut [T],
        relu: bool,
        par: Par,
    ) -> Result<()> {
        for (m, _) in outs {
            self.check_affine(m)?;
        }
        // (the blocking never changes a value: statistics are per pixel)
        let pb = norm_block_for(self.c, p, par, true);
        let mut dests = [(self, None), (self, None)];
        for (d, &(norm, yp)) in dests.iter_mut().zip(outs) {
            *d = (norm, Some(yp));
        }
        self.forward_core(
            x,
            p,
            pb,
            mean_out,
            rstd,
            par,
            &dests[..outs.len()],
            relu,
            0,
            |_, _, _| {},
        )
    }

    fn check_affine(&self, m: &LayerNorm<T>) -> Result<()> {
        check_len("layer-norm gamma", self.c, m.gamma.len())?;
        check_len("layer-norm beta", self.c, m.beta.len())
    }

    /// The forward by pixel blocks of whole samples (`sample_px` pixels
    /// each), handing every block's outputs to `consume(p0, len, ys)`,
    /// where `ys[k]` is the output of `norms[k]` (`[c][len]`, row stride
    /// `len`) for pixels `p0..p0 + len`, and a scratch of `scratch_per_px *
    /// len` values: the outputs never go to memory, so a consumer that
    /// works on pixel columns or whole samples (a 1x1 convolution, the
    /// head's 3x3) reads them from cache. Same statistics, same bits as
    /// [`Self::forward_fused`].
    /// The blocks run in parallel as `par` says; `consume` runs on the
    /// block's thread.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward_blocks(
        &self,
        norms: &[&LayerNorm<T>],
        x: &[T],
        p: usize,
        sample_px: usize,
        mean_out: &mut [T],
        rstd: &mut [T],
        relu: bool,
        par: Par,
        scratch_per_px: usize,
        consume: impl Fn(usize, usize, &[&[T]], &mut [T]) + Sync,
    ) -> Result<()> {
        for m in norms {
            self.check_pair(m)?;
        }
        let c = self.c;
        let k = norms.len();
        debug_assert!(k <= 2);
        let pb = whole_samples(norm_block(c), sample_px);
        let mut dests = [(self, None), (self, None)];
        for (d, &norm) in dests.iter_mut().zip(norms) {
            *d = (norm, None);
        }
        self.forward_core(
            x,
            p,
            pb,
            mean_out,
            rstd,
            par,
            &dests[..k],
            relu,
            k * c + scratch_per_px,
            |p0, len, extra| {
                let (ys, scratch) = extra.split_at_mut(k * c * len);
                let rows = c * len;
                match k {
                    0 => consume(p0, len, &[], scratch),
                    1 => consume(p0, len, &[&ys[..rows]], scratch),
                    _ => consume(p0, len, &[&ys[..rows], &ys[rows..2 * rows]], scratch),
                }
            },
        )
    }

    /// The blocked forward: per block of `pb` pixels (in parallel as `par`
    /// says), the statistics and the outputs of every `(norm, dest)` of
    /// `outs` (its scale and shift, through a ReLU when `relu`), then
    /// `done(p0, len, extra)`, with `extra` a scratch of `extra_per_px *
    /// len` values. `dest = Some(y)`: row `ci` of the block goes to
    /// `y[ci p + p0..][..len]` (a `[c][p]` buffer of the caller, checked by
    /// it); `None`: output `k` goes to the scratch's rows `extra[(k c +
    /// ci) len..][..len]` (the first `k` of `outs` are scratch outputs).
    #[allow(clippy::too_many_arguments)]
    fn forward_core(
        &self,
        x: &[T],
        p: usize,
        pb: usize,
        mean_out: &mut [T],
        rstd: &mut [T],
        par: Par,
        outs: &[(&LayerNorm<T>, Option<SyncPtr<T>>)],
        relu: bool,
        extra_per_px: usize,
        done: impl Fn(usize, usize, &mut [T]) + Sync,
    ) -> Result<()> {
        let c = self.c;
        check_len("layer-norm input", c * p, x.len())?;
        check_len("layer-norm mean cache", p, mean_out.len())?;
        check_len("layer-norm rstd cache", p, rstd.len())?;
        for (k, (norm, dest)) in outs.iter().enumerate() {
            self.check_affine(norm)?;
            if dest.is_none() && (k + 1) * c > extra_per_px {
                return Err(crate::Error::Config(format!(
                    "layer-norm scratch output {k} needs {} values per pixel, {extra_per_px} given",
                    (k + 1) * c
                )));
            }
        }
        let inv_c = T::from_f64(1.0 / c as f64);
        let eps = T::from_f64(self.eps);
        let pb = pb.clamp(1, MAX_BLOCK);
        let nb = p.div_ceil(pb);
        let (mp, rp) = (SyncPtr(mean_out.as_mut_ptr()), SyncPtr(rstd.as_mut_ptr()));
        for_each(par, nb, c * p, |b| {
            let p0 = b * pb;
            let len = pb.min(p - p0);
            // Stage the block's rows in a contiguous buffer: the rows of the
            // CNHW buffer are a power-of-two stride apart and would thrash
            // the caches across the strips below. Its rows are padded to a
            // stride of an odd number of cache lines' worth of 16 values
            // (`ld`), so that a strip's rows fall in different cache sets.
            let ld = stage_stride(len);
            T::with_scratch(c * ld + extra_per_px * len, |scratch| {
                let (buf, extra) = scratch.split_at_mut(c * ld);
                for (ci, row) in buf.chunks_exact_mut(ld).enumerate() {
                    row[..len].copy_from_slice(&x[ci * p + p0..ci * p + p0 + len]);
                }
                let ep = extra.as_mut_ptr();
                let mut rows = [NormRows {
                    gamma: &[][..],
                    beta: &[][..],
                    base: std::ptr::null_mut(),
                    stride: 0,
                }; 2];
                for (k, (r, (norm, dest))) in rows.iter_mut().zip(outs).enumerate() {
                    let (base, stride) = match dest {
                        // SAFETY: p0 = b pb < p, inside the caller's c x p
                        // output `y` (its size checked by the caller, as the
                        // doc above says); only block b writes its columns.
                        Some(y) => (unsafe { y.at(p0) }, p),
                        // SAFETY: (k + 1) c <= extra_per_px (checked above for
                        // scratch outputs), so k c len lies within `extra`.
                        None => (unsafe { ep.add(k * c * len) }, len),
                    };
                    *r = NormRows {
                        gamma: &norm.gamma,
                        beta: &norm.beta,
                        base,
                        stride,
                    };
                }
                let rows = &rows[..outs.len()];
                // SAFETY: `mean_out` and `rstd` hold p values (`check_len`
                // above), p0 + len <= p, and only block b takes [p0, p0 + len).
                let (mean, rs) = unsafe { (mp.slice(p0, len), rp.slice(p0, len)) };
                let mut j0 = 0;
                while j0 + NORM_STRIP <= len {
                    // SAFETY: j0 + NORM_STRIP <= len (loop bound), so every
                    // output row's columns j0.. of this strip lie in block b's
                    // own [p0, p0 + len) (or in its `extra` rows of len).
                    unsafe {
                        norm_strip(buf, ld, c, j0, NORM_STRIP, inv_c, eps, mean, rs, rows, relu)
                    };
                    j0 += NORM_STRIP;
                }
                if j0 < len {
                    // SAFETY: j0 < len and the strip is len - j0 columns wide,
                    // so it stays in block b's own columns (or `extra` rows).
                    unsafe {
                        norm_strip(buf, ld, c, j0, len - j0, inv_c, eps, mean, rs, rows, relu)
                    };
                }
                done(p0, len, extra);
            });
        });
        Ok(())
    }

    /// Input VJP: `dx = rstd * (g - mean_c g - xhat * mean_c(g * xhat))`
    /// with `g = gamma * dy`, `xhat` recomputed from the forward's input
    /// `x` and its `mean`, `rstd`. `s1`, `s2` are scratch of length `p`.
    #[allow(clippy::too_many_arguments)]
    pub fn backward_input(
        &self,
        dy: &[T],
        x: &[T],
        mean: &[T],
        rstd: &[T],
        p: usize,
        dx: &mut [T],
        s1: &mut [T],
        s2: &mut [T],
    ) -> Result<()> {
        check_len("layer-norm scratch", 2 * p, s1.len() + s2.len())?;
        self.backward_fused(dy, None, x, mean, rstd, p, dx, false, None, Par::Seq)
    }

    internal! {
        /// Fused backward of `[ReLU o] LayerNorm`: with `relu_out = Some(r)` (the
        /// ReLU's output in the forward pass with these `gamma`, `beta`) the
        /// upstream `dy` is first masked by `r > 0`; the mask is recomputed from
        /// `xhat` (itself recomputed from the forward's input `x`, `mean` and
        /// `rstd`) exactly as the forward computed `r` (bitwise the same, one
        /// array less to read), so only the length of `r` is used. Writes
        /// (or with `accumulate` adds) the input gradient to `dx`, and with
        /// `grad` accumulates the gamma/beta gradients.
        #[allow(clippy::too_many_arguments)]
        fn backward_fused(
            &self,
            dy: &[T],
            relu_out: Option<&[T]>,
            x: &[T],
            mean: &[T],
            rstd: &[T],
            p: usize,
            dx: &mut [T],
            accumulate: bool,
            grad: Option<&mut LayerNorm<T>>,
            par: Par,
        ) -> Result<()> {
            if let Some(r) = relu_out {
                check_len("relu output cache", self.c * p, r.len())?;
            }
            let branch = LnBranch {
                norm: self,
                dy,
                relu: relu_out.is_some(),
                grad,
            };
            let stats = NormStats { x, mean, rstd };
            self.backward_impl(&mut [branch], stats, p, dx, accumulate, par)
        }
    }

    internal! {
        /// Backward of [`LayerNorm::forward_fused_pair`]: the input gradient of
        /// both branches (upstream `dy` through `self`, `dy2` through `other`,
        /// each masked by its ReLU output when given) in one pass, written (or
        /// with `accumulate` added) to `dx`; with `grad`/`grad2` the branches'
        /// gamma/beta gradients are accumulated.
        #[allow(clippy::too_many_arguments)]
        fn backward_fused_pair(
            &self,
            other: &LayerNorm<T>,
            dy: &[T],
            relu_out: Option<&[T]>,
            dy2: &[T],
            relu_out2: Option<&[T]>,
            x: &[T],
            mean: &[T],
            rstd: &[T],
            p: usize,
            dx: &mut [T],
            accumulate: bool,
            grad: Option<&mut LayerNorm<T>>,
            grad2: Option<&mut LayerNorm<T>>,
            par: Par,
        ) -> Result<()> {
            self.check_pair(other)?;
            for r in [relu_out, relu_out2].into_iter().flatten() {
                check_len("relu output cache", self.c * p, r.len())?;
            }
            let mut branches = [
                LnBranch {
                    norm: self,
                    dy,
                    relu: relu_out.is_some(),
                    grad,
                },
                LnBranch {
                    norm: other,
                    dy: dy2,
                    relu: relu_out2.is_some(),
                    grad: grad2,
                },
            ];
            let stats = NormStats { x, mean, rstd };
            self.backward_impl(&mut branches, stats, p, dx, accumulate, par)
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn backward_impl(
        &self,
        branches: &mut [LnBranch<'_, T>],
        stats: NormStats<'_, T>,
        p: usize,
        dx: &mut [T],
        accumulate: bool,
        par: Par,
    ) -> Result<()> {
        for br in branches.iter() {
            check_len("layer-norm output grad", self.c * p, br.dy.len())?;
        }
        // The parameter gradients are summed per block, so only a pass
        // without them may change the blocking.
        let may_split = branches.iter().all(|b| b.grad.is_none());
        let pb = norm_block_for(self.c, p, par, may_split);
        self.backward_core(branches, stats, p, pb, dx, accumulate, par, None)
    }

    /// The input VJP by pixel blocks of whole samples (`sample_px` pixels
    /// each) whose upstream gradients come from `produce(p0, len, dys)`,
    /// which fills `dys [branch][c][len]` (row stride `len`) for pixels
    /// `p0..p0 + len` on the block's thread, given a scratch of
    /// `scratch_per_px * len` values: the upstream never goes to
    /// memory. Same bits as [`Self::backward_fused`] (pair) given the
    /// same upstream. `relus[k]`: whether branch `k` had a ReLU after it.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward_blocks(
        &self,
        norms: &[(&LayerNorm<T>, bool)],
        x: &[T],
        mean: &[T],
        rstd: &[T],
        p: usize,
        sample_px: usize,
        dx: &mut [T],
        par: Par,
        scratch_per_px: usize,
        produce: &UpstreamBlocks<'_, T>,
    ) -> Result<()> {
        if norms.is_empty() || norms.len() > 2 {
            return Err(crate::Error::Config(format!(
                "blocked layer-norm backward with {} branches (1 or 2)",
                norms.len()
            )));
        }
        for &(norm, _) in norms {
            self.check_pair(norm)?;
        }
        let last = norms.len() - 1;
        let mut list = [0, last].map(|i| LnBranch {
            norm: norms[i].0,
            dy: &[],
            relu: norms[i].1,
            grad: None,
        });
        let n = norms.len();
        let pb = whole_samples(norm_block(self.c), sample_px);
        let stats = NormStats { x, mean, rstd };
        self.backward_core(
            &mut list[..n],
            stats,
            p,
            pb,
            dx,
            false,
            par,
            Some((produce, scratch_per_px)),
        )
    }

    /// The blocked backward (see [`Self::backward_impl`]); with `produce`,
    /// each block's upstream comes from it instead of the branches' `dy`.
    #[allow(clippy::too_many_arguments)]
    fn backward_core(
        &self,
        branches: &mut [LnBranch<'_, T>],
        stats: NormStats<'_, T>,
        p: usize,
        pb: usize,
        dx: &mut [T],
        accumulate: bool,
        par: Par,
        produce: Option<(&UpstreamBlocks<'_, T>, usize)>,
    ) -> Result<()> {
        let c = self.c;
        let NormStats { x, mean, rstd } = stats;
        check_len("layer-norm input", c * p, x.len())?;
        check_len("layer-norm mean cache", p, mean.len())?;
        check_len("layer-norm rstd cache", p, rstd.len())?;
        check_len("layer-norm input grad", c * p, dx.len())?;
        for br in branches.iter_mut() {
            check_len("layer-norm gamma", c, br.norm.gamma.len())?;
            check_len("layer-norm beta", c, br.norm.beta.len())?;
            if let Some(g) = br.grad.as_deref() {
                check_len("layer-norm gamma grad", c, g.gamma.len())?;
                check_len("layer-norm beta grad", c, g.beta.len())?;
            }
        }
        let inv_c = T::from_f64(1.0 / c as f64);
        let pb = pb.clamp(1, MAX_BLOCK);
        let nb = p.div_ceil(pb);
        let nbr = branches.len();
        // Parameter gradients are summed while each block's rows are staged
        // (no second pass over dy and xhat): per block and channel a partial
        // (sum dy' xhat, sum dy') in f64, added over the blocks in order
        // afterwards, a fixed order whatever the thread count. At most two
        // branches, held in arrays: the VJP path (no grads) allocates nothing.
        debug_assert!(branches.len() <= 2);
        let mut partials: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
        for (part, br) in partials.iter_mut().zip(branches.iter()) {
            if br.grad.is_some() {
                *part = vec![0.0; 2 * nb * c];
            }
        }
        let [p0_ptr, p1_ptr] = &mut partials;
        let partial_ptrs = [SyncPtr(p0_ptr.as_mut_ptr()), SyncPtr(p1_ptr.as_mut_ptr())];
        let branches_ref = &*branches;
        let dxp = SyncPtr(dx.as_mut_ptr());
        for_each(par, nb, c * p, |b| {
            let branches = branches_ref;
            let p0 = b * pb;
            let len = pb.min(p - p0);
            // Stage gamma * masked upstream (summed over the branches) and
            // xhat of the block contiguously (see forward_impl), reading
            // every global row once, row by row; then the per-pixel sums by
            // strips (in registers, see `strip_sums`) and the input gradient
            // row by row.
            let ld = stage_stride(len);
            let extra = produce.map_or(0, |(_, sp)| (nbr * c + sp) * len);
            T::with_scratch(2 * c * ld + extra, |buf| {
                let (gbuf, rest) = buf.split_at_mut(c * ld);
                let (xbuf, rest) = rest.split_at_mut(c * ld);
                let dy_len = if produce.is_some() { nbr * c * len } else { 0 };
                let (dyblk, pscratch) = rest.split_at_mut(dy_len);
                if let Some((f, _)) = produce {
                    f(p0, len, dyblk, pscratch);
                }
                let dyblk = &*dyblk;
                for (ci, (grow_, xrow)) in gbuf
                    .chunks_exact_mut(ld)
                    .zip(xbuf.chunks_exact_mut(ld))
                    .enumerate()
                {
                    let (grow_, xrow) = (&mut grow_[..len], &mut xrow[..len]);
                    let upstream = |k: usize| -> &[T] {
                        if produce.is_some() {
                            &dyblk[(k * c + ci) * len..][..len]
                        } else {
                            &branches[k].dy[ci * p + p0..ci * p + p0 + len]
                        }
                    };
                    let branch = |k: usize| BranchRow {
                        dy: upstream(k),
                        gamma: branches[k].norm.gamma[ci],
                        beta: branches[k].norm.beta[ci],
                        relu: branches[k].relu,
                    };
                    let rows = StagedRows {
                        x: &x[ci * p + p0..ci * p + p0 + len],
                        mean: &mean[p0..p0 + len],
                        rstd: &rstd[p0..p0 + len],
                        xhat: xrow,
                        g: grow_,
                    };
                    stage_norm_grad_row(rows, branch(0), (nbr == 2).then(|| branch(1)));
                    let xrow = &*xrow;
                    for (k, br) in branches.iter().enumerate() {
                        if br.grad.is_some() {
                            let (g, bt) = (br.norm.gamma[ci], br.norm.beta[ci]);
                            let relu = br.relu.then_some((g, bt));
                            let (sg, sb) = param_partial(upstream(k), xrow, relu);
                            // SAFETY: `br.grad` is Some, so partials[k] holds
                            // 2 nb c values; b < nb, ci < c, and only block b
                            // takes entries [2 (b c + ci), +2).
                            let slot = unsafe { partial_ptrs[k].slice(2 * (b * c + ci), 2) };
                            slot[0] = sg;
                            slot[1] = sb;
                        }
                    }
                }
                let staged = GradStaged {
                    g: gbuf,
                    xhat: xbuf,
                    ld,
                    c,
                    inv_c,
                };
                let mut s1 = [T::ZERO; MAX_BLOCK];
                let mut s2 = [T::ZERO; MAX_BLOCK];
                let mut j0 = 0;
                while j0 < len {
                    let w = NORM_STRIP.min(len - j0);
                    let (a, bb) = strip_sums(&staged, j0);
                    s1[j0..j0 + w].copy_from_slice(&a[..w]);
                    s2[j0..j0 + w].copy_from_slice(&bb[..w]);
                    j0 += NORM_STRIP;
                }
                let (s1, s2) = (&s1[..len], &s2[..len]);
                let rs = &rstd[p0..p0 + len];
                for (ci, (grow_, xrow)) in
                    gbuf.chunks_exact(ld).zip(xbuf.chunks_exact(ld)).enumerate()
                {
                    // SAFETY: `dx` holds c x p (`check_len` above), ci < c
                    // (c staged rows), p0 + len <= p; only block b takes them.
                    let o = unsafe { dxp.slice(ci * p + p0, len) };
                    let it = o
                        .iter_mut()
                        .zip(&xrow[..len])
                        .zip(rs)
                        .zip(s1)
                        .zip(s2)
                        .zip(&grow_[..len]);
                    if accumulate {
                        for (((((ov, &xv), &r), &a), &bb), &gv) in it {
                            *ov += r * (gv - a - xv * bb);
                        }
                    } else {
                        for (((((ov, &xv), &r), &a), &bb), &gv) in it {
                            *ov = r * (gv - a - xv * bb);
                        }
                    }
                }
            });
        });
        for (br, part) in branches.iter_mut().zip(&partials) {
            if let Some(g) = br.grad.as_deref_mut() {
                for ci in 0..c {
                    let (mut sg, mut sb) = (0.0f64, 0.0f64);
                    for blk in part.chunks_exact(2 * c) {
                        sg += blk[2 * ci];
                        sb += blk[2 * ci + 1];
                    }
                    g.gamma[ci] += T::from_f64(sg);
                    g.beta[ci] += T::from_f64(sb);
                }
            }
        }
        Ok(())
    }

    /// The normalised input `xhat [c][p] = (x - mean) * rstd` of a forward
    /// pass with these statistics (bitwise what the passes use).
    pub fn normalized(&self, x: &[T], mean: &[T], rstd: &[T], p: usize) -> Result<Vec<T>> {
        let c = self.c;
        check_len("layer-norm input", c * p, x.len())?;
        check_len("layer-norm mean cache", p, mean.len())?;
        check_len("layer-norm rstd cache", p, rstd.len())?;
        let mut xhat = vec![T::ZERO; c * p];
        for (row, xr) in xhat
            .chunks_exact_mut(p.max(1))
            .zip(x.chunks_exact(p.max(1)))
        {
            normalize_row(row, xr, mean, rstd);
        }
        Ok(xhat)
    }

    /// Accumulates `grad.gamma += sum_p dy * xhat`, `grad.beta += sum_p dy`.
    pub fn backward_params(
        &self,
        dy: &[T],
        xhat: &[T],
        p: usize,
        grad: &mut LayerNorm<T>,
    ) -> Result<()> {
        let c = self.c;
        check_len("layer-norm output grad", c * p, dy.len())?;
        check_len("layer-norm xhat cache", c * p, xhat.len())?;
        check_len("layer-norm gamma grad", c, grad.gamma.len())?;
        check_len("layer-norm beta grad", c, grad.beta.len())?;
        for ci in 0..c {
            let d = &dy[ci * p..(ci + 1) * p];
            let xh = &xhat[ci * p..(ci + 1) * p];
            let sg: f64 = d.iter().zip(xh).map(|(&a, &b)| (a * b).to_f64()).sum();
            let sb: f64 = d.iter().map(|v| v.to_f64()).sum();
            grad.gamma[ci] += T::from_f64(sg);
            grad.beta[ci] += T::from_f64(sb);
        }
        Ok(())
    }
}

/// What a norm's backward needs of its forward: the input and the per-pixel
/// statistics (`xhat` is recomputed from them).
#[derive(Clone, Copy)]
struct NormStats<'a, T> {
    x: &'a [T],
    mean: &'a [T],
    rstd: &'a [T],
}

/// `xhat = (x - mean) * rstd` over one row segment: the forward's and the
/// backward's one expression, so that both see the same bits.
#[inline(always)]
fn normalize_row<T: Scalar>(xhat: &mut [T], x: &[T], mean: &[T], rstd: &[T]) {
    for ((d, &v), (&m, &r)) in xhat.iter_mut().zip(x).zip(mean.iter().zip(rstd)) {
        *d = (v - m) * r;
    }
}

/// Pixels per strip of the blocked norm forward (two AVX2 vectors of f32):
/// a strip's statistics stay in registers across the channels.
const NORM_STRIP: usize = 16;

/// The staged rows' stride for a block of `len` pixels: `len` rounded up
/// to whole strips, plus one strip when that is an even number of strips
/// (an odd stride in strips spreads a strip's rows over the cache sets).
fn stage_stride(len: usize) -> usize {
    let strips = len.div_ceil(NORM_STRIP);
    (strips | 1) * NORM_STRIP
}

/// One output of [`norm_strip`]: its norm's `gamma`, `beta` (`[c]`) and
/// row `ci` at `base + ci * stride`.
#[derive(Clone, Copy)]
struct NormRows<'a, T> {
    gamma: &'a [T],
    beta: &'a [T],
    base: *mut T,
    stride: usize,
}

/// The norm forward on the columns `j0..j0 + w` (`w <= NORM_STRIP`) of a
/// block staged in `buf` (`c` rows of stride `ld`): the mean, the variance
/// and `rstd` per pixel (written to `mean[j0..]`, `rstd[j0..]`), then for
/// every channel `xhat = (x - mean) rstd` and each output's
/// `xhat gamma + beta` (through a ReLU when `relu`). Per pixel the
/// operations and their order are the per-pixel definition's: sums over
/// the channels in order from zero, `mean *= 1/c`, `rstd = 1 /
/// sqrt(var / c + eps)`.
///
/// # Safety
/// Every output's rows `base + ci * stride + j0..+w` must be valid for
/// writes and touched by no one else meanwhile.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn norm_strip<T: Scalar>(
    buf: &[T],
    ld: usize,
    c: usize,
    j0: usize,
    w: usize,
    inv_c: T,
    eps: T,
    mean_out: &mut [T],
    rstd_out: &mut [T],
    outs: &[NormRows<'_, T>],
    relu: bool,
) {
    const S: usize = NORM_STRIP;
    let w = w.min(S);
    let row = |ci: usize| -> &[T] { &buf[ci * ld + j0..ci * ld + j0 + S] };
    let mut m = [T::ZERO; S];
    for ci in 0..c {
        let r = row(ci);
        for l in 0..w {
            m[l] += r[l];
        }
    }
    for v in m[..w].iter_mut() {
        *v *= inv_c;
    }
    let mut var = [T::ZERO; S];
    for ci in 0..c {
        let r = row(ci);
        for l in 0..w {
            let dv = r[l] - m[l];
            var[l] += dv * dv;
        }
    }
    let mut rs = [T::ZERO; S];
    for l in 0..w {
        rs[l] = T::ONE / (var[l] * inv_c + eps).sqrt_s();
    }
    mean_out[j0..j0 + w].copy_from_slice(&m[..w]);
    rstd_out[j0..j0 + w].copy_from_slice(&rs[..w]);
    let mut xh = [T::ZERO; S];
    for ci in 0..c {
        let r = row(ci);
        // `normalize_row`'s expression (the backward recomputes it)
        for l in 0..w {
            xh[l] = (r[l] - m[l]) * rs[l];
        }
        for o in outs {
            // SAFETY: ci < c and w <= the strip's width: the caller guarantees
            // rows base + ci stride + j0..+w valid and ours alone.
            let y = unsafe { std::slice::from_raw_parts_mut(o.base.add(ci * o.stride + j0), w) };
            affine_row(y, &xh[..w], o.gamma[ci], o.beta[ci], relu);
        }
    }
}

/// `y = xhat * gamma + beta`, through a ReLU when `relu`.
#[inline(always)]
fn affine_row<T: Scalar>(y: &mut [T], xh: &[T], g: T, bt: T, relu: bool) {
    if relu {
        for (o, &xv) in y.iter_mut().zip(xh.iter()) {
            *o = (xv * g + bt).max_s(T::ZERO);
        }
    } else {
        for (o, &xv) in y.iter_mut().zip(xh.iter()) {
            *o = xv * g + bt;
        }
    }
}

/// `pb` rounded down to whole samples of `sample_px` pixels (at least one
/// sample, at most [`MAX_BLOCK`] pixels where a sample fits).
fn whole_samples(pb: usize, sample_px: usize) -> usize {
    let sp = sample_px.max(1);
    if sp > MAX_BLOCK {
        MAX_BLOCK
    } else {
        (pb.min(MAX_BLOCK) / sp).max(1) * sp
    }
}

/// Fills the upstream gradients `[branch][c][len]` of the pixel block
/// `p0..p0 + len` (arguments `p0, len, dys, scratch`) for
/// [`LayerNorm::backward_blocks`].
pub(crate) type UpstreamBlocks<'a, T> = dyn Fn(usize, usize, &mut [T], &mut [T]) + Sync + 'a;

/// One branch of a (paired) layer-norm backward.
struct LnBranch<'a, T> {
    norm: &'a LayerNorm<T>,
    dy: &'a [T],
    /// a ReLU followed the norm (its mask is recomputed from xhat)
    relu: bool,
    grad: Option<&'a mut LayerNorm<T>>,
}

/// One channel's row segments of a blocked layer-norm backward: the input
/// `x` with the pixels' `mean` and `rstd`, the staged `xhat` and `g`
/// (written).
struct StagedRows<'a, T> {
    x: &'a [T],
    mean: &'a [T],
    rstd: &'a [T],
    xhat: &'a mut [T],
    g: &'a mut [T],
}

/// One branch of a channel's row in [`stage_norm_grad_row`]: its upstream
/// row, its norm's `gamma` and `beta` for the channel, and whether a ReLU
/// followed the norm.
#[derive(Clone, Copy)]
struct BranchRow<'a, T> {
    dy: &'a [T],
    gamma: T,
    beta: T,
    relu: bool,
}

/// Stages one channel of [`LayerNorm::backward_core`] in one pass over its
/// pixels: `xhat = (x - mean) rstd`, `g = sum over branches of gamma dy`
/// (`dy` masked where a ReLU followed the norm and `xhat gamma + beta` is
/// not positive, the forward's `r > 0` recomputed), `s1 += g`, `s2 += g
/// xhat`: per element the same operations, in the same order, as a pass
/// of its own for each (same bits), reading and writing each row once.
#[inline(always)]
fn stage_norm_grad_row<T: Scalar>(
    rows: StagedRows<'_, T>,
    first: BranchRow<'_, T>,
    second: Option<BranchRow<'_, T>>,
) {
    let other = second.unwrap_or(first);
    match (first.relu, second.map(|s| s.relu)) {
        (false, None) => stage_row::<T, false, false, false>(rows, first, other),
        (true, None) => stage_row::<T, true, false, false>(rows, first, other),
        (false, Some(false)) => stage_row::<T, false, true, false>(rows, first, other),
        (false, Some(true)) => stage_row::<T, false, true, true>(rows, first, other),
        (true, Some(false)) => stage_row::<T, true, true, false>(rows, first, other),
        (true, Some(true)) => stage_row::<T, true, true, true>(rows, first, other),
    }
}

/// [`stage_norm_grad_row`] for one combination of ReLUs (`R0`, `R1`) and
/// branch count (`TWO`), which stand for the branches' `relu` flags and
/// the presence of `second` (ignored unless `TWO`).
#[inline(always)]
fn stage_row<T: Scalar, const R0: bool, const TWO: bool, const R1: bool>(
    rows: StagedRows<'_, T>,
    first: BranchRow<'_, T>,
    second: BranchRow<'_, T>,
) {
    let (d0, g0, b0) = (first.dy, first.gamma, first.beta);
    let (d1, g1, b1) = (second.dy, second.gamma, second.beta);
    let StagedRows {
        x,
        mean,
        rstd,
        xhat,
        g,
    } = rows;
    let len = xhat.len();
    let (x, mean, rstd, g, d0) = (
        &x[..len],
        &mean[..len],
        &rstd[..len],
        &mut g[..len],
        &d0[..len],
    );
    let d1 = if TWO { &d1[..len] } else { d0 };
    for j in 0..len {
        // `normalize_row`'s expression (the forward's xhat, bit for bit)
        let xv = (x[j] - mean[j]) * rstd[j];
        xhat[j] = xv;
        // The products are formed unconditionally and then selected: a
        // conditional load here becomes `vmaskmovps`, slow on AMD cores
        // (docs/performance.md); same values either way.
        let m0 = d0[j] * g0;
        let mut gv = if !R0 || xv * g0 + b0 > T::ZERO {
            m0
        } else {
            T::ZERO
        };
        if TWO {
            let m1 = d1[j] * g1;
            gv += if !R1 || xv * g1 + b1 > T::ZERO {
                m1
            } else {
                T::ZERO
            };
        }
        g[j] = gv;
    }
}

/// A block staged by [`LayerNorm::backward_core`]: `g` and `xhat`, `c` rows
/// of stride `ld` each, and `1 / c`.
struct GradStaged<'a, T> {
    g: &'a [T],
    xhat: &'a [T],
    ld: usize,
    c: usize,
    inv_c: T,
}

/// The per-pixel sums of the backward on the columns `j0..j0 +
/// NORM_STRIP` of a staged block: `s1 = sum g`, `s2 = sum g xhat` over
/// the channels in order from zero, both times `1/c` (the operations and
/// their order of the per-pixel definition). All lanes are
/// computed (a tail strip's padding lanes hold stale staged values; the
/// caller keeps only the real ones), so the loops have fixed trip counts
/// and stay in vector registers.
#[inline(always)]
fn strip_sums<T: Scalar>(st: &GradStaged<'_, T>, j0: usize) -> ([T; NORM_STRIP], [T; NORM_STRIP]) {
    const S: usize = NORM_STRIP;
    let (mut s1, mut s2) = ([T::ZERO; S], [T::ZERO; S]);
    for ci in 0..st.c {
        let o = ci * st.ld + j0;
        let g = first_lanes(&st.g[o..o + S]);
        let xh = first_lanes(&st.xhat[o..o + S]);
        for l in 0..S {
            s1[l] += g[l];
            s2[l] += g[l] * xh[l];
        }
    }
    for l in 0..S {
        s1[l] *= st.inv_c;
        s2[l] *= st.inv_c;
    }
    (s1, s2)
}

/// The first [`NORM_STRIP`] values of `s` as an array (`s` is at least that
/// long: staged rows are padded to whole strips).
#[inline(always)]
fn first_lanes<T>(s: &[T]) -> &[T; NORM_STRIP] {
    match s.first_chunk::<NORM_STRIP>() {
        Some(a) => a,
        None => panic!("a staged row shorter than one strip"),
    }
}

/// `(sum dy' xhat, sum dy')` over one staged row segment, with `dy'` =
/// `dy` masked by the ReLU after the norm when `relu` gives its
/// `(gamma, beta)` (mask `xhat * gamma + beta > 0`, i.e. `r > 0`, recomputed
/// exactly as the forward computed `r`). Summed in `T` with `L`
/// interleaved partial sums (vector lanes), then in `f64`.
fn param_partial<T: Scalar>(dy: &[T], xhat: &[T], relu: Option<(T, T)>) -> (f64, f64) {
    // Element `i` goes to lane `i % L`, each lane summed in order of `i`
    // (the runs of `L` whole, then the tail into the first lanes).
    let n = dy.len().min(xhat.len());
    let (dy_runs, dy_tail) = dy[..n].as_chunks::<PARTIAL_LANES>();
    let (x_runs, x_tail) = xhat[..n].as_chunks::<PARTIAL_LANES>();
    let masked = |d: T, x: T| match relu {
        Some((g, bt)) if x * g + bt > T::ZERO => d,
        Some(_) => T::ZERO,
        None => d,
    };
    let (mut sg, mut sb) = kernels::norm_param_lanes(dy_runs, x_runs, relu).unwrap_or_else(|| {
        let (mut sg, mut sb) = ([T::ZERO; PARTIAL_LANES], [T::ZERO; PARTIAL_LANES]);
        for (d, x) in dy_runs.iter().zip(x_runs) {
            for l in 0..PARTIAL_LANES {
                let m = masked(d[l], x[l]);
                sg[l] += m * x[l];
                sb[l] += m;
            }
        }
        (sg, sb)
    });
    for (l, (&d, &x)) in dy_tail.iter().zip(x_tail).enumerate() {
        let m = masked(d, x);
        sg[l] += m * x;
        sb[l] += m;
    }
    let (mut tg, mut tb) = (0.0f64, 0.0f64);
    for l in 0..PARTIAL_LANES {
        tg += sg[l].to_f64();
        tb += sb[l].to_f64();
    }
    (tg, tb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::test_util::differing;
    use crate::rng::Rng;

    /// `(channels, pixels, pixels per sample)` of the norms' strip tests:
    /// one channel to 512, pixel counts with and without a tail strip,
    /// shorter than one strip, and over several blocks.
    const NORM_STRIP_CASES: [(usize, usize, usize); 8] = [
        (1, 40, 8),
        (3, 17, 17),
        (4, 4100, 1024),
        (8, 1000, 100),
        (16, 33, 1),
        (64, 2048, 64),
        (512, 300, 4),
        (32, 16, 16),
    ];

    /// Two norms of `c` channels with random affine parameters and an
    /// input of `c x p` values (mean 0.5, standard deviation 3).
    fn random_norm_pair(
        rng: &mut Rng,
        c: usize,
        p: usize,
    ) -> (LayerNorm<f32>, LayerNorm<f32>, Vec<f32>) {
        let mut norm = LayerNorm::<f32>::new(c);
        let mut other = LayerNorm::<f32>::new(c);
        for v in norm.gamma.iter_mut().chain(norm.beta.iter_mut()) {
            *v = rng.normal() as f32;
        }
        for v in other.gamma.iter_mut().chain(other.beta.iter_mut()) {
            *v = rng.normal() as f32;
        }
        let x = (0..c * p)
            .map(|_| 3.0 * rng.normal() as f32 + 0.5)
            .collect();
        (norm, other, x)
    }

    /// The norm forward by strips must give, per pixel, the bits of the
    /// definition computed one pixel at a time (sums over the channels in
    /// order from zero, `mean *= 1/c`, `rstd = 1/sqrt(var/c + eps)`, `xhat =
    /// (x - mean) rstd`, `y = xhat gamma + beta`, ReLU by `max_s`), in all
    /// three entry points (single, paired, by blocks of whole samples), for
    /// channel counts from 1 to 512 and pixel counts with and without a
    /// tail strip and over several blocks, on one thread and on two.
    #[test]
    fn norm_forward_has_the_bits_of_the_per_pixel_definition() {
        fn by_definition(
            norm: &LayerNorm<f32>,
            x: &[f32],
            p: usize,
            relu: bool,
        ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
            let c = norm.c;
            let inv_c = f32::from_f64(1.0 / c as f64);
            let eps = f32::from_f64(norm.eps);
            let (mut y, mut mean, mut rstd) = (vec![0f32; c * p], vec![0f32; p], vec![0f32; p]);
            for j in 0..p {
                let mut m = 0f32;
                for ci in 0..c {
                    m += x[ci * p + j];
                }
                m *= inv_c;
                let mut v = 0f32;
                for ci in 0..c {
                    let d = x[ci * p + j] - m;
                    v += d * d;
                }
                let r = 1.0 / (v * inv_c + eps).sqrt_s();
                for ci in 0..c {
                    let o = (x[ci * p + j] - m) * r * norm.gamma[ci] + norm.beta[ci];
                    y[ci * p + j] = if relu { o.max_s(0.0) } else { o };
                }
                (mean[j], rstd[j]) = (m, r);
            }
            (y, mean, rstd)
        }
        let mut rng = Rng::new(23);
        for (c, p, sample_px) in NORM_STRIP_CASES {
            let (norm, other, x) = random_norm_pair(&mut rng, c, p);
            for relu in [false, true] {
                let (ey, em, er) = by_definition(&norm, &x, p, relu);
                let (ey2, _, _) = by_definition(&other, &x, p, relu);
                for par in [Par::Seq, Par::rayon(2)] {
                    let what = format!("c {c}, p {p}, relu {relu}, {par:?}");
                    let (mut y, mut y2) = (vec![0f32; c * p], vec![0f32; c * p]);
                    let (mut m, mut r) = (vec![0f32; p], vec![0f32; p]);
                    norm.forward_fused(&x, p, &mut y, &mut m, &mut r, relu, par)
                        .unwrap();
                    assert!(
                        differing(&y, &ey) == 0
                            && differing(&m, &em) == 0
                            && differing(&r, &er) == 0,
                        "single, {what}"
                    );
                    y.fill(0.0);
                    norm.forward_fused_pair(
                        &other, &x, p, &mut y, &mut y2, &mut m, &mut r, relu, par,
                    )
                    .unwrap();
                    assert!(
                        differing(&y, &ey) == 0
                            && differing(&y2, &ey2) == 0
                            && differing(&r, &er) == 0,
                        "pair, {what}"
                    );
                    if p % sample_px != 0 {
                        continue;
                    }
                    let got = std::sync::Mutex::new((vec![0f32; c * p], vec![0f32; c * p]));
                    norm.forward_blocks(
                        &[&norm, &other],
                        &x,
                        p,
                        sample_px,
                        &mut m,
                        &mut r,
                        relu,
                        par,
                        3,
                        |p0, len, ys, scratch| {
                            assert_eq!(scratch.len(), 3 * len);
                            let mut g = got.lock().unwrap();
                            for ci in 0..c {
                                g.0[ci * p + p0..][..len]
                                    .copy_from_slice(&ys[0][ci * len..][..len]);
                                g.1[ci * p + p0..][..len]
                                    .copy_from_slice(&ys[1][ci * len..][..len]);
                            }
                        },
                    )
                    .unwrap();
                    let g = got.into_inner().unwrap();
                    assert!(
                        differing(&g.0, &ey) == 0
                            && differing(&g.1, &ey2) == 0
                            && differing(&m, &em) == 0,
                        "blocks, {what}"
                    );
                }
            }
        }
    }

    /// The norm backward by strips must give, per pixel, the bits of the
    /// definition computed one pixel at a time (`xhat = (x - mean) rstd`,
    /// `g = gamma dy` masked by the forward's `xhat gamma + beta > 0` where a
    /// ReLU followed, summed over the branches in order, `s1 = sum g`, `s2 =
    /// sum g xhat` over the channels in order from zero, both times `1/c`,
    /// `dx = rstd (g - s1 - xhat s2)`), written or added, in all three entry
    /// points (single, paired, by blocks with the upstream produced per
    /// block), for channel counts from 1 to 512, pixel counts with and
    /// without a tail strip and over several blocks, on one thread and two.
    #[test]
    fn norm_backward_has_the_bits_of_the_per_pixel_definition() {
        type Branch<'a> = (&'a LayerNorm<f32>, &'a [f32], bool);
        fn by_definition(
            branches: &[Branch<'_>],
            x: &[f32],
            mean: &[f32],
            rstd: &[f32],
            p: usize,
            base: &[f32],
        ) -> Vec<f32> {
            let c = branches[0].0.c;
            let inv_c = f32::from_f64(1.0 / c as f64);
            let mut dx = base.to_vec();
            let (mut g, mut xh) = (vec![0f32; c], vec![0f32; c]);
            for j in 0..p {
                let (mut s1, mut s2) = (0f32, 0f32);
                for ci in 0..c {
                    let xv = (x[ci * p + j] - mean[j]) * rstd[j];
                    let mut gv = 0f32;
                    for (k, &(norm, dy, relu)) in branches.iter().enumerate() {
                        let (gm, bt) = (norm.gamma[ci], norm.beta[ci]);
                        let passes = xv * gm + bt > 0.0;
                        let v = if relu && !passes {
                            0.0
                        } else {
                            dy[ci * p + j] * gm
                        };
                        gv = if k == 0 { v } else { gv + v };
                    }
                    (g[ci], xh[ci]) = (gv, xv);
                    s1 += gv;
                    s2 += gv * xv;
                }
                s1 *= inv_c;
                s2 *= inv_c;
                for ci in 0..c {
                    dx[ci * p + j] += rstd[j] * (g[ci] - s1 - xh[ci] * s2);
                }
            }
            dx
        }
        let mut rng = Rng::new(29);
        for (c, p, sample_px) in NORM_STRIP_CASES {
            let (norm, other, x) = random_norm_pair(&mut rng, c, p);
            let dy: Vec<f32> = (0..c * p).map(|_| rng.normal() as f32).collect();
            let dy2: Vec<f32> = (0..c * p).map(|_| rng.normal() as f32).collect();
            let base: Vec<f32> = (0..c * p).map(|_| rng.normal() as f32).collect();
            let zeros = vec![0f32; c * p];
            let (mut y, mut mean, mut rstd) = (vec![0f32; c * p], vec![0f32; p], vec![0f32; p]);
            norm.forward_fused(&x, p, &mut y, &mut mean, &mut rstd, false, Par::Seq)
                .unwrap();
            for (relu, relu2) in [(false, false), (true, false), (false, true), (true, true)] {
                let one = by_definition(&[(&norm, &dy, relu)], &x, &mean, &rstd, p, &zeros);
                let pair = [(&norm, &dy[..], relu), (&other, &dy2[..], relu2)];
                let two = by_definition(&pair, &x, &mean, &rstd, p, &zeros);
                let two_added = by_definition(&pair, &x, &mean, &rstd, p, &base);
                let r1 = relu.then_some(&y[..]);
                let r2 = relu2.then_some(&y[..]);
                for par in [Par::Seq, Par::rayon(2)] {
                    let what = format!("c {c}, p {p}, relu {relu} {relu2}, {par:?}");
                    let mut dx = vec![0f32; c * p];
                    norm.backward_fused(&dy, r1, &x, &mean, &rstd, p, &mut dx, false, None, par)
                        .unwrap();
                    assert_eq!(differing(&dx, &one), 0, "single, {what}");
                    norm.backward_fused_pair(
                        &other, &dy, r1, &dy2, r2, &x, &mean, &rstd, p, &mut dx, false, None, None,
                        par,
                    )
                    .unwrap();
                    assert_eq!(differing(&dx, &two), 0, "pair, {what}");
                    dx.copy_from_slice(&base);
                    norm.backward_fused_pair(
                        &other, &dy, r1, &dy2, r2, &x, &mean, &rstd, p, &mut dx, true, None, None,
                        par,
                    )
                    .unwrap();
                    assert_eq!(differing(&dx, &two_added), 0, "pair added, {what}");
                    if p % sample_px != 0 {
                        continue;
                    }
                    let produce = |p0: usize, len: usize, dys: &mut [f32], scratch: &mut [f32]| {
                        assert_eq!(scratch.len(), 2 * len);
                        for ci in 0..c {
                            dys[ci * len..][..len].copy_from_slice(&dy[ci * p + p0..][..len]);
                            dys[(c + ci) * len..][..len]
                                .copy_from_slice(&dy2[ci * p + p0..][..len]);
                        }
                    };
                    dx.fill(f32::NAN);
                    norm.backward_blocks(
                        &[(&norm, relu), (&other, relu2)],
                        &x,
                        &mean,
                        &rstd,
                        p,
                        sample_px,
                        &mut dx,
                        par,
                        2,
                        &produce,
                    )
                    .unwrap();
                    assert_eq!(differing(&dx, &two), 0, "blocks, {what}");
                }
            }
        }
    }

    /// [`param_partial`] runs its lanes over fixed-size runs; it must give
    /// the bits of the plain definition (element `i` into lane `i % 16`,
    /// in order of `i`), with and without the ReLU mask, for lengths with
    /// and without a tail.
    #[test]
    fn norm_parameter_partials_have_the_bits_of_the_lane_definition() {
        if !kernels::norm_lanes_available() {
            // (the portable loop is still checked against the definition)
            kernels::report_skip("the AVX partial-sum lanes", "has no AVX");
        }
        fn by_definition(dy: &[f32], x: &[f32], relu: Option<(f32, f32)>) -> (f64, f64) {
            let (mut sg, mut sb) = ([0f32; 16], [0f32; 16]);
            for (i, (&d, &xv)) in dy.iter().zip(x).enumerate() {
                let m = match relu {
                    Some((g, b)) if xv * g + b <= 0.0 => 0.0,
                    _ => d,
                };
                sg[i % 16] += m * xv;
                sb[i % 16] += m;
            }
            let tg = sg.iter().fold(0.0f64, |a, &v| a + v as f64);
            let tb = sb.iter().fold(0.0f64, |a, &v| a + v as f64);
            (tg, tb)
        }
        let mut rng = Rng::new(17);
        for len in [0usize, 1, 15, 16, 17, 31, 100, 1024, 4095] {
            let dy: Vec<f32> = (0..len).map(|_| rng.normal() as f32).collect();
            let x: Vec<f32> = (0..len).map(|_| rng.normal() as f32).collect();
            for relu in [None, Some((0.7f32, 0.1f32)), Some((-1.3, -0.2))] {
                let (g, b) = param_partial(&dy, &x, relu);
                let (eg, eb) = by_definition(&dy, &x, relu);
                assert_eq!(
                    g.to_bits(),
                    eg.to_bits(),
                    "gamma part, length {len}, {relu:?}"
                );
                assert_eq!(
                    b.to_bits(),
                    eb.to_bits(),
                    "beta part, length {len}, {relu:?}"
                );
            }
        }
    }
}
